//! One candidate's refit within a forward step: the model extended by the effect, fitted
//! from the best screening probes, from the baseline's start values when those leave
//! evidence above the noise, and (static stands) from a Latin-hypercube multi-start; then
//! scored by the decision rules (`decide.rs`).

use ehva_estimate::{MultiStartOptions, ParamSet};
use ehva_sim::{Effect, EffectSet};

use crate::context::{n_eff, Context, Fitted, HeldOut};
use crate::report::Candidate;
use crate::screen::{extend_set, null_on_bound, Screening};
use crate::stats::chibar_p;
use crate::step::{Selector, StepModel};
use crate::{set_from_fit, with_fit_options};

/// Static refits add the Latin-hypercube multi-start only up to this many residuals (a virtual
/// 4-way set has 1000; the real servovalve's 20 000 would take minutes per refit).
const LHS_MAX_RESIDUALS: usize = 5000;

/// A refit also starts from the baseline's start values unless the refits from the current
/// estimate already bring the weighted RMS down to this (the noise level, within 5 %).
const FRESH_START_ABOVE: f64 = 1.05;

/// A significant refit: the candidate of the step's decision.
pub(crate) struct Refit {
    pub effect: Effect,
    /// Parameters the effect adds (with nuisances).
    pub k: usize,
    pub fitted: Fitted,
    /// The current model refitted from this refit's estimate with the effect switched off,
    /// when that fits better than the current model: the null of this refit's LRT and
    /// held-out check ([`Selector::null_projection`]).
    pub reference: Option<Fitted>,
    pub heldout_lr: Option<f64>,
    pub delta_aic: f64,
    pub heldout: Option<HeldOut>,
    pub gain: Option<f64>,
}

/// A refit's start: the effect's values and the current model's free values.
type Start = (Vec<f64>, Vec<f64>);

impl Selector<'_, '_> {
    /// Refits the model extended by `e` from its best screening probes (and, when those stay
    /// above the noise with evidence, from the baseline's start values; static stands add a
    /// Latin-hypercube multi-start) and scores it: LRT, dAIC, dBIC, significance.
    pub fn refit(
        &self,
        m: &StepModel,
        e: Effect,
        syms: &[&'static str],
        sc: &Screening,
    ) -> (Candidate, Option<Refit>) {
        let mut row = Candidate::unrefitted(e, m.step, m.against, syms, sc);
        (self.progress)(&format!("step {}: refit {e}", m.step));
        let eff = m.effects.with(e);
        let (best, err) = self.fit_from_starts(m, e, syms, sc, eff);
        match self.lhs_restart(eff, best) {
            None => {
                row.note = format!(
                    "refit failed: {}",
                    err.unwrap_or_else(|| "no valid start".into())
                );
                (row, None)
            }
            Some(f) => {
                let rf = self.score(m, e, f, &mut row);
                (row, rf)
            }
        }
    }

    /// Local fits of the extended model from the best probes with distinct primary values
    /// (`refit_starts` of them), then from the fresh start when they leave evidence above the
    /// noise: the best fit, and the last error.
    fn fit_from_starts(
        &self,
        m: &StepModel,
        e: Effect,
        syms: &[&'static str],
        sc: &Screening,
        eff: EffectSet,
    ) -> (Option<Fitted>, Option<String>) {
        let mut starts: Vec<&Start> = Vec::new();
        for v in &sc.ranked {
            if starts.len() >= self.opts.refit_starts.max(1) {
                break;
            }
            if !starts.iter().any(|s| s.0[0] == v.0[0]) {
                starts.push(v);
            }
        }
        let fresh = self.fresh_start(m, sc);
        let mut best: Option<Fitted> = None;
        let mut err = None;
        let n_from_current = starts.len();
        for (si, (ev, th)) in starts.into_iter().chain(fresh.as_ref()).enumerate() {
            if si == n_from_current && !self.needs_fresh_start(m, e, best.as_ref()) {
                break;
            }
            let base_set = m.current.set.with_free_values(th);
            let Some(set) = extend_set(&base_set, syms, ev) else {
                continue;
            };
            let set = with_nuisance(self.ctx, e, set);
            match self.ctx.local_fit(self.layout, eff, &set) {
                Ok(f) => {
                    if best.as_ref().is_none_or(|b| f.cost < b.cost) {
                        best = Some(f);
                    }
                }
                Err(x) => err = Some(x.to_string()),
            }
        }
        (best, err)
    }

    /// The fresh start: the best probe with the current model's parameters at their start
    /// values (a baseline that compensated the missing effect may sit in another basin than
    /// the extended model's optimum).
    fn fresh_start(&self, m: &StepModel, sc: &Screening) -> Option<Start> {
        sc.ranked.first().map(|(ev, _)| {
            let th: Vec<f64> = m
                .current
                .set
                .free_specs()
                .map(|sp| self.set0.get(&sp.key()).map_or(sp.value, |s0| s0.value))
                .collect();
            (ev.clone(), th)
        })
    }

    /// The fresh start runs only when the refits from the current estimate leave the fit above
    /// the noise (it cannot do better than that) with evidence for the effect.
    fn needs_fresh_start(&self, m: &StepModel, e: Effect, best: Option<&Fitted>) -> bool {
        let Some(b) = best else { return false };
        let at_noise = b.cost <= FRESH_START_ABOVE.powi(2) * self.layout.n as f64;
        let lr = n_eff(self.layout, &b.r) * (m.current.cost / b.cost).ln();
        let kk = b.set.n_free() - m.current.set.n_free();
        let evidence = chibar_p(lr.max(0.0), kk, null_on_bound(e)) < m.level;
        !at_noise && evidence
    }

    /// Static stands are cheap: a Latin-hypercube multi-start over the whole box from the best
    /// refit guards against the local minima of lap and pressure-gain fits. Returns the better
    /// of the two.
    fn lhs_restart(&self, eff: EffectSet, best: Option<Fitted>) -> Option<Fitted> {
        if self.opts.refit_lhs_starts == 0 || self.is_lift || self.layout.n > LHS_MAX_RESIDUALS {
            return best;
        }
        let b = best?;
        let mut fo = self.ctx.fit.clone();
        fo.profile.enabled = false;
        fo.lm = self.ctx.lm_quick.clone();
        // screened: only the best third of the starts runs to convergence (at least the
        // best refit's basin and that of the best Latin-hypercube start)
        fo.multistart = Some(MultiStartOptions {
            n_starts: self.opts.refit_lhs_starts,
            seed: self.opts.seed,
            polish: Some((self.opts.refit_lhs_starts + 1).div_ceil(3).max(2)),
            ..MultiStartOptions::default()
        });
        let c = with_fit_options(self.ctx, fo);
        if let Ok(fr) = c.full_fit(self.layout, eff, &b.set) {
            let set = set_from_fit(&b.set, &fr);
            if let Ok(f) = self.ctx.local_fit(self.layout, eff, &set) {
                if f.cost < b.cost {
                    return Some(f);
                }
            }
        }
        Some(b)
    }
}

/// The extended parameter set with the nuisance parameters the effect needs: the initial
/// chamber pressures for `air_entrainment` (see [`crate::context`]); they count among the
/// effect's parameters in the test.
fn with_nuisance(ctx: &Context, e: Effect, set: ParamSet) -> ParamSet {
    if e != Effect::AirEntrainment {
        return set;
    }
    let mut specs = set.specs().to_vec();
    for sp in ctx.initial_pressure_specs() {
        if !specs.iter().any(|s| s.key() == sp.key()) {
            specs.push(sp);
        }
    }
    ParamSet::new(specs).unwrap_or(set)
}
