//! One simulated placement: a prepared scene under the study's ten parameters. The padding
//! spheres grow from points to their diameters first (a sphere cannot appear full-size
//! without crossing the wall), then the force and the bladder's fill are applied to
//! equilibrium with the spheres in place.

use crate::bundle::Targets;
use crate::surface::outer_wall;
use crate::voxelize::voxelize;
use brachyfit_common::placement;
use brachyfit_fem::dynamics::{self, DynamicOptions};
use brachyfit_fem::scene::{Scene, SceneError, Sphere};
use brachyfit_fem::statics::{StaticOptions, solve};
use brachyfit_fem::status::Status;
use brachyfit_fem::sweep::{Motion, SweepOptions, sweep};
use brachyfit_fem::system::System;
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

impl Params {
    /// From a parameter vector in the order of `brachyfit_common::placement::NAMES`, checked
    /// against the study's box.
    pub fn from_vector(x: &[f64]) -> Result<Params, String> {
        placement::space().validate(x).map_err(|e| e.to_string())?;
        Ok(Params {
            force: placement::FORCE.map(|i| x[i]),
            vagina_uterus_modulus: x[placement::VAGINA_UTERUS_MODULUS],
            padding: placement::PADDING.map(|i| x[i]),
            bladder_modulus: x[placement::BLADDER_MODULUS],
            bladder_volume: x[placement::BLADDER_VOLUME],
        })
    }

    pub fn to_vector(&self) -> Vec<f64> {
        let mut x = vec![0.0; placement::NAMES.len()];
        for (k, i) in placement::FORCE.into_iter().enumerate() {
            x[i] = self.force[k];
        }
        x[placement::VAGINA_UTERUS_MODULUS] = self.vagina_uterus_modulus;
        for (k, i) in placement::PADDING.into_iter().enumerate() {
            x[i] = self.padding[k];
        }
        x[placement::BLADDER_MODULUS] = self.bladder_modulus;
        x[placement::BLADDER_VOLUME] = self.bladder_volume;
        x
    }

    /// The settings `brachyfit simulate` uses for what it is not told: no force and no
    /// padding, soft-tissue moduli near the built-in phantoms' hidden ones (0.06-0.08 and
    /// 0.3-0.4 N/mm^2): 0.1 for the vagina-uterus, 0.3 for the bladder; and the bladder
    /// held at the volume it has in `scene` (cm^3).
    pub fn defaults(scene: &Scene) -> Params {
        let volume = scene_fill(scene);
        Params {
            force: [0.0; 3],
            vagina_uterus_modulus: 0.1,
            padding: [0.0; 4],
            bladder_modulus: 0.3,
            bladder_volume: volume.clamp(0.0, 600.0),
        }
    }

    /// `defaults` with `NAME=VALUE` settings (names of `placement::NAMES`) applied.
    pub fn with_settings(scene: &Scene, settings: &[(String, f64)]) -> Result<Params, String> {
        let mut x = Params::defaults(scene).to_vector();
        for (name, value) in settings {
            let i = placement::NAMES.iter().position(|n| n == name).ok_or_else(|| {
                format!("unknown parameter `{name}`; the parameters are {}", placement::NAMES.join(", "))
            })?;
            x[i] = *value;
        }
        Params::from_vector(&x)
    }
}

/// Below this radius (mm) a padding sphere is left out: it would push nothing.
const POINT: f64 = 0.05;

/// The stage a simulation ended in: sweeping the padding in, or loading to equilibrium.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    Padding,
    Loading,
}

#[derive(Clone, Debug)]
pub struct Outcome {
    pub status: Status,
    pub stage: Stage,
    /// Per body (vagina-uterus, bladder), its nodes' end positions.
    pub positions: Vec<Vec<V>>,
    pub bladder_volume: f64,
    /// Newton iterations, the padding's sweep and the equilibrium together.
    pub iterations: usize,
    /// Of them, the sweep's: to tell a padding's crawl from a loading's.
    pub sweep_iterations: usize,
    /// Where a padding that could not be swept in stopped.
    pub padding_stop: Option<PaddingStop>,
    /// Load increments (quasi-static) or time steps taken (`Loading::Dynamic`).
    pub steps: usize,
    pub seconds: f64,
}

/// The padding sphere whose clearance last bounded a step when the sweep stopped short, and
/// the diameter it had reached: which sphere the tissue could not make room for, to set
/// against its reach (`padding::reach`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PaddingStop {
    /// 1 to 4, as in `padding_1` to `padding_4`.
    pub sphere: usize,
    /// mm.
    pub diameter: f64,
}

/// The bladder's lumen volume as `scene` holds it (cm^3): where every fill starts.
pub fn scene_fill(scene: &Scene) -> f64 {
    scene.bodies.get(1).map_or(0.0, |b| b.mesh.lumen_volume() / 1e3)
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

/// How the force and the bladder's fill are applied once the padding is in.
#[derive(Clone, Debug)]
pub enum Loading {
    /// To equilibrium: what every evaluation does.
    Static(StaticOptions),
    /// Integrated in time from rest, ending wherever the time span ends: the study's kind of
    /// simulation, for `brachyfit bench accuracy` to compare. (An explicit step has no
    /// volume constraint to solve, so under symplectic Euler the bladder is not filled.)
    Dynamic(DynamicOptions),
}

/// `statics.newton.budget`, when set, bounds the sweep and the equilibrium together: what
/// the sweep spends, the equilibrium does not get.
pub fn simulate(
    scene: &Scene,
    padding: &[V],
    p: &Params,
    statics: &StaticOptions,
    sweeping: &SweepOptions,
) -> Result<Outcome, SceneError> {
    simulate_with(scene, padding, p, &Loading::Static(statics.clone()), sweeping)
}

/// `simulate` with the loads applied as `loading` says; the padding is always swept in
/// quasi-statically (it is how the model is built, not a result).
pub fn simulate_with(
    scene: &Scene,
    padding: &[V],
    p: &Params,
    loading: &Loading,
    sweeping: &SweepOptions,
) -> Result<Outcome, SceneError> {
    let started = std::time::Instant::now();
    let mut loading = loading.clone();
    let mut sweeping = sweeping.clone();
    if let Loading::Static(statics) = &loading {
        sweeping.newton.budget = statics.newton.budget;
    }
    let mut swept_iterations = 0;
    let mut s = parameterised(scene, p);
    // Each motion's sphere number (1 to 4): spheres too small to push anything are left out.
    let (spheres, motions): (Vec<usize>, Vec<Motion>) = padding
        .iter()
        .zip(p.padding)
        .enumerate()
        .filter(|(_, (_, d))| d / 2.0 > POINT)
        .map(|(k, (&c, d))| {
            (k + 1, Motion { from: Sphere { center: c, radius: POINT }, to: Sphere { center: c, radius: d / 2.0 } })
        })
        .unzip();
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
        let swept = sweep(&unloaded, &motions, &sweeping)?;
        let positions = split(&swept.positions, &s);
        swept_iterations = swept.iterations;
        if !swept.status.is_converged() {
            let padding_stop = swept.limiting.map(|(k, _)| {
                let m = &motions[k];
                let radius = m.from.radius + (m.to.radius - m.from.radius) * swept.reached;
                PaddingStop { sphere: spheres[k], diameter: 2.0 * radius }
            });
            return Ok(Outcome {
                status: swept.status,
                stage: Stage::Padding,
                bladder_volume: f64::NAN,
                positions,
                iterations: swept_iterations,
                sweep_iterations: swept_iterations,
                padding_stop,
                steps: 0,
                seconds: started.elapsed().as_secs_f64(),
            });
        }
        if let Loading::Static(statics) = &mut loading {
            statics.newton.budget = statics.newton.budget.map(|b| b.saturating_sub(swept_iterations).max(1));
        }
        for (b, x) in s.bodies.iter_mut().zip(positions) {
            b.start = Some(x);
        }
        s.spheres = motions.iter().map(|m| m.to).collect();
    }
    let sim = match &loading {
        Loading::Static(statics) => solve(&s, statics)?,
        Loading::Dynamic(d) => dynamics::run(&System::new(&s)?, d),
    };
    tracing::debug!(seconds = sim.seconds, increments = sim.increments, stats = ?sim.stats, "simulation solved");
    let positions = split(&sim.positions, &s);
    Ok(Outcome {
        status: sim.status,
        stage: Stage::Loading,
        bladder_volume: sim.lumen_volumes.first().copied().unwrap_or(f64::NAN) / 1e3,
        positions,
        iterations: swept_iterations + sim.stats.iterations,
        sweep_iterations: swept_iterations,
        padding_stop: None,
        steps: sim.increments,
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

#[cfg(test)]
mod tests {
    use super::*;
    use brachyfit_fem::generate::{Applicator, study_scene};

    #[test]
    fn settings_by_name_fill_the_defaults_and_bad_ones_are_named() {
        let scene = study_scene(0.1, Applicator::Rod);
        let d = Params::defaults(&scene);
        assert_eq!(Params::from_vector(&d.to_vector()).unwrap(), d);
        let p = Params::with_settings(&scene, &[("force_y".into(), -250.0), ("padding_3".into(), 12.5)]).unwrap();
        assert_eq!(p, Params { force: [0.0, -250.0, 0.0], padding: [0.0, 0.0, 12.5, 0.0], ..d });
        let e = Params::with_settings(&scene, &[("force_w".into(), 1.0)]).unwrap_err();
        assert!(e.contains("unknown parameter `force_w`") && e.contains("bladder_volume"), "{e}");
        let e = Params::with_settings(&scene, &[("padding_1".into(), 41.0)]).unwrap_err();
        assert!(e.contains("`padding_1`") && e.contains("outside [0, 40]"), "{e}");
    }
}
