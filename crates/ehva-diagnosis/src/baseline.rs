//! Stage 1 of [`crate::diagnose`]: the baseline fit.
//!
//! The default free set of the device kind minus everything fixed, bounded LM (optionally
//! multi-start) on the weighted residuals, then its leave-one-run-out predictions. What the
//! baseline gets wrong is analysed with the final model (`final_model.rs`), on the same
//! footing.

use std::collections::{BTreeMap, BTreeSet};

use ehva_estimate::{FitError, FitResult, MultiStartOptions, ParamSet};
use ehva_model::datafit::{free_symbols, param_set};
use ehva_sim::EffectSet;

use crate::context::{Fitted, HeldOut};
use crate::setup::Setup;
use crate::{fit_err, set_from_fit, with_fit_options, DiagnoseError, ProgressFn};

/// The fitted baseline.
pub(crate) struct Baseline {
    /// Its start values (also the fresh start of every refit).
    pub start: ParamSet,
    /// The full fit: standard errors, intervals, flags.
    pub fit: FitResult,
    pub fitted: Fitted,
    /// Leave-one-run-out predictions (`None` with a single run).
    pub heldout: Option<HeldOut>,
}

/// Fits the baseline and predicts every run from the others.
pub(crate) fn fit(s: &Setup, progress: ProgressFn) -> Result<Baseline, DiagnoseError> {
    let fixed_keys: BTreeSet<String> = s.fixed.keys().cloned().collect();
    let free0 = free_symbols(s.ds, None, EffectSet::NONE, &fixed_keys)?;
    let set0 = param_set(&s.model, s.ds, &free0, &[], &s.all, &BTreeMap::new())?;
    progress(&format!(
        "baseline fit: {} free ({}) on {} runs, {} residuals",
        set0.n_free(),
        free0.join(", "),
        s.n_runs(),
        s.layout.n
    ));
    let mut bopts = s.fit_opts.clone();
    if s.opts.baseline_starts > 0 {
        bopts.multistart = Some(MultiStartOptions {
            n_starts: s.opts.baseline_starts,
            seed: s.opts.seed,
            ..MultiStartOptions::default()
        });
    }
    let fit = with_fit_options(&s.ctx, bopts)
        .full_fit(&s.layout, EffectSet::NONE, &set0)
        .map_err(fit_err("baseline fit"))?;
    let base_set = set_from_fit(&set0, &fit);
    let base_r = s
        .ctx
        .residuals(
            &s.layout,
            EffectSet::NONE,
            &base_set,
            &base_set.free_values(),
        )
        .map_err(|e| DiagnoseError::Fit {
            what: "baseline".into(),
            source: FitError::JacobianAtOptimum(e),
        })?;
    let fitted = Fitted {
        cost: base_r.iter().map(|x| x * x).sum(),
        set: base_set.clone(),
        r: base_r,
        converged: fit.converged,
        evaluations: fit.evaluations,
    };
    progress("baseline held-out (leave one run out)");
    let heldout = s.ctx.held_out(EffectSet::NONE, &fitted.set);
    Ok(Baseline {
        start: set0,
        fit,
        fitted,
        heldout,
    })
}
