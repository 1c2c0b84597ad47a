//! Profile likelihood: step one parameter away from the optimum (internal space), re-optimise
//! all others (warm-started LM), until the profiled cost rises by the threshold.
//!
//! Grid, in the distance `t` from the optimum (internal units). The profile is judged on the
//! signed root `f = sqrt(dS) - sqrt(threshold)`, linear in `t` for a quadratic profile; a
//! point with `|f| <= 0.005 sqrt(threshold)` (`dS` within 1 % of the threshold) is the
//! crossing.
//! * First point: where the local quadratic model of the optimum (the Jacobian's covariance)
//!   puts the crossing, `sqrt(q) se` (`q` the threshold quantile, `se` the inflated Wald
//!   standard error), when the fit gives one; else `h0` (0.1 of the typical scale).
//! * Near the crossing (`dS >= threshold / 4`): a Newton step on `sqrt(dS)` to the threshold,
//!   its slope from the envelope theorem (`dS/dz_j = 2 (J^T r)_j` at the re-optimised point:
//!   one more Jacobian column), else the secant through the last two points (the optimum,
//!   `sqrt(dS) = 0`, first); a nearly quadratic profile so ends in one or two points.
//! * Far from it (a flat profile): `t * sqrt(threshold / dS) * 1.1` (the crossing of a
//!   quadratic through the optimum, overshot), the step limited to between half and twice the
//!   previous one and to 32 first steps.
//! * A bracketed crossing is refined by Illinois regula falsi on `f`.
//!
//! A side ends at its bound (interval open there), at `max_steps` (open, flat), or where the
//! re-optimisation fails.
//!
//! Warm starts follow the profile path: the first point from the optimum moved along the
//! path's tangent `dz_k/dz_j = Cov_kj / Cov_jj` (exact for a quadratic cost), later points
//! by the secant through the last two profiled optima, refinement points by interpolation
//! between the bracket's optima; the predicted start is used only where its cost is below that
//! of the previous optimum with the parameter moved (one extra evaluation). The inner LM
//! stops once a step reduces the cost by less than `1e-3` of the threshold (or the fit's own
//! `ftol`, whichever is looser): the profile needs `S_prof` to a small fraction of the
//! threshold, not to the last digit.

use crate::fd;
use crate::lm::{self, LmOptions};
use crate::params::{ParamSpec, Space};
use crate::problem::{sum_sq, Residuals};
use serde::Serialize;

/// A profile point is the crossing when `|sqrt(dS) - sqrt(threshold)|` is at most this
/// fraction of `sqrt(threshold)` (`dS` within 1 % of the threshold).
const CROSSING_TOL: f64 = 0.005;

/// Profile options.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfileOptions {
    pub enabled: bool,
    pub threshold: Threshold,
    /// Grid steps per side before the side is declared open.
    pub max_steps: usize,
    /// Illinois regula-falsi iterations refining each crossing.
    pub refine_iterations: usize,
}

impl Default for ProfileOptions {
    fn default() -> Self {
        ProfileOptions {
            enabled: true,
            threshold: Threshold::StudentT,
            max_steps: 40,
            refine_iterations: 20,
        }
    }
}

/// The 95 % cut-off of the profiled cost, in units of `kappa s^2`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Threshold {
    /// `chi^2_1(0.95) = 3.841`: exact for known noise.
    ChiSquare,
    /// `t^2_{0.975}(nu) = F_{1,nu}(0.95)` with `nu = n_eff - rank`: accounts for estimating
    /// `s^2` from few effective samples; tends to 3.841 for large `nu`.
    StudentT,
}

/// How one side of a profile ended (external values).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "end", rename_all = "snake_case")]
pub enum ProfileEnd {
    /// The profiled cost crossed the threshold at `value`: a finite interval end.
    Crossed { value: f64 },
    /// The bound was reached with the cost still below the threshold: open.
    Bound { value: f64, delta_cost: f64 },
    /// Step limit reached below the threshold: open (flat profile).
    NotReached { value: f64, delta_cost: f64 },
    /// The re-optimisation could not be evaluated at `value`: open.
    Failed { value: f64, reason: String },
}

impl ProfileEnd {
    pub fn crossed(&self) -> Option<f64> {
        match self {
            ProfileEnd::Crossed { value } => Some(*value),
            _ => None,
        }
    }
}

/// One profiled point: the parameter's external value and `S_profile - S_min`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProfilePoint {
    pub value: f64,
    pub delta_cost: f64,
    pub converged: bool,
}

/// The profile of one free parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Profile {
    pub lower: ProfileEnd,
    pub upper: ProfileEnd,
    /// Points sorted by value, the optimum included (`delta_cost = 0`).
    pub points: Vec<ProfilePoint>,
    /// Lowest `delta_cost` met: clearly negative means the optimum was not a minimum.
    pub min_delta_cost: f64,
    pub threshold: f64,
}

/// A re-optimised profile point: the optimum of the others, `S - S_min`, and its residuals.
struct Profiled {
    z: Vec<f64>,
    ds: f64,
    converged: bool,
    r: Vec<f64>,
}

pub(crate) struct ProfileJob<'a> {
    pub obj: &'a dyn Residuals,
    pub space: &'a Space,
    pub spec: &'a ParamSpec,
    pub z_hat: &'a [f64],
    pub cost_hat: f64,
    pub threshold: f64,
    pub lm: &'a LmOptions,
    pub opts: &'a ProfileOptions,
    /// Profile-path tangent per coordinate (`dz_k / dz_j` at the optimum, 0 where unknown).
    pub tangent: Vec<f64>,
    /// Distance (internal units) at which the local quadratic model puts the crossing: the
    /// first point of each side (module docs); `None`: the first step `h0`.
    pub predicted: Option<f64>,
}

impl ProfileJob<'_> {
    /// Profile of coordinate `j` with first step `h0` (internal units).
    pub fn run(&self, j: usize, h0: f64) -> (Profile, usize) {
        let mut evals = 0;
        let mut points = vec![ProfilePoint {
            value: self.spec.to_external(self.z_hat[j]),
            delta_cost: 0.0,
            converged: true,
        }];
        let mut min_ds: f64 = 0.0;
        let lower = self.side(j, -1.0, h0, &mut points, &mut min_ds, &mut evals);
        let upper = self.side(j, 1.0, h0, &mut points, &mut min_ds, &mut evals);
        points.sort_by(|a, b| a.value.total_cmp(&b.value));
        (
            Profile {
                lower,
                upper,
                points,
                min_delta_cost: min_ds,
                threshold: self.threshold,
            },
            evals,
        )
    }

    /// Re-optimise with coordinate `j` held at `zj`, warm-started from `from` or, when its
    /// cost is lower, from the predicted point `guess`.
    fn point(
        &self,
        j: usize,
        zj: f64,
        from: &[f64],
        guess: Option<Vec<f64>>,
        evals: &mut usize,
    ) -> Result<Profiled, String> {
        let mut zs = from.to_vec();
        zs[j] = zj;
        // the residuals of the start chosen, handed to the LM run (it would evaluate them again)
        let mut start_r = None;
        if let Some(mut g) = guess {
            g[j] = zj;
            self.space.clamp(&mut g);
            if g != zs {
                let n = self.obj.n_res();
                let mut eval = |z: &[f64]| -> Option<Vec<f64>> {
                    let mut r = vec![0.0; n];
                    *evals += 1;
                    self.obj.eval(z, &mut r).ok().map(|()| r)
                };
                let (rg, rs) = (eval(&g), eval(&zs));
                let cost = |r: &Option<Vec<f64>>| r.as_deref().map_or(f64::INFINITY, sum_sq);
                if cost(&rg) < cost(&rs) {
                    zs = g;
                    start_r = rg;
                } else {
                    start_r = rs;
                }
            }
        }
        let mut fixed = vec![false; zs.len()];
        fixed[j] = true;
        let mut lm_opts = self.lm.clone();
        if self.cost_hat > 0.0 {
            lm_opts.ftol = lm_opts.ftol.max(1e-3 * self.threshold / self.cost_hat);
        }
        let out = match start_r {
            Some(r) => {
                lm::minimize_observed_from(self.obj, self.space, &zs, r, &fixed, &lm_opts, &|| {})
            }
            None => lm::minimize(self.obj, self.space, &zs, &fixed, &lm_opts),
        }
        .map_err(|e| e.to_string())?;
        *evals += out.evaluations;
        Ok(Profiled {
            ds: out.cost - self.cost_hat,
            converged: out.status.converged(),
            z: out.z,
            r: out.r,
        })
    }

    /// Near the crossing (`dS >= threshold / 4`): the step from `t` to where `sqrt(dS)` reaches
    /// `sqrt(threshold)`, by Newton's method on `sqrt(dS)` with its slope at `pt` (envelope
    /// theorem: `dS/dz_j = 2 (J^T r)_j` at the re-optimised point, one Jacobian column), else
    /// by the secant through `(t_prev, ds_prev)` and `(t, pt.ds)`. `None` far from the crossing
    /// or where neither rises (then the far-field rule applies). At least 1 % of `t`, so that a
    /// point just short of the crossing still moves.
    #[allow(clippy::too_many_arguments)]
    fn near_step(
        &self,
        j: usize,
        dir: f64,
        (t_prev, ds_prev): (f64, f64),
        t: f64,
        pt: &Profiled,
        evals: &mut usize,
    ) -> Option<f64> {
        let (delta, ds) = (self.threshold, pt.ds);
        if ds < 0.25 * delta {
            return None;
        }
        let g1 = ds.sqrt();
        let secant = (g1 - ds_prev.max(0.0).sqrt()) / (t - t_prev);
        let slope = self.root_slope(j, dir, pt, evals).unwrap_or(secant);
        (slope > 0.0).then(|| ((delta.sqrt() - g1) / slope).max(0.01 * t))
    }

    /// `d sqrt(dS) / dt` at the profiled point `pt` (`t` the distance along `dir`): by the
    /// envelope theorem `dS/dz_j = 2 (J^T r)_j` there, one Jacobian column. `None` where the
    /// column cannot be evaluated or the slope is not positive.
    fn root_slope(&self, j: usize, dir: f64, pt: &Profiled, evals: &mut usize) -> Option<f64> {
        let jac = fd::jacobian(self.obj, self.space, &pt.z, &pt.r, &[j], &self.lm.fd).ok()?;
        *evals += jac.evaluations;
        let jtr: f64 = jac
            .matrix
            .column(0)
            .iter()
            .zip(&pt.r)
            .map(|(a, b)| a * b)
            .sum();
        let slope = dir * jtr / pt.ds.max(0.0).sqrt();
        (slope.is_finite() && slope > 0.0).then_some(slope)
    }

    /// `a + (b - a) * s`, coordinate-wise.
    fn along(a: &[f64], b: &[f64], s: f64) -> Vec<f64> {
        a.iter().zip(b).map(|(x, y)| x + (y - x) * s).collect()
    }

    fn side(
        &self,
        j: usize,
        dir: f64,
        h0: f64,
        points: &mut Vec<ProfilePoint>,
        min_ds: &mut f64,
        evals: &mut usize,
    ) -> ProfileEnd {
        let zh = self.z_hat[j];
        let bound = if dir < 0.0 {
            self.space.lo[j]
        } else {
            self.space.hi[j]
        };
        let room = (bound - zh) * dir;
        let ext = |zj: f64| self.spec.to_external(zj);
        if room <= 0.0 {
            return ProfileEnd::Bound {
                value: ext(zh),
                delta_cost: 0.0,
            };
        }
        let delta = self.threshold;
        let root = delta.sqrt();
        let (mut t_prev, mut ds_prev, mut z_prev) = (0.0, 0.0, self.z_hat.to_vec());
        // the optimum before `z_prev` on this side, for the secant predictor
        let mut back: Option<(f64, Vec<f64>)> = None;
        let h_first = self
            .predicted
            .filter(|t| t.is_finite() && *t > 0.0)
            .unwrap_or(h0);
        let mut h = h_first;
        for _ in 0..self.opts.max_steps {
            let t = (t_prev + h).min(room);
            let at_bound = t >= room;
            let zj = if at_bound { bound } else { zh + dir * t };
            let guess = match &back {
                Some((tb, zb)) if t_prev > *tb => {
                    Some(Self::along(zb, &z_prev, (t - tb) / (t_prev - tb)))
                }
                _ => {
                    let dzj = zj - zh;
                    Some(
                        self.z_hat
                            .iter()
                            .zip(&self.tangent)
                            .map(|(z, d)| z + d * dzj)
                            .collect(),
                    )
                }
            };
            let pt = match self.point(j, zj, &z_prev, guess, evals) {
                Ok(p) => p,
                Err(reason) => {
                    return ProfileEnd::Failed {
                        value: ext(zj),
                        reason,
                    }
                }
            };
            let ds = pt.ds;
            points.push(ProfilePoint {
                value: ext(zj),
                delta_cost: ds,
                converged: pt.converged,
            });
            *min_ds = min_ds.min(ds);
            if (ds.max(0.0).sqrt() - root).abs() <= CROSSING_TOL * root {
                return ProfileEnd::Crossed { value: ext(zj) };
            }
            if ds >= delta {
                let t_star = self.refine(
                    j,
                    dir,
                    (t_prev, ds_prev, z_prev),
                    (t, ds, pt.z),
                    points,
                    min_ds,
                    evals,
                );
                return ProfileEnd::Crossed {
                    value: ext(zh + dir * t_star),
                };
            }
            if at_bound {
                return ProfileEnd::Bound {
                    value: ext(bound),
                    delta_cost: ds,
                };
            }
            h = match self.near_step(j, dir, (t_prev, ds_prev), t, &pt, evals) {
                Some(step) => step.min(2.0 * h),
                None => {
                    let guess = if ds > 0.0 {
                        t * (delta / ds).sqrt() * 1.1
                    } else {
                        f64::INFINITY
                    };
                    (guess - t).clamp(0.5 * h, 2.0 * h)
                }
            }
            .min(32.0 * h_first);
            back = Some((t_prev, std::mem::replace(&mut z_prev, pt.z)));
            t_prev = t;
            ds_prev = ds;
        }
        ProfileEnd::NotReached {
            value: ext(zh + dir * t_prev),
            delta_cost: ds_prev,
        }
    }

    /// Crossing of `sqrt(dS) = sqrt(threshold)` between `a` (below) and `b` (above): Illinois
    /// regula falsi (the retained end's value is halved when the same end is kept twice, so a
    /// kinked profile, e.g. a partner reaching its bound, still converges), bisection when
    /// the interpolate falls outside the bracket.
    #[allow(clippy::too_many_arguments)]
    fn refine(
        &self,
        j: usize,
        dir: f64,
        a: (f64, f64, Vec<f64>),
        b: (f64, f64, Vec<f64>),
        points: &mut Vec<ProfilePoint>,
        min_ds: &mut f64,
        evals: &mut usize,
    ) -> f64 {
        let root = self.threshold.sqrt();
        let f = |ds: f64| ds.max(0.0).sqrt() - root;
        let (mut ta, mut fa, mut za) = (a.0, f(a.1), a.2);
        let (mut tb, mut fb, mut zb) = (b.0, f(b.1), b.2);
        let mut last_kept: Option<bool> = None; // Some(true): `a` moved last
        for _ in 0..self.opts.refine_iterations {
            let mut t = ta + (tb - ta) * (-fa) / (fb - fa);
            if !(t > ta && t < tb) {
                t = 0.5 * (ta + tb);
            }
            let zj = self.z_hat[j] + dir * t;
            let guess = Self::along(&za, &zb, (t - ta) / (tb - ta));
            let Ok(pt) = self.point(j, zj, &za, Some(guess), evals) else {
                break;
            };
            let (ds, converged) = (pt.ds, pt.converged);
            points.push(ProfilePoint {
                value: self.spec.to_external(zj),
                delta_cost: ds,
                converged,
            });
            *min_ds = min_ds.min(ds);
            let ft = f(ds);
            if ft.abs() <= CROSSING_TOL * root {
                return t;
            }
            let z = pt.z;
            if ft < 0.0 {
                (ta, fa, za) = (t, ft, z);
                if last_kept == Some(true) {
                    fb *= 0.5;
                }
                last_kept = Some(true);
            } else {
                (tb, fb, zb) = (t, ft, z);
                if last_kept == Some(false) {
                    fa *= 0.5;
                }
                last_kept = Some(false);
            }
        }
        ta + (tb - ta) * (-fa) / (fb - fa)
    }
}
