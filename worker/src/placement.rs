//! The applicator placement as a worker evaluates it: the scene bundle's simulation under
//! the study's ten parameters, scored by `brachyfit_case::evaluation`, with the status, Dice,
//! RMS distances, iterations and timings reported beside the objectives.

use crate::evaluator::{Evaluated, Evaluator};
use brachyfit_case::bundle::Bundle;
use brachyfit_case::evaluation::{Evaluation, Limits};
use brachyfit_case::simulate::Params;
use brachyfit_common::outcome::Unscored;

pub struct Placement(Evaluation);

impl Placement {
    /// Prepares the targets once (Dice tables, contour surfaces): half a second on the
    /// phantoms.
    pub fn new(bundle: Bundle, limits: Limits) -> Result<Placement, String> {
        Ok(Placement(Evaluation::new(bundle, limits)?))
    }
}

impl Evaluator for Placement {
    fn evaluate(&self, params: &[f64]) -> Result<Evaluated, Unscored> {
        let p = Params::from_vector(params)?;
        let s = self.0.evaluate(&p)?;
        let details = serde_json::json!({
            "status": s.status.name(),
            "detail": s.status.to_string(),
            "stage": s.stage,
            "dice": s.dice,
            "rms": s.rms,
            "bladder_volume": s.bladder_volume,
            "iterations": s.iterations,
            "sweep_iterations": s.sweep_iterations,
            "padding_stop": s.padding_stop,
            "simulation_seconds": s.simulation_seconds,
            "scoring_seconds": s.scoring_seconds,
        });
        Ok(Evaluated {
            objectives: s.objectives().to_vec(),
            violation: s.violation,
            details: Some(details.to_string()),
        })
    }
}
