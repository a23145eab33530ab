//! One evaluation of a placement as the optimiser sees it: the scene simulated under a
//! parameter vector, scored against the planning contours, and a failed simulation graded
//! into a constraint violation.
//!
//! The study scored every failed simulation as Dice 0, which tells the optimiser nothing
//! about how near to working a setting was. Here a failure keeps the Dice of the state it
//! reached as its objectives and gets a violation that grows with how badly it failed, in
//! tiers (an unreachable bladder volume is nearer to a usable setting than a solve that did
//! not converge, which is nearer than a padding that could not be swept in, than tangled
//! or inverted tissue, than a divergence), graded within each tier by the failure's own
//! magnitude: `tier + m / (1 + m)`, so tiers never overlap. A loading that did not converge
//! is graded by two measures, each given half the tier: its residual, and the share of the
//! bladder's fill it did not reach. The residual alone was flat: a crawl stopped by the
//! budget ends near a relative residual of 1 however far it got (the first three such
//! evaluations of a `consistent` run graded 1.858-1.879, with their bladders at 31, 248 and
//! 70 cm^3 on the way to 26, 475 and 104), while how much of the fill was reached tells a
//! bladder stuck halfway from one that reached its volume and missed only the force balance.
//!
//! Everything the objectives depend on is deterministic; only the timings differ between
//! machines. A wall-clock timeout is not a result (where it stops depends on the machine),
//! so it is an error here; the iteration budget is what bounds a crawl reproducibly.

use crate::bundle::Bundle;
use crate::distance;
use crate::isosurface::{IsoOptions, extract};
use crate::simulate::{Outcome, Params, Stage, scene_fill, simulate};
use crate::surface::{TriSurface, outer_wall};
use crate::voxelize::voxelize;
use brachyfit_common::outcome::Unscored;
use brachyfit_common::problem::ProblemSpec;
use brachyfit_fem::statics::StaticOptions;
use brachyfit_fem::status::Status;
use brachyfit_fem::sweep::SweepOptions;
use serde::Serialize;
use std::time::{Duration, Instant};

/// RMS samples per organ and evaluation: the study's 200,000 would cost more than the
/// simulation; at 20,000 the sampling error of the RMS is well under one per cent.
pub const RMS_SAMPLES: usize = 20_000;
/// The samples' seed: every evaluation samples alike, so RMS values compare.
const RMS_SEED: u64 = 7;

/// How one evaluation is bounded.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Newton iterations for the padding's sweep and the equilibrium together.
    pub iterations: usize,
    pub wall_clock: Duration,
    /// Threads for the per-element terms: any number gives the same bits.
    pub threads: usize,
}

impl Limits {
    /// A placement problem's bounds, with `threads` for the solve; `None` for any other
    /// problem. The definition's timeout is checked when it is read (`ProblemSpec::space`).
    pub fn of(spec: &ProblemSpec, threads: usize) -> Option<Limits> {
        match spec {
            ProblemSpec::Placement { iterations, timeout_seconds, .. } => Some(Limits {
                iterations: *iterations,
                wall_clock: Duration::from_secs_f64(*timeout_seconds),
                threads: threads.max(1),
            }),
            _ => None,
        }
    }
}

/// A scene bundle with its targets prepared for scoring, evaluated any number of times.
pub struct Evaluation {
    pub bundle: Bundle,
    dice: [crate::dice::Target; 2],
    grid: crate::grid::Grid,
    /// The planning contours as surfaces, for the RMS distance.
    surfaces: [distance::Target; 2],
    statics: StaticOptions,
    sweeping: SweepOptions,
}

/// What one evaluation found.
#[derive(Clone, Debug, Serialize)]
pub struct Scored {
    pub params: Params,
    pub status: Status,
    /// The stage the simulation ended in.
    pub stage: Stage,
    /// Dice of the vagina-uterus and the bladder against the planning contours.
    pub dice: [f64; 2],
    /// RMS distance (mm) from each simulated organ's outer surface to its planning contour.
    pub rms: [f64; 2],
    /// 0 when the simulation succeeded, else the graded failure (module comment).
    pub violation: f64,
    /// The bladder's lumen volume reached (cm^3).
    pub bladder_volume: f64,
    pub iterations: usize,
    /// Of `iterations`, the padding sweep's.
    pub sweep_iterations: usize,
    /// Which padding sphere could not be swept in, and how far it got.
    pub padding_stop: Option<crate::simulate::PaddingStop>,
    pub simulation_seconds: f64,
    pub scoring_seconds: f64,
    /// Each organ's nodes at the end (vagina-uterus, bladder).
    #[serde(skip)]
    pub positions: Vec<Vec<nalgebra::Vector3<f64>>>,
}

impl Scored {
    /// The optimiser's objectives, both minimised.
    pub fn objectives(&self) -> [f64; 2] {
        [1.0 - self.dice[0], 1.0 - self.dice[1]]
    }
}

impl Evaluation {
    pub fn new(bundle: Bundle, limits: Limits) -> Result<Evaluation, String> {
        brachyfit_fem::arithmetic::check().map_err(|e| e.to_string())?;
        let map = bundle.targets.labels()?;
        let labels = [bundle.targets.vagina_uterus, bundle.targets.bladder];
        let target = |label: u16| {
            crate::dice::Target::new(&map, label).ok_or_else(|| format!("the planning map has no label {label}"))
        };
        let dice = [target(labels[0])?, target(labels[1])?];
        let surface = |label: u16| -> Result<distance::Target, String> {
            let parts = extract(&map, &[label], &IsoOptions::default()).map_err(|e| e.to_string())?;
            let mut contour = TriSurface::default();
            parts.into_iter().for_each(|p| contour.append(p));
            distance::Target::new(&contour)
                .ok_or_else(|| format!("the planning contour of label {label} gives no surface"))
        };
        let surfaces = [surface(labels[0])?, surface(labels[1])?];
        let threads = limits.threads.max(1);
        let mut statics = StaticOptions { wall_clock: limits.wall_clock, threads, ..StaticOptions::default() };
        statics.newton.budget = Some(limits.iterations);
        // One Newton solve may spend the whole budget. With the solver's default cap of 400
        // below a budget of 600, a crawl at the full load was cut at 400, then restarted from
        // the start at half the load with 200 left, and failed; let run on, the same
        // evaluation converged in 413 (`consistent`, 200/-300/100 N, 400 cm^3).
        statics.newton.max_iterations = limits.iterations;
        // A padding sphere pressing tissue against the fixed base creeps towards it in ever
        // shorter steps until the budget is spent: on `patient2-venezia` such paddings took
        // 65% of the first generation's time. Giving up once 10 steps have advanced less
        // than a tenth of the path left, 8 of them took 0.44 times the Newton iterations; it
        // would have fired on none of the 18 dearest traced sweeps that got through
        // (`patient1-utrecht`, `patient2-venezia`), whose slowest 10 steps still covered 1.1
        // times what was left (docs/speed.md, session 30).
        let sweeping =
            SweepOptions { wall_clock: limits.wall_clock, threads, stall: Some((10, 0.1)), ..SweepOptions::default() };
        Ok(Evaluation { grid: map.grid.clone(), bundle, dice, surfaces, statics, sweeping })
    }

    /// Simulates and scores `p`; an `Err` is an evaluation with no result.
    pub fn evaluate(&self, p: &Params) -> Result<Scored, Unscored> {
        let b = &self.bundle;
        let out: Outcome = simulate(&b.scene, &b.padding, p, &self.statics, &self.sweeping)
            .map_err(|e| Unscored::Failed(e.to_string()))?;
        if let Status::Timeout { .. } = out.status {
            return Err(Unscored::WallClock(format!("{} (a wall-clock limit, so not a result)", out.status)));
        }
        let simulation_seconds = out.seconds;
        let scoring = Instant::now();
        let (dice, rms) = self.score(&out.positions);
        Ok(Scored {
            params: *p,
            violation: violation(
                &out.status,
                out.stage,
                fill_missed(scene_fill(&b.scene), p.bladder_volume, out.bladder_volume),
            ),
            status: out.status,
            stage: out.stage,
            dice,
            rms,
            bladder_volume: out.bladder_volume,
            iterations: out.iterations,
            sweep_iterations: out.sweep_iterations,
            padding_stop: out.padding_stop,
            simulation_seconds,
            scoring_seconds: scoring.elapsed().as_secs_f64(),
            positions: out.positions,
        })
    }

    /// Dice and RMS distance of both organs at `positions` (a state that is not finite
    /// scores Dice 0 and an infinite distance).
    pub fn score(&self, positions: &[Vec<nalgebra::Vector3<f64>>]) -> ([f64; 2], [f64; 2]) {
        let mut dice = [0.0; 2];
        let mut rms = [f64::INFINITY; 2];
        for k in 0..2 {
            let x = &positions[k];
            if !x.iter().all(|v| v.iter().all(|c| c.is_finite())) {
                continue;
            }
            let outer = outer_wall(&self.bundle.scene.bodies[k].mesh, x);
            if let Ok(runs) = voxelize(&self.grid, &outer.vertices, &outer.triangles) {
                dice[k] = self.dice[k].dice(&runs);
            }
            rms[k] = distance::rms(&outer, &self.surfaces[k], RMS_SAMPLES, RMS_SEED);
        }
        (dice, rms)
    }
}

/// The share of the bladder's fill, from `start` to `target` (cm^3), that `reached` missed:
/// 0 at the target, 1 at the start or further away (and where no volume was reached).
pub fn fill_missed(start: f64, target: f64, reached: f64) -> f64 {
    let share = (reached - target).abs() / (target - start).abs().max(1.0);
    if share.is_finite() { share.min(1.0) } else { 1.0 }
}

/// The graded violation of a simulation's end (module comment). `fill_missed`, as the
/// function of that name computes it, counts only for a loading that did not converge.
pub fn violation(status: &Status, stage: Stage, fill_missed: f64) -> f64 {
    let share = |m: f64| if m.is_finite() { m.max(0.0) / (1.0 + m.max(0.0)) } else { 1.0 };
    let graded = |tier: f64, m: f64| tier + share(m);
    match *status {
        Status::Converged { .. } => 0.0,
        // The bladder's volume short by `shortfall` mm^3: in cm^3.
        Status::Infeasible { shortfall } => graded(0.0, shortfall / 1e3),
        // The residual in decades above the tolerance the solve was asked for, and the
        // fill not reached; half the tier each, and below the next tier even where both
        // are whole (a tier's grade stays below 1).
        Status::NotConverged { residual } if stage == Stage::Loading => {
            let decades = (residual / brachyfit_fem::newton::NewtonOptions::default().tolerance).log10();
            1.0 + 0.5 * share(decades) + 0.499 * fill_missed.clamp(0.0, 1.0)
        }
        // The share of the padding's path not reached.
        Status::NotConverged { residual } => graded(2.0, residual),
        Status::Interpenetration { crossings } => graded(3.0, crossings as f64 / 100.0),
        Status::InvertedElements { count, .. } => graded(3.0, count as f64 / 100.0),
        Status::Diverged { displacement } => graded(4.0, displacement / 100.0),
        // Not a result; `evaluate` refuses it before grading.
        Status::Timeout { .. } => 5.0,
    }
}

/// Both organs' outer regions at `positions` as labels on `grid` (where they overlap, the
/// vagina-uterus's): the masks that Dice scores, as a viewer shows them.
pub fn masks(
    scene: &brachyfit_fem::scene::Scene,
    positions: &[Vec<nalgebra::Vector3<f64>>],
    grid: &crate::grid::Grid,
    labels: [u16; 2],
) -> Result<crate::grid::LabelMap, crate::voxelize::VoxelizeError> {
    let mut masks = crate::grid::LabelMap::new(grid.clone());
    for (k, b) in scene.bodies.iter().enumerate().take(2) {
        let outer = outer_wall(&b.mesh, &positions[k]);
        let runs = voxelize(grid, &outer.vertices, &outer.triangles)?;
        for (l, inside) in masks.labels.iter_mut().zip(runs.mask()) {
            if inside && *l == 0 {
                *l = labels[k];
            }
        }
    }
    Ok(masks)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bundle::{Report, Targets};
    use crate::grid::Grid;
    use crate::quality::Quality;
    use brachyfit_fem::generate::{Applicator, study_scene};
    use nalgebra::Vector3;

    /// A small two-organ scene whose targets are its own start state's masks. Without the
    /// rigid surfaces: at this coarseness the cavity's polyhedron cuts into the organs.
    fn own_start() -> Bundle {
        let mut scene = study_scene(0.1, Applicator::Rod);
        scene.rigid.clear();
        let grid = Grid::axis_aligned([66, 40, 90], [1.0, 1.0, 1.0], Vector3::new(-18.0, -20.0, -44.0));
        let start: Vec<Vec<_>> = scene.bodies.iter().map(|b| b.start_positions().to_vec()).collect();
        let map = masks(&scene, &start, &grid, [1, 2]).unwrap();
        let quality = Quality {
            nodes: 0,
            tets: 0,
            min_dihedral: 0.0,
            max_dihedral: 0.0,
            below_10_degrees: 0,
            volume: 0.0,
            boundary_volumes: vec![],
            problem: None,
        };
        Bundle {
            format: crate::bundle::FORMAT.into(),
            case: "own-start".into(),
            convention: crate::grid::Convention::Ras,
            padding: vec![Vector3::new(0.0, 0.0, -20.0); 4],
            targets: Targets::new(&map, 1, 2),
            scene,
            diagnostic: None,
            report: Report {
                vagina_uterus: quality.clone(),
                bladder: quality,
                cavity_vertices: 0,
                applicator_vertices: 0,
                dropped: [(0, 0.0); 2],
                fixed_nodes: [0; 2],
                spacers: 0,
                insertion_steps: 0,
                applicator_clearance: 0.0,
                start_dice: [1.0; 2],
            },
        }
    }

    fn limits(iterations: usize, threads: usize) -> Limits {
        Limits { iterations, wall_clock: Duration::from_secs(600), threads }
    }

    #[test]
    fn a_scene_scored_against_its_own_start_state_fits_at_rest_and_less_when_pushed() {
        let e = Evaluation::new(own_start(), limits(400, 1)).unwrap();
        let rest = e.evaluate(&Params::defaults(&e.bundle.scene)).unwrap();
        assert!(rest.status.is_converged() && rest.violation == 0.0, "{rest:?}");
        assert!(rest.dice.iter().all(|d| *d > 0.99), "{:?}", rest.dice);
        // The contours are a 1 mm isosurface of the masks: within a voxel of the mesh.
        assert!(rest.rms.iter().all(|r| *r < 0.6), "{:?}", rest.rms);
        let pushed =
            Params { force: [-10.0, 0.0, 5.0], vagina_uterus_modulus: 0.5, ..Params::defaults(&e.bundle.scene) };
        let moved = e.evaluate(&pushed).unwrap();
        assert!(moved.status.is_converged() && moved.violation == 0.0, "{moved:?}");
        assert!(moved.dice[0] < rest.dice[0] - 0.02 && moved.rms[0] > rest.rms[0] + 0.3, "{moved:?}");
        assert_eq!(moved.objectives(), [1.0 - moved.dice[0], 1.0 - moved.dice[1]]);
        // The same bits again, and on two threads.
        let again = Evaluation::new(own_start(), limits(400, 2)).unwrap().evaluate(&pushed).unwrap();
        assert_eq!(again.objectives().map(f64::to_bits), moved.objectives().map(f64::to_bits));
        assert_eq!(again.rms.map(f64::to_bits), moved.rms.map(f64::to_bits));
        // An iteration budget stops the solve at the same iterate, graded as not converged.
        let short = Evaluation::new(own_start(), limits(3, 1)).unwrap();
        let cut = short.evaluate(&pushed).unwrap();
        assert_eq!(cut.iterations, 3, "{cut:?}");
        assert!(matches!(cut.status, Status::NotConverged { .. }) && (1.0..2.0).contains(&cut.violation), "{cut:?}");
        let cut_again = short.evaluate(&pushed).unwrap();
        assert_eq!(cut_again.objectives().map(f64::to_bits), cut.objectives().map(f64::to_bits));
        // The wall clock, unlike the budget, is not a result: it says so, apart from a refusal.
        let hurried = Limits { wall_clock: Duration::ZERO, ..limits(400, 1) };
        let stopped = Evaluation::new(own_start(), hurried).unwrap().evaluate(&pushed).unwrap_err();
        assert!(matches!(&stopped, Unscored::WallClock(r) if r.contains("wall-clock")), "{stopped:?}");
    }

    #[test]
    fn tiers_order_failures_and_grade_within_each() {
        let loading = |s: Status| violation(&s, Stage::Loading, 0.0);
        let order = [
            loading(Status::Converged { residual: 1e-7 }),
            loading(Status::Infeasible { shortfall: 10.0 }),
            loading(Status::Infeasible { shortfall: 1e5 }),
            loading(Status::NotConverged { residual: 1e-5 }),
            loading(Status::NotConverged { residual: 1e-2 }),
            violation(&Status::NotConverged { residual: 1e-2 }, Stage::Loading, 0.5),
            violation(&Status::NotConverged { residual: 1.0 }, Stage::Loading, 0.5),
            violation(&Status::NotConverged { residual: f64::INFINITY }, Stage::Loading, 1.0),
            violation(&Status::NotConverged { residual: 0.1 }, Stage::Padding, 0.0),
            violation(&Status::NotConverged { residual: 0.9 }, Stage::Padding, 0.0),
            loading(Status::Interpenetration { crossings: 3 }),
            loading(Status::InvertedElements { count: 500, min_volume_ratio: -0.1 }),
            loading(Status::Diverged { displacement: 1e3 }),
            loading(Status::Diverged { displacement: f64::INFINITY }),
        ];
        assert_eq!(order[0], 0.0);
        for w in order.windows(2) {
            assert!(w[0] < w[1], "{order:?}");
        }
        assert!(order.iter().all(|v| v.is_finite() && *v <= 5.0));
    }

    #[test]
    fn the_fill_missed_is_a_share_of_the_way_from_the_start_volume() {
        assert_eq!(fill_missed(44.0, 400.0, 400.0), 0.0);
        assert!((fill_missed(44.0, 400.0, 222.0) - 0.5).abs() < 1e-12);
        assert_eq!(fill_missed(44.0, 400.0, 44.0), 1.0);
        // Emptied instead of filled, or not reached at all (a padding failure's NaN).
        assert_eq!(fill_missed(44.0, 400.0, 30.0), 1.0);
        assert_eq!(fill_missed(44.0, 400.0, f64::NAN), 1.0);
        // A target at the start volume: the miss in cm^3, whole from 1 cm^3 on.
        assert!((fill_missed(44.0, 44.0, 44.25) - 0.25).abs() < 1e-12);
    }
}
