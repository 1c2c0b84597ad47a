use super::*;
use crate::plot::{Figure, Panel};
use crate::series::{Band, Color, RefLine, Series, SeriesStyle};
use crate::smooth::smooth_derivatives;
use crate::ticks::format_sig;
use crate::units::{Axis, PressureUnit, Unit};
use crate::ReportError;
use std::collections::HashMap;

/// What a minimal XML checker found in an SVG document.
#[derive(Debug, Default)]
pub(crate) struct SvgStats {
    pub elements: HashMap<String, usize>,
    pub texts: Vec<String>,
    pub width: f64,
    pub height: f64,
}

impl SvgStats {
    fn count(&self, tag: &str) -> usize {
        self.elements.get(tag).copied().unwrap_or(0)
    }
    fn has_text(&self, t: &str) -> bool {
        self.texts.iter().any(|x| x == t)
    }
    fn has_text_containing(&self, t: &str) -> bool {
        self.texts.iter().any(|x| x.contains(t))
    }
}

fn unescape(s: &str) -> String {
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&apos;", "'")
        .replace("&#39;", "'")
        .replace("&amp;", "&")
}

/// Well-formedness check: every tag closes in order, attributes are quoted, entities are
/// known, one root `<svg>` with a size. Panics with the offending position.
pub(crate) fn check_svg(svg: &str) -> SvgStats {
    let mut st = SvgStats::default();
    let mut stack: Vec<String> = Vec::new();
    let b = svg.as_bytes();
    let mut i = 0;
    let mut text_buf = String::new();
    let mut roots = 0;
    while i < b.len() {
        if b[i] == b'<' {
            let end = svg[i..]
                .find('>')
                .map(|e| i + e)
                .unwrap_or_else(|| panic!("unclosed tag at {i}"));
            let tag = &svg[i + 1..end];
            if let Some(name) = tag.strip_prefix('/') {
                let open = stack
                    .pop()
                    .unwrap_or_else(|| panic!("stray </{name}> at {i}"));
                assert_eq!(open, name.trim(), "mismatched close at {i}");
                if name.trim() == "text" || name.trim() == "title" {
                    st.texts.push(unescape(text_buf.trim()));
                }
                text_buf.clear();
            } else {
                let self_closing = tag.ends_with('/');
                let body = tag.trim_end_matches('/');
                let name: String = body.chars().take_while(|c| !c.is_whitespace()).collect();
                assert!(
                    !name.is_empty() && name.chars().all(|c| c.is_ascii_alphanumeric()),
                    "bad tag '{name}' at {i}"
                );
                // attributes: name="value" pairs
                let mut rest = body[name.len()..].trim();
                let mut attrs = HashMap::new();
                while !rest.is_empty() {
                    let eq = rest
                        .find('=')
                        .unwrap_or_else(|| panic!("attribute without value at {i}: {rest}"));
                    let key = rest[..eq].trim();
                    assert!(
                        key.chars()
                            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == ':'),
                        "bad attribute '{key}'"
                    );
                    let after = &rest[eq + 1..];
                    assert!(after.starts_with('"'), "unquoted attribute {key} at {i}");
                    let close = after[1..]
                        .find('"')
                        .unwrap_or_else(|| panic!("unterminated attribute at {i}"));
                    let value = &after[1..1 + close];
                    assert!(!value.contains('<'), "raw < in attribute at {i}");
                    attrs.insert(key.to_string(), value.to_string());
                    rest = after[close + 2..].trim();
                }
                if name == "svg" {
                    roots += 1;
                    if stack.is_empty() {
                        st.width = attrs
                            .get("width")
                            .and_then(|w| w.parse().ok())
                            .unwrap_or(0.0);
                        st.height = attrs
                            .get("height")
                            .and_then(|w| w.parse().ok())
                            .unwrap_or(0.0);
                    }
                }
                *st.elements.entry(name.clone()).or_default() += 1;
                if !self_closing {
                    stack.push(name);
                }
                text_buf.clear();
            }
            i = end + 1;
        } else {
            let next = svg[i..].find('<').map(|e| i + e).unwrap_or(b.len());
            let chunk = &svg[i..next];
            // entities must be known
            let mut k = 0;
            while let Some(a) = chunk[k..].find('&') {
                let s = &chunk[k + a..];
                assert!(
                    ["&lt;", "&gt;", "&amp;", "&quot;", "&apos;", "&#39;"]
                        .iter()
                        .any(|e| s.starts_with(e)),
                    "unknown entity at {}",
                    i + k + a
                );
                k += a + 1;
            }
            text_buf.push_str(chunk);
            i = next;
        }
    }
    assert!(stack.is_empty(), "unclosed elements: {stack:?}");
    assert!(
        roots >= 1 && svg.trim_start().starts_with("<svg"),
        "no <svg> root"
    );
    assert!(st.width > 0.0 && st.height > 0.0, "svg without size");
    st
}

/// Checks common to every figure; returns the stats.
fn common(svg: &str) -> SvgStats {
    assert!(!svg.contains("NaN"), "NaN in the SVG");
    assert!(!svg.contains("inf\""), "inf in an attribute");
    assert!(svg.len() < 300_000, "SVG too large: {} bytes", svg.len());
    let st = check_svg(svg);
    assert!(st.count("text") > 0);
    st
}

fn lin(a: f64, b: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| a + (b - a) * i as f64 / (n - 1).max(1) as f64)
        .collect()
}

/// Tick labels along one axis parse as numbers.
fn numeric_texts(st: &SvgStats) -> usize {
    st.texts.iter().filter(|t| t.parse::<f64>().is_ok()).count()
}

pub(crate) fn sample_flow() -> FlowCharacteristics {
    let mut fc = FlowCharacteristics {
        title: "Flow characteristics".into(),
        input: InputSignal::Current,
        pressure_unit: PressureUnit::MPa,
        ..Default::default()
    };
    for p in [2e6f64, 4e6, 6e6] {
        let i = lin(0.0, 0.1, 41);
        let q = |i: f64| 1.2e-8 * (i * 1e3 - 8.0).max(0.0) * 2.5e-3 * p.sqrt() * 0.4;
        let qi: Vec<f64> = i.iter().map(|&i| q(i)).collect();
        let im: Vec<f64> = i.iter().map(|v| v + 0.0005).collect();
        let qm: Vec<f64> = qi
            .iter()
            .enumerate()
            .map(|(k, v)| v * (1.0 + 0.03 * ((k % 5) as f64 - 2.0) / 2.0))
            .collect();
        fc.inflow.model.push(FlowCurve {
            supply_pressure_pa: p,
            input: i.clone(),
            q_m3_s: qi.clone(),
        });
        fc.inflow.measured.push(FlowCurve {
            supply_pressure_pa: p,
            input: im,
            q_m3_s: qm,
        });
        let neg: Vec<f64> = i.iter().map(|v| -v).collect();
        fc.outflow.model.push(FlowCurve {
            supply_pressure_pa: p,
            input: neg,
            q_m3_s: qi,
        });
    }
    fc
}

#[test]
fn flow_characteristics_has_units_legend_and_markers() {
    let svg = flow_characteristics(&sample_flow()).unwrap();
    let st = common(&svg);
    assert_eq!(
        st.texts
            .iter()
            .filter(|t| *t == "input current i [mA]")
            .count(),
        2
    );
    assert_eq!(
        st.texts.iter().filter(|t| *t == "flow q [L/min]").count(),
        2
    );
    for p in ["p_S = 2 MPa", "p_S = 4 MPa", "p_S = 6 MPa"] {
        assert!(st.has_text(p), "{p} in legend");
    }
    assert!(st.has_text("measured") && st.has_text("model"));
    assert!(st.has_text("a) outflow from the actuator, edge A→T"));
    assert!(st.has_text("b) inflow to the actuator, edge P→A"));
    assert!(
        st.count("circle") >= 3 * 41,
        "markers: {}",
        st.count("circle")
    );
    assert!(st.count("polyline") >= 6);
    assert!(numeric_texts(&st) >= 10, "tick labels");
    assert!(st.has_text("Flow characteristics"));
}

#[test]
fn flow_with_only_one_edge_draws_one_panel_and_empty_draws_no_data() {
    let mut fc = sample_flow();
    fc.outflow = FlowEdge::default();
    let st = common(&flow_characteristics(&fc).unwrap());
    assert_eq!(
        st.texts.iter().filter(|t| *t == "flow q [L/min]").count(),
        1
    );
    let empty = FlowCharacteristics::default();
    let st = common(&flow_characteristics(&empty).unwrap());
    assert!(st.has_text("no data"));
    // mismatched lengths are an error, not a panic
    let mut bad = sample_flow();
    bad.inflow.model[0].q_m3_s.pop();
    assert!(matches!(
        flow_characteristics(&bad),
        Err(ReportError::LengthMismatch { .. })
    ));
}

pub(crate) fn lift_case(n: usize, noise: bool) -> (Vec<f64>, Vec<f64>) {
    let t = lin(0.0, 0.06, n);
    let mut s: u64 = 12345;
    let y = t
        .iter()
        .map(|&t| {
            let base = if t < 0.004 {
                0.0
            } else if t < 0.01 {
                0.008 * (1.0 - (-(t - 0.004) / 0.0015).exp())
            } else {
                0.008 * (1.0 - (-(0.006) / 0.0015f64).exp()) * (1.0 - ((t - 0.01) / 0.03).min(1.0))
            };
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            base + if noise { 1e-5 * u } else { 0.0 }
        })
        .collect();
    (t, y)
}

#[test]
fn lift_kinematics_three_panels_with_units_and_small_svg_for_50k_points() {
    let (t, y) = lift_case(50_000, true);
    let exp = KinematicTrace::from_lift(
        "experiment",
        TraceSource::Experiment,
        t.clone(),
        y.clone(),
        1e-3,
    )
    .unwrap();
    let (ts, ys) = lift_case(3001, false);
    let (_, vs, acc) = smooth_derivatives(&ts, &ys, 0.2e-3).unwrap();
    let sim = KinematicTrace::new("simulation", TraceSource::Simulation, ts, ys, vs, acc);
    let lk = LiftKinematics {
        title: "Valve lift, velocity and acceleration, 10 MPa".into(),
        cases: vec![
            LiftCase {
                title: "return opening = overlap".into(),
                traces: vec![exp.clone(), sim.clone()],
            },
            LiftCase {
                title: "full return opening".into(),
                traces: vec![exp, sim],
            },
        ],
        note: "experiment: v and a by local cubic fit, 1 ms window".into(),
    };
    let svg = lift_kinematics(&lk).unwrap();
    let st = common(&svg);
    assert_eq!(st.texts.iter().filter(|t| *t == "time t [ms]").count(), 6);
    assert_eq!(st.texts.iter().filter(|t| *t == "lift y [mm]").count(), 2);
    assert_eq!(
        st.texts
            .iter()
            .filter(|t| *t == "velocity dy/dt [m/s]")
            .count(),
        2
    );
    assert_eq!(
        st.texts
            .iter()
            .filter(|t| *t == "acceleration d²y/dt² [m/s²]")
            .count(),
        2
    );
    assert!(st.has_text("a) return opening = overlap") && st.has_text("b) full return opening"));
    assert!(st.has_text("experiment") && st.has_text("simulation"));
    assert!(st.has_text_containing("local cubic fit"));
    assert_eq!(
        st.texts.iter().filter(|t| *t == "experiment").count(),
        1,
        "one shared legend"
    );
    assert!(svg.len() < 300_000, "{} bytes", svg.len());
}

#[test]
fn lift_kinematics_rejects_ragged_traces() {
    let (t, y) = lift_case(100, false);
    let tr = KinematicTrace::new(
        "x",
        TraceSource::Simulation,
        t,
        y,
        vec![0.0; 99],
        vec![0.0; 100],
    );
    let lk = LiftKinematics {
        title: String::new(),
        cases: vec![LiftCase {
            title: String::new(),
            traces: vec![tr],
        }],
        note: String::new(),
    };
    assert!(lift_kinematics(&lk).is_err());
    // no cases: still a figure
    let st = common(
        &lift_kinematics(&LiftKinematics {
            title: "t".into(),
            cases: vec![],
            note: String::new(),
        })
        .unwrap(),
    );
    assert!(st.has_text("no data"));
}

fn white(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            let mut acc = 0.0;
            for _ in 0..12 {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                acc += (s >> 11) as f64 / (1u64 << 53) as f64;
            }
            acc - 6.0
        })
        .collect()
}

#[test]
fn autocorrelation_of_white_and_correlated_noise() {
    let w = white(4000, 1);
    let r = autocorrelation(&w, 20);
    assert_eq!(r.len(), 21);
    assert!((r[0] - 1.0).abs() < 1e-12);
    let band = 1.96 / (4000f64).sqrt();
    assert!(r[1..].iter().filter(|v| v.abs() > band).count() <= 4);
    // AR(1) with phi = 0.8: r_1 near 0.8
    let mut ar = vec![0.0; 4000];
    for k in 1..4000 {
        ar[k] = 0.8 * ar[k - 1] + w[k];
    }
    let r = autocorrelation(&ar, 5);
    assert!((r[1] - 0.8).abs() < 0.05, "{}", r[1]);
    assert!(autocorrelation(&[1.0], 3).is_empty());
    assert!(autocorrelation(&[2.0, 2.0, 2.0], 3).is_empty());
    let with_nan = [1.0, f64::NAN, -1.0, 0.5, -0.5];
    assert!(autocorrelation(&with_nan, 2).iter().all(|v| v.is_finite()));
}

#[test]
fn residuals_show_whiteness_band_and_counts() {
    let w: Vec<f64> = white(1000, 3).iter().map(|v| v * 1e-5).collect();
    let mut ar = vec![0.0; 1000];
    for k in 1..1000 {
        ar[k] = 0.9 * ar[k - 1] + w[k];
    }
    let t: Vec<f64> = (0..1000).map(|k| k as f64 * 2e-5).collect();
    let rp = ResidualPlot {
        title: "Residuals".into(),
        x: Axis::time_ms(),
        residual: Axis::new("lift residual", Unit::um()),
        series: vec![
            ResidualSeries {
                label: "white".into(),
                x: t.clone(),
                residual: w,
            },
            ResidualSeries {
                label: "coloured".into(),
                x: t,
                residual: ar,
            },
        ],
        max_lag: 30,
    };
    let st = common(&residuals(&rp).unwrap());
    assert!(st.has_text("lift residual [µm]"));
    assert!(st.has_text("autocorrelation r_k [-]"));
    assert!(st.has_text("lag k [-]"));
    assert!(st.has_text("±1.96/√n (n = 1000)"));
    let count = |label: &str| -> usize {
        let t = st
            .texts
            .iter()
            .find(|t| t.starts_with(&format!("{label}: ")))
            .expect("note");
        t.split(' ').nth(1).unwrap().parse().unwrap()
    };
    assert!(
        count("white") <= 4,
        "white noise is white: {}",
        count("white")
    );
    assert!(
        count("coloured") >= 15,
        "AR(1) is not: {}",
        count("coloured")
    );
    assert!(st.has_text_containing("white (RMS"));
}

#[test]
fn candidate_ranking_orders_best_first_and_marks_threshold() {
    let cr = CandidateRanking {
        title: "Diagnosis".into(),
        score: Axis::new("ΔAIC vs baseline", Unit::none()),
        candidates: vec![
            Candidate {
                name: "sensor_lag".into(),
                score: 3.0,
                selected: false,
            },
            Candidate {
                name: "clearance_leakage".into(),
                score: 120.0,
                selected: true,
            },
            Candidate {
                name: "hysteresis".into(),
                score: f64::NAN,
                selected: false,
            },
            Candidate {
                name: "flow_force".into(),
                score: -4.0,
                selected: false,
            },
            Candidate {
                name: "laminar_transition".into(),
                score: 15.0,
                selected: false,
            },
        ],
        threshold: Some(10.0),
        threshold_label: "significance ΔAIC = 10".into(),
    };
    let svg = candidate_ranking(&cr).unwrap();
    let st = common(&svg);
    let order: Vec<&str> = st
        .texts
        .iter()
        .filter(|t| cr.candidates.iter().any(|c| &c.name == *t))
        .map(|s| s.as_str())
        .collect();
    assert_eq!(
        order,
        [
            "clearance_leakage",
            "laminar_transition",
            "sensor_lag",
            "flow_force",
            "hysteresis"
        ]
    );
    assert!(st.has_text("ΔAIC vs baseline [-]"));
    assert!(st.has_text("significance ΔAIC = 10"));
    assert!(st.has_text("not scored"));
    assert!(st.has_text("120") && st.has_text("-4"));
    // bars: 4 scored + legend boxes
    assert!(st.count("rect") >= 4 + 3);
    let st = common(
        &candidate_ranking(&CandidateRanking {
            candidates: vec![],
            ..cr
        })
        .unwrap(),
    );
    assert!(st.has_text("no candidates"));
}

#[test]
fn baseline_vs_extended_reports_rms() {
    let x = lin(-0.1, 0.1, 201);
    let measured: Vec<f64> = x.iter().map(|i| 1e5 * i + 2e3 * (i * 60.0).sin()).collect();
    let baseline: Vec<f64> = x.iter().map(|i| 1e5 * i).collect();
    let extended: Vec<f64> = x
        .iter()
        .map(|i| 1e5 * i + 1.9e3 * (i * 60.0).sin())
        .collect();
    let mc = ModelComparison {
        title: "Pressure gain".into(),
        x: Axis::current_ma(),
        y: Axis::new("load pressure p_L", Unit::bar()),
        x_values: x,
        measured,
        baseline,
        extended,
        baseline_label: "baseline".into(),
        extended_label: "+ clearance_leakage".into(),
        measured_style: SeriesStyle::Points,
    };
    let st = common(&baseline_vs_extended(&mc).unwrap());
    assert!(st.has_text("load pressure p_L [bar]"));
    assert!(st.has_text("residual of load pressure p_L [bar]"));
    // baseline RMS = 2e3/sqrt(2) Pa ~ 0.0141 bar (sampled sine, 201 points)
    let rms = |m: &[f64]| {
        (mc.measured
            .iter()
            .zip(m)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            / m.len() as f64)
            .sqrt()
            * 1e-5
    };
    let rb = format!("baseline: RMS {} bar", format_sig(rms(&mc.baseline), 3));
    let re = format!(
        "+ clearance_leakage: RMS {} bar",
        format_sig(rms(&mc.extended), 3)
    );
    assert!(st.has_text(&rb), "{rb} in {:?}", st.texts);
    assert!(st.has_text(&re), "{re}");
    assert!(
        (rms(&mc.baseline) - 0.0141).abs() < 0.002,
        "about 2e3 Pa / sqrt 2"
    );
    let mut bad = mc.clone();
    bad.extended.pop();
    assert!(baseline_vs_extended(&bad).is_err());
}

#[test]
fn correlation_matrix_has_every_value_and_a_colour_bar() {
    let names: Vec<String> = ["K_QS", "x0S", "K_QT", "x0T", "k_x"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let n = names.len();
    let mut values = vec![vec![0.0; n]; n];
    for (i, row) in values.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = if i == j {
                1.0
            } else {
                0.97f64.powi((i as i32 - j as i32).abs())
                    * if (i + j) % 2 == 0 { 1.0 } else { -1.0 }
            };
        }
    }
    values[0][4] = f64::NAN;
    let cm = CorrelationMatrix {
        title: "Correlation".into(),
        names,
        values,
    };
    let svg = correlation_matrix(&cm).unwrap();
    let st = common(&svg);
    assert!(st.count("rect") >= n * n + 40);
    assert_eq!(st.texts.iter().filter(|t| *t == "1.00").count(), n);
    assert!(st.has_text("-0.97") && st.has_text("0.94"));
    assert!(st.has_text("–"), "NaN cell");
    assert!(st.has_text("correlation [-]"));
    assert_eq!(
        st.texts.iter().filter(|t| *t == "K_QS").count(),
        2,
        "row and column label"
    );
    let mut bad = cm.clone();
    bad.values[2].pop();
    assert!(correlation_matrix(&bad).is_err());
    let empty = CorrelationMatrix {
        title: "c".into(),
        names: vec![],
        values: vec![],
    };
    assert!(common(&correlation_matrix(&empty).unwrap()).has_text("no parameters"));
}

#[test]
fn profile_interval_of_a_parabola() {
    // cost = (x - 1)^2 / (2 s^2): 95 % with threshold 1.92 is 1 +- s sqrt(3.84)
    let s = 0.1;
    let x = lin(0.5, 1.5, 201);
    let c: Vec<f64> = x
        .iter()
        .map(|x| (x - 1.0f64).powi(2) / (2.0 * s * s) + 7.0)
        .collect();
    let (lo, hi) = profile_interval(&x, &c, 1.92);
    let half = s * 3.84f64.sqrt();
    assert!((lo.unwrap() - (1.0 - half)).abs() < 1e-3);
    assert!((hi.unwrap() - (1.0 + half)).abs() < 1e-3);
    // flat on the right: open
    let c2: Vec<f64> = x
        .iter()
        .map(|&x| {
            if x < 1.0 {
                (x - 1.0f64).powi(2) / (2.0 * s * s)
            } else {
                0.0
            }
        })
        .collect();
    let (lo, hi) = profile_interval(&x, &c2, 1.92);
    assert!(lo.is_some() && hi.is_none());
    assert_eq!(profile_interval(&[1.0], &[0.0], 1.92), (None, None));
}

#[test]
fn profile_likelihood_panels_state_the_interval() {
    let x = lin(2.0e-7, 3.0e-7, 31);
    let c: Vec<f64> = x
        .iter()
        .map(|x| ((x - 2.5e-7) / 1e-8f64).powi(2) / 2.0)
        .collect();
    let x2 = lin(0.0, 4e-5, 21);
    let c2: Vec<f64> = x2
        .iter()
        .map(|x| if *x < 1e-5 { (1e-5 - x) * 1e5 } else { 0.0 })
        .collect();
    let pp = ProfilePlot {
        title: "Profiles".into(),
        profiles: vec![
            Profile {
                symbol: "K_QS".into(),
                unit: Unit::si("m²/(s√Pa)"),
                values: x,
                cost: c,
                estimate: Some(2.5e-7),
            },
            Profile {
                symbol: "x0S".into(),
                unit: Unit::um(),
                values: x2,
                cost: c2,
                estimate: Some(2e-5),
            },
        ],
        threshold: 1.92,
        cost_label: "Δ cost = ½ Δχ²".into(),
    };
    let st = common(&profile_likelihood(&pp).unwrap());
    assert!(st.has_text("K_QS [10⁻⁹ m²/(s√Pa)]"), "{:?}", st.texts);
    assert!(st.has_text("x0S [µm]"));
    assert!(
        st.has_text("K_QS: 95 % [2.3e-7, 2.7e-7] m²/(s√Pa)"),
        "{:?}",
        st.texts
    );
    assert!(st.has_text_containing("x0S: 95 % [") && st.has_text_containing(", open] µm"));
    assert!(st.has_text("threshold Δ cost = 1.92") && st.has_text("estimate"));
    assert_eq!(
        st.texts
            .iter()
            .filter(|t| *t == "Δ cost = ½ Δχ² [-]")
            .count(),
        2
    );
}

#[test]
fn pressure_gain_and_leakage_curves() {
    let i = lin(-0.01, 0.01, 101);
    let pl: Vec<f64> = i.iter().map(|i| 6e6 * (i / 0.002).tanh()).collect();
    let q: Vec<f64> = i
        .iter()
        .map(|i| 5e-6 / (1.0 + (i / 0.002).powi(2)) + 1e-6)
        .collect();
    let curves = vec![
        Series::points("measured", i.clone(), pl.iter().map(|p| p * 1.02).collect())
            .with_color(Color::MEASURED),
        Series::line("model", i.clone(), pl),
    ];
    let st = common(&pressure_gain("Pressure gain", &curves, PressureUnit::Bar).unwrap());
    assert!(st.has_text("load pressure p_L = p_A − p_B [bar]"));
    assert!(st.has_text("input current i [mA]"));
    assert!(st.has_text("measured") && st.has_text("model"));
    let st = common(&leakage("Leakage", &[Series::line("model", i, q)]).unwrap());
    assert!(st.has_text("leakage flow q_L [L/min]"));
}

#[test]
fn nan_and_empty_series_are_skipped() {
    let x = vec![0.0, 1.0, f64::NAN, 3.0, 4.0];
    let y = vec![1.0, f64::INFINITY, 2.0, 3.0, f64::NAN];
    let mut p = Panel::new("gappy", Axis::time_ms(), Axis::lift_mm());
    p.series.push(Series::line("gappy", x.clone(), y.clone()));
    p.series
        .push(Series::points("all nan", vec![f64::NAN; 3], vec![1.0; 3]));
    p.series.push(Series::line("empty", vec![], vec![]));
    let svg = Figure::new("gaps", vec![p], 1).render().unwrap();
    let st = common(&svg);
    assert!(st.has_text("all nan (no data)") && st.has_text("empty (no data)"));
    // all series empty: axes and "no data"
    let mut p = Panel::new("", Axis::time_ms(), Axis::lift_mm());
    p.series
        .push(Series::line("none", vec![f64::NAN], vec![f64::NAN]));
    p.hlines.push(RefLine::new(f64::NAN, "nan line"));
    let st = common(&Figure::new("", vec![p], 1).render().unwrap());
    assert!(st.has_text("no data"));
    assert!(st.has_text("time t [ms]") && st.has_text("lift y [mm]"));
    // mismatch is an error
    let mut p = Panel::new("", Axis::time_ms(), Axis::lift_mm());
    p.series
        .push(Series::line("bad", vec![1.0, 2.0], vec![1.0]));
    assert!(matches!(
        Figure::new("", vec![p], 1).render(),
        Err(ReportError::LengthMismatch { .. })
    ));
}

#[test]
fn constant_and_huge_values_get_sane_axes() {
    let mut p = Panel::new(
        "",
        Axis::new("k_x", Unit::si("m/A")),
        Axis::new("flow", Unit::l_per_min()),
    );
    p.series
        .push(Series::line("c", vec![2.5e-3, 2.6e-3], vec![1e-4, 1e-4]));
    let st = common(&Figure::new("", vec![p], 1).render().unwrap());
    assert!(st.has_text("k_x [10⁻³ m/A]"), "{:?}", st.texts);
    assert!(numeric_texts(&st) >= 4);
    for t in st.texts.iter().filter(|t| t.parse::<f64>().is_ok()) {
        assert!(t.len() <= 7, "short tick label: {t}");
    }
}

#[test]
fn svg_title_is_escaped_and_root_has_role() {
    let svg = Figure::new("a < b & c", vec![], 1).render().unwrap();
    assert!(svg.contains("<title>a &lt; b &amp; c</title>"));
    assert!(svg.starts_with("<svg width=\""));
    assert!(svg.contains("role=\"img\""));
    common(&svg);
}

#[test]
fn many_long_series_stay_under_the_size_budget() {
    // 6 noisy 50k-sample lines and 6 marker series of 5k points in one panel.
    let n = 50_000;
    let mut p = Panel::new("budget", Axis::time_ms(), Axis::lift_mm());
    for k in 0..6u64 {
        let w = white(n, k + 10);
        let t: Vec<f64> = (0..n).map(|i| i as f64 * 2e-5).collect();
        p.series.push(Series::line(
            format!("line {k}"),
            t,
            w.iter().map(|v| 1e-3 * (k as f64 + 0.1 * v)).collect(),
        ));
        let m = 5_000;
        let wm = white(m, k + 100);
        let tm: Vec<f64> = (0..m).map(|i| i as f64 * 2e-4).collect();
        p.series.push(Series::points(
            format!("points {k}"),
            tm,
            wm.iter().map(|v| 1e-3 * (k as f64 + 0.1 * v)).collect(),
        ));
    }
    let svg = Figure::new("budget", vec![p], 1).render().unwrap();
    let st = common(&svg);
    assert!(
        st.count("circle") <= 1600 + 12,
        "{} markers",
        st.count("circle")
    );
    assert!(svg.len() < 300_000, "{} bytes", svg.len());
}

#[test]
fn extreme_values_do_not_panic() {
    let cases: Vec<(Vec<f64>, Vec<f64>)> = vec![
        (vec![-1e308, 1e308], vec![1e308, -1e308]),
        (vec![0.0, 1e-310], vec![1e-312, 2e-312]),
        (vec![1.0, 1.0, 1.0], vec![5.0, 5.0, 5.0]),
        (vec![f64::MAX, f64::MIN_POSITIVE], vec![0.0, f64::MAX]),
    ];
    for (x, y) in cases {
        let mut p = Panel::new(
            "extreme",
            Axis::new("x", Unit::si("m")),
            Axis::new("y", Unit::mm()),
        );
        p.series.push(Series::line("l", x.clone(), y.clone()));
        p.series.push(Series::points("p", x.clone(), y.clone()));
        p.hlines.push(RefLine::new(y[0], "h"));
        let svg = Figure::new("extreme", vec![p], 1).render().unwrap();
        common(&svg);
        let pg = pressure_gain(
            "pg",
            &[Series::line("m", x.clone(), y.clone())],
            PressureUnit::MPa,
        )
        .unwrap();
        common(&pg);
    }
    let pp = ProfilePlot {
        title: "p".into(),
        profiles: vec![Profile {
            symbol: "a".into(),
            unit: Unit::none(),
            values: vec![1e300, -1e300, 0.0],
            cost: vec![1e308, 1e308, 0.0],
            estimate: Some(f64::INFINITY),
        }],
        threshold: 1.92,
        cost_label: String::new(),
    };
    common(&profile_likelihood(&pp).unwrap());
    let cr = CandidateRanking {
        title: "c".into(),
        score: Axis::new("s", Unit::none()),
        candidates: vec![
            Candidate {
                name: "huge".into(),
                score: 1e300,
                selected: false,
            },
            Candidate {
                name: "inf".into(),
                score: f64::INFINITY,
                selected: true,
            },
            Candidate {
                name: "ok".into(),
                score: 3.0,
                selected: false,
            },
        ],
        threshold: Some(f64::NEG_INFINITY),
        threshold_label: String::new(),
    };
    let st = common(&candidate_ranking(&cr).unwrap());
    assert_eq!(st.texts.iter().filter(|t| *t == "not scored").count(), 2);
}

struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0 >> 11
    }
    /// Ordinary values over 13 decades, or a special one (NaN, inf, huge, subnormal).
    fn val(&mut self) -> f64 {
        const SPECIALS: [f64; 10] = [
            f64::NAN,
            f64::INFINITY,
            -f64::INFINITY,
            0.0,
            -0.0,
            1e-300,
            1e250,
            -1e250,
            5e-324,
            1.0,
        ];
        let r = self.next();
        if r.is_multiple_of(4) {
            SPECIALS[(r / 4 % SPECIALS.len() as u64) as usize]
        } else {
            ((r % 2001) as f64 - 1000.0) * 10f64.powi((r % 13) as i32 - 9)
        }
    }
}

#[test]
fn random_awkward_data_never_panics() {
    let mut g = Lcg(99);
    let styles = [
        SeriesStyle::Line,
        SeriesStyle::Dashed,
        SeriesStyle::Points,
        SeriesStyle::LinePoints,
        SeriesStyle::Stems,
    ];
    for _ in 0..60 {
        let n = (g.next() % 40) as usize;
        let x: Vec<f64> = (0..n).map(|_| g.val()).collect();
        let y: Vec<f64> = (0..n).map(|_| g.val()).collect();
        let style = styles[(g.next() % 5) as usize];
        let mut p = Panel::new("random", Axis::time_ms(), Axis::flow_lpm());
        p.series.push(Series::new("r", x.clone(), y.clone(), style));
        p.hlines.push(RefLine::new(g.val(), "h"));
        p.vlines.push(RefLine::new(g.val(), "v"));
        p.bands.push(Band {
            lo: g.val(),
            hi: g.val(),
            label: "b".into(),
            color: Color::Palette(5),
        });
        if g.next().is_multiple_of(3) {
            p.x_range = Some((g.val(), g.val()));
            p.y_range = Some((g.val(), g.val()));
        }
        common(&Figure::new("random", vec![p], 1).render().unwrap());
        let rp = ResidualPlot {
            title: "r".into(),
            x: Axis::sample(),
            residual: Axis::new("r", Unit::none()),
            series: vec![ResidualSeries {
                label: "r".into(),
                x: x.clone(),
                residual: y.clone(),
            }],
            max_lag: (g.next() % 60) as usize,
        };
        common(&residuals(&rp).unwrap());
        let pp = ProfilePlot {
            title: "p".into(),
            profiles: vec![Profile {
                symbol: "a".into(),
                unit: Unit::none(),
                values: x,
                cost: y,
                estimate: Some(g.val()),
            }],
            threshold: g.val(),
            cost_label: String::new(),
        };
        common(&profile_likelihood(&pp).unwrap());
    }
}
