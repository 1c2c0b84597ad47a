//! Pilot and whole-valve dynamics of the ER servovalve (MODEL.md 6.2, 6.3).
//!
//! Everything after the ER valves' static law is linear (the half-bridge second order `G_h`,
//! the fluid's electrical lag `G_C`, the spool and its displaced flow fed back through
//! `R_h + L_h s`). A sine field `e_b +- e_a sin(wt)` therefore gives control pressures whose
//! fundamental is the transfer function times the fundamental of the static law's periodic
//! output (a Hammerstein model), so the frequency response is evaluated exactly in the
//! frequency domain ([`frequency_response`]). [`simulate`] integrates the same equations in
//! time (steps, and the cross-check that both agree).

use super::stage::MainStage;
use super::{bridge_fields, ErLaw};
use crate::freqresp::{self, Fundamental};
use crate::{Params, SimError};
use std::f64::consts::PI;

/// A complex number, just enough for transfer functions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cx {
    pub re: f64,
    pub im: f64,
}

impl Cx {
    pub const ONE: Cx = Cx { re: 1.0, im: 0.0 };
    pub fn new(re: f64, im: f64) -> Self {
        Cx { re, im }
    }
    pub fn polar(r: f64, phi: f64) -> Self {
        Cx::new(r * phi.cos(), r * phi.sin())
    }
    pub fn abs(self) -> f64 {
        self.re.hypot(self.im)
    }
    pub fn arg(self) -> f64 {
        self.im.atan2(self.re)
    }
    pub fn scale(self, k: f64) -> Self {
        Cx::new(self.re * k, self.im * k)
    }
}

impl std::ops::Add for Cx {
    type Output = Cx;
    fn add(self, o: Cx) -> Cx {
        Cx::new(self.re + o.re, self.im + o.im)
    }
}
impl std::ops::Sub for Cx {
    type Output = Cx;
    fn sub(self, o: Cx) -> Cx {
        Cx::new(self.re - o.re, self.im - o.im)
    }
}
impl std::ops::Mul for Cx {
    type Output = Cx;
    fn mul(self, o: Cx) -> Cx {
        Cx::new(
            self.re * o.re - self.im * o.im,
            self.re * o.im + self.im * o.re,
        )
    }
}
impl std::ops::Div for Cx {
    type Output = Cx;
    fn div(self, o: Cx) -> Cx {
        let d = o.re * o.re + o.im * o.im;
        Cx::new(
            (self.re * o.re + self.im * o.im) / d,
            (self.im * o.re - self.re * o.im) / d,
        )
    }
}

/// The half-bridge constants (MODEL.md 6.2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pilot {
    pub r_h: f64,
    pub c_h: f64,
    pub l_h: f64,
    pub t_1: f64,
    /// `T_4 = T_2 T_3 / (T_2 + T_3 - T_1)` (MODEL.md 6.2, reading 10).
    pub t_4: f64,
}

impl Pilot {
    pub fn new(p: &Params) -> Result<Self, SimError> {
        let bad = |s: &str, v: f64| SimError::BadParameter {
            symbol: s.into(),
            value: v,
        };
        for (s, v) in [("R_h", p.R_h), ("C_h", p.C_h), ("L_h", p.L_h)] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(bad(s, v));
            }
        }
        for (s, v) in [("T_1", p.T_1), ("T_2", p.T_2), ("T_3", p.T_3)] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(bad(s, v));
            }
        }
        let den = p.T_2 + p.T_3 - p.T_1;
        if den <= 0.0 {
            return Err(bad("T_1", p.T_1));
        }
        Ok(Pilot {
            r_h: p.R_h,
            c_h: p.C_h,
            l_h: p.L_h,
            t_1: p.T_1,
            t_4: p.T_2 * p.T_3 / den,
        })
    }

    /// `G_h(s) = 1 / (L_h C_h s^2 + R_h C_h s + 1)` at `s = j w` (MODEL.md 6.2).
    pub fn g_h(&self, w: f64) -> Cx {
        Cx::ONE / Cx::new(1.0 - self.l_h * self.c_h * w * w, self.r_h * self.c_h * w)
    }

    /// `G_C(s) = (1 + T_4 s) / (1 + T_1 s)` at `s = j w`: the ER pressure follows the fluid's
    /// normalised capacitance (MODEL.md 6.2).
    pub fn g_c(&self, w: f64) -> Cx {
        Cx::new(1.0, self.t_4 * w) / Cx::new(1.0, self.t_1 * w)
    }

    /// Half-bridge natural frequency `1/sqrt(L_h C_h)` [rad/s].
    pub fn natural_frequency(&self) -> f64 {
        1.0 / (self.l_h * self.c_h).sqrt()
    }

    /// Half-bridge damping `R_h C_h w_h / 2`.
    pub fn damping_ratio(&self) -> f64 {
        0.5 * self.r_h * self.c_h * self.natural_frequency()
    }
}

/// What a frequency response measures (DATA-EXTENSIONS.md, `output`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErOutput {
    /// Control pressure of half-bridge A.
    PA,
    /// Control pressure difference `p_A - p_B`.
    Pd,
    /// Spool position.
    X,
}

/// Transfer functions at `w` from the ER pressure sources `(P_A, P_B)` to `p_A` and to
/// `p_d = p_A - p_B`, and from `p_d` to the stroke (MODEL.md 6.3; `stage = None`: spool fixed).
#[derive(Debug, Clone, Copy)]
struct Transfer {
    pa_from: (Cx, Cx),
    pd_from: (Cx, Cx),
    x_per_pd: Cx,
}

fn transfer(pilot: &Pilot, stage: Option<&MainStage>, w: f64) -> Transfer {
    let gp = pilot.g_c(w) * pilot.g_h(w);
    let Some(st) = stage else {
        return Transfer {
            pa_from: (gp, Cx::new(0.0, 0.0)),
            pd_from: (gp, gp.scale(-1.0)),
            x_per_pd: Cx::new(0.0, 0.0),
        };
    };
    // spool: x / p_d = A / (m s^2 + c_s s + c); displaced flow Q_x = A s x
    let x_per_pd = Cx::new(st.area_m2, 0.0)
        / Cx::new(st.stiffness_n_m - st.mass_kg * w * w, st.damping_ns_m * w);
    let qx_per_pd = Cx::new(0.0, st.area_m2 * w) * x_per_pd;
    // p_A = G_p P_A - G_h (R_h + L_h s) Q_x, p_B = G_p P_B + G_h (R_h + L_h s) Q_x
    let fb = pilot.g_h(w) * Cx::new(pilot.r_h, pilot.l_h * w) * qx_per_pd;
    let den = Cx::ONE + fb.scale(2.0);
    let pd_a = gp / den;
    let pd_b = gp.scale(-1.0) / den;
    Transfer {
        pa_from: (gp - fb * pd_a, Cx::new(0.0, 0.0) - fb * pd_b),
        pd_from: (pd_a, pd_b),
        x_per_pd,
    }
}

/// A sine test of the ER valve: fields `e_b +- e_amp sin(2 pi f t)`, half-bridge flow `Q_0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SineTest {
    pub q0_m3s: f64,
    pub e_bias_kvmm: f64,
    pub e_amp_kvmm: f64,
    pub supply_pressure_pa: f64,
    /// `true`: the spool is held (pilot alone, seed Fig. 7).
    pub spool_fixed: bool,
    pub output: ErOutput,
}

/// Samples of one period of the static law's output used for its fundamental.
const LAW_SAMPLES: usize = 1024;

/// The fundamentals of the ER pressure sources `P_A(t)`, `P_B(t)` (one period of the static
/// law driven by the sine, frequency-independent), as phasors against `sin`.
fn source_phasors(law: &ErLaw, t: &SineTest) -> (Cx, Cx) {
    let n = LAW_SAMPLES;
    let th: Vec<f64> = (0..=n).map(|k| k as f64 / n as f64).collect();
    let side = |sign: f64| -> Cx {
        let y: Vec<f64> = th
            .iter()
            .map(|&s| {
                let ea = t.e_amp_kvmm * (2.0 * PI * s).sin();
                let (fa, fb) = bridge_fields(t.e_bias_kvmm, ea);
                law.dp(t.q0_m3s, if sign > 0.0 { fa } else { fb })
            })
            .collect();
        let f = freqresp::fundamental(&th, &y, 1.0);
        Cx::polar(f.amplitude, f.phase_rad)
    };
    (side(1.0), side(-1.0))
}

/// The output fundamentals of sine test `test` at `f_hz` (MODEL.md 6.2-6.3), exact for the
/// model (see the module doc).
pub fn fundamentals(
    p: &Params,
    law: &ErLaw,
    test: &SineTest,
    f_hz: &[f64],
) -> Result<Vec<Fundamental>, SimError> {
    if !(test.q0_m3s > 0.0 && test.q0_m3s.is_finite()) {
        return Err(SimError::InvalidInput(format!(
            "half-bridge flow Q_0 = {} m^3/s must be positive",
            test.q0_m3s
        )));
    }
    if !(test.e_amp_kvmm > 0.0 && test.e_amp_kvmm.is_finite() && test.e_bias_kvmm.is_finite()) {
        return Err(SimError::InvalidInput(
            "the field amplitude must be positive and the bias finite".into(),
        ));
    }
    if let Some(f) = f_hz.iter().find(|f| !(**f > 0.0 && f.is_finite())) {
        return Err(SimError::InvalidInput(format!(
            "test frequency {f} Hz must be positive"
        )));
    }
    let pilot = Pilot::new(p)?;
    let stage = if test.spool_fixed {
        None
    } else {
        Some(MainStage::new(p, test.supply_pressure_pa)?)
    };
    let (ca, cb) = source_phasors(law, test);
    Ok(f_hz
        .iter()
        .map(|&f| {
            let tr = transfer(&pilot, stage.as_ref(), 2.0 * PI * f);
            let pd = tr.pd_from.0 * ca + tr.pd_from.1 * cb;
            let y = match test.output {
                ErOutput::PA => tr.pa_from.0 * ca + tr.pa_from.1 * cb,
                ErOutput::Pd => pd,
                ErOutput::X => tr.x_per_pd * pd,
            };
            Fundamental {
                amplitude: y.abs(),
                phase_rad: y.arg(),
            }
        })
        .collect())
}

/// DATA.md `frequency_response` rows of `test`: `amplitude_dB` relative to the response at
/// `reference_hz`, `phase_deg` against the field sine, unwrapped from the lowest frequency.
pub fn frequency_response(
    p: &Params,
    law: &ErLaw,
    test: &SineTest,
    f_hz: &[f64],
    reference_hz: f64,
) -> Result<(Vec<f64>, Vec<f64>), SimError> {
    let fund = fundamentals(p, law, test, f_hz)?;
    let reference = fundamentals(p, law, test, &[reference_hz])?[0];
    if reference.amplitude == 0.0 {
        return Err(SimError::InvalidInput(
            "the output does not respond to this drive (zero amplitude at the reference)".into(),
        ));
    }
    Ok(freqresp::bode_rows(&fund, reference))
}

/// Time-domain traces of the ER valve (MODEL.md 6.2-6.3) at the sample times.
#[derive(Debug, Clone, PartialEq)]
pub struct ErTraces {
    pub pa_pa: Vec<f64>,
    pub pb_pa: Vec<f64>,
    pub x_m: Vec<f64>,
    /// Flows through the lower ER valves of half-bridges A and B [m^3/s].
    pub q_lower_a_m3s: Vec<f64>,
    pub q_lower_b_m3s: Vec<f64>,
}

/// A time-domain drive: the fields `e_b(t) +- e_a(t)` sampled at `t_s` (linear between
/// samples) and the half-bridge flow `Q_0`.
#[derive(Debug, Clone, Copy)]
pub struct TimeRun<'a> {
    pub q0_m3s: f64,
    pub t_s: &'a [f64],
    pub e_b: &'a [f64],
    pub e_a: &'a [f64],
    /// RK4 steps per sample interval.
    pub substeps: usize,
}

/// Integrates the half-bridges and the spool (RK4) from the static equilibrium at the first
/// sample. `stage = None`: spool fixed.
pub fn simulate(
    p: &Params,
    law: &ErLaw,
    stage: Option<&MainStage>,
    run: &TimeRun,
) -> Result<ErTraces, SimError> {
    let (q0_m3s, t_s, e_b, e_a) = (run.q0_m3s, run.t_s, run.e_b, run.e_a);
    let n = t_s.len();
    if n == 0 || e_b.len() != n || e_a.len() != n {
        return Err(SimError::InvalidInput(
            "t_s and the field columns must have the same, non-zero length".into(),
        ));
    }
    let pilot = Pilot::new(p)?;
    let k4 = pilot.t_4 / pilot.t_1.max(f64::MIN_POSITIVE);
    let sources = |k: usize, s: f64| {
        let eb = e_b[k] + s * (e_b[(k + 1).min(n - 1)] - e_b[k]);
        let ea = e_a[k] + s * (e_a[(k + 1).min(n - 1)] - e_a[k]);
        let (fa, fb) = bridge_fields(eb, ea);
        (law.dp(q0_m3s, fa), law.dp(q0_m3s, fb))
    };
    // state: G_C filter states wA, wB; pressures pA, pB; lower-valve flows QA, QB; x, v
    let rhs = |y: &[f64; 8], src: (f64, f64)| -> [f64; 8] {
        let per = |w: f64, src: f64| {
            if pilot.t_1 > 0.0 {
                ((src - w) / pilot.t_1, w + k4 * (src - w))
            } else {
                (0.0, src)
            }
        };
        let (dwa, pera) = per(y[0], src.0);
        let (dwb, perb) = per(y[1], src.1);
        let (qx, acc) = match stage {
            Some(st) => (
                st.area_m2 * y[7],
                (st.control_force(y[2] - y[3]) - st.damping_ns_m * y[7] - st.stiffness_n_m * y[6])
                    / st.mass_kg,
            ),
            None => (0.0, 0.0),
        };
        [
            dwa,
            dwb,
            (q0_m3s - y[4] - qx) / pilot.c_h,
            (q0_m3s - y[5] + qx) / pilot.c_h,
            (y[2] - pera - pilot.r_h * (y[4] - q0_m3s)) / pilot.l_h,
            (y[3] - perb - pilot.r_h * (y[5] - q0_m3s)) / pilot.l_h,
            y[7],
            acc,
        ]
    };
    let (sa, sb) = sources(0, 0.0);
    let x0 = stage.map_or(0.0, |st| st.stroke(sa - sb));
    let mut y = [sa, sb, sa, sb, q0_m3s, q0_m3s, x0, 0.0];
    let mut out = ErTraces {
        pa_pa: vec![sa],
        pb_pa: vec![sb],
        x_m: vec![x0],
        q_lower_a_m3s: vec![q0_m3s],
        q_lower_b_m3s: vec![q0_m3s],
    };
    let m = run.substeps.max(1);
    for k in 0..n - 1 {
        let h = (t_s[k + 1] - t_s[k]) / m as f64;
        for j in 0..m {
            let s0 = j as f64 / m as f64;
            let sh = (j as f64 + 0.5) / m as f64;
            let s1 = (j as f64 + 1.0) / m as f64;
            let add = |a: &[f64; 8], d: &[f64; 8], f: f64| std::array::from_fn(|i| a[i] + f * d[i]);
            let k1 = rhs(&y, sources(k, s0));
            let k2 = rhs(&add(&y, &k1, 0.5 * h), sources(k, sh));
            let k3 = rhs(&add(&y, &k2, 0.5 * h), sources(k, sh));
            let k4s = rhs(&add(&y, &k3, h), sources(k, s1));
            for i in 0..8 {
                y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4s[i]);
            }
        }
        if y.iter().any(|v| !v.is_finite()) {
            return Err(SimError::Integration {
                t_s: t_s[k + 1],
                reason: "non-finite state".into(),
            });
        }
        out.pa_pa.push(y[2]);
        out.pb_pa.push(y[3]);
        out.x_m.push(y[6]);
        out.q_lower_a_m3s.push(y[4]);
        out.q_lower_b_m3s.push(y[5]);
    }
    Ok(out)
}
