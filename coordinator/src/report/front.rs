//! Which evaluations a report shows: each run's approximation front, the fronts of all runs
//! aggregated per case, the five solutions spread along it by greedy hypervolume subset
//! selection, and the solution with the best average Dice. Pure: it reads records and
//! returns indices, so it is tested without a database.

use crate::quality::DICE_REFERENCE;
use brachyfit_common::hypervolume::greedy_subset;
use brachyfit_common::pareto::dominates;
use std::fmt;
use std::str::FromStr;

/// How many solutions the report picks along a front (the study's five).
pub const SELECTED: usize = 5;

/// An evaluation's identity in the store: run, generation and index, written `R-G-I`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Id {
    pub run: i64,
    pub generation: u64,
    pub index: u32,
}

impl fmt::Display for Id {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}-{}-{}", self.run, self.generation, self.index)
    }
}

impl FromStr for Id {
    type Err = String;
    fn from_str(s: &str) -> Result<Id, String> {
        let parts: Vec<&str> = s.split('-').collect();
        let bad =
            || format!("`{s}` is not a solution id: the report's tables write them RUN-GENERATION-INDEX, e.g. 1-0-3");
        let [run, generation, index] = parts[..] else { return Err(bad()) };
        Ok(Id {
            run: run.parse().map_err(|_| bad())?,
            generation: generation.parse().map_err(|_| bad())?,
            index: index.parse().map_err(|_| bad())?,
        })
    }
}

/// One evaluation with a result, as the report uses it.
#[derive(Clone, Debug)]
pub struct Solution {
    pub id: Id,
    pub params: Vec<f64>,
    /// The objectives as stored (`1 - Dice` per organ).
    pub objectives: [f64; 2],
    /// Dice of the vagina-uterus and the bladder.
    pub dice: [f64; 2],
    /// RMS surface distances (mm), where the evaluator reported finite ones.
    pub rms: [Option<f64>; 2],
    /// The violation as the worker reported it: 0 where the simulation succeeded.
    pub violation: f64,
    /// Feasible as the optimiser ranked it: the simulation succeeded and, where its run
    /// asked for it (`improve_on`), beat the start on both organs.
    pub feasible: bool,
    pub status: String,
    /// Where the simulation ended (`padding` or `loading`), as the evaluator reported it.
    pub stage: String,
    pub seconds: f64,
}

#[cfg(test)]
impl Solution {
    /// A converged result for the report's tests, feasible where its violation is 0 (no
    /// start to beat), with the fields nothing there reads left empty.
    pub(crate) fn example(id: Id, dice: [f64; 2], violation: f64) -> Solution {
        Solution {
            id,
            params: vec![],
            objectives: [1.0 - dice[0], 1.0 - dice[1]],
            dice,
            rms: [None, None],
            violation,
            feasible: violation == 0.0,
            status: "converged".into(),
            stage: "loading".into(),
            seconds: 1.0,
        }
    }
}

/// Which solutions the fronts are of.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pool {
    /// The feasible ones, as the optimiser ranked them.
    Feasible,
    /// No simulation beat the start on both organs where that was asked: those that
    /// succeeded stand in.
    Succeeded,
    /// No simulation succeeded: those of the least violation stand in.
    LeastViolation,
}

/// What the report shows of one case, as indices into its solutions.
#[derive(Clone, Debug, PartialEq)]
pub struct Fronts {
    pub pool: Pool,
    /// Per run (in run order), its non-dominated solutions, by Dice of the vagina-uterus.
    pub runs: Vec<(i64, Vec<usize>)>,
    /// The non-dominated solutions of all runs together, by Dice of the vagina-uterus.
    pub aggregated: Vec<usize>,
    /// Up to five along the aggregated front, by Dice of the vagina-uterus.
    pub selected: Vec<usize>,
    /// The aggregated front's solution with the highest mean Dice.
    pub best_average: Option<usize>,
}

/// The fronts of one case's `solutions`: of the feasible ones when there is one, else of the
/// successful simulations, else of the smallest violation; `pool` says which.
pub fn fronts(solutions: &[Solution]) -> Fronts {
    let least = solutions.iter().map(|s| s.violation).fold(f64::INFINITY, f64::min);
    let kind = if solutions.iter().any(|s| s.feasible) {
        Pool::Feasible
    } else if least == 0.0 {
        Pool::Succeeded
    } else {
        Pool::LeastViolation
    };
    let admits = |s: &Solution| match kind {
        Pool::Feasible => s.feasible,
        Pool::Succeeded => s.violation == 0.0,
        Pool::LeastViolation => s.violation == least,
    };
    let pool: Vec<usize> = (0..solutions.len()).filter(|&i| admits(&solutions[i])).collect();
    let front_of = |members: &[usize]| -> Vec<usize> {
        let mut front: Vec<usize> = members
            .iter()
            .copied()
            .filter(|&i| !members.iter().any(|&j| dominates(&solutions[j].objectives, &solutions[i].objectives)))
            .collect();
        front.sort_by(|&a, &b| {
            solutions[a].dice[0].total_cmp(&solutions[b].dice[0]).then(solutions[a].id.cmp(&solutions[b].id))
        });
        front
    };
    let mut run_ids: Vec<i64> = pool.iter().map(|&i| solutions[i].id.run).collect();
    run_ids.sort_unstable();
    run_ids.dedup();
    let runs: Vec<(i64, Vec<usize>)> = run_ids
        .iter()
        .map(|&r| (r, front_of(&pool.iter().copied().filter(|&i| solutions[i].id.run == r).collect::<Vec<_>>())))
        .collect();
    let aggregated = front_of(&runs.iter().flat_map(|(_, f)| f.iter().copied()).collect::<Vec<_>>());
    // Equal points add no hypervolume twice, so a front of repeats still selects one of each.
    let points: Vec<[f64; 2]> = aggregated.iter().map(|&i| solutions[i].objectives).collect();
    let mut selected: Vec<usize> =
        greedy_subset(&points, DICE_REFERENCE, SELECTED).into_iter().map(|k| aggregated[k]).collect();
    if selected.is_empty() {
        // A front at Dice 0 adds no hypervolume; its first point still stands for it.
        selected.extend(aggregated.first());
    }
    selected.sort_by(|&a, &b| solutions[a].dice[0].total_cmp(&solutions[b].dice[0]));
    let mean = |i: usize| 0.5 * (solutions[i].dice[0] + solutions[i].dice[1]);
    let best_average = aggregated.iter().copied().reduce(|a, b| if mean(b) > mean(a) { b } else { a });
    Fronts { pool: kind, runs, aggregated, selected, best_average }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn solution(run: i64, index: u32, dice: [f64; 2], violation: f64) -> Solution {
        Solution::example(Id { run, generation: 0, index }, dice, violation)
    }

    #[test]
    fn runs_fronts_aggregate_and_five_spread_along_the_front_are_selected() {
        let mut s = Vec::new();
        // Run 1: a front of eight trading Dice, plus one dominated point and one infeasible.
        for k in 0..8u32 {
            let a = 0.6 + 0.04 * k as f64;
            s.push(solution(1, k, [a, 1.5 - a], 0.0));
        }
        s.push(solution(1, 8, [0.6, 0.6], 0.0));
        s.push(solution(1, 9, [0.99, 0.99], 1.5));
        // Run 2 adds one point that beats run 1's around the middle.
        s.push(solution(2, 0, [0.75, 0.8], 0.0));
        let f = fronts(&s);
        assert_eq!(f.pool, Pool::Feasible);
        assert_eq!(f.runs.len(), 2);
        assert_eq!(f.runs[0].1, (0..8).collect::<Vec<_>>());
        assert_eq!(f.runs[1].1, vec![10]);
        // The infeasible point, the dominated one and those run 2 beats are not on the front.
        assert!(!f.aggregated.contains(&9) && !f.aggregated.contains(&8));
        assert!(f.aggregated.contains(&10) && !f.aggregated.contains(&3), "{:?}", f.aggregated);
        assert_eq!(f.aggregated.len(), 8);
        assert_eq!(f.selected.len(), SELECTED);
        assert!(f.selected.windows(2).all(|w| s[w[0]].dice[0] <= s[w[1]].dice[0]));
        assert!(f.selected.iter().all(|i| f.aggregated.contains(i)));
        let mut distinct = f.selected.clone();
        distinct.dedup();
        assert_eq!(distinct.len(), SELECTED);
        assert_eq!(f.best_average, Some(10));
    }

    #[test]
    fn without_a_success_the_least_violation_stands_in() {
        let s = vec![solution(1, 0, [0.8, 0.7], 1.4), solution(1, 1, [0.7, 0.9], 1.2), solution(1, 2, [0.9, 0.9], 2.5)];
        let f = fronts(&s);
        assert_eq!(f.pool, Pool::LeastViolation);
        assert_eq!(f.aggregated, vec![1]);
        assert_eq!(f.selected, vec![1]);
    }

    /// Where a run must beat the start, only those that do are on the front; where none
    /// does yet, the successful simulations stand in rather than a single least-short one.
    #[test]
    fn a_front_that_must_beat_the_start_is_of_those_that_do() {
        let mut s = vec![
            solution(1, 0, [0.95, 0.6], 0.0),
            solution(1, 1, [0.7, 0.95], 0.0),
            solution(1, 2, [0.8, 0.9], 0.0),
            solution(1, 3, [0.99, 0.99], 1.5),
        ];
        let start = [0.75, 0.85];
        for x in &mut s {
            x.feasible = x.violation == 0.0 && x.dice[0] > start[0] && x.dice[1] > start[1];
        }
        let f = fronts(&s);
        assert_eq!((f.pool, f.aggregated.clone(), f.best_average), (Pool::Feasible, vec![2], Some(2)));
        s[2].feasible = false;
        let f = fronts(&s);
        assert_eq!((f.pool, f.aggregated), (Pool::Succeeded, vec![1, 2, 0]));
    }

    #[test]
    fn ids_read_back_and_bad_ones_are_named() {
        let id: Id = "3-12-40".parse().unwrap();
        assert_eq!(id, Id { run: 3, generation: 12, index: 40 });
        assert_eq!(id.to_string(), "3-12-40");
        for bad in ["3-12", "a-1-2", "1-2-3-4", ""] {
            assert!(bad.parse::<Id>().unwrap_err().contains("RUN-GENERATION-INDEX"));
        }
    }
}
