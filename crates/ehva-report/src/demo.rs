//! A sample report with every figure kind, on synthetic data (no physics crate involved: the
//! curves are closed-form stand-ins of the right shape and size). Used by the `gallery`
//! example and the browser test; not a model of anything.

use crate::figures::*;
use crate::html::HtmlReport;
use crate::series::{Color, Series, SeriesStyle};
use crate::smooth::{default_window_s, smooth_derivatives};
use crate::table::{Cell, ParameterRow, Table};
use crate::units::{Axis, PressureUnit, Unit};
use crate::ReportError;

/// Deterministic noise (splitmix64, sum of 12 uniforms ~ standard normal).
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        (0..12).map(|_| self.uniform()).sum::<f64>() - 6.0
    }
}

fn lin(a: f64, b: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| a + (b - a) * i as f64 / (n - 1) as f64)
        .collect()
}

/// Smooth step from 0 to 1 over [t0, t0 + d] (cosine ramp).
fn ramp(t: f64, t0: f64, d: f64) -> f64 {
    if t <= t0 {
        0.0
    } else if t >= t0 + d {
        1.0
    } else {
        0.5 - 0.5 * (std::f64::consts::PI * (t - t0) / d).cos()
    }
}

/// Lift-like trace [m]: opens from 4.5 ms over 3.5 ms to 8 mm, closes from 14 ms over
/// `close_s`, with a small seating bounce when fast.
fn lift(t: f64, close_s: f64, lag: f64) -> f64 {
    let t = t - lag;
    let open = 8e-3 * ramp(t, 4.5e-3, 3.5e-3);
    let close = ramp(t, 14e-3, close_s);
    let y = open * (1.0 - close);
    let bounce = if close_s < 5e-3 && t > 14e-3 + close_s {
        let tb = t - 14e-3 - close_s;
        1.5e-4 * (tb / 0.6e-3 * std::f64::consts::PI).sin().max(0.0) * (-tb / 1e-3).exp()
    } else {
        0.0
    };
    y + bounce
}

fn flow_q(i_a: f64, p_pa: f64, lap_m: f64, k: f64) -> f64 {
    // q = K_Q max(x - lap, 0) sqrt(dp), x = k_x i saturated at 0.25 mm
    let x = (2.5e-3 * i_a).clamp(-2.5e-4, 2.5e-4);
    k * (x - lap_m).max(0.0) * p_pa.sqrt()
}

/// The sample report: every figure kind, tables, key values. Sections in page order; the
/// noise generator runs through them in that order.
pub fn sample_report() -> Result<HtmlReport, ReportError> {
    let mut rng = Noise(20240601);
    let mut r = HtmlReport::new("ehva report gallery: synthetic study");
    summary(&mut r);
    flow_section(&mut r, &mut rng)?;
    let residual_series = lift_section(&mut r, &mut rng)?;
    residual_section(&mut r, &mut rng, residual_series)?;
    let blocked = diagnosis_section(&mut r, &mut rng)?;
    parameter_section(&mut r)?;
    four_way_section(&mut r, &mut rng, blocked)?;
    r.section("Reproduce");
    r.preformatted("cargo run -p ehva-report --example gallery -- reports/gallery");
    Ok(r)
}

fn summary(r: &mut HtmlReport) {
    r.subtitle(
        "Every figure kind of ehva-report on synthetic data (closed-form stand-ins, no fit)",
    );
    r.section("Summary");
    r.key_values([
        ("dataset", "gallery (synthetic)".to_string()),
        (
            "runs",
            "8 lift traces, 10 flow sweeps, 3 four-way stands".to_string(),
        ),
        ("cost (baseline)", "1.842e3".to_string()),
        ("cost (extended)", "1.104e3".to_string()),
        ("selected effect", "clearance_leakage".to_string()),
    ]);
    r.paragraph(
        "Figures follow seed 000: flow characteristics per supply pressure (Fig. 6), \
         lift, velocity and acceleration against time with simulation against experiment \
         (Fig. 7/8). All axes carry engineering units; legends name every line.",
    );
}

/// Seed 000 Fig. 6.
fn flow_section(r: &mut HtmlReport, rng: &mut Noise) -> Result<(), ReportError> {
    r.section("Flow characteristics");
    let mut fc = FlowCharacteristics {
        title: "No-load flow characteristics, 3-way use".into(),
        input: InputSignal::Current,
        pressure_unit: PressureUnit::MPa,
        ..Default::default()
    };
    for p in [2e6, 3e6, 4e6, 5e6, 6e6] {
        let im = lin(0.0, 0.1, 61);
        let model_i = lin(0.0, 0.1, 201);
        let k = 6.1e-4;
        fc.inflow.model.push(FlowCurve {
            supply_pressure_pa: p,
            input: model_i.clone(),
            q_m3_s: model_i.iter().map(|&i| flow_q(i, p, 1.0e-5, k)).collect(),
        });
        fc.inflow.measured.push(FlowCurve {
            supply_pressure_pa: p,
            input: im.clone(),
            q_m3_s: im
                .iter()
                .map(|&i| flow_q(i, p, 1.2e-5, k * 0.98) + 2e-6 * rng.normal() + 1.5e-6)
                .collect(),
        });
        fc.outflow.model.push(FlowCurve {
            supply_pressure_pa: p,
            input: model_i.iter().map(|i| -i).collect(),
            q_m3_s: model_i
                .iter()
                .map(|&i| flow_q(i, p, 0.8e-5, k * 1.05))
                .collect(),
        });
        fc.outflow.measured.push(FlowCurve {
            supply_pressure_pa: p,
            input: im.iter().map(|i| -i).collect(),
            q_m3_s: im
                .iter()
                .map(|&i| flow_q(i, p, 0.9e-5, k * 1.03) + 2e-6 * rng.normal() + 1.5e-6)
                .collect(),
        });
    }
    r.figure(
        "flow-characteristics",
        "No-load flow characteristics of the servovalve: a) outflow A→T, b) inflow P→A; markers measured, lines model, one colour per supply pressure (seed 000 Fig. 6).",
        flow_characteristics(&fc)?,
    )?;
    Ok(())
}

/// Seed 000 Fig. 7/8; returns the residuals of its cases for the residual section.
fn lift_section(r: &mut HtmlReport, rng: &mut Noise) -> Result<Vec<ResidualSeries>, ReportError> {
    r.section("Lift traces");
    let fs = 50e3;
    let t = lin(0.0, 0.06, (0.06 * fs) as usize + 1);
    let window = default_window_s(&t);
    let mut cases = Vec::new();
    let mut residual_series = Vec::new();
    for (title, close) in [
        ("return opening = overlap", 30e-3),
        ("full return opening", 3e-3),
    ] {
        let sim_y: Vec<f64> = t.iter().map(|&t| lift(t, close, 0.0)).collect();
        let (_, sv, sa) = smooth_derivatives(&t, &sim_y, 0.1e-3)?;
        let exp_y: Vec<f64> = t
            .iter()
            .map(|&t| lift(t, close * 1.04, 0.15e-3) + 5e-6 * rng.normal())
            .collect();
        residual_series.push(ResidualSeries {
            label: title.to_string(),
            x: t.clone(),
            residual: exp_y.iter().zip(&sim_y).map(|(a, b)| a - b).collect(),
        });
        cases.push(LiftCase {
            title: title.to_string(),
            traces: vec![
                KinematicTrace::from_lift(
                    "experiment",
                    TraceSource::Experiment,
                    t.clone(),
                    exp_y,
                    window,
                )?,
                KinematicTrace::new(
                    "simulation",
                    TraceSource::Simulation,
                    t.clone(),
                    sim_y,
                    sv,
                    sa,
                ),
            ],
        });
    }
    let lk = LiftKinematics {
        title: "Valve lift, velocity and acceleration at 10 MPa: simulation against experiment"
            .into(),
        cases,
        note: format!(
            "measured v and a: local cubic fit over {} ms",
            crate::ticks::format_sig(window * 1e3, 2)
        ),
    };
    r.figure(
        "lift-kinematics",
        "Valve displacement, velocity and acceleration: a) return opening equal to the spool overlap, b) full opening of the return edge (seed 000 Fig. 7/8). Measured velocity and acceleration from the measured lift by the smoothing differentiator.",
        lift_kinematics(&lk)?,
    )?;
    Ok(residual_series)
}

/// The lift residuals plus one long record as real data have (50k samples).
fn residual_section(
    r: &mut HtmlReport,
    rng: &mut Noise,
    mut residual_series: Vec<ResidualSeries>,
) -> Result<(), ReportError> {
    r.section("Residuals");
    let n_long = 50_000;
    let mut e = 0.0;
    let long: Vec<f64> = (0..n_long)
        .map(|_| {
            e = 0.6 * e + 2e-6 * rng.normal();
            e
        })
        .collect();
    residual_series.push(ResidualSeries {
        label: "long record".into(),
        x: (0..n_long).map(|k| k as f64 * 2e-5).collect(),
        residual: long,
    });
    let rp = ResidualPlot {
        title: "Lift residuals (experiment − simulation) and their whiteness".into(),
        x: Axis::time_ms(),
        residual: Axis::new("lift residual", Unit::um()),
        series: residual_series,
        max_lag: 40,
    };
    r.figure(
        "residuals",
        "Residuals against time and their autocorrelation; the band is ±1.96/√n, where white residuals stay 95 % of the time.",
        residuals(&rp)?,
    )?;
    Ok(())
}

/// The blocked-load curves the diagnosis section shows and the 4-way section reuses.
struct BlockedLoad {
    /// Current, A.
    i: Vec<f64>,
    /// Measured load pressure, Pa.
    measured: Vec<f64>,
    /// Extended model, Pa.
    extended: Vec<f64>,
}

/// The baseline with ideal positive-lap edges: a pressure jump at null, Pa.
fn ideal_lap_pressure(i: &[f64]) -> Vec<f64> {
    i.iter()
        .map(|&i| 1.0e7 * (i / 1e-5).clamp(-1.0, 1.0))
        .collect()
}

fn diagnosis_section(r: &mut HtmlReport, rng: &mut Noise) -> Result<BlockedLoad, ReportError> {
    r.section("Diagnosis");
    let cr = CandidateRanking {
        title: "Candidate effects ranked by ΔAIC against the baseline".into(),
        score: Axis::new("ΔAIC = AIC(baseline) − AIC(candidate)", Unit::none()),
        candidates: [
            ("clearance_leakage", 212.0, true),
            ("laminar_transition", 41.5, false),
            ("flow_force", 12.2, false),
            ("hysteresis", 4.1, false),
            ("supply_line_loss", -1.8, false),
            ("sensor_lag", -2.0, false),
            ("pilot_flow", f64::NAN, false),
        ]
        .iter()
        .map(|&(n, s, sel)| Candidate {
            name: n.into(),
            score: s,
            selected: sel,
        })
        .collect(),
        threshold: Some(10.0),
        threshold_label: "significance: ΔAIC = 10".into(),
    };
    r.figure(
        "candidate-ranking",
        "Candidate ranking of the diagnosis: bars are the AIC improvement of adding each effect alone; the dashed line is the significance threshold.",
        candidate_ranking(&cr)?,
    )?;
    r.note("pilot_flow was not scored: its fit did not converge within the iteration limit.");

    let i = lin(-0.02, 0.02, 401);
    let pl_model = |i: f64, leak: f64| 2.0e7 * (i / (0.004 + leak)).tanh() * 0.5;
    let measured: Vec<f64> = i
        .iter()
        .map(|&i| pl_model(i, 0.0012) + 4e4 * rng.normal())
        .collect();
    let extended: Vec<f64> = i.iter().map(|&i| pl_model(i, 0.0011)).collect();
    let mc = ModelComparison {
        title: "Blocked-load pressure: baseline against the extended model".into(),
        x: Axis::current_ma(),
        y: Axis::new("load pressure p_L", Unit::bar()),
        x_values: i.clone(),
        measured: measured.clone(),
        baseline: ideal_lap_pressure(&i),
        extended: extended.clone(),
        baseline_label: "baseline".into(),
        extended_label: "+ clearance_leakage".into(),
        measured_style: SeriesStyle::Points,
    };
    r.figure(
        "baseline-vs-extended",
        "The baseline with ideal positive-lap edges jumps at null; with clearance leakage the pressure gain is finite, as measured.",
        baseline_vs_extended(&mc)?,
    )?;
    Ok(BlockedLoad {
        i,
        measured,
        extended,
    })
}

/// A parameter row without flags.
fn param(
    symbol: &str,
    value: f64,
    unit: &str,
    stderr: Option<f64>,
    ci95: (f64, f64),
) -> ParameterRow {
    ParameterRow {
        symbol: symbol.into(),
        value,
        unit: unit.into(),
        stderr,
        ci95: Some(ci95),
        flags: vec![],
    }
}

/// The parameter table, the correlation matrix and the profile likelihoods.
fn parameter_section(r: &mut HtmlReport) -> Result<(), ReportError> {
    r.section("Parameters");
    let flow_unit = "m^2/(s Pa^0.5)";
    let mut kappa = param("kappa", 0.0, "1/Pa", None, (0.0, 3.1e-9));
    kappa.flags.push("at_bound".into());
    let rows = vec![
        param("K_QS", 6.02e-4, flow_unit, Some(4.1e-6), (5.94e-4, 6.10e-4)),
        param("K_QT", 6.31e-4, flow_unit, Some(5.0e-6), (6.21e-4, 6.41e-4)),
        param("x0S", 1.18e-5, "m", Some(3.0e-7), (1.12e-5, 1.24e-5)),
        param("x0T", 9.1e-6, "m", Some(3.3e-7), (8.45e-6, 9.75e-6)),
        param("c_r", 2.9e-6, "m", Some(2.0e-7), (2.5e-6, 3.3e-6)),
        kappa,
    ];
    r.parameter_table(&rows);
    let names: Vec<String> = rows.iter().map(|r| r.symbol.clone()).collect();
    let c = [
        [1.0, 0.31, 0.96, 0.12, -0.42, 0.05],
        [0.31, 1.0, 0.28, 0.95, -0.2, 0.02],
        [0.96, 0.28, 1.0, 0.1, -0.51, 0.07],
        [0.12, 0.95, 0.1, 1.0, -0.15, 0.0],
        [-0.42, -0.2, -0.51, -0.15, 1.0, -0.66],
        [0.05, 0.02, 0.07, 0.0, -0.66, 1.0],
    ];
    let cm = CorrelationMatrix {
        title: "Parameter correlation".into(),
        names: names.clone(),
        values: c.iter().map(|r| r.to_vec()).collect(),
    };
    r.figure(
        "correlation",
        "Correlation of the estimates (from the Gauss-Newton covariance); each flow coefficient is strongly tied to its lap.",
        correlation_matrix(&cm)?,
    )?;
    let pp = ProfilePlot {
        title: "Profile likelihoods".into(),
        profiles: vec![
            profile("K_QS", Unit::si("m²/(s√Pa)"), 6.02e-4, 4.1e-6, 0.05, false),
            profile("x0S", Unit::um(), 1.18e-5, 3.0e-7, -0.08, false),
            profile("c_r", Unit::um(), 2.9e-6, 2.0e-7, 0.1, false),
            profile("kappa", Unit::si("1/Pa"), 1.0e-9, 1.0e-9, 0.0, true),
        ],
        threshold: 1.92,
        cost_label: "Δ cost = ½ Δχ²".into(),
    };
    r.figure(
        "profiles",
        "Profile likelihoods: each parameter fixed on a grid, the others refitted; the 95 % interval is where the cost rises by less than 1.92 (χ²₁/2). An open end means the data do not bound that side.",
        profile_likelihood(&pp)?,
    )?;
    Ok(())
}

/// A skewed parabola of a profile around `est`, flat on the right when `open_right`.
fn profile(sym: &str, unit: Unit, est: f64, se: f64, skew: f64, open_right: bool) -> Profile {
    let v = lin(est - 4.0 * se, est + 4.0 * se, 41);
    let cost: Vec<f64> = v
        .iter()
        .map(|&x| {
            let z = (x - est) / se;
            let z = if open_right && z > 0.0 { z * 0.15 } else { z };
            0.5 * z * z * (1.0 + skew * z) + 920.0
        })
        .collect();
    Profile {
        symbol: sym.into(),
        unit,
        values: v,
        cost,
        estimate: Some(est),
    }
}

/// Pressure gain, internal leakage and the residual summary table.
fn four_way_section(
    r: &mut HtmlReport,
    rng: &mut Noise,
    blocked: BlockedLoad,
) -> Result<(), ReportError> {
    r.section("Four-way static curves");
    let BlockedLoad {
        i,
        measured,
        extended,
    } = blocked;
    let pg = vec![
        Series::points("measured", i.clone(), measured).with_color(Color::MEASURED),
        Series::dashed("baseline", i.clone(), ideal_lap_pressure(&i)).with_color(Color::Palette(1)),
        Series::line("+ clearance_leakage", i.clone(), extended).with_color(Color::Palette(0)),
    ];
    r.figure(
        "pressure-gain",
        "Pressure gain: load pressure against current with both load ports blocked, supply 10 MPa.",
        pressure_gain("Pressure gain, 4-way, 10 MPa", &pg, PressureUnit::Bar)?,
    )?;
    let leak_model = |i: f64| 1.1e-5 / (1.0 + (i / 0.0025).powi(2)) + 1.5e-6;
    let leak_meas: Vec<f64> = i
        .iter()
        .map(|&i| leak_model(i) * 1.03 + 1e-7 * rng.normal())
        .collect();
    let lk = vec![
        Series::points("measured", i.clone(), leak_meas).with_color(Color::MEASURED),
        Series::line(
            "+ clearance_leakage",
            i.clone(),
            i.iter().map(|&i| leak_model(i)).collect(),
        )
        .with_color(Color::Palette(0)),
        Series::line(
            "+ clearance_leakage + pilot_flow",
            i.clone(),
            i.iter().map(|&i| leak_model(i) + 2e-7).collect(),
        )
        .with_color(Color::Palette(2)),
    ];
    r.figure(
        "leakage",
        "Internal leakage with the load ports blocked: the null peak is the clearance flow of the lapped lands.",
        leakage("Internal leakage, 4-way, 10 MPa", &lk)?,
    )?;
    r.table(
        Table::new(&["stand", "runs", "points", "RMS residual", "unit"])
            .with_caption("Residual summary per stand")
            .row(vec![
                Cell::text("no_load_flow"),
                Cell::number(10.0),
                Cell::number(610.0),
                Cell::number(0.118),
                Cell::text("L/min"),
            ])
            .row(vec![
                Cell::text("blocked_load_pressure"),
                Cell::number(1.0),
                Cell::number(401.0),
                Cell::number(0.41),
                Cell::text("bar"),
            ])
            .row(vec![
                Cell::text("lift_trace"),
                Cell::number(2.0),
                Cell::number(6002.0),
                Cell::number(42.0),
                Cell::text("µm"),
            ]),
    );
    Ok(())
}
