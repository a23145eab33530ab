//! One simulated placement: a prepared scene under the study's ten parameters. The padding
//! spheres grow from points to their diameters first (a sphere cannot appear full-size
//! without crossing the wall), then the force and the bladder's fill are applied to
//! equilibrium with the spheres in place.

use crate::bundle::Targets;
use crate::surface::outer_wall;
use crate::voxelize::voxelize;
use brachyfit_fem::scene::{Scene, SceneError, Sphere};
use brachyfit_fem::statics::{StaticOptions, solve};
use brachyfit_fem::status::Status;
use brachyfit_fem::sweep::{Motion, SweepOptions, sweep};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

type V = Vector3<f64>;

/// The study's parameters, in its units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Total external force on the vagina-uterus (N).
    pub force: [f64; 3],
    /// Young's modulus of the vagina-uterus (N/mm^2).
    pub vagina_uterus_modulus: f64,
    /// Padding-sphere diameters (mm).
    pub padding: [f64; 4],
    /// Young's modulus of the bladder (N/mm^2).
    pub bladder_modulus: f64,
    /// The bladder's filled lumen volume (cm^3).
    pub bladder_volume: f64,
}

/// Below this radius (mm) a padding sphere is left out: it would push nothing.
const POINT: f64 = 0.05;

#[derive(Clone, Debug)]
pub struct Outcome {
    pub status: Status,
    /// Per body (vagina-uterus, bladder), its nodes' end positions.
    pub positions: Vec<Vec<V>>,
    pub bladder_volume: f64,
    pub seconds: f64,
}

/// Sets `scene`'s materials, loads and lumen target from `p`.
pub fn parameterised(scene: &Scene, p: &Params) -> Scene {
    let mut s = scene.clone();
    s.bodies[0].material.youngs_modulus = p.vagina_uterus_modulus;
    s.bodies[0].force = V::from(p.force);
    s.bodies[1].material.youngs_modulus = p.bladder_modulus;
    s.bodies[1].lumen_volume = Some(p.bladder_volume * 1e3);
    s
}

pub fn simulate(
    scene: &Scene,
    padding: &[V],
    p: &Params,
    statics: &StaticOptions,
    sweeping: &SweepOptions,
) -> Result<Outcome, SceneError> {
    let started = std::time::Instant::now();
    let mut s = parameterised(scene, p);
    let motions: Vec<Motion> = padding
        .iter()
        .zip(p.padding)
        .filter(|(_, d)| d / 2.0 > POINT)
        .map(|(&c, d)| Motion { from: Sphere { center: c, radius: POINT }, to: Sphere { center: c, radius: d / 2.0 } })
        .collect();
    let split = |x: &[V], s: &Scene| -> Vec<Vec<V>> {
        let mut at = 0;
        s.bodies
            .iter()
            .map(|b| {
                let n = b.mesh.nodes.len();
                at += n;
                x[at - n..at].to_vec()
            })
            .collect()
    };
    if !motions.is_empty() {
        // The padding goes in before the loads: forces and fill held at zero.
        let mut unloaded = s.clone();
        unloaded.bodies[0].force = V::zeros();
        unloaded.bodies[1].lumen_volume = None;
        let swept = sweep(&unloaded, &motions, sweeping)?;
        let positions = split(&swept.positions, &s);
        if !swept.status.is_converged() {
            return Ok(Outcome {
                status: swept.status,
                bladder_volume: f64::NAN,
                positions,
                seconds: started.elapsed().as_secs_f64(),
            });
        }
        for (b, x) in s.bodies.iter_mut().zip(positions) {
            b.start = Some(x);
        }
        s.spheres = motions.iter().map(|m| m.to).collect();
    }
    let sim = solve(&s, statics)?;
    tracing::debug!(seconds = sim.seconds, increments = sim.increments, stats = ?sim.stats, "simulation solved");
    let positions = split(&sim.positions, &s);
    Ok(Outcome {
        status: sim.status,
        bladder_volume: sim.lumen_volumes.first().copied().unwrap_or(f64::NAN) / 1e3,
        positions,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Dice of each body's outer region at `positions` against the targets, and the runs.
pub fn dice(scene: &Scene, positions: &[Vec<V>], targets: &Targets) -> Result<[f64; 2], String> {
    let map = targets.labels()?;
    let mut out = [0.0; 2];
    for (k, label) in [targets.vagina_uterus, targets.bladder].into_iter().enumerate() {
        let target =
            crate::dice::Target::new(&map, label).ok_or_else(|| format!("the planning map has no label {label}"))?;
        let b = &scene.bodies[k];
        let outer = outer_wall(&b.mesh, &positions[k]);
        let runs = voxelize(&map.grid, &outer.vertices, &outer.triangles).map_err(|e| format!("{}: {e}", b.name))?;
        out[k] = target.dice(&runs);
    }
    Ok(out)
}
