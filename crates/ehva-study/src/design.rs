//! The work of `ehva design`: the closing command that seats the valve softly within a
//! closing-time limit, robust over draws from the fit's uncertainty (the search is in
//! `ehva-design`). Writes the commands as an inputs-only dataset, `design.json` and
//! optionally an HTML report; [`config_from_study`] reads a design study file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use ehva_data::{Column, Command as RunCommand, Dataset, InputKind, Run, Table, TestKind};
use ehva_design::assess::{assess, Assessment, Band};
use ehva_design::search::{check_reachable, optimise_from};
use ehva_design::{ClosingCommand, Design, DesignError, DesignSpec, LiftCase, Uncertainty};
use ehva_model::builder::{self, ModelSpec, ServovalveChoice};
use ehva_sim::Params;

use crate::{outdir, Error, Progress, Result};

mod report;

/// The settings of a design (the options of `ehva design`, the keys of a design study).
#[derive(Debug, Clone, PartialEq)]
pub struct DesignConfig {
    /// Lift dataset: its runs give the operating points and the recorded openings.
    pub dir: Option<PathBuf>,
    /// Fitted model (flat TOML); its `[stderr]` and `[ci95]` tables give the uncertainty.
    pub fix: Option<PathBuf>,
    /// Comma-separated effects to switch on.
    pub effects: String,
    /// Closing edge to first seat contact, at most (s).
    pub max_closing_time_s: f64,
    /// The search holds every draw this much inside the limit (s).
    pub closing_margin_s: f64,
    /// Output folder: an inputs-only dataset of the designed commands plus design.json.
    pub out: Option<PathBuf>,
    /// Further parameter files whose `[stderr]`/`[ci95]` tables add uncertainty.
    pub uncertainty: Vec<PathBuf>,
    /// Factor on the standard errors of the draws.
    pub sd_scale: f64,
    /// Relative floor of every drawn standard deviation.
    pub sd_floor: f64,
    /// Parameter draws the design is made robust over (the nominal model is the first).
    pub draws: usize,
    /// Independent draws for the reported 95 % bands.
    pub band_draws: usize,
    pub seed: u64,
    /// Closing-time limits of the trade-off curve (s), comma-separated; empty: the default
    /// multiples of T; `none`: no curve.
    pub tradeoff_s: String,
    pub tradeoff_draws: usize,
    /// Relative sd floors at which the designs are re-judged.
    pub tolerance: Vec<f64>,
    pub tolerance_draws: usize,
    /// Seating velocity a draw counts as on target at (m/s).
    pub target_m_s: f64,
    /// Random commands screened before the Nelder-Mead searches.
    pub screen: usize,
    /// Nelder-Mead searches and their iterations.
    pub starts: usize,
    pub iters: u64,
    /// Rounds of the polish on the sample grid.
    pub polish: usize,
    /// HTML report folder.
    pub report: Option<PathBuf>,
    /// `reduced` or `two-stage`.
    pub servovalve: String,
    /// Relative tolerance of the lift-trace integrator.
    pub rtol: f64,
}

impl Default for DesignConfig {
    fn default() -> Self {
        DesignConfig {
            dir: None,
            fix: None,
            effects: String::new(),
            max_closing_time_s: 8e-3,
            closing_margin_s: 1e-4,
            out: None,
            uncertainty: Vec::new(),
            sd_scale: 3.0,
            sd_floor: 0.0,
            draws: 16,
            band_draws: 64,
            seed: 1,
            tradeoff_s: String::new(),
            tradeoff_draws: 8,
            tolerance: vec![0.0025, 0.005, 0.01, 0.02],
            tolerance_draws: 32,
            target_m_s: 0.1,
            screen: 96,
            starts: 4,
            iters: 120,
            polish: 30,
            report: None,
            servovalve: "reduced".into(),
            rtol: ehva_sim::drive::SimOptions::default().rtol,
        }
    }
}

/// Everything designed for one run.
#[derive(Clone)]
pub struct RunDesign {
    case: LiftCase,
    robust: Design,
    nominal: Design,
    judged: Assessment,
    judged_nominal: Assessment,
    mode_a: Assessment,
    mode_b: Assessment,
    /// (T, worst seating velocity over the trade-off draws, feasible); `None`: below the
    /// fastest closing.
    tradeoff: Vec<(f64, Option<(f64, bool)>)>,
    /// Per relative sd floor: (robust, nominal) judged on its draws.
    tolerance: Vec<(f64, Assessment, Assessment)>,
}

fn bad(e: DesignError) -> Error {
    if e.is_bad_input() {
        Error::Input(e.to_string())
    } else {
        Error::Unfinished(e.to_string())
    }
}

/// Designs the closing commands of `a` and writes OUT (and the report); returns what to
/// print on stdout.
pub fn run(a: &DesignConfig, progress: &dyn Progress) -> Result<String> {
    let need = |v: &Option<PathBuf>, what: &str| v.clone().ok_or_else(|| Error::Input(what.into()));
    let dir = need(&a.dir, "a dataset DIR is required")?;
    let fix = need(&a.fix, "--fix is required")?;
    let out = need(&a.out, "--out is required")?;
    check_options(a)?;
    outdir::check_target(&out)?;
    if let Some(r) = &a.report {
        outdir::check_target(r)?;
    }
    let (ds, _) = builder::load_dataset(&dir)?;
    let lift: Vec<&Run> = ds
        .runs
        .iter()
        .filter(|r| r.test == TestKind::LiftTrace)
        .collect();
    if lift.is_empty() {
        return Err(Error::Input(format!(
            "{}: no lift_trace runs to design for (runs: {})",
            dir.display(),
            ds.run_ids()
        )));
    }
    let servovalve = ServovalveChoice::from_name(&a.servovalve)
        .ok_or_else(|| Error::Input(format!("--servovalve `{}` is unknown", a.servovalve)))?;
    let spec = ModelSpec {
        params_file: Some(fix.as_path()),
        effects: &a.effects,
        servovalve,
        rtol: a.rtol,
    };
    let (model, notes) = builder::build(&spec, &ds)?;
    for n in notes.iter().chain(&effect_notes(&fix, &a.effects)) {
        progress.line(&format!("note: {n}"));
    }
    let (widened, all) = draws_of(a, &fix, &model.params, progress)?;
    let cases: Vec<LiftCase> = lift
        .iter()
        .map(|run| {
            LiftCase::new(
                &model,
                &all,
                ds.device.kind,
                run,
                a.max_closing_time_s + 12e-3,
            )
        })
        .collect::<Result<_, _>>()
        .map_err(bad)?;
    let designs = design_runs(a, cases, &lift, &widened, &model.params, progress)?;
    let out_ds = command_dataset(&ds, &designs);
    let doc = design_json(&ds, a, &model.effects, &designs);
    let doc_text = serde_json::to_string_pretty(&doc)? + "\n";
    let mut stdout = String::new();
    // the report first: OUT may lie inside the report folder (the study keeps both there)
    if let Some(r) = &a.report {
        let page = report::page(&ds, a, &designs)?;
        outdir::write_atomically(r, |d| {
            page.write(d)?;
            std::fs::write(d.join("design.json"), &doc_text)?;
            Ok(())
        })?;
        stdout.push_str(&format!("report: {}\n", r.join("index.html").display()));
    }
    outdir::write_atomically(&out, |dir| {
        ehva_data::write(&out_ds, dir)?;
        std::fs::write(dir.join("design.json"), &doc_text)?;
        Ok(())
    })?;
    stdout.push_str(&summary(&designs, &out, a.max_closing_time_s));
    Ok(stdout)
}

/// The designs of every lift run, in order; runs with the operating point and opening of an
/// earlier one share its design.
fn design_runs(
    a: &DesignConfig,
    cases: Vec<LiftCase>,
    lift: &[&Run],
    widened: &Uncertainty,
    base: &Params,
    progress: &dyn Progress,
) -> Result<Vec<RunDesign>> {
    // the baselines: the mildest and the strongest closing level the dataset records
    let levels = cases.iter().map(|c| c.recorded_closing_v);
    let modes = (
        levels.clone().fold(f64::NEG_INFINITY, f64::max),
        levels.fold(f64::INFINITY, f64::min),
    );
    let mut designs: Vec<RunDesign> = Vec::new();
    let mut memo: BTreeMap<String, usize> = BTreeMap::new();
    for (k, (case, run)) in cases.into_iter().zip(lift).enumerate() {
        let key = operating_key(&case, run);
        if let Some(&j) = memo.get(&key) {
            progress.line(&format!(
                "design {}/{}: {} has the operating point and opening of {}: same design",
                k + 1,
                lift.len(),
                run.id,
                designs[j].case.id
            ));
            let mut copy = designs[j].clone();
            copy.case = case;
            designs.push(copy);
            continue;
        }
        progress.line(&format!("design {}/{}: {} ...", k + 1, lift.len(), run.id));
        let prior: Vec<ClosingCommand> = designs
            .iter()
            .flat_map(|d| [d.robust.command.clone(), d.nominal.command.clone()])
            .collect();
        let d = design_run(a, case, widened, base, modes, &prior, progress)?;
        memo.insert(key, designs.len());
        designs.push(d);
    }
    Ok(designs)
}

/// The widened uncertainty and the parameter sets: nominal, the design draws, the band draws.
fn draws_of(
    a: &DesignConfig,
    fix: &Path,
    base: &Params,
    progress: &dyn Progress,
) -> Result<(Uncertainty, Vec<Params>)> {
    let mut unc = Uncertainty::default();
    for f in std::iter::once(&fix.to_path_buf()).chain(&a.uncertainty) {
        read_uncertainty(f, &mut unc)?;
    }
    if unc.sd.is_empty() && a.sd_floor == 0.0 {
        progress.line(&format!(
            "note: no [stderr] or [ci95] in {} or --uncertainty files: every draw is the \
             nominal model (give --sd-floor for a robust design)",
            fix.display()
        ));
    }
    let widened = unc.widened(base, a.sd_scale, a.sd_floor);
    let design_draws = widened.draws(base, a.draws, a.seed).map_err(bad)?;
    let band = widened
        .draws(base, a.band_draws + 1, a.seed ^ 0xB4ED)
        .map_err(bad)?;
    let all = design_draws.iter().chain(&band[1..]).cloned().collect();
    Ok((widened, all))
}

/// Option checks before any work (bad input, exit 2).
fn check_options(a: &DesignConfig) -> Result<()> {
    let t = a.max_closing_time_s;
    let fail = |m: String| -> Result<()> { Err(Error::Input(m)) };
    if !(t.is_finite() && t > 0.0) {
        return fail(format!(
            "--max-closing-time-s {t} must be a positive number"
        ));
    }
    if a.draws < 1 || a.band_draws < 2 || a.tradeoff_draws < 1 || a.tolerance_draws < 2 {
        return fail(
            "--draws and --tradeoff-draws need at least 1, --band-draws and --tolerance-draws 2"
                .into(),
        );
    }
    let m = a.closing_margin_s;
    if !(m.is_finite() && m >= 0.0 && m < t) {
        return fail(format!(
            "--closing-margin-s {m} must lie in [0, --max-closing-time-s)"
        ));
    }
    if !(a.sd_scale.is_finite() && a.sd_scale >= 0.0) {
        return fail(format!("--sd-scale {} must be >= 0", a.sd_scale));
    }
    for r in std::iter::once(&a.sd_floor).chain(&a.tolerance) {
        if !(r.is_finite() && (0.0..1.0).contains(r)) {
            return fail(format!("relative sd {r} must lie in [0, 1)"));
        }
    }
    if !(a.target_m_s.is_finite() && a.target_m_s > 0.0) {
        return fail(format!("--target-m-s {} must be positive", a.target_m_s));
    }
    if a.screen < 1 || a.starts < 1 {
        return fail("--screen and --starts need at least 1".into());
    }
    tradeoff_limits(a).map(|_| ())
}

/// The closing-time limits of the trade-off curve, sorted, the design's own included.
fn tradeoff_limits(a: &DesignConfig) -> Result<Vec<f64>> {
    let t = a.max_closing_time_s;
    let mut v: Vec<f64> = match a.tradeoff_s.trim() {
        "none" => return Ok(Vec::new()),
        "" => [0.8, 0.9, 1.25, 1.5].iter().map(|f| f * t).collect(),
        list => list
            .split(',')
            .map(|x| {
                x.trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite() && *v > 0.0)
                    .ok_or_else(|| {
                        Error::Input(format!("--tradeoff-s: `{x}` is not a positive number"))
                    })
            })
            .collect::<Result<_>>()?,
    };
    v.push(t);
    v.sort_by(f64::total_cmp);
    v.dedup_by(|x, y| (*x - *y).abs() < 1e-12);
    Ok(v)
}

/// Notes when the parameter file names effects that are not switched on: a fitted or
/// diagnosed model is only itself with its effects.
fn effect_notes(fix: &Path, effects: &str) -> Vec<String> {
    let Ok(text) = std::fs::read_to_string(fix) else {
        return Vec::new();
    };
    let on: Vec<&str> = effects.split(',').map(str::trim).collect();
    let mut out = Vec::new();
    for line in text.lines().filter(|l| l.starts_with('#')) {
        let Some((_, list)) = line
            .split_once("effects of the final model:")
            .or_else(|| line.split_once("effects:"))
        else {
            continue;
        };
        for e in list.split(',').map(str::trim).filter(|e| !e.is_empty()) {
            let name = e.split_whitespace().next().unwrap_or(e);
            if ehva_sim::Effect::from_name(name).is_ok() && !on.contains(&name) {
                out.push(format!(
                    "{}: the model was fitted with effect `{name}`, not switched on here \
                     (--effects {name})",
                    fix.display()
                ));
            }
        }
    }
    out.dedup();
    out
}

/// Adds a parameter file's `[stderr]` and `[ci95]` tables (`ehva fit --out`) to `unc`.
fn read_uncertainty(path: &Path, unc: &mut Uncertainty) -> Result<()> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Error::Input(format!("{}: cannot read: {e}", path.display())))?;
    let doc: toml::Table = text
        .parse()
        .map_err(|e| Error::Input(format!("{}: not valid TOML: {e}", path.display())))?;
    let key_err = |k: &str, m: &str| Error::Input(format!("{}: key `{k}`: {m}", path.display()));
    let mut stderr = BTreeMap::new();
    let mut ci = BTreeMap::new();
    if let Some(t) = doc.get("stderr").and_then(|v| v.as_table()) {
        for (k, v) in t {
            if !Params::is_symbol(k) {
                return Err(key_err(k, "not a MODEL.md section 5 symbol"));
            }
            let x = v
                .as_float()
                .or_else(|| v.as_integer().map(|i| i as f64))
                .ok_or_else(|| key_err(k, "[stderr] expects a number"))?;
            stderr.insert(k.clone(), x);
        }
    }
    if let Some(t) = doc.get("ci95").and_then(|v| v.as_table()) {
        for (k, v) in t {
            // "open" intervals carry no number: no sd from them
            let Some(arr) = v.as_array() else { continue };
            let nums: Vec<f64> = arr.iter().filter_map(|x| x.as_float()).collect();
            if nums.len() == 2 && Params::is_symbol(k) {
                ci.insert(k.clone(), (nums[0], nums[1]));
            }
        }
    }
    unc.add_tables(&stderr, &ci);
    Ok(())
}

/// Runs with equal operating points and openings share a design.
fn operating_key(case: &LiftCase, run: &Run) -> String {
    format!(
        "{:?}|{:?}|{:?}|{:?}|{:?}|{}|{:?}",
        case.supply_pressure_pa,
        case.tank_pressure_pa,
        case.spring_preload_n,
        case.opening,
        case.pa0_pa,
        case.i_close,
        run.extra.get("params")
    )
}

fn spec_for(a: &DesignConfig, t: f64) -> DesignSpec {
    let mut s = DesignSpec::new(t);
    s.screen = a.screen;
    s.starts = a.starts;
    s.max_iters = a.iters;
    s.polish_rounds = a.polish;
    s.closing_margin_s = a.closing_margin_s;
    s.seed = a.seed;
    s
}

/// A limit, the worst seating velocity and feasibility of its design, the design.
type TradeoffPoint = (f64, Option<(f64, bool)>, Option<ClosingCommand>);

/// Designs one run. `prior` are the commands designed for earlier operating points: the
/// points are alike, so they seed the searches (continuation).
fn design_run(
    a: &DesignConfig,
    case: LiftCase,
    widened: &Uncertainty,
    base: &Params,
    (mode_a_v, mode_b_v): (f64, f64),
    prior: &[ClosingCommand],
    progress: &dyn Progress,
) -> Result<RunDesign> {
    let t = a.max_closing_time_s;
    let spec = spec_for(a, t);
    let design_idx: Vec<usize> = (0..a.draws).collect();
    let band_idx: Vec<usize> = (a.draws..a.draws + a.band_draws).collect();
    let fastest = check_reachable(&case, &spec).map_err(bad)?;
    progress.line(&format!(
        "  fastest closing (full return) {:.3} ms; robust search over {} draws",
        fastest * 1e3,
        a.draws
    ));
    let nominal = optimise_from(&case, &[0], &spec, prior).map_err(bad)?;
    // continuation: the trade-off design at T (fewer draws) seeds the robust search
    let mut tradeoff: Vec<TradeoffPoint> = Vec::new();
    let mut limits = tradeoff_limits(a)?;
    limits.sort_by_key(|x| (x - t).abs() > 1e-12);
    for tt in limits {
        let mut seeds = vec![nominal.command.clone()];
        seeds.extend(tradeoff.iter().filter_map(|x| x.2.clone()));
        let r = tradeoff_point(a, &case, tt, &seeds)?;
        progress.line(&format!(
            "  trade-off T = {:.2} ms: {:?}",
            tt * 1e3,
            r.as_ref().map(|x| x.0)
        ));
        tradeoff.push((tt, r.as_ref().map(|x| x.0), r.map(|x| x.1)));
    }
    let mut seeds = vec![nominal.command.clone()];
    seeds.extend(
        tradeoff
            .iter()
            .filter(|x| (x.0 - t).abs() < 1e-12)
            .filter_map(|x| x.2.clone()),
    );
    let robust = optimise_from(&case, &design_idx, &spec, &seeds).map_err(bad)?;
    progress.line(&format!(
        "  robust: worst {:.4} m/s over the draws ({} evaluations); nominal design {:.4} m/s",
        robust.score.worst_seating_velocity_m_s.unwrap_or(f64::NAN),
        robust.evaluations,
        nominal.score.worst_seating_velocity_m_s.unwrap_or(f64::NAN),
    ));
    let judge = |c: &LiftCase, cmd: &ClosingCommand, idx: &[usize]| {
        assess(c, cmd, idx, t, a.target_m_s).map_err(bad)
    };
    let judged = judge(&case, &robust.command, &band_idx)?;
    let judged_nominal = judge(&case, &nominal.command, &band_idx)?;
    let mode_a = judge(&case, &ClosingCommand::constant(mode_a_v), &band_idx)?;
    let mode_b = judge(&case, &ClosingCommand::constant(mode_b_v), &band_idx)?;
    tradeoff.sort_by(|x, y| x.0.total_cmp(&y.0));
    let tradeoff = tradeoff.into_iter().map(|(tt, r, _)| (tt, r)).collect();
    let mut tolerance = Vec::new();
    for (k, rel) in a.tolerance.iter().enumerate() {
        let draws = widened
            .widened(base, 1.0, *rel)
            .draws(base, a.tolerance_draws + 1, a.seed ^ (0x70_00 + k as u64))
            .map_err(bad)?;
        let c = case.with_draws(&draws).map_err(bad)?;
        let idx: Vec<usize> = (1..=a.tolerance_draws).collect();
        tolerance.push((
            *rel,
            judge(&c, &robust.command, &idx)?,
            judge(&c, &nominal.command, &idx)?,
        ));
    }
    Ok(RunDesign {
        case,
        robust,
        nominal,
        judged,
        judged_nominal,
        mode_a,
        mode_b,
        tradeoff,
        tolerance,
    })
}

/// The design of one point of the trade-off curve (fewer draws, half the screen): its worst
/// seating velocity, feasibility and command; `None` below the fastest closing.
fn tradeoff_point(
    a: &DesignConfig,
    case: &LiftCase,
    t_max: f64,
    seeds: &[ClosingCommand],
) -> Result<Option<((f64, bool), ClosingCommand)>> {
    let mut s = spec_for(a, t_max);
    s.screen = (a.screen / 2).max(s.starts);
    let small: Vec<usize> = (0..a.tradeoff_draws.min(a.draws)).collect();
    match check_reachable(case, &s) {
        Err(DesignError::BadInput(_)) => Ok(None),
        Err(e) => Err(bad(e)),
        Ok(_) => {
            let d = optimise_from(case, &small, &s, seeds).map_err(bad)?;
            let w = d.score.worst_seating_velocity_m_s.unwrap_or(f64::INFINITY);
            Ok(Some(((w, d.score.feasible), d.command)))
        }
    }
}

/// The designed commands as an inputs-only dataset (DATA.md layout): each run's conditions,
/// `[run.command]` with the breakpoints, `runs/<id>.csv` with `t_s,u_V`.
fn command_dataset(ds: &Dataset, designs: &[RunDesign]) -> Dataset {
    let mut meta = ehva_data::Meta::new(format!("{}-design", ds.meta.name));
    meta.title = Some(format!(
        "Designed closing commands for {}",
        ds.meta.title.as_deref().unwrap_or(&ds.meta.name)
    ));
    meta.source = Some(format!(
        "ehva design of dataset `{}`: piecewise-constant voltage, zero-order hold, switches on \
         the sample grid, a row 1 us before each switch at the old level",
        ds.meta.name
    ));
    meta.synthetic = true;
    meta.extra
        .insert("inputs_only".into(), toml::Value::Boolean(true));
    let runs = designs
        .iter()
        .map(|d| {
            let orig = ds
                .run(&d.case.id)
                .expect("designed runs come from the dataset");
            let zoh = d.case.zoh(&d.robust.command);
            let (t, u) = zoh.rows(&d.case.grid);
            Run {
                id: orig.id.clone(),
                test: TestKind::LiftTrace,
                file: None,
                edge: None,
                conditions: orig.conditions.clone(),
                extra: orig.extra.clone(),
                command: Some(RunCommand {
                    t_s: zoh.points.iter().map(|p| p.0).collect(),
                    kind: InputKind::Voltage,
                    values: zoh.points.iter().map(|p| p.1).collect(),
                }),
                table: Table {
                    columns: vec![Column::new("t_s", t), Column::new("u_V", u)],
                },
            }
        })
        .collect();
    Dataset {
        meta,
        device: ds.device.clone(),
        runs,
    }
}

/// `prefix`, `prefix_p2_5`, `prefix_p97_5` (and `worst_` for the worst draw) of a band.
fn band_keys(m: &mut serde_json::Map<String, Value>, prefix: &str, b: &Band) {
    m.insert(prefix.into(), json!(b.nominal));
    m.insert(format!("{prefix}_p2_5"), json!(b.p2_5));
    m.insert(format!("{prefix}_p97_5"), json!(b.p97_5));
    m.insert(format!("worst_{prefix}"), json!(b.worst));
}

fn assessment_json(x: &Assessment) -> serde_json::Map<String, Value> {
    let mut m = serde_json::Map::new();
    band_keys(&mut m, "seating_velocity_m_s", &x.seating_velocity_m_s);
    band_keys(&mut m, "closing_time_s", &x.closing_time_s);
    m.insert("draws".into(), json!(x.draws));
    m.insert("draws_meeting_constraints".into(), json!(x.draws_meeting));
    m.insert("draws_on_target".into(), json!(x.draws_on_target));
    m
}

fn command_json(case: &LiftCase, d: &Design, m: &mut serde_json::Map<String, Value>) {
    let zoh = case.zoh(&d.command);
    m.insert(
        "switch_times_s".into(),
        json!(zoh.points.iter().map(|p| p.0).collect::<Vec<_>>()),
    );
    m.insert(
        "levels_V".into(),
        json!(zoh.points.iter().map(|p| p.1).collect::<Vec<_>>()),
    );
    m.insert("closing_edge_s".into(), json!(case.t_close()));
    m.insert("design_feasible".into(), json!(d.score.feasible));
    m.insert(
        "design_worst_seating_velocity_m_s".into(),
        json!(d.score.worst_seating_velocity_m_s),
    );
    m.insert(
        "design_worst_closing_time_s".into(),
        json!(d.score.worst_closing_time_s),
    );
}

fn design_json(
    ds: &Dataset,
    a: &DesignConfig,
    effects: &ehva_sim::EffectSet,
    designs: &[RunDesign],
) -> Value {
    let mut runs = serde_json::Map::new();
    for d in designs {
        let mut m = assessment_json(&d.judged);
        command_json(&d.case, &d.robust, &mut m);
        let mut nom = assessment_json(&d.judged_nominal);
        command_json(&d.case, &d.nominal, &mut nom);
        m.insert("nominal_design".into(), Value::Object(nom));
        for (key, x) in [("mode_A", &d.mode_a), ("mode_B", &d.mode_b)] {
            let mut b = assessment_json(x);
            b.insert("level_V".into(), json!(x.nominal.u_v.last()));
            m.insert(key.into(), Value::Object(b));
        }
        m.insert(
            "tradeoff".into(),
            d.tradeoff
                .iter()
                .map(|(t, r)| {
                    json!({"max_closing_time_s": t,
                           "worst_seating_velocity_m_s": r.map(|x| x.0),
                           "feasible": r.map(|x| x.1)})
                })
                .collect(),
        );
        m.insert(
            "tolerance".into(),
            d.tolerance
                .iter()
                .map(|(rel, r, n)| {
                    json!({"sd_floor": rel,
                           "robust": assessment_json(r),
                           "nominal_design": assessment_json(n)})
                })
                .collect(),
        );
        runs.insert(d.case.id.clone(), Value::Object(m));
    }
    json!({
        "format": "ehva-design/1",
        "dataset": ds.meta.name,
        "effects": effects.iter().map(|e| e.name()).collect::<Vec<_>>(),
        "max_closing_time_s": a.max_closing_time_s,
        "closing_margin_s": a.closing_margin_s,
        "objective": "worst case over the draws of the seating velocity (plus 5 % of the mean), \
                      penalised for closing later than max_closing_time_s, not seating, \
                      re-opening or a second impact, and full lift not held",
        "seed": a.seed,
        "draws": a.draws,
        "band_draws": a.band_draws,
        "sd_scale": a.sd_scale,
        "sd_floor": a.sd_floor,
        "target_m_s": a.target_m_s,
        "runs": Value::Object(runs),
    })
}

/// The summary on stdout: one line per designed run.
fn summary(designs: &[RunDesign], out: &Path, t_max: f64) -> String {
    let mut s = format!(
        "designed {} closing commands (T <= {:.2} ms) -> {}\n",
        designs.len(),
        t_max * 1e3,
        out.display()
    );
    s.push_str(&format!(
        "{:<18} {:>9} {:>17} {:>9} {:>17} {:>9} {:>9}\n",
        "run", "seat m/s", "95 % band", "close ms", "95 % band", "A m/s", "B m/s"
    ));
    let f = |v: Option<f64>, s: f64| v.map_or("-".to_string(), |x| format!("{:.3}", x * s));
    for d in designs {
        let (sv, ct) = (&d.judged.seating_velocity_m_s, &d.judged.closing_time_s);
        s.push_str(&format!(
            "{:<18} {:>9} {:>17} {:>9} {:>17} {:>9} {:>9}\n",
            d.case.id,
            f(sv.nominal, 1.0),
            format!("{}..{}", f(sv.p2_5, 1.0), f(sv.p97_5, 1.0)),
            f(ct.nominal, 1e3),
            format!("{}..{}", f(ct.p2_5, 1e3), f(ct.p97_5, 1e3)),
            f(d.mode_a.seating_velocity_m_s.nominal, 1.0),
            f(d.mode_b.seating_velocity_m_s.nominal, 1.0),
        ));
    }
    s
}

/// The settings of a design study file (`format = "ehva-design/1"`): the option names with
/// `_` for `-`, paths relative to the file, on top of `cli` (the options given on the
/// command line beside `--study`, else the defaults).
pub fn config_from_study(path: &Path, cli: &DesignConfig) -> Result<DesignConfig> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Error::Input(format!("{}: cannot read: {e}", path.display())))?;
    let doc: toml::Table = text
        .parse()
        .map_err(|e| Error::Input(format!("{}: not valid TOML: {e}", path.display())))?;
    let base = path.parent().unwrap_or(Path::new("."));
    let err = |k: &str, m: &str| Error::Input(format!("{}: key `{k}`: {m}", path.display()));
    let mut a = cli.clone();
    for (k, v) in &doc {
        let num = || v.as_float().or_else(|| v.as_integer().map(|i| i as f64));
        let p = || v.as_str().map(|s| base.join(s));
        let count = || v.as_integer().filter(|i| *i >= 0).map(|i| i as usize);
        match k.as_str() {
            "format" if v.as_str() == Some("ehva-design/1") => {}
            "format" => return Err(err(k, "expected \"ehva-design/1\"")),
            "title" | "description" => {}
            "dataset" => a.dir = Some(p().ok_or_else(|| err(k, "expected a path"))?),
            "fix" => a.fix = Some(p().ok_or_else(|| err(k, "expected a path"))?),
            "out" => a.out = Some(p().ok_or_else(|| err(k, "expected a path"))?),
            "report" => a.report = Some(p().ok_or_else(|| err(k, "expected a path"))?),
            "uncertainty" => {
                let arr = v
                    .as_array()
                    .ok_or_else(|| err(k, "expected a list of paths"))?;
                a.uncertainty = arr
                    .iter()
                    .map(|x| x.as_str().map(|s| base.join(s)))
                    .collect::<Option<_>>()
                    .ok_or_else(|| err(k, "expected a list of paths"))?;
            }
            "effects" => {
                let arr = v
                    .as_array()
                    .ok_or_else(|| err(k, "expected a list of names"))?;
                let names: Option<Vec<&str>> = arr.iter().map(|x| x.as_str()).collect();
                a.effects = names
                    .ok_or_else(|| err(k, "expected a list of names"))?
                    .join(",");
            }
            "max_closing_time_s" => {
                a.max_closing_time_s = num().ok_or_else(|| err(k, "expected a number"))?
            }
            "closing_margin_s" => {
                a.closing_margin_s = num().ok_or_else(|| err(k, "expected a number"))?
            }
            "sd_scale" => a.sd_scale = num().ok_or_else(|| err(k, "expected a number"))?,
            "sd_floor" => a.sd_floor = num().ok_or_else(|| err(k, "expected a number"))?,
            "target_m_s" => a.target_m_s = num().ok_or_else(|| err(k, "expected a number"))?,
            "seed" => a.seed = count().ok_or_else(|| err(k, "expected a count"))? as u64,
            "iters" => a.iters = count().ok_or_else(|| err(k, "expected a count"))? as u64,
            "polish" => a.polish = count().ok_or_else(|| err(k, "expected a count"))?,
            "screen" => a.screen = count().ok_or_else(|| err(k, "expected a count"))?,
            "starts" => a.starts = count().ok_or_else(|| err(k, "expected a count"))?,
            "draws" => a.draws = count().ok_or_else(|| err(k, "expected a count"))?,
            "band_draws" => a.band_draws = count().ok_or_else(|| err(k, "expected a count"))?,
            "tradeoff_draws" => {
                a.tradeoff_draws = count().ok_or_else(|| err(k, "expected a count"))?
            }
            "tolerance_draws" => {
                a.tolerance_draws = count().ok_or_else(|| err(k, "expected a count"))?
            }
            "tradeoff_s" => {
                let arr = v
                    .as_array()
                    .ok_or_else(|| err(k, "expected a list of numbers"))?;
                let xs: Option<Vec<String>> = arr
                    .iter()
                    .map(|x| x.as_float().map(|f| f.to_string()))
                    .collect();
                a.tradeoff_s = xs
                    .ok_or_else(|| err(k, "expected a list of numbers"))?
                    .join(",");
            }
            "tolerance" => {
                let arr = v
                    .as_array()
                    .ok_or_else(|| err(k, "expected a list of numbers"))?;
                a.tolerance = arr
                    .iter()
                    .map(|x| x.as_float())
                    .collect::<Option<_>>()
                    .ok_or_else(|| err(k, "expected a list of numbers"))?;
            }
            _ => return Err(err(k, "unknown key (see docs/DESIGN.md)")),
        }
    }
    if a.dir.is_none() || a.fix.is_none() || a.out.is_none() {
        return Err(Error::Input(format!(
            "{}: needs `dataset`, `fix` and `out`",
            path.display()
        )));
    }
    Ok(a)
}
