//! The command a bench can play: a zero-order hold whose switches lie on the dataset's sample
//! grid (the bench's DAC rate), written with a row 1 us before each switch at the old level so
//! that a reader interpolating linearly between rows sees the same signal.

use serde::Serialize;

/// Time before a switch at which the old level is written again [s].
pub const PRE_SWITCH_S: f64 = 1e-6;
/// Resolution of a commanded level [V] (a 16-bit DAC over +-10 V is 0.3 mV; 1 mV keeps the
/// written numbers short and the search deterministic in the last digit).
pub const LEVEL_RESOLUTION_V: f64 = 1e-3;

/// One phase of the closing command: `level_v` for `samples` sample intervals.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Step {
    pub samples: usize,
    pub level_v: f64,
}

/// The closing command from the closing edge on: the steps in order, then `hold_v` to the end.
/// Mode A and B are the one-level commands (no steps).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClosingCommand {
    pub steps: Vec<Step>,
    pub hold_v: f64,
}

impl ClosingCommand {
    /// A single level from the closing edge on (the recorded modes A and B).
    pub fn constant(level_v: f64) -> Self {
        ClosingCommand {
            steps: Vec::new(),
            hold_v: level_v,
        }
    }

    /// The switches as (samples after the closing edge, level that starts there); steps of
    /// zero samples are skipped and equal neighbours merged.
    pub fn switch_offsets(&self) -> Vec<(usize, f64)> {
        let mut out: Vec<(usize, f64)> = Vec::new();
        let mut k = 0usize;
        let levels = self
            .steps
            .iter()
            .filter(|s| s.samples > 0)
            .map(|s| (s.samples, s.level_v))
            .chain(std::iter::once((0, self.hold_v)));
        for (n, level) in levels {
            if out.last().is_none_or(|l| l.1 != level) {
                out.push((k, level));
            }
            k += n;
        }
        out
    }
}

/// A zero-order-hold signal: breakpoints `(t_s, level)`, each level held to the next.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Zoh {
    pub points: Vec<(f64, f64)>,
}

impl Zoh {
    /// The level at `t` (the first level before the first breakpoint).
    pub fn value_at(&self, t: f64) -> f64 {
        let n = self.points.partition_point(|p| p.0 <= t);
        self.points[n.saturating_sub(1)].1
    }

    /// Rows `(t_s, u_V)` on `grid` (increasing), plus a row [`PRE_SWITCH_S`] before every
    /// switch inside the grid, at the old level.
    pub fn rows(&self, grid: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let mut t = Vec::with_capacity(grid.len() + 2 * self.points.len());
        let mut u = Vec::with_capacity(t.capacity());
        let mut next = 1; // the next switch to mark
        for &g in grid {
            while next < self.points.len() && self.points[next].0 <= g + 1e-12 {
                let ts = self.points[next].0;
                let before = ts - PRE_SWITCH_S;
                if t.last().is_none_or(|&l| before > l) && before >= grid[0] {
                    t.push(before);
                    u.push(self.points[next - 1].1);
                }
                next += 1;
            }
            t.push(g);
            u.push(self.value_at(g + 1e-12));
        }
        (t, u)
    }
}

/// The breakpoints of a sampled input: a new level starts at the first sample that has it.
/// Samples within `1e-9` of the span of the previous level count as equal.
pub fn breakpoints_of(t: &[f64], u: &[f64]) -> Vec<(f64, f64)> {
    let span = u.iter().fold(0.0f64, |a, v| a.max(v.abs())).max(1.0);
    let mut out: Vec<(f64, f64)> = Vec::new();
    for (&ti, &ui) in t.iter().zip(u) {
        if out.last().is_none_or(|l| (l.1 - ui).abs() > 1e-9 * span) {
            out.push((ti, ui));
        }
    }
    out
}

/// Rounds a level to [`LEVEL_RESOLUTION_V`].
pub fn quantise_level(v: f64) -> f64 {
    let q = (v / LEVEL_RESOLUTION_V).round() * LEVEL_RESOLUTION_V;
    // avoid writing -0
    if q == 0.0 {
        0.0
    } else {
        (q * 1e6).round() / 1e6
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn switches_skip_empty_steps_and_merge_equal_levels() {
        let c = ClosingCommand {
            steps: vec![
                Step {
                    samples: 10,
                    level_v: -10.0,
                },
                Step {
                    samples: 0,
                    level_v: 3.0,
                },
                Step {
                    samples: 5,
                    level_v: -1.0,
                },
            ],
            hold_v: -1.0,
        };
        assert_eq!(c.switch_offsets(), vec![(0, -10.0), (10, -1.0)]);
        assert_eq!(
            ClosingCommand::constant(-1.2).switch_offsets(),
            vec![(0, -1.2)]
        );
    }

    #[test]
    fn rows_carry_the_old_level_one_microsecond_before_each_switch() {
        let z = Zoh {
            points: vec![(0.0, 0.0), (2e-5, 10.0), (6e-5, -2.0)],
        };
        let grid: Vec<f64> = (0..5).map(|k| k as f64 * 2e-5).collect();
        let (t, u) = z.rows(&grid);
        let want_t = [0.0, 1.9e-5, 2e-5, 4e-5, 5.9e-5, 6e-5, 8e-5];
        let want_u = [0.0, 0.0, 10.0, 10.0, 10.0, -2.0, -2.0];
        assert_eq!(t.len(), want_t.len());
        for k in 0..t.len() {
            assert!((t[k] - want_t[k]).abs() < 1e-15, "{t:?}");
            assert_eq!(u[k], want_u[k]);
        }
        // linear interpolation between the rows reproduces the hold everywhere but in the
        // 1 us before a switch
        assert_eq!(
            breakpoints_of(&grid, &[0.0, 10.0, 10.0, -2.0, -2.0]).len(),
            3
        );
    }
}
