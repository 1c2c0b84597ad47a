//! Progress on stderr: a redrawn bar on a terminal, a few plain lines otherwise (CI logs).
//! [`Reporter`] shows the progress of the work in `ehva-study`.

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use ehva_estimate::{Phase, Progress as EstProgress};
use ehva_model::datafit;

pub struct Progress {
    label: String,
    total: usize,
    done: AtomicUsize,
    tty: bool,
    start: Instant,
    last_line: Mutex<(Instant, usize)>,
    quiet: bool,
}

impl Progress {
    pub fn new(label: &str, total: usize, quiet: bool) -> Self {
        let p = Progress {
            label: label.to_string(),
            total: total.max(1),
            done: AtomicUsize::new(0),
            tty: std::io::stderr().is_terminal(),
            start: Instant::now(),
            last_line: Mutex::new((Instant::now(), 0)),
            quiet,
        };
        p.draw(0);
        p
    }

    /// Marks `n` more units done.
    pub fn inc(&self, n: usize) {
        let d = self.done.fetch_add(n, Ordering::Relaxed) + n;
        self.draw(d.min(self.total));
    }

    /// Sets a new total (work discovered on the way) without resetting what is done.
    pub fn set_message(&self, msg: &str) {
        if self.quiet || !self.tty {
            return;
        }
        let mut e = std::io::stderr().lock();
        let _ = write!(e, "\r\x1b[2K{}: {msg}", self.label);
        let _ = e.flush();
    }

    fn draw(&self, done: usize) {
        if self.quiet {
            return;
        }
        let mut e = std::io::stderr().lock();
        let elapsed = self.start.elapsed().as_secs_f64();
        let eta = eta_text(elapsed, done, self.total);
        if self.tty {
            let width = 30;
            let filled = width * done / self.total;
            let _ = write!(
                e,
                "\r\x1b[2K{} [{}{}] {}/{} {:.1}s{eta}",
                self.label,
                "=".repeat(filled),
                " ".repeat(width - filled),
                done,
                self.total,
                elapsed
            );
            let _ = e.flush();
        } else {
            // Plain lines at most every 5 s, plus start and end.
            let mut last = self.last_line.lock().unwrap_or_else(|p| p.into_inner());
            let due = last.0.elapsed().as_secs_f64() > 5.0;
            if done == 0 || done == self.total || (due && done != last.1) {
                let _ = writeln!(
                    e,
                    "{}: {}/{} ({:.1}s{eta})",
                    self.label, done, self.total, elapsed
                );
                *last = (Instant::now(), done);
            }
        }
    }

    pub fn finish(&self) {
        if !self.quiet && self.tty {
            let mut e = std::io::stderr().lock();
            let _ = writeln!(e);
        }
    }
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

/// Progress bars per phase of the estimation core (one line per phase off a terminal).
pub struct PhaseBars {
    quiet: bool,
    label: String,
    state: Mutex<Option<(Phase, usize, usize, Progress)>>,
}

impl PhaseBars {
    pub fn new(label: &str, quiet: bool) -> Self {
        PhaseBars {
            quiet,
            label: label.to_string(),
            state: Mutex::new(None),
        }
    }

    pub fn update(&self, p: EstProgress) {
        let mut st = self.state.lock().unwrap_or_else(|e| e.into_inner());
        let same = matches!(&*st, Some((ph, total, _, _)) if *ph == p.phase && *total == p.total);
        if !same {
            if let Some((_, _, _, bar)) = st.take() {
                bar.finish();
            }
            let label = format!("{}: {}", self.label, datafit::phase_label(p.phase));
            *st = Some((
                p.phase,
                p.total,
                0,
                Progress::new(&label, p.total, self.quiet),
            ));
        }
        if let Some((_, _, done, bar)) = &mut *st {
            if p.done > *done {
                bar.inc(p.done - *done);
                *done = p.done;
            }
        }
    }

    pub fn finish(&self) {
        let mut st = self.state.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, _, _, bar)) = st.take() {
            bar.finish();
        }
    }
}

/// The progress of `ehva-study`'s work on stderr: its lines as they come, each fit's
/// phases as bars (nothing at all when quiet).
pub struct Reporter {
    quiet: bool,
    bars: Mutex<BTreeMap<String, PhaseBars>>,
}

impl Reporter {
    pub fn new(quiet: bool) -> Self {
        Reporter {
            quiet,
            bars: Mutex::new(BTreeMap::new()),
        }
    }
}

impl ehva_study::Progress for Reporter {
    fn line(&self, text: &str) {
        if !self.quiet {
            eprintln!("{text}");
        }
    }

    fn fit(&self, label: &str, p: EstProgress) {
        let mut bars = self.bars.lock().unwrap_or_else(|e| e.into_inner());
        bars.entry(label.to_string())
            .or_insert_with(|| PhaseBars::new(label, self.quiet))
            .update(p);
    }

    fn fit_done(&self, label: &str) {
        let mut bars = self.bars.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(b) = bars.remove(label) {
            b.finish();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::eta_text;

    #[test]
    fn eta_from_the_mean_rate_and_only_while_work_remains() {
        assert_eq!(eta_text(3.0, 1, 4), ", about 9 s left");
        assert_eq!(eta_text(3.0, 0, 4), "");
        assert_eq!(eta_text(3.0, 4, 4), "");
    }
}
