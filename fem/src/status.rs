//! How a simulation ended, with a number that says by how much.
//!
//! The optimiser turns a non-converged status into a graded constraint violation, so every
//! failure carries a magnitude in the units of what went wrong, not a flag.

use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "kebab-case")]
pub enum Status {
    /// Equilibrium within tolerance; `residual` relative to the largest nodal force.
    Converged { residual: f64 },
    /// Non-finite values or runaway motion; `displacement` in mm (infinite if non-finite).
    Diverged { displacement: f64 },
    /// The end state has tetrahedra with `J <= 0`.
    InvertedElements { count: usize, min_volume_ratio: f64 },
    /// Surfaces cross in the end state (possible only if the start state crossed).
    Interpenetration { crossings: usize },
    /// Iteration budget spent; `residual` relative to the largest nodal force.
    NotConverged { residual: f64 },
    /// Wall-clock budget spent.
    Timeout { residual: f64, seconds: f64 },
    /// A lumen volume that the surroundings do not allow; `shortfall` in mm^3.
    Infeasible { shortfall: f64 },
}

impl Status {
    pub fn is_converged(&self) -> bool {
        matches!(self, Status::Converged { .. })
    }

    pub fn name(&self) -> &'static str {
        match self {
            Status::Converged { .. } => "converged",
            Status::Diverged { .. } => "diverged",
            Status::InvertedElements { .. } => "inverted-elements",
            Status::Interpenetration { .. } => "interpenetration",
            Status::NotConverged { .. } => "not-converged",
            Status::Timeout { .. } => "timeout",
            Status::Infeasible { .. } => "infeasible",
        }
    }

    /// The size of the failure, in the variant's units (0 when converged).
    pub fn magnitude(&self) -> f64 {
        match *self {
            Status::Converged { .. } => 0.0,
            Status::Diverged { displacement } => displacement,
            Status::InvertedElements { count, .. } => count as f64,
            Status::Interpenetration { crossings } => crossings as f64,
            Status::NotConverged { residual } | Status::Timeout { residual, .. } => residual,
            Status::Infeasible { shortfall } => shortfall,
        }
    }
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Status::Converged { residual } => write!(f, "converged (residual {residual:.1e})"),
            Status::Diverged { displacement } => write!(f, "diverged (displacement {displacement:.3e} mm)"),
            Status::InvertedElements { count, min_volume_ratio } => {
                write!(f, "{count} inverted elements (min J {min_volume_ratio:.3})")
            }
            Status::Interpenetration { crossings } => write!(f, "{crossings} surface crossings"),
            Status::NotConverged { residual } => write!(f, "not converged (residual {residual:.1e})"),
            Status::Timeout { residual, seconds } => {
                write!(f, "timed out after {seconds:.1} s (residual {residual:.1e})")
            }
            Status::Infeasible { shortfall } => write!(f, "infeasible (volume short by {shortfall:.1} mm^3)"),
        }
    }
}
