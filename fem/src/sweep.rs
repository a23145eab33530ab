//! Rigid spheres moved and grown along prescribed paths through the deformable bodies,
//! quasi-statically: how an applicator's spacers open the vagina-uterus before the
//! applicator goes in (the study's insertion, solved as a sequence of equilibria instead of
//! 100 s of dynamics).
//!
//! Moving a sphere is a jump of a fixed obstacle, which the barrier's line search cannot
//! bound. The step is bounded instead by clearance: a point's distance to a sphere's surface
//! changes by at most `|dc| + |dr|` when the centre moves by `dc` and the radius by `dr`, so
//! a step that moves each sphere by less than its current clearance to every deformable
//! triangle cannot cross one. Each step then re-solves equilibrium from the last.

use crate::distance::point_triangle;
use crate::newton::{End, NewtonOptions, Workspace, minimize};
use crate::scene::{Scene, SceneError, Sphere};
use crate::statics::classify;
use crate::status::Status;
use crate::system::{Load, System, VolumeLoad};
use nalgebra::Vector3;
use std::time::{Duration, Instant};

type V = Vector3<f64>;

/// One sphere's path: linear in centre and radius from `from` to `to`.
#[derive(Clone, Copy, Debug)]
pub struct Motion {
    pub from: Sphere,
    pub to: Sphere,
}

#[derive(Clone, Copy, Debug)]
pub struct SweepOptions {
    /// The share of its clearance a sphere may move in one step (below 1).
    pub fraction: f64,
    /// Steps before the sweep gives up (a sphere pinning tissue against a rigid wall makes
    /// its clearance, and so its steps, vanish).
    pub max_steps: usize,
    /// A failed equilibrium halves the step, down to `1 / 2^max_bisections` of it.
    pub max_bisections: u32,
    pub newton: NewtonOptions,
    /// The relative residual the steps before the last are solved to: they only carry the
    /// tissue along (the barrier keeps each one free of crossings however loosely it is
    /// solved), so precision is spent at the end.
    pub tolerance_along: f64,
    pub wall_clock: Duration,
    pub threads: usize,
}

impl Default for SweepOptions {
    fn default() -> Self {
        SweepOptions {
            fraction: 0.5,
            max_steps: 400,
            max_bisections: 6,
            newton: NewtonOptions::default(),
            tolerance_along: 1e-3,
            wall_clock: Duration::from_secs(600),
            threads: 1,
        }
    }
}

#[derive(Clone, Debug)]
pub struct Swept {
    /// Converged when every sphere reached its end; otherwise why not, with `reached`
    /// telling how far along (0 to 1) the last equilibrium is.
    pub status: Status,
    /// Global node positions of the last equilibrium (the spheres' centres at `reached`).
    pub positions: Vec<V>,
    pub reached: f64,
    pub steps: usize,
    pub iterations: usize,
    pub seconds: f64,
}

/// Sweeps `motions` through `scene` (whose own spheres are ignored), holding its loads.
/// A sphere must start with a positive radius, clear of every deformable surface.
pub fn sweep(scene: &Scene, motions: &[Motion], options: &SweepOptions) -> Result<Swept, SceneError> {
    crate::set_threads(options.threads);
    let started = Instant::now();
    let mut scene = scene.clone();
    scene.spheres = motions.iter().map(|m| m.from).collect();
    for (index, m) in motions.iter().enumerate() {
        let ok = |s: &Sphere| s.radius > 0.0 && s.radius.is_finite() && s.center.iter().all(|c| c.is_finite());
        if !(ok(&m.from) && ok(&m.to)) {
            return Err(SceneError::Sphere { index, problem: "a swept sphere needs a positive finite radius".into() });
        }
    }
    let mut system = System::new(&scene)?;
    // Bodies' nodes come first; a triangle with one is deformable (rigid ones have none).
    let deformable = system.body_nodes(system.elastic.len() - 1).end;
    let centres: Vec<usize> = system.contact.surfaces.spheres.iter().map(|&(c, _)| c as usize).collect();
    let triangles: Vec<[usize; 3]> = system
        .contact
        .surfaces
        .triangles
        .iter()
        .map(|(t, _)| t.map(|i| i as usize))
        .filter(|t| t[0] < deformable)
        .collect();
    let speed: Vec<f64> =
        motions.iter().map(|m| (m.to.center - m.from.center).norm() + (m.to.radius - m.from.radius).abs()).collect();
    let deadline = started + options.wall_clock;
    let newton = NewtonOptions { deadline: Some(deadline), ..options.newton };
    let mut ws = Workspace::default();
    let mut x = system.start.clone();
    let volumes: Vec<VolumeLoad> = system
        .lumens
        .iter()
        .map(|l| VolumeLoad { target: system.lumen_volume(l, &x), lambda: 0.0, rho: 0.0, allowed: f64::INFINITY })
        .collect();
    let at = |t: f64, m: &Motion| Sphere {
        center: m.from.center + (m.to.center - m.from.center) * t,
        radius: m.from.radius + (m.to.radius - m.from.radius) * t,
    };
    let mut t = 0.0f64;
    let mut steps = 0;
    let end = |status, positions, t, steps, ws: &Workspace| Swept {
        status,
        positions,
        reached: t,
        steps,
        iterations: ws.stats.iterations,
        seconds: started.elapsed().as_secs_f64(),
    };
    if let Some(status) = classify(&system, &x) {
        return Ok(end(status, x, t, steps, &ws));
    }
    while t < 1.0 {
        if steps >= options.max_steps {
            return Ok(end(Status::NotConverged { residual: 1.0 - t }, x, t, steps, &ws));
        }
        // The step each sphere's clearance allows.
        let mut dt = 1.0 - t;
        let mut limiting = (usize::MAX, 0.0);
        for (k, &c) in centres.iter().enumerate() {
            if speed[k] > 0.0 {
                let clearance = clearance(&x, c, system.contact.surfaces.spheres[k].1, &triangles);
                if options.fraction * clearance / speed[k] < dt {
                    limiting = (k, clearance);
                }
                dt = dt.min(options.fraction * clearance / speed[k]);
            }
        }
        // Which sphere sets the pace says where the tissue resists (RUST_LOG=debug).
        tracing::debug!(t, dt, sphere = limiting.0, clearance = limiting.1, "sweep step");
        let mut bisections = 0;
        loop {
            if !(dt > 1e-9) {
                return Ok(end(Status::NotConverged { residual: 1.0 - t }, x, t, steps, &ws));
            }
            let s = (t + dt).min(1.0);
            let mut trial = x.clone();
            for (k, m) in motions.iter().enumerate() {
                let sphere = at(s, m);
                trial[centres[k]] = sphere.center;
                system.contact.surfaces.spheres[k].1 = sphere.radius;
            }
            let mut load = Load { force_scale: 1.0, volumes: volumes.clone() };
            steps += 1;
            let tolerance = if s < 1.0 { options.tolerance_along.max(newton.tolerance) } else { newton.tolerance };
            let newton = NewtonOptions { tolerance, ..newton };
            match minimize(&system, &mut trial, &mut load, None, &newton, &mut ws) {
                End::Converged { .. } => {
                    x = trial;
                    t = s;
                    break;
                }
                End::Deadline { residual } => {
                    let seconds = started.elapsed().as_secs_f64();
                    return Ok(end(Status::Timeout { residual, seconds }, x, t, steps, &ws));
                }
                failed => {
                    tracing::debug!(t = s, dt, ?failed, "sweep step failed; halving it");
                    // Back to the last equilibrium's spheres before trying a shorter step.
                    for (k, m) in motions.iter().enumerate() {
                        system.contact.surfaces.spheres[k].1 = at(t, m).radius;
                    }
                    bisections += 1;
                    if bisections > options.max_bisections || failed == End::NonFinite {
                        return Ok(end(Status::NotConverged { residual: failed.residual() }, x, t, steps, &ws));
                    }
                    dt /= 2.0;
                }
            }
        }
    }
    let status = classify(&system, &x).unwrap_or(Status::Converged { residual: 0.0 });
    Ok(end(status, x, t, steps, &ws))
}

/// The distance from sphere `(centre node, radius)` to the nearest deformable triangle.
fn clearance(x: &[V], centre: usize, radius: f64, triangles: &[[usize; 3]]) -> f64 {
    let p = x[centre];
    let mut best = f64::INFINITY;
    for t in triangles {
        let [a, b, c] = t.map(|i| x[i]);
        let w = point_triangle(&p, &a, &b, &c);
        best = best.min((p - (a * w[0] + b * w[1] + c * w[2])).norm());
    }
    best - radius
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generate::spherical_shell;
    use crate::material::Material;
    use crate::scene::Body;

    /// A sphere grown and moved inside a hollow ball stretches the ball's lumen around it
    /// and never touches the wall.
    #[test]
    fn a_growing_sphere_opens_a_hollow_ball() {
        let mesh = spherical_shell(6.0, 9.0, 6, 2);
        let mut body = Body::new("ball", mesh, Material::new(crate::material::Model::NeoHookean, 0.01, 0.45));
        // Hold the ball by its bottom nodes, as the organs are held.
        for (a, x) in body.mesh.nodes.iter().enumerate() {
            if x.z < -8.0 {
                body.fixed[a] = 0b111;
            }
        }
        let scene = Scene { bodies: vec![body], ..Default::default() };
        let from = Sphere { center: Vector3::zeros(), radius: 0.1 };
        let to = Sphere { center: Vector3::new(0.0, 0.0, 1.0), radius: 6.5 };
        let s = sweep(&scene, &[Motion { from, to }], &SweepOptions::default()).unwrap();
        eprintln!("{:?} steps {} iterations {} {:.2} s", s.status, s.steps, s.iterations, s.seconds);
        assert!(s.status.is_converged(), "{:?}", s.status);
        assert_eq!(s.reached, 1.0);
        let n = scene.bodies[0].mesh.nodes.len();
        let inner = s.positions[..n]
            .iter()
            .zip(&scene.bodies[0].mesh.nodes)
            .filter(|(_, r)| r.norm() < 6.5)
            .map(|(x, _)| (x - to.center).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(inner > to.radius, "lumen wall at {inner} from the centre, sphere radius {}", to.radius);
        assert!(inner < to.radius + 0.5 + 1e-9, "lumen wall not pushed out: {inner}");
    }
}
