//! The diagnosis result (serde-serialisable, for the JSON document and the report layer) and
//! its readable renderings: a terminal summary and a Markdown summary.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use crate::analysis::RunAnalysis;
pub use crate::detect::Detectability;
use crate::screen::Screening;

/// One candidate effect at one forward-selection step.
#[derive(Debug, Clone, Serialize)]
pub struct Candidate {
    pub effect: String,
    /// Forward step (1-based) this row comes from.
    pub step: usize,
    /// The effects of the model it was compared against (beyond the baseline).
    pub against: Vec<String>,
    /// The effect's free parameters in this comparison.
    pub free: Vec<String>,
    pub screening: Screening,
    pub refitted: bool,
    /// Likelihood ratio `n_eff ln(S_current / S_extended)`.
    pub lr: Option<f64>,
    /// Chi-bar-square p-value of the LRT (uncorrected; compare with the step's `level`).
    pub lrt_p: Option<f64>,
    pub delta_aic: Option<f64>,
    pub delta_bic: Option<f64>,
    /// Effective sample size used in the likelihood (the extended model's residuals).
    pub n_eff: Option<f64>,
    /// `1 - sqrt(H_extended / H_current)`: relative reduction of the leave-one-run-out
    /// weighted RMS; positive = predicts unseen runs better.
    pub heldout_gain: Option<f64>,
    /// Fitted free parameters of the extended model (effect and baseline ones).
    pub parameters: BTreeMap<String, f64>,
    /// Passed the LRT at the step's level and has negative delta AIC and BIC.
    pub significant: bool,
    pub selected: bool,
    pub note: String,
}

impl Candidate {
    /// The row of a screened candidate before (or without) its refit.
    pub fn unrefitted(
        effect: ehva_sim::Effect,
        step: usize,
        against: &[String],
        free: &[&str],
        screening: &Screening,
    ) -> Self {
        Candidate {
            effect: effect.name().to_string(),
            step,
            against: against.to_vec(),
            free: free.iter().map(|s| s.to_string()).collect(),
            screening: screening.clone(),
            refitted: false,
            lr: None,
            lrt_p: None,
            delta_aic: None,
            delta_bic: None,
            n_eff: None,
            heldout_gain: None,
            parameters: BTreeMap::new(),
            significant: false,
            selected: false,
            note: if screening.n_sensitive == 0 {
                "no effect on these runs".into()
            } else {
                "not refitted (weak screening signal)".into()
            },
        }
    }
}

/// One forward-selection step.
#[derive(Debug, Clone, Serialize)]
pub struct Step {
    pub index: usize,
    /// Effects of the model the candidates extend (beyond the baseline).
    pub model: Vec<String>,
    pub cost: f64,
    pub n_eff: f64,
    /// Candidates screened (multiplicity `m`).
    pub screened: usize,
    /// Per-test level `alpha / m`.
    pub level: f64,
    pub candidates: Vec<Candidate>,
    pub decision: String,
}

/// One backward-elimination test: a selected effect against the model holding all the other
/// selected effects (`crate::backward`).
#[derive(Debug, Clone, Serialize)]
pub struct BackwardTest {
    /// Elimination round (1-based; a new round after each drop).
    pub round: usize,
    pub effect: String,
    /// The other selected effects: the reduced model it is tested against.
    pub against: Vec<String>,
    /// Parameters the effect adds to the reduced model.
    pub k: usize,
    /// `n_eff ln(S_reduced / S_full)`.
    pub lr: Option<f64>,
    pub lrt_p: Option<f64>,
    /// The per-test level the effect was admitted at.
    pub level: f64,
    pub delta_aic: Option<f64>,
    pub delta_bic: Option<f64>,
    /// `1 - sqrt(H_full / H_reduced)`.
    pub heldout_gain: Option<f64>,
    pub heldout_lr: Option<f64>,
    pub significant: bool,
    pub kept: bool,
    pub note: String,
}

/// Two or more effects the data cannot tell apart.
#[derive(Debug, Clone, Serialize)]
pub struct Ambiguity {
    pub effects: Vec<String>,
    pub step: usize,
    pub delta_aic: Vec<f64>,
    pub heldout_gain: Vec<Option<f64>>,
    /// Correlation of the residual changes each effect makes (cosine), against the best.
    pub signature_correlation: Vec<f64>,
    /// Which experiment separates them, pairwise against the best.
    pub separating_experiment: Vec<String>,
}

/// A fitted model: parameters with uncertainty and what it gets wrong.
#[derive(Debug, Clone, Serialize)]
pub struct ModelReport {
    pub effects: Vec<String>,
    /// Fitted free parameters.
    pub parameters: BTreeMap<String, f64>,
    pub free: Vec<String>,
    pub stderr: BTreeMap<String, Option<f64>>,
    pub ci95: BTreeMap<String, [Option<f64>; 2]>,
    pub warnings: Vec<String>,
    /// Weighted SSR on the fitting rows, residual count, effective samples.
    pub cost: f64,
    pub n: usize,
    pub n_eff: f64,
    /// With the model's own `n_eff`: not comparable between models whose residuals differ in
    /// autocorrelation; `gain` compares baseline and final on one footing.
    pub aic: f64,
    pub bic: f64,
    pub converged: bool,
    pub runs: BTreeMap<String, RunAnalysis>,
}

/// Train and held-out RMS of one run's channel, baseline against final (SI, every row).
#[derive(Debug, Clone, Serialize)]
pub struct ChannelGain {
    pub train_rms_baseline: f64,
    pub train_rms_final: f64,
    pub heldout_rms_baseline: Option<f64>,
    pub heldout_rms_final: Option<f64>,
}

/// The gain of the extended model.
#[derive(Debug, Clone, Serialize)]
pub struct Gain {
    pub runs: BTreeMap<String, BTreeMap<String, ChannelGain>>,
    /// Weighted RMS over all fitting residuals (1 = at the noise).
    pub train_weighted_rms_baseline: f64,
    pub train_weighted_rms_final: f64,
    pub heldout_weighted_rms_baseline: Option<f64>,
    pub heldout_weighted_rms_final: Option<f64>,
    /// `1 - final / baseline` of the weighted RMS.
    pub train_improvement: f64,
    pub heldout_improvement: Option<f64>,
    /// Final against baseline on the same footing (the final model's effective sample
    /// size): `LR = n_eff ln(S_baseline / S_final)`, `dAIC = -LR + 2 dk`, `dBIC = -LR + dk ln
    /// n_eff`, `dk` the added parameters.
    pub lr: f64,
    pub delta_aic: f64,
    pub delta_bic: f64,
}

/// How far a baseline parameter moved when the effects were added.
#[derive(Debug, Clone, Serialize)]
pub struct ParamShift {
    pub symbol: String,
    pub baseline: f64,
    pub final_value: f64,
    pub baseline_stderr: Option<f64>,
    pub final_stderr: Option<f64>,
    /// `(final - baseline) / baseline_stderr`.
    pub z: Option<f64>,
    /// The baseline estimate sat on its bound (no standard error).
    pub baseline_at_bound: bool,
    /// `|z| > 2`, or a baseline estimate on its bound that moved by more than 5 %: the
    /// baseline estimate was biased by the missing effect.
    pub biased: bool,
}

/// The rows a long static run is fitted on, chosen by the Fisher information of its rows
/// (`ehva_model::datafit::decimate`), and what they keep of it.
#[derive(Debug, Clone, Serialize)]
pub struct RunDecimation {
    pub rows: usize,
    pub kept: usize,
    /// The floor: the largest gap between kept rows.
    pub max_gap: usize,
    /// Rank of the reference information: every static run of the dataset at every row.
    pub rank: usize,
    /// The run's share of the reference information (its leverage over the rank).
    pub share: Option<f64>,
    /// The information was measured on every `pool_stride`-th row.
    pub pool_stride: usize,
    /// The reference information with this run's rows replaced by the kept ones (each
    /// standing for the rows half way to its kept neighbours), relative to the reference:
    /// smallest and largest eigenvalue of `F_ref^{-1/2} F_rep F_ref^{-1/2}` (`None`: not
    /// evaluated).
    pub information_min: Option<f64>,
    pub information_max: Option<f64>,
    /// `max(1 - information_min, information_max - 1)`.
    pub loss: Option<f64>,
    pub target_loss: f64,
    /// Share of the run's leverage the kept rows carry as fitted (unweighted).
    pub fitted_share: Option<f64>,
}

impl RunDecimation {
    /// One line: rows kept and the information they keep.
    pub fn text(&self) -> String {
        let mut t = format!(
            "{} of {} rows (gap <= {})",
            self.kept, self.rows, self.max_gap
        );
        match (self.information_min, self.information_max, self.loss) {
            (Some(lo), Some(hi), Some(loss)) => t.push_str(&format!(
                ", information kept {lo:.4}-{hi:.4} (loss {:.2} %, target {:.2} %; the run holds {:.1} % of the {} directions' information, measured on every {} row(s)), fitted rows carry {:.1} % of the run's leverage",
                100.0 * loss,
                100.0 * self.target_loss,
                100.0 * self.share.unwrap_or(f64::NAN),
                self.rank,
                self.pool_stride,
                100.0 * self.fitted_share.unwrap_or(f64::NAN)
            )),
            _ => t.push_str(", information not stated (every k-th row)"),
        }
        t
    }
}

/// Settings the decision used.
#[derive(Debug, Clone, Serialize)]
pub struct Settings {
    pub alpha: f64,
    pub ambiguity_delta_aic: f64,
    pub ambiguity_correlation: f64,
    pub heldout_tolerance: f64,
    pub min_gain: f64,
    pub max_refits: usize,
    pub max_steps: usize,
    /// Decimation factor per run for fitting (1 = every row; rows chosen by information: the
    /// mean stride `ceil(rows / kept)`).
    pub decimation: BTreeMap<String, usize>,
    /// The runs decimated by information: rows kept and the loss stated.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub decimation_by_information: BTreeMap<String, RunDecimation>,
    pub integrator_rtol: f64,
    pub baseline_starts: usize,
}

/// The diagnosis of a dataset.
#[derive(Debug, Clone, Serialize)]
pub struct Diagnosis {
    pub dataset: String,
    pub kind: String,
    /// One sentence: what was found.
    pub verdict: String,
    /// Effects added, in order (`[]` when none).
    pub selected: Vec<String>,
    /// Sets of effects the data cannot tell apart.
    pub ambiguous: Vec<Vec<String>>,
    pub ambiguities: Vec<Ambiguity>,
    /// Per effect: the row from the step that selected it, else from the last step (against
    /// the final model).
    pub candidates: BTreeMap<String, Candidate>,
    /// Effects not screened, with why (domain, fixed, not applicable to these runs).
    pub not_screened: BTreeMap<String, String>,
    pub steps: Vec<Step>,
    /// Backward elimination after forward selection (only with two or more selected).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub backward: Vec<BackwardTest>,
    /// Effects forward selection added that backward elimination dropped.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub dropped: Vec<String>,
    /// For every screened effect not in the final model: the smallest magnitude this dataset
    /// would have revealed (`crate::detect`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub detectability: Vec<Detectability>,
    /// With "no discrepancy found": the bound it carries (each effect's limit, one sentence).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detection_bound: Option<String>,
    pub baseline: ModelReport,
    #[serde(rename = "final")]
    pub final_model: ModelReport,
    pub gain: Gain,
    pub parameter_shift: Vec<ParamShift>,
    /// Effects switched on from the start because `--fix`/`[device]` set their parameters.
    pub known_effects: Vec<String>,
    pub fixed: BTreeMap<String, f64>,
    pub settings: Settings,
    pub warnings: Vec<String>,
    /// Wall time (not serialised: written files carry no timings, so the same command gives
    /// the same bytes).
    #[serde(skip)]
    pub elapsed_s: f64,
}

/// What the decimation lines state (the text report, `summary.md`, the study page).
pub const DECIMATION_HEAD: &str = "fitting rows of long static runs (a spacing of at least ceil(rows / max_rows), rows added where the Fisher information of their rows about the baseline's free parameters at their start values and the candidates' at a probe calls for it; information kept = eigenvalue range of the static runs' information with the run's rows replaced by the kept ones, each standing for the rows half way to its kept neighbours; the fit weights kept rows as measured)";

/// A p-value for reading: below the smallest normal double it underflowed to 0 in the tail
/// function, so it is shown as a bound rather than as `0.0e0`.
pub fn format_p(p: f64) -> String {
    if p < 1e-300 {
        "<1e-300".to_string()
    } else {
        format!("{p:.1e}")
    }
}

fn g(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 1e-3 && v.abs() < 1e5 {
        format!("{v:.4}")
    } else {
        format!("{v:.4e}")
    }
}

fn opt(v: Option<f64>) -> String {
    v.map(g).unwrap_or_else(|| "-".into())
}

/// One decimal, `-` when missing.
fn f1(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into())
}

fn pct(v: Option<f64>) -> String {
    v.map(|x| format!("{:+.1} %", 100.0 * x))
        .unwrap_or_else(|| "-".into())
}

/// The channel's unit for readable RMS values.
fn unit(ch: &str) -> (&'static str, f64) {
    match ch {
        "y_m" => ("um", 1e6),
        "pA_Pa" | "pB_Pa" | "pl_Pa" => ("bar", 1e-5),
        "q_m3s" => ("L/min", 6e4),
        _ => ("SI", 1.0),
    }
}

impl BackwardTest {
    /// LRT p, dAIC, dBIC and held-out gain as text.
    pub fn cells(&self) -> [String; 4] {
        [
            self.lrt_p.map(format_p).unwrap_or_else(|| "-".into()),
            f1(self.delta_aic),
            f1(self.delta_bic),
            pct(self.heldout_gain),
        ]
    }
}

impl Diagnosis {
    /// Per run and channel: `run/channel`, train RMS baseline and final, held-out RMS
    /// baseline and final (in the display unit), and the unit.
    fn gain_rows(&self) -> Vec<[String; 6]> {
        let mut rows = Vec::new();
        for (id, chans) in &self.gain.runs {
            for (ch, c) in chans {
                let (u, k) = unit(ch);
                rows.push([
                    format!("{id}/{ch}"),
                    g(c.train_rms_baseline * k),
                    g(c.train_rms_final * k),
                    opt(c.heldout_rms_baseline.map(|v| v * k)),
                    opt(c.heldout_rms_final.map(|v| v * k)),
                    u.to_string(),
                ]);
            }
        }
        rows
    }

    /// The readable summary printed on stdout.
    pub fn summary(&self) -> String {
        let mut s = String::new();
        self.summary_head(&mut s);
        self.summary_baseline(&mut s);
        for st in &self.steps {
            summary_step(&mut s, st);
        }
        self.summary_backward(&mut s);
        self.summary_detectability(&mut s);
        for a in &self.ambiguities {
            let _ = writeln!(s);
            let _ = writeln!(s, "ambiguous: {}", a.effects.join(" / "));
            for (k, e) in a.separating_experiment.iter().enumerate() {
                let _ = writeln!(s, "  {} vs {}: {e}", a.effects[0], a.effects[k + 1]);
            }
        }
        self.summary_final(&mut s);
        self.summary_gain(&mut s);
        if !self.settings.decimation_by_information.is_empty() {
            let _ = writeln!(s);
            let _ = writeln!(s, "{DECIMATION_HEAD}:");
            for (id, d) in &self.settings.decimation_by_information {
                let _ = writeln!(s, "  {id}: {}", d.text());
            }
        }
        for w in &self.warnings {
            let _ = writeln!(s, "warning: {w}");
        }
        s
    }

    /// Dataset, verdict, bound and known effects.
    fn summary_head(&self, s: &mut String) {
        let _ = writeln!(s, "diagnosis of {} ({})", self.dataset, self.kind);
        let _ = writeln!(s, "verdict: {}", self.verdict);
        if let Some(b) = &self.detection_bound {
            let _ = writeln!(s, "bound: {b}");
        }
        if !self.known_effects.is_empty() {
            let _ = writeln!(
                s,
                "known effects (from fixed parameters): {}",
                self.known_effects.join(", ")
            );
        }
    }

    /// The baseline's misfit per run and channel.
    fn summary_baseline(&self, s: &mut String) {
        let _ = writeln!(s);
        let _ = writeln!(s, "baseline misfit (every row, model - data):");
        for (id, r) in &self.baseline.runs {
            if let Some(e) = &r.error {
                let _ = writeln!(s, "  {id}: simulation failed: {e}");
                continue;
            }
            for (ch, c) in &r.channels {
                let (u, k) = unit(ch);
                let worst = c
                    .worst_phase()
                    .map(|p| format!("{} {:.0} %", p.phase, 100.0 * p.share))
                    .unwrap_or_default();
                let xc = c
                    .strongest_xcorr(true)
                    .map(|x| format!(", xcorr {} {:+.2} at lag {}", x.signal, x.peak, x.lag))
                    .unwrap_or_default();
                let _ = writeln!(
                    s,
                    "  {id}/{ch}: rms {} {u}, bias {} {u}, {:.1} x noise, {} (rho1 {:.2}), error mostly in {worst}{xc}",
                    g(c.rms * k),
                    g(c.bias * k),
                    c.weighted_rms,
                    if c.whiteness.white { "white" } else { "not white" },
                    c.whiteness.rho1,
                );
            }
        }
    }

    fn summary_backward(&self, s: &mut String) {
        if self.backward.is_empty() {
            return;
        }
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "backward elimination: each selected effect against the model holding the others"
        );
        let _ = writeln!(
            s,
            "  {:<5} {:<20} {:>10} {:>10} {:>10} {:>9}  decision",
            "round", "effect", "LRT p", "dAIC", "dBIC", "held-out"
        );
        for b in &self.backward {
            let [p, a, bic, ho] = b.cells();
            let _ = writeln!(
                s,
                "  {:<5} {:<20} {p:>10} {a:>10} {bic:>10} {ho:>9}  {}",
                b.round, b.effect, b.note
            );
        }
    }

    fn summary_detectability(&self, s: &mut String) {
        if self.detectability.is_empty() {
            return;
        }
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "detectability (effects not selected: the smallest magnitude this dataset reveals with {:.0} % power):",
            100.0 * crate::detect::POWER
        );
        for d in &self.detectability {
            let _ = writeln!(s, "  {:<20} {}", d.effect, d.limit_text());
        }
    }

    /// The final model's parameters, and the baseline estimates its effects moved.
    fn summary_final(&self, s: &mut String) {
        let _ = writeln!(s);
        let _ = writeln!(s, "final model parameters:");
        for (k, v) in &self.final_model.parameters {
            let se = self.final_model.stderr.get(k).copied().flatten();
            let ci = self.final_model.ci95.get(k);
            let ci = match ci {
                Some([a, b]) if a.is_some() || b.is_some() => {
                    format!(", 95 % [{}, {}]", opt(*a), opt(*b))
                }
                _ => String::new(),
            };
            let _ = writeln!(s, "  {k:<8} = {} +- {}{ci}", g(*v), opt(se));
        }
        let moved: Vec<&ParamShift> = self.parameter_shift.iter().filter(|p| p.biased).collect();
        if !moved.is_empty() {
            let _ = writeln!(s, "baseline estimates biased by the missing effect(s):");
            for p in moved {
                let how = match p.z {
                    Some(z) => format!("{z:+.1} baseline standard errors"),
                    None => "the baseline estimate sat on its bound".to_string(),
                };
                let _ = writeln!(
                    s,
                    "  {}: {} -> {} ({how})",
                    p.symbol,
                    g(p.baseline),
                    g(p.final_value),
                );
            }
        }
    }

    fn summary_gain(&self, s: &mut String) {
        let _ = writeln!(s);
        let _ = writeln!(s, "gain (RMS, every row; held-out = leave one run out):");
        for [rc, tb, tf, hb, hf, u] in self.gain_rows() {
            let _ = writeln!(
                s,
                "  {rc}: train {tb} -> {tf} {u}, held-out {hb} -> {hf} {u}"
            );
        }
        let _ = writeln!(
            s,
            "  weighted RMS: train {:.3} -> {:.3} ({}), held-out {} -> {} ({})",
            self.gain.train_weighted_rms_baseline,
            self.gain.train_weighted_rms_final,
            pct(Some(self.gain.train_improvement)),
            opt(self.gain.heldout_weighted_rms_baseline),
            opt(self.gain.heldout_weighted_rms_final),
            pct(self.gain.heldout_improvement),
        );
    }

    /// The Markdown summary written with `--report`.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        self.markdown_head(&mut s);
        self.markdown_baseline(&mut s);
        for st in &self.steps {
            markdown_step(&mut s, st);
        }
        self.markdown_backward(&mut s);
        self.markdown_detectability(&mut s);
        if !self.ambiguities.is_empty() {
            let _ = writeln!(s, "\n## Ambiguities and separating experiments\n");
            for a in &self.ambiguities {
                for (k, e) in a.separating_experiment.iter().enumerate() {
                    let _ = writeln!(
                        s,
                        "- **{} / {}** (signature correlation {:.2}): {e}",
                        a.effects[0],
                        a.effects[k + 1],
                        a.signature_correlation[k + 1]
                    );
                }
            }
        }
        self.markdown_final(&mut s);
        self.markdown_gain(&mut s);
        if !self.settings.decimation_by_information.is_empty() {
            let _ = writeln!(s, "\n## Decimation\n");
            let _ = writeln!(s, "{DECIMATION_HEAD}.\n");
            for (id, d) in &self.settings.decimation_by_information {
                let _ = writeln!(s, "- `{id}`: {}", d.text());
            }
        }
        if !self.warnings.is_empty() {
            let _ = writeln!(s, "\n## Warnings\n");
            for w in &self.warnings {
                let _ = writeln!(s, "- {w}");
            }
        }
        s
    }

    /// Title, verdict, bound, what was selected and what is ambiguous.
    fn markdown_head(&self, s: &mut String) {
        let _ = writeln!(s, "# Diagnosis of `{}` ({})\n", self.dataset, self.kind);
        let _ = writeln!(s, "**Verdict:** {}\n", self.verdict);
        if let Some(b) = &self.detection_bound {
            let _ = writeln!(s, "**Bound:** {b}\n");
        }
        let _ = writeln!(
            s,
            "Selected: {}. Ambiguous: {}.\n",
            if self.selected.is_empty() {
                "none".to_string()
            } else {
                self.selected.join(", ")
            },
            if self.ambiguous.is_empty() {
                "none".to_string()
            } else {
                self.ambiguous
                    .iter()
                    .map(|a| a.join(" / "))
                    .collect::<Vec<_>>()
                    .join("; ")
            }
        );
    }

    /// The baseline's misfit per run and channel, as a table.
    fn markdown_baseline(&self, s: &mut String) {
        let _ = writeln!(s, "## What the baseline gets wrong\n");
        let _ = writeln!(s, "| run/channel | RMS | bias | x noise | white (LB p) | worst phase | strongest cross-correlation |");
        let _ = writeln!(s, "|---|---:|---:|---:|---|---|---|");
        for (id, r) in &self.baseline.runs {
            for (ch, c) in &r.channels {
                let (u, k) = unit(ch);
                let worst = c
                    .worst_phase()
                    .map(|p| format!("{} ({:.0} %)", p.phase, 100.0 * p.share))
                    .unwrap_or_default();
                let xc = c
                    .strongest_xcorr(false)
                    .map(|x| {
                        format!(
                            "{} {:+.2} at lag {}{}",
                            x.signal,
                            x.peak,
                            x.lag,
                            if x.significant { "" } else { " (n.s.)" }
                        )
                    })
                    .unwrap_or_default();
                let _ = writeln!(
                    s,
                    "| {id}/{ch} | {} {u} | {} {u} | {:.1} | {} ({}) | {worst} | {xc} |",
                    g(c.rms * k),
                    g(c.bias * k),
                    c.weighted_rms,
                    if c.whiteness.white { "yes" } else { "no" },
                    format_p(c.whiteness.ljung_box_p)
                );
            }
        }
    }

    fn markdown_backward(&self, s: &mut String) {
        if self.backward.is_empty() {
            return;
        }
        let _ = writeln!(s, "\n## Backward elimination\n");
        let _ = writeln!(
            s,
            "Each selected effect against the model holding all the others, with the forward rules.\n"
        );
        let _ = writeln!(
            s,
            "| round | effect | against | LRT p | dAIC | dBIC | held-out gain | decision |"
        );
        let _ = writeln!(s, "|---:|---|---|---:|---:|---:|---:|---|");
        for b in &self.backward {
            let [p, a, bic, ho] = b.cells();
            let _ = writeln!(
                s,
                "| {} | {} | {} | {p} | {a} | {bic} | {ho} | {} |",
                b.round,
                b.effect,
                if b.against.is_empty() {
                    "baseline".to_string()
                } else {
                    b.against.join(" + ")
                },
                b.note
            );
        }
    }

    fn markdown_detectability(&self, s: &mut String) {
        if self.detectability.is_empty() {
            return;
        }
        let _ = writeln!(s, "\n## Detectability of the effects not selected\n");
        let _ = writeln!(
            s,
            "The smallest magnitude this dataset reveals with {:.0} % power under the forward rules (linearised at the final model, effective-sample-size corrected).\n",
            100.0 * crate::detect::POWER
        );
        let _ = writeln!(
            s,
            "| effect | detectable from | non-centrality needed | at the range's end |"
        );
        let _ = writeln!(s, "|---|---|---:|---:|");
        for d in &self.detectability {
            let _ = writeln!(
                s,
                "| {} | {} | {:.1} | {:.1} |",
                d.effect,
                d.limit_text(),
                d.lambda_required,
                d.lambda_max
            );
        }
    }

    /// The final model's parameters against the baseline's.
    fn markdown_final(&self, s: &mut String) {
        let _ = writeln!(s, "\n## Final model\n");
        let _ = writeln!(
            s,
            "Effects: {}.\n",
            if self.final_model.effects.is_empty() {
                "none (baseline)".to_string()
            } else {
                self.final_model.effects.join(", ")
            }
        );
        let _ = writeln!(s, "| parameter | estimate | std. error | 95 % interval | baseline | shift (baseline s.e.) |");
        let _ = writeln!(s, "|---|---:|---:|---|---:|---:|");
        for (k, v) in &self.final_model.parameters {
            let se = self.final_model.stderr.get(k).copied().flatten();
            let ci = self
                .final_model
                .ci95
                .get(k)
                .map(|[a, b]| format!("[{}, {}]", opt(*a), opt(*b)))
                .unwrap_or_default();
            let sh = self.parameter_shift.iter().find(|p| &p.symbol == k);
            let _ = writeln!(
                s,
                "| {k} | {} | {} | {ci} | {} | {} |",
                g(*v),
                opt(se),
                sh.map(|p| g(p.baseline)).unwrap_or_else(|| "-".into()),
                sh.map_or_else(|| "-".into(), ParamShift::shift_cell),
            );
        }
    }

    fn markdown_gain(&self, s: &mut String) {
        let _ = writeln!(s, "\n## Gain\n");
        let _ = writeln!(s, "| run/channel | train RMS baseline | train RMS final | held-out RMS baseline | held-out RMS final |");
        let _ = writeln!(s, "|---|---:|---:|---:|---:|");
        for [rc, tb, tf, hb, hf, u] in self.gain_rows() {
            let _ = writeln!(s, "| {rc} | {tb} {u} | {tf} {u} | {hb} {u} | {hf} {u} |");
        }
        let _ = writeln!(
            s,
            "\nWeighted RMS (1 = noise level): train {:.3} -> {:.3}, held-out {} -> {}.",
            self.gain.train_weighted_rms_baseline,
            self.gain.train_weighted_rms_final,
            opt(self.gain.heldout_weighted_rms_baseline),
            opt(self.gain.heldout_weighted_rms_final)
        );
    }
}

impl ParamShift {
    /// The shift in baseline standard errors (or "at bound"), marked when biased.
    fn shift_cell(&self) -> String {
        format!(
            "{}{}",
            self.z
                .map(|z| format!("{z:+.1}"))
                .unwrap_or_else(|| if self.baseline_at_bound {
                    "at bound".into()
                } else {
                    "-".into()
                }),
            if self.biased { " (biased)" } else { "" }
        )
    }
}

impl Step {
    /// The model the step's candidates extend.
    fn model_text(&self) -> String {
        if self.model.is_empty() {
            "baseline".to_string()
        } else {
            format!("baseline + {}", self.model.join(" + "))
        }
    }
}

impl Candidate {
    /// LRT p, dAIC, dBIC and held-out gain as text.
    fn cells(&self) -> [String; 4] {
        [
            self.lrt_p.map(format_p).unwrap_or_else(|| "-".into()),
            f1(self.delta_aic),
            f1(self.delta_bic),
            pct(self.heldout_gain),
        ]
    }
}

/// One forward step in the terminal summary: its candidates and decision.
fn summary_step(s: &mut String, st: &Step) {
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "step {} against {}: {} candidates screened, level {:.1e}",
        st.index,
        st.model_text(),
        st.screened,
        st.level
    );
    let _ = writeln!(
        s,
        "  {:<20} {:>10} {:>10} {:>10} {:>10} {:>9}  decision",
        "effect", "screen LR", "LRT p", "dAIC", "dBIC", "held-out"
    );
    for c in &st.candidates {
        let [p, aic, bic, ho] = c.cells();
        let _ = writeln!(
            s,
            "  {:<20} {:>10} {p:>10} {aic:>10} {bic:>10} {ho:>9}  {}",
            c.effect,
            format!("{:.1}/{:.1}", c.screening.linear, c.screening.chord),
            c.note
        );
    }
    let _ = writeln!(s, "  -> {}", st.decision);
}

/// One forward step in the Markdown summary: its candidate table and decision.
fn markdown_step(s: &mut String, st: &Step) {
    let _ = writeln!(
        s,
        "\n## Step {}: candidates against {}\n",
        st.index,
        st.model_text()
    );
    let _ = writeln!(
        s,
        "{} candidates screened; per-test level {:.1e}.\n",
        st.screened, st.level
    );
    let _ = writeln!(
        s,
        "| effect | screen LR | LR | LRT p | dAIC | dBIC | held-out gain | parameters | decision |"
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|---|---|");
    for c in &st.candidates {
        let params: Vec<String> = c
            .free
            .iter()
            .filter_map(|k| c.parameters.get(k).map(|v| format!("{k} = {}", g(*v))))
            .collect();
        let [p, aic, bic, ho] = c.cells();
        let _ = writeln!(
            s,
            "| {} | {:.1} | {} | {p} | {aic} | {bic} | {ho} | {} | {} |",
            c.effect,
            c.screening.statistic,
            f1(c.lr),
            params.join(", "),
            c.note
        );
    }
    let _ = writeln!(s, "\n{}", st.decision);
}
