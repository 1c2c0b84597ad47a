//! Which parameters a dataset fit estimates, within which bounds, from which start.
//!
//! * **Default free sets** ([`default_free`]) by device kind, minus what the dataset's `[device]`
//!   table or the caller's fixed file already knows:
//!   - `servovalve_3way`: `x0S`, `x0T`, `K_QS`, `K_QT` (seed 000 Fig. 6: laps and flow
//!     coefficients from no-load flow at several supply pressures). `i_0` is not in the set:
//!     with both laps free it is confounded with them (the openings depend on
//!     `k_x i_0 + x0S` and `k_x i_0 - x0T` only), exactly while the spool stays below its
//!     travel limit, and only through the few saturated samples beyond it (correlations
//!     near 0.98 on bench-flow-3way), so freeing it adds a (near-)singular direction.
//!   - `servovalve_4way`: the four laps `x_PA`, `x_AT`, `x_PB`, `x_BT`, the four coefficients
//!     `K_PA`, `K_AT`, `K_PB`, `K_BT` and the spool gain `k_x`. With static tests alone the
//!     flows depend on `K k_x` and `lap / k_x` only (below the travel limit), so a free `k_x`
//!     is flagged as a singular direction unless the data saturate the spool: fix it from a
//!     datasheet (`[device]` or `--fix`) when it is known.
//!   - `valve_drive`: the drive unknowns `C` (viscous friction), `F_t` (Coulomb friction),
//!     `k_v` (chamber leakage), `E` (bulk modulus), `V0` (dead volume): what seed 000 leaves
//!     to identification once the servovalve is characterised (its laps and coefficients
//!     fixed from a flow fit) and the masses, spring and piston are measured.
//! * **Effects** add their catalogue parameters (primary and shape, `Effect::params`) as free
//!   with the catalogue ranges as bounds, unless fixed.
//! * **Bounds** ([`default_bounds`]): the table [`DEFAULT_BOUNDS`] for section 5 symbols, then
//!   the effect catalogue ranges; a symbol in neither gets `[v/10, 10 v]` (log) around a
//!   positive current value and is refused otherwise (give explicit bounds).
//! * **Start** ([`param_set`]): the model's current value (defaults, `[device]`, parameter
//!   files) where it lies inside the bounds, else the (geometric, for log-scale parameters)
//!   midpoint of the bounds (e.g. an effect parameter at its null of 0).
//! * **Per-run parameters**: a symbol listed as per run gets one free copy per training run
//!   (key `symbol@run`).

use std::collections::{BTreeMap, BTreeSet};

use ehva_data::{Dataset, DeviceKind};
use ehva_sim::{Effect, EffectSet, Params};

use crate::runmodel::{run_overrides, Model};
use ehva_estimate::error::FitError;
use ehva_estimate::params::{ParamSet, ParamSpec, Scale};

/// Default bounds of one symbol.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundSpec {
    pub symbol: &'static str,
    pub lower: f64,
    pub upper: f64,
    pub scale: Scale,
}

const fn b(symbol: &'static str, lower: f64, upper: f64, scale: Scale) -> BoundSpec {
    BoundSpec {
        symbol,
        lower,
        upper,
        scale,
    }
}

use Scale::{Linear as Lin, Log};

/// Default fitting bounds of MODEL.md section 5 symbols (SI). Chosen as the physically
/// plausible range of a bench servovalve and engine-valve drive, wide enough that a bound is
/// only reached by a parameter the data cannot pin down (reported as `at_bound`):
///
/// | symbols | range | why |
/// |---|---|---|
/// | laps `x0S x0T x_PA x_AT x_PB x_BT` | -100 .. 100 um | beyond the usual 0-50 um overlaps and underlaps, within the 250 um travel |
/// | edge coefficients `K_*` | 1e-5 .. 1e-2 (log) | `c_q sqrt(2/rho) pi d_s` is ~6e-4 for d_s 6.8 mm; 1/60 .. 16 x that |
/// | `k_x` | 1e-4 .. 2e-2 m/A (log) | 0.25 mm at 1 mA .. 2.5 A |
/// | `i_0` | -20 .. 20 mA | a null bias within a fifth of a 100 mA rating |
/// | `x_max` | 20 um .. 2 mm (log) | |
/// | `R`, `L` | 1 .. 1e4 Ohm, 0.1 mH .. 2 H (log) | coils of bench servovalves |
/// | `w_v`, `z_v` | 60 .. 2e4 rad/s (log), 0.05 .. 3 | 10 Hz .. 3 kHz |
/// | `V0`, `V0B` | 1e-8 .. 1e-4 m^3 (log) | 0.01 .. 100 cm^3 |
/// | `E` | 1e8 .. 3e9 Pa (log) | aerated oil and hose compliance .. stiff mineral oil |
/// | `k_v` | 1e-16 .. 1e-9 m^3/(s Pa) (log) | 1e-16 is no leakage at any bench pressure |
/// | `C`, `C_v` | 0 .. 1000, 0 .. 500 N s/m | |
/// | `F_t`, `F_tv` | 0 .. 300, 0 .. 200 N | up to about the spring preload |
/// | `A`, `A_B`, `y_pmax`, `D_vs` | 1e-6 .. 1e-3 m^2 (log), 1 .. 30 mm, 5 .. 60 mm | |
/// | `m_p`, `m_v` | 1 g .. 1 kg (log) | |
/// | `k`, `F_0` | 1e3 .. 2e5 N/m (log), 0 .. 2000 N | |
/// | `p_min` | -0.1 .. 0 MPa | |
/// | `k_eta`, `m_eta` | 1 .. 1e3 Pa s (log), 0.3 .. 3 | ER law's field coefficient and exponent around seed 002's 30.25 and 1.431 |
/// | `w_er`, `x_lap`, `A_d` | 0.1 .. 20 mm (log), -0.5 .. 0.5 mm, 1e-5 .. 2e-3 m^2 (log) | ER main stage: ported width, lap, diaphragm area (3.6 .. 50 mm diameter) |
pub const DEFAULT_BOUNDS: &[BoundSpec] = &[
    b("R", 1.0, 1.0e4, Log),
    b("L", 1.0e-4, 2.0, Log),
    b("k_x", 1.0e-4, 2.0e-2, Log),
    b("i_0", -0.02, 0.02, Lin),
    // MODEL.md 1.4 (flapper-nozzle, seed 003 Table 1 in the middle)
    b("c_dm", 0.3, 1.0, Lin),
    b("c_dn", 0.3, 1.0, Lin),
    b("c_phi", 1.0e-4, 1.0, Log),
    b("k_a", -5.0, 5.0, Lin),
    b("x_max", 2.0e-5, 2.0e-3, Log),
    b("w_v", 60.0, 2.0e4, Log),
    b("z_v", 0.05, 3.0, Lin),
    b("K_QS", 1.0e-5, 1.0e-2, Log),
    b("K_QT", 1.0e-5, 1.0e-2, Log),
    b("x0S", -1.0e-4, 1.0e-4, Lin),
    b("x0T", -1.0e-4, 1.0e-4, Lin),
    b("K_PA", 1.0e-5, 1.0e-2, Log),
    b("K_AT", 1.0e-5, 1.0e-2, Log),
    b("K_PB", 1.0e-5, 1.0e-2, Log),
    b("K_BT", 1.0e-5, 1.0e-2, Log),
    b("x_PA", -1.0e-4, 1.0e-4, Lin),
    b("x_AT", -1.0e-4, 1.0e-4, Lin),
    b("x_PB", -1.0e-4, 1.0e-4, Lin),
    b("x_BT", -1.0e-4, 1.0e-4, Lin),
    b("V0", 1.0e-8, 1.0e-4, Log),
    b("V0B", 1.0e-8, 1.0e-4, Log),
    b("E", 1.0e8, 3.0e9, Log),
    b("k_v", 1.0e-16, 1.0e-9, Log),
    b("p_min", -1.0e5, 0.0, Lin),
    b("A", 1.0e-6, 1.0e-3, Log),
    b("A_B", 1.0e-6, 1.0e-3, Log),
    b("y_pmax", 1.0e-3, 3.0e-2, Lin),
    b("m_p", 1.0e-3, 1.0, Log),
    b("m_v", 1.0e-3, 1.0, Log),
    b("k", 1.0e3, 2.0e5, Log),
    b("F_0", 0.0, 2000.0, Lin),
    b("C", 0.0, 1000.0, Lin),
    b("F_t", 0.0, 300.0, Lin),
    b("C_v", 0.0, 500.0, Lin),
    b("F_tv", 0.0, 200.0, Lin),
    b("D_vs", 5.0e-3, 6.0e-2, Lin),
    // ER servovalve (MODEL.md 6): the law's field coefficient and exponent around seed 002's
    // 30.25 and 1.431; the main stage's free quantities (6.4, readings 16-17)
    b("k_eta", 1.0, 1.0e3, Log),
    b("m_eta", 0.3, 3.0, Lin),
    b("w_er", 1.0e-4, 2.0e-2, Log),
    b("x_lap", -5.0e-4, 5.0e-4, Lin),
    b("A_d", 1.0e-5, 2.0e-3, Log),
];

/// Errors in choosing what to fit: all bad input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetupError {
    #[error("`{0}` is not a parameter symbol (MODEL.md section 4/5; `ehva params` lists them)")]
    UnknownSymbol(String),
    #[error(
        "`{0}` is fixed by the parameter file given to fix parameters; it cannot also be free"
    )]
    FreeAndFixed(String),
    #[error("`{symbol}` is set per run by {by} (run `{run}`); it cannot be fitted as a shared parameter (fit it per run, or drop it)")]
    SetPerRun {
        symbol: String,
        run: String,
        by: String,
    },
    #[error("no default bounds for `{symbol}` (current value {value}); give them explicitly")]
    NoBounds { symbol: String, value: f64 },
    #[error("bounds of `{symbol}`: {reason}")]
    BadBounds { symbol: String, reason: String },
    #[error("nothing to fit: every parameter of the default set for a {kind} dataset is fixed ({fixed}); name some with --free")]
    NothingFree { kind: String, fixed: String },
    #[error("no training runs")]
    NoTrainingRuns,
    #[error("run index {0} is not in the dataset")]
    BadRun(usize),
    #[error("run `{run}`: {reason}")]
    Run { run: String, reason: String },
    #[error("channel `{channel}`: {reason}")]
    Channel { channel: String, reason: String },
    #[error(transparent)]
    Param(#[from] FitError),
}

/// The default free symbols of a dataset kind (see the module docs).
pub fn default_free(kind: DeviceKind) -> &'static [&'static str] {
    match kind {
        DeviceKind::ServovalveThreeWay => &["x0S", "x0T", "K_QS", "K_QT"],
        DeviceKind::ServovalveFourWay => &[
            "x_PA", "x_AT", "x_PB", "x_BT", "K_PA", "K_AT", "K_PB", "K_BT", "k_x",
        ],
        DeviceKind::ValveDrive => &["C", "F_t", "k_v", "E", "V0"],
        DeviceKind::ValveDriveDouble => &["C", "F_t", "k_v", "E", "V0", "V0B"],
        // the ER valve's free quantities are named per study (--free)
        // the ER law's field coefficient and exponent (Fig. 6 data); a study names the main
        // stage's free quantities (c_s, w_er, x_lap, A_d) explicitly
        DeviceKind::ServovalveEr => &["k_eta", "m_eta"],
    }
}

/// The default free symbols of a flapper-nozzle servovalve (`[device] pilot_model =
/// "flapper_nozzle_seed003"`): the main-stage discharge coefficient (flow gain), the armature
/// damping and the net torque-motor stiffness, which a datasheet rarely gives.
pub const FLAPPER_FREE: &[&str] = &["c_dm", "c_phi", "k_a"];

/// Default bounds and scale of `symbol` ([`DEFAULT_BOUNDS`], then the effect catalogue).
pub fn default_bounds(symbol: &str) -> Option<(f64, f64, Scale)> {
    if let Some(bs) = DEFAULT_BOUNDS.iter().find(|b| b.symbol == symbol) {
        return Some((bs.lower, bs.upper, bs.scale));
    }
    Effect::ALL
        .iter()
        .flat_map(|e| e.params().iter())
        .find(|p| p.symbol == symbol)
        .map(|p| {
            let scale = match p.scale {
                ehva_sim::effects::Scale::Linear => Scale::Linear,
                ehva_sim::effects::Scale::Log => Scale::Log,
            };
            (p.lower, p.upper, scale)
        })
}

/// Whether `symbol` is a parameter symbol of the simulator (sections 4 and 5).
pub fn is_symbol(symbol: &str) -> bool {
    Params::is_symbol(symbol)
}

/// The free symbols of a fit: `explicit` (when given) or the kind's default set minus
/// `fixed` and the dataset's `[device]` symbols; plus the parameters of `effects` that are not
/// fixed. Order: as listed, then effect parameters in catalogue order; no duplicates.
pub fn free_symbols(
    ds: &Dataset,
    explicit: Option<&[String]>,
    effects: EffectSet,
    fixed: &BTreeSet<String>,
) -> Result<Vec<String>, SetupError> {
    let known = |s: &str| fixed.contains(s) || ds.device.params.contains_key(s);
    let mut out: Vec<String> = Vec::new();
    match explicit {
        Some(list) => {
            for s in list {
                if !is_symbol(s) {
                    return Err(SetupError::UnknownSymbol(s.clone()));
                }
                if fixed.contains(s) {
                    return Err(SetupError::FreeAndFixed(s.clone()));
                }
                if !out.contains(s) {
                    out.push(s.clone());
                }
            }
        }
        None => {
            // MODEL.md 1.4: a flapper-nozzle valve's unknowns are not the edge laps of 2
            let defaults = match ds.device.pilot_model.as_deref() {
                Some("flapper_nozzle_seed003") => FLAPPER_FREE,
                _ => default_free(ds.device.kind),
            };
            out.extend(defaults.iter().filter(|s| !known(s)).map(|s| s.to_string()));
        }
    }
    for e in effects.iter() {
        for p in e.params() {
            if !known(p.symbol) && !out.iter().any(|s| s == p.symbol) {
                out.push(p.symbol.to_string());
            }
        }
    }
    if out.is_empty() {
        let mut f: Vec<String> = default_free(ds.device.kind)
            .iter()
            .map(|s| s.to_string())
            .collect();
        f.retain(|s| known(s));
        return Err(SetupError::NothingFree {
            kind: ds.device.kind.to_string(),
            fixed: f.join(", "),
        });
    }
    Ok(out)
}

/// The symbols a run sets itself (`spring_preload_N` sets `F_0`; `[run.params]` keys), with
/// what sets them.
pub fn run_set_symbols(
    ds: &Dataset,
    run_index: usize,
) -> Result<BTreeMap<String, String>, SetupError> {
    let run = &ds.runs[run_index];
    let mut out = BTreeMap::new();
    if run.spring_preload_n().is_some() {
        out.insert("F_0".to_string(), "spring_preload_N".to_string());
    }
    let ov = run_overrides(run).map_err(|e| SetupError::Run {
        run: run.id.clone(),
        reason: e.to_string(),
    })?;
    for k in ov.keys() {
        out.insert(k.clone(), "[run.params]".to_string());
    }
    Ok(out)
}

/// The parameter set of a dataset fit: one spec per free symbol (shared), or one per training
/// run for symbols in `per_run`; `bounds` overrides the default bounds. Start values from
/// `model.params` (see the module docs).
pub fn param_set(
    model: &Model,
    ds: &Dataset,
    free: &[String],
    per_run: &[String],
    training: &[usize],
    bounds: &BTreeMap<String, (f64, f64)>,
) -> Result<ParamSet, SetupError> {
    if training.is_empty() {
        return Err(SetupError::NoTrainingRuns);
    }
    if let Some(&bad) = training.iter().find(|&&i| i >= ds.runs.len()) {
        return Err(SetupError::BadRun(bad));
    }
    let mut symbols: Vec<String> = free.to_vec();
    for s in per_run {
        if !symbols.contains(s) {
            symbols.push(s.clone());
        }
    }
    let mut specs = Vec::new();
    for s in &symbols {
        if !is_symbol(s) {
            return Err(SetupError::UnknownSymbol(s.clone()));
        }
        let current = model.params.get(s).expect("checked symbol");
        let (lo, hi, scale) = match (bounds.get(s), default_bounds(s)) {
            (Some(&(lo, hi)), Some((_, _, sc))) => (
                lo,
                hi,
                if sc == Scale::Log && lo <= 0.0 {
                    Scale::Linear
                } else {
                    sc
                },
            ),
            (Some(&(lo, hi)), None) => (lo, hi, if lo > 0.0 { Scale::Log } else { Scale::Linear }),
            (None, Some(d)) => d,
            (None, None) if current.is_finite() && current > 0.0 => {
                (current / 10.0, current * 10.0, Scale::Log)
            }
            (None, None) => {
                return Err(SetupError::NoBounds {
                    symbol: s.clone(),
                    value: current,
                })
            }
        };
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(SetupError::BadBounds {
                symbol: s.clone(),
                reason: format!("need finite lower < upper, got [{lo}, {hi}]"),
            });
        }
        let inside = current.is_finite()
            && current >= lo
            && current <= hi
            && !(scale == Scale::Log && current <= 0.0);
        let start = if inside {
            current
        } else if scale == Scale::Log {
            (lo.max(f64::MIN_POSITIVE) * hi).sqrt().clamp(lo, hi)
        } else {
            0.5 * (lo + hi)
        };
        let mut base = ParamSpec::bounded(s, start, lo, hi);
        if scale == Scale::Log {
            base = base.log();
        }
        if per_run.contains(s) {
            for &ri in training {
                specs.push(base.clone().in_group(&ds.runs[ri].id));
            }
        } else {
            for &ri in training {
                if let Some(by) = run_set_symbols(ds, ri)?.get(s) {
                    return Err(SetupError::SetPerRun {
                        symbol: s.clone(),
                        run: ds.runs[ri].id.clone(),
                        by: by.clone(),
                    });
                }
            }
            specs.push(base);
        }
    }
    Ok(ParamSet::new(specs)?)
}
