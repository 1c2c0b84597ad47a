//! Stage 2 of [`crate::diagnose`]: forward selection, one step at a time.
//!
//! A step screens every candidate not yet in the model ([`crate::screen`]), chooses what is
//! worth a refit, refits it and the physical partners of every significant refit
//! (`refit.rs`), and decides by evidence (`decide.rs`): it adds the winner, or ends the
//! selection (nothing more significant and validated, or an ambiguity).

use std::collections::{BTreeMap, VecDeque};

use ehva_estimate::ParamSet;
use ehva_sim::{Effect, EffectSet};

use crate::backward::SelectedModel;
use crate::baseline::Baseline;
use crate::context::{n_eff, Context, Fitted, Layout};
use crate::decide::{ambiguity, Pick};
use crate::refit::Refit;
use crate::report::{Ambiguity, Candidate, Step};
use crate::screen::{free_effect_params, null_on_bound, screen, Linearization, Screening};
use crate::separate;
use crate::setup::Setup;
use crate::stats::chibar_p;
use crate::{DiagnoseOptions, ProgressFn};

/// How much stronger (in p-value) the linearised screening estimate must be than the chord
/// estimate's threshold to trigger a refit on its own.
const LINEAR_MARGIN: f64 = 1e6;

/// Forward selection so far, carried from step to step.
pub(crate) struct Selection {
    /// The selected effects with the levels they were admitted at, and the current model.
    pub model: SelectedModel,
    pub steps: Vec<Step>,
    pub ambiguities: Vec<Ambiguity>,
    /// Each effect's row from the latest step that screened it.
    pub last_rows: BTreeMap<String, Candidate>,
    /// Each selected effect's row from the step that selected it.
    pub selected_rows: BTreeMap<String, Candidate>,
}

/// Steps until one ends the selection, every candidate is in, or `max_steps`.
pub(crate) fn forward_selection(s: &Setup, baseline: &Baseline, progress: ProgressFn) -> Selection {
    let mut sel = Selection {
        model: SelectedModel {
            selected: Vec::new(),
            effects: EffectSet::NONE,
            fitted: baseline.fitted.clone(),
            heldout: baseline.heldout.clone(),
        },
        steps: Vec::new(),
        ambiguities: Vec::new(),
        last_rows: BTreeMap::new(),
        selected_rows: BTreeMap::new(),
    };
    let selector = Selector {
        ctx: &s.ctx,
        layout: &s.layout,
        opts: s.opts,
        progress,
        set0: &baseline.start,
        is_lift: s.is_lift,
    };
    for step in 1..=s.opts.max_steps {
        if !sel.step(s, &selector, step) {
            break;
        }
    }
    sel
}

/// What one forward-selection step refits against.
pub(crate) struct StepModel<'s> {
    pub step: usize,
    pub against: &'s [String],
    pub current: &'s Fitted,
    pub effects: EffectSet,
    pub level: f64,
}

/// The fixed context of the forward selection.
pub(crate) struct Selector<'s, 'a> {
    pub ctx: &'s Context<'a>,
    pub layout: &'s Layout,
    pub opts: &'s DiagnoseOptions,
    pub progress: ProgressFn<'s>,
    /// The baseline's start values (the fresh start of a refit).
    pub set0: &'s ParamSet,
    pub is_lift: bool,
}

/// One candidate's screening.
struct Screened {
    effect: Effect,
    symbols: Vec<&'static str>,
    screening: Screening,
}

/// A screened candidate's case for a refit.
struct Promise {
    /// Screening p-values of the chord and the linearised estimates, Bonferroni-corrected
    /// over the effect's probes.
    p_chord: f64,
    p_linear: f64,
    /// The cost the screen removes promises at least half the minimum gain.
    worth: bool,
}

/// The step's numbers every candidate row is read against.
struct StepHead {
    index: usize,
    model: Vec<String>,
    cost: f64,
    n_eff: f64,
    screened: usize,
    level: f64,
}

impl StepHead {
    fn finish(&self, candidates: Vec<Candidate>, decision: String) -> Step {
        Step {
            index: self.index,
            model: self.model.clone(),
            cost: self.cost,
            n_eff: self.n_eff,
            screened: self.screened,
            level: self.level,
            candidates,
            decision,
        }
    }
}

impl Selection {
    /// Forward step `step`: screen, refit, decide. False when the selection ends.
    fn step(&mut self, s: &Setup, sel: &Selector, step: usize) -> bool {
        let cands: Vec<Effect> = s
            .candidates
            .iter()
            .copied()
            .filter(|e| !self.model.effects.has(*e))
            .collect();
        if cands.is_empty() {
            return false;
        }
        let against: Vec<String> = self
            .model
            .selected
            .iter()
            .map(|(e, _)| e.name().to_string())
            .collect();
        (sel.progress)(&format!("step {step}: screening {} effects", cands.len()));
        let screens = self.screen_all(s, &cands);
        let m = screens
            .iter()
            .filter(|x| x.screening.n_sensitive > 0)
            .count()
            .max(1);
        let level = s.opts.alpha / m as f64;
        let head = StepHead {
            index: step,
            model: against.clone(),
            cost: self.model.fitted.cost,
            n_eff: n_eff(&s.layout, &self.model.fitted.r),
            screened: m,
            level,
        };
        let to_refit = choose_refits(&screens, self.model.fitted.cost, level, s.opts);
        let sm = StepModel {
            step,
            against: &against,
            current: &self.model.fitted,
            effects: self.model.effects,
            level,
        };
        let (mut rows, mut refits) = refit_with_partners(sel, &sm, &screens, to_refit);
        refits.sort_by(|a, b| a.delta_aic.total_cmp(&b.delta_aic));
        let Pick {
            best: best_i,
            ties,
            corr_with_best,
        } = sel.pick(&sm, &mut refits, &mut self.model.heldout);
        sel.annotate(&mut rows, &refits, best_i, &corr_with_best);
        let Some(bi) = best_i else {
            self.end_without_winner(head, rows);
            return false;
        };
        if !ties.is_empty() {
            self.end_ambiguous(head, rows, &refits, bi, &ties);
            return false;
        }
        let win = refits.swap_remove(bi);
        self.add_winner(s, head, rows, win);
        true
    }

    /// Screens every candidate against the current model, from one Jacobian.
    fn screen_all(&self, s: &Setup, cands: &[Effect]) -> Vec<Screened> {
        let current = &self.model.fitted;
        let effects = self.model.effects;
        let jac = s.ctx.jacobian(&s.layout, effects, &current.set, &current.r);
        let lin = Linearization::new(&jac, s.rcond);
        let f_t = current
            .set
            .get("F_t")
            .filter(|sp| sp.free)
            .map(|sp| sp.value)
            .unwrap_or(s.ctx.base.params.F_t);
        cands
            .iter()
            .map(|&e| {
                let symbols = free_effect_params(e, &|sym| s.is_fixed(sym));
                let screening = screen(&s.ctx, &s.layout, effects, current, &lin, e, &symbols, f_t);
                Screened {
                    effect: e,
                    symbols,
                    screening,
                }
            })
            .collect()
    }

    /// Nothing significant and validated: the selection ends here.
    fn end_without_winner(&mut self, head: StepHead, rows: Vec<Candidate>) {
        let decision = if self.model.selected.is_empty() {
            "no effect is significant and validated: no discrepancy found".to_string()
        } else {
            "nothing more is significant and validated: selection ends".to_string()
        };
        self.record(head.finish(rows, decision));
    }

    /// The winner `bi` has ties: the remaining misfit cannot be attributed, the selection
    /// ends with the ambiguity and the experiments that separate it.
    fn end_ambiguous(
        &mut self,
        head: StepHead,
        mut rows: Vec<Candidate>,
        refits: &[Refit],
        bi: usize,
        ties: &[(usize, f64)],
    ) {
        let amb = ambiguity(refits, bi, ties, head.index);
        for r in rows.iter_mut() {
            if amb.effects.contains(&r.effect) {
                r.note = "ambiguous".into();
            }
        }
        let decision = format!(
            "ambiguous: {} explain the misfit equally well (signature correlation {}); selection ends. Separate them by: {}",
            amb.effects.join(" / "),
            amb.signature_correlation[1..]
                .iter()
                .map(|c| format!("{c:.2}"))
                .collect::<Vec<_>>()
                .join(", "),
            amb.separating_experiment.join("; ")
        );
        self.ambiguities.push(amb);
        self.record(head.finish(rows, decision));
    }

    /// Adds the winner to the model, polished with the full LM tolerances so that the next
    /// step's candidates are not credited with what is left of this step's convergence.
    fn add_winner(&mut self, s: &Setup, head: StepHead, mut rows: Vec<Candidate>, win: Refit) {
        let decision = format!(
            "add {} (dAIC {:.1}, held-out gain {})",
            win.effect,
            win.delta_aic,
            win.gain
                .map(|g| format!("{:+.1} %", 100.0 * g))
                .unwrap_or_else(|| "n/a".into())
        );
        for r in rows.iter_mut() {
            if r.effect == win.effect.name() {
                r.selected = true;
                r.note = "selected".into();
                self.selected_rows.insert(r.effect.clone(), r.clone());
            }
        }
        let level = head.level;
        self.record(head.finish(rows, decision));
        let m = &mut self.model;
        m.selected.push((win.effect, level));
        m.effects.insert(win.effect);
        m.fitted = s.ctx.polish(&s.layout, m.effects, win.fitted);
        m.heldout = win.heldout;
    }

    /// Appends a finished step; its candidate rows become the latest row of each effect.
    fn record(&mut self, step: Step) {
        for r in &step.candidates {
            self.last_rows.insert(r.effect.clone(), r.clone());
        }
        self.steps.push(step);
    }
}

/// Whether candidate `sc` is worth a refit (see [`Promise`]). The chord estimate (real
/// simulations at the probe values) is a maximum over the probes: Bonferroni over them; the
/// cost the screen removes must also promise at least half the minimum gain (a refit cannot
/// be worth it otherwise).
fn promise(sc: &Screened, current_cost: f64, min_gain: f64) -> Promise {
    let (e, sc) = (sc.effect, &sc.screening);
    let (k, b) = (sc.probe.len(), null_on_bound(e));
    let np = sc.n_sensitive.max(1) as f64;
    let p_chord = (chibar_p(sc.chord, k, b) * np).min(1.0);
    let p_linear = (chibar_p(sc.linear, k, b) * np).min(1.0);
    let gain = 1.0 - (1.0 - sc.delta_cost / current_cost).max(0.0).sqrt();
    Promise {
        p_chord,
        p_linear,
        worth: gain >= 0.5 * min_gain,
    }
}

/// The candidates to refit (indices into `screens`): the `max_refits` best by screening
/// statistic whose corrected chord p-value is below `screen_level`, any that already passes
/// the step's `level`, and at most one more by the linearised estimate.
fn choose_refits(
    screens: &[Screened],
    current_cost: f64,
    level: f64,
    opts: &DiagnoseOptions,
) -> Vec<usize> {
    let promising = |i: usize| promise(&screens[i], current_cost, opts.min_gain);
    let mut order: Vec<usize> = (0..screens.len())
        .filter(|&i| screens[i].screening.n_sensitive > 0 && screens[i].screening.statistic > 0.0)
        .collect();
    order.sort_by(|&a, &b| {
        screens[b]
            .screening
            .statistic
            .total_cmp(&screens[a].screening.statistic)
    });
    let mut to_refit: Vec<usize> = order
        .iter()
        .enumerate()
        .filter(|(rank, &i)| {
            let pr = promising(i);
            pr.worth
                && ((*rank < opts.max_refits && pr.p_chord < opts.screen_level)
                    || pr.p_chord < level)
        })
        .map(|(_, &i)| i)
        .collect();
    // The linearised estimate can scale a signature onto part of any structured misfit,
    // so it triggers at most one more refit per step, and only when far beyond the level
    // (`LINEAR_MARGIN`): the chord estimate misses effects whose right magnitude lies
    // between the probes or that need large moves of two shape parameters at once.
    let mut by_lin: Vec<usize> = order.clone();
    by_lin.sort_by(|&a, &b| {
        screens[b]
            .screening
            .linear
            .total_cmp(&screens[a].screening.linear)
    });
    if let Some(&i) = by_lin.iter().find(|&&i| !to_refit.contains(&i)) {
        let pr = promising(i);
        if pr.worth && pr.p_linear * LINEAR_MARGIN < opts.screen_level {
            to_refit.push(i);
        }
    }
    to_refit
}

/// Refits the chosen candidates, then the physical partners ([`separate::PAIRS`]) of every
/// significant refit that show some screening signal, so that an ambiguity can be seen even
/// when one of the pair screens weakly. Returns every candidate's row and the significant
/// refits.
fn refit_with_partners(
    sel: &Selector,
    sm: &StepModel,
    screens: &[Screened],
    to_refit: Vec<usize>,
) -> (Vec<Candidate>, Vec<Refit>) {
    let mut rows: Vec<Candidate> = screens
        .iter()
        .map(|x| Candidate::unrefitted(x.effect, sm.step, sm.against, &x.symbols, &x.screening))
        .collect();
    let mut refits: Vec<Refit> = Vec::new();
    let mut queue: VecDeque<usize> = to_refit.into_iter().collect();
    let mut done: Vec<usize> = Vec::new();
    while let Some(i) = queue.pop_front() {
        if done.contains(&i) {
            continue;
        }
        done.push(i);
        let x = &screens[i];
        let (row, rf) = sel.refit(sm, x.effect, &x.symbols, &x.screening);
        rows[i] = row;
        if let Some(rf) = rf {
            for j in partners(rf.effect, screens) {
                let pr = promise(&screens[j], sm.current.cost, sel.opts.min_gain);
                if !done.contains(&j)
                    && !queue.contains(&j)
                    && pr.worth
                    && pr.p_linear < sel.opts.screen_level
                {
                    queue.push_back(j);
                }
            }
            refits.push(rf);
        }
    }
    (rows, refits)
}

/// The screened physical partners of `e` ([`separate::PAIRS`]), in pair order.
fn partners(e: Effect, screens: &[Screened]) -> Vec<usize> {
    separate::PAIRS
        .iter()
        .filter_map(|pair| {
            let partner = if pair.a == e {
                pair.b
            } else if pair.b == e {
                pair.a
            } else {
                return None;
            };
            screens.iter().position(|x| x.effect == partner)
        })
        .collect()
}
