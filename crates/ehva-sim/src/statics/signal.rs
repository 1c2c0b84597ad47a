//! Signal-chain effects of the static stands (MODEL.md 4.2), applied along the sample order:
//! `hysteresis` shapes the current before the spool, `sensor_lag` the measured channel after
//! the stand. Both are public: the dynamic servovalve tests of `ehva-model` reuse them.

/// Play (backlash) operator of half-width `h` along the sample order (MODEL.md 4.2
/// `hysteresis`), in place. The state starts at the first sample; at `h = 0` it is the identity.
pub fn play_operator(i_a: &mut [f64], h: f64) {
    let Some(&first) = i_a.first() else { return };
    let mut state = first;
    for v in i_a.iter_mut() {
        let d = *v - state;
        if d > h {
            state = *v - h;
        } else if d < -h {
            state = *v + h;
        }
        *v = state;
    }
}

/// First-order lag `tau y_m' = y - y_m` of a sampled signal, in place (MODEL.md 4.2
/// `sensor_lag`). Exact for a signal linear between samples; the sensor starts settled at the
/// first sample. At `tau = 0` the output equals the input. `t_s` must be strictly increasing
/// and as long as `y`.
pub fn first_order_lag(t_s: &[f64], y: &mut [f64], tau: f64) {
    if y.is_empty() || t_s.len() != y.len() {
        return;
    }
    let mut y_prev = y[0];
    let mut ym = y[0];
    for k in 1..y.len() {
        let dt = t_s[k] - t_s[k - 1];
        let r = dt / tau; // +inf at tau = 0
        let a = (-r).exp();
        let c = -(-r).exp_m1() * (tau / dt); // (tau/dt)(1 - a), 0 at tau = 0
        let yk = y[k];
        ym = yk + a * (ym - y_prev) - c * (yk - y_prev);
        y_prev = yk;
        y[k] = ym;
    }
}
