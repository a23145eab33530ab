//! Bi-objective test problems with known Pareto fronts, to prove the optimiser before any
//! simulation exists. They live here, not in the coordinator, so that workers can evaluate
//! them through the same path as a simulation.
//!
//! - ZDT1, ZDT2, ZDT3, ZDT4, ZDT6 (Zitzler, Deb & Thiele 2000), any number of variables.
//! - ELLI1 (Igel, Hansen & Roth 2007): two rotated ellipsoids with condition number 10^6,
//!   non-separable, so a full covariance must pay off. Scaled here so that its front is
//!   `f2 = (1 - sqrt(f1))^2` on `f1` in `[0, 1]`.

use std::f64::consts::PI;
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::pareto::non_dominated_2d;
use crate::space::{MAX_PARAMS, ParamSpace};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    Zdt1,
    Zdt2,
    Zdt3,
    Zdt4,
    Zdt6,
    Elli1,
}

impl Kind {
    pub const ALL: [Kind; 6] = [Kind::Zdt1, Kind::Zdt2, Kind::Zdt3, Kind::Zdt4, Kind::Zdt6, Kind::Elli1];

    pub fn name(self) -> &'static str {
        match self {
            Kind::Zdt1 => "zdt1",
            Kind::Zdt2 => "zdt2",
            Kind::Zdt3 => "zdt3",
            Kind::Zdt4 => "zdt4",
            Kind::Zdt6 => "zdt6",
            Kind::Elli1 => "elli1",
        }
    }
}

impl fmt::Display for Kind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum BenchmarkError {
    #[error("unknown problem `{0}`; known: zdt1, zdt2, zdt3, zdt4, zdt6, elli1")]
    Unknown(String),
    #[error("problem {problem}: needs at least {min} variables, got {got}")]
    TooFewDims { problem: Kind, min: usize, got: usize },
    #[error("problem {problem}: at most {max} variables supported, got {got}")]
    TooManyDims { problem: Kind, max: usize, got: usize },
    #[error("problem {problem}: expected {expected} values, got {got}")]
    WrongLength { problem: Kind, expected: usize, got: usize },
}

impl FromStr for Kind {
    type Err = BenchmarkError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Kind::ALL
            .into_iter()
            .find(|k| k.name() == s.to_ascii_lowercase())
            .ok_or_else(|| BenchmarkError::Unknown(s.into()))
    }
}

/// A benchmark problem instance: a kind and a number of variables.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Benchmark {
    kind: Kind,
    dims: usize,
    /// ELLI1's rotation, row-major; empty for the ZDT problems.
    rotation: Vec<f64>,
}

/// ELLI1's condition number is `A^2`.
const ELLI_A: f64 = 1000.0;
/// The ELLI1 box; the Pareto set (the segment between the two centres) lies inside it up
/// to this many variables.
const ELLI_BOUND: f64 = 10.0;
const ELLI_MAX_DIMS: usize = 20;

impl Benchmark {
    pub fn new(kind: Kind, dims: usize) -> Result<Self, BenchmarkError> {
        if dims < 2 {
            return Err(BenchmarkError::TooFewDims { problem: kind, min: 2, got: dims });
        }
        let max = if kind == Kind::Elli1 { ELLI_MAX_DIMS } else { MAX_PARAMS };
        if dims > max {
            return Err(BenchmarkError::TooManyDims { problem: kind, max, got: dims });
        }
        let rotation = if kind == Kind::Elli1 { random_rotation(dims, 0x5eed_e111) } else { Vec::new() };
        Ok(Self { kind, dims, rotation })
    }

    pub fn kind(&self) -> Kind {
        self.kind
    }

    pub fn dims(&self) -> usize {
        self.dims
    }

    pub fn space(&self) -> ParamSpace {
        let (lo, hi) = match self.kind {
            Kind::Elli1 => (-ELLI_BOUND, ELLI_BOUND),
            _ => (0.0, 1.0),
        };
        let mut space: Vec<_> = ParamSpace::uniform(self.dims, lo, hi).expect("valid box").into();
        if self.kind == Kind::Zdt4 {
            for p in space.iter_mut().skip(1) {
                p.lower = -5.0;
                p.upper = 5.0;
            }
        }
        ParamSpace::new(space).expect("valid box")
    }

    /// Both objectives (minimised) of `x`.
    pub fn evaluate(&self, x: &[f64]) -> Result<[f64; 2], BenchmarkError> {
        if x.len() != self.dims {
            return Err(BenchmarkError::WrongLength { problem: self.kind, expected: self.dims, got: x.len() });
        }
        let n = self.dims as f64;
        let tail = &x[1..];
        let zdt_g = || 1.0 + 9.0 * tail.iter().sum::<f64>() / (n - 1.0);
        let f = match self.kind {
            Kind::Zdt1 => {
                let g = zdt_g();
                [x[0], g * (1.0 - (x[0] / g).sqrt())]
            }
            Kind::Zdt2 => {
                let g = zdt_g();
                [x[0], g * (1.0 - (x[0] / g).powi(2))]
            }
            Kind::Zdt3 => {
                let g = zdt_g();
                let r = x[0] / g;
                [x[0], g * (1.0 - r.sqrt() - r * (10.0 * PI * x[0]).sin())]
            }
            Kind::Zdt4 => {
                let g = 1.0 + 10.0 * (n - 1.0) + tail.iter().map(|v| v * v - 10.0 * (4.0 * PI * v).cos()).sum::<f64>();
                [x[0], g * (1.0 - (x[0] / g).sqrt())]
            }
            Kind::Zdt6 => {
                let f1 = 1.0 - (-4.0 * x[0]).exp() * (6.0 * PI * x[0]).sin().powi(6);
                let g = 1.0 + 9.0 * (tail.iter().sum::<f64>() / (n - 1.0)).powf(0.25);
                [f1, g * (1.0 - (f1 / g).powi(2))]
            }
            Kind::Elli1 => {
                let l = self.dims;
                let (mut a, mut b, mut scale) = (0.0, 0.0, 0.0);
                for i in 0..l {
                    let y: f64 = (0..l).map(|k| self.rotation[i * l + k] * x[k]).sum();
                    let w = ELLI_A.powf(2.0 * i as f64 / (l - 1) as f64);
                    a += w * y * y;
                    b += w * (y - 2.0) * (y - 2.0);
                    scale += w * 4.0;
                }
                [a / scale, b / scale]
            }
        };
        Ok(f)
    }

    /// `samples` points of the true Pareto front, sorted by `f1`, non-dominated.
    pub fn true_front(&self, samples: usize) -> Vec<[f64; 2]> {
        let samples = samples.max(2);
        let t = |i: usize| i as f64 / (samples - 1) as f64;
        let pts: Vec<[f64; 2]> = match self.kind {
            Kind::Zdt1 | Kind::Zdt4 => (0..samples).map(|i| [t(i), 1.0 - t(i).sqrt()]).collect(),
            Kind::Zdt2 => (0..samples).map(|i| [t(i), 1.0 - t(i) * t(i)]).collect(),
            Kind::Zdt3 => (0..samples).map(|i| [t(i), 1.0 - t(i).sqrt() - t(i) * (10.0 * PI * t(i)).sin()]).collect(),
            Kind::Zdt6 => {
                let lo = zdt6_min_f1();
                (0..samples).map(|i| lo + (1.0 - lo) * t(i)).map(|f1| [f1, 1.0 - f1 * f1]).collect()
            }
            Kind::Elli1 => (0..samples).map(|i| [t(i), (1.0 - t(i).sqrt()).powi(2)]).collect(),
        };
        non_dominated_2d(&pts)
    }
}

/// The smallest `f1` of ZDT6, at its first minimum in `x1` (golden-section search on the
/// interval where `sin(6 pi x)` first peaks).
fn zdt6_min_f1() -> f64 {
    let f = |x: f64| 1.0 - (-4.0 * x).exp() * (6.0 * PI * x).sin().powi(6);
    let (mut a, mut b) = (0.0f64, 1.0 / 6.0);
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..200 {
        let c = b - phi * (b - a);
        let d = a + phi * (b - a);
        if f(c) < f(d) { b = d } else { a = c }
    }
    f(0.5 * (a + b))
}

/// A fixed random orthogonal matrix (Gram-Schmidt on Gaussian columns), from a generator
/// defined here so that the problem never changes with a dependency's version.
fn random_rotation(l: usize, seed: u64) -> Vec<f64> {
    let mut state = seed;
    let mut uniform = || {
        // splitmix64
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    let mut gauss = || {
        let (u1, u2) = (uniform(), uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
    };
    let mut rows: Vec<Vec<f64>> = Vec::with_capacity(l);
    while rows.len() < l {
        let mut v: Vec<f64> = (0..l).map(|_| gauss()).collect();
        for r in &rows {
            let d: f64 = v.iter().zip(r).map(|(a, b)| a * b).sum();
            for (a, b) in v.iter_mut().zip(r) {
                *a -= d * b;
            }
        }
        let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        if norm > 1e-8 {
            rows.push(v.into_iter().map(|a| a / norm).collect());
        }
    }
    rows.concat()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hypervolume::hypervolume_2d;

    #[test]
    fn optimal_points_lie_on_the_true_front() {
        for kind in [Kind::Zdt1, Kind::Zdt2, Kind::Zdt3, Kind::Zdt4, Kind::Zdt6] {
            let b = Benchmark::new(kind, 10).unwrap();
            for i in 0..=20 {
                let mut x = vec![0.0; 10];
                x[0] = i as f64 / 20.0;
                let [f1, f2] = b.evaluate(&x).unwrap();
                let expect = match kind {
                    Kind::Zdt1 | Kind::Zdt4 => 1.0 - f1.sqrt(),
                    Kind::Zdt2 | Kind::Zdt6 => 1.0 - f1 * f1,
                    _ => 1.0 - f1.sqrt() - f1 * (10.0 * PI * f1).sin(),
                };
                assert!((f2 - expect).abs() < 1e-12, "{kind} at {i}");
            }
        }
    }

    #[test]
    fn elli1_pareto_set_is_the_segment_between_centres() {
        let b = Benchmark::new(Kind::Elli1, 10).unwrap();
        let l = 10;
        for t in [0.0, 0.25, 1.0] {
            // x = R^T (2t, ..., 2t)
            let x: Vec<f64> = (0..l).map(|k| (0..l).map(|i| b.rotation[i * l + k] * 2.0 * t).sum()).collect();
            assert!(b.space().validate(&x).is_ok(), "the set lies inside the box");
            let [f1, f2] = b.evaluate(&x).unwrap();
            assert!((f1 - t * t).abs() < 1e-9 && (f2 - (1.0 - t) * (1.0 - t)).abs() < 1e-9, "{f1} {f2}");
            assert!((f2 - (1.0 - f1.sqrt()).powi(2)).abs() < 1e-9);
        }
        // Orthogonality of the rotation.
        for i in 0..l {
            for j in 0..l {
                let d: f64 = (0..l).map(|k| b.rotation[i * l + k] * b.rotation[j * l + k]).sum();
                assert!((d - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn true_front_hypervolumes_match_closed_forms() {
        let hv = |k: Kind| hypervolume_2d(&Benchmark::new(k, 10).unwrap().true_front(200_001), [1.1, 1.1]);
        // ZDT1: 1.1*1.1 - integral of the front over [0,1] minus the strip beyond it.
        assert!((hv(Kind::Zdt1) - (0.1 + 2.0 / 3.0 + 0.11)).abs() < 1e-5);
        assert!((hv(Kind::Zdt2) - (0.1 + 1.0 / 3.0 + 0.11)).abs() < 1e-5);
        assert!((hv(Kind::Elli1) - (1.1 - 1.0 / 6.0 + 0.11)).abs() < 1e-5);
        // Disconnected or shifted fronts: pymoo's sampled fronts give 1.33176 and 0.507874.
        let zdt3 = hv(Kind::Zdt3);
        assert!((zdt3 - 1.33176).abs() < 1e-4, "ZDT3 {zdt3}");
        let zdt6 = hv(Kind::Zdt6);
        assert!((zdt6 - 0.507874).abs() < 1e-5, "ZDT6 {zdt6}");
        assert!((zdt6_min_f1() - 0.280_775_319_1).abs() < 1e-9);
    }

    #[test]
    fn bad_input() {
        assert!(matches!("zdt9".parse::<Kind>(), Err(BenchmarkError::Unknown(_))));
        assert_eq!("ZDT1".parse::<Kind>(), Ok(Kind::Zdt1));
        assert!(Benchmark::new(Kind::Zdt1, 1).is_err());
        assert!(Benchmark::new(Kind::Elli1, 50).is_err());
        let b = Benchmark::new(Kind::Zdt1, 3).unwrap();
        assert!(matches!(b.evaluate(&[0.5]), Err(BenchmarkError::WrongLength { .. })));
    }
}
