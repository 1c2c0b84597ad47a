//! The evidence rules of one forward step (the crate docs' "Decision rules"): a refit's
//! likelihood ratio against the current model or its null basin, p-value, dAIC, dBIC and
//! significance; the lazy held-out validation; the winner and its ties; and why the others
//! were not selected.

use std::collections::BTreeMap;

use ehva_estimate::ParamSet;
use ehva_sim::Effect;

use crate::context::{n_eff, Fitted, HeldOut};
use crate::refit::Refit;
use crate::report::{Ambiguity, Candidate};
use crate::screen::null_on_bound;
use crate::separate;
use crate::stats::{chibar_p, cosine};
use crate::step::{Selector, StepModel};

/// The training evidence for an effect that adds `k` parameters with likelihood ratio `LR`
/// on `n_eff` effective samples (forward and backward alike).
pub(crate) struct Evidence {
    /// `0.5 P(chi2_{k-1} > LR) + 0.5 P(chi2_k > LR)` (`P(chi2_k > LR)` when the null is
    /// interior).
    pub p: f64,
    /// `-LR + 2k`.
    pub delta_aic: f64,
    /// `-LR + k ln(n_eff)`.
    pub delta_bic: f64,
}

impl Evidence {
    pub fn new(e: Effect, lr: f64, k: usize, n_eff: f64) -> Self {
        Evidence {
            p: chibar_p(lr, k, null_on_bound(e)),
            delta_aic: -lr + 2.0 * k as f64,
            delta_bic: -lr + k as f64 * n_eff.ln(),
        }
    }

    /// Significant: `p` below the level, and both information criteria favour the effect.
    pub fn passes(&self, level: f64) -> bool {
        self.p < level && self.delta_aic < 0.0 && self.delta_bic < 0.0
    }
}

/// A refit's null projection ([`Selector::null_projection`]) replaces the current model as the
/// reference of its tests when it lowers the current model's deviance by more than this (half
/// a unit, a small fraction of any critical value at the step's level): below it the two are
/// the same optimum to the solver's tolerance.
const NULL_BASIN_DEVIANCE: f64 = 0.5;

impl Selector<'_, '_> {
    /// Scores the refit `f` of the model extended by `e`: LR against the current model (or,
    /// for a refit that would pass the level, against its null projection when that finds a
    /// better basin), p-value, dAIC, dBIC and significance, into the candidate `row`. Returns
    /// the refit when it is significant.
    pub fn score(&self, m: &StepModel, e: Effect, f: Fitted, row: &mut Candidate) -> Option<Refit> {
        let k = f.set.n_free() - m.current.set.n_free();
        let ne = n_eff(self.layout, &f.r);
        let lr_of = |s_m: f64| (ne * (s_m / f.cost).ln()).max(0.0);
        let mut lr = lr_of(m.current.cost);
        let mut reference = None;
        if chibar_p(lr, k, null_on_bound(e)) < m.level {
            reference = self.null_projection(m, &f);
            if let Some(g) = &reference {
                lr = lr_of(g.cost);
            }
        }
        let ev = Evidence::new(e, lr, k, ne);
        let (p, daic, dbic) = (ev.p, ev.delta_aic, ev.delta_bic);
        row.refitted = true;
        row.lr = Some(lr);
        row.lrt_p = Some(p);
        row.delta_aic = Some(daic);
        row.delta_bic = Some(dbic);
        row.n_eff = Some(ne);
        row.parameters = f.set.free_specs().map(|s| (s.key(), s.value)).collect();
        let at_null = primary_at_null(e, &f.set);
        row.significant = ev.passes(m.level) && !at_null;
        row.note = if at_null {
            "the refit ends with the effect at its null bound: no evidence (the cost fell by re-optimising the other parameters)".into()
        } else if row.significant {
            "significant".into()
        } else if p >= m.level {
            format!("LRT p {p:.1e} above the level {:.1e}", m.level)
        } else {
            "penalised by BIC".into()
        };
        if let Some(g) = &reference {
            row.note += &format!(
                " (against the current model refitted from this estimate with the effect off: weighted RMS {:.3} -> {:.3})",
                (m.current.cost / self.layout.n.max(1) as f64).sqrt(),
                (g.cost / self.layout.n.max(1) as f64).sqrt()
            );
        }
        row.significant.then_some(Refit {
            effect: e,
            k,
            fitted: f,
            reference,
            heldout_lr: None,
            delta_aic: daic,
            heldout: None,
            gain: None,
        })
    }

    /// The current model refitted (one local fit) from the extended refit `f`'s estimate with
    /// the effect switched off, when that lowers the current cost. A likelihood ratio compares
    /// maxima: a refit's fresh and Latin-hypercube starts search further than the current
    /// model's own fit did, and a basin they find for the current model's parameters (the
    /// laps of a 4-way pressure gain) must not be credited to the effect, which can sit at its
    /// null while the cost falls (experiments/DIAGNOSIS.md 6.3).
    fn null_projection(&self, m: &StepModel, f: &Fitted) -> Option<Fitted> {
        let th: Vec<f64> = m
            .current
            .set
            .free_specs()
            .map(|sp| f.set.get(&sp.key()).map_or(sp.value, |s| s.value))
            .collect();
        let set = m.current.set.with_free_values(&th);
        let g = self.ctx.local_fit(self.layout, m.effects, &set).ok()?;
        // another basin, not the same optimum to the solver's tolerance: the null deviance
        // must fall by more than `NULL_BASIN_DEVIANCE`
        let dev = n_eff(self.layout, &m.current.r) * (m.current.cost / g.cost).ln();
        (dev > NULL_BASIN_DEVIANCE).then_some(g)
    }

    /// Leave-one-run-out check of a refit against the current model (computed once per step),
    /// or against its own null reference ([`Selector::null_projection`]) when it has one.
    fn validate(&self, m: &StepModel, rf: &mut Refit, current_ho: &mut Option<HeldOut>) {
        if self.ctx.ds.runs.len() < 2 {
            return;
        }
        let own_ho;
        let reference_ho = match &rf.reference {
            Some(g) => {
                own_ho = self.ctx.held_out(m.effects, &g.set);
                &own_ho
            }
            None => {
                if current_ho.is_none() {
                    *current_ho = self.ctx.held_out(m.effects, &m.current.set);
                }
                &*current_ho
            }
        };
        (self.progress)(&format!("step {}: held-out check of {}", m.step, rf.effect));
        rf.heldout = self.ctx.held_out(m.effects.with(rf.effect), &rf.fitted.set);
        rf.gain = match (&rf.heldout, reference_ho) {
            (Some(h), Some(c)) if c.ssr > 0.0 => Some(1.0 - (h.ssr / c.ssr).sqrt()),
            _ => None,
        };
        rf.heldout_lr = match (&rf.heldout, reference_ho) {
            (Some(h), Some(c)) if h.ssr > 0.0 => Some(h.n_eff * (c.ssr / h.ssr).ln()),
            _ => None,
        };
    }

    /// Validated: the held-out deviance improves by more than the AIC penalty 2k, and the
    /// held-out weighted RMS by at least `min_gain` (always, with a single run).
    fn valid(&self, rf: &Refit) -> bool {
        self.ctx.ds.runs.len() < 2
            || (rf.heldout_lr.is_some_and(|l| l > 2.0 * rf.k as f64)
                && rf.gain.is_some_and(|g| g >= self.opts.min_gain))
    }

    /// The winner among significant refits sorted by dAIC, validated lazily: in dAIC order
    /// until one validates, then only those whose residual change is collinear with the
    /// winner's (the only ones that can be ambiguous with it); ties are those as good by dAIC
    /// or held-out RMS.
    pub fn pick(
        &self,
        m: &StepModel,
        refits: &mut [Refit],
        current_ho: &mut Option<HeldOut>,
    ) -> Pick {
        let mut pick = Pick {
            best: None,
            ties: Vec::new(),
            corr_with_best: BTreeMap::new(),
        };
        for (i, rf) in refits.iter_mut().enumerate() {
            self.validate(m, rf, current_ho);
            if self.valid(rf) {
                pick.best = Some(i);
                break;
            }
        }
        let Some(bi) = pick.best else { return pick };
        let delta_r = |rf: &Refit| -> Vec<f64> {
            let r0 = rf.reference.as_ref().map_or(&m.current.r, |g| &g.r);
            rf.fitted.r.iter().zip(r0).map(|(a, b)| a - b).collect()
        };
        let ho_rms = |rf: &Refit| {
            rf.heldout
                .as_ref()
                .map(|h| (h.ssr / h.n.max(1) as f64).sqrt())
        };
        let best_dr = delta_r(&refits[bi]);
        for oi in bi + 1..refits.len() {
            let corr = cosine(&best_dr, &delta_r(&refits[oi]));
            pick.corr_with_best.insert(oi, corr);
            if corr <= self.opts.ambiguity_correlation {
                continue;
            }
            self.validate(m, &mut refits[oi], current_ho);
            if !self.valid(&refits[oi]) {
                continue;
            }
            let close_aic =
                refits[oi].delta_aic - refits[bi].delta_aic < self.opts.ambiguity_delta_aic;
            let close_ho = match (ho_rms(&refits[bi]), ho_rms(&refits[oi])) {
                (Some(a), Some(b)) => (b - a).abs() <= self.opts.heldout_tolerance * a,
                _ => false,
            };
            if close_aic || close_ho {
                pick.ties.push((oi, corr));
            }
        }
        pick
    }

    /// The notes of refitted candidates that were not selected: why not.
    pub fn annotate(
        &self,
        rows: &mut [Candidate],
        refits: &[Refit],
        best_i: Option<usize>,
        corr_with_best: &BTreeMap<usize, f64>,
    ) {
        let nr = self.ctx.ds.runs.len();
        for (i, rf) in refits.iter().enumerate() {
            let row = rows
                .iter_mut()
                .find(|r| r.effect == rf.effect.name())
                .expect("row");
            row.heldout_gain = rf.gain;
            if Some(i) == best_i {
                continue;
            }
            if let Some(c) = corr_with_best.get(&i) {
                if rf.heldout.is_none() && nr >= 2 {
                    row.note = format!(
                        "significant, but explains less than the winner and differently (signature correlation {c:.2}); not validated"
                    );
                    continue;
                }
            }
            if nr >= 2 && !self.valid(rf) {
                row.note = match rf.heldout_lr {
                    Some(l) if l > 2.0 * rf.k as f64 => format!(
                        "significant, but the held-out gain {:.2} % is below the minimum {:.0} %",
                        100.0 * rf.gain.unwrap_or(0.0),
                        100.0 * self.opts.min_gain
                    ),
                    Some(l) if l > 0.0 => format!(
                        "significant in training, but the held-out gain is within the noise (held-out LR {l:.1} <= 2k)"
                    ),
                    Some(_) => "significant in training, but predicts held-out runs worse".into(),
                    None => "significant in training; held-out fit failed".into(),
                };
            }
        }
    }
}

/// The outcome of [`Selector::pick`]: indices into the sorted refits.
pub(crate) struct Pick {
    pub best: Option<usize>,
    /// Refits as good as the winner, with their signature correlation.
    pub ties: Vec<(usize, f64)>,
    /// Signature correlation with the winner of every refit after it.
    pub corr_with_best: BTreeMap<usize, f64>,
}

/// The winner `bi` and its ties as one ambiguity, each with the experiment that separates it
/// from the winner.
pub(crate) fn ambiguity(
    refits: &[Refit],
    bi: usize,
    ties: &[(usize, f64)],
    step: usize,
) -> Ambiguity {
    let best_e = refits[bi].effect;
    let mut a = Ambiguity {
        effects: vec![best_e.name().to_string()],
        step,
        delta_aic: vec![refits[bi].delta_aic],
        heldout_gain: vec![refits[bi].gain],
        signature_correlation: vec![1.0],
        separating_experiment: Vec::new(),
    };
    for &(oi, c) in ties {
        let o = &refits[oi];
        a.effects.push(o.effect.name().to_string());
        a.delta_aic.push(o.delta_aic);
        a.heldout_gain.push(o.gain);
        a.signature_correlation.push(c);
        a.separating_experiment
            .push(separate::separating_experiment(best_e, o.effect));
    }
    a
}

/// Whether the refitted effect's primary parameter sits on the bound next to its null (the
/// floor of a log-scale parameter whose null is 0, the ceiling of `k_st`, whose null is the
/// rigid seat): the effect is then off in all but name.
fn primary_at_null(e: Effect, set: &ParamSet) -> bool {
    let Some(pp) = e.params().iter().find(|x| x.primary) else {
        return false;
    };
    let Some(spec) = set.get(pp.symbol) else {
        return false;
    };
    let tol = |b: f64| (spec.value - b).abs() <= 1e-6 * b.abs().max(f64::MIN_POSITIVE);
    match pp.null {
        Some(0.0) => tol(spec.lower),
        Some(n) if n.is_infinite() => tol(spec.upper),
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ehva_estimate::ParamSpec;

    #[test]
    fn primary_at_null_reads_the_bound_next_to_the_null() {
        let set = |sym: &str, v: f64, lo: f64, hi: f64| {
            ParamSet::new(vec![ParamSpec::bounded(sym, v, lo, hi).log()]).unwrap()
        };
        assert!(primary_at_null(
            Effect::ClearanceLeakage,
            &set("c_r", 1e-7, 1e-7, 2e-5)
        ));
        assert!(!primary_at_null(
            Effect::ClearanceLeakage,
            &set("c_r", 3e-6, 1e-7, 2e-5)
        ));
        assert!(primary_at_null(
            Effect::SeatCompliance,
            &set("k_st", 1e9, 1e5, 1e9)
        ));
        assert!(!primary_at_null(
            Effect::SeatCompliance,
            &set("k_st", 1e5, 1e5, 1e9)
        ));
        let fs = ParamSet::new(vec![ParamSpec::bounded("F_s", 0.0, 0.0, 200.0)]).unwrap();
        assert!(!primary_at_null(Effect::StribeckFriction, &fs));
    }
}
