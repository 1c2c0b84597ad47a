//! The model builder: what every command and study stage does to get from a dataset and the
//! user's choices to a [`Model`]. In order: the workbench defaults (MODEL.md section 5), the
//! dataset's `[device]` table, a parameter file, then (later, per run) each run's own settings.
//! One place, so `simulate`, `fit`, `diagnose`, `design` and `ehva run` cannot disagree.

use std::collections::BTreeMap;
use std::path::Path;

use ehva_data::{Dataset, LoadReport};
use ehva_sim::{EffectSet, Params, ServovalveModel, SimError};

use crate::paramfile::{self, ParamFileError};
use crate::runmodel::{self, Model, ModelError};

/// Which servovalve model drives the device: one named, or `Auto` (the dataset's
/// `[device] pilot_model`, else the reduced model).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServovalveChoice {
    Auto,
    Reduced,
    TwoStage,
    FlapperNozzle,
}

impl ServovalveChoice {
    /// The names the CLI and study files use.
    pub const NAMES: [&'static str; 4] = ["auto", "reduced", "two-stage", "flapper-nozzle"];

    /// The choice a name stands for (`None` for an unknown name).
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "auto" => Some(ServovalveChoice::Auto),
            "reduced" => Some(ServovalveChoice::Reduced),
            "two-stage" => Some(ServovalveChoice::TwoStage),
            "flapper-nozzle" => Some(ServovalveChoice::FlapperNozzle),
            _ => None,
        }
    }
}

/// What a caller chooses about the model; the rest comes from the dataset.
#[derive(Debug, Clone)]
pub struct ModelSpec<'a> {
    /// Parameter file (flat TOML, SI) overriding defaults and `[device]`.
    pub params_file: Option<&'a Path>,
    /// Comma-separated catalogue effects to switch on.
    pub effects: &'a str,
    pub servovalve: ServovalveChoice,
    /// Relative tolerance of the lift-trace integrator, in (0, 0.1).
    pub rtol: f64,
}

/// Why a model cannot be built: always the user's input (CLI exit 2).
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error(transparent)]
    Effects(#[from] SimError),
    #[error(
        "effect `{effect}` does not apply to a {kind} dataset (it is a {domain} effect; see `ehva effects`)"
    )]
    NotApplicable {
        effect: String,
        kind: String,
        domain: String,
    },
    #[error(transparent)]
    Device(#[from] ModelError),
    #[error(transparent)]
    ParamFile(#[from] ParamFileError),
    #[error("--rtol {0} must lie in (0, 0.1)")]
    Rtol(f64),
    #[error("[device] pilot_model = `{0}` is unknown (known: flapper_nozzle_seed003)")]
    PilotModel(String),
}

/// Loads a dataset, checking `[device]` symbols against MODEL.md section 5.
// The error names file, row and column (and the offending text); it is made at most once per
// command, so its size costs nothing, and callers test for it by type (exit code 2).
#[allow(clippy::result_large_err)]
pub fn load_dataset(dir: &Path) -> Result<(Dataset, LoadReport), ehva_data::DataError> {
    let known = |s: &str| Params::is_symbol(s);
    let opts = ehva_data::LoadOptions {
        known_param: Some(&known),
    };
    ehva_data::load_with(dir, &opts)
}

/// The model of `spec` for `ds`, and a note for every parameter-file value that overrides the
/// dataset's `[device]` table.
pub fn build(spec: &ModelSpec, ds: &Dataset) -> Result<(Model, Vec<String>), BuildError> {
    let effects = EffectSet::parse_list(spec.effects)?;
    for e in effects.iter() {
        if !runmodel::effect_applies(e, ds.device.kind) {
            return Err(BuildError::NotApplicable {
                effect: e.to_string(),
                kind: ds.device.kind.to_string(),
                domain: runmodel::foreign_domain(e).to_string(),
            });
        }
    }
    let mut params = runmodel::device_params(ds, &Params::default())?;
    let mut notes = Vec::new();
    if let Some(path) = spec.params_file {
        let pairs = paramfile::read(path)?;
        notes.extend(override_notes(path, &pairs, ds));
        paramfile::apply(&mut params, &pairs);
    }
    if !(spec.rtol > 0.0 && spec.rtol < 0.1) {
        return Err(BuildError::Rtol(spec.rtol));
    }
    let mut model = Model::new(params, effects);
    model.servovalve = match spec.servovalve {
        ServovalveChoice::TwoStage => ServovalveModel::TwoStage,
        ServovalveChoice::FlapperNozzle => ServovalveModel::FlapperNozzle,
        ServovalveChoice::Auto => pilot_model(ds)?,
        ServovalveChoice::Reduced => ServovalveModel::Reduced,
    };
    model.sim.rtol = spec.rtol;
    Ok((model, notes))
}

/// Reads a `--fix` parameter file (if any) into the model, with a note for every value that
/// overrides the dataset's `[device]` table. Returns the fixed values.
pub fn apply_fix_file(
    path: Option<&Path>,
    ds: &Dataset,
    model: &mut Model,
    notes: &mut Vec<String>,
) -> Result<BTreeMap<String, f64>, ParamFileError> {
    let Some(path) = path else {
        return Ok(Default::default());
    };
    let f = paramfile::read(path)?;
    notes.extend(override_notes(path, &f, ds));
    paramfile::apply(&mut model.params, &f);
    Ok(f)
}

/// One note per value of a parameter file that differs from the dataset's `[device]` value.
fn override_notes(path: &Path, pairs: &BTreeMap<String, f64>, ds: &Dataset) -> Vec<String> {
    pairs
        .iter()
        .filter_map(|(k, v)| {
            let dv = ds.device.params.get(k)?;
            (dv != v).then(|| {
                format!(
                    "{}: `{k}` = {v} overrides the dataset's [device] value {dv}",
                    path.display()
                )
            })
        })
        .collect()
}

/// The servovalve model a dataset's `[device] pilot_model` names (MODEL.md 1.4); `reduced`
/// without one.
fn pilot_model(ds: &Dataset) -> Result<ServovalveModel, BuildError> {
    match ds.device.pilot_model.as_deref() {
        None => Ok(ServovalveModel::Reduced),
        Some("flapper_nozzle_seed003") => Ok(ServovalveModel::FlapperNozzle),
        Some(other) => Err(BuildError::PilotModel(other.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dataset() -> Dataset {
        let (ds, _) = load_dataset(Path::new("../../datasets/seed000-fig7")).unwrap();
        ds
    }

    fn spec(effects: &str) -> ModelSpec<'_> {
        ModelSpec {
            params_file: None,
            effects,
            servovalve: ServovalveChoice::Auto,
            rtol: 1e-6,
        }
    }

    #[test]
    fn names_round_trip_and_unknown_is_none() {
        for n in ServovalveChoice::NAMES {
            assert!(ServovalveChoice::from_name(n).is_some(), "{n}");
        }
        assert_eq!(ServovalveChoice::from_name("three-stage"), None);
    }

    #[test]
    fn refuses_foreign_effects_bad_tolerance_and_unknown_effects() {
        let ds = dataset();
        let e = build(&spec("er_yield_stress"), &ds).unwrap_err();
        assert!(matches!(e, BuildError::NotApplicable { .. }), "{e}");
        assert!(
            e.to_string().contains("does not apply to a valve_drive"),
            "{e}"
        );
        let mut s = spec("");
        s.rtol = 0.5;
        assert!(matches!(build(&s, &ds), Err(BuildError::Rtol(_))));
        assert!(matches!(
            build(&spec("no_such_effect"), &ds),
            Err(BuildError::Effects(_))
        ));
    }

    #[test]
    fn parameter_file_overrides_device_values_with_a_note() {
        let ds = dataset();
        let dir = std::env::temp_dir().join(format!("ehva-builder-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (sym, dv) = ds.device.params.iter().next().expect("a [device] value");
        let path = dir.join("p.toml");
        std::fs::write(&path, format!("{sym} = {}\n", paramfile::fmt_f64(dv * 2.0))).unwrap();
        let mut s = spec("");
        s.params_file = Some(&path);
        let (model, notes) = build(&s, &ds).unwrap();
        assert_eq!(model.params.get(sym).unwrap(), dv * 2.0);
        assert_eq!(notes.len(), 1, "{notes:?}");
        assert!(notes[0].contains("overrides the dataset's [device] value"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
