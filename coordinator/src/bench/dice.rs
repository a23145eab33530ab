//! `brachyfit bench dice`: the cost of the objectives. Both organs of the study-size scene
//! are voxelised on the full planning grid (432 x 432 x 40 voxels of 0.5324 x 0.5324 x 4 mm)
//! and scored against a target label map, as every evaluation does.

use anyhow::{Context, Result};
use brachyfit_case::dice::Target;
use brachyfit_case::grid::{Grid, LabelMap};
use brachyfit_case::voxelize::voxelize;
use brachyfit_fem::generate::{Applicator, study_scene};
use nalgebra::Vector3;
use serde::Serialize;
use std::time::Instant;

#[derive(Debug, Serialize)]
pub struct Figures {
    pub grid: [usize; 3],
    pub triangles: [usize; 2],
    /// Preparing both targets' prefix counts, once per run (s).
    pub target_seconds: f64,
    /// One evaluation: both organs voxelised and scored (s), median and all repeats.
    pub median_seconds: f64,
    pub runs: Vec<f64>,
    pub dice: [f64; 2],
}

type Surface = (Vec<Vector3<f64>>, Vec<[u32; 3]>);

pub fn run(repeats: usize) -> Result<Figures> {
    let grid = Grid::axis_aligned([432, 432, 40], [0.5324, 0.5324, 4.0], Vector3::new(-115.0, -115.0, -80.0));
    let scene = study_scene(1.0, Applicator::Rod);
    let organs: Vec<Surface> = scene
        .bodies
        .iter()
        .map(|b| {
            let outer =
                b.mesh.surfaces().into_iter().find(|s| !s.is_lumen()).context("a body without an outer wall")?;
            Ok((b.mesh.nodes.clone(), outer.triangles))
        })
        .collect::<Result<_>>()?;
    // The targets: the organs moved and swollen, as a planning contour differs from a
    // simulation.
    let mut target = LabelMap::new(grid.clone());
    for (label, (v, t)) in organs.iter().enumerate() {
        let centre = v.iter().sum::<Vector3<f64>>() / v.len() as f64;
        let moved: Vec<_> = v.iter().map(|x| centre + (x - centre) * 1.06 + Vector3::new(1.5, -2.0, 3.0)).collect();
        for (l, inside) in target.labels.iter_mut().zip(voxelize(&grid, &moved, t)?.mask()) {
            if inside {
                *l = label as u16 + 1;
            }
        }
    }
    let start = Instant::now();
    let targets: Vec<Target> =
        (1..=2).map(|l| Target::new(&target, l).context("an empty target")).collect::<Result<_>>()?;
    let target_seconds = start.elapsed().as_secs_f64();
    let mut runs = Vec::new();
    let mut dice = [0.0; 2];
    for _ in 0..repeats.max(1) {
        let start = Instant::now();
        for (k, ((v, t), target)) in organs.iter().zip(&targets).enumerate() {
            dice[k] = target.dice(&voxelize(&grid, v, t)?);
        }
        runs.push(start.elapsed().as_secs_f64());
    }
    let mut sorted = runs.clone();
    sorted.sort_by(f64::total_cmp);
    Ok(Figures {
        grid: grid.dims,
        triangles: [organs[0].1.len(), organs[1].1.len()],
        target_seconds,
        median_seconds: sorted[sorted.len() / 2],
        runs,
        dice,
    })
}
