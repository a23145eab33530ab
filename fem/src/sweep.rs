//! Rigid spheres moved and grown along prescribed paths through the deformable bodies,
//! quasi-statically: how an applicator's spacers open the vagina-uterus before the
//! applicator goes in (the study's insertion, solved as a sequence of equilibria instead of
//! 100 s of dynamics).
//!
//! Moving a sphere is a jump of a fixed obstacle, which the barrier's line search cannot
//! bound. Each step is checked instead: the tissue is carried on from the last equilibrium
//! at its velocity along the sweep (the predictor that lets a sphere pushing tissue take
//! long steps), as far as continuous collision detection allows with the spheres' centres
//! moving along (at their radii at the step's start); then each sphere's swept path, its
//! centre's segment at the larger radius, must keep `1 - fraction` of its clearance to
//! every deformable triangle. A step that passes starts from a state free of crossings,
//! and re-solves equilibrium from there. The first step of a sweep moves each sphere by at
//! most `fraction` of its clearance, which always passes.

use crate::distance::{point_triangle_distance, segment_triangle};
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
    /// The share of its clearance a sphere may use up in one step (below 1).
    pub fraction: f64,
    /// Steps before the sweep gives up (a sphere pinning tissue against a rigid wall makes
    /// its clearance, and so its steps, vanish).
    pub max_steps: usize,
    /// A failed equilibrium halves the step, down to `1 / 2^max_bisections` of it.
    pub max_bisections: u32,
    /// The shortest step (a share of the whole path) before the sweep gives up.
    pub min_step: f64,
    /// `Some((steps, share))`: the sweep also gives up when its last `steps` steps together
    /// advanced less than `share` of the path still to go. A sphere pressing tissue against
    /// fixed nodes approaches them like Zeno's runner, each step a fraction of a vanishing
    /// clearance, and `min_step` stops that only after dozens of steps, each a Newton solve.
    /// Measured against what is left, not against the whole path: a sweep that gets through
    /// may crawl the same way over its last hundredth.
    pub stall: Option<(usize, f64)>,
    pub newton: NewtonOptions,
    /// The relative residual the steps before the last are solved to: they only carry the
    /// tissue along (the barrier keeps each one free of crossings however loosely it is
    /// solved), so precision is spent at the end.
    pub tolerance_along: f64,
    pub wall_clock: Duration,
    /// Threads for the per-element terms (`parallel`): any number gives the same bits.
    pub threads: usize,
}

impl Default for SweepOptions {
    fn default() -> Self {
        SweepOptions {
            fraction: 0.9,
            max_steps: 400,
            max_bisections: 6,
            min_step: 1e-6,
            stall: None,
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
    /// When the sweep stops short, the sphere (index into the motions) whose clearance last
    /// bounded a step, and its centre then: where the tissue resisted.
    pub limiting: Option<(usize, V)>,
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
    // The sphere whose clearance last bounded a step.
    let mut pacing: Option<usize> = None;
    let end = |status, positions: Vec<V>, t, steps, ws: &Workspace, pacing: Option<usize>| Swept {
        limiting: pacing.map(|k| (k, positions[centres[k]])),
        status,
        positions,
        reached: t,
        steps,
        iterations: ws.stats.iterations,
        seconds: started.elapsed().as_secs_f64(),
    };
    if let Some(status) = classify(&system, &x) {
        return Ok(end(status, x, t, steps, &ws, None));
    }
    // The equilibrium before `x` and its `t`: the tissue's velocity along the sweep, which
    // predicts the next equilibrium.
    let mut previous: Option<(Vec<V>, f64)> = None;
    let mut last_dt: Option<f64> = None;
    // Where each step the sweep took began, for `stall`.
    let mut history: Vec<f64> = Vec::new();
    while t < 1.0 {
        if steps >= options.max_steps {
            return Ok(end(Status::NotConverged { residual: 1.0 - t }, x, t, steps, &ws, pacing));
        }
        if let Some((window, share)) = options.stall {
            if window > 0 && history.len() >= window && t - history[history.len() - window] < share * (1.0 - t) {
                tracing::debug!(t, window, share, "the sweep has stalled");
                return Ok(end(Status::NotConverged { residual: 1.0 - t }, x, t, steps, &ws, pacing));
            }
        }
        // The step each sphere's clearance allows with the tissue held where it is; after a
        // step, twice that step, the tissue carried along at its last velocity.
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
        if limiting.0 != usize::MAX {
            pacing = Some(limiting.0);
        }
        if let Some(last) = last_dt {
            dt = dt.max(2.0 * last).min(1.0 - t);
        }
        // Which sphere sets the pace says where the tissue resists (RUST_LOG=debug).
        tracing::debug!(
            t,
            dt,
            sphere = limiting.0,
            clearance = limiting.1,
            centre = ?centres.get(limiting.0).map(|&c| x[c]),
            nearest_fixed = ?centres.get(limiting.0).map(|&c| nearest_fixed(&system, &x, c, &triangles)),
            "sweep step"
        );
        let mut bisections = 0;
        loop {
            // A step this short means the tissue no longer gives way before a sphere:
            // pinned against a wall or fixed nodes, or no equilibrium found near it.
            if !(dt > options.min_step) {
                return Ok(end(Status::NotConverged { residual: 1.0 - t }, x, t, steps, &ws, pacing));
            }
            let Some((mut trial, reached)) =
                predict(&system, &x, previous.as_ref().map(|(p, tp)| (p.as_slice(), *tp)), t, dt)
            else {
                tracing::debug!(t, dt, "predicted path blocked at once; halving the step");
                dt /= 2.0;
                continue;
            };
            if reached < dt {
                tracing::debug!(t, dt, reached, "predicted path cut short");
            }
            dt = reached;
            let s = (t + dt).min(1.0);
            let spheres: Vec<Sphere> = motions.iter().map(|m| at(s, m)).collect();
            let before: Vec<Sphere> = motions.iter().map(|m| at(t, m)).collect();
            if !spheres_clear(&trial, &before, &spheres, &triangles, options.fraction) {
                tracing::debug!(t, dt, "a sphere would come too close to the tissue; halving the step");
                dt /= 2.0;
                continue;
            }
            for (k, sphere) in spheres.iter().enumerate() {
                trial[centres[k]] = sphere.center;
                system.contact.surfaces.spheres[k].1 = sphere.radius;
            }
            let mut load = Load { force_scale: 1.0, volumes: volumes.clone() };
            if !system.energy(&trial, &load, None).is_finite() {
                tracing::debug!(t, dt, "predicted start not admissible; halving the step");
                for (k, m) in motions.iter().enumerate() {
                    system.contact.surfaces.spheres[k].1 = at(t, m).radius;
                }
                dt /= 2.0;
                continue;
            }
            steps += 1;
            let tolerance = if s < 1.0 { options.tolerance_along.max(newton.tolerance) } else { newton.tolerance };
            let newton = NewtonOptions { tolerance, ..newton };
            match minimize(&system, &mut trial, &mut load, None, &newton, &mut ws) {
                End::Converged { .. } => {
                    history.push(t);
                    previous = Some((std::mem::replace(&mut x, trial), t));
                    last_dt = Some(s - t);
                    t = s;
                    break;
                }
                End::Deadline { residual } => {
                    let seconds = started.elapsed().as_secs_f64();
                    return Ok(end(Status::Timeout { residual, seconds }, x, t, steps, &ws, pacing));
                }
                End::Budget { .. } => {
                    // Graded as the share of the path still to go, as a sweep that gives up.
                    return Ok(end(Status::NotConverged { residual: 1.0 - t }, x, t, steps, &ws, pacing));
                }
                failed => {
                    tracing::debug!(t = s, dt, ?failed, "sweep step failed; halving it");
                    // Back to the last equilibrium's spheres before trying a shorter step.
                    for (k, m) in motions.iter().enumerate() {
                        system.contact.surfaces.spheres[k].1 = at(t, m).radius;
                    }
                    bisections += 1;
                    if bisections > options.max_bisections || failed == End::NonFinite {
                        let residual = failed.residual();
                        return Ok(end(Status::NotConverged { residual }, x, t, steps, &ws, pacing));
                    }
                    dt /= 2.0;
                }
            }
        }
    }
    let status = classify(&system, &x).unwrap_or(Status::Converged { residual: 0.0 });
    tracing::debug!(steps, stats = ?ws.stats, "sweep done");
    let pacing = if status.is_converged() { None } else { pacing };
    Ok(end(status, x, t, steps, &ws, pacing))
}

/// The start of the step from `t` to `t + dt`: every node at `x`, the spheres' centres
/// included, carried on at the velocity it had since the equilibrium `previous` (at its
/// `t`), as far as that path stays free of crossings (contact's continuous collision
/// detection). Returns the positions and the step they belong to (`dt`, or less where the
/// path was cut short); `None` where it was cut to nothing. The centres move linearly in
/// `t`, so where they are carried is where their paths put them.
fn predict(system: &System, x: &[V], previous: Option<(&[V], f64)>, t: f64, dt: f64) -> Option<(Vec<V>, f64)> {
    let Some((before, t_before)) = previous else { return Some((x.to_vec(), dt)) };
    let scale = dt / (t - t_before);
    let dx: Vec<V> = x.iter().zip(before).map(|(a, b)| (a - b) * scale).collect();
    let share = system.contact.max_step(x, &dx);
    if !(share > 1e-3) {
        return None;
    }
    Some((x.iter().zip(&dx).map(|(a, d)| a + d * share).collect(), dt * share))
}

/// Whether every sphere can move from `before` to `after` with the tissue held at `x`
/// without coming closer to a deformable triangle than `1 - fraction` of its clearance at
/// the start: the segment its centre sweeps stays that far beyond the larger radius.
fn spheres_clear(x: &[V], before: &[Sphere], after: &[Sphere], triangles: &[[usize; 3]], fraction: f64) -> bool {
    before.iter().zip(after).all(|(b, a)| {
        if b.center == a.center && b.radius == a.radius {
            return true;
        }
        let radius = b.radius.max(a.radius);
        let to_centre: Vec<f64> = triangles.iter().map(|tri| to_triangle(&b.center, x, tri)).collect();
        let clearance = to_centre.iter().fold(f64::INFINITY, |m, &d| m.min(d)) - b.radius;
        let needed = radius + (1.0 - fraction) * clearance;
        // A triangle farther from the start than the centre travels plus what is needed
        // cannot come closer to the segment than needed.
        let travel = (a.center - b.center).norm();
        let along = triangles
            .iter()
            .zip(&to_centre)
            .filter(|(_, d)| **d - travel < needed)
            .map(|(tri, _)| {
                let [p, q, r] = tri.map(|i| x[i]);
                segment_triangle(&b.center, &a.center, &p, &q, &r)
            })
            .fold(f64::INFINITY, f64::min);
        clearance > 0.0 && along >= needed
    })
}

/// How many components of the nearest deformable triangle's nodes are fixed (0 to 9): a
/// sphere that pins tissue held by fixed nodes cannot make room.
fn nearest_fixed(system: &System, x: &[V], centre: usize, triangles: &[[usize; 3]]) -> usize {
    let distance = |t: &[usize; 3]| to_triangle(&x[centre], x, t);
    let Some(t) = triangles.iter().min_by(|s, t| distance(s).total_cmp(&distance(t))) else { return 0 };
    t.iter().map(|&n| (0..3).filter(|&k| system.dofs.get(n, k).is_none()).count()).sum()
}

/// The distance from sphere `(centre node, radius)` to the nearest deformable triangle.
fn clearance(x: &[V], centre: usize, radius: f64, triangles: &[[usize; 3]]) -> f64 {
    triangles.iter().map(|t| to_triangle(&x[centre], x, t)).fold(f64::INFINITY, f64::min) - radius
}

fn to_triangle(p: &V, x: &[V], triangle: &[usize; 3]) -> f64 {
    let [a, b, c] = triangle.map(|i| x[i]);
    point_triangle_distance(p, &a, &b, &c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generate::spherical_shell;
    use crate::material::Material;
    use crate::scene::Body;

    /// A sphere may slide past a wall but not move through it, however short the distance
    /// from its start to the wall's nearest point.
    #[test]
    fn a_sphere_s_path_is_checked_against_the_triangles_it_sweeps() {
        let x = vec![V::new(-10.0, -10.0, 0.0), V::new(10.0, -10.0, 0.0), V::new(0.0, 10.0, 0.0)];
        let wall = [[0usize, 1, 2]];
        let sphere = |z: f64, r: f64| Sphere { center: V::new(0.0, 0.0, z), radius: r };
        let along = |z: f64| Sphere { center: V::new(5.0, 0.0, z), radius: 1.0 };
        // 3 mm above the wall, 2 mm of clearance: sliding along it keeps all of it.
        assert!(spheres_clear(&x, &[sphere(3.0, 1.0)], &[along(3.0)], &wall, 0.5));
        // Towards it by 0.5 mm keeps 1.5 of 2 mm; by 1.5 mm keeps 0.5 mm, under half.
        assert!(spheres_clear(&x, &[sphere(3.0, 1.0)], &[sphere(2.5, 1.0)], &wall, 0.5));
        assert!(!spheres_clear(&x, &[sphere(3.0, 1.0)], &[sphere(1.5, 1.0)], &wall, 0.5));
        // Through it to the other side, where the clearance would again be 2 mm.
        assert!(!spheres_clear(&x, &[sphere(3.0, 1.0)], &[sphere(-3.0, 1.0)], &wall, 0.5));
        // Growing in place counts like moving.
        assert!(!spheres_clear(&x, &[sphere(3.0, 1.0)], &[sphere(3.0, 2.5)], &wall, 0.5));
    }

    /// A hollow ball, lumen radius 6 mm and outer 9, held by its bottom nodes (below
    /// z = -8) as the organs are held.
    fn held_ball() -> Scene {
        let mesh = spherical_shell(6.0, 9.0, 6, 2);
        let mut body = Body::new("ball", mesh, Material::new(crate::material::Model::NeoHookean, 0.01, 0.45));
        for (a, x) in body.mesh.nodes.iter().enumerate() {
            if x.z < -8.0 {
                body.fixed[a] = 0b111;
            }
        }
        Scene { bodies: vec![body], ..Default::default() }
    }

    /// A sphere grown and moved inside a hollow ball stretches the ball's lumen around it
    /// and never touches the wall.
    #[test]
    fn a_growing_sphere_opens_a_hollow_ball() {
        let scene = held_ball();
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

    /// A sphere grown through a wall held by fixed nodes cannot be swept in: the sweep stops
    /// short of it and names that sphere, not the one beside it that touches nothing.
    #[test]
    fn a_sphere_pressing_tissue_against_fixed_nodes_stops_the_sweep_and_is_named() {
        let scene = held_ball();
        let at = |z: f64, radius: f64| Sphere { center: Vector3::new(0.0, 0.0, z), radius };
        // The second reaches 9.5 mm down, past the fixed outer wall at 9.
        let motions =
            [Motion { from: at(2.0, 0.1), to: at(2.0, 1.0) }, Motion { from: at(-3.0, 0.1), to: at(-3.0, 6.5) }];
        let mut options = SweepOptions::default();
        options.newton.budget = Some(150);
        let s = sweep(&scene, &motions, &options).unwrap();
        assert!(!s.status.is_converged() && s.reached < 1.0, "{:?} at {}", s.status, s.reached);
        let Some((k, centre)) = s.limiting else { panic!("no sphere named: {s:?}") };
        assert_eq!(k, 1, "{s:?}");
        assert_eq!(centre, motions[1].from.center);
        let radius = 0.1 + 6.4 * s.reached;
        assert!(3.0 + radius < 9.0, "the sphere reached {radius} mm, into the fixed wall");
    }

    /// Against fixed nodes the steps shrink with the clearance; `stall` stops the approach
    /// sooner, near where the sweep would have stopped anyway, and leaves a sweep that gets
    /// through as it was.
    #[test]
    fn a_stalled_sweep_gives_up_early_and_a_free_one_is_untouched() {
        let scene = held_ball();
        let at = |z: f64, radius: f64| Sphere { center: Vector3::new(0.0, 0.0, z), radius };
        let pressing = [Motion { from: at(-3.0, 0.1), to: at(-3.0, 6.5) }];
        let stalling = SweepOptions { stall: Some((3, 0.5)), ..SweepOptions::default() };
        let slow = sweep(&scene, &pressing, &SweepOptions::default()).unwrap();
        let fast = sweep(&scene, &pressing, &stalling).unwrap();
        eprintln!("without: {} steps, {} iterations, reached {}", slow.steps, slow.iterations, slow.reached);
        eprintln!("with: {} steps, {} iterations, reached {}", fast.steps, fast.iterations, fast.reached);
        assert!(!slow.status.is_converged() && !fast.status.is_converged());
        assert!(fast.steps < slow.steps && fast.iterations < slow.iterations, "{fast:?} against {slow:?}");
        assert!(
            fast.reached <= slow.reached && slow.reached - fast.reached < 0.01,
            "{} against {}",
            fast.reached,
            slow.reached
        );
        assert_eq!(fast.limiting.map(|l| l.0), Some(0));

        let opening = [Motion { from: at(0.0, 0.1), to: at(1.0, 6.5) }];
        let plain = sweep(&scene, &opening, &SweepOptions::default()).unwrap();
        let watched = sweep(&scene, &opening, &stalling).unwrap();
        assert!(watched.status.is_converged());
        assert_eq!(watched.positions, plain.positions);
        assert_eq!(watched.iterations, plain.iterations);
    }
}
