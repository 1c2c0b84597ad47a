//! Forward sensitivities of the static stands (issue 13): the derivative of every row's
//! measured channel with respect to model parameters, from the implicit function theorem
//! instead of re-solving the row per parameter.
//!
//! A row's solution `z* = (p_Sv, x, p_A, p_B)` solves `G(z, theta) = 0`:
//! - `p_Sv - p_S + R_q max(Q_S, 0)^2` (MODEL.md 4.2 `supply_line_loss`; `p_Sv - p_T` where the
//!   supply collapsed to tank, `p_Sv - p_S` when the effect is off, as `R_q` is then 0);
//! - `x - clamp(X(i, dp_v))` (MODEL.md 1.2/1.3 steady spool, 4.2 `flow_force`, travel clamp);
//! - each port's equation of [`Stand::port_equations`]: a pressure set by the test, the node
//!   balance `Q_in - Q_out` where the node has an interior root, and where it has none
//!   ([`End`]) the closed-form pressure it then takes (a rail, or the midpoint of the
//!   bracket when every edge of the node is closed: the derivative of the midpoint);
//!
//! and the measured channel is `Y(z, theta)`. Then `dz/dtheta = -G_z^-1 (G_theta + G_i
//! di/dtheta)` and `dy/dtheta = Y_z dz/dtheta + Y_theta + Y_i di/dtheta`, with the spool
//! current `i` carried as its own input because `hysteresis` couples the rows along the
//! sample order. `G_z` and `G_i` are central differences of the explicit residual, `G_theta`
//! forward ones (central in the laps where the edge law is curved on the opening's scale), with
//! no solve inside. They are taken at the nominal solution with its branches held: which end a
//! node takes, whether the supply collapsed, the sign of the commanded spool. A clamped
//! travel or a clipped `Q_S` so has derivative 0 (but for `x_max` itself), as the nominal
//! path has. Along the sample order the current's derivative passes the play operator and
//! the output's the sensor lag, each with its own parameter's term (`signal.rs`).

use super::node::{classify, End};
use super::signal::{first_order_lag_tangent, lag_coefficients, play_operator_tangent};
use super::stand::{PortEq, Stand};
use super::validate::{validate_effects, validate_params, validate_run};
use super::{row_conditions, simulate_static, StaticOutput, StaticRun, ValveKind};
use crate::edges::EdgeLaw;
use crate::effects::{Effect, EffectSet};
use crate::params::Params;
use crate::servovalve::{clamp_travel, steady_current};
use crate::{Input, ServovalveModel, SimError};

/// Relative step of the central differences of the explicit residual, in units of each
/// variable's scale: small enough that the truncation error (step^2) is far below the
/// solver's own tolerance, large enough that the round-off of a residual (eps / step) is too.
const REL_STEP: f64 = 1e-7;

/// Relative step of the forward differences in the parameters, about sqrt(eps): the
/// residual is explicit and smooth in each parameter on the row's branch (linear in the flow
/// coefficients, in the openings' laps and in most effect parameters), so the truncation error
/// (step times the relative curvature) and the round-off (eps / step) both stay near 1e-8.
const PARAM_STEP: f64 = 1e-8;

/// The laps of the edges (MODEL.md 2): they shift the openings.
const LAPS: [&str; 6] = ["x_PA", "x_AT", "x_PB", "x_BT", "x0S", "x0T"];

/// Parameters the stand's rows do not read: they act only through the current (`R`, MODEL.md
/// 1.1) and the signal-chain effects (`h`, `tau_m`), so their residual columns are zero.
const SIGNAL_ONLY: [&str; 3] = ["R", "h", "tau_m"];

/// [`simulate_static`] with the forward sensitivities of its measured channel
/// ([`StaticOutput::measured`]) with respect to each parameter of `wrt` (MODEL.md symbols):
/// one vector per entry of `wrt`, one derivative per row, SI units per SI unit. The output
/// is exactly [`simulate_static`]'s.
///
/// A parameter the stand does not use (or whose effect is off) has zero sensitivity. Where a
/// row's linearisation is singular its sensitivities are NaN: the caller should fall back to
/// finite differences. Errors: those of [`simulate_static`], and an unknown symbol.
pub fn simulate_static_with_sensitivities(
    p: &Params,
    model: ServovalveModel,
    effects: EffectSet,
    run: &StaticRun,
    wrt: &[&str],
) -> Result<(StaticOutput, Vec<Vec<f64>>), SimError> {
    let out = simulate_static(p, model, effects, run)?;
    let d = static_sensitivities(p, model, effects, run, &out, wrt)?;
    Ok((out, d))
}

/// The sensitivities of [`simulate_static_with_sensitivities`] from a nominal solution the
/// caller already has: `nominal` must be [`simulate_static`]'s output for the same `p`,
/// `model`, `effects` and `run` (a fit has it from the residuals at the point where it takes
/// the Jacobian), which saves the nominal row solves, the dearest part where the effects
/// iterate (`flow_force`, `supply_line_loss`). Errors: those of [`simulate_static`], an
/// unknown symbol, and a `nominal` of another length than the run.
pub fn static_sensitivities(
    p: &Params,
    model: ServovalveModel,
    effects: EffectSet,
    run: &StaticRun,
    nominal: &StaticOutput,
    wrt: &[&str],
) -> Result<Vec<Vec<f64>>, SimError> {
    let n = validate_run(run)?;
    validate_effects(model, effects, run)?;
    validate_params(p, model, effects, run)?;
    let out = nominal;
    let pb_len = out.pb_pa.as_ref().map_or(n, Vec::len);
    let four_way = run.valve == ValveKind::FourWay;
    if [
        out.x_m.len(),
        out.pa_pa.len(),
        out.ps_valve_pa.len(),
        out.i_spool_a.len(),
        pb_len,
    ]
    .iter()
    .any(|&l| l != n)
        || out.measured().len() != n
        || out.pb_pa.is_some() != four_way
    {
        return Err(SimError::InvalidInput(format!(
            "the nominal solution does not belong to this {n}-row run"
        )));
    }
    let steps = wrt
        .iter()
        .map(|s| param_step(p, s, run))
        .collect::<Result<Vec<f64>, SimError>>()?;
    // the laminar law and the clearance flow are curved on the scale of the opening and of
    // the clearance: central differences in the laps there (forward differences would err by
    // step / opening near the null)
    let curved = effects.has(Effect::LaminarTransition) || effects.has(Effect::ClearanceLeakage);
    let mut pert = Vec::with_capacity(wrt.len());
    for (s, h) in wrt.iter().zip(&steps) {
        let v = p.get(s).unwrap_or(0.0);
        let (mut up, mut down) = (p.clone(), p.clone());
        up.set(s, v + h)?;
        down.set(s, v - h)?;
        pert.push((up, (curved && LAPS.contains(s)).then_some(down)));
    }
    let raw = raw_current(p, run, n);
    let di: Vec<Vec<f64>> = wrt
        .iter()
        .zip(&pert)
        .zip(&steps)
        .map(|((s, (moved, _)), h)| current_tangent(p, moved, *h, effects, run, &raw, s))
        .collect();

    let stand = Stand::new(p, model, effects, run);
    let stands: Vec<Option<Moved>> = wrt
        .iter()
        .zip(&pert)
        .map(|(s, (up, down))| {
            (!SIGNAL_ONLY.contains(s)).then(|| Moved {
                up: Stand::new(up, model, effects, run),
                down: down.as_ref().map(|q| Stand::new(q, model, effects, run)),
            })
        })
        .collect();
    let line = effects.has(Effect::SupplyLineLoss);
    let mut dy = vec![vec![0.0; n]; wrt.len()];
    let mut y_pre = vec![0.0; n];
    let mut d_row = vec![0.0; wrt.len()];
    let mut di_row = vec![0.0; wrt.len()];
    for k in 0..n {
        let r = RowState::new(&stand, out, run, k, line);
        for (d, v) in di_row.iter_mut().zip(&di) {
            *d = v[k];
        }
        y_pre[k] = r.sensitivities(&stand, &stands, &steps, &di_row, &mut d_row);
        for (s, d) in dy.iter_mut().zip(&d_row) {
            s[k] = *d;
        }
    }

    if effects.has(Effect::SensorLag) {
        let coef = lag_coefficients(run.t_s.unwrap_or(&[]), p.tau_m);
        for (s, d) in wrt.iter().zip(dy.iter_mut()) {
            let dtau = if *s == "tau_m" { 1.0 } else { 0.0 };
            first_order_lag_tangent(&y_pre, &coef, d, dtau);
        }
    }
    Ok(dy)
}

/// The difference step of parameter `sym`: relative to its value, or to a scale of
/// the run for a parameter at zero (laps, effect parameters at their nulls).
fn param_step(p: &Params, sym: &str, run: &StaticRun) -> Result<f64, SimError> {
    let v = p
        .get(sym)
        .ok_or_else(|| SimError::UnknownParameter(sym.to_string()))?;
    let dp = (run.supply_pressure_pa - run.tank_pressure_pa)
        .abs()
        .max(1.0);
    let k_max = [p.K_PA, p.K_AT, p.K_PB, p.K_BT, p.K_QS, p.K_QT]
        .into_iter()
        .fold(0.0_f64, |a, k| a.max(k.abs()));
    let q_ref = (k_max * p.x_max * dp.sqrt()).max(f64::MIN_POSITIVE);
    let scale = match sym {
        "x_PA" | "x_AT" | "x_PB" | "x_BT" | "x0S" | "x0T" => p.x_max,
        // the clearance flow is cubic in c_r: a step on its own scale (0.1 um at 0)
        "c_r" => 1e-7,
        "i_0" | "h" => p.x_max / p.k_x.abs().max(f64::MIN_POSITIVE),
        "kappa" => 1.0 / dp,
        "R_q" => dp / (q_ref * q_ref),
        "G_p" => q_ref / dp.sqrt(),
        "p_c0" | "p_num" => dp,
        _ => Params::default().get(sym).unwrap_or(0.0).abs(),
    };
    let scale = v.abs().max(scale);
    Ok(PARAM_STEP * if scale > 0.0 { scale } else { 1.0 })
}

/// The coil current per row before `hysteresis` (MODEL.md 1.1 steady state), as
/// [`simulate_static`] computes it.
fn raw_current(p: &Params, run: &StaticRun, n: usize) -> Vec<f64> {
    let raw = run.input.samples();
    (0..n)
        .map(|k| {
            let v = raw[if raw.len() == 1 { 0 } else { k }];
            match run.input {
                Input::Voltage(_) => steady_current(p, v),
                Input::Current(_) => v,
            }
        })
        .collect()
}

/// The derivative of the spool current per row with respect to one parameter (`moved`: the
/// parameters with it moved by `h`), through the coil and the play operator.
fn current_tangent(
    p: &Params,
    moved: &Params,
    h: f64,
    effects: EffectSet,
    run: &StaticRun,
    raw: &[f64],
    sym: &str,
) -> Vec<f64> {
    let n = raw.len();
    let up = raw_current(moved, run, n);
    let mut di: Vec<f64> = up.iter().zip(raw).map(|(a, b)| (a - b) / h).collect();
    if effects.has(Effect::Hysteresis) {
        let dh = if sym == "h" { 1.0 } else { 0.0 };
        play_operator_tangent(raw, p.h, &mut di, dh);
    }
    di
}

/// The stand at one parameter moved by `+step` (and by `-step` where central differences
/// are taken).
struct Moved<'a> {
    up: Stand<'a>,
    down: Option<Stand<'a>>,
}

/// One solved row and the branches its solution took.
struct RowState {
    i_a: f64,
    p_s: f64,
    dp: f64,
    sgn: f64,
    /// `(p_Sv, x, p_A, p_B)`; `p_B = 0` on a 3-way valve (its equation is `p_B = 0`).
    z: [f64; 4],
    ends: [Option<End>; 2],
    collapsed: bool,
    /// `supply_line_loss` is on (`p_Sv` moves with the parameters).
    line: bool,
}

impl RowState {
    fn new(stand: &Stand, out: &StaticOutput, run: &StaticRun, k: usize, line: bool) -> Self {
        let (p_s, dp) = row_conditions(run, k);
        let i_a = out.i_spool_a[k];
        let sgn = if stand.spool(i_a, 0.0) >= 0.0 {
            1.0
        } else {
            -1.0
        };
        let pb = out.pb_pa.as_ref().map_or(0.0, |v| v[k]);
        let (pv, x) = (out.ps_valve_pa[k], out.x_m[k]);
        let eqs = stand.port_equations(x, pv, dp, sgn);
        let ends = eqs.map(|eq| match stand.bracket(&eq, pv) {
            Some((lo, hi)) => classify(|pp| net_inflow(stand, &eq, pv, pp), lo, hi),
            None => None,
        });
        RowState {
            i_a,
            p_s,
            dp,
            sgn,
            z: [pv, x, out.pa_pa[k], pb],
            ends,
            // the line could not deliver the flow even at tank pressure (`Stand::row`)
            collapsed: pv == stand.p_t && p_s > stand.p_t,
            line,
        }
    }

    /// The residual `G(z)` and the measured channel `Y(z)` (before the sensor) of `stand` at
    /// current `i_a`, with this row's branches.
    fn residual(&self, stand: &Stand, i_a: f64, z: &[f64; 4]) -> ([f64; 4], f64) {
        let [pv, x, pa, pb] = *z;
        let pb_flow = if stand.four_way { pb } else { f64::NAN };
        let pt = stand.point_at(x, pv, self.dp, self.sgn, pa, pb_flow);
        // MODEL.md 4.2 supply_line_loss (Q_S clipped at 0: a pump takes no flow back)
        let g_pv = if self.collapsed {
            pv - stand.p_t
        } else {
            pv - self.p_s + stand.r_q * pt.q_s.max(0.0).powi(2)
        };
        let g_x = x - clamp_travel(stand.p, stand.spool(i_a, pt.dpv));
        let [ea, eb] = stand.port_equations(x, pv, self.dp, self.sgn);
        let g_a = port_residual(stand, &ea, self.ends[0], pv, pa, f64::NAN);
        let g_b = port_residual(stand, &eb, self.ends[1], pv, pb, pa);
        ([g_pv, g_x, g_a, g_b], pt.y)
    }

    /// The row's measured channel (before the sensor), and in `dy` its derivative with
    /// respect to each parameter: `stands[j]` = the stand at parameter `j` moved by
    /// `steps[j]` (`None`: the stand does not read it), `di[j]` = the derivative of this
    /// row's spool current.
    fn sensitivities(
        &self,
        stand: &Stand,
        stands: &[Option<Moved>],
        steps: &[f64],
        di: &[f64],
        dy: &mut [f64],
    ) -> f64 {
        let (g0, y) = self.residual(stand, self.i_a, &self.z);
        // steps: pressures relative to the pump pressure, opening to the travel limit
        let p_scale = (self.p_s - stand.p_t).abs().max(self.z[0].abs()).max(1.0);
        let h_z = [p_scale, stand.p.x_max.abs().max(1e-9), p_scale, p_scale].map(|s| REL_STEP * s);
        // A variable whose equation is `z_c = const` in every parameter (p_Sv without the line
        // loss or with the supply collapsed, the 3-way's p_B) has G_z row e_c and G_theta row 0:
        // its column does not reach dy, so it is taken as e_c without evaluating it.
        let live = [self.line && !self.collapsed, true, true, stand.four_way];
        let mut g_z = [[0.0; 4]; 4];
        let mut y_z = [0.0; 4];
        for c in 0..4 {
            if !live[c] {
                g_z[c][c] = 1.0;
                continue;
            }
            let (mut up, mut down) = (self.z, self.z);
            up[c] += h_z[c];
            down[c] -= h_z[c];
            let (gu, yu) = self.residual(stand, self.i_a, &up);
            let (gd, yd) = self.residual(stand, self.i_a, &down);
            for r in 0..4 {
                g_z[r][c] = (gu[r] - gd[r]) / (2.0 * h_z[c]);
            }
            y_z[c] = (yu - yd) / (2.0 * h_z[c]);
        }
        // the current's column, where some parameter moves the current
        let (mut g_i, mut y_i) = ([0.0; 4], 0.0);
        if di.iter().any(|d| *d != 0.0) {
            let h_i = REL_STEP * self.i_a.abs().max(1e-3);
            let (gu, yu) = self.residual(stand, self.i_a + h_i, &self.z);
            let (gd, yd) = self.residual(stand, self.i_a - h_i, &self.z);
            g_i = std::array::from_fn(|r| (gu[r] - gd[r]) / (2.0 * h_i));
            y_i = (yu - yd) / (2.0 * h_i);
        }
        // adjoint of the row: w = Y_z G_z^-1, then dy = Y_theta - w G_theta (+ the current's)
        let w = solve_transposed(g_z, y_z);
        let wg_i: f64 = (0..4).map(|r| w[r] * g_i[r]).sum();
        for j in 0..dy.len() {
            let mut d = (y_i - wg_i) * di[j];
            if let Some(moved) = &stands[j] {
                // forward differences from G(z*), Y(z*) unless the stand moved both ways
                let (gu, yu) = self.residual(&moved.up, self.i_a, &self.z);
                let ((gd, yd), h) = match &moved.down {
                    Some(down) => (self.residual(down, self.i_a, &self.z), 2.0 * steps[j]),
                    None => ((g0, y), steps[j]),
                };
                let wg: f64 = (0..4).map(|r| w[r] * (gu[r] - gd[r])).sum();
                d += (yu - yd - wg) / h;
            }
            dy[j] = d;
        }
        y
    }
}

/// The residual of one port equation at pressure `pp` (`pa`: port A's, for a port that
/// follows it), on the branch `end` the nominal solve took.
fn port_residual(stand: &Stand, eq: &PortEq, end: Option<End>, pv: f64, pp: f64, pa: f64) -> f64 {
    match (*eq, stand.bracket(eq, pv)) {
        (_, Some((lo, hi))) => match end {
            None => net_inflow(stand, eq, pv, pp),
            Some(End::Mid) => pp - 0.5 * (lo + hi),
            Some(End::Lo) => pp - lo,
            Some(End::Hi) => pp - hi,
        },
        (PortEq::Given(v), _) => pp - v,
        (PortEq::Follows { pl }, _) => pp - (pa - pl),
        // the 3-way valve's plugged B: the unknown is held at 0
        _ => pp,
    }
}

/// A node's inflow minus outflow at pressure `pp` (the `qin - qout` of [`Stand::bal`]).
fn net_inflow(stand: &Stand, eq: &PortEq, pv: f64, pp: f64) -> f64 {
    let (q_in, q_out) = stand.node_flows(eq, pv, pp, EdgeLaw::flow);
    q_in - q_out
}

/// `w` with `w A = b` (`A^T w = b`), by Gaussian elimination with partial pivoting on the
/// row-equilibrated system (the rows of `A` carry pressures, openings and flows). NaN where
/// `A` is singular.
fn solve_transposed(a: [[f64; 4]; 4], b: [f64; 4]) -> [f64; 4] {
    // A^T w = b with A's rows scaled by s_r: (S A)^T v = b, w = S v.
    let s: [f64; 4] = std::array::from_fn(|r| {
        let m = a[r].iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        if m > 0.0 {
            1.0 / m
        } else {
            f64::NAN
        }
    });
    let mut m: [[f64; 5]; 4] =
        std::array::from_fn(|i| std::array::from_fn(|j| if j < 4 { a[j][i] * s[j] } else { b[i] }));
    for col in 0..4 {
        let piv = (col..4)
            .max_by(|&x, &y| m[x][col].abs().total_cmp(&m[y][col].abs()))
            .unwrap_or(col);
        m.swap(col, piv);
        let d = m[col][col];
        if d == 0.0 || !d.is_finite() {
            return [f64::NAN; 4];
        }
        let pivot_row = m[col];
        for row in m.iter_mut().skip(col + 1) {
            let f = row[col] / d;
            for (v, p) in row.iter_mut().zip(&pivot_row).skip(col) {
                *v -= f * p;
            }
        }
    }
    let mut v = [0.0; 4];
    for r in (0..4).rev() {
        let t: f64 = (r + 1..4).map(|c| m[r][c] * v[c]).sum();
        v[r] = (m[r][4] - t) / m[r][r];
    }
    std::array::from_fn(|r| v[r] * s[r])
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests;
