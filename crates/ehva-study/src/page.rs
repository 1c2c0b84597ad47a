//! The study report: one [`HtmlReport`] (index.html, summary.md, figures as .svg) and the
//! machine-readable `results.json`, both from the stage outcomes. Nothing here depends on
//! the clock or the machine, so the same study gives the same bytes.

use std::collections::BTreeMap;

use crate::Result;
use serde_json::{json, Value};

use ehva_data::Dataset;
use ehva_diagnosis::{Diagnosis, ModelReport, Step};
use ehva_estimate::fit::Side;
use ehva_model::datafit::output;
use ehva_report::ticks::format_sig;
use ehva_report::{Cell, HtmlReport, ParameterRow, Table};
use ehva_sim::Params;

use super::exec::{DiagOutcome, FitOutcome, Outcome, SimOutcome};
use super::figs::{self, channel_unit, View};
use super::gate::{GateResult, Suggestion};
use super::spec::{FigureKind, Reference, Stage, Study, METRICS};

fn sig(v: f64) -> String {
    if v.is_finite() {
        format_sig(v, 4)
    } else {
        "-".into()
    }
}

fn unit_of(key: &str) -> String {
    let base = key.split('@').next().unwrap_or(key);
    Params::unit(base).unwrap_or("").to_string()
}

fn dataset_line(ds: &Dataset, key: &str) -> String {
    match &ds.meta.title {
        Some(t) => format!("{} ({key}): {t}", ds.meta.name),
        None => format!("{} ({key})", ds.meta.name),
    }
}

fn effects_text(e: &[String]) -> String {
    if e.is_empty() {
        "none (baseline model, MODEL.md sections 1-3)".into()
    } else {
        e.join(", ")
    }
}

fn fixed_table(fixed: &BTreeMap<String, f64>, from: &BTreeMap<String, String>) -> Table {
    let mut t = Table::new(&["symbol", "value", "unit", "from"])
        .with_caption("Parameters fixed in this stage (on top of the workbench defaults and the dataset's [device] table)");
    for (k, v) in fixed {
        t.rows.push(vec![
            Cell::code(k),
            Cell::number(*v),
            Cell::text(unit_of(k)),
            Cell::text(from.get(k).cloned().unwrap_or_default()),
        ]);
    }
    t
}

/// The per-run residual table of a dataset fit.
fn rms_table(f: &FitOutcome) -> Table {
    let chans: Vec<String> = {
        let mut c: Vec<String> = f
            .fit
            .runs
            .values()
            .flat_map(|r| r.channels.keys().cloned())
            .collect();
        c.sort();
        c.dedup();
        c
    };
    let mut headers = vec!["run".to_string(), "role".to_string()];
    for c in &chans {
        let (u, _) = channel_unit(c);
        headers.push(format!("{c} RMS [{u}]"));
        headers.push(format!("{c} × σ"));
        headers.push(format!("{c} ρ₁"));
    }
    let mut t = Table {
        caption: "Residual RMS per run (model − data, every fitted row), in multiples of the run's noise σ, and the lag-1 autocorrelation ρ₁ (0 for white residuals)".into(),
        headers,
        rows: Vec::new(),
    };
    for run in &f.ds.runs {
        let Some(rr) = f.fit.runs.get(&run.id) else {
            continue;
        };
        let mut row = vec![
            Cell::code(&run.id),
            Cell::text(if rr.training { "training" } else { "held out" }),
        ];
        if let Some(e) = &rr.error {
            row.push(Cell::text(format!("simulation failed: {e}")).warn(true));
        } else {
            for c in &chans {
                match rr.channels.get(c) {
                    Some(x) => {
                        let (_, k) = channel_unit(c);
                        row.push(Cell::number(x.rms * k));
                        row.push(Cell::text(format!("{:.2}", x.weighted_rms)).numeric());
                        row.push(Cell::text(format!("{:+.2}", x.rho1)).numeric());
                    }
                    None => {
                        for _ in 0..3 {
                            row.push(Cell::text("").numeric());
                        }
                    }
                }
            }
        }
        t.rows.push(row);
    }
    t
}

fn param_rows(f: &FitOutcome, profiled: bool) -> Vec<ParameterRow> {
    f.fit
        .result
        .details
        .iter()
        .map(|d| {
            let mut flags = Vec::new();
            match d.at_bound {
                Some(Side::Lower) => flags.push("at lower bound".to_string()),
                Some(Side::Upper) => flags.push("at upper bound".to_string()),
                None => {}
            }
            if !d.identifiable {
                flags.push("not identifiable".into());
            }
            let ci95 = if profiled && d.profile.is_some() {
                if d.ci95[0].is_none() && d.at_bound != Some(Side::Lower) {
                    flags.push("open below".into());
                }
                if d.ci95[1].is_none() && d.at_bound != Some(Side::Upper) {
                    flags.push("open above".into());
                }
                Some((
                    d.ci95[0].unwrap_or(f64::NEG_INFINITY),
                    d.ci95[1].unwrap_or(f64::INFINITY),
                ))
            } else {
                d.stderr.map(|s| (d.value - 1.96 * s, d.value + 1.96 * s))
            };
            ParameterRow {
                symbol: d.key.clone(),
                value: d.value,
                unit: unit_of(&d.key),
                stderr: d.stderr,
                ci95,
                flags,
            }
        })
        .collect()
}

fn view<'a>(
    ds: &'a Dataset,
    preds: Vec<Option<&'a ehva_model::runmodel::Prediction>>,
    effects: ehva_sim::EffectSet,
    st: &'a Stage,
) -> View<'a> {
    View {
        ds,
        preds,
        effects,
        titles: &st.run_titles,
    }
}

/// Figures of a fit or simulate stage (the kinds both draw).
fn data_figures(r: &mut HtmlReport, st: &Stage, v: &View, dsname: &str) -> Result<()> {
    let lift = figs::lift_runs(v, &st.lift_runs);
    for f in &st.figures {
        let name = format!("{}-{}", st.id, f.name().replace('_', "-"));
        match f {
            FigureKind::FlowCharacteristics => {
                r.figure(
                    &name,
                    format!("No-load flow characteristics of {dsname}: a) outflow from the actuator through edge A→T, b) inflow through edge P→A; markers measured, lines the model of this stage, one colour per supply pressure (seed 000 Fig. 6)."),
                    figs::flow_characteristics(v, &format!("No-load flow characteristics, {dsname}"))?,
                )?;
            }
            FigureKind::FlowGain
            | FigureKind::PressureGain
            | FigureKind::Leakage
            | FigureKind::PressureFlow => {
                let (what, cap) = match f {
                    FigureKind::FlowGain => ("Flow gain", "No-load load flow against input current, ports A and B joined through the flow meter; markers measured, lines the model."),
                    FigureKind::PressureGain => ("Pressure gain", "Blocked-load pressure p_L = p_A − p_B against input current; markers measured, lines the model. The baseline with ideal lapped edges steps at null; a finite slope needs leakage across the lands."),
                    FigureKind::Leakage => ("Internal leakage", "Total return flow with both load ports blocked against input current; markers measured, lines the model. The null peak is the flow across the lapped lands."),
                    _ => ("Pressure-flow curve", "Load flow against the valve drop at a fixed input; markers measured, line the model."),
                };
                r.figure(
                    &name,
                    cap,
                    figs::static_figure(v, *f, &format!("{what}, {dsname}"))?,
                )?;
            }
            FigureKind::LiftKinematics => {
                let measured = lift
                    .iter()
                    .any(|&i| v.ds.runs[i].table.get("y_m").is_some());
                let cap = if measured {
                    "Valve lift, velocity and acceleration against time: measured (wide grey) against the model of this stage (blue), one column per run (seed 000 Fig. 7/8). Measured velocity and acceleration come from the measured lift by the smoothing differentiator.".to_string()
                } else {
                    "Simulated valve lift, velocity and acceleration against time, the runs of the input set overlaid.".to_string()
                };
                r.figure(
                    &name,
                    cap,
                    figs::lift_kinematics(
                        v,
                        &lift,
                        &format!("Valve lift, velocity and acceleration, {dsname}"),
                    )?,
                )?;
            }
            FigureKind::ChamberPressure => {
                r.figure(
                    &name,
                    "Chamber pressure p_A against time: measured (wide grey) and model (blue).",
                    figs::chamber_pressure(v, &lift, &format!("Chamber pressure, {dsname}"))?,
                )?;
            }
            FigureKind::ErStaticLaw | FigureKind::Bode | FigureKind::ErFlow => {
                super::er::figures(r, st, v, dsname, *f)?;
            }
            FigureKind::StepTraces => step_figures(r, st, v, dsname)?,
            _ => {}
        }
    }
    Ok(())
}

/// Step responses in seed 003's layout and their extremes against its figure axes.
fn step_figures(r: &mut HtmlReport, st: &Stage, v: &View, dsname: &str) -> Result<()> {
    for (k, run) in v.ds.runs.iter().enumerate() {
        if run.test != ehva_data::TestKind::StepResponse {
            continue;
        }
        let title = st
            .run_titles
            .get(&run.id)
            .cloned()
            .unwrap_or(run.id.clone());
        r.figure(
            &format!("{}-step-{}", st.id, run.id.replace('_', "-")),
            format!("Step response `{}` of {dsname} in the layout of seed 003 Figs. 2-6: a) relative flapper displacement, b) pressure difference over the spool, c) nozzle pressures, d) spool displacement, e) volume flow; markers measured, lines the model of this stage.", run.id),
            figs::step_traces(v, k, &format!("Step response, {title}"))?,
        )?;
        // an input set reproduces seed 003's figures: its extremes against their axes
        if v.ds.meta.inputs_only() {
            if let Some(t) = figs::step_table(v.preds[k], &run.id) {
                r.table(t);
            }
        }
    }
    Ok(())
}

fn residual_figures(
    r: &mut HtmlReport,
    st: &Stage,
    records: BTreeMap<String, figs::Records>,
    what: &str,
) -> Result<()> {
    for (ch, rec) in records {
        let (_, ax) = figs::channel_axes(&ch);
        r.figure(
            &format!("{}-residuals-{}", st.id, ch.to_lowercase().replace('_', "-")),
            format!("Residuals of {ch} ({what}; measured − model) per run, against {}; below, their autocorrelation with the white-noise band ±1.96/√n. Residuals outside the band at many lags are structured misfit, not noise.", if rec.timed { "time" } else { "the sample index" }),
            figs::residuals(&ch, rec, &format!("{} residuals, {what}", ax.label.trim_end_matches(" residual")))?,
        )?;
    }
    Ok(())
}

/// A stage's section heading (its `title`, else `fallback`) and its `text`.
fn stage_header(r: &mut HtmlReport, st: &Stage, fallback: impl FnOnce() -> String) {
    r.section(st.title.clone().unwrap_or_else(fallback));
    if let Some(t) = &st.text {
        r.paragraph(t.clone());
    }
}

/// A fit stage: summary, parameters, residuals per run, then the figures.
fn fit_section(
    r: &mut HtmlReport,
    st: &Stage,
    f: &FitOutcome,
    profiled: bool,
    diag_note: Option<String>,
) -> Result<()> {
    let ds = &f.ds;
    stage_header(r, st, || {
        format!("Stage {}: fit of {}", st.id, ds.meta.name)
    });
    r.key_values(fit_summary(st, f));
    if let Some(n) = diag_note {
        r.paragraph(n);
    }
    fit_parameters(r, f, profiled);
    r.subsection("Residuals per run");
    r.table(rms_table(f));
    for w in &f.fit.warnings {
        r.note(w.clone());
    }
    fit_figures(r, st, f)
}

/// The key-value summary of a fit: data, model, cost, solver, information criteria and any
/// thinning.
fn fit_summary(st: &Stage, f: &FitOutcome) -> Vec<(String, String)> {
    let res = &f.fit.result;
    let ds = &f.ds;
    let mut kv: Vec<(String, String)> = vec![
        ("dataset".into(), dataset_line(ds, &st.dataset_key)),
        ("device".into(), ds.device.kind.to_string()),
        ("runs".into(), fit_runs_text(f)),
        ("effects".into(), effects_text(&f.fit.effects)),
        ("free parameters".into(), res.free.join(", ")),
        ("fixed".into(), fit_fixed_text(f)),
        (
            "cost".into(),
            format!(
                "{} (Σ (r/σ)² over {} residuals; n_eff = {}, s² = {})",
                sig(res.cost),
                res.n_data,
                sig(res.n_eff),
                sig(res.s2)
            ),
        ),
        ("solver".into(), fit_solver_text(f)),
        (
            "information criteria".into(),
            format!(
                "AIC {}, BIC {} (k = {})",
                sig(f.fit.info.aic),
                sig(f.fit.info.bic),
                f.fit.info.k
            ),
        ),
    ];
    if let Some(rows) = fit_thinned_text(st, f) {
        kv.push(("rows".into(), rows));
    }
    kv
}

fn fit_runs_text(f: &FitOutcome) -> String {
    let held: Vec<&str> = f
        .fit
        .runs
        .iter()
        .filter(|(_, r)| !r.training)
        .map(|(id, _)| id.as_str())
        .collect();
    format!(
        "{} training of {}{}",
        f.fit.training.len(),
        f.ds.runs.len(),
        if held.is_empty() {
            String::new()
        } else {
            format!("; held out: {}", held.join(", "))
        }
    )
}

fn fit_fixed_text(f: &FitOutcome) -> String {
    if f.fixed.is_empty() {
        "none beyond defaults and [device]".into()
    } else {
        let mut srcs: Vec<&str> = f.fixed_from.values().map(|s| s.as_str()).collect();
        srcs.sort_unstable();
        srcs.dedup();
        format!("{} parameters from {}", f.fixed.len(), srcs.join(", "))
    }
}

fn fit_solver_text(f: &FitOutcome) -> String {
    let res = &f.fit.result;
    format!(
        "{} after {} iterations ({} residual evaluations){}",
        if res.converged {
            "converged"
        } else {
            "NOT converged"
        },
        res.iterations,
        res.evaluations,
        match &res.multistart {
            Some(m) => format!(
                "; multi-start {}, {} within the threshold of the best",
                output::multistart_counts(m),
                m.n_equivalent
            ),
            None => "; one local fit from the start values".into(),
        }
    )
}

/// Which runs were thinned to `max_rows`, grouped by step; `None` when none was.
fn fit_thinned_text(st: &Stage, f: &FitOutcome) -> Option<String> {
    if f.thinned.is_empty() {
        return None;
    }
    let mut by: BTreeMap<usize, Vec<&str>> = BTreeMap::new();
    for (id, k) in &f.thinned {
        by.entry(*k).or_default().push(id);
    }
    let parts: Vec<String> = by
        .iter()
        .map(|(k, ids)| format!("every {k}th row of {}", ids.join(", ")))
        .collect();
    Some(format!(
        "thinned to at most {} per run: {}",
        st.max_rows,
        parts.join("; ")
    ))
}

/// The estimates (with profile or Wald intervals) and the parameters fixed in the stage.
fn fit_parameters(r: &mut HtmlReport, f: &FitOutcome, profiled: bool) {
    r.subsection("Parameters");
    if profiled {
        r.paragraph(format!(
            "Estimates with standard errors (Gauss-Newton covariance widened for autocorrelated residuals) and profile-likelihood 95 % intervals (cost threshold {}). Flagged rows: at a bound (no standard error), not identifiable, or an interval open on one side.",
            sig(f.fit.result.profile_threshold)
        ));
    } else {
        r.paragraph("Estimates with standard errors (Gauss-Newton covariance widened for autocorrelated residuals); profiles were not computed for this stage, so the 95 % intervals are Wald intervals, value ± 1.96 s.e.");
    }
    r.parameter_table(&param_rows(f, profiled));
    if !f.fixed.is_empty() {
        r.table(fixed_table(&f.fixed, &f.fixed_from));
    }
}

/// The data figures of a fit, then its residual, correlation and profile figures.
fn fit_figures(r: &mut HtmlReport, st: &Stage, f: &FitOutcome) -> Result<()> {
    let res = &f.fit.result;
    let ds = &f.ds;
    let v = view(
        ds,
        f.preds.iter().map(|p| p.as_ref()).collect(),
        f.model.effects,
        st,
    );
    data_figures(r, st, &v, &ds.meta.name)?;
    for fk in &st.figures {
        match fk {
            FigureKind::Residuals => residual_figures(
                r,
                st,
                figs::fit_records(ds, &f.fit),
                &format!("stage {}", st.id),
            )?,
            FigureKind::Correlation => {
                if let Some(svg) = figs::correlation(
                    res,
                    &format!("Correlation of the estimates, stage {}", st.id),
                )? {
                    r.figure(
                        &format!("{}-correlation", st.id),
                        "Correlation of the estimates (from the covariance at the optimum; parameters at a bound are left out). |r| ≥ 0.95 in bold: such pairs are determined only in combination.",
                        svg,
                    )?;
                }
            }
            FigureKind::Profiles => {
                if let Some(svg) =
                    figs::profiles(res, &format!("Profile likelihoods, stage {}", st.id))?
                {
                    r.figure(
                        &format!("{}-profiles", st.id),
                        format!("Profile likelihoods: each parameter held on a grid, the others refitted; the 95 % interval is where the cost rises by less than {} above its minimum. An open end means the data do not bound that side.", sig(res.profile_threshold)),
                        svg,
                    )?;
                }
            }
            _ => {}
        }
    }
    Ok(())
}

fn metric_of(m: &ehva_sim::metrics::LiftMetrics, name: &str) -> Option<f64> {
    match name {
        "opening_delay_s" => m.opening_delay_s,
        "opening_time_s" => m.opening_time_s,
        "closing_time_s" => m.closing_time_s,
        "seating_velocity_m_s" => m.seating_velocity_m_s,
        "max_lift_m" => m.max_lift_m,
        "angle_cross_section_deg_mm" => m.angle_cross_section_deg_mm,
        _ => None,
    }
}

/// Reference comparison rows: (run, simulated, reference, deviation, sim ratio, ref ratio).
type RefRow = (
    String,
    Option<f64>,
    f64,
    Option<f64>,
    Option<f64>,
    Option<f64>,
);

fn reference_rows(st: &Stage, s: &SimOutcome) -> Vec<RefRow> {
    let Some(rf) = &st.reference else {
        return Vec::new();
    };
    let factor = METRICS
        .iter()
        .find(|m| m.0 == rf.metric)
        .map(|m| m.2)
        .unwrap_or(1.0);
    let sim = |id: &str| -> Option<f64> {
        let i = s.ds.runs.iter().position(|r| r.id == id)?;
        s.metrics[i]
            .as_ref()
            .and_then(|m| metric_of(m, &rf.metric))
            .map(|v| v * factor)
    };
    let base = rf.ratio_to.as_ref().map(|b| (sim(b), rf.values[b]));
    s.ds.runs
        .iter()
        .filter_map(|run| {
            let refv = *rf.values.get(&run.id)?;
            let simv = sim(&run.id);
            let dev = simv.map(|x| x / refv - 1.0);
            let (sr, rr) = match &base {
                Some((Some(sb), rb)) => (simv.map(|x| x / sb), Some(refv / rb)),
                _ => (None, None),
            };
            Some((run.id.clone(), simv, refv, dev, sr, rr))
        })
        .collect()
}

/// A simulate stage: summary, lift metrics, the reference comparison, misfit, then the
/// figures.
fn simulate_section(r: &mut HtmlReport, st: &Stage, s: &SimOutcome) -> Result<()> {
    let ds = &s.ds;
    stage_header(r, st, || {
        format!("Stage {}: simulation of {}", st.id, ds.meta.name)
    });
    r.key_values([
        ("dataset".to_string(), dataset_line(ds, &st.dataset_key)),
        ("device".into(), ds.device.kind.to_string()),
        ("runs".into(), format!("{}", ds.runs.len())),
        (
            "effects".into(),
            effects_text(&s.model.effects.iter().map(|e| e.name().to_string()).collect::<Vec<_>>()),
        ),
        (
            "model".into(),
            if s.fixed.is_empty() {
                "workbench defaults (Params::default, fitted to MODEL.md 3.3) with the dataset's [device] and [run.params]".into()
            } else {
                "workbench defaults with the dataset's [device], the fixed values below and [run.params]".into()
            },
        ),
    ]);
    if !s.fixed.is_empty() {
        r.table(fixed_table(&s.fixed, &s.fixed_from));
    }
    if s.metrics.iter().any(|m| m.is_some()) {
        r.table(metrics_table(s));
    }
    if let Some(rf) = &st.reference {
        r.table(reference_table(st, rf, s));
    }
    if !s.rms.is_empty() {
        r.table(sim_rms_table(s));
    }
    let v = view(ds, s.preds.iter().map(Some).collect(), s.model.effects, st);
    data_figures(r, st, &v, &ds.meta.name)?;
    if st.figures.contains(&FigureKind::Residuals) {
        let recs = sim_records(s);
        residual_figures(r, st, recs, "simulation")?;
    }
    Ok(())
}

/// The columns of the lift-metrics table, in the order of its rows.
const METRIC_COLUMNS: [&str; 8] = [
    "run",
    "opening delay [ms]",
    "opening time [ms]",
    "closing time [ms]",
    "seating velocity [m/s]",
    "max lift [mm]",
    "angle-cross-section [deg mm]",
    "engine speed [rpm]",
];

/// Lift metrics of the simulated runs that have them.
fn metrics_table(s: &SimOutcome) -> Table {
    let mut t = Table::new(&METRIC_COLUMNS).with_caption("Lift metrics of the simulated runs (MODEL.md 3.3; definitions in crates/ehva-sim/src/metrics.rs)");
    for ((run, m), rpm) in s.ds.runs.iter().zip(&s.metrics).zip(&s.rpm) {
        let Some(m) = m else { continue };
        let c = |v: Option<f64>, k: f64| match v {
            Some(x) => Cell::number(x * k),
            None => Cell::text("-").numeric(),
        };
        t.rows.push(vec![
            Cell::code(&run.id),
            c(m.opening_delay_s, 1e3),
            c(m.opening_time_s, 1e3),
            c(m.closing_time_s, 1e3),
            c(m.seating_velocity_m_s, 1.0),
            c(m.max_lift_m, 1e3),
            c(m.angle_cross_section_deg_mm, 1.0),
            c(*rpm, 1.0),
        ]);
    }
    t
}

/// The simulated metric against the stage's reference values, and their ratios to the
/// `ratio_to` run where given.
fn reference_table(st: &Stage, rf: &Reference, s: &SimOutcome) -> Table {
    let unit = METRICS
        .iter()
        .find(|m| m.0 == rf.metric)
        .map(|m| m.1)
        .unwrap_or("");
    let mut headers = vec![
        "run".to_string(),
        format!("simulated [{unit}]"),
        format!("reference [{unit}]"),
        "deviation".to_string(),
    ];
    if let Some(b) = &rf.ratio_to {
        headers.push(format!("simulated / {b}"));
        headers.push(format!("reference / {b}"));
        headers.push("ratio deviation".into());
    }
    let mut t = Table {
        caption: format!("{} against {}", rf.metric, rf.source),
        headers,
        rows: Vec::new(),
    };
    let pct = |x: Option<f64>| match x {
        Some(d) => Cell::text(format!("{:+.1} %", 100.0 * d)).numeric(),
        None => Cell::text("-").numeric(),
    };
    let fixed = |x: Option<f64>, digits: usize| {
        x.map(|x| Cell::text(format!("{x:.digits$}")).numeric())
            .unwrap_or_else(|| Cell::text("-"))
    };
    for (id, simv, refv, dev, sr, rr) in reference_rows(st, s) {
        let mut row = vec![
            Cell::code(id),
            fixed(simv, 2),
            Cell::text(format!("{refv:.2}")).numeric(),
            pct(dev),
        ];
        if rf.ratio_to.is_some() {
            row.push(fixed(sr, 4));
            row.push(fixed(rr, 4));
            row.push(pct(match (sr, rr) {
                (Some(a), Some(b)) => Some(a / b - 1.0),
                _ => None,
            }));
        }
        t.rows.push(row);
    }
    t
}

/// RMS of the simulation against each measured channel.
fn sim_rms_table(s: &SimOutcome) -> Table {
    let mut t = Table::new(&["run", "channel", "RMS (model − data)", "unit"])
        .with_caption("Misfit of the simulation against the measured channels");
    for (id, chans) in &s.rms {
        for (ch, v) in chans {
            let (u, k) = channel_unit(ch);
            t.rows.push(vec![
                Cell::code(id),
                Cell::code(ch),
                Cell::number(v * k),
                Cell::text(u),
            ]);
        }
    }
    t
}

fn sim_records(s: &SimOutcome) -> BTreeMap<String, figs::Records> {
    let mut out: BTreeMap<String, figs::Records> = BTreeMap::new();
    for (run, pred) in s.ds.runs.iter().zip(&s.preds) {
        for ch in ehva_model::runmodel::fitted_channels(run) {
            let (Some(y), Some(m)) = (run.table.get(ch), pred.channel(ch)) else {
                continue;
            };
            let rows = figs::measured_rows(run, ch);
            let e = out.entry(ch.to_string()).or_insert_with(|| figs::Records {
                timed: true,
                runs: Vec::new(),
            });
            e.timed &= run.t_s().is_some();
            e.runs.push((
                run.id.clone(),
                rows.iter()
                    .map(|&i| run.t_s().map(|t| t[i]).unwrap_or(i as f64))
                    .collect(),
                rows.iter().map(|&i| y[i] - m[i]).collect(),
            ));
        }
    }
    for rec in out.values_mut() {
        if !rec.timed {
            for r in rec.runs.iter_mut() {
                r.1 = (0..r.1.len()).map(|k| k as f64).collect();
            }
        }
    }
    out
}

fn model_param_rows(m: &ModelReport) -> Vec<ParameterRow> {
    m.free
        .iter()
        .filter_map(|k| {
            let v = *m.parameters.get(k)?;
            let se = m.stderr.get(k).copied().flatten();
            let ci = m.ci95.get(k).copied();
            let ci95 = match ci {
                Some([a, b]) if a.is_some() || b.is_some() => {
                    Some((a.unwrap_or(f64::NEG_INFINITY), b.unwrap_or(f64::INFINITY)))
                }
                _ => se.map(|s| (v - 1.96 * s, v + 1.96 * s)),
            };
            Some(ParameterRow {
                symbol: k.clone(),
                value: v,
                unit: unit_of(k),
                stderr: se,
                ci95,
                flags: Vec::new(),
            })
        })
        .collect()
}

/// The diagnosis's backward elimination and the detectability limits of the effects it did
/// not select (ehva_diagnosis::backward, ::detect).
fn diagnosis_backward_and_limits(r: &mut HtmlReport, d: &Diagnosis) {
    if !d.backward.is_empty() {
        r.subsection("Backward elimination");
        r.paragraph("Each selected effect against the model holding all the others, with the forward rules (LRT at the level it was admitted at, ΔAIC, ΔBIC, held-out gain); what no longer earns its place is dropped.");
        let mut t = Table::new(&[
            "round",
            "effect",
            "against",
            "LRT p",
            "ΔAIC",
            "ΔBIC",
            "held-out gain",
            "decision",
        ]);
        for b in &d.backward {
            let [p, a, bic, ho] = b.cells();
            t.rows.push(vec![
                Cell::text(b.round.to_string()).numeric(),
                Cell::code(&b.effect).warn(!b.kept),
                Cell::text(if b.against.is_empty() {
                    "baseline".to_string()
                } else {
                    b.against.join(" + ")
                }),
                Cell::text(p).numeric(),
                Cell::text(a).numeric(),
                Cell::text(bic).numeric(),
                Cell::text(ho).numeric(),
                Cell::text(&b.note),
            ]);
        }
        r.table(t);
    }
    if !d.detectability.is_empty() {
        r.subsection("Detectability of the effects not selected");
        r.paragraph(format!("The smallest magnitude of each effect this dataset would have revealed with {:.0} % power under the decision rules (linearised at the final model, effective-sample-size corrected; experiments/DIAGNOSIS.md checks it against full diagnoses).", 100.0 * ehva_diagnosis::detect::POWER));
        let mut t = Table::new(&[
            "effect",
            "detectable from",
            "non-centrality needed",
            "at the range's end",
        ]);
        for x in &d.detectability {
            t.rows.push(vec![
                Cell::code(&x.effect),
                Cell::text(x.limit_text()),
                Cell::text(format!("{:.1}", x.lambda_required)).numeric(),
                Cell::text(format!("{:.1}", x.lambda_max)).numeric(),
            ]);
        }
        r.table(t);
    }
}

/// A diagnose stage: verdict and summary, the baseline's misfit, each forward step, the
/// backward elimination and detectability, ambiguities, the final model, then the figures.
fn diagnose_section(r: &mut HtmlReport, st: &Stage, o: &DiagOutcome) -> Result<()> {
    let d: &Diagnosis = &o.diagnosis;
    let ds = &o.ds;
    stage_header(r, st, || {
        format!("Stage {}: diagnosis of {}", st.id, ds.meta.name)
    });
    r.note(format!("Verdict: {}", d.verdict));
    if let Some(b) = &d.detection_bound {
        r.paragraph(format!("Bound: {b}."));
    }
    r.key_values(diagnosis_summary(st, o));
    if !o.fixed.is_empty() {
        r.table(fixed_table(&o.fixed, &o.fixed_from));
    }
    r.subsection("What the baseline gets wrong");
    r.table(baseline_table(d));
    for step in &d.steps {
        diagnosis_step(r, st, d, step, &ds.meta.name)?;
    }
    diagnosis_backward_and_limits(r, d);
    diagnosis_ambiguities(r, d);
    diagnosis_final_model(r, d);
    diagnosis_figures(r, st, o)?;
    if !d.not_screened.is_empty() {
        r.paragraph("Not screened:");
        r.list(d.not_screened.iter().map(|(e, why)| format!("{e}: {why}")));
    }
    let dec = &d.settings.decimation_by_information;
    if !dec.is_empty() {
        r.paragraph(format!("{}:", ehva_diagnosis::report::DECIMATION_HEAD));
        r.list(dec.iter().map(|(id, x)| format!("{id}: {}", x.text())));
    }
    for w in &d.warnings {
        r.note(w.clone());
    }
    Ok(())
}

/// The key-value summary of a diagnosis: selection, ambiguity, gain and decision rules.
fn diagnosis_summary(st: &Stage, o: &DiagOutcome) -> [(String, String); 8] {
    let d = &o.diagnosis;
    let g = &d.gain;
    [
        ("dataset".to_string(), dataset_line(&o.ds, &st.dataset_key)),
        ("device".into(), d.kind.clone()),
        (
            "selected effects".into(),
            if d.selected.is_empty() { "none".into() } else { d.selected.join(", then ") },
        ),
        (
            "ambiguous".into(),
            if d.ambiguous.is_empty() {
                "none".into()
            } else {
                d.ambiguous.iter().map(|a| a.join(" / ")).collect::<Vec<_>>().join("; ")
            },
        ),
        (
            "known effects (from fixed parameters)".into(),
            if d.known_effects.is_empty() { "none".into() } else { d.known_effects.join(", ") },
        ),
        (
            "weighted RMS, training (1 = noise)".into(),
            format!(
                "baseline {:.3} → final {:.3} ({:+.1} %)",
                g.train_weighted_rms_baseline,
                g.train_weighted_rms_final,
                -100.0 * g.train_improvement
            ),
        ),
        (
            "weighted RMS, held out (leave one run out)".into(),
            match (g.heldout_weighted_rms_baseline, g.heldout_weighted_rms_final) {
                (Some(a), Some(b)) => format!("baseline {a:.3} → final {b:.3}"),
                _ => "not available".into(),
            },
        ),
        (
            "decision rules".into(),
            format!(
                "likelihood-ratio test at α = {} (Bonferroni over the candidates screened), ΔAIC < 0 and ΔBIC < 0, then a better leave-one-run-out prediction",
                d.settings.alpha
            ),
        ),
    ]
}

/// The baseline's residuals per run and channel.
fn baseline_table(d: &Diagnosis) -> Table {
    let mut t = Table::new(&[
        "run/channel",
        "RMS",
        "bias",
        "× noise",
        "white (Ljung-Box p)",
        "worst phase",
    ])
    .with_caption("Baseline residuals per run and channel (model − data, every row)");
    for (id, ra) in &d.baseline.runs {
        for (ch, c) in &ra.channels {
            let (u, k) = channel_unit(ch);
            let worst = c
                .worst_phase()
                .map(|p| {
                    format!(
                        "{} ({:.0} % of the squared error)",
                        p.phase,
                        100.0 * p.share
                    )
                })
                .unwrap_or_default();
            t.rows.push(vec![
                Cell::code(format!("{id}/{ch}")),
                Cell::text(format!("{} {u}", sig(c.rms * k))).numeric(),
                Cell::text(format!("{} {u}", sig(c.bias * k))).numeric(),
                Cell::text(format!("{:.1}", c.weighted_rms)).numeric(),
                Cell::text(format!(
                    "{} ({})",
                    if c.whiteness.white { "yes" } else { "no" },
                    ehva_diagnosis::report::format_p(c.whiteness.ljung_box_p)
                )),
                Cell::text(worst),
            ]);
        }
    }
    t
}

/// One forward step: its candidates, the decision and the candidate-ranking figure.
fn diagnosis_step(
    r: &mut HtmlReport,
    st: &Stage,
    d: &Diagnosis,
    step: &Step,
    dsname: &str,
) -> Result<()> {
    r.subsection(format!(
        "Step {}: candidates against {}",
        step.index,
        if step.model.is_empty() {
            "the baseline".to_string()
        } else {
            format!("baseline + {}", step.model.join(" + "))
        }
    ));
    r.paragraph(format!(
        "{} candidates screened; per-test level {:.1e}.",
        step.screened, step.level
    ));
    r.table(candidates_table(step));
    r.paragraph(format!("Decision: {}", step.decision));
    if st.figures.contains(&FigureKind::CandidateRanking) {
        if let Some(svg) = figs::candidate_ranking(
            d,
            step.index,
            &format!("Candidate effects, step {} ({dsname})", step.index),
        )? {
            r.figure(
                &format!("{}-candidates-step{}", st.id, step.index),
                "Candidate ranking: bars are the AIC gain of adding each effect to the current model (refitted candidates; screened-out ones are not scored). Selected in blue; the dashed line is ΔAIC = 0.",
                svg,
            )?;
        }
    }
    Ok(())
}

/// The candidates of one forward step against the decision rules.
fn candidates_table(step: &Step) -> Table {
    let mut t = Table::new(&[
        "effect",
        "refitted",
        "LR",
        "LRT p",
        "ΔAIC",
        "ΔBIC",
        "held-out gain",
        "decision",
    ]);
    for c in &step.candidates {
        let num = |v: Option<f64>, f: &dyn Fn(f64) -> String| match v {
            Some(x) => Cell::text(f(x)).numeric(),
            None => Cell::text("-").numeric(),
        };
        t.rows.push(vec![
            Cell::code(&c.effect).warn(c.selected),
            Cell::text(if c.refitted { "yes" } else { "no" }),
            num(c.lr, &|x| format!("{x:.1}")),
            num(c.lrt_p, &ehva_diagnosis::report::format_p),
            num(c.delta_aic, &|x| format!("{x:.1}")),
            num(c.delta_bic, &|x| format!("{x:.1}")),
            num(c.heldout_gain, &|x| format!("{:+.1} %", 100.0 * x)),
            Cell::text(&c.note),
        ]);
    }
    t
}

/// Effects the data cannot tell apart, each with the experiments that would separate them.
fn diagnosis_ambiguities(r: &mut HtmlReport, d: &Diagnosis) {
    for a in &d.ambiguities {
        let items: Vec<String> = a
            .separating_experiment
            .iter()
            .enumerate()
            .map(|(k, e)| format!("{} / {}: {e}", a.effects[0], a.effects[k + 1]))
            .collect();
        r.note(format!(
            "Ambiguous: {} (separating experiments below)",
            a.effects.join(" / ")
        ));
        r.list(items);
    }
}

/// The final model's estimates, how the baseline estimates moved, and the RMS of both.
fn diagnosis_final_model(r: &mut HtmlReport, d: &Diagnosis) {
    r.subsection("Final model");
    r.paragraph(format!(
        "Effects: {}. Estimates with standard errors; 95 % intervals from profiles where computed, else Wald (value ± 1.96 s.e.).",
        effects_text(&d.final_model.effects)
    ));
    r.parameter_table(&model_param_rows(&d.final_model));
    if !d.parameter_shift.is_empty() {
        let mut t = Table::new(&["parameter", "baseline", "final", "shift (baseline s.e.)", "biased"])
            .with_caption("How the baseline estimates moved when the effects were added (|shift| > 2 baseline standard errors: biased by the missing effect)");
        for p in &d.parameter_shift {
            t.rows.push(vec![
                Cell::code(&p.symbol),
                Cell::number(p.baseline),
                Cell::number(p.final_value),
                p.z.map(|z| Cell::text(format!("{z:+.1}")).numeric())
                    .unwrap_or_else(|| Cell::text("-").numeric()),
                Cell::text(if p.biased { "yes" } else { "no" }).warn(p.biased),
            ]);
        }
        r.table(t);
    }
    r.table(gain_table(d));
}

/// Training and held-out RMS of the baseline and the final model per run and channel.
fn gain_table(d: &Diagnosis) -> Table {
    let mut t = Table::new(&["run/channel", "training RMS baseline", "training RMS final", "held-out RMS baseline", "held-out RMS final", "unit"])
        .with_caption("Baseline against the extended model: RMS per run and channel (every row; held out = the run predicted by the model refitted without it)");
    let scaled = |v: Option<f64>, k: f64| {
        v.map(|v| Cell::number(v * k))
            .unwrap_or_else(|| Cell::text("-").numeric())
    };
    for (id, chans) in &d.gain.runs {
        for (ch, c) in chans {
            let (u, k) = channel_unit(ch);
            t.rows.push(vec![
                Cell::code(format!("{id}/{ch}")),
                Cell::number(c.train_rms_baseline * k),
                Cell::number(c.train_rms_final * k),
                scaled(c.heldout_rms_baseline, k),
                scaled(c.heldout_rms_final, k),
                Cell::text(u),
            ]);
        }
    }
    t
}

/// Baseline against extended model, residuals of the final model, then the data figures.
fn diagnosis_figures(r: &mut HtmlReport, st: &Stage, o: &DiagOutcome) -> Result<()> {
    let d = &o.diagnosis;
    let ds = &o.ds;
    if st.figures.contains(&FigureKind::BaselineVsExtended) {
        for (run, ch) in figs::comparison_pairs(d, 2) {
            if let Some(svg) = figs::baseline_vs_extended(
                ds,
                d,
                &run,
                &ch,
                &format!("Baseline against extended model, {run}, {ch}"),
            )? {
                r.figure(
                    &format!("{}-baseline-vs-extended-{}-{}", st.id, run.to_lowercase(), ch.to_lowercase().replace('_', "-")),
                    format!(
                        "Run {run}, channel {ch}: measured, the baseline fit (dashed) and the extended model (solid; {}); below, the residuals of both with their RMS.",
                        if d.selected.is_empty() { "nothing selected, equal to the baseline".to_string() } else { format!("baseline + {}", d.selected.join(" + ")) }
                    ),
                    svg,
                )?;
            }
        }
    }
    if st.figures.contains(&FigureKind::Residuals) {
        residual_figures(
            r,
            st,
            figs::diag_records(ds, &d.final_model),
            "final model of the diagnosis",
        )?;
    }
    let v = view(
        ds,
        o.preds.iter().map(|p| p.as_ref()).collect(),
        o.effects,
        st,
    );
    data_figures(r, st, &v, &ds.meta.name)
}

fn gate_section(r: &mut HtmlReport, study: &Study, gate: &[GateResult], block: &str) {
    r.section("Residual gate");
    if gate.is_empty() {
        r.paragraph("This study sets no residual thresholds.");
    } else {
        r.paragraph(format!(
            "The command ehva check {} re-runs the gated fits (no profiles, no figures) and fails when an RMS exceeds its limit. Each limit is the RMS measured when it was set plus a stated margin; limits are never loosened to pass.",
            study.file.display()
        ));
        let mut t = Table::new(&[
            "stage", "run", "channel", "RMS now", "measured", "margin", "limit", "status",
        ]);
        for g in gate {
            let (u, k) = channel_unit(&g.channel);
            let f = |v: f64| Cell::text(format!("{} {u}", sig(v * k))).numeric();
            t.rows.push(vec![
                Cell::code(&g.stage),
                Cell::code(&g.run),
                Cell::code(&g.channel),
                g.rms
                    .map(f)
                    .unwrap_or_else(|| Cell::text("failed").warn(true)),
                f(g.measured_rms),
                Cell::text(format!("{:.0} %", 100.0 * g.margin)).numeric(),
                f(g.limit),
                Cell::text(if g.pass { "pass" } else { "FAIL" }).warn(!g.pass),
            ]);
        }
        r.table(t);
    }
    if !block.is_empty() {
        r.paragraph("Thresholds from the values this run measured (what ehva run prints), ready to paste into the study file:");
        r.preformatted(block.to_string());
    }
}

/// How a fit's effects compare with what a diagnosis stage of the same dataset selected.
fn diagnosis_note(study: &Study, outcomes: &[(String, Outcome)], f: &FitOutcome) -> Option<String> {
    let mut notes = Vec::new();
    for (st, (_, o)) in study.stages.iter().zip(outcomes) {
        let Outcome::Diagnose(d) = o else { continue };
        if d.ds.meta.name != f.ds.meta.name {
            continue;
        }
        let mut sel = d.diagnosis.selected.clone();
        sel.sort();
        let mut mine = f.fit.effects.clone();
        mine.sort();
        let list = |v: &[String]| {
            if v.is_empty() {
                "none".to_string()
            } else {
                v.join(", ")
            }
        };
        notes.push(if sel == mine {
            format!(
                "Effects as selected by the diagnosis in stage {} ({}).",
                st.id,
                list(&d.diagnosis.selected)
            )
        } else {
            format!(
                "Note: the diagnosis in stage {} selected {}; this fit uses {}.",
                st.id,
                list(&d.diagnosis.selected),
                list(&f.fit.effects)
            )
        });
    }
    (!notes.is_empty()).then(|| notes.join(" "))
}

/// The report page of a study run.
pub fn report(
    study: &Study,
    outcomes: &[(String, Outcome)],
    gate: &[GateResult],
    block: &str,
) -> Result<HtmlReport> {
    let mut r = HtmlReport::new(study.title.clone());
    r.subtitle(format!(
        "Study {} (ehva-study/1), {} stages; reproduce with: ehva run {}",
        study.name,
        study.stages.len(),
        study.file.display()
    ));
    r.section("Study");
    if let Some(d) = &study.description {
        for p in d.split("\n\n") {
            let p = p.split_whitespace().collect::<Vec<_>>().join(" ");
            if !p.is_empty() {
                r.paragraph(p);
            }
        }
    }
    let mut t = Table::new(&["stage", "kind", "dataset", "fixed from", "effects"]);
    for st in &study.stages {
        t.rows.push(vec![
            Cell::code(&st.id),
            Cell::text(st.kind.as_str()),
            Cell::code(&st.dataset_key),
            Cell::text(if st.fix_from.is_empty() {
                "-".into()
            } else {
                st.fix_from.join(", ")
            }),
            Cell::text(if st.effects.is_empty() {
                "-".into()
            } else {
                st.effects.join(", ")
            }),
        ]);
    }
    r.table(
        t.with_caption("Stages, run in this order; a stage may fix parameters from an earlier one"),
    );
    for (st, (_, o)) in study.stages.iter().zip(outcomes) {
        match o {
            Outcome::Fit(f) => fit_section(
                &mut r,
                st,
                f,
                st.profiles,
                diagnosis_note(study, outcomes, f),
            )?,
            Outcome::Simulate(s) => simulate_section(&mut r, st, s)?,
            Outcome::Diagnose(d) => diagnose_section(&mut r, st, d)?,
        }
    }
    super::er::section(&mut r, &super::er::evaluate(&study.claims, outcomes));
    gate_section(&mut r, study, gate, block);
    r.section("Reproduce");
    r.preformatted(format!(
        "cargo run --release -- run {f}\ncargo run --release -- check {f}",
        f = study.file.display()
    ));
    Ok(r)
}

/// The page of a single diagnosis (`ehva diagnose --report`): the diagnose section of a
/// study page under its own title, and the command that reproduces it.
pub fn diagnosis_report(st: &Stage, o: &DiagOutcome, command: &str) -> Result<HtmlReport> {
    let mut r = HtmlReport::new(format!("Diagnosis of {}", o.ds.meta.name));
    r.subtitle(format!("ehva diagnose; reproduce with: {command}"));
    diagnose_section(&mut r, st, o)?;
    r.section("Reproduce");
    r.preformatted(command.to_string());
    Ok(r)
}

/// `results.json`: every stage's result, the gate and the suggested thresholds (sorted keys,
/// no timings).
pub fn results_json(
    study: &Study,
    outcomes: &[(String, Outcome)],
    gate: &[GateResult],
    suggestions: &[Suggestion],
) -> Result<Value> {
    let mut stages = Vec::new();
    for (st, (_, o)) in study.stages.iter().zip(outcomes) {
        let body = match o {
            Outcome::Fit(f) => json!({
                "fit": serde_json::to_value(output::fit_json(&f.fit, &f.fixed))?,
                "fixed_from": f.fixed_from,
                "thinned_rows": f.thinned,
            }),
            Outcome::Simulate(s) => {
                let mut runs = serde_json::Map::new();
                for ((run, m), rpm) in s.ds.runs.iter().zip(&s.metrics).zip(&s.rpm) {
                    let mut e = serde_json::Map::new();
                    if let Some(m) = m {
                        for (name, _, _) in METRICS {
                            e.insert(name.to_string(), json!(metric_of(m, name)));
                        }
                        e.insert("engine_speed_rpm".into(), json!(rpm));
                    }
                    if let Some(rms) = s.rms.get(&run.id) {
                        e.insert("rms".into(), json!(rms));
                    }
                    runs.insert(run.id.clone(), Value::Object(e));
                }
                let reference = st.reference.as_ref().map(|rf| {
                    let rows: Vec<Value> = reference_rows(st, s)
                        .into_iter()
                        .map(|(id, simv, refv, dev, sr, rr)| {
                            json!({"run": id, "simulated": simv, "reference": refv, "deviation": dev,
                                   "simulated_ratio": sr, "reference_ratio": rr})
                        })
                        .collect();
                    json!({"metric": rf.metric, "source": rf.source, "ratio_to": rf.ratio_to, "rows": rows})
                });
                json!({
                    "runs": runs,
                    "fixed": s.fixed,
                    "fixed_from": s.fixed_from,
                    "effects": s.model.effects.iter().map(|e| e.name()).collect::<Vec<_>>(),
                    "reference": reference,
                })
            }
            Outcome::Diagnose(d) => {
                json!({"diagnosis": d.diagnosis, "fixed_from": d.fixed_from})
            }
        };
        stages.push(json!({
            "id": st.id,
            "kind": st.kind.as_str(),
            "dataset": o.dataset().meta.name,
            "dataset_path": st.dataset_key,
            "result": body,
        }));
    }
    let mut out = json!({
        "format": "ehva-study-results/1",
        "study": study.name,
        "title": study.title,
        "file": study.file.display().to_string(),
        "stages": stages,
        "gate": gate,
        "suggested_thresholds": suggestions,
    });
    // only studies with [[claim]] tables carry the key (the others' bytes stay as they were)
    if !study.claims.is_empty() {
        out["claims"] = super::er::json(&super::er::evaluate(&study.claims, outcomes));
    }
    Ok(out)
}
