//! The study file (`ehva-study/1`): parsing and validation, with every problem named by file
//! and key. The format is documented in `docs/STUDIES.md`; this module is its reference.
//!
//! Validation happens in two passes, both before any computation: [`parse`] checks the file on
//! its own (keys, types, stage order, `fix_from` references, threshold arithmetic);
//! [`Study::check_datasets`] checks it against the loaded datasets (run ids, channels, effect
//! domains, parameter symbols a run sets itself).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use ehva_data::{Dataset, DeviceKind};
use ehva_model::builder::ServovalveChoice;
use ehva_model::runmodel::fitted_channels;
use ehva_sim::{Effect, Params};

/// The format tag of a study file.
pub const FORMAT: &str = "ehva-study/1";

/// A bad study file: the file, the key (dotted path; `-` for the file as a whole) and what
/// is wrong. Exit code 2.
#[derive(Debug, Clone, PartialEq)]
pub struct StudyError {
    pub file: String,
    pub key: String,
    pub message: String,
}

impl std::fmt::Display for StudyError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.key == "-" {
            write!(f, "{}: {}", self.file, self.message)
        } else {
            write!(f, "{}: key `{}`: {}", self.file, self.key, self.message)
        }
    }
}

impl std::error::Error for StudyError {}

/// What a stage does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageKind {
    /// Fit free parameters to a measured dataset (`ehva fit`).
    Fit,
    /// Drive the model with a dataset's inputs (`ehva simulate`); compares with measured
    /// channels where the dataset has them and with a reference table where given.
    Simulate,
    /// Diagnose a measured dataset (`ehva diagnose`): baseline fit, candidate effects,
    /// extended model.
    Diagnose,
}

impl StageKind {
    pub fn as_str(self) -> &'static str {
        match self {
            StageKind::Fit => "fit",
            StageKind::Simulate => "simulate",
            StageKind::Diagnose => "diagnose",
        }
    }
}

/// The figures a stage can ask for (the report crate draws them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum FigureKind {
    /// 3-way no-load flow characteristics per supply pressure (seed 000 Fig. 6).
    FlowCharacteristics,
    /// 4-way no-load load flow against current.
    FlowGain,
    /// 4-way blocked-load pressure against current.
    PressureGain,
    /// Internal leakage against current.
    Leakage,
    /// Pressure-flow curve (load flow against valve drop at a fixed input).
    PressureFlow,
    /// Lift, velocity and acceleration against time (seed 000 Fig. 7/8).
    LiftKinematics,
    /// Chamber pressure `p_A` against time, measured and model.
    ChamberPressure,
    /// Residuals per channel and their autocorrelation (whiteness band).
    Residuals,
    /// Correlation matrix of the estimates.
    Correlation,
    /// Profile-likelihood curves.
    Profiles,
    /// Diagnosis: candidate ranking by delta AIC.
    CandidateRanking,
    /// Diagnosis: measured against the baseline and the extended model.
    BaselineVsExtended,
    /// ER valve drop against flow per field (seed 002 Fig. 6; study/er.rs).
    ErStaticLaw,
    /// Amplitude and phase of each frequency-response run (study/er.rs).
    Bode,
    /// ER main-stage flow against control pressure and field (seed 002 Figs. 15-16).
    ErFlow,
    /// Step responses in seed 003's layout (Figs. 2-6) with the model's extremes against the
    /// figures' axes (MODEL.md 1.4.1).
    StepTraces,
}

impl FigureKind {
    pub const ALL: [FigureKind; 16] = [
        FigureKind::FlowCharacteristics,
        FigureKind::FlowGain,
        FigureKind::PressureGain,
        FigureKind::Leakage,
        FigureKind::PressureFlow,
        FigureKind::LiftKinematics,
        FigureKind::ChamberPressure,
        FigureKind::Residuals,
        FigureKind::Correlation,
        FigureKind::Profiles,
        FigureKind::CandidateRanking,
        FigureKind::BaselineVsExtended,
        FigureKind::ErStaticLaw,
        FigureKind::Bode,
        FigureKind::ErFlow,
        FigureKind::StepTraces,
    ];

    pub fn name(self) -> &'static str {
        match self {
            FigureKind::FlowCharacteristics => "flow_characteristics",
            FigureKind::FlowGain => "flow_gain",
            FigureKind::PressureGain => "pressure_gain",
            FigureKind::Leakage => "leakage",
            FigureKind::PressureFlow => "pressure_flow",
            FigureKind::LiftKinematics => "lift_kinematics",
            FigureKind::ChamberPressure => "chamber_pressure",
            FigureKind::Residuals => "residuals",
            FigureKind::Correlation => "correlation",
            FigureKind::Profiles => "profiles",
            FigureKind::CandidateRanking => "candidate_ranking",
            FigureKind::BaselineVsExtended => "baseline_vs_extended",
            FigureKind::ErStaticLaw => "er_static_law",
            FigureKind::Bode => "bode",
            FigureKind::ErFlow => "er_flow",
            FigureKind::StepTraces => "step_traces",
        }
    }

    fn from_name(s: &str) -> Option<FigureKind> {
        FigureKind::ALL.into_iter().find(|f| f.name() == s)
    }

    /// Stage kinds that can draw it.
    fn allowed(self, kind: StageKind) -> bool {
        use FigureKind::*;
        match self {
            FlowCharacteristics | FlowGain | PressureGain | Leakage | PressureFlow
            | LiftKinematics | ChamberPressure | Residuals | ErStaticLaw | Bode | ErFlow
            | StepTraces => true,
            Correlation | Profiles => kind == StageKind::Fit,
            CandidateRanking | BaselineVsExtended => kind == StageKind::Diagnose,
        }
    }

    /// The run test it draws, if it is a per-test figure.
    fn test(self) -> Option<ehva_data::TestKind> {
        use ehva_data::TestKind as T;
        match self {
            FigureKind::FlowCharacteristics | FigureKind::FlowGain => Some(T::NoLoadFlow),
            FigureKind::PressureGain => Some(T::BlockedLoadPressure),
            FigureKind::Leakage => Some(T::InternalLeakage),
            FigureKind::PressureFlow => Some(T::PressureFlow),
            FigureKind::LiftKinematics | FigureKind::ChamberPressure => Some(T::LiftTrace),
            FigureKind::ErStaticLaw => Some(T::ErPressureDrop),
            FigureKind::Bode => Some(T::FrequencyResponse),
            FigureKind::StepTraces => Some(T::StepResponse),
            _ => None,
        }
    }
}

/// A reference table for a simulate stage: published values of a lift metric per run.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    /// `opening_delay_s`, `opening_time_s`, `closing_time_s`, `seating_velocity_m_s`,
    /// `max_lift_m` or `angle_cross_section_deg_mm`.
    pub metric: String,
    /// Where the values come from (shown in the report).
    pub source: String,
    /// Values per run id, in the metric's unit.
    pub values: BTreeMap<String, f64>,
    /// Run whose value the ratios are taken to (a configuration study's baseline).
    pub ratio_to: Option<String>,
}

/// Lift metrics a reference may name, with their display unit and factor from SI.
pub const METRICS: &[(&str, &str, f64)] = &[
    ("opening_delay_s", "ms", 1e3),
    ("opening_time_s", "ms", 1e3),
    ("closing_time_s", "ms", 1e3),
    ("seating_velocity_m_s", "m/s", 1.0),
    ("max_lift_m", "mm", 1e3),
    ("angle_cross_section_deg_mm", "deg mm", 1.0),
];

/// One stage of a study.
#[derive(Debug, Clone, PartialEq)]
pub struct Stage {
    pub index: usize,
    pub id: String,
    pub kind: StageKind,
    pub title: Option<String>,
    /// Free text shown under the stage heading.
    pub text: Option<String>,
    /// The dataset folder as written, and resolved against the study file's folder.
    pub dataset_key: String,
    pub dataset: PathBuf,
    pub effects: Vec<String>,
    pub free: Option<Vec<String>>,
    pub fix: BTreeMap<String, f64>,
    pub fix_from: Vec<String>,
    /// Start values / known values that stay free if in the free set (`--params`).
    pub params: BTreeMap<String, f64>,
    pub per_run: Vec<String>,
    pub bounds: BTreeMap<String, (f64, f64)>,
    pub sigma: BTreeMap<String, f64>,
    /// Training runs (`None`: all).
    pub runs: Option<Vec<String>>,
    pub starts: usize,
    pub seed: u64,
    pub profiles: bool,
    pub reweight: bool,
    pub servovalve: String,
    pub rtol: Option<f64>,
    pub max_iterations: Option<usize>,
    /// Static runs are thinned to every k-th row so that each has at most this many rows
    /// (0 = every row). Lift traces are never thinned.
    pub max_rows: usize,
    pub figures: Vec<FigureKind>,
    /// Runs drawn in the lift figures (one column each; empty: up to three of the dataset's).
    pub lift_runs: Vec<String>,
    /// Column titles of lift figures by run id.
    pub run_titles: BTreeMap<String, String>,
    pub engine_speed_rpm: Option<f64>,
    pub reference: Option<Reference>,
    /// Diagnose: candidate effects (`None`: every applicable one).
    pub candidates: Option<Vec<String>>,
    pub max_steps: Option<usize>,
}

/// One residual threshold of the gate.
#[derive(Debug, Clone, PartialEq)]
pub struct Threshold {
    /// 1-based position in the file (for messages).
    pub index: usize,
    pub stage: String,
    pub run: String,
    pub channel: String,
    /// The RMS (SI, `model - data`) measured when the threshold was set.
    pub measured_rms: f64,
    /// Relative margin over `measured_rms` (0.1 = 10 %).
    pub margin: f64,
    /// `measured_rms * (1 + margin)`: the gate fails above it.
    pub limit: f64,
}

/// A parsed study.
#[derive(Debug, Clone, PartialEq)]
pub struct Study {
    /// The file as given.
    pub file: PathBuf,
    /// The study's name: the file stem (`reports/<name>/`).
    pub name: String,
    pub title: String,
    pub description: Option<String>,
    /// Margin of the suggested thresholds `ehva run` prints (default 0.10).
    pub margin: f64,
    pub stages: Vec<Stage>,
    pub thresholds: Vec<Threshold>,
    /// `[[claim]]`: a paper's stated figures against the model (study/er.rs).
    pub claims: Vec<super::er::Claim>,
}

/// Largest margin a threshold may state: beyond it the gate would not catch a doubling of the
/// misfit.
pub const MAX_MARGIN: f64 = 1.0;
/// Relative tolerance between a stored limit and `measured_rms * (1 + margin)` (the numbers
/// are written with 4 significant digits).
const LIMIT_TOLERANCE: f64 = 2e-3;

struct Keys<'a> {
    file: &'a str,
    prefix: String,
    table: &'a toml::Table,
    used: std::cell::RefCell<BTreeSet<String>>,
}

impl<'a> Keys<'a> {
    fn new(file: &'a str, prefix: impl Into<String>, table: &'a toml::Table) -> Self {
        Keys {
            file,
            prefix: prefix.into(),
            table,
            used: Default::default(),
        }
    }

    fn path(&self, key: &str) -> String {
        if self.prefix.is_empty() {
            key.to_string()
        } else {
            format!("{}.{key}", self.prefix)
        }
    }

    fn err(&self, key: &str, message: impl Into<String>) -> StudyError {
        StudyError {
            file: self.file.to_string(),
            key: self.path(key),
            message: message.into(),
        }
    }

    fn get(&self, key: &str) -> Option<&'a toml::Value> {
        self.used.borrow_mut().insert(key.to_string());
        self.table.get(key)
    }

    fn string(&self, key: &str) -> Result<Option<String>, StudyError> {
        match self.get(key) {
            None => Ok(None),
            Some(toml::Value::String(s)) => Ok(Some(s.clone())),
            Some(v) => Err(self.err(key, format!("expected a string, found {}", v.type_str()))),
        }
    }

    fn required_string(&self, key: &str) -> Result<String, StudyError> {
        self.string(key)?
            .ok_or_else(|| self.err(key, "missing (required)"))
    }

    fn number(&self, key: &str) -> Result<Option<f64>, StudyError> {
        match self.get(key) {
            None => Ok(None),
            Some(v) => number_value(v)
                .map(Some)
                .ok_or_else(|| self.err(key, format!("expected a number, found {}", show(v)))),
        }
    }

    fn required_number(&self, key: &str) -> Result<f64, StudyError> {
        self.number(key)?
            .ok_or_else(|| self.err(key, "missing (required)"))
    }

    fn count(&self, key: &str) -> Result<Option<usize>, StudyError> {
        match self.get(key) {
            None => Ok(None),
            Some(toml::Value::Integer(i)) if *i >= 0 => Ok(Some(*i as usize)),
            Some(v) => Err(self.err(
                key,
                format!("expected a non-negative integer, found {}", show(v)),
            )),
        }
    }

    fn boolean(&self, key: &str) -> Result<Option<bool>, StudyError> {
        match self.get(key) {
            None => Ok(None),
            Some(toml::Value::Boolean(b)) => Ok(Some(*b)),
            Some(v) => Err(self.err(key, format!("expected true or false, found {}", show(v)))),
        }
    }

    /// A string or a list of strings.
    fn strings(&self, key: &str) -> Result<Option<Vec<String>>, StudyError> {
        match self.get(key) {
            None => Ok(None),
            Some(toml::Value::String(s)) => Ok(Some(vec![s.clone()])),
            Some(toml::Value::Array(a)) => {
                let mut out = Vec::new();
                for (i, v) in a.iter().enumerate() {
                    match v {
                        toml::Value::String(s) => out.push(s.clone()),
                        other => {
                            return Err(self.err(
                                &format!("{key}[{i}]"),
                                format!("expected a string, found {}", show(other)),
                            ))
                        }
                    }
                }
                Ok(Some(out))
            }
            Some(v) => Err(self.err(
                key,
                format!("expected a string or a list of strings, found {}", show(v)),
            )),
        }
    }

    fn table(&self, key: &str) -> Result<Option<&'a toml::Table>, StudyError> {
        match self.get(key) {
            None => Ok(None),
            Some(toml::Value::Table(t)) => Ok(Some(t)),
            Some(v) => Err(self.err(key, format!("expected a table, found {}", show(v)))),
        }
    }

    /// A table of parameter symbols to numbers (`"inf"` allowed for `k_st`).
    fn symbol_values(&self, key: &str) -> Result<BTreeMap<String, f64>, StudyError> {
        let mut out = BTreeMap::new();
        let Some(t) = self.table(key)? else {
            return Ok(out);
        };
        for (k, v) in t {
            let path = format!("{key}.{k}");
            check_symbol(k).map_err(|m| self.err(&path, m))?;
            let x = match v {
                toml::Value::String(s) if s == "inf" && k == "k_st" => f64::INFINITY,
                v => number_value(v).ok_or_else(|| {
                    self.err(&path, format!("expected a number, found {}", show(v)))
                })?,
            };
            out.insert(k.clone(), x);
        }
        Ok(out)
    }

    fn unknown(&self, allowed: &[&str], what: &str) -> Result<(), StudyError> {
        for k in self.table.keys() {
            if !allowed.contains(&k.as_str()) {
                let mut list: Vec<&str> = allowed.to_vec();
                list.sort_unstable();
                return Err(self.err(
                    k,
                    format!("unknown key for {what} (known: {})", list.join(", ")),
                ));
            }
        }
        Ok(())
    }
}

fn number_value(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(f) if f.is_finite() => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

fn show(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => format!("the string \"{s}\""),
        toml::Value::Float(f) if !f.is_finite() => format!("{f}"),
        other => other.type_str().to_string(),
    }
}

fn check_symbol(s: &str) -> Result<(), String> {
    if Params::is_symbol(s) {
        Ok(())
    } else {
        Err(format!(
            "`{s}` is not a MODEL.md section 4/5 parameter symbol (`ehva params` lists them)"
        ))
    }
}

fn is_id(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

const STAGE_COMMON: &[&str] = &[
    "id",
    "kind",
    "title",
    "text",
    "dataset",
    "effects",
    "fix",
    "fix_from",
    "params",
    "servovalve",
    "rtol",
    "max_rows",
    "figures",
    "lift_runs",
    "run_titles",
];
const STAGE_FIT: &[&str] = &[
    "free",
    "per_run",
    "bounds",
    "sigma",
    "runs",
    "starts",
    "seed",
    "profiles",
    "reweight",
    "max_iterations",
];
const STAGE_SIMULATE: &[&str] = &["engine_speed_rpm", "reference"];
const STAGE_DIAGNOSE: &[&str] = &["candidates", "max_steps", "starts", "seed", "profiles"];
const THRESHOLD_KEYS: &[&str] = &["stage", "run", "channel", "measured_rms", "margin", "limit"];

/// Reads and parses a study file.
pub fn load(path: &Path) -> Result<Study, StudyError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| StudyError {
        file: file.clone(),
        key: "-".into(),
        message: format!("cannot read: {e}"),
    })?;
    parse(&text, path)
}

/// Parses the text of the study file at `path` (relative dataset paths resolve against its
/// folder).
pub fn parse(text: &str, path: &Path) -> Result<Study, StudyError> {
    let file = path.display().to_string();
    let root: toml::Table = text.parse().map_err(|e: toml::de::Error| StudyError {
        file: file.clone(),
        key: "-".into(),
        message: format!(
            "not valid TOML: {}",
            e.to_string().trim().replace('\n', " ")
        ),
    })?;
    let top = Keys::new(&file, "", &root);
    check_format(&top)?;
    let name = study_name(&file, path)?;
    let title = top.required_string("title")?;
    let description = top.string("description")?;
    let margin = top.number("margin")?.unwrap_or(0.10);
    if !(margin > 0.0 && margin <= MAX_MARGIN) {
        return Err(top.err(
            "margin",
            format!("must lie in (0, {MAX_MARGIN}], got {margin}"),
        ));
    }
    let base = path.parent().unwrap_or(Path::new(""));
    let stages = parse_stages(&top, base)?;
    let thresholds = parse_thresholds(&top, &stages)?;
    let ids: Vec<String> = stages.iter().map(|s| s.id.clone()).collect();
    let claims = super::er::parse_claims(&file, &root, &ids)?;
    top.unknown(
        &[
            "format",
            "title",
            "description",
            "margin",
            "stage",
            "threshold",
            "claim",
        ],
        "a study",
    )?;
    Ok(Study {
        file: path.to_path_buf(),
        name,
        title,
        description,
        margin,
        stages,
        thresholds,
        claims,
    })
}

/// `format` is present and [`FORMAT`].
fn check_format(top: &Keys) -> Result<(), StudyError> {
    match top.string("format")? {
        Some(f) if f == FORMAT => Ok(()),
        Some(f) => Err(top.err(
            "format",
            format!("unknown format `{f}` (expected `{FORMAT}`)"),
        )),
        None => Err(top.err(
            "format",
            format!("missing (required: format = \"{FORMAT}\")"),
        )),
    }
}

/// The study's name, its file stem, which must be folder-safe.
fn study_name(file: &str, path: &Path) -> Result<String, StudyError> {
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    if !is_id(&name) {
        return Err(StudyError {
            file: file.to_string(),
            key: "-".into(),
            message: format!(
                "the file name `{name}` must be a folder-safe study name (letters, digits, - and _): it names reports/<study>/"
            ),
        });
    }
    Ok(name)
}

/// The `[[stage]]` tables, at least one, in file order.
fn parse_stages(top: &Keys, base: &Path) -> Result<Vec<Stage>, StudyError> {
    let mut stages: Vec<Stage> = Vec::new();
    match top.get("stage") {
        None => return Err(top.err("stage", "missing: a study needs at least one [[stage]]")),
        Some(toml::Value::Array(a)) if !a.is_empty() => {
            for (i, v) in a.iter().enumerate() {
                let toml::Value::Table(t) = v else {
                    return Err(top.err(&format!("stage[{i}]"), "expected a table ([[stage]])"));
                };
                let st = parse_stage(top.file, i, t, base, &stages)?;
                stages.push(st);
            }
        }
        Some(_) => return Err(top.err("stage", "expected one or more [[stage]] tables")),
    }
    Ok(stages)
}

/// The `[[threshold]]` tables, at most one per stage, run and channel.
fn parse_thresholds(top: &Keys, stages: &[Stage]) -> Result<Vec<Threshold>, StudyError> {
    let mut thresholds = Vec::new();
    match top.get("threshold") {
        None => {}
        Some(toml::Value::Array(a)) => {
            for (i, v) in a.iter().enumerate() {
                let toml::Value::Table(t) = v else {
                    return Err(top.err(
                        &format!("threshold[{i}]"),
                        "expected a table ([[threshold]])",
                    ));
                };
                thresholds.push(parse_threshold(top.file, i, t, stages)?);
            }
        }
        Some(_) => return Err(top.err("threshold", "expected [[threshold]] tables")),
    }
    let mut seen = BTreeSet::new();
    for t in &thresholds {
        if !seen.insert((t.stage.clone(), t.run.clone(), t.channel.clone())) {
            return Err(StudyError {
                file: top.file.to_string(),
                key: format!("threshold[{}]", t.index - 1),
                message: format!(
                    "a second threshold for stage `{}`, run `{}`, channel `{}`",
                    t.stage, t.run, t.channel
                ),
            });
        }
    }
    Ok(thresholds)
}

/// One `[[stage]]` table, checked key by key in a fixed order (the first problem found is the
/// one reported): identity, the keys every stage has, then the keys of its kind, then the
/// search keys of fit and diagnose stages, then unknown keys.
fn parse_stage(
    file: &str,
    i: usize,
    t: &toml::Table,
    base: &Path,
    earlier: &[Stage],
) -> Result<Stage, StudyError> {
    let k = Keys::new(file, format!("stage[{i}]"), t);
    let (id, kind) = stage_identity(&k, earlier)?;
    let mut st = stage_common(&k, i, id, kind, base, earlier)?;
    let extra: &[&str] = match kind {
        StageKind::Fit => {
            fit_keys(&k, &mut st)?;
            STAGE_FIT
        }
        StageKind::Simulate => {
            simulate_keys(&k, file, i, &mut st)?;
            STAGE_SIMULATE
        }
        StageKind::Diagnose => {
            diagnose_keys(&k, &mut st)?;
            STAGE_DIAGNOSE
        }
    };
    if matches!(kind, StageKind::Fit | StageKind::Diagnose) {
        st.starts = k.count("starts")?.unwrap_or(0);
        st.seed = k.count("seed")?.map(|s| s as u64).unwrap_or(1);
        st.profiles = k.boolean("profiles")?.unwrap_or(kind == StageKind::Fit);
    }
    let mut allowed: Vec<&str> = STAGE_COMMON.to_vec();
    allowed.extend_from_slice(extra);
    k.unknown(&allowed, &format!("a {} stage", kind.as_str()))?;
    Ok(st)
}

/// `id` (unique, a plain word) and `kind`.
fn stage_identity(k: &Keys, earlier: &[Stage]) -> Result<(String, StageKind), StudyError> {
    let id = k.required_string("id")?;
    if !is_id(&id) {
        return Err(k.err("id", format!("`{id}`: use letters, digits, - and _")));
    }
    if earlier.iter().any(|s| s.id == id) {
        return Err(k.err("id", format!("`{id}` is used by an earlier stage")));
    }
    let kind = match k.required_string("kind")?.as_str() {
        "fit" => StageKind::Fit,
        "simulate" => StageKind::Simulate,
        "diagnose" => StageKind::Diagnose,
        other => {
            return Err(k.err(
                "kind",
                format!("unknown stage kind `{other}` (fit, simulate, diagnose)"),
            ))
        }
    };
    Ok((id, kind))
}

/// The keys every stage kind has ([`STAGE_COMMON`]); the kind-specific fields keep their
/// defaults here.
fn stage_common(
    k: &Keys,
    i: usize,
    id: String,
    kind: StageKind,
    base: &Path,
    earlier: &[Stage],
) -> Result<Stage, StudyError> {
    let dataset_key = k.required_string("dataset")?;
    let mut st = Stage::new(i, id, kind, &dataset_key, base);
    st.effects = stage_effects(k)?;
    st.fix = k.symbol_values("fix")?;
    st.fix_from = stage_fix_from(k, earlier)?;
    st.params = k.symbol_values("params")?;
    (st.servovalve, st.rtol, st.max_rows) = stage_solver(k)?;
    st.figures = stage_figures(k, kind)?;
    st.lift_runs = k.strings("lift_runs")?.unwrap_or_default();
    st.run_titles = stage_run_titles(k)?;
    st.title = k.string("title")?;
    st.text = k.string("text")?;
    Ok(st)
}

impl Stage {
    /// Stage `index` of `kind` on the dataset folder `dataset_key` (resolved against
    /// `base`), every other key at its default: the stage of a study file that gives only
    /// `id`, `kind` and `dataset`.
    pub fn new(
        index: usize,
        id: impl Into<String>,
        kind: StageKind,
        dataset_key: &str,
        base: &Path,
    ) -> Stage {
        Stage {
            index,
            id: id.into(),
            kind,
            title: None,
            text: None,
            dataset_key: dataset_key.to_string(),
            dataset: base.join(dataset_key),
            effects: Vec::new(),
            free: None,
            fix: BTreeMap::new(),
            fix_from: Vec::new(),
            params: BTreeMap::new(),
            per_run: Vec::new(),
            bounds: BTreeMap::new(),
            sigma: BTreeMap::new(),
            runs: None,
            starts: 0,
            seed: 1,
            profiles: kind == StageKind::Fit,
            reweight: false,
            servovalve: "reduced".into(),
            rtol: None,
            max_iterations: None,
            max_rows: 0,
            figures: Vec::new(),
            lift_runs: Vec::new(),
            run_titles: BTreeMap::new(),
            engine_speed_rpm: None,
            reference: None,
            candidates: None,
            max_steps: None,
        }
    }
}

/// `effects`: names from the catalogue.
fn stage_effects(k: &Keys) -> Result<Vec<String>, StudyError> {
    let effects = k.strings("effects")?.unwrap_or_default();
    for (j, e) in effects.iter().enumerate() {
        if Effect::from_name(e).is_err() {
            return Err(k.err(
                &format!("effects[{j}]"),
                format!(
                    "unknown effect `{e}` (`ehva effects` lists them: {})",
                    Effect::ALL
                        .iter()
                        .map(|e| e.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
    }
    Ok(effects)
}

/// `fix_from`: earlier stages that estimate something.
fn stage_fix_from(k: &Keys, earlier: &[Stage]) -> Result<Vec<String>, StudyError> {
    let fix_from = k.strings("fix_from")?.unwrap_or_default();
    for (j, f) in fix_from.iter().enumerate() {
        match earlier.iter().find(|s| &s.id == f) {
            None => {
                return Err(k.err(
                    &format!("fix_from[{j}]"),
                    format!(
                        "no earlier stage `{f}` (a stage may only fix parameters from stages before it{})",
                        if earlier.is_empty() {
                            String::new()
                        } else {
                            format!(": {}", earlier.iter().map(|s| s.id.as_str()).collect::<Vec<_>>().join(", "))
                        }
                    ),
                ))
            }
            Some(s) if s.kind == StageKind::Simulate => {
                return Err(k.err(
                    &format!("fix_from[{j}]"),
                    format!("stage `{f}` is a simulate stage: it estimates nothing to fix"),
                ))
            }
            Some(_) => {}
        }
    }
    Ok(fix_from)
}

/// `servovalve`, `rtol` and `max_rows`: how the model is built and integrated.
fn stage_solver(k: &Keys) -> Result<(String, Option<f64>, usize), StudyError> {
    let servovalve = k.string("servovalve")?.unwrap_or_else(|| "reduced".into());
    if ServovalveChoice::from_name(&servovalve).is_none() {
        return Err(k.err(
            "servovalve",
            format!("`{servovalve}`: expected `reduced`, `two-stage`, `flapper-nozzle` or `auto`"),
        ));
    }
    let rtol = k.number("rtol")?;
    if let Some(r) = rtol {
        if !(r > 0.0 && r < 0.1) {
            return Err(k.err("rtol", format!("{r} must lie in (0, 0.1)")));
        }
    }
    let max_rows = k.count("max_rows")?.unwrap_or(0);
    if max_rows > 0 && max_rows < 50 {
        return Err(k.err(
            "max_rows",
            format!("{max_rows}: at least 50 (or 0 = every row)"),
        ));
    }
    Ok((servovalve, rtol, max_rows))
}

/// `figures`: known kinds this stage kind draws, each once.
fn stage_figures(k: &Keys, kind: StageKind) -> Result<Vec<FigureKind>, StudyError> {
    let mut figures = Vec::new();
    for (j, f) in k.strings("figures")?.unwrap_or_default().iter().enumerate() {
        let key = format!("figures[{j}]");
        let fk = FigureKind::from_name(f).ok_or_else(|| {
            k.err(
                &key,
                format!(
                    "unknown figure `{f}` (known: {})",
                    FigureKind::ALL
                        .iter()
                        .map(|f| f.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )
        })?;
        if !fk.allowed(kind) {
            return Err(k.err(
                &key,
                format!("figure `{f}` is not drawn by a {} stage", kind.as_str()),
            ));
        }
        if figures.contains(&fk) {
            return Err(k.err(&key, format!("figure `{f}` is listed twice")));
        }
        figures.push(fk);
    }
    Ok(figures)
}

/// `run_titles`: run id = title string.
fn stage_run_titles(k: &Keys) -> Result<BTreeMap<String, String>, StudyError> {
    let mut run_titles = BTreeMap::new();
    if let Some(rt) = k.table("run_titles")? {
        for (r, v) in rt {
            match v {
                toml::Value::String(s) => {
                    run_titles.insert(r.clone(), s.clone());
                }
                other => {
                    return Err(k.err(
                        &format!("run_titles.{r}"),
                        format!("expected a string, found {}", show(other)),
                    ))
                }
            }
        }
    }
    Ok(run_titles)
}

/// The keys of a fit stage ([`STAGE_FIT`] before the search keys).
fn fit_keys(k: &Keys, st: &mut Stage) -> Result<(), StudyError> {
    st.free = k.strings("free")?;
    if let Some(free) = &st.free {
        for (j, s) in free.iter().enumerate() {
            check_symbol(s).map_err(|m| k.err(&format!("free[{j}]"), m))?;
            if st.fix.contains_key(s) {
                return Err(k.err(&format!("free[{j}]"), format!("`{s}` is also in `fix`")));
            }
        }
    }
    st.per_run = k.strings("per_run")?.unwrap_or_default();
    for (j, s) in st.per_run.iter().enumerate() {
        check_symbol(s).map_err(|m| k.err(&format!("per_run[{j}]"), m))?;
    }
    st.bounds = fit_bounds(k)?;
    st.sigma = fit_sigma(k)?;
    st.runs = k.strings("runs")?;
    if st.runs.as_ref().is_some_and(|r| r.is_empty()) {
        return Err(k.err(
            "runs",
            "an empty list: name the training runs, or leave the key out for all",
        ));
    }
    st.reweight = k.boolean("reweight")?.unwrap_or(false);
    st.max_iterations = k.count("max_iterations")?;
    if st.max_iterations == Some(0) {
        return Err(k.err("max_iterations", "must be at least 1"));
    }
    Ok(())
}

/// `bounds`: symbol = [lower, upper] in SI, lower below upper.
fn fit_bounds(k: &Keys) -> Result<BTreeMap<String, (f64, f64)>, StudyError> {
    let mut bounds = BTreeMap::new();
    if let Some(b) = k.table("bounds")? {
        for (s, v) in b {
            let key = format!("bounds.{s}");
            check_symbol(s).map_err(|m| k.err(&key, m))?;
            let pair = match v {
                toml::Value::Array(a) if a.len() == 2 => {
                    match (number_value(&a[0]), number_value(&a[1])) {
                        (Some(lo), Some(hi)) => Some((lo, hi)),
                        _ => None,
                    }
                }
                _ => None,
            };
            let (lo, hi) =
                pair.ok_or_else(|| k.err(&key, "expected [lower, upper], two numbers (SI)"))?;
            if lo >= hi {
                return Err(k.err(&key, format!("lower {lo} must be below upper {hi}")));
            }
            bounds.insert(s.clone(), (lo, hi));
        }
    }
    Ok(bounds)
}

/// `sigma`: channel = positive noise level in SI.
fn fit_sigma(k: &Keys) -> Result<BTreeMap<String, f64>, StudyError> {
    let mut sigma = BTreeMap::new();
    if let Some(sg) = k.table("sigma")? {
        for (c, v) in sg {
            let key = format!("sigma.{c}");
            let x = number_value(v)
                .filter(|x| *x > 0.0)
                .ok_or_else(|| k.err(&key, "expected a positive number (SI)"))?;
            sigma.insert(c.clone(), x);
        }
    }
    Ok(sigma)
}

/// The keys of a simulate stage ([`STAGE_SIMULATE`]).
fn simulate_keys(k: &Keys, file: &str, i: usize, st: &mut Stage) -> Result<(), StudyError> {
    st.engine_speed_rpm = k.number("engine_speed_rpm")?;
    if let Some(r) = st.engine_speed_rpm {
        if r <= 0.0 {
            return Err(k.err("engine_speed_rpm", format!("{r} must be positive")));
        }
    }
    if let Some(rt) = k.table("reference")? {
        st.reference = Some(parse_reference(file, i, rt)?);
    }
    Ok(())
}

/// The keys of a diagnose stage ([`STAGE_DIAGNOSE`] before the search keys); its effects are
/// chosen, not given.
fn diagnose_keys(k: &Keys, st: &mut Stage) -> Result<(), StudyError> {
    if let Some(c) = k.strings("candidates")? {
        for (j, e) in c.iter().enumerate() {
            if Effect::from_name(e).is_err() {
                return Err(k.err(
                    &format!("candidates[{j}]"),
                    format!("unknown effect `{e}` (`ehva effects` lists them)"),
                ));
            }
        }
        st.candidates = Some(c);
    }
    st.max_steps = k.count("max_steps")?;
    if st.max_steps == Some(0) {
        return Err(k.err("max_steps", "must be at least 1"));
    }
    if !st.effects.is_empty() {
        return Err(k.err(
            "effects",
            "a diagnose stage chooses its effects; restrict them with `candidates`",
        ));
    }
    Ok(())
}

fn parse_reference(file: &str, i: usize, t: &toml::Table) -> Result<Reference, StudyError> {
    let k = Keys::new(file, format!("stage[{i}].reference"), t);
    let metric = k.required_string("metric")?;
    if !METRICS.iter().any(|m| m.0 == metric) {
        return Err(k.err(
            "metric",
            format!(
                "unknown lift metric `{metric}` (known: {})",
                METRICS.iter().map(|m| m.0).collect::<Vec<_>>().join(", ")
            ),
        ));
    }
    let source = k.required_string("source")?;
    let mut values = BTreeMap::new();
    let vt = k
        .table("values")?
        .ok_or_else(|| k.err("values", "missing (required: run id = value)"))?;
    for (r, v) in vt {
        let x = number_value(v).ok_or_else(|| {
            k.err(
                &format!("values.{r}"),
                format!("expected a number, found {}", show(v)),
            )
        })?;
        values.insert(r.clone(), x);
    }
    if values.is_empty() {
        return Err(k.err("values", "empty"));
    }
    let ratio_to = k.string("ratio_to")?;
    if let Some(r) = &ratio_to {
        if !values.contains_key(r) {
            return Err(k.err("ratio_to", format!("`{r}` has no value in `values`")));
        }
    }
    k.unknown(&["metric", "source", "values", "ratio_to"], "a reference")?;
    Ok(Reference {
        metric,
        source,
        values,
        ratio_to,
    })
}

fn parse_threshold(
    file: &str,
    i: usize,
    t: &toml::Table,
    stages: &[Stage],
) -> Result<Threshold, StudyError> {
    let k = Keys::new(file, format!("threshold[{i}]"), t);
    let stage = k.required_string("stage")?;
    match stages.iter().find(|s| s.id == stage) {
        None => {
            return Err(k.err(
                "stage",
                format!(
                    "no stage `{stage}` (stages: {})",
                    stages.iter().map(|s| s.id.as_str()).collect::<Vec<_>>().join(", ")
                ),
            ))
        }
        Some(s) if s.kind != StageKind::Fit => {
            return Err(k.err(
                "stage",
                format!(
                    "stage `{stage}` is a {} stage; thresholds apply to fit stages (the gate re-runs fits only)",
                    s.kind.as_str()
                ),
            ))
        }
        Some(s) => {
            // The gate re-runs fits only: everything this stage depends on must be a fit.
            let mut todo = s.fix_from.clone();
            while let Some(d) = todo.pop() {
                let ds = stages.iter().find(|x| x.id == d).expect("checked on parse");
                if ds.kind != StageKind::Fit {
                    return Err(k.err(
                        "stage",
                        format!(
                            "stage `{stage}` fixes parameters from {} stage `{d}`, which the gate does not re-run; gate a stage that depends on fit stages only",
                            ds.kind.as_str()
                        ),
                    ));
                }
                todo.extend(ds.fix_from.iter().cloned());
            }
        }
    }
    let run = k.required_string("run")?;
    let channel = k.required_string("channel")?;
    let measured_rms = k.required_number("measured_rms")?;
    if measured_rms.is_nan() || measured_rms <= 0.0 {
        return Err(k.err("measured_rms", format!("{measured_rms} must be positive")));
    }
    let margin = k.required_number("margin")?;
    if !(margin > 0.0 && margin <= MAX_MARGIN) {
        return Err(k.err(
            "margin",
            format!("{margin} must lie in (0, {MAX_MARGIN}] (0.1 = 10 %)"),
        ));
    }
    let limit = k.required_number("limit")?;
    let expect = measured_rms * (1.0 + margin);
    if (limit - expect).abs() > LIMIT_TOLERANCE * expect {
        return Err(k.err(
            "limit",
            format!(
                "{limit:e} is not measured_rms * (1 + margin) = {expect:.4e}: a limit is derived from a measured RMS and a stated margin, never set by hand"
            ),
        ));
    }
    k.unknown(THRESHOLD_KEYS, "a threshold")?;
    Ok(Threshold {
        index: i + 1,
        stage,
        run,
        channel,
        measured_rms,
        margin,
        limit,
    })
}

impl Study {
    pub fn stage(&self, id: &str) -> Option<&Stage> {
        self.stages.iter().find(|s| s.id == id)
    }

    fn stage_err(&self, st: &Stage, key: &str, message: impl Into<String>) -> StudyError {
        StudyError {
            file: self.file.display().to_string(),
            key: format!("stage[{}].{key}", st.index),
            message: message.into(),
        }
    }

    /// Checks the study against its loaded datasets (`datasets[i]` of stage `i`): run ids,
    /// channels of thresholds, effects applicable to the device kind, figures that have data.
    pub fn check_datasets(&self, datasets: &[Option<&Dataset>]) -> Result<(), StudyError> {
        for (st, ds) in self.stages.iter().zip(datasets) {
            let Some(ds) = ds else { continue };
            self.check_effects(st, ds)?;
            self.check_measured(st, ds)?;
            self.check_run_ids(st, ds)?;
            self.check_figures(st, ds)?;
        }
        for t in &self.thresholds {
            self.check_threshold(t, datasets)?;
        }
        Ok(())
    }

    /// The stage's effects apply to the dataset's device kind.
    fn check_effects(&self, st: &Stage, ds: &Dataset) -> Result<(), StudyError> {
        for (j, e) in st.effects.iter().enumerate() {
            let e = Effect::from_name(e).expect("checked on parse");
            if !ehva_model::runmodel::effect_applies(e, ds.device.kind) {
                return Err(self.stage_err(
                    st,
                    &format!("effects[{j}]"),
                    format!(
                        "effect `{e}` does not apply to a {} dataset",
                        ds.device.kind
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Only a simulate stage may run on an input set.
    fn check_measured(&self, st: &Stage, ds: &Dataset) -> Result<(), StudyError> {
        if st.kind != StageKind::Simulate && ds.meta.inputs_only() {
            return Err(self.stage_err(
                st,
                "dataset",
                format!(
                    "`{}` is an input set (inputs_only = true): nothing measured to {}; use a simulate stage",
                    st.dataset_key,
                    st.kind.as_str()
                ),
            ));
        }
        Ok(())
    }

    /// Every run the stage names (`runs`, `lift_runs`, `run_titles`, `reference.values`) is in
    /// the dataset; lift runs are lift traces.
    fn check_run_ids(&self, st: &Stage, ds: &Dataset) -> Result<(), StudyError> {
        let missing = |key: String, r: &str| -> Result<(), StudyError> {
            if ds.runs.iter().any(|x| x.id == r) {
                Ok(())
            } else {
                Err(self.stage_err(st, &key, no_run(r, ds)))
            }
        };
        if let Some(runs) = &st.runs {
            for (j, r) in runs.iter().enumerate() {
                missing(format!("runs[{j}]"), r)?;
            }
        }
        for (j, r) in st.lift_runs.iter().enumerate() {
            missing(format!("lift_runs[{j}]"), r)?;
            if let Some(run) = ds.run(r) {
                if run.test != ehva_data::TestKind::LiftTrace {
                    return Err(self.stage_err(
                        st,
                        &format!("lift_runs[{j}]"),
                        format!("run `{r}` is a {} run, not a lift trace", run.test),
                    ));
                }
            }
        }
        for r in st.run_titles.keys() {
            missing(format!("run_titles.{r}"), r)?;
        }
        if let Some(rf) = &st.reference {
            for r in rf.values.keys() {
                missing(format!("reference.values.{r}"), r)?;
            }
        }
        Ok(())
    }

    /// Each figure has runs of its test kind and fits the device kind.
    fn check_figures(&self, st: &Stage, ds: &Dataset) -> Result<(), StudyError> {
        for (j, f) in st.figures.iter().enumerate() {
            if let Some(test) = f.test() {
                if !ds.runs.iter().any(|r| r.test == test) {
                    return Err(self.stage_err(
                        st,
                        &format!("figures[{j}]"),
                        format!(
                            "figure `{}` needs {test} runs; dataset {} has none",
                            f.name(),
                            ds.meta.name
                        ),
                    ));
                }
            }
            let kind_ok = match f {
                FigureKind::FlowCharacteristics => ds.device.kind == DeviceKind::ServovalveThreeWay,
                FigureKind::FlowGain | FigureKind::PressureGain => {
                    ds.device.kind == DeviceKind::ServovalveFourWay
                }
                _ => true,
            };
            if !kind_ok {
                return Err(self.stage_err(
                    st,
                    &format!("figures[{j}]"),
                    format!(
                        "figure `{}` does not fit a {} dataset{}",
                        f.name(),
                        ds.device.kind,
                        if *f == FigureKind::FlowCharacteristics {
                            " (use flow_gain for a 4-way valve)"
                        } else {
                            " (use flow_characteristics for a 3-way valve)"
                        }
                    ),
                ));
            }
        }
        Ok(())
    }

    /// A threshold's run is in its stage's dataset and has the channel as a fitted one.
    fn check_threshold(
        &self,
        t: &Threshold,
        datasets: &[Option<&Dataset>],
    ) -> Result<(), StudyError> {
        let si = self
            .stages
            .iter()
            .position(|s| s.id == t.stage)
            .expect("checked on parse");
        let Some(ds) = datasets[si] else {
            return Ok(());
        };
        let err = |key: &str, message: String| StudyError {
            file: self.file.display().to_string(),
            key: format!("threshold[{}].{key}", t.index - 1),
            message,
        };
        let Some(run) = ds.run(&t.run) else {
            return Err(err("run", no_run(&t.run, ds)));
        };
        let chans = fitted_channels(run);
        if !chans.contains(&t.channel.as_str()) {
            return Err(err(
                "channel",
                format!(
                    "run `{}` has no fitted channel `{}` (it has: {})",
                    t.run,
                    t.channel,
                    chans.join(", ")
                ),
            ));
        }
        Ok(())
    }

    /// Stages `check` re-runs: the gated fit stages and the fit stages they fix parameters
    /// from, in file order.
    pub fn gated_stages(&self) -> Vec<usize> {
        let mut need: BTreeSet<String> = self.thresholds.iter().map(|t| t.stage.clone()).collect();
        let mut todo: Vec<String> = need.iter().cloned().collect();
        while let Some(id) = todo.pop() {
            if let Some(s) = self.stage(&id) {
                for d in &s.fix_from {
                    if need.insert(d.clone()) {
                        todo.push(d.clone());
                    }
                }
            }
        }
        self.stages
            .iter()
            .enumerate()
            .filter(|(_, s)| need.contains(&s.id))
            .map(|(i, _)| i)
            .collect()
    }
}

/// The message for a run id the dataset lacks.
fn no_run(r: &str, ds: &Dataset) -> String {
    format!(
        "no run `{r}` in dataset {} (runs: {})",
        ds.meta.name,
        ds.run_ids()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const OK: &str = r#"
format = "ehva-study/1"
title = "t"
[[stage]]
id = "valve"
kind = "fit"
dataset = "../datasets/bench-flow-3way"
figures = ["flow_characteristics", "residuals"]
[[stage]]
id = "drive"
kind = "fit"
dataset = "../datasets/bench-lift"
fix_from = "valve"
[[threshold]]
stage = "valve"
run = "PA_2MPa"
channel = "q_m3s"
measured_rms = 5.781e-7
margin = 0.1
limit = 6.359e-7
"#;

    fn p(text: &str) -> Result<Study, StudyError> {
        parse(text, Path::new("experiments/s.toml"))
    }

    #[test]
    fn parses_a_study() {
        let s = p(OK).unwrap();
        assert_eq!(s.name, "s");
        assert_eq!(s.stages.len(), 2);
        assert_eq!(s.stages[1].fix_from, vec!["valve"]);
        assert_eq!(
            s.stages[0].dataset,
            Path::new("experiments/../datasets/bench-flow-3way")
        );
        assert!(s.stages[0].profiles);
        assert_eq!(s.thresholds[0].limit, 6.359e-7);
        assert_eq!(s.gated_stages(), vec![0]);
    }

    fn err(text: &str) -> StudyError {
        p(text).unwrap_err()
    }

    #[test]
    fn errors_name_file_and_key() {
        let e = err(&OK.replace("figures = [", "figurs = ["));
        assert_eq!(e.key, "stage[0].figurs");
        assert!(
            e.to_string()
                .starts_with("experiments/s.toml: key `stage[0].figurs`"),
            "{e}"
        );
        let e = err(&OK.replace("\"residuals\"", "\"residual\""));
        assert_eq!(e.key, "stage[0].figures[1]");
        let e = err(&OK.replace("fix_from = \"valve\"", "fix_from = \"nope\""));
        assert_eq!(e.key, "stage[1].fix_from[0]");
        let e = err(&OK.replace("margin = 0.1", "margin = \"ten\""));
        assert_eq!(e.key, "threshold[0].margin");
        let e = err(&OK.replace("limit = 6.359e-7", "limit = 9e-7"));
        assert_eq!(e.key, "threshold[0].limit");
        assert!(e.message.contains("never set by hand"), "{e}");
        let e = err(&OK.replace("ehva-study/1", "ehva-study/9"));
        assert_eq!(e.key, "format");
        let e = err(&OK.replace(
            "kind = \"fit\"\ndataset = \"../datasets/bench-lift\"",
            "kind = \"fitt\"\ndataset = \"x\"",
        ));
        assert_eq!(e.key, "stage[1].kind");
        let e = err("format = \"ehva-study/1\"\ntitle = 3\n");
        assert_eq!(e.key, "title");
        let e = err("format = \"ehva-study/1\"\ntitle = \"x\"\n");
        assert_eq!(e.key, "stage");
        let e = err("format = = 1");
        assert!(e.message.contains("not valid TOML"));
        let e = err(&OK.replace("stage = \"valve\"", "stage = \"drive2\""));
        assert_eq!(e.key, "threshold[0].stage");
        let e = err(&OK.replace(
            "margin = 0.1\nlimit = 6.359e-7",
            "margin = 2.0\nlimit = 1.7343e-6",
        ));
        assert_eq!(e.key, "threshold[0].margin");
        let e = err(&OK.replace("id = \"drive\"", "id = \"valve\""));
        assert_eq!(e.key, "stage[1].id");
        let e = err(&OK.replace(
            "kind = \"fit\"\ndataset = \"../datasets/bench-lift\"",
            "kind = \"fit\"\ndataset = \"../datasets/bench-lift\"\nbounds = { V0 = [1.0, 0.5] }",
        ));
        assert_eq!(e.key, "stage[1].bounds.V0");
        let e = err(&OK.replace(
            "kind = \"fit\"\ndataset = \"../datasets/bench-lift\"",
            "kind = \"fit\"\ndataset = \"../datasets/bench-lift\"\nfix = { Q = 1.0 }",
        ));
        assert_eq!(e.key, "stage[1].fix.Q");
    }

    #[test]
    fn thresholds_must_sit_on_fit_stages_over_fits() {
        let text = OK
            .replace(
                "id = \"valve\"\nkind = \"fit\"",
                "id = \"valve\"\nkind = \"diagnose\"",
            )
            .replace("figures = [\"flow_characteristics\", \"residuals\"]", "");
        let e = err(&text);
        assert_eq!(e.key, "threshold[0].stage");
        let text2 = text
            .replace("stage = \"valve\"", "stage = \"drive\"")
            .replace("PA_2MPa", "p06_F210_modeA");
        let e = err(&text2);
        assert!(e.message.contains("does not re-run"), "{e}");
    }
}
