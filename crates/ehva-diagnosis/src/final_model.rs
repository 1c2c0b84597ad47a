//! Stages 4 to 6 of [`crate::diagnose`]: backward elimination of what forward selection
//! added, the final fit, the detectability limits of the effects not selected, and the
//! reports of baseline and final model with the gain and the parameter shifts.

use std::collections::BTreeMap;

use ehva_estimate::{FitResult, ParamSet};
use ehva_model::datafit::explain_flags;
use ehva_sim::{Effect, EffectSet};

use crate::backward;
use crate::baseline::Baseline;
use crate::context::{n_eff, Context, HeldOut, Layout};
use crate::detect;
use crate::report::{self, BackwardTest, Gain, ModelReport, ParamShift};
use crate::setup::Setup;
use crate::step::Selection;
use crate::{analysis, fit_err, set_from_fit, DiagnoseError, ProgressFn};

/// The final model and how it compares with the baseline.
pub(crate) struct FinalModel {
    /// Forward selection's effects that backward elimination kept, in order.
    pub selected: Vec<Effect>,
    /// Those it dropped.
    pub dropped: Vec<String>,
    pub backward: Vec<BackwardTest>,
    pub detectability: Vec<detect::Detectability>,
    pub baseline: ModelReport,
    pub report: ModelReport,
    pub gain: Gain,
    pub parameter_shift: Vec<ParamShift>,
}

/// Eliminates backward, fits the final model and reports it against the baseline.
pub(crate) fn finish(
    s: &Setup,
    baseline: &Baseline,
    sel: &mut Selection,
    progress: ProgressFn,
) -> Result<FinalModel, DiagnoseError> {
    let (ctx, layout) = (&s.ctx, &s.layout);
    let (backward, dropped, selected) = eliminate_backward(s, sel, progress);
    let m = &sel.model;
    progress("final fit and residual analysis");
    let final_fit = ctx
        .full_fit(layout, m.effects, &m.fitted.set)
        .map_err(fit_err("final fit"))?;
    let final_set = set_from_fit(&m.fitted.set, &final_fit);
    progress("detectability limits of the effects not selected");
    let undetected: Vec<Effect> = s
        .candidates
        .iter()
        .copied()
        .filter(|e| !m.effects.has(*e))
        .collect();
    let detectability = detectability(
        s,
        (m.effects, &final_set),
        &undetected,
        sel.steps.last().map_or(s.opts.alpha, |st| st.level),
    );
    let base_report = model_report(
        ctx,
        layout,
        EffectSet::NONE,
        &baseline.fit,
        &baseline.fitted.set,
    );
    let final_report = model_report(ctx, layout, m.effects, &final_fit, &final_set);
    let final_ho = if m.effects.is_empty() {
        baseline.heldout.clone()
    } else {
        m.heldout.clone()
    };
    let gain = gain_report(
        ctx,
        &base_report,
        &final_report,
        (
            &baseline.fitted.set,
            EffectSet::NONE,
            baseline.heldout.as_ref(),
        ),
        (&final_set, m.effects, final_ho.as_ref()),
    );
    let parameter_shift = parameter_shift(&baseline.fit, &final_fit);
    Ok(FinalModel {
        selected,
        dropped,
        backward,
        detectability,
        baseline: base_report,
        report: final_report,
        gain,
        parameter_shift,
    })
}

/// Backward elimination of the selected model in place (`backward.rs`): its tests, the
/// effects it dropped (their rows say so) and those it kept, in forward order.
fn eliminate_backward(
    s: &Setup,
    sel: &mut Selection,
    progress: ProgressFn,
) -> (Vec<BackwardTest>, Vec<String>, Vec<Effect>) {
    let mut selected: Vec<Effect> = sel.model.selected.iter().map(|(e, _)| *e).collect();
    let tests = backward::eliminate(&s.ctx, &s.layout, s.opts, progress, &mut sel.model);
    let m = &mut sel.model;
    let dropped: Vec<String> = selected
        .iter()
        .filter(|e| !m.effects.has(**e))
        .map(|e| e.name().to_string())
        .collect();
    selected.retain(|e| m.effects.has(*e));
    if !dropped.is_empty() && m.heldout.is_none() && !m.effects.is_empty() {
        m.heldout = s.ctx.held_out(m.effects, &m.fitted.set);
    }
    for d in &dropped {
        if let Some(r) = sel.selected_rows.get_mut(d) {
            r.selected = false;
            r.note = "selected, then dropped by backward elimination".into();
        }
    }
    (tests, dropped, selected)
}

/// How far each baseline parameter moved in the final fit, and whether the baseline estimate
/// was biased by the missing effects.
fn parameter_shift(base: &FitResult, fin: &FitResult) -> Vec<ParamShift> {
    base.free
        .iter()
        .map(|k| {
            let b = base.parameters[k];
            let f = fin.parameters.get(k).copied().unwrap_or(b);
            let sb = base.stderr.get(k).copied().flatten();
            let sf = fin.stderr.get(k).copied().flatten();
            let z = sb.filter(|s| *s > 0.0).map(|s| (f - b) / s);
            // a baseline estimate on its bound has no standard error: biased when it moved
            // by more than 5 %
            let at_bound = base.detail(k).is_some_and(|d| d.at_bound.is_some());
            let moved = (f - b).abs() > 0.05 * b.abs().max(f.abs());
            ParamShift {
                symbol: k.clone(),
                baseline: b,
                final_value: f,
                baseline_stderr: sb,
                final_stderr: sf,
                z,
                baseline_at_bound: at_bound,
                biased: z.is_some_and(|z| z.abs() > 2.0) || (at_bound && moved),
            }
        })
        .collect()
}

/// A fitted model's report: parameters with uncertainty, information criteria and what it
/// gets wrong per run ([`analysis`]).
fn model_report(
    ctx: &Context,
    layout: &Layout,
    effects: EffectSet,
    fit: &FitResult,
    set: &ParamSet,
) -> ModelReport {
    let theta = set.free_values();
    let runs = analysis::analyse(ctx, effects, set, &theta);
    let k = set.n_free();
    let r = ctx
        .residuals(layout, effects, set, &theta)
        .unwrap_or_default();
    let cost: f64 = r.iter().map(|x| x * x).sum();
    let ne = if r.is_empty() {
        fit.n_eff
    } else {
        n_eff(layout, &r)
    };
    ModelReport {
        effects: effects.iter().map(|e| e.name().to_string()).collect(),
        parameters: fit
            .free
            .iter()
            .map(|key| (key.clone(), fit.parameters[key]))
            .collect(),
        free: fit.free.clone(),
        stderr: fit.stderr.clone(),
        ci95: fit.ci95.clone(),
        warnings: explain_flags(fit),
        cost,
        n: layout.n,
        n_eff: ne,
        aic: ehva_estimate::aic(cost, layout.n, ne, k),
        bic: ehva_estimate::bic(cost, layout.n, ne, k),
        converged: fit.converged,
        runs,
    }
}

/// [`detect::limits`] at the final model: its residuals, cost and effective sample size.
fn detectability(
    s: &Setup,
    (effects, set): (EffectSet, &ParamSet),
    undetected: &[Effect],
    level: f64,
) -> Vec<detect::Detectability> {
    let (ctx, layout) = (&s.ctx, &s.layout);
    let Ok(r) = ctx.residuals(layout, effects, set, &set.free_values()) else {
        return Vec::new();
    };
    let footing = detect::Footing {
        cost: r.iter().map(|x| x * x).sum(),
        n_eff: n_eff(layout, &r),
        level,
        min_gain: s.opts.min_gain,
        runs: ctx.ds.runs.len(),
    };
    detect::limits(
        ctx,
        layout,
        effects,
        set,
        &r,
        &footing,
        undetected,
        &|sym| s.is_fixed(sym),
        s.rcond,
    )
}

/// The gain of the final model over the baseline: train and held-out RMS per run and
/// channel, weighted RMS, and the likelihood ratio on the final model's footing.
fn gain_report(
    ctx: &Context,
    base: &ModelReport,
    fin: &ModelReport,
    b: (&ParamSet, EffectSet, Option<&HeldOut>),
    f: (&ParamSet, EffectSet, Option<&HeldOut>),
) -> Gain {
    let ho_rms =
        |m: (&ParamSet, EffectSet, Option<&HeldOut>)| -> BTreeMap<usize, BTreeMap<String, f64>> {
            let mut out = BTreeMap::new();
            if let Some(h) = m.2 {
                for hr in &h.runs {
                    if let Some(r) = analysis::run_rms(ctx, m.1, m.0, &hr.theta, hr.run) {
                        out.insert(hr.run, r);
                    }
                }
            }
            out
        };
    let hb = ho_rms(b);
    let hf = ho_rms(f);
    let mut runs = BTreeMap::new();
    for (ri, run) in ctx.ds.runs.iter().enumerate() {
        let (Some(rb), Some(rf)) = (base.runs.get(&run.id), fin.runs.get(&run.id)) else {
            continue;
        };
        let mut chans = BTreeMap::new();
        for (ch, v) in &rb.rms {
            chans.insert(
                ch.clone(),
                report::ChannelGain {
                    train_rms_baseline: *v,
                    train_rms_final: rf.rms.get(ch).copied().unwrap_or(f64::NAN),
                    heldout_rms_baseline: hb.get(&ri).and_then(|m| m.get(ch)).copied(),
                    heldout_rms_final: hf.get(&ri).and_then(|m| m.get(ch)).copied(),
                },
            );
        }
        runs.insert(run.id.clone(), chans);
    }
    let dk = fin.free.len() as f64 - base.free.len() as f64;
    let lr = if fin.cost > 0.0 {
        (fin.n_eff * (base.cost / fin.cost).ln()).max(0.0)
    } else {
        0.0
    };
    let tw = |m: &ModelReport| (m.cost / m.n.max(1) as f64).sqrt();
    let hw = |h: Option<&HeldOut>| h.map(|h| (h.ssr / h.n.max(1) as f64).sqrt());
    let (tb, tf) = (tw(base), tw(fin));
    let (hwb, hwf) = (hw(b.2), hw(f.2));
    Gain {
        runs,
        train_weighted_rms_baseline: tb,
        train_weighted_rms_final: tf,
        heldout_weighted_rms_baseline: hwb,
        heldout_weighted_rms_final: hwf,
        train_improvement: if tb > 0.0 { 1.0 - tf / tb } else { 0.0 },
        heldout_improvement: match (hwb, hwf) {
            (Some(a), Some(b)) if a > 0.0 => Some(1.0 - b / a),
            _ => None,
        },
        lr,
        delta_aic: -lr + 2.0 * dk,
        delta_bic: -lr + dk * fin.n_eff.max(1.0).ln(),
    }
}
