//! How good a run's front is, as one number: the hypervolume it dominates below a reference
//! point fixed per kind of problem. A status line and the report both carry it, so that a
//! run of many hours can be watched for whether its budget still buys anything; the number
//! only compares runs of one problem, so the reference point belongs to the problem's kind.

use brachyfit_common::hypervolume::hypervolume_2d;
use brachyfit_common::problem::ProblemSpec;

/// A placement's objectives are `1 - Dice` per organ: Dice 0 on both is the worst a
/// setting can do, so the hypervolume is the area dominated in Dice space from (0, 0), 1
/// when both organs match exactly.
pub const DICE_REFERENCE: [f64; 2] = [1.0, 1.0];

/// The ZDT literature's reference point, used for every benchmark problem.
pub const BENCHMARK_REFERENCE: [f64; 2] = [1.1, 1.1];

/// The reference point runs of `spec` are measured at; `None` for an external problem,
/// whose objectives' ranges brachyfit does not know, or one with other than two objectives.
pub fn reference(spec: &ProblemSpec) -> Option<[f64; 2]> {
    match spec {
        ProblemSpec::Placement { .. } => Some(DICE_REFERENCE),
        ProblemSpec::Benchmark { .. } if spec.objectives() == 2 => Some(BENCHMARK_REFERENCE),
        _ => None,
    }
}

/// The hypervolume of a front of two-objective vectors below `reference`; 0 for no points.
pub fn hypervolume<'a>(front: impl IntoIterator<Item = &'a [f64]>, reference: [f64; 2]) -> f64 {
    let points: Vec<[f64; 2]> = front.into_iter().filter(|f| f.len() == 2).map(|f| [f[0], f[1]]).collect();
    hypervolume_2d(&points, reference)
}

#[cfg(test)]
mod tests {
    use super::*;
    use brachyfit_common::benchmark::Kind;

    #[test]
    fn references_follow_the_kind_of_problem() {
        let zdt = ProblemSpec::Benchmark { problem: Kind::Zdt1, dims: 30 };
        assert_eq!(reference(&zdt), Some(BENCHMARK_REFERENCE));
        let placement = ProblemSpec::Placement {
            scene: "0".repeat(64),
            case: "consistent".into(),
            iterations: 600,
            timeout_seconds: 600.0,
            improve_on: None,
        };
        assert_eq!(reference(&placement), Some(DICE_REFERENCE));
        let external = ProblemSpec::External {
            command: vec!["sim".into()],
            params: vec![],
            objectives: 2,
            timeout_seconds: 1.0,
            startup_seconds: None,
        };
        assert_eq!(reference(&external), None);
    }

    #[test]
    fn hypervolume_of_a_staircase_and_of_nothing() {
        let front: [&[f64]; 2] = [&[0.2, 0.6], &[0.5, 0.1]];
        // 0.8 * 0.4 for the first point, then 0.5 * 0.5 below its step.
        let h = hypervolume(front, DICE_REFERENCE);
        assert!((h - (0.8 * 0.4 + 0.5 * 0.5)).abs() < 1e-15, "{h}");
        assert_eq!(hypervolume(std::iter::empty::<&[f64]>(), DICE_REFERENCE), 0.0);
    }
}
