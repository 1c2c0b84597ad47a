//! What a dataset fit writes: the JSON document, the parameter file (`P.toml`) and the
//! readable report.
//!
//! * [`FitJson`]: `parameters` (fitted shared values and the fixed ones passed in, by symbol;
//!   per-run values as `symbol@run`), `fixed`, `free`, `stderr`, `ci95` (`null` = open end),
//!   `correlation` (`symbols`, `matrix`), `runs.<id>.rms.<column>` (SI, `model - data`) with
//!   `weighted_rms`, `sigma`, `mean`, `rho1`, `n` beside it, `converged`, `cost`, `n_data`,
//!   `n_eff`, `s2`, `info` (log-likelihood, AIC, BIC), `flags`, `warnings`, `multistart`,
//!   `details` (per-parameter reports with profiles).
//! * [`param_toml`]: a flat `symbol = value` file of the fitted shared parameters and the fixed
//!   ones passed in (so it can be passed on as the next fit's fixed file), then tables that a
//!   parameter-file reader ignores: `[stderr]`, `[ci95]` (open ends as `"open"`; absent when
//!   profiles were not computed) and
//!   `[per_run.<id>]` for per-run estimates.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use ehva_sim::Params;
use serde::Serialize;

use super::{DatasetFit, InfoCriteria, SigmaMethod};
use crate::paramfile::fmt_f64;
use ehva_estimate::fit::{Flag, ParamReport, SymMatrix};
use ehva_estimate::multistart::MultiStartSummary;

/// One run in the JSON document.
#[derive(Debug, Clone, Serialize)]
pub struct RunJson {
    pub training: bool,
    pub error: Option<String>,
    /// RMS of `model - data` per channel, SI.
    pub rms: BTreeMap<String, f64>,
    pub weighted_rms: BTreeMap<String, f64>,
    pub mean: BTreeMap<String, f64>,
    pub max_abs: BTreeMap<String, f64>,
    pub sigma: BTreeMap<String, f64>,
    pub sigma_method: BTreeMap<String, SigmaMethod>,
    pub rho1: BTreeMap<String, f64>,
    pub n: BTreeMap<String, usize>,
}

/// The JSON document of a dataset fit.
#[derive(Debug, Clone, Serialize)]
pub struct FitJson<'a> {
    pub dataset: &'a str,
    pub kind: &'a str,
    pub effects: &'a [String],
    pub training: &'a [String],
    pub free: &'a [String],
    pub parameters: BTreeMap<String, f64>,
    pub fixed: &'a BTreeMap<String, f64>,
    pub stderr: &'a BTreeMap<String, Option<f64>>,
    pub ci95: &'a BTreeMap<String, [Option<f64>; 2]>,
    pub identifiable: BTreeMap<String, bool>,
    pub correlation: &'a SymMatrix,
    pub covariance: &'a SymMatrix,
    pub runs: BTreeMap<String, RunJson>,
    pub converged: bool,
    pub status: &'a str,
    pub cost: f64,
    pub n_data: usize,
    pub n_eff: f64,
    pub rank: usize,
    pub s2: f64,
    pub inflation: f64,
    pub profile_threshold: f64,
    pub info: &'a InfoCriteria,
    pub passes: usize,
    pub iterations: usize,
    pub evaluations: usize,
    pub flags: &'a [Flag],
    pub warnings: &'a [String],
    pub multistart: Option<&'a MultiStartSummary>,
    pub details: &'a [ParamReport],
}

/// The fitted shared values and `fixed`, by symbol (what [`param_toml`] writes flat).
pub fn flat_parameters(fit: &DatasetFit, fixed: &BTreeMap<String, f64>) -> BTreeMap<String, f64> {
    let mut out = fixed.clone();
    for s in fit.params.free_specs() {
        if s.group.is_none() {
            out.insert(s.symbol.clone(), s.value);
        }
    }
    out
}

/// The JSON document; `fixed` are the values of the fixed-parameter file (echoed).
pub fn fit_json<'a>(fit: &'a DatasetFit, fixed: &'a BTreeMap<String, f64>) -> FitJson<'a> {
    let r = &fit.result;
    let mut parameters = flat_parameters(fit, fixed);
    for s in fit.params.free_specs() {
        if s.group.is_some() {
            parameters.insert(s.key(), s.value);
        }
    }
    let runs = fit
        .runs
        .iter()
        .map(|(id, rr)| {
            let m = |f: &dyn Fn(&super::ChannelResiduals) -> f64| {
                rr.channels
                    .iter()
                    .map(|(c, v)| (c.clone(), f(v)))
                    .collect::<BTreeMap<_, _>>()
            };
            (
                id.clone(),
                RunJson {
                    training: rr.training,
                    error: rr.error.clone(),
                    rms: m(&|c| c.rms),
                    weighted_rms: m(&|c| c.weighted_rms),
                    mean: m(&|c| c.mean),
                    max_abs: m(&|c| c.max_abs),
                    sigma: m(&|c| c.sigma),
                    sigma_method: rr
                        .channels
                        .iter()
                        .map(|(c, v)| (c.clone(), v.sigma_method))
                        .collect(),
                    rho1: m(&|c| c.rho1),
                    n: rr.channels.iter().map(|(c, v)| (c.clone(), v.n)).collect(),
                },
            )
        })
        .collect();
    FitJson {
        dataset: &fit.dataset,
        kind: &fit.kind,
        effects: &fit.effects,
        training: &fit.training,
        free: &r.free,
        parameters,
        fixed,
        stderr: &r.stderr,
        ci95: &r.ci95,
        identifiable: r
            .details
            .iter()
            .map(|d| (d.key.clone(), d.identifiable))
            .collect(),
        correlation: &r.correlation,
        covariance: &r.covariance,
        runs,
        converged: r.converged,
        status: &r.status,
        cost: r.cost,
        n_data: r.n_data,
        n_eff: r.n_eff,
        rank: r.rank,
        s2: r.s2,
        inflation: r.inflation,
        profile_threshold: r.profile_threshold,
        info: &fit.info,
        passes: fit.passes,
        iterations: r.iterations,
        evaluations: r.evaluations,
        flags: &r.flags,
        warnings: &fit.warnings,
        multistart: r.multistart.as_ref(),
        details: &r.details,
    }
}

fn unit(symbol: &str) -> &'static str {
    Params::unit(symbol).unwrap_or("")
}

/// The parameter file of a fit (see the module docs); `header` lines become comments.
pub fn param_toml(fit: &DatasetFit, fixed: &BTreeMap<String, f64>, header: &str) -> String {
    let mut s = String::new();
    for line in header.lines() {
        let _ = writeln!(s, "# {line}");
    }
    let r = &fit.result;
    let free: BTreeSet<&str> = fit
        .params
        .free_specs()
        .filter(|p| p.group.is_none())
        .map(|p| p.symbol.as_str())
        .collect();
    for (k, v) in flat_parameters(fit, fixed) {
        let how = if free.contains(k.as_str()) {
            "fitted"
        } else {
            "fixed"
        };
        let _ = writeln!(s, "{k} = {}  # {} ({how})", fmt_f64(v), unit(&k));
    }
    let shared: Vec<&ParamReport> = r.details.iter().filter(|d| d.group.is_none()).collect();
    let _ = writeln!(s, "\n[stderr]  # standard errors of the fitted values (absent: not meaningful, see [ci95] and the report)");
    for d in &shared {
        if let Some(e) = d.stderr {
            let _ = writeln!(s, "{} = {}", d.key, fmt_f64(e));
        }
    }
    let _ = writeln!(s, "\n[ci95]  # profile-likelihood 95 % intervals, \"open\" where the profile stays below the threshold");
    let end = |e: Option<f64>| e.map(fmt_f64).unwrap_or_else(|| "\"open\"".into());
    for d in shared.iter().filter(|d| d.profile.is_some()) {
        let _ = writeln!(s, "{} = [{}, {}]", d.key, end(d.ci95[0]), end(d.ci95[1]));
    }
    let mut per_run: BTreeMap<&str, Vec<&ParamReport>> = BTreeMap::new();
    for d in &r.details {
        if let Some(g) = &d.group {
            per_run.entry(g.as_str()).or_default().push(d);
        }
    }
    for (run, ds) in per_run {
        let _ = writeln!(s, "\n[per_run.\"{run}\"]");
        for d in ds {
            let _ = writeln!(s, "{} = {}", d.symbol, fmt_f64(d.value));
        }
    }
    s
}

/// A value in the report: six significant digits.
fn show(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else {
        format!("{v:.5e}")
    }
}

/// The readable fit report (stdout of `ehva fit`): what was fitted, the parameters, the
/// strong correlations, the cost and information criteria, the residuals per run, the noise
/// weights and the warnings.
pub fn report_text(fit: &DatasetFit, fixed: &BTreeMap<String, f64>) -> String {
    let mut s = String::new();
    heading(&mut s, fit, fixed);
    parameter_table(&mut s, fit);
    correlations(&mut s, &fit.result.correlation);
    cost_summary(&mut s, fit);
    let chans: BTreeSet<&String> = fit
        .runs
        .values()
        .flat_map(|rr| rr.channels.keys())
        .collect();
    run_residuals(&mut s, fit, &chans);
    noise_weights(&mut s, fit, &chans);
    if !fit.warnings.is_empty() {
        let _ = writeln!(s, "\nwarnings:");
        for w in &fit.warnings {
            let _ = writeln!(s, "  - {w}");
        }
    }
    s
}

/// The dataset, runs and effects; the fixed file's symbols; the multi-start's minima.
fn heading(s: &mut String, fit: &DatasetFit, fixed: &BTreeMap<String, f64>) {
    let r = &fit.result;
    let _ = writeln!(
        s,
        "fit of {} ({}; {} training run{} of {}; {} residuals), effects: {}",
        fit.dataset,
        fit.kind,
        fit.training.len(),
        if fit.training.len() == 1 { "" } else { "s" },
        fit.runs.len(),
        r.n_data,
        if fit.effects.is_empty() {
            "none".to_string()
        } else {
            fit.effects.join(",")
        }
    );
    if !fixed.is_empty() {
        let _ = writeln!(
            s,
            "fixed from file: {}",
            fixed.keys().cloned().collect::<Vec<_>>().join(", ")
        );
    }
    if let Some(ms) = &r.multistart {
        let _ = writeln!(
            s,
            "multi-start: {}; cost {:.6e} .. {:.6e}; {} within the 95 % threshold of the best",
            multistart_counts(ms),
            ms.cost_min,
            ms.cost_max,
            ms.n_equivalent
        );
        for (k, [lo, hi]) in &ms.equivalent_spread {
            if (hi - lo).abs() > 1e-6 * lo.abs().max(hi.abs()) {
                let _ = writeln!(
                    s,
                    "  spread of equivalent optima: {k} {} .. {}",
                    show(*lo),
                    show(*hi)
                );
            }
        }
    }
    if let Some(pl) = &r.plateaus {
        let _ = writeln!(
            s,
            "plateau scan of {} (the blocked-load pressure steps where the spool reaches a lap; \
             no derivative sees it): {} move{} in {} round{}, cost {:.6e} -> {:.6e}",
            pl.parameters.join(", "),
            pl.moves,
            if pl.moves == 1 { "" } else { "s" },
            pl.scans,
            if pl.scans == 1 { "" } else { "s" },
            pl.cost_before,
            pl.cost_after
        );
    }
}

/// One line per free parameter: value, standard error, profile interval, unit, and a note
/// (at a bound, not identifiable).
/// The starts of a multi-start and where they ended, for the report and the study page:
/// `17 starts screened (8 LM iterations each on a cheaper objective; 12 converged, in 1
/// distinct minima), 1 polished: 1 converged, 0 failed; 1 distinct minima` (unscreened:
/// `3 starts, 3 converged, 0 failed; 1 distinct minima`).
pub fn multistart_counts(ms: &MultiStartSummary) -> String {
    let ended = format!(
        "{} converged, {} failed; {} distinct minima",
        ms.n_converged,
        ms.n_failed,
        ms.clusters.len()
    );
    let Some(sc) = &ms.screening else {
        return format!("{} starts, {ended}", ms.n_starts);
    };
    let on = if sc.cheap_objective {
        "on a cheaper objective"
    } else {
        "on the full problem"
    };
    let minima = match sc.n_converged {
        0 => String::new(),
        _ => format!(", in {} distinct minima", sc.clusters.len()),
    };
    format!(
        "{} starts screened ({} LM iterations each {on}; {} converged{minima}), {} polished: {ended}",
        sc.n_screened,
        sc.iterations,
        sc.n_converged,
        sc.polished.len()
    )
}

fn parameter_table(s: &mut String, fit: &DatasetFit) {
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "{:<14} {:>13} {:>11} {:>27}  {:<16} note",
        "parameter", "value", "stderr", "95 % interval (profile)", "unit"
    );
    for d in &fit.result.details {
        let ci = |e: Option<f64>| e.map(show).unwrap_or_else(|| "open".into());
        let note = if let Some(b) = d.at_bound {
            format!(
                "at {} bound",
                if b == ehva_estimate::fit::Side::Lower {
                    "lower"
                } else {
                    "upper"
                }
            )
        } else if !d.identifiable {
            "NOT IDENTIFIABLE".into()
        } else {
            String::new()
        };
        let _ = writeln!(
            s,
            "{:<14} {:>13} {:>11} {:>27}  {:<16} {}",
            d.key,
            show(d.value),
            d.stderr
                .map(|e| format!("{e:.3e}"))
                .unwrap_or_else(|| "-".into()),
            if d.profile.is_some() {
                format!("[{}, {}]", ci(d.ci95[0]), ci(d.ci95[1]))
            } else {
                "(not profiled)".to_string()
            },
            unit(&d.symbol),
            note
        );
    }
}

/// The pairs with `|r| > 0.5`, strongest first.
fn correlations(s: &mut String, c: &SymMatrix) {
    let mut pairs = Vec::new();
    for a in 0..c.symbols.len() {
        for b in a + 1..c.symbols.len() {
            if let Some(v) = c.matrix[a][b] {
                if v.abs() > 0.5 {
                    pairs.push((v, &c.symbols[a], &c.symbols[b]));
                }
            }
        }
    }
    if !pairs.is_empty() {
        pairs.sort_by(|x, y| y.0.abs().total_cmp(&x.0.abs()));
        let _ = writeln!(s, "\ncorrelations |r| > 0.5:");
        for (v, a, b) in pairs {
            let _ = writeln!(s, "  {a:<12} {b:<12} {v:+.3}");
        }
    }
}

/// Cost, sample sizes, convergence and the information criteria.
fn cost_summary(s: &mut String, fit: &DatasetFit) {
    let r = &fit.result;
    let _ = writeln!(
        s,
        "\ncost {:.6e} (sum of squared weighted residuals), n = {}, n_eff = {:.0}, s^2 = {:.4}, {} ({} iterations, {} residual evaluations{})",
        r.cost,
        r.n_data,
        r.n_eff,
        r.s2,
        if r.converged { "converged" } else { "NOT CONVERGED" },
        r.iterations,
        r.evaluations,
        if fit.passes == 2 { ", second pass reweighted by the first pass's residuals" } else { "" }
    );
    let _ = writeln!(
        s,
        "log-likelihood {:.3e}, AIC {:.6e}, BIC {:.6e} (k = {}; scaled by n_eff: compare models with the same weights and n_eff)",
        fit.info.loglik, fit.info.aic, fit.info.bic, fit.info.k
    );
}

/// One line per run: RMS, weighted RMS and lag-1 autocorrelation per channel.
fn run_residuals(s: &mut String, fit: &DatasetFit, chans: &BTreeSet<&String>) {
    let _ = writeln!(s, "\nper-run residuals (model - data), RMS in SI units [weighted RMS, lag-1 autocorrelation]:");
    let mut head = format!("{:<24}", "run");
    for ch in chans {
        head.push_str(&format!(" {:>32}", ch));
    }
    let _ = writeln!(s, "{head}");
    for (id, rr) in &fit.runs {
        let mut line = format!(
            "{:<24}",
            format!("{id}{}", if rr.training { "" } else { " (held out)" })
        );
        if let Some(e) = &rr.error {
            line.push_str(&format!(" simulation failed: {e}"));
        } else {
            for ch in chans {
                match rr.channels.get(*ch) {
                    Some(c) => line.push_str(&format!(
                        " {:>32}",
                        format!("{:.3e} [{:.2}, {:+.2}]", c.rms, c.weighted_rms, c.rho1)
                    )),
                    None => line.push_str(&format!(" {:>32}", "-")),
                }
            }
        }
        let _ = writeln!(s, "{line}");
    }
}

/// The range of the noise sigmas (the weights) per channel over the runs.
fn noise_weights(s: &mut String, fit: &DatasetFit, chans: &BTreeSet<&String>) {
    let mut sig = String::new();
    for ch in chans {
        let v: Vec<f64> = fit
            .weights
            .channels
            .values()
            .filter_map(|m| m.get(*ch))
            .map(|n| n.sigma)
            .collect();
        if !v.is_empty() {
            let lo = v.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let _ = write!(sig, " {ch} {lo:.3e}..{hi:.3e};");
        }
    }
    let _ = writeln!(s, "noise sigma per channel (weights):{sig}");
}
