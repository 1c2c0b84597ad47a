//! Study pieces first needed by the ER servovalve (seed 002, MODEL.md 6), written for any
//! device: the figures `er_static_law` (drop against flow per field, seed 002 Fig. 6),
//! `bode` (amplitude and phase of every `frequency_response` run against frequency) and
//! `er_flow` (output flow against control pressure and against field, Figs. 15-16), and the
//! study's `[[claim]]` table: a paper's stated figures against the model's values.

use std::collections::{BTreeMap, BTreeSet};

use crate::Result;
use serde_json::{json, Value};

use ehva_data::{Run, TestKind};
use ehva_model::runmodel::Prediction;
use ehva_report::{Axis, Cell, Color, Figure, HtmlReport, Panel, RefLine, Series, Table, Unit};

use super::exec::Outcome;
use super::figs::View;
use super::spec::{Stage, StudyError};

// --- figures ------------------------------------------------------------------------------

/// The runs of `test` with their predictions.
fn runs_of<'a>(v: &'a View, test: TestKind) -> Vec<(&'a Run, Option<&'a Prediction>)> {
    v.ds.runs
        .iter()
        .zip(v.preds.iter().copied())
        .filter(|(r, _)| r.test == test)
        .collect()
}

/// Measured points and model line of `y` against `x` for one run, coloured `k`.
fn xy_series(
    run: &Run,
    pred: Option<&Prediction>,
    x: &[f64],
    ch: &str,
    label: &str,
    k: usize,
) -> Vec<Series> {
    let mut out = Vec::new();
    if let Some(y) = run.table.get(ch) {
        out.push(
            Series::points(format!("{label} measured"), x.to_vec(), y.to_vec())
                .with_color(Color::Palette(k)),
        );
    }
    if let Some(y) = pred.and_then(|p| p.channel(ch)) {
        out.push(
            Series::line(format!("{label} model"), x.to_vec(), y.to_vec())
                .with_color(Color::Palette(k))
                .with_stroke(2),
        );
    }
    out
}

/// Seed 002 Fig. 6: one ER valve's pressure drop against flow, one curve per field.
pub fn static_law(v: &View, title: &str) -> Result<String> {
    let mut p = Panel::new(
        "ER valve pressure drop, 60 °C",
        Axis::flow_lpm(),
        Axis::new("pressure drop Δp", Unit::bar()),
    );
    for (k, (run, pred)) in runs_of(v, TestKind::ErPressureDrop).into_iter().enumerate() {
        let (Some(q), Some(e)) = (run.table.get("q_m3s"), run.table.get("e_kVmm")) else {
            continue;
        };
        let label = match e.first() {
            Some(e0) if e.iter().all(|x| x == e0) => format!("{e0:.1} kV/mm"),
            _ => run.id.clone(),
        };
        p.series.extend(xy_series(run, pred, q, "dp_Pa", &label, k));
    }
    p.include_zero_y = true;
    Ok(Figure::new(title, vec![p], 1).render()?)
}

/// Output flow against control pressure (Fig. 15) and against field amplitude (Fig. 16).
pub fn flow(v: &View, title: &str) -> Result<String> {
    let mut panels = Vec::new();
    for (test, label, axis, col) in [
        (
            TestKind::FlowVsControlPressure,
            "a) flow against control pressure p_A − p_B",
            Axis::new("control pressure p_A − p_B", Unit::bar()),
            "pd_Pa",
        ),
        (
            TestKind::FlowVsField,
            "b) flow against field amplitude e_a",
            Axis::new("field amplitude e_a", Unit::new("kV/mm", 1.0)),
            "e_kVmm",
        ),
    ] {
        let runs = runs_of(v, test);
        if runs.is_empty() {
            continue;
        }
        let mut p = Panel::new(label, axis, Axis::new("load flow q_L", Unit::l_per_min()));
        for (k, (run, pred)) in runs.into_iter().enumerate() {
            if let Some(x) = run.table.get(col) {
                let name = v.titles.get(&run.id).cloned().unwrap_or(run.id.clone());
                p.series.extend(xy_series(run, pred, x, "q_m3s", &name, k));
            }
        }
        p.include_zero_y = true;
        panels.push(p);
    }
    let n = panels.len().max(1);
    Ok(Figure::new(title, panels, n).render()?)
}

/// `log10 f` of each frequency (the report's axes are linear).
fn log_f(f: &[f64]) -> Vec<f64> {
    f.iter().map(|x| x.log10()).collect()
}

/// Bode plot of one `frequency_response` run: amplitude (with the -3 dB line) and phase
/// against `log10 f`; markers measured, lines the model.
pub fn bode(run: &Run, pred: Option<&Prediction>, title: &str) -> Result<String> {
    let x = log_f(run.table.get("f_Hz").unwrap_or(&[]));
    let fax = || Axis::new("frequency, log10(f / Hz)", Unit::none());
    let mut amp = Panel::new(
        "a) amplitude ratio",
        fax(),
        Axis::new("amplitude", Unit::new("dB", 1.0)),
    )
    .with_hline(RefLine::new(-3.0, "−3 dB"));
    let mut ph = Panel::new("b) phase", fax(), Axis::new("phase", Unit::new("deg", 1.0)));
    amp.series = xy_series(run, pred, &x, "amplitude_dB", "", 0);
    ph.series = xy_series(run, pred, &x, "phase_deg", "", 0);
    for s in amp.series.iter_mut().chain(ph.series.iter_mut()) {
        s.label = s.label.trim().to_string();
    }
    if let Some(Prediction::Traces(t)) = pred {
        if let Some(f3) = t.metrics.get("f_3db_hz") {
            amp = amp.with_note(format!("model −3 dB at {f3:.0} Hz"));
        }
    }
    Ok(Figure::new(title, vec![amp, ph], 2).render()?)
}

/// Adds the ER-style figures a stage asks for to `r` (`name` prefix per stage).
pub fn figures(
    r: &mut HtmlReport,
    st: &Stage,
    v: &View,
    dsname: &str,
    kind: super::spec::FigureKind,
) -> Result<()> {
    use super::spec::FigureKind as F;
    let name = format!("{}-{}", st.id, kind.name().replace('_', "-"));
    match kind {
        F::ErStaticLaw => {
            r.figure(
                &name,
                format!("Pressure drop of one ER valve against flow, one colour per field strength (seed 002 Fig. 6 conditions), {dsname}; markers measured, lines the model of this stage (MODEL.md 6.1)."),
                static_law(v, &format!("ER valve static law, {dsname}"))?,
            )?;
        }
        F::ErFlow => {
            r.figure(
                &name,
                format!("Output flow of the main stage at no load against the control pressure difference (seed 002 Fig. 15) and against the field amplitude about the bias (Fig. 16), {dsname}; MODEL.md 6.3."),
                flow(v, &format!("Main-stage flow, {dsname}"))?,
            )?;
        }
        F::Bode => {
            for (run, pred) in runs_of(v, TestKind::FrequencyResponse) {
                let title = v.titles.get(&run.id).cloned().unwrap_or(run.id.clone());
                r.figure(
                    &format!("{name}-{}", run.id.replace('_', "-")),
                    format!("Frequency response `{}`: amplitude relative to the reference frequency and phase against the input sine; markers measured, lines the model of this stage.", run.id),
                    bode(run, pred, &format!("Bode plot, {title}"))?,
                )?;
            }
        }
        _ => {}
    }
    Ok(())
}

// --- claims -------------------------------------------------------------------------------

/// How a paper's figure is to be met.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Relation {
    /// Within the tolerance of the paper's value.
    Approx,
    /// The paper says "at least": the model must not fall short by more than the tolerance.
    AtLeast,
}

/// One `[[claim]]`: a stated figure of a paper and where the model's value comes from.
#[derive(Debug, Clone, PartialEq)]
pub struct Claim {
    pub name: String,
    /// The stage whose predictions hold the value, and the run.
    pub stage: String,
    pub run: String,
    /// A channel value at a row, or a run metric (`f_3db_hz`).
    pub channel: Option<(String, usize)>,
    pub metric: Option<String>,
    pub paper: f64,
    pub unit: String,
    /// Display unit per SI unit (`60000` for L/min from m^3/s).
    pub per_si: f64,
    pub relation: Relation,
    pub tolerance: f64,
    pub source: String,
    /// Why a row may fail, or how the value is read.
    pub note: Option<String>,
}

const CLAIM_KEYS: &[&str] = &[
    "name",
    "stage",
    "run",
    "channel",
    "row",
    "metric",
    "paper",
    "unit",
    "per_si",
    "relation",
    "tolerance",
    "source",
    "note",
];

/// Parses the study's `[[claim]]` tables; `stages` are the study's stage ids.
pub fn parse_claims(
    file: &str,
    root: &toml::Table,
    stages: &[String],
) -> Result<Vec<Claim>, StudyError> {
    let err = |key: String, message: String| StudyError {
        file: file.to_string(),
        key,
        message,
    };
    let Some(v) = root.get("claim") else {
        return Ok(Vec::new());
    };
    let toml::Value::Array(items) = v else {
        return Err(err("claim".into(), "expected [[claim]] tables".into()));
    };
    let mut out: Vec<Claim> = Vec::new();
    let mut names = BTreeSet::new();
    for (i, item) in items.iter().enumerate() {
        let at = |k: &str| format!("claim[{i}].{k}");
        let toml::Value::Table(t) = item else {
            return Err(err(format!("claim[{i}]"), "expected a table".into()));
        };
        if let Some(k) = t.keys().find(|k| !CLAIM_KEYS.contains(&k.as_str())) {
            return Err(err(
                at(k),
                format!("unknown key for a claim (known: {})", CLAIM_KEYS.join(", ")),
            ));
        }
        let text = |k: &str| -> Result<Option<String>, StudyError> {
            match t.get(k) {
                None => Ok(None),
                Some(toml::Value::String(s)) => Ok(Some(s.clone())),
                Some(_) => Err(err(at(k), "expected a string".into())),
            }
        };
        let num = |k: &str| -> Result<Option<f64>, StudyError> {
            match t.get(k) {
                None => Ok(None),
                Some(toml::Value::Float(x)) if x.is_finite() => Ok(Some(*x)),
                Some(toml::Value::Integer(x)) => Ok(Some(*x as f64)),
                Some(_) => Err(err(at(k), "expected a finite number".into())),
            }
        };
        let need = |k: &str, v: Option<String>| v.ok_or_else(|| err(at(k), "missing".into()));
        let name = need("name", text("name")?)?;
        if !names.insert(name.clone()) {
            return Err(err(at("name"), format!("a second claim `{name}`")));
        }
        let stage = need("stage", text("stage")?)?;
        if !stages.contains(&stage) {
            return Err(err(
                at("stage"),
                format!("no stage `{stage}` in this study"),
            ));
        }
        let channel = match (text("channel")?, num("row")?) {
            (Some(c), Some(r)) if r >= 0.0 && r.fract() == 0.0 => Some((c, r as usize)),
            (Some(_), _) => {
                return Err(err(
                    at("row"),
                    "a channel claim needs `row` (0-based)".into(),
                ))
            }
            (None, _) => None,
        };
        let metric = text("metric")?;
        if channel.is_some() == metric.is_some() {
            return Err(err(
                at("channel"),
                "give either `channel` with `row`, or `metric`".into(),
            ));
        }
        let relation = match text("relation")?.as_deref() {
            None | Some("approx") => Relation::Approx,
            Some("at_least") => Relation::AtLeast,
            Some(o) => {
                return Err(err(
                    at("relation"),
                    format!("`{o}`: expected `approx` or `at_least`"),
                ))
            }
        };
        let tolerance = num("tolerance")?.unwrap_or(0.10);
        if !(tolerance > 0.0 && tolerance < 1.0) {
            return Err(err(at("tolerance"), "must lie in (0, 1)".into()));
        }
        let per_si = num("per_si")?.unwrap_or(1.0);
        if per_si <= 0.0 {
            return Err(err(at("per_si"), "must be positive".into()));
        }
        out.push(Claim {
            name,
            stage,
            run: need("run", text("run")?)?,
            channel,
            metric,
            paper: num("paper")?.ok_or_else(|| err(at("paper"), "missing".into()))?,
            unit: need("unit", text("unit")?)?,
            per_si,
            relation,
            tolerance,
            source: need("source", text("source")?)?,
            note: text("note")?,
        });
    }
    Ok(out)
}

/// A claim evaluated on the study's outcomes.
#[derive(Debug, Clone)]
pub struct ClaimRow {
    pub claim: Claim,
    /// The model's value in the claim's unit (`None`: not available, with `why`).
    pub model: Option<f64>,
    pub why: Option<String>,
}

impl ClaimRow {
    /// `model / paper - 1`.
    pub fn deviation(&self) -> Option<f64> {
        self.model.map(|m| m / self.claim.paper - 1.0)
    }
    /// Whether the model meets the paper's figure within the tolerance.
    pub fn holds(&self) -> bool {
        match (self.deviation(), self.claim.relation) {
            (Some(d), Relation::Approx) => d.abs() <= self.claim.tolerance,
            (Some(d), Relation::AtLeast) => d >= -self.claim.tolerance,
            (None, _) => false,
        }
    }
}

fn stage_prediction(o: &Outcome, run: usize) -> Option<&Prediction> {
    match o {
        Outcome::Fit(f) => f.preds.get(run).and_then(Option::as_ref),
        Outcome::Simulate(s) => s.preds.get(run),
        Outcome::Diagnose(d) => d.preds.get(run).and_then(Option::as_ref),
    }
}

/// The model's value of `c` from the outcomes of the study's stages.
fn model_value(c: &Claim, outcomes: &[(String, Outcome)]) -> Result<f64, String> {
    let (_, o) = outcomes
        .iter()
        .find(|(id, _)| *id == c.stage)
        .ok_or_else(|| format!("stage `{}` did not run", c.stage))?;
    let k = o
        .dataset()
        .runs
        .iter()
        .position(|r| r.id == c.run)
        .ok_or_else(|| format!("stage `{}` has no run `{}`", c.stage, c.run))?;
    let pred =
        stage_prediction(o, k).ok_or_else(|| format!("run `{}` was not simulated", c.run))?;
    let si = match (&c.channel, &c.metric) {
        (Some((ch, row)), _) => *pred
            .channel(ch)
            .and_then(|v| v.get(*row))
            .ok_or_else(|| format!("run `{}` has no model `{ch}` at row {row}", c.run))?,
        (None, Some(m)) => match pred {
            Prediction::Traces(t) => *t.metrics.get(m).ok_or_else(|| {
                format!(
                    "run `{}` has no metric `{m}` (e.g. no −3 dB crossing in its frequency range)",
                    c.run
                )
            })?,
            _ => return Err(format!("run `{}` has no metrics", c.run)),
        },
        (None, None) => unreachable!("checked by parse_claims"),
    };
    Ok(si * c.per_si)
}

/// Evaluates every claim.
pub fn evaluate(claims: &[Claim], outcomes: &[(String, Outcome)]) -> Vec<ClaimRow> {
    claims
        .iter()
        .map(|c| match model_value(c, outcomes) {
            Ok(v) => ClaimRow {
                claim: c.clone(),
                model: Some(v),
                why: None,
            },
            Err(why) => ClaimRow {
                claim: c.clone(),
                model: None,
                why: Some(why),
            },
        })
        .collect()
}

/// `v` to 4 significant digits.
fn sig4(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let digits = (3 - v.abs().log10().floor() as i32).max(0) as usize;
    format!("{v:.digits$}")
}

/// The report's claims section.
pub fn section(r: &mut HtmlReport, rows: &[ClaimRow]) {
    if rows.is_empty() {
        return;
    }
    r.section("Claims: the paper against the model");
    let mut t = Table::new(&[
        "claim",
        "paper",
        "model",
        "unit",
        "deviation",
        "holds",
        "source",
        "note",
    ]);
    for row in rows {
        let c = &row.claim;
        let paper = match c.relation {
            Relation::Approx => sig4(c.paper),
            Relation::AtLeast => format!("≥ {}", sig4(c.paper)),
        };
        let note = [c.note.clone(), row.why.clone()]
            .into_iter()
            .flatten()
            .collect::<Vec<_>>()
            .join(" ");
        t.rows.push(vec![
            Cell::code(&c.name),
            Cell::text(paper).numeric(),
            Cell::text(row.model.map_or("-".into(), sig4)).numeric(),
            Cell::text(&c.unit),
            Cell::text(
                row.deviation()
                    .map_or("-".into(), |d| format!("{:+.1} %", 100.0 * d)),
            )
            .numeric(),
            Cell::text(if row.holds() { "yes" } else { "no" }).warn(!row.holds()),
            Cell::text(&c.source),
            Cell::text(if note.is_empty() { "-".into() } else { note }),
        ]);
    }
    r.table(t.with_caption(format!(
        "Each claim holds when the model is within its tolerance of the paper (10 % unless stated; `≥`: the model may exceed the paper's figure); {} of {} hold",
        rows.iter().filter(|r| r.holds()).count(),
        rows.len()
    )));
}

/// `results.json`'s `claims`: `<name> = {paper, model, unit, ...}`.
pub fn json(rows: &[ClaimRow]) -> Value {
    let mut m = BTreeMap::new();
    for row in rows {
        let c = &row.claim;
        m.insert(
            c.name.clone(),
            json!({
                "paper": c.paper,
                "model": row.model,
                "unit": c.unit,
                "relation": match c.relation { Relation::Approx => "approx", Relation::AtLeast => "at_least" },
                "tolerance": c.tolerance,
                "deviation": row.deviation(),
                "holds": row.holds(),
                "source": c.source,
                "note": c.note,
                "unavailable": row.why,
                "stage": c.stage,
                "run": c.run,
            }),
        );
    }
    json!(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Vec<Claim>, StudyError> {
        let root: toml::Table = text.parse().unwrap();
        parse_claims("s.toml", &root, &["figures".to_string()])
    }

    const OK: &str = r#"
[[claim]]
name = "bw"
stage = "figures"
run = "r"
metric = "f_3db_hz"
paper = 233.0
unit = "Hz"
source = "paper"
"#;

    #[test]
    fn claims_parse_and_bad_ones_name_their_key() {
        let c = parse(OK).unwrap();
        assert_eq!(c[0].relation, Relation::Approx);
        assert_eq!(c[0].tolerance, 0.10);
        assert_eq!(c[0].metric.as_deref(), Some("f_3db_hz"));
        for (edit, key) in [
            (
                OK.replace("stage = \"figures\"", "stage = \"fig\""),
                "claim[0].stage",
            ),
            (
                OK.replace("metric = \"f_3db_hz\"", "channel = \"q_m3s\""),
                "claim[0].row",
            ),
            (
                OK.replace("unit = \"Hz\"", "unit = \"Hz\"\nrow = 1\nchannel = \"q\""),
                "claim[0].channel",
            ),
            (
                OK.replace("paper = 233.0", "paper = 233.0\nsigma = 1"),
                "claim[0].sigma",
            ),
            (
                OK.replace("paper = 233.0", "paper = 233.0\nrelation = \"most\""),
                "claim[0].relation",
            ),
            (format!("{OK}{OK}"), "claim[1].name"),
        ] {
            let e = parse(&edit).unwrap_err();
            assert_eq!(e.key, key, "{e}");
        }
    }

    #[test]
    fn a_claim_holds_within_its_tolerance_or_above_for_at_least() {
        let mut c = parse(OK).unwrap().remove(0);
        let row = |c: &Claim, m: f64| ClaimRow {
            claim: c.clone(),
            model: Some(m),
            why: None,
        };
        assert!(row(&c, 256.0).holds());
        assert!(!row(&c, 257.0).holds());
        assert!(!row(&c, 209.0).holds());
        c.relation = Relation::AtLeast;
        assert!(row(&c, 5000.0).holds());
        assert!(!row(&c, 209.0).holds());
        let none = ClaimRow {
            claim: c,
            model: None,
            why: Some("no crossing".into()),
        };
        assert!(!none.holds());
        assert_eq!(sig4(1132.7676), "1133");
        assert_eq!(sig4(28.3052), "28.31");
    }
}
