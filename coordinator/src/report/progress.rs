//! How each run got where it ended: the hypervolume of its successful evaluations' front
//! after every evaluation, and the share of each generation that succeeded. A front shows
//! where a run stopped; only its progress shows whether more evaluations would have bought
//! more, which is what a study's budget should be chosen by.
//!
//! The hypervolume is the area that the front dominates in Dice space from (0, 0), the
//! reference the selection uses: 1 is both organs matched exactly, and the pre-optimisation
//! state alone scores the product of its two Dice values.

use super::chart::{axes_counting, clear_corner, last, legend, range};
use super::figure::{FAMILY, error};
use super::front::Solution;
use crate::quality::DICE_REFERENCE as REFERENCE;
use anyhow::Result;
use brachyfit_common::hypervolume::hypervolume_2d;
use brachyfit_common::pareto::dominates;
use plotters::coord::Shift;
use plotters::prelude::*;

pub const SIZE: (u32, u32) = (900, 700);

/// One run's progress, its evaluations with a result in store order (generation, then
/// index: the order the optimiser asked for them, whichever worker finished first).
#[derive(Clone, Debug, PartialEq)]
pub struct RunProgress {
    pub run: i64,
    /// After the first, second, ... evaluation: the hypervolume of the feasible ones so far
    /// (those the optimiser's archive may hold: as status measures it).
    pub hypervolume: Vec<f64>,
    /// Per generation: its number, the evaluations up to its end, and the share of its
    /// evaluations that succeeded (violation 0).
    pub generations: Vec<(u64, usize, f64)>,
}

impl RunProgress {
    /// The evaluation (counted from 1) after which the hypervolume last grew.
    pub fn last_improved(&self) -> Option<usize> {
        let h = &self.hypervolume;
        (0..h.len()).rev().find(|&k| h[k] > if k == 0 { 0.0 } else { h[k - 1] }).map(|k| k + 1)
    }
}

/// The hypervolume of the pre-optimisation state's Dice values alone.
pub fn start_hypervolume(start_dice: [f64; 2]) -> f64 {
    hypervolume_2d(&[[1.0 - start_dice[0], 1.0 - start_dice[1]]], REFERENCE)
}

/// Every run's progress, in run order.
pub fn progress(solutions: &[Solution]) -> Vec<RunProgress> {
    let mut order: Vec<&Solution> = solutions.iter().collect();
    order.sort_by_key(|s| s.id);
    let mut runs: Vec<RunProgress> = Vec::new();
    let mut front: Vec<[f64; 2]> = Vec::new();
    let mut generation = (0u64, 0usize, 0usize); // number, evaluations, successes
    for s in order {
        if runs.last().is_none_or(|r| r.run != s.id.run) {
            close(&mut runs, generation);
            runs.push(RunProgress { run: s.id.run, hypervolume: vec![], generations: vec![] });
            front.clear();
            generation = (s.id.generation, 0, 0);
        } else if s.id.generation != generation.0 {
            close(&mut runs, generation);
            generation = (s.id.generation, 0, 0);
        }
        let r = runs.last_mut().expect("pushed above");
        let p = s.objectives;
        generation.1 += 1;
        if s.violation == 0.0 {
            generation.2 += 1;
        }
        if s.feasible && !front.iter().any(|q| *q == p || dominates(q, &p)) {
            front.retain(|q| !dominates(&p, q));
            front.push(p);
        }
        r.hypervolume.push(hypervolume_2d(&front, REFERENCE));
    }
    close(&mut runs, generation);
    runs
}

/// Ends the last run's open generation `(number, evaluations, successes)`, if it has any.
fn close(runs: &mut [RunProgress], (number, evaluations, successes): (u64, usize, usize)) {
    if let Some(r) = runs.last_mut().filter(|_| evaluations > 0) {
        r.generations.push((number, r.hypervolume.len(), successes as f64 / evaluations as f64));
    }
}

/// `run,evaluation,hypervolume`, a row per evaluation with a result.
pub fn csv(runs: &[RunProgress]) -> String {
    let mut out = String::from("run,evaluation,hypervolume\n");
    for r in runs {
        for (k, h) in r.hypervolume.iter().enumerate() {
            out.push_str(&format!("{},{},{h}\n", r.run, k + 1));
        }
    }
    out
}

pub struct ProgressChart<'a> {
    pub case: &'a str,
    pub runs: &'a [RunProgress],
    pub start: f64,
}

pub fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, c: &ProgressChart) -> Result<()> {
    root.fill(&WHITE).map_err(error)?;
    let longest = c.runs.iter().map(|r| r.hypervolume.len()).max().unwrap_or(0).max(1) as f64;
    let (top, bottom) = root.split_vertically(SIZE.1 * 3 / 5);
    let values = c.runs.iter().flat_map(|r| r.hypervolume.iter().copied()).chain([c.start]);
    let mut chart = ChartBuilder::on(&top)
        .caption(format!("{}: progress of {} run(s)", c.case, c.runs.len()), (FAMILY, 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..longest, range(values, 0.0, 1.0))
        .map_err(error)?;
    axes_counting(&mut chart, "evaluations", "hypervolume (Dice space, from 0, 0)", true)?;
    let mut labels = Vec::new();
    // One colour for every run: twenty runs in twenty colours would say nothing more.
    let ink = if c.runs.len() > 1 { RGBColor(120, 120, 120) } else { BLACK };
    for (k, r) in c.runs.iter().enumerate() {
        // A step at each evaluation that grew the front: nothing lies between two.
        let line = r.hypervolume.iter().enumerate().flat_map(|(i, &h)| {
            let before = if i == 0 { 0.0 } else { r.hypervolume[i - 1] };
            [((i + 1) as f64, before), ((i + 1) as f64, h)]
        });
        let series = chart.draw_series(LineSeries::new(line, ink.stroke_width(2))).map_err(error)?;
        if k == 0 {
            let best = c.runs.iter().filter_map(|r| r.hypervolume.last()).fold(0.0f64, |a, &b| a.max(b));
            series
                .label(last(&mut labels, format!("each run (best {best:.3})")))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], ink.stroke_width(2)));
        }
    }
    let red = RGBColor(200, 0, 0);
    chart
        .draw_series(DashedLineSeries::new([(0.0, c.start), (longest, c.start)], 8, 5, red.stroke_width(2)))
        .map_err(error)?
        .label(last(&mut labels, format!("pre-optimisation ({:.3})", c.start)))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], red.stroke_width(2)));
    use SeriesLabelPosition::{LowerLeft, LowerRight, UpperLeft, UpperRight};
    // A run's hypervolume rises from the lower left; the start's line runs across.
    let corners = [LowerRight, UpperLeft, LowerLeft, UpperRight];
    let points: Vec<(f64, f64)> = c
        .runs
        .iter()
        .flat_map(|r| r.hypervolume.iter().enumerate().map(|(i, &h)| ((i + 1) as f64, h)))
        .chain([(0.0, c.start), (0.5 * longest, c.start), (longest, c.start)])
        .collect();
    let corner = clear_corner(&chart, &points, &labels, corners.clone());
    legend(&mut chart, corner)?;

    let mut lower = ChartBuilder::on(&bottom)
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..longest, 0.0..1.05)
        .map_err(error)?;
    axes_counting(
        &mut lower,
        "evaluations (each generation at its last; the last may be open)",
        "share succeeded",
        true,
    )?;
    let label = "a generation's evaluations that succeeded".to_string();
    let shares: Vec<Vec<(f64, f64)>> =
        c.runs.iter().map(|r| r.generations.iter().map(|&(_, n, share)| (n as f64, share)).collect()).collect();
    for (k, points) in shares.iter().enumerate() {
        lower.draw_series(LineSeries::new(points.iter().copied(), ink.stroke_width(1))).map_err(error)?;
        let series = lower.draw_series(points.iter().map(|&p| Circle::new(p, 4, ink.filled()))).map_err(error)?;
        if k == 0 {
            series.label(label.clone()).legend(move |(x, y)| Circle::new((x + 10, y), 4, ink.filled()));
        }
    }
    let corner = clear_corner(&lower, &shares.concat(), &[label], corners);
    legend(&mut lower, corner)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::front::Id;

    fn solution(run: i64, generation: u64, index: u32, dice: [f64; 2], violation: f64) -> Solution {
        Solution::example(Id { run, generation, index }, dice, violation)
    }

    #[test]
    fn the_hypervolume_grows_with_each_success_that_widens_the_front_in_store_order() {
        // Stored out of order, as results arrive; a failure and a dominated success add
        // nothing, a second run starts from nothing.
        let s = vec![
            solution(1, 1, 0, [0.5, 0.5], 0.0),
            solution(1, 0, 1, [0.9, 0.9], 1.4),
            solution(1, 0, 0, [0.4, 0.8], 0.0),
            solution(1, 1, 1, [0.3, 0.3], 0.0),
            solution(2, 0, 0, [0.6, 0.6], 0.0),
        ];
        let p = progress(&s);
        assert_eq!(p.len(), 2);
        let close = |a: &[f64], b: &[f64]| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12);
        // 0.4 x 0.8, then unchanged by the failure, then the union with 0.5 x 0.5, unchanged.
        let union = 0.32 + 0.1 * 0.5;
        assert!(close(&p[0].hypervolume, &[0.32, 0.32, union, union]), "{:?}", p[0].hypervolume);
        assert_eq!(p[0].generations, vec![(0, 2, 0.5), (1, 4, 1.0)]);
        assert_eq!(p[0].last_improved(), Some(3));
        assert!(close(&p[1].hypervolume, &[0.36]));
        assert_eq!(p[1].generations, vec![(0, 1, 1.0)]);
        assert!((start_hypervolume([0.75, 0.9]) - 0.675).abs() < 1e-12);
    }

    #[test]
    fn the_chart_draws_several_runs_and_an_open_generation() {
        let mut s: Vec<Solution> =
            (0..30u32).map(|i| solution(1, (i / 8) as u64, i % 8, [0.02 * i as f64, 0.5], 0.0)).collect();
        s.extend((0..5u32).map(|i| solution(2, 0, i, [0.5, 0.1 * i as f64], if i % 2 == 0 { 0.0 } else { 1.5 })));
        let runs = progress(&s);
        crate::report::figure::register_font();
        let mut buffer = vec![255u8; SIZE.0 as usize * SIZE.1 as usize * 3];
        {
            let root = BitMapBackend::with_buffer(&mut buffer, SIZE).into_drawing_area();
            draw(&root, &ProgressChart { case: "test", runs: &runs, start: start_hypervolume([0.7, 0.9]) }).unwrap();
            root.present().unwrap();
        }
        assert!(buffer.iter().any(|&b| b != 255));
    }

    #[test]
    fn a_run_without_a_success_stays_at_zero_and_never_improved() {
        let p = progress(&[solution(1, 0, 0, [0.9, 0.9], 2.1), solution(1, 0, 1, [0.8, 0.9], 1.2)]);
        assert_eq!(p[0].hypervolume, vec![0.0, 0.0]);
        assert_eq!(p[0].last_improved(), None);
        assert_eq!(p[0].generations, vec![(0, 2, 0.0)]);
    }
}
