//! What one evaluation returns, and the constrained-domination order on outcomes.
//!
//! The reference study scored every failed simulation as Dice 0, which tells the optimiser
//! nothing about how close to working a setting was. Here every outcome carries a
//! constraint violation `>= 0` (0 when the evaluation succeeded), so that failures are
//! graded: feasible beats infeasible, a smaller violation beats a larger one, and Pareto
//! dominance decides among feasible outcomes. An outcome with no usable numbers (a crash,
//! a NaN) ranks below everything else.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Outcome {
    /// Objectives (minimised) and the constraint violation, 0 when feasible.
    Evaluated { objectives: Vec<f64>, violation: f64 },
    /// No usable result: the evaluation crashed, timed out or returned nothing.
    Failed { reason: String },
}

/// Why an evaluation has no result, as the coordinator must know it. A failure belongs to
/// the parameters (the solver refused the scene, the child crashed) and is told to the
/// optimiser. A wall-clock stop belongs to the machine and its load, so the task is handed
/// out again rather than the run changed by it: the same task on an idle machine may well
/// have a result.
#[derive(Clone, Debug, PartialEq)]
pub enum Unscored {
    Failed(String),
    WallClock(String),
}

impl Unscored {
    pub fn reason(&self) -> &str {
        match self {
            Unscored::Failed(r) | Unscored::WallClock(r) => r,
        }
    }
}

impl std::fmt::Display for Unscored {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.reason())
    }
}

impl From<String> for Unscored {
    fn from(reason: String) -> Self {
        Unscored::Failed(reason)
    }
}

impl From<&str> for Unscored {
    fn from(reason: &str) -> Self {
        Unscored::Failed(reason.to_string())
    }
}

/// The three classes of the constrained-domination order, best first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Class {
    Feasible,
    Infeasible,
    Failed,
}

impl Outcome {
    pub fn feasible(objectives: Vec<f64>) -> Self {
        Outcome::Evaluated { objectives, violation: 0.0 }
    }

    /// A non-finite number anywhere makes the outcome unusable, so it is classed as failed
    /// rather than rejected: a NaN from a simulation is information about that setting.
    pub fn class(&self) -> Class {
        match self {
            Outcome::Evaluated { objectives, violation }
                if violation.is_finite() && objectives.iter().all(|f| f.is_finite()) =>
            {
                if *violation > 0.0 {
                    Class::Infeasible
                } else {
                    Class::Feasible
                }
            }
            _ => Class::Failed,
        }
    }

    /// Objectives of a feasible or infeasible outcome.
    pub fn objectives(&self) -> Option<&[f64]> {
        match (self.class(), self) {
            (Class::Failed, _) => None,
            (_, Outcome::Evaluated { objectives, .. }) => Some(objectives),
            _ => None,
        }
    }

    pub fn violation(&self) -> f64 {
        match self {
            Outcome::Evaluated { violation, .. } if violation.is_finite() => *violation,
            _ => f64::INFINITY,
        }
    }

    /// This outcome under a further constraint, where there is one (`None` leaves it as it
    /// is): beat `start` on every objective. A result that already failed keeps its order
    /// among failures one tier up (its violation plus 1), while a feasible one that does not
    /// beat `start` becomes infeasible by its shortfall `s` (the objectives' excess over
    /// `start`, summed) as `s / (1 + s)`, below 1: a setting whose simulation succeeded is
    /// nearer to usable than any that failed. One that only ties `start` somewhere has not
    /// beaten it, and gets the least violation there is.
    pub fn improving_on(self, start: Option<&[f64]>) -> Outcome {
        let Some(start) = start else { return self };
        match self {
            Outcome::Evaluated { objectives, violation } if violation > 0.0 => {
                Outcome::Evaluated { objectives, violation: 1.0 + violation }
            }
            Outcome::Evaluated { objectives, violation } if violation == 0.0 => {
                let beaten = objectives.len() == start.len() && objectives.iter().zip(start).all(|(f, s)| f < s);
                let shortfall: f64 = objectives.iter().zip(start).map(|(f, s)| (f - s).max(0.0)).sum();
                let violation = if beaten {
                    0.0
                } else if shortfall > 0.0 {
                    shortfall / (1.0 + shortfall)
                } else {
                    f64::MIN_POSITIVE
                };
                Outcome::Evaluated { objectives, violation }
            }
            // Non-finite numbers: a failure either way.
            other => other,
        }
    }

    /// Constrained domination (Deb's rules, with failures last): does `self` beat `other`?
    pub fn dominates(&self, other: &Outcome) -> bool {
        match (self.class(), other.class()) {
            (Class::Failed, _) => false,
            (_, Class::Failed) => true,
            (Class::Feasible, Class::Infeasible) => true,
            (Class::Infeasible, Class::Feasible) => false,
            (Class::Infeasible, Class::Infeasible) => self.violation() < other.violation(),
            (Class::Feasible, Class::Feasible) => {
                crate::pareto::dominates(self.objectives().unwrap_or(&[]), other.objectives().unwrap_or(&[]))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(f: &[f64], v: f64) -> Outcome {
        Outcome::Evaluated { objectives: f.to_vec(), violation: v }
    }

    #[test]
    fn classes() {
        assert_eq!(ev(&[1.0, 2.0], 0.0).class(), Class::Feasible);
        assert_eq!(ev(&[1.0, 2.0], 0.5).class(), Class::Infeasible);
        assert_eq!(ev(&[f64::NAN, 2.0], 0.0).class(), Class::Failed);
        assert_eq!(ev(&[1.0, 2.0], f64::NAN).class(), Class::Failed);
        assert_eq!(Outcome::Failed { reason: "x".into() }.class(), Class::Failed);
    }

    /// Ranks under constrained domination equal repeated peeling of the outcomes that
    /// nothing beats, on random mixes of feasible, infeasible and failed outcomes.
    #[test]
    fn constrained_ranks_match_brute_force() {
        let mut seed = 5u64;
        let mut next = |k: u64| {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 33) % k
        };
        for _ in 0..40 {
            let outcomes: Vec<Outcome> = (0..50)
                .map(|_| match next(5) {
                    0 => Outcome::Failed { reason: "x".into() },
                    1 | 2 => ev(&[next(4) as f64, next(4) as f64], 0.0),
                    _ => ev(&[next(4) as f64, next(4) as f64], next(3) as f64 * 0.5 + 0.5),
                })
                .collect();
            let fast = crate::pareto::ranks(outcomes.len(), |i, j| outcomes[i].dominates(&outcomes[j]));
            let mut brute = vec![usize::MAX; outcomes.len()];
            let mut left: Vec<usize> = (0..outcomes.len()).collect();
            let mut r = 0;
            while !left.is_empty() {
                let front: Vec<usize> = left
                    .iter()
                    .copied()
                    .filter(|&i| !left.iter().any(|&j| outcomes[j].dominates(&outcomes[i])))
                    .collect();
                for &i in &front {
                    brute[i] = r;
                }
                left.retain(|i| !front.contains(i));
                r += 1;
            }
            assert_eq!(fast, brute);
            // Every feasible outcome ranks before every infeasible one, which ranks before
            // every failure.
            for (i, a) in outcomes.iter().enumerate() {
                for (j, b) in outcomes.iter().enumerate() {
                    if a.class() < b.class() {
                        assert!(fast[i] < fast[j], "{a:?} (rank {}) vs {b:?} (rank {})", fast[i], fast[j]);
                    }
                }
            }
        }
    }

    #[test]
    fn improving_on_the_start_grades_results_that_do_not() {
        let start = [0.3, 0.1];
        let v = |f: &[f64], v: f64| ev(f, v).improving_on(Some(&start)).violation();
        assert_eq!(v(&[0.2, 0.05], 0.0), 0.0);
        // Short by 0.1 on one objective; by 0.1 and 0.2; equal on one.
        for (f, expected) in [([0.4, 0.05], 0.1 / 1.1), ([0.4, 0.3], 0.3 / 1.3)] {
            assert!((v(&f, 0.0) - expected).abs() < 1e-15, "{f:?}");
        }
        assert_eq!(v(&[0.3, 0.05], 0.0), f64::MIN_POSITIVE);
        // Failures move a tier up, above every successful simulation, in the same order.
        assert_eq!(v(&[0.2, 0.05], 0.5), 1.5);
        assert!(v(&[1.0, 1.0], 0.0) < 1.0 && v(&[0.0, 0.0], 1e-9) > 1.0);
        assert_eq!(ev(&[f64::NAN, 0.0], 0.0).improving_on(Some(&start)).class(), Class::Failed);
        let failed = Outcome::Failed { reason: "x".into() };
        assert_eq!(failed.clone().improving_on(Some(&start)), failed);
        assert_eq!(ev(&[0.0, 0.5], 0.0).improving_on(None), ev(&[0.0, 0.5], 0.0));
        // So a result that beats the start dominates every one that does not.
        let better = ev(&[0.29, 0.09], 0.0).improving_on(Some(&start));
        for other in [ev(&[0.0, 0.2], 0.0), ev(&[0.0, 0.0], 0.3)] {
            let other = other.improving_on(Some(&start));
            assert!(better.dominates(&other) && !other.dominates(&better), "{other:?}");
        }
    }

    #[test]
    fn constrained_domination_rules() {
        let feas = ev(&[5.0, 5.0], 0.0);
        let small = ev(&[0.0, 0.0], 0.1);
        let large = ev(&[0.0, 0.0], 1.0);
        let nan = ev(&[f64::NAN, 0.0], 0.0);
        assert!(feas.dominates(&small) && !small.dominates(&feas));
        assert!(small.dominates(&large) && !large.dominates(&small));
        assert!(large.dominates(&nan) && !nan.dominates(&large));
        assert!(!nan.dominates(&nan.clone()));
        assert!(ev(&[1.0, 1.0], 0.0).dominates(&ev(&[1.0, 2.0], 0.0)));
        assert!(!ev(&[1.0, 3.0], 0.0).dominates(&ev(&[2.0, 2.0], 0.0)));
    }
}
