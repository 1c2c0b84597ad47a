//! The residual gate: each threshold's RMS against its limit, the one-line summaries, and
//! the suggested threshold block `ehva run` prints from the RMS values it measured.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use super::exec::Outcome;
use super::spec::{Study, Threshold};

/// One threshold evaluated.
#[derive(Debug, Clone, Serialize)]
pub struct GateResult {
    pub stage: String,
    pub run: String,
    pub channel: String,
    /// RMS (SI) at the stored measurement.
    pub measured_rms: f64,
    pub margin: f64,
    pub limit: f64,
    /// RMS now (`None`: the run could not be simulated at the estimate).
    pub rms: Option<f64>,
    pub pass: bool,
}

impl GateResult {
    /// The line `ehva check` prints (names study, stage, run, channel, margin).
    pub fn line(&self, study: &str) -> String {
        let what = format!(
            "{study}: stage {}, run {}, channel {}",
            self.stage, self.run, self.channel
        );
        let basis = format!(
            "limit {:.4e} = measured {:.4e} + margin {} %",
            self.limit,
            self.measured_rms,
            pct(self.margin)
        );
        match self.rms {
            None => {
                format!("FAIL {what}: the run could not be simulated at the estimate ({basis})")
            }
            Some(r) if self.pass => format!(
                "ok   {what}: RMS {r:.4e} within {basis} ({} % below the limit)",
                pct(1.0 - r / self.limit)
            ),
            Some(r) => format!(
                "FAIL {what}: RMS {r:.4e} exceeds the {basis}, by {} % of the limit",
                pct(r / self.limit - 1.0)
            ),
        }
    }
}

fn pct(x: f64) -> String {
    let v = 100.0 * x;
    if (v - v.round()).abs() < 1e-9 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

fn rms_of(outcomes: &[(String, Outcome)], t: &Threshold) -> Option<f64> {
    let (_, o) = outcomes.iter().find(|(id, _)| *id == t.stage)?;
    let Outcome::Fit(f) = o else { return None };
    let run = f.fit.runs.get(&t.run)?;
    if run.error.is_some() {
        return None;
    }
    run.channels
        .get(&t.channel)
        .map(|c| c.rms)
        .filter(|r| r.is_finite())
}

/// Every threshold of `study` against the outcomes of its stages.
pub fn evaluate(study: &Study, outcomes: &[(String, Outcome)]) -> Vec<GateResult> {
    study
        .thresholds
        .iter()
        .map(|t| {
            let rms = rms_of(outcomes, t);
            GateResult {
                stage: t.stage.clone(),
                run: t.run.clone(),
                channel: t.channel.clone(),
                measured_rms: t.measured_rms,
                margin: t.margin,
                limit: t.limit,
                rms,
                pass: rms.is_some_and(|r| r <= t.limit),
            }
        })
        .collect()
}

/// 4 significant digits, as written into study files.
fn sig4(v: f64) -> f64 {
    format!("{v:.3e}").parse().unwrap_or(v)
}

/// A suggested threshold: the RMS measured now, the margin, the limit.
#[derive(Debug, Clone, Serialize)]
pub struct Suggestion {
    pub stage: String,
    pub run: String,
    pub channel: String,
    pub measured_rms: f64,
    pub margin: f64,
    pub limit: f64,
}

/// Suggested thresholds for every run and channel of every fit stage: the existing
/// threshold's margin where there is one, else the study's `margin`.
pub fn suggestions(study: &Study, outcomes: &[(String, Outcome)]) -> Vec<Suggestion> {
    let margins: BTreeMap<(&str, &str, &str), f64> = study
        .thresholds
        .iter()
        .map(|t| {
            (
                (t.stage.as_str(), t.run.as_str(), t.channel.as_str()),
                t.margin,
            )
        })
        .collect();
    let mut out = Vec::new();
    for (id, o) in outcomes {
        let Outcome::Fit(f) = o else { continue };
        for (run, rr) in &f.fit.runs {
            if rr.error.is_some() {
                continue;
            }
            for (ch, c) in &rr.channels {
                if !(c.rms.is_finite() && c.rms > 0.0) {
                    continue;
                }
                let margin = margins
                    .get(&(id.as_str(), run.as_str(), ch.as_str()))
                    .copied()
                    .unwrap_or(study.margin);
                let measured = sig4(c.rms);
                out.push(Suggestion {
                    stage: id.clone(),
                    run: run.clone(),
                    channel: ch.clone(),
                    measured_rms: measured,
                    margin,
                    limit: sig4(measured * (1.0 + margin)),
                });
            }
        }
    }
    out
}

/// The `[[threshold]]` block to paste into the study file.
pub fn suggestion_block(study: &Study, s: &[Suggestion]) -> String {
    let mut out = String::new();
    if s.is_empty() {
        return out;
    }
    let _ = writeln!(
        out,
        "# Residual thresholds from the RMS values this run measured (limit = measured_rms * (1 + margin)).\n# To gate them, paste into {} in place of its threshold tables.\n",
        study.file.display()
    );
    for t in s {
        let _ = writeln!(
            out,
            "[[threshold]]\nstage = \"{}\"\nrun = \"{}\"\nchannel = \"{}\"\nmeasured_rms = {:.3e}\nmargin = {}\nlimit = {:.3e}\n",
            t.stage, t.run, t.channel, t.measured_rms, t.margin, t.limit
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn block_parses_back_as_valid_thresholds() {
        let study = super::super::spec::parse(
            "format = \"ehva-study/1\"\ntitle = \"t\"\n[[stage]]\nid = \"valve\"\nkind = \"fit\"\ndataset = \"d\"\n",
            Path::new("s.toml"),
        )
        .unwrap();
        let s = vec![Suggestion {
            stage: "valve".into(),
            run: "PA_2MPa".into(),
            channel: "q_m3s".into(),
            measured_rms: sig4(5.78123e-7),
            margin: 0.1,
            limit: sig4(sig4(5.78123e-7) * 1.1),
        }];
        let text = format!(
            "format = \"ehva-study/1\"\ntitle = \"t\"\n[[stage]]\nid = \"valve\"\nkind = \"fit\"\ndataset = \"d\"\n{}",
            suggestion_block(&study, &s)
        );
        let back = super::super::spec::parse(&text, Path::new("s.toml")).unwrap();
        assert_eq!(back.thresholds.len(), 1);
        assert_eq!(back.thresholds[0].measured_rms, 5.781e-7);
        assert_eq!(back.thresholds[0].limit, 6.359e-7);
    }

    #[test]
    fn lines_name_study_run_channel_and_margin() {
        let g = GateResult {
            stage: "valve".into(),
            run: "PA_2MPa".into(),
            channel: "q_m3s".into(),
            measured_rms: 5.0e-7,
            margin: 0.1,
            limit: 5.5e-7,
            rms: Some(6.05e-7),
            pass: false,
        };
        let l = g.line("seed000-fig6");
        assert!(
            l.starts_with("FAIL seed000-fig6: stage valve, run PA_2MPa, channel q_m3s"),
            "{l}"
        );
        assert!(l.contains("margin 10 %") && l.contains("by 10 %"), "{l}");
        let ok = GateResult {
            rms: Some(5.0e-7),
            pass: true,
            ..g
        };
        assert!(ok.line("s").starts_with("ok   s:"));
    }
}
