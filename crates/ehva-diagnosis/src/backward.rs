//! Backward elimination after forward selection.
//!
//! Forward selection adds an effect when it earns its place *given the effects before it*;
//! a later effect can make an earlier one redundant (or an earlier one a later one, which
//! passed only by mopping up what the first left at the noise level). So, once forward
//! selection ends with two or more effects, each selected effect `e` is tested against the
//! model that holds all the others, with the forward rules unchanged:
//!
//! * the reduced model (the others, `e` and its parameters removed) is refitted from the final
//!   estimates;
//! * `LR = n_eff ln(S_reduced / S_full)`, `n_eff` of the full model's residuals; the
//!   chi-bar-square p-value with the `k` parameters `e` adds; `dAIC = -LR + 2k`,
//!   `dBIC = -LR + k ln n_eff`; significant when `p` is below the level `e` was admitted at and
//!   both deltas are negative;
//! * validated when the held-out deviance gain `n_eff,H ln(H_reduced / H_full) > 2k` and the
//!   held-out gain `1 - sqrt(H_full / H_reduced)` is at least `min_gain` (no held-out check
//!   with a single run), computed only for effects significant in training.
//!
//! An effect that fails is dropped; with several failing, the one with the largest `dAIC`
//! (the least support) goes first and the remaining ones are tested again against the new
//! model (after a drop a single remaining effect is tested against the baseline: it may have
//! been admitted only given the dropped one). The rounds end when every remaining effect
//! earns its place.

use ehva_estimate::ParamSet;
use ehva_sim::{Effect, EffectSet};

use crate::context::{n_eff, Context, Fitted, HeldOut, Layout, INITIAL_PRESSURE};
use crate::decide::Evidence;
use crate::report::BackwardTest;
use crate::{DiagnoseOptions, ProgressFn};

/// The selected model: forward selection builds it (`step.rs`), [`eliminate`] prunes it in
/// place.
pub(crate) struct SelectedModel {
    /// Selected effects in order, with the per-test level each was admitted at.
    pub selected: Vec<(Effect, f64)>,
    pub effects: EffectSet,
    pub fitted: Fitted,
    pub heldout: Option<HeldOut>,
}

/// The parameter set without `e`'s own parameters (and its nuisances): those of no other
/// effect of `keep`.
fn reduced_set(set: &ParamSet, e: Effect, keep: EffectSet) -> Option<ParamSet> {
    let others_use = |sym: &str| {
        keep.iter()
            .any(|o| o.params().iter().any(|p| p.symbol == sym))
    };
    let own = |sym: &str| e.params().iter().any(|p| p.symbol == sym) && !others_use(sym);
    // the initial chamber pressures are fitted only with air_entrainment (refit.rs with_nuisance)
    let nuisance = |sym: &str| e == Effect::AirEntrainment && sym == INITIAL_PRESSURE;
    let specs: Vec<_> = set
        .specs()
        .iter()
        .filter(|s| !own(&s.symbol) && !nuisance(&s.symbol))
        .cloned()
        .collect();
    ParamSet::new(specs).ok()
}

/// One backward test of `e` against the model without it: the reduced fit with its row.
fn test_one(
    ctx: &Context,
    layout: &Layout,
    m: &SelectedModel,
    e: Effect,
    level: f64,
    round: usize,
) -> (BackwardTest, Option<Fitted>) {
    let keep = {
        let mut k = m.effects;
        k.remove(e);
        k
    };
    let against: Vec<String> = m
        .selected
        .iter()
        .filter(|(o, _)| *o != e)
        .map(|(o, _)| o.name().to_string())
        .collect();
    let mut row = BackwardTest {
        round,
        effect: e.name().to_string(),
        against,
        k: 0,
        lr: None,
        lrt_p: None,
        level,
        delta_aic: None,
        delta_bic: None,
        heldout_gain: None,
        heldout_lr: None,
        significant: false,
        kept: true,
        note: String::new(),
    };
    let fit = reduced_set(&m.fitted.set, e, keep)
        .ok_or_else(|| "the reduced parameter set is invalid".to_string())
        .and_then(|set| ctx.local_fit(layout, keep, &set).map_err(|x| x.to_string()));
    let reduced = match fit {
        Ok(f) => f,
        Err(x) => {
            row.note = format!("kept: the model without it could not be fitted ({x})");
            return (row, None);
        }
    };
    let full = &m.fitted;
    let k = full
        .set
        .n_free()
        .saturating_sub(reduced.set.n_free())
        .max(1);
    let ne = n_eff(layout, &full.r);
    let lr = if full.cost > 0.0 {
        (ne * (reduced.cost / full.cost).ln()).max(0.0)
    } else {
        f64::INFINITY
    };
    let ev = Evidence::new(e, lr, k, ne);
    row.k = k;
    row.lr = Some(lr);
    row.lrt_p = Some(ev.p);
    row.delta_aic = Some(ev.delta_aic);
    row.delta_bic = Some(ev.delta_bic);
    row.significant = ev.passes(level);
    (row, Some(reduced))
}

/// The held-out check of a backward test: fills the row's gain and held-out LR and says
/// whether the effect still validates; with a single run there is nothing to check.
fn validate(
    ctx: &Context,
    opts: &DiagnoseOptions,
    m: &mut SelectedModel,
    e: Effect,
    row: &mut BackwardTest,
    reduced: &Fitted,
) -> (bool, Option<HeldOut>) {
    if ctx.ds.runs.len() < 2 {
        return (true, None);
    }
    if m.heldout.is_none() {
        m.heldout = ctx.held_out(m.effects, &m.fitted.set);
    }
    let mut keep = m.effects;
    keep.remove(e);
    let ho = ctx.held_out(keep, &reduced.set);
    if let (Some(h), Some(f)) = (&ho, &m.heldout) {
        if h.ssr > 0.0 && f.ssr > 0.0 {
            row.heldout_gain = Some(1.0 - (f.ssr / h.ssr).sqrt());
            row.heldout_lr = Some(f.n_eff * (h.ssr / f.ssr).ln());
        }
    }
    let valid = row.heldout_lr.is_some_and(|l| l > 2.0 * row.k as f64)
        && row.heldout_gain.is_some_and(|g| g >= opts.min_gain);
    (valid, ho)
}

fn drop_note(row: &BackwardTest, opts: &DiagnoseOptions, nr: usize) -> String {
    let given = if row.against.is_empty() {
        "the baseline".to_string()
    } else {
        row.against.join(" + ")
    };
    if !row.significant {
        return format!(
            "dropped: against {given} it no longer passes the LRT, AIC and BIC (p {}, level {:.1e}, dAIC {:.1})",
            crate::report::format_p(row.lrt_p.unwrap_or(1.0)),
            row.level,
            row.delta_aic.unwrap_or(f64::NAN)
        );
    }
    if nr >= 2 {
        return format!(
            "dropped: against {given} its held-out gain is {} (minimum {:.0} %, held-out LR {:.1} against 2k = {})",
            row.heldout_gain
                .map(|g| format!("{:+.2} %", 100.0 * g))
                .unwrap_or_else(|| "not available".into()),
            100.0 * opts.min_gain,
            row.heldout_lr.unwrap_or(f64::NAN),
            2 * row.k
        );
    }
    format!("dropped against {given}")
}

/// One effect's test in a round.
struct Tested {
    effect: Effect,
    row: BackwardTest,
    reduced: Option<Fitted>,
    heldout: Option<HeldOut>,
}

/// Backward elimination of `m` (see the module doc); returns every test, in order. Dropped
/// effects leave `m.selected`; `m.fitted` and `m.heldout` become the reduced model's.
pub(crate) fn eliminate(
    ctx: &Context,
    layout: &Layout,
    opts: &DiagnoseOptions,
    progress: ProgressFn,
    m: &mut SelectedModel,
) -> Vec<BackwardTest> {
    let mut tests = Vec::new();
    if m.selected.len() < 2 {
        return tests;
    }
    let nr = ctx.ds.runs.len();
    let mut round = 0;
    while !m.selected.is_empty() {
        round += 1;
        progress(&format!(
            "backward elimination, round {round}: {} effects",
            m.selected.len()
        ));
        let mut rows: Vec<Tested> = m
            .selected
            .clone()
            .into_iter()
            .map(|(e, level)| {
                let (row, reduced) = test_one(ctx, layout, m, e, level, round);
                Tested {
                    effect: e,
                    row,
                    reduced,
                    heldout: None,
                }
            })
            .collect();
        for t in rows.iter_mut() {
            let Some(reduced) = &t.reduced else { continue };
            if !t.row.significant {
                t.row.kept = false;
                continue;
            }
            progress(&format!("backward: held-out check of {}", t.effect));
            let (valid, h) = validate(ctx, opts, m, t.effect, &mut t.row, reduced);
            t.row.kept = valid;
            t.heldout = h;
        }
        // the weakest failing effect goes; the others are tested again without it
        let worst = rows
            .iter()
            .enumerate()
            .filter(|(_, t)| !t.row.kept && t.reduced.is_some())
            .max_by(|a, b| {
                let da = a.1.row.delta_aic.unwrap_or(f64::INFINITY);
                let db = b.1.row.delta_aic.unwrap_or(f64::INFINITY);
                da.total_cmp(&db)
            })
            .map(|(i, _)| i);
        for (i, t) in rows.iter_mut().enumerate() {
            if !t.row.note.is_empty() {
                continue;
            }
            t.row.note = if t.row.kept {
                "kept: still earns its place".into()
            } else if Some(i) == worst {
                drop_note(&t.row, opts, nr)
            } else {
                t.row.kept = true;
                "fails too; tested again once the weakest is dropped".into()
            };
        }
        let Some(wi) = worst else {
            tests.extend(rows.into_iter().map(|t| t.row));
            break;
        };
        let t = rows.remove(wi);
        tests.extend(rows.into_iter().map(|t| t.row));
        tests.push(t.row);
        let reduced = t.reduced.expect("the dropped effect has a reduced fit");
        m.selected.retain(|(e, _)| *e != t.effect);
        m.effects.remove(t.effect);
        // polished as forward selection polishes a new model
        m.fitted = ctx.polish(layout, m.effects, reduced);
        m.heldout = t.heldout;
    }
    tests
}

#[cfg(test)]
mod tests {
    use super::*;
    use ehva_estimate::ParamSpec;

    #[test]
    fn the_reduced_set_drops_only_the_effects_own_parameters_and_nuisances() {
        let set = ParamSet::new(vec![
            ParamSpec::bounded("K_QS", 7e-4, 1e-5, 1e-2),
            ParamSpec::bounded("c_r", 3e-6, 1e-7, 2e-5).log(),
            ParamSpec::bounded("h", 4e-4, 0.0, 5e-3),
        ])
        .unwrap();
        let keep = EffectSet::NONE.with(Effect::Hysteresis);
        let r = reduced_set(&set, Effect::ClearanceLeakage, keep).unwrap();
        assert_eq!(r.free_keys(), vec!["K_QS", "h"]);
        let air = ParamSet::new(vec![
            ParamSpec::bounded("E", 1.4e9, 1e8, 3e9),
            ParamSpec::bounded(INITIAL_PRESSURE, 1e5, 0.0, 2e5).in_group("r1"),
        ])
        .unwrap();
        let r = reduced_set(&air, Effect::AirEntrainment, EffectSet::NONE).unwrap();
        assert_eq!(r.free_keys(), vec!["E"]);
    }
}
