//! Progress on stderr: a redrawn bar on a terminal, a few plain lines otherwise (CI logs).

use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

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
        if self.tty {
            let width = 30;
            let filled = width * done / self.total;
            let _ = write!(
                e,
                "\r\x1b[2K{} [{}{}] {}/{} {:.1}s",
                self.label,
                "=".repeat(filled),
                " ".repeat(width - filled),
                done,
                self.total,
                self.start.elapsed().as_secs_f64()
            );
            let _ = e.flush();
        } else {
            // Plain lines at most every 5 s, plus start and end.
            let mut last = self.last_line.lock().unwrap_or_else(|p| p.into_inner());
            let due = last.0.elapsed().as_secs_f64() > 5.0;
            if done == 0 || done == self.total || (due && done != last.1) {
                let _ = writeln!(
                    e,
                    "{}: {}/{} ({:.1}s)",
                    self.label,
                    done,
                    self.total,
                    self.start.elapsed().as_secs_f64()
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
