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

/// Forward sensitivity of [`play_operator`] (MODEL.md 4.2 `hysteresis`): `i_a` is the input
/// (before the operator), `di` its derivative per sample with respect to a parameter, which
/// becomes the derivative of the output; `dh` is the derivative of the half-width. Where the
/// input drives the state (`|i - state| > h`) the state follows it shifted by `-+h`; where it
/// holds, so does its derivative.
pub(super) fn play_operator_tangent(i_a: &[f64], h: f64, di: &mut [f64], dh: f64) {
    let (Some(&first), Some(&d_first)) = (i_a.first(), di.first()) else {
        return;
    };
    let (mut state, mut d_state) = (first, d_first);
    for (&v, dv) in i_a.iter().zip(di.iter_mut()) {
        let d = v - state;
        if d > h {
            (state, d_state) = (v - h, *dv - dh);
        } else if d < -h {
            (state, d_state) = (v + h, *dv + dh);
        }
        *dv = d_state;
    }
}

/// The per-step coefficients of [`first_order_lag`] and their derivatives with respect to
/// `tau`: `(a, c, da/dtau, dc/dtau)` for the step into sample `k` (entry 0 unused). The
/// recursion is `y_m[k] = y[k] + a (y_m[k-1] - y[k-1]) - c (y[k] - y[k-1])`.
pub(super) fn lag_coefficients(t_s: &[f64], tau: f64) -> Vec<[f64; 4]> {
    let mut out = vec![[0.0; 4]; t_s.len()];
    for k in 1..t_s.len() {
        let dt = t_s[k] - t_s[k - 1];
        let r = dt / tau; // +inf at tau = 0
        let a = (-r).exp();
        let c = -(-r).exp_m1() * (tau / dt);
        // a r -> 0 as tau -> 0 (guard the 0 * inf there)
        let ar = if a == 0.0 { 0.0 } else { a * r };
        let da = if a == 0.0 { 0.0 } else { ar / tau };
        let dc = (-(-r).exp_m1() - ar) / dt;
        out[k] = [a, c, da, dc];
    }
    out
}

/// Forward sensitivity of [`first_order_lag`] (MODEL.md 4.2 `sensor_lag`): `y` is the lag's
/// input (before the sensor), `coef` = [`lag_coefficients`], `dy` the input's derivative per
/// sample with respect to a parameter, which becomes the output's; `dtau` is the derivative
/// of the time constant. The lag is linear in its input, so the input's derivative passes
/// through the same filter; `tau` adds its own term.
pub(super) fn first_order_lag_tangent(y: &[f64], coef: &[[f64; 4]], dy: &mut [f64], dtau: f64) {
    if y.is_empty() || coef.len() != y.len() || dy.len() != y.len() {
        return;
    }
    let (mut y_prev, mut ym) = (y[0], y[0]);
    let (mut dy_prev, mut dym) = (dy[0], dy[0]);
    for k in 1..y.len() {
        let [a, c, da, dc] = coef[k];
        let (yk, dyk) = (y[k], dy[k]);
        dym = dyk + a * (dym - dy_prev) - c * (dyk - dy_prev)
            + dtau * (da * (ym - y_prev) - dc * (yk - y_prev));
        ym = yk + a * (ym - y_prev) - c * (yk - y_prev);
        (y_prev, dy_prev) = (yk, dyk);
        dy[k] = dym;
    }
}
