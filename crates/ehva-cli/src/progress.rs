//! Progress on stderr, never on stdout.
//!
//! On a terminal: a live bar per stage (indicatif) with its label, position/total, elapsed
//! time and time left, a spinner where the total is unknown; a finished stage leaves one line
//! with its time. Off a terminal (CI logs, pipes, tests): plain lines, a stage's start and end
//! and between them at most one line per 5 s and 10 % of the work, no carriage returns.
//! Quiet: nothing. [`Reporter`] shows the work of `ehva-study` (its lines, each fit's phases),
//! [`DiagnoseLog`] the steps of a diagnosis.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use ehva_estimate::{Phase, Progress as EstProgress};
use indicatif::style::ProgressTracker;
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};

/// Plain lines between a stage's start and end come at most this often...
const PLAIN_EVERY: Duration = Duration::from_secs(5);
/// ...and only after this share of a counted stage's work (1/10).
const PLAIN_SHARE_DENOM: usize = 10;
/// How often a live bar redraws on its own (elapsed time moves while a unit runs).
const TICK: Duration = Duration::from_millis(200);

/// Where progress goes: bars, plain lines or nowhere (cheap to clone, shared by stages).
#[derive(Clone)]
pub struct Screen(Arc<Out>);

enum Out {
    Quiet,
    Plain,
    Term(MultiProgress),
}

impl Screen {
    /// Bars when stderr is a terminal, plain lines otherwise, nothing when `quiet`.
    pub fn new(quiet: bool) -> Self {
        if quiet {
            Screen::with(false, true)
        } else {
            Screen::with(std::io::stderr().is_terminal(), false)
        }
    }

    fn with(terminal: bool, quiet: bool) -> Self {
        Screen(Arc::new(match (quiet, terminal) {
            (true, _) => Out::Quiet,
            (false, false) => Out::Plain,
            (false, true) => {
                Out::Term(MultiProgress::with_draw_target(ProgressDrawTarget::stderr()))
            }
        }))
    }

    /// One line of text (above the live bars on a terminal).
    pub fn line(&self, text: &str) {
        match &*self.0 {
            Out::Quiet => {}
            Out::Plain => eprintln!("{text}"),
            Out::Term(m) => {
                if m.println(text).is_err() {
                    eprintln!("{text}");
                }
            }
        }
    }

    /// A stage of `total` units, begun now (`total` 0: unknown, a spinner; 1: a single unit,
    /// also a spinner). Counted stages end by themselves when all their units are done.
    pub fn stage(&self, label: &str, total: usize) -> Stage {
        let kind = match &*self.0 {
            Out::Quiet => Kind::Quiet,
            Out::Plain => {
                eprintln!("{}", start_text(label, total));
                Kind::Plain(Mutex::new(Plain {
                    last_at: Instant::now(),
                    last_done: 0,
                }))
            }
            Out::Term(m) => Kind::Bar(live_bar(m, label, total), m.clone()),
        };
        Stage {
            label: label.to_string(),
            total,
            start: Instant::now(),
            done: Mutex::new(0),
            finished: AtomicBool::new(false),
            kind,
        }
    }

    /// A spinner under the lines on a terminal that shows `label`, the time since now, the
    /// message set on it and the time since `since` (reset with each message); none
    /// elsewhere.
    fn spinner(&self, label: &str, since: &Since) -> Option<ProgressBar> {
        match &*self.0 {
            Out::Term(m) => {
                let pb = m.add(ProgressBar::new_spinner());
                let st = style("{spinner} {prefix} {took}: {msg} ({since} so far)", None);
                pb.set_style(st.with_key("since", since.clone()));
                pb.set_prefix(label.to_string());
                pb.enable_steady_tick(TICK);
                Some(pb)
            }
            _ => None,
        }
    }
}

/// The time since a moment that can be moved (a bar key: `{since}`).
#[derive(Clone)]
struct Since(Arc<Mutex<Instant>>);

impl Since {
    fn now() -> Self {
        Since(Arc::new(Mutex::new(Instant::now())))
    }

    fn restart(&self) {
        *lock(&self.0) = Instant::now();
    }
}

impl ProgressTracker for Since {
    fn clone_box(&self) -> Box<dyn ProgressTracker> {
        Box::new(self.clone())
    }

    fn tick(&mut self, _: &ProgressState, _: Instant) {}

    fn reset(&mut self, _: &ProgressState, _: Instant) {}

    fn write(&self, _: &ProgressState, w: &mut dyn fmt::Write) {
        let _ = w.write_str(&secs(lock(&self.0).elapsed()));
    }
}

/// The bar of a stage on a terminal.
fn live_bar(m: &MultiProgress, label: &str, total: usize) -> ProgressBar {
    let pb = if total > 1 {
        let pb = m.add(ProgressBar::new(total as u64));
        pb.set_style(style(
            "{prefix} [{bar:30}] {pos}/{len} {took}{left}",
            Some("=> "),
        ));
        pb
    } else {
        let pb = m.add(ProgressBar::new_spinner());
        pb.set_style(style("{spinner} {prefix} {took}{count}", None));
        pb
    };
    pb.set_prefix(label.to_string());
    pb.enable_steady_tick(TICK);
    pb
}

/// A bar style with the custom keys `took` (elapsed, `12.3 s`), `left` (`, about N s left`
/// from the mean rate, as the plain lines say it) and `count` (` (N)` once units are done).
fn style(template: &str, chars: Option<&str>) -> ProgressStyle {
    let s = ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar());
    let s = match chars {
        Some(c) => s.progress_chars(c),
        None => s,
    };
    s.with_key("took", took_key)
        .with_key("left", left_key)
        .with_key("count", count_key)
}

fn took_key(s: &ProgressState, w: &mut dyn fmt::Write) {
    let _ = w.write_str(&secs(s.elapsed()));
}

fn left_key(s: &ProgressState, w: &mut dyn fmt::Write) {
    let total = s.len().unwrap_or(0) as usize;
    let _ = w.write_str(&eta_text(
        s.elapsed().as_secs_f64(),
        s.pos() as usize,
        total,
    ));
}

fn count_key(s: &ProgressState, w: &mut dyn fmt::Write) {
    if s.pos() > 0 {
        let _ = write!(w, " ({})", s.pos());
    }
}

/// One stage of the work: `set`/`inc` from any thread, `finish` once (later calls do nothing).
pub struct Stage {
    label: String,
    total: usize,
    start: Instant,
    done: Mutex<usize>,
    finished: AtomicBool,
    kind: Kind,
}

enum Kind {
    Quiet,
    Plain(Mutex<Plain>),
    Bar(ProgressBar, MultiProgress),
}

/// When the last plain line was written and how far the stage was then.
struct Plain {
    last_at: Instant,
    last_done: usize,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Stage {
    /// Marks `n` more units done.
    pub fn inc(&self, n: usize) {
        self.advance(|d| d + n);
    }

    /// `done` units are done (a late report, lower than one seen, changes nothing).
    pub fn set(&self, done: usize) {
        self.advance(|d| d.max(done));
    }

    fn advance(&self, to: impl FnOnce(usize) -> usize) {
        if self.is_finished() {
            return;
        }
        let done = {
            let mut d = lock(&self.done);
            let new = to(*d);
            if new <= *d {
                return;
            }
            *d = new;
            new
        };
        match &self.kind {
            Kind::Quiet => {}
            Kind::Plain(p) => {
                let mut p = lock(p);
                if plain_due(p.last_at.elapsed(), p.last_done, done, self.total) {
                    eprintln!("{}", self.progress_text(done));
                    *p = Plain {
                        last_at: Instant::now(),
                        last_done: done,
                    };
                }
            }
            Kind::Bar(pb, _) => pb.set_position(done as u64),
        }
        if self.total > 0 && done >= self.total {
            self.finish();
        }
    }

    pub fn is_finished(&self) -> bool {
        self.finished.load(Ordering::Relaxed)
    }

    /// Ends the stage: one line with what was done and the stage's time.
    pub fn finish(&self) {
        if self.finished.swap(true, Ordering::Relaxed) {
            return;
        }
        let done = *lock(&self.done);
        let text = format!(
            "{}: {}",
            self.label,
            end_text(done, self.total, self.start.elapsed())
        );
        match &self.kind {
            Kind::Quiet => {}
            Kind::Plain(_) => eprintln!("{text}"),
            Kind::Bar(pb, m) => {
                pb.finish_and_clear();
                m.remove(pb);
                if m.println(&text).is_err() {
                    eprintln!("{text}");
                }
            }
        }
    }

    fn progress_text(&self, done: usize) -> String {
        let elapsed = self.start.elapsed();
        if self.total > 1 {
            format!(
                "{}: {done}/{} ({}{})",
                self.label,
                self.total,
                secs(elapsed),
                eta_text(elapsed.as_secs_f64(), done, self.total)
            )
        } else {
            format!("{}: {done} ({})", self.label, secs(elapsed))
        }
    }
}

/// `12.3 s`.
fn secs(d: Duration) -> String {
    format!("{:.1} s", d.as_secs_f64())
}

/// The plain line that opens a stage.
fn start_text(label: &str, total: usize) -> String {
    if total > 1 {
        format!("{label}: 0/{total}")
    } else {
        format!("{label} ...")
    }
}

/// What a finished stage did and how long it took.
fn end_text(done: usize, total: usize, took: Duration) -> String {
    let t = secs(took);
    match (total, done) {
        (2.., _) => format!("{done}/{total} in {t}"),
        (0, 2..) => format!("{done} in {t}"),
        _ => format!("done in {t}"),
    }
}

/// Whether a plain line between start and end is due: new work done, `PLAIN_EVERY` since the
/// last line and, for a counted stage, a tenth of the work since then.
fn plain_due(since_last: Duration, last_done: usize, done: usize, total: usize) -> bool {
    if done <= last_done || since_last < PLAIN_EVERY || (total > 0 && done >= total) {
        return false;
    }
    total <= 1 || (done - last_done) * PLAIN_SHARE_DENOM >= total
}

/// `", about N s left"` once some work is done and some remains (the mean rate so far);
/// empty otherwise.
fn eta_text(elapsed_s: f64, done: usize, total: usize) -> String {
    if done == 0 || done >= total {
        return String::new();
    }
    let left = elapsed_s / done as f64 * (total - done) as f64;
    format!(", about {left:.0} s left")
}

/// What a phase of the estimation core is doing, as a stage's name.
#[allow(unreachable_patterns)] // phases added to the core show by their own name
fn phase_label(p: Phase) -> String {
    match p {
        Phase::LocalFit => "LM iterations from the start values".to_string(),
        Phase::Screening => "multi-start screening, LM iterations".to_string(),
        Phase::MultiStart => "multi-start LM iterations".to_string(),
        Phase::Profile => "profile likelihoods, parameters".to_string(),
        other => words(&format!("{other:?}")),
    }
}

/// `"MultiStartScreen"` -> `"multi start screen"` (`LM` kept as a word).
fn words(camel: &str) -> String {
    let mut out = String::new();
    let chars: Vec<char> = camel.chars().collect();
    for (i, &c) in chars.iter().enumerate() {
        let upper = c.is_uppercase();
        let prev_lower = i > 0 && !chars[i - 1].is_uppercase();
        let next_lower = chars.get(i + 1).is_some_and(|n| n.is_lowercase());
        let prev_upper = i > 0 && chars[i - 1].is_uppercase();
        if i > 0 && upper && (prev_lower || (prev_upper && next_lower)) {
            out.push(' ');
        }
        out.push(c);
    }
    out.split(' ')
        .map(|w| {
            if w.len() > 1 && w.chars().all(|c| c.is_uppercase()) {
                w.to_string()
            } else {
                w.to_lowercase()
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// The stages of one fit, one per phase of the estimation core (and per total: a phase that
/// runs again with other work is a new stage).
pub struct PhaseBars {
    screen: Screen,
    label: String,
    state: Mutex<Phases>,
}

#[derive(Default)]
struct Phases {
    live: BTreeMap<(String, usize), Stage>,
    /// Finished stages: late reports of theirs are dropped, a new start (done 0) reopens.
    finished: BTreeSet<(String, usize)>,
}

impl PhaseBars {
    pub fn new(label: &str, screen: Screen) -> Self {
        PhaseBars {
            screen,
            label: label.to_string(),
            state: Mutex::new(Phases::default()),
        }
    }

    pub fn update(&self, p: EstProgress) {
        let name = phase_label(p.phase);
        let key = (name.clone(), p.total);
        let mut st = lock(&self.state);
        if p.done == 0 {
            st.finished.remove(&key);
        }
        if st.finished.contains(&key) {
            return;
        }
        if !st.live.contains_key(&key) {
            // a counted stage begins: the spinners of other phases and an earlier total of
            // this phase are over
            let over: Vec<(String, usize)> = st
                .live
                .keys()
                .filter(|(n, t)| *n == name || (p.total > 0 && *t == 0))
                .cloned()
                .collect();
            for k in over {
                if let Some(s) = st.live.remove(&k) {
                    s.finish();
                }
                st.finished.insert(k);
            }
            let label = format!("{}: {name}", self.label);
            let stage = self.screen.stage(&label, p.total);
            st.live.insert(key.clone(), stage);
        }
        let ended = st.live.get(&key).is_some_and(|s| {
            s.set(p.done);
            s.is_finished()
        });
        if ended {
            st.live.remove(&key);
            st.finished.insert(key);
        }
    }

    pub fn finish(&self) {
        let mut st = lock(&self.state);
        for (_, s) in std::mem::take(&mut st.live) {
            s.finish();
        }
    }
}

/// The progress of `ehva-study`'s work on stderr: its lines as they come, each fit's
/// phases as stages (nothing at all when quiet).
pub struct Reporter {
    screen: Screen,
    bars: Mutex<BTreeMap<String, PhaseBars>>,
}

impl Reporter {
    pub fn new(quiet: bool) -> Self {
        Reporter {
            screen: Screen::new(quiet),
            bars: Mutex::new(BTreeMap::new()),
        }
    }
}

impl ehva_study::Progress for Reporter {
    fn line(&self, text: &str) {
        self.screen.line(text);
    }

    fn fit(&self, label: &str, p: EstProgress) {
        let mut bars = lock(&self.bars);
        bars.entry(label.to_string())
            .or_insert_with(|| PhaseBars::new(label, self.screen.clone()))
            .update(p);
    }

    fn fit_done(&self, label: &str) {
        let b = lock(&self.bars).remove(label);
        if let Some(b) = b {
            b.finish();
        }
    }
}

/// A diagnosis's steps: each message a line with the time it began (`diagnose [  0.7 s]
/// step 1: screening 7 effects`); on a terminal also a spinner under them with the total time
/// and the latest step (refits run in parallel, so a step's own time is not its line's).
pub struct DiagnoseLog {
    screen: Screen,
    t0: Instant,
    step: Since,
    spinner: Option<ProgressBar>,
}

impl DiagnoseLog {
    pub fn new(quiet: bool) -> Self {
        let screen = Screen::new(quiet);
        let step = Since::now();
        let spinner = screen.spinner("diagnose", &step);
        DiagnoseLog {
            screen,
            t0: Instant::now(),
            step,
            spinner,
        }
    }

    pub fn message(&self, m: &str) {
        self.screen.line(&format!(
            "diagnose [{:6.1} s] {m}",
            self.t0.elapsed().as_secs_f64()
        ));
        if let Some(s) = &self.spinner {
            self.step.restart();
            s.set_message(m.to_string());
        }
    }

    pub fn finish(&self) {
        if let Some(s) = &self.spinner {
            s.finish_and_clear();
        }
    }
}

impl Drop for DiagnoseLog {
    fn drop(&mut self) {
        self.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eta_from_the_mean_rate_and_only_while_work_remains() {
        assert_eq!(eta_text(3.0, 1, 4), ", about 9 s left");
        assert_eq!(eta_text(3.0, 0, 4), "");
        assert_eq!(eta_text(3.0, 4, 4), "");
    }

    #[test]
    fn plain_lines_between_start_and_end_are_few() {
        let s = Duration::from_secs;
        // counted: 5 s and a tenth of the work since the last line
        assert!(plain_due(s(6), 0, 2, 20));
        assert!(!plain_due(s(6), 0, 1, 20), "under a tenth");
        assert!(!plain_due(s(4), 0, 10, 20), "under 5 s");
        assert!(!plain_due(s(60), 3, 3, 20), "nothing new");
        assert!(!plain_due(s(60), 3, 20, 20), "the end has its own line");
        // unknown total: by time alone
        assert!(plain_due(s(6), 0, 1, 0));
        assert!(!plain_due(s(2), 0, 9, 0));
    }

    #[test]
    fn stage_lines_name_the_stage_once() {
        let t = Duration::from_millis(17_040);
        assert_eq!(
            start_text("fit: multi-start LM runs", 3),
            "fit: multi-start LM runs: 0/3"
        );
        assert_eq!(
            start_text("fit: LM fit from the start values", 1),
            "fit: LM fit from the start values ..."
        );
        assert_eq!(end_text(3, 3, t), "3/3 in 17.0 s");
        assert_eq!(end_text(1, 1, t), "done in 17.0 s");
        assert_eq!(end_text(42, 0, t), "42 in 17.0 s");
        assert_eq!(end_text(0, 0, t), "done in 17.0 s");
    }

    #[test]
    fn phases_say_what_is_done_and_new_ones_read_as_words() {
        assert_eq!(phase_label(Phase::MultiStart), "multi-start LM iterations");
        assert_eq!(
            phase_label(Phase::Profile),
            "profile likelihoods, parameters"
        );
        assert!(!phase_label(Phase::LocalFit).contains("fit:"));
        assert_eq!(words("LmIterations"), "lm iterations");
        assert_eq!(words("MultiStartScreen"), "multi start screen");
        assert_eq!(words("LMIterations"), "LM iterations");
    }

    #[test]
    fn a_fit_opens_one_stage_per_phase_and_ignores_late_reports() {
        let bars = PhaseBars::new("fit", Screen::with(false, true));
        let up = |phase, done, total| bars.update(EstProgress { phase, done, total });
        up(Phase::MultiStart, 0, 3);
        up(Phase::MultiStart, 3, 3);
        up(Phase::MultiStart, 2, 3); // out of order from another thread
        {
            let st = lock(&bars.state);
            assert!(st.live.is_empty(), "ended with its last unit");
            assert_eq!(st.finished.len(), 1);
        }
        up(Phase::Profile, 0, 5);
        up(Phase::Profile, 1, 5);
        {
            let st = lock(&bars.state);
            let keys: Vec<_> = st.live.keys().cloned().collect();
            assert_eq!(keys, vec![(phase_label(Phase::Profile), 5)]);
            assert_eq!(*lock(&st.live[&keys[0]].done), 1);
        }
        // a second fit (two-stage weights) runs multi-start again: a new stage
        up(Phase::MultiStart, 0, 3);
        assert_eq!(lock(&bars.state).live.len(), 2);
        bars.finish();
        assert!(lock(&bars.state).live.is_empty());
    }

    #[test]
    fn a_counted_stage_ends_a_spinner_of_another_phase() {
        let bars = PhaseBars::new("fit", Screen::with(false, true));
        let up = |phase, done, total| bars.update(EstProgress { phase, done, total });
        up(Phase::LocalFit, 0, 0);
        up(Phase::LocalFit, 7, 0);
        up(Phase::Profile, 0, 2);
        let st = lock(&bars.state);
        assert_eq!(st.live.len(), 1);
        assert!(st.finished.contains(&(phase_label(Phase::LocalFit), 0)));
    }
}
