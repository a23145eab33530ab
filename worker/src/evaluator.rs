//! What turns a parameter vector into objectives: the benchmark problems, the external
//! command and the applicator placement.

use std::time::Duration;

use crate::external::External;
use crate::placement::Placement;
use brachyfit_case::bundle::Bundle;
use brachyfit_common::benchmark::Benchmark;
use brachyfit_common::outcome::Unscored;
use brachyfit_common::problem::{ProblemError, ProblemSpec};

/// A successful evaluation: objectives (minimised) and constraint violation (0 = feasible).
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluated {
    pub objectives: Vec<f64>,
    pub violation: f64,
    /// What the evaluator reports beside them (a JSON object), stored with the result.
    pub details: Option<String>,
}

pub trait Evaluator: Send + Sync {
    /// Evaluates one vector.
    fn evaluate(&self, params: &[f64]) -> Result<Evaluated, Unscored>;
}

struct BenchmarkEvaluator(Benchmark);

impl Evaluator for BenchmarkEvaluator {
    fn evaluate(&self, params: &[f64]) -> Result<Evaluated, Unscored> {
        self.0.space().validate(params).map_err(|e| e.to_string())?;
        let f = self.0.evaluate(params).map_err(|e| e.to_string())?;
        Ok(Evaluated { objectives: f.to_vec(), violation: 0.0, details: None })
    }
}

/// The evaluator a problem definition calls for; a placement needs its scene bundle and
/// solves on `threads` threads (any number gives the same bits).
pub fn for_problem(
    spec: &ProblemSpec,
    scene: Option<Bundle>,
    threads: usize,
) -> Result<Box<dyn Evaluator>, ProblemError> {
    match spec {
        ProblemSpec::Placement { .. } => {
            spec.space()?;
            let bundle = scene.ok_or_else(|| ProblemError::Placement("the scene bundle is missing".into()))?;
            let limits = brachyfit_case::evaluation::Limits::of(spec, threads).expect("a placement");
            Ok(Box::new(Placement::new(bundle, limits).map_err(ProblemError::Placement)?))
        }
        ProblemSpec::Benchmark { problem, dims } => Ok(Box::new(BenchmarkEvaluator(Benchmark::new(*problem, *dims)?))),
        ProblemSpec::External { command, objectives, timeout_seconds, startup_seconds, .. } => {
            spec.space()?;
            let timeout = Duration::from_secs_f64(*timeout_seconds);
            let startup = startup_seconds.map_or(timeout, Duration::from_secs_f64);
            Ok(Box::new(External::new(command.clone(), *objectives, timeout, startup)))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use brachyfit_common::benchmark::Kind;

    #[test]
    fn benchmark_evaluator() {
        let e = for_problem(&ProblemSpec::Benchmark { problem: Kind::Zdt1, dims: 3 }, None, 1).unwrap();
        assert_eq!(
            e.evaluate(&[0.25, 0.0, 0.0]).unwrap(),
            Evaluated { objectives: vec![0.25, 0.5], violation: 0.0, details: None }
        );
        assert!(matches!(e.evaluate(&[0.25]).unwrap_err(), Unscored::Failed(r) if r.contains("3 parameters")));
    }
}
