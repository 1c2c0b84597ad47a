//! The last stage of [`crate::diagnose`]: the verdict sentence, the detection bound of a null
//! verdict, and the [`Diagnosis`] that carries every stage's result.

use std::collections::BTreeMap;
use std::time::Instant;

use crate::baseline::Baseline;
use crate::detect;
use crate::final_model::FinalModel;
use crate::report::{self, Candidate, Diagnosis, RunDecimation};
use crate::setup::Setup;
use crate::step::Selection;

/// Assembles the diagnosis; `t0` is when it started.
pub(crate) fn diagnosis(
    s: Setup,
    baseline: &Baseline,
    sel: Selection,
    fin: FinalModel,
    t0: Instant,
) -> Diagnosis {
    let (ds, opts) = (s.ds, s.opts);
    let mut candidates = sel.last_rows;
    for (k, v) in sel.selected_rows {
        candidates.insert(k, v);
    }
    let names: Vec<String> = fin.selected.iter().map(|e| e.name().to_string()).collect();
    let ambiguous: Vec<Vec<String>> = sel.ambiguities.iter().map(|a| a.effects.clone()).collect();
    let base_wrms = (baseline.fitted.cost / s.layout.n.max(1) as f64).sqrt();
    let verdict = if names.is_empty() && ambiguous.is_empty() {
        null_verdict(base_wrms, &candidates)
    } else {
        finding(&names, &fin.dropped, &ambiguous)
    };
    let detection_bound = if names.is_empty() && ambiguous.is_empty() {
        detect::bound_clause(&fin.detectability)
    } else {
        None
    };
    let mut decimation = BTreeMap::new();
    for (r, k) in ds.runs.iter().zip(&s.ctx.decimation) {
        decimation.insert(r.id.clone(), *k);
    }
    let decimation_by_information = by_information(&s);
    Diagnosis {
        dataset: ds.meta.name.clone(),
        kind: ds.device.kind.to_string(),
        verdict,
        selected: names,
        ambiguous,
        ambiguities: sel.ambiguities,
        candidates,
        not_screened: s.not_screened,
        steps: sel.steps,
        backward: fin.backward,
        dropped: fin.dropped,
        detection_bound,
        detectability: fin.detectability,
        baseline: fin.baseline,
        final_model: fin.report,
        gain: fin.gain,
        parameter_shift: fin.parameter_shift,
        known_effects: s.known.iter().map(|e| e.name().to_string()).collect(),
        fixed: s.fixed.clone(),
        settings: report::Settings {
            alpha: opts.alpha,
            ambiguity_delta_aic: opts.ambiguity_delta_aic,
            ambiguity_correlation: opts.ambiguity_correlation,
            heldout_tolerance: opts.heldout_tolerance,
            min_gain: opts.min_gain,
            max_refits: opts.max_refits,
            max_steps: opts.max_steps,
            decimation,
            decimation_by_information,
            integrator_rtol: s.ctx.base.sim.rtol,
            baseline_starts: opts.baseline_starts,
        },
        warnings: s.warnings,
        elapsed_s: t0.elapsed().as_secs_f64(),
    }
}

/// The runs decimated by information, with the loss stated.
fn by_information(s: &Setup) -> BTreeMap<String, RunDecimation> {
    let mut out = BTreeMap::new();
    for (r, sel) in s.ds.runs.iter().zip(&s.ctx.selections) {
        let Some(sel) = sel else { continue };
        out.insert(
            r.id.clone(),
            RunDecimation {
                rows: sel.rows,
                kept: sel.kept.len(),
                max_gap: sel.max_gap,
                rank: sel.rank,
                share: sel.share,
                pool_stride: sel.pool_stride,
                information_min: sel.info_min,
                information_max: sel.info_max,
                loss: sel.loss(),
                target_loss: s.target.loss,
                fitted_share: sel.fitted_share,
            },
        );
    }
    out
}

/// Nothing selected and nothing ambiguous: how close the baseline is to the noise, and what
/// came close (significant in the training runs but not validated on held-out runs: the
/// evidence a richer experiment would settle).
fn null_verdict(base_wrms: f64, candidates: &BTreeMap<String, Candidate>) -> String {
    let v = if base_wrms > 2.0 {
        format!("no discrepancy found: no catalogue effect improves the baseline significantly (it still misses by {base_wrms:.1} x the noise, which none of the screened effects explains)")
    } else {
        "no discrepancy found: the baseline explains the data to the noise".to_string()
    };
    let near: Vec<String> = candidates
        .values()
        .filter(|r| r.significant && !r.selected)
        .map(|r| format!("{} ({})", r.effect, r.note))
        .collect();
    if near.is_empty() {
        v
    } else {
        format!("{v}; short of the rules: {}", near.join("; "))
    }
}

/// What was found, dropped and left ambiguous, in that order.
fn finding(names: &[String], dropped: &[String], ambiguous: &[Vec<String>]) -> String {
    let mut v = if names.is_empty() {
        String::new()
    } else {
        format!("found {}", names.join(", then "))
    };
    if !dropped.is_empty() {
        if !v.is_empty() {
            v.push_str("; ");
        }
        v.push_str(&format!(
            "dropped {} (no longer earns its place given the others: backward elimination)",
            dropped.join(", ")
        ));
    }
    for a in ambiguous {
        if !v.is_empty() {
            v.push_str("; ");
        }
        v.push_str(&format!("ambiguous between {}", a.join(" and ")));
    }
    v
}
