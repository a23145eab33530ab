//! The box an optimiser searches, named once so that names, units, bounds and scales flow
//! unchanged to the optimiser, the store, exports and plots.
//!
//! Optimisers work in internal coordinates `u` in `[0, 1]` per parameter. A `Log` scale maps
//! `u` to `lower * (upper / lower)^u`, so that a modulus spanning five decades is searched
//! with the same resolution per decade.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// How a parameter's internal coordinate maps to its value.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scale {
    Linear,
    Log,
}

/// One searched quantity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Parameter {
    pub name: String,
    pub unit: String,
    pub lower: f64,
    pub upper: f64,
    pub scale: Scale,
}

impl Parameter {
    pub fn linear(name: impl Into<String>, unit: impl Into<String>, lower: f64, upper: f64) -> Self {
        Self { name: name.into(), unit: unit.into(), lower, upper, scale: Scale::Linear }
    }

    pub fn log(name: impl Into<String>, unit: impl Into<String>, lower: f64, upper: f64) -> Self {
        Self { name: name.into(), unit: unit.into(), lower, upper, scale: Scale::Log }
    }

    fn to_internal(&self, x: f64) -> f64 {
        match self.scale {
            Scale::Linear => (x - self.lower) / (self.upper - self.lower),
            Scale::Log => (x / self.lower).ln() / (self.upper / self.lower).ln(),
        }
    }

    fn to_value(&self, u: f64) -> f64 {
        let x = match self.scale {
            Scale::Linear => self.lower + u * (self.upper - self.lower),
            Scale::Log => self.lower * (self.upper / self.lower).powf(u),
        };
        // Rounding must never push a value outside the box the user declared.
        x.clamp(self.lower, self.upper)
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum SpaceError {
    #[error("the parameter space has {0} parameters, at most {MAX_PARAMS} are supported")]
    TooMany(usize),
    #[error("the parameter space is empty: at least one parameter is needed")]
    Empty,
    #[error("parameter `{name}`: bounds must be finite, got [{lower}, {upper}]")]
    NonFiniteBound { name: String, lower: f64, upper: f64 },
    #[error("parameter `{name}`: lower bound {lower} is not below upper bound {upper}")]
    EmptyRange { name: String, lower: f64, upper: f64 },
    #[error("parameter `{name}`: a log scale needs positive bounds, got [{lower}, {upper}]")]
    LogNonPositive { name: String, lower: f64, upper: f64 },
    #[error("parameter name `{0}` is used twice")]
    DuplicateName(String),
    #[error("parameter name must not be empty (parameter {0})")]
    EmptyName(usize),
    #[error("a point has {got} values but the space has {expected} parameters")]
    WrongLength { expected: usize, got: usize },
    #[error("parameter `{name}`: value {value} is not finite")]
    NonFiniteValue { name: String, value: f64 },
    #[error("parameter `{name}`: value {value} lies outside [{lower}, {upper}]")]
    OutOfBounds { name: String, value: f64, lower: f64, upper: f64 },
}

/// A validated, non-empty list of parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Vec<Parameter>", into = "Vec<Parameter>")]
pub struct ParamSpace {
    params: Vec<Parameter>,
}

impl TryFrom<Vec<Parameter>> for ParamSpace {
    type Error = SpaceError;
    fn try_from(params: Vec<Parameter>) -> Result<Self, SpaceError> {
        Self::new(params)
    }
}

impl From<ParamSpace> for Vec<Parameter> {
    fn from(space: ParamSpace) -> Self {
        space.params
    }
}

/// The most parameters a space may have. The optimiser keeps a full covariance matrix per
/// cluster and at least `l + 1` members in each (`sizing`), so memory and time grow with
/// the square of the dimension; a thousand is far past any simulator's calibration.
pub const MAX_PARAMS: usize = 1_000;

impl ParamSpace {
    pub fn new(params: Vec<Parameter>) -> Result<Self, SpaceError> {
        if params.is_empty() {
            return Err(SpaceError::Empty);
        }
        if params.len() > MAX_PARAMS {
            return Err(SpaceError::TooMany(params.len()));
        }
        for (i, p) in params.iter().enumerate() {
            let err = |make: fn(String, f64, f64) -> SpaceError| make(p.name.clone(), p.lower, p.upper);
            if p.name.is_empty() {
                return Err(SpaceError::EmptyName(i));
            }
            if params[..i].iter().any(|q| q.name == p.name) {
                return Err(SpaceError::DuplicateName(p.name.clone()));
            }
            if !p.lower.is_finite() || !p.upper.is_finite() {
                return Err(err(|name, lower, upper| SpaceError::NonFiniteBound { name, lower, upper }));
            }
            if p.lower >= p.upper {
                return Err(err(|name, lower, upper| SpaceError::EmptyRange { name, lower, upper }));
            }
            if p.scale == Scale::Log && p.lower <= 0.0 {
                return Err(err(|name, lower, upper| SpaceError::LogNonPositive { name, lower, upper }));
            }
        }
        Ok(Self { params })
    }

    /// `dims` linear parameters `x1..xn` sharing one box.
    pub fn uniform(dims: usize, lower: f64, upper: f64) -> Result<Self, SpaceError> {
        if dims > MAX_PARAMS {
            return Err(SpaceError::TooMany(dims));
        }
        Self::new((1..=dims).map(|i| Parameter::linear(format!("x{i}"), "", lower, upper)).collect())
    }

    pub fn params(&self) -> &[Parameter] {
        &self.params
    }

    pub fn dims(&self) -> usize {
        self.params.len()
    }

    /// Checks that `x` is a finite point inside the box.
    pub fn validate(&self, x: &[f64]) -> Result<(), SpaceError> {
        if x.len() != self.params.len() {
            return Err(SpaceError::WrongLength { expected: self.params.len(), got: x.len() });
        }
        for (p, &value) in self.params.iter().zip(x) {
            if !value.is_finite() {
                return Err(SpaceError::NonFiniteValue { name: p.name.clone(), value });
            }
            if value < p.lower || value > p.upper {
                return Err(SpaceError::OutOfBounds { name: p.name.clone(), value, lower: p.lower, upper: p.upper });
            }
        }
        Ok(())
    }

    /// Internal coordinates in `[0, 1]` of a validated point.
    pub fn to_internal(&self, x: &[f64]) -> Result<Vec<f64>, SpaceError> {
        self.validate(x)?;
        Ok(self.params.iter().zip(x).map(|(p, &v)| p.to_internal(v).clamp(0.0, 1.0)).collect())
    }

    /// Parameter values of internal coordinates; coordinates outside `[0, 1]` are clamped.
    pub fn to_values(&self, u: &[f64]) -> Vec<f64> {
        debug_assert_eq!(u.len(), self.params.len());
        self.params.iter().zip(u).map(|(p, &v)| p.to_value(v.clamp(0.0, 1.0))).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_scale_maps_decades_evenly_and_hits_bounds() {
        let s = ParamSpace::new(vec![Parameter::log("E", "N/mm^2", 0.001, 100.0)]).unwrap();
        assert_eq!(s.to_values(&[0.0]), vec![0.001]);
        assert_eq!(s.to_values(&[1.0]), vec![100.0]);
        let mid = s.to_values(&[0.6])[0];
        assert!((mid - 1.0).abs() < 1e-12, "{mid}");
        let u = s.to_internal(&[1.0]).unwrap()[0];
        assert!((u - 0.6).abs() < 1e-12);
    }

    #[test]
    fn linear_round_trip() {
        let s = ParamSpace::uniform(3, -5.0, 5.0).unwrap();
        let x = [-5.0, 0.0, 2.5];
        let u = s.to_internal(&x).unwrap();
        assert_eq!(u, vec![0.0, 0.5, 0.75]);
        assert_eq!(s.to_values(&u), x.to_vec());
    }

    #[test]
    fn bad_spaces_are_refused_with_the_parameter_named() {
        assert_eq!(ParamSpace::new(vec![]), Err(SpaceError::Empty));
        let e = ParamSpace::new(vec![Parameter::linear("f", "N", 1.0, -1.0)]).unwrap_err();
        assert!(e.to_string().contains("`f`") && e.to_string().contains("not below"), "{e}");
        let e = ParamSpace::new(vec![Parameter::linear("f", "N", 1.0, 1.0)]).unwrap_err();
        assert!(matches!(e, SpaceError::EmptyRange { .. }));
        let e = ParamSpace::new(vec![Parameter::log("E", "MPa", 0.0, 1.0)]).unwrap_err();
        assert!(e.to_string().contains("log scale"), "{e}");
        let e = ParamSpace::new(vec![Parameter::linear("a", "", f64::NAN, 1.0)]).unwrap_err();
        assert!(matches!(e, SpaceError::NonFiniteBound { .. }));
        let e = ParamSpace::new(vec![Parameter::linear("a", "", 0.0, 1.0), Parameter::linear("a", "", 0.0, 1.0)])
            .unwrap_err();
        assert_eq!(e, SpaceError::DuplicateName("a".into()));
        assert!(ParamSpace::uniform(MAX_PARAMS, 0.0, 1.0).is_ok());
        assert_eq!(ParamSpace::uniform(usize::MAX, 0.0, 1.0), Err(SpaceError::TooMany(usize::MAX)));
    }

    #[test]
    fn bad_points_are_refused() {
        let s = ParamSpace::uniform(2, 0.0, 1.0).unwrap();
        assert!(matches!(s.validate(&[0.5]), Err(SpaceError::WrongLength { expected: 2, got: 1 })));
        assert!(matches!(s.validate(&[0.5, f64::NAN]), Err(SpaceError::NonFiniteValue { .. })));
        assert!(matches!(s.validate(&[0.5, 1.5]), Err(SpaceError::OutOfBounds { .. })));
        assert!(s.validate(&[0.0, 1.0]).is_ok());
    }
}
