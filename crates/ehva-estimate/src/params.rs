//! Parameter specifications and the map between external values and the optimisation vector.
//!
//! The optimiser works in an *internal* space: `z = v` for [`Scale::Linear`] parameters and
//! `z = ln v` for [`Scale::Log`] ones, with the bounds mapped the same way (a log parameter's
//! lower bound 0 becomes `-inf`). Only free parameters have an internal coordinate; their order
//! is the order of the specs in the [`ParamSet`].

use crate::error::FitError;
use serde::Serialize;

/// How a parameter is optimised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Scale {
    /// Optimised as is.
    Linear,
    /// Optimised as `ln v` (needs `lower >= 0`, `value > 0`); steps, multi-start designs and
    /// profile grids are then relative.
    Log,
}

/// One parameter: symbol, value, bounds, scale, free or fixed, optional group tag.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamSpec {
    /// The parameter's name in the caller's model.
    pub symbol: String,
    /// External value: the starting value when free, the value used when fixed.
    pub value: f64,
    /// Lower bound (external units; may be `-inf` for linear parameters).
    pub lower: f64,
    /// Upper bound (external units; may be `+inf`).
    pub upper: f64,
    pub scale: Scale,
    pub free: bool,
    /// Optional tag (e.g. an experiment's name) for parameters that are estimated once per
    /// group of data: the parameter's key becomes `symbol@group`, so one symbol may appear
    /// once per group. `None` = shared by all the data.
    pub group: Option<String>,
}

impl ParamSpec {
    /// A free linear-scale parameter within `[lower, upper]`.
    pub fn bounded(symbol: &str, value: f64, lower: f64, upper: f64) -> Self {
        ParamSpec {
            symbol: symbol.to_string(),
            value,
            lower,
            upper,
            scale: Scale::Linear,
            free: true,
            group: None,
        }
    }

    /// A fixed parameter (bounds unused).
    pub fn fixed(symbol: &str, value: f64) -> Self {
        ParamSpec {
            symbol: symbol.to_string(),
            value,
            lower: f64::NEG_INFINITY,
            upper: f64::INFINITY,
            scale: Scale::Linear,
            free: false,
            group: None,
        }
    }

    /// The same parameter optimised in log space.
    pub fn log(mut self) -> Self {
        self.scale = Scale::Log;
        self
    }

    /// The same parameter tagged with a group (e.g. a run name).
    pub fn in_group(mut self, group: &str) -> Self {
        self.group = Some(group.to_string());
        self
    }

    /// The unique key: `symbol`, or `symbol@group` for grouped parameters.
    pub fn key(&self) -> String {
        match &self.group {
            Some(g) => format!("{}@{}", self.symbol, g),
            None => self.symbol.clone(),
        }
    }

    pub(crate) fn to_internal(&self, v: f64) -> f64 {
        match self.scale {
            Scale::Linear => v,
            Scale::Log => v.ln(),
        }
    }

    pub(crate) fn to_external(&self, z: f64) -> f64 {
        match self.scale {
            Scale::Linear => z,
            // exp(ln(b)) may miss b by an ulp: keep the value inside its bounds.
            Scale::Log => z.exp().clamp(self.lower, self.upper),
        }
    }

    fn validate(&self) -> Result<(), FitError> {
        let bad = |reason: &str| FitError::InvalidParam {
            symbol: self.key(),
            reason: reason.to_string(),
        };
        if self.symbol.is_empty() {
            return Err(bad("empty symbol"));
        }
        if !self.value.is_finite() {
            return Err(bad("value is not finite"));
        }
        if !self.free {
            if self.scale == Scale::Log && self.value <= 0.0 {
                return Err(bad("log-scale value must be positive"));
            }
            return Ok(());
        }
        if self.lower.is_nan() || self.upper.is_nan() {
            return Err(bad("bound is NaN"));
        }
        if self.lower >= self.upper {
            return Err(bad("free parameter needs lower < upper (fix it instead)"));
        }
        if self.value < self.lower || self.value > self.upper {
            return Err(bad(&format!(
                "value {} outside bounds [{}, {}]",
                self.value, self.lower, self.upper
            )));
        }
        if self.scale == Scale::Log && (self.lower < 0.0 || self.value <= 0.0) {
            return Err(bad("log-scale parameter needs lower >= 0 and value > 0"));
        }
        Ok(())
    }
}

/// An ordered, validated set of parameter specs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamSet {
    specs: Vec<ParamSpec>,
    #[serde(skip)]
    free_idx: Vec<usize>,
}

impl ParamSet {
    /// Validates the specs (finite values, `lower < upper`, value within bounds, positive
    /// log-scale values, unique keys).
    pub fn new(specs: Vec<ParamSpec>) -> Result<Self, FitError> {
        let mut keys = std::collections::BTreeSet::new();
        for s in &specs {
            s.validate()?;
            if !keys.insert(s.key()) {
                return Err(FitError::DuplicateParam(s.key()));
            }
        }
        let free_idx = (0..specs.len()).filter(|&i| specs[i].free).collect();
        Ok(ParamSet { specs, free_idx })
    }

    pub fn specs(&self) -> &[ParamSpec] {
        &self.specs
    }

    pub fn get(&self, key: &str) -> Option<&ParamSpec> {
        self.specs.iter().find(|s| s.key() == key)
    }

    /// Number of free parameters (the length of `theta` given to a [`crate::Problem`]).
    pub fn n_free(&self) -> usize {
        self.free_idx.len()
    }

    /// Indices into [`ParamSet::specs`] of the free parameters, in order.
    pub fn free_indices(&self) -> &[usize] {
        &self.free_idx
    }

    /// The free specs, in order.
    pub fn free_specs(&self) -> impl Iterator<Item = &ParamSpec> {
        self.free_idx.iter().map(|&i| &self.specs[i])
    }

    /// Keys of the free parameters, in order.
    pub fn free_keys(&self) -> Vec<String> {
        self.free_specs().map(|s| s.key()).collect()
    }

    /// External values of the free parameters (their starting values).
    pub fn free_values(&self) -> Vec<f64> {
        self.free_specs().map(|s| s.value).collect()
    }

    /// Internal coordinates of external free values.
    pub fn to_internal(&self, theta: &[f64]) -> Vec<f64> {
        self.free_specs()
            .zip(theta)
            .map(|(s, &v)| s.to_internal(v))
            .collect()
    }

    /// External free values of internal coordinates.
    pub fn to_external(&self, z: &[f64]) -> Vec<f64> {
        self.free_specs()
            .zip(z)
            .map(|(s, &zj)| s.to_external(zj))
            .collect()
    }

    /// `dv/dz` per free parameter at `z` (1 for linear, `v` for log): the delta-method factor
    /// from internal to external standard errors.
    pub fn dexternal_dinternal(&self, z: &[f64]) -> Vec<f64> {
        self.free_specs()
            .zip(z)
            .map(|(s, &zj)| match s.scale {
                Scale::Linear => 1.0,
                Scale::Log => s.to_external(zj),
            })
            .collect()
    }

    /// Internal bounds of the free parameters.
    pub fn internal_bounds(&self) -> (Vec<f64>, Vec<f64>) {
        let lo = self.free_specs().map(|s| s.to_internal(s.lower)).collect();
        let hi = self.free_specs().map(|s| s.to_internal(s.upper)).collect();
        (lo, hi)
    }

    /// A copy with the free parameters set to `theta` (external values).
    pub fn with_free_values(&self, theta: &[f64]) -> ParamSet {
        let mut out = self.clone();
        for (&i, &v) in self.free_idx.iter().zip(theta) {
            out.specs[i].value = v;
        }
        out
    }

    /// A copy with parameter `key` freed or fixed (its value kept; a freed parameter must have
    /// valid bounds).
    pub fn with_free(&self, key: &str, free: bool) -> Result<ParamSet, FitError> {
        let mut specs = self.specs.clone();
        let s = specs
            .iter_mut()
            .find(|s| s.key() == key)
            .ok_or_else(|| FitError::UnknownParam(key.to_string()))?;
        s.free = free;
        ParamSet::new(specs)
    }

    /// The optimisation space of the free parameters (bounds, step scales).
    pub(crate) fn space(&self) -> Space {
        let (lo, hi) = self.internal_bounds();
        let log = self.free_specs().map(|s| s.scale == Scale::Log).collect();
        let typ = self
            .free_specs()
            .map(|s| match s.scale {
                // ln-space: a unit step is a factor e; finite-difference steps are relative.
                Scale::Log => 1.0,
                Scale::Linear => {
                    let width = s.upper - s.lower;
                    let from_width = if width.is_finite() { 1e-3 * width } else { 0.0 };
                    let t = s.value.abs().max(from_width);
                    if t > 0.0 && t.is_finite() {
                        t
                    } else {
                        1.0
                    }
                }
            })
            .collect();
        Space { lo, hi, typ, log }
    }
}

/// Internal box and step scales of the free coordinates.
#[derive(Debug, Clone)]
pub(crate) struct Space {
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    /// Typical magnitude: finite-difference steps are `rel * max(|z|, typ)` (linear) or
    /// `rel * typ` (log, `typ = 1`).
    pub typ: Vec<f64>,
    pub log: Vec<bool>,
}

impl Space {
    pub fn dim(&self) -> usize {
        self.lo.len()
    }

    pub fn clamp(&self, z: &mut [f64]) {
        for (j, zj) in z.iter_mut().enumerate() {
            *zj = zj.clamp(self.lo[j], self.hi[j]);
        }
    }

    pub fn fd_scale(&self, j: usize, zj: f64) -> f64 {
        if self.log[j] {
            self.typ[j]
        } else {
            zj.abs().max(self.typ[j])
        }
    }

    /// Whether `zj` sits at (within a tiny fraction of a step of) a bound: `Some(false)` lower,
    /// `Some(true)` upper.
    pub fn at_bound(&self, j: usize, zj: f64) -> Option<bool> {
        let tol = 1e-10 * self.fd_scale(j, zj);
        if zj - self.lo[j] <= tol {
            Some(false)
        } else if self.hi[j] - zj <= tol {
            Some(true)
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation_and_round_trip() {
        assert!(ParamSet::new(vec![ParamSpec::bounded("a", 2.0, 0.0, 1.0)]).is_err());
        assert!(ParamSet::new(vec![ParamSpec::bounded("a", 1.0, -1.0, 2.0).log()]).is_err());
        assert!(ParamSet::new(vec![ParamSpec::bounded("a", 1.0, 1.0, 1.0)]).is_err());
        assert!(ParamSet::new(vec![ParamSpec::fixed("a", f64::NAN)]).is_err());
        let dup = ParamSet::new(vec![ParamSpec::fixed("a", 1.0), ParamSpec::fixed("a", 2.0)]);
        assert_eq!(dup, Err(FitError::DuplicateParam("a".into())));
        // the same symbol per run is fine
        let per_run = ParamSet::new(vec![
            ParamSpec::bounded("p", 1.0, 0.0, 2.0).in_group("run1"),
            ParamSpec::bounded("p", 1.0, 0.0, 2.0).in_group("run2"),
        ])
        .unwrap();
        assert_eq!(per_run.free_keys(), vec!["p@run1", "p@run2"]);

        let set = ParamSet::new(vec![
            ParamSpec::bounded("a", 3.0, -10.0, 10.0),
            ParamSpec::fixed("b", 7.0),
            ParamSpec::bounded("c", 1e-7, 1e-9, 1e-5).log(),
        ])
        .unwrap();
        assert_eq!(set.n_free(), 2);
        let z = set.to_internal(&set.free_values());
        assert_eq!(z[0], 3.0);
        assert!((z[1] - (1e-7f64).ln()).abs() < 1e-15);
        let back = set.to_external(&z);
        assert_eq!(back[0], 3.0);
        assert!((back[1] - 1e-7).abs() < 1e-21);
        let (lo, hi) = set.internal_bounds();
        assert_eq!(lo[0], -10.0);
        assert!((hi[1] - (1e-5f64).ln()).abs() < 1e-15);
        // exp(ln(upper)) never leaves the box
        assert!(set.to_external(&hi)[1] <= 1e-5);
        let d = set.dexternal_dinternal(&z);
        assert_eq!(d[0], 1.0);
        assert!((d[1] - 1e-7).abs() < 1e-21);
        // a fixed parameter has infinite bounds: freeing it gives an unbounded free parameter
        let freed = set.with_free("b", true).unwrap();
        assert_eq!(freed.free_keys(), vec!["a", "b", "c"]);
        assert!(set.with_free("zz", true).is_err());
    }
}
