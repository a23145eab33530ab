//! Textbook problems with known answers, solved by the engine as a user would solve a scene.
//!
//! The tests assert on them and `brachyfit bench validate` prints them as tables, so the
//! figures in the README come from the same code the tests check.

use crate::generate;
use crate::material::{Formulation, Material, Model};
use crate::mesh::TetMesh;
use crate::scene::{Body, Plane, RigidSurface, Scene, Sphere};
use crate::statics::{Simulation, StaticOptions, solve};
use crate::system::System;
use nalgebra::{Matrix3, Rotation3, Vector3};

type V = Vector3<f64>;

fn run(scene: &Scene) -> Simulation {
    let mut options = StaticOptions::default();
    options.newton.tolerance = 1e-8;
    // The validation scenes are built here and are valid by construction.
    match solve(scene, &options) {
        Ok(sim) => sim,
        Err(e) => panic!("validation scene rejected: {e}"),
    }
}

fn body(mesh: TetMesh, model: Model, formulation: Formulation, nu: f64) -> Body {
    let mut b = Body::new("body", mesh, Material::new(model, 1.0, nu));
    b.formulation = formulation;
    b
}

/// A 4x4x4 block with its interior nodes jittered, so the mesh is irregular.
fn irregular_block() -> TetMesh {
    let mut mesh = generate::block([1.0, 1.0, 1.0], [4, 4, 4]);
    for (i, x) in mesh.nodes.iter_mut().enumerate() {
        let interior = x.iter().all(|c| *c > 1e-9 && *c < 1.0 - 1e-9);
        if interior {
            let s = (i as f64 * 12.9898).sin() * 43758.5453;
            let j = |k: f64| ((s * k).fract() - 0.5) * 0.08;
            *x += V::new(j(1.0), j(2.0), j(3.0));
        }
    }
    mesh
}

/// Imposes an affine map on the boundary and returns the largest interior error relative to
/// the largest displacement.
pub fn patch_test(model: Model, formulation: Formulation) -> f64 {
    let mesh = irregular_block();
    let a = Matrix3::new(1.02, 0.01, -0.015, 0.005, 0.99, 0.02, -0.01, 0.012, 1.01);
    let shift = V::new(0.1, -0.2, 0.05);
    let map = |x: &V| a * x + shift;
    let mut b = body(mesh.clone(), model, formulation, 0.45);
    let boundary: Vec<bool> = mesh.nodes.iter().map(|x| x.iter().any(|c| *c < 1e-9 || *c > 1.0 - 1e-9)).collect();
    b.fixed = boundary.iter().map(|&on| if on { 0b111 } else { 0 }).collect();
    b.start = Some(mesh.nodes.iter().zip(&boundary).map(|(x, &on)| if on { map(x) } else { *x }).collect());
    let sim = run(&Scene { bodies: vec![b], ..Default::default() });
    assert!(sim.status.is_converged(), "patch test: {}", sim.status);
    let scale = mesh.nodes.iter().map(|x| (map(x) - x).norm()).fold(0.0, f64::max);
    mesh.nodes.iter().zip(&sim.positions).map(|(x, y)| (map(x) - y).norm()).fold(0.0, f64::max) / scale
}

/// The largest nodal force of a rigidly rotated body, relative to the force that a 1% strain
/// would produce.
pub fn rotation_force(model: Model, formulation: Formulation) -> f64 {
    let mesh = irregular_block();
    let r = Rotation3::from_euler_angles(0.9, -0.4, 2.2);
    let b = body(mesh.clone(), model, formulation, 0.45);
    let scene = Scene { bodies: vec![b], ..Default::default() };
    let system = System::new(&scene).unwrap_or_else(|e| panic!("{e}"));
    let rotated: Vec<V> = mesh.nodes.iter().map(|x| r * x).collect();
    let stretched: Vec<V> = mesh.nodes.iter().map(|x| x * 1.01).collect();
    let force = |x: &[V]| {
        let e = &system.elastic[0];
        let mut g = vec![V::zeros(); x.len()];
        e.evaluate(x, Some(&mut g), None);
        g.iter().map(|v| v.norm()).fold(0.0, f64::max)
    };
    force(&rotated) / force(&stretched)
}

/// Cells of the bar along its length and across.
pub const BAR_CELLS: [usize; 3] = [10, 2, 2];

/// A 10 x 1 x 1 bar pulled by `F` on its end face: relative error of the tip displacement
/// against `F L / (E A)`.
pub fn bar(model: Model, formulation: Formulation) -> f64 {
    let (l, w) = (10.0, 1.0);
    let mesh = generate::block([l, w, w], BAR_CELLS);
    let mut b = body(mesh.clone(), model, formulation, 0.45);
    // The end face is held axially; lateral contraction is free except at one line per
    // direction, which a uniform stress leaves unmoved.
    b.fixed = mesh
        .nodes
        .iter()
        .map(|x| {
            if x.x < 1e-9 { 0b001 | if x.y < 1e-9 { 0b010 } else { 0 } | if x.z < 1e-9 { 0b100 } else { 0 } } else { 0 }
        })
        .collect();
    // A small force keeps geometric non-linearity far below the tolerance.
    let force = 1e-7 * b.material.youngs_modulus * w * w;
    b.point_loads = face_traction(&mesh, |x| x.x > l - 1e-9, V::new(force, 0.0, 0.0));
    let sim = run(&Scene { bodies: vec![b.clone()], ..Default::default() });
    assert!(sim.status.is_converged(), "bar: {}", sim.status);
    let tip: Vec<f64> =
        mesh.nodes.iter().zip(&sim.positions).filter(|(x, _)| x.x > l - 1e-9).map(|(x, y)| y.x - x.x).collect();
    let tip = tip.iter().sum::<f64>() / tip.len() as f64;
    let exact = force * l / (b.material.youngs_modulus * w * w);
    (tip - exact).abs() / exact
}

/// Consistent nodal forces of a uniform traction (total `total`) on the boundary triangles
/// whose vertices all satisfy `on`.
fn face_traction(mesh: &TetMesh, on: impl Fn(&V) -> bool, total: V) -> Vec<(u32, V)> {
    let mut area = vec![0.0; mesh.nodes.len()];
    let mut sum = 0.0;
    for s in mesh.surfaces() {
        for t in &s.triangles {
            let p = t.map(|i| mesh.nodes[i as usize]);
            if p.iter().all(&on) {
                let a = (p[1] - p[0]).cross(&(p[2] - p[0])).norm() / 2.0;
                sum += a;
                for &i in t {
                    area[i as usize] += a / 3.0;
                }
            }
        }
    }
    area.iter().enumerate().filter(|(_, a)| **a > 0.0).map(|(i, a)| (i as u32, total * (a / sum))).collect()
}

/// One row of the thick-walled sphere table.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct SphereRow {
    pub nodes: usize,
    pub tets: usize,
    pub poisson_ratio: f64,
    pub formulation: Formulation,
    /// Mean radial displacement of the inner wall against Lame, relative (signed).
    pub error: f64,
    /// With the cavity volume prescribed instead: the pressure found against the one applied.
    pub pressure_error: f64,
    pub seconds: f64,
}

/// The refinements of the sphere table: cells per cube face and radial layers, giving about
/// 2,300, 7,300 and 16,000 nodes (the sizes of the scikit-fem measurements).
pub const SPHERE_MESHES: [(usize, usize); 3] = [(8, 5), (12, 8), (16, 10)];

/// Lame's displacement `u(r)` of a sphere `a < r < b` under internal pressure `p`.
pub fn lame_displacement(p: f64, a: f64, b: f64, e: f64, nu: f64, r: f64) -> f64 {
    p * a.powi(3) * r / (e * (b.powi(3) - a.powi(3))) * ((1.0 - 2.0 * nu) + (1.0 + nu) * b.powi(3) / (2.0 * r.powi(3)))
}

/// The sphere (a = 10, b = 20 mm) under internal pressure, quarter-symmetric boundary
/// conditions on the coordinate planes; then the same sphere with its cavity volume
/// prescribed to the value the pressure produced.
pub fn thick_sphere(cells: usize, layers: usize, nu: f64, formulation: Formulation) -> SphereRow {
    let (a, bo) = (10.0, 20.0);
    let mesh = generate::spherical_shell(a, bo, cells, layers);
    let mut b = body(mesh.clone(), Model::Corotational, formulation, nu);
    let e = b.material.youngs_modulus;
    let p = 1e-6 * e;
    b.fixed = mesh.nodes.iter().map(|x| (0..3).map(|c| if x[c].abs() < 1e-9 { 1u8 << c } else { 0 }).sum()).collect();
    let lumen = mesh.surfaces().into_iter().find(|s| s.is_lumen()).map(|s| s.triangles).unwrap_or_default();
    let mut loads = vec![V::zeros(); mesh.nodes.len()];
    for t in &lumen {
        let x = t.map(|i| mesh.nodes[i as usize]);
        // Lumen normals point into the cavity; the pressure pushes the wall the other way.
        let area_normal = (x[1] - x[0]).cross(&(x[2] - x[0])) / 2.0;
        for &i in t {
            loads[i as usize] -= area_normal * (p / 3.0);
        }
    }
    b.point_loads = loads.iter().enumerate().filter(|(_, f)| f.norm() > 0.0).map(|(i, f)| (i as u32, *f)).collect();
    let started = std::time::Instant::now();
    let sim = run(&Scene { bodies: vec![b.clone()], ..Default::default() });
    assert!(sim.status.is_converged(), "sphere: {}", sim.status);
    let seconds = started.elapsed().as_secs_f64();
    let inner: Vec<usize> = (0..mesh.nodes.len()).filter(|&i| (mesh.nodes[i].norm() - a).abs() < 1e-9).collect();
    let u_a = inner.iter().map(|&i| sim.positions[i].norm() - a).sum::<f64>() / inner.len() as f64;
    let exact = lame_displacement(p, a, bo, e, nu, a);
    // Volume control: the cavity prescribed to the discrete volume the pressure produced.
    let cavity = |x: &[V]| -crate::mesh::enclosed_volume(x, &lumen);
    let target = cavity(&mesh.nodes) * ((a + exact) / a).powi(3);
    b.point_loads.clear();
    b.lumen_volume = Some(target);
    let controlled = run(&Scene { bodies: vec![b], ..Default::default() });
    assert!(controlled.status.is_converged(), "sphere by volume: {}", controlled.status);
    SphereRow {
        nodes: mesh.nodes.len(),
        tets: mesh.tets.len(),
        poisson_ratio: nu,
        formulation,
        error: (u_a - exact) / exact,
        pressure_error: (controlled.lumen_pressures[0] - p) / p,
        seconds,
    }
}

/// One row of the cantilever table.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct CantileverRow {
    pub cells: [usize; 3],
    pub nodes: usize,
    pub formulation: Formulation,
    /// Tip deflection over Timoshenko's.
    pub ratio: f64,
}

pub const CANTILEVER_MESHES: [[usize; 3]; 3] = [[10, 1, 1], [20, 2, 2], [40, 4, 4]];

/// A 20 x 2 x 2 mm cantilever clamped at x = 0 with a shear load on its free end, against
/// Timoshenko's tip deflection `P L^3 / (3 E I) + P L / (k G A)`.
pub fn cantilever(cells: [usize; 3], formulation: Formulation) -> CantileverRow {
    let (l, h) = (20.0, 2.0);
    let nu = 0.45;
    let mesh = generate::block([l, h, h], cells);
    let mut b = body(mesh.clone(), Model::Corotational, formulation, nu);
    b.fixed = mesh.nodes.iter().map(|x| if x.x < 1e-9 { 0b111 } else { 0 }).collect();
    let e = b.material.youngs_modulus;
    let load = 1e-6 * e * h * h;
    b.point_loads = face_traction(&mesh, |x| x.x > l - 1e-9, V::new(0.0, 0.0, -load));
    let sim = run(&Scene { bodies: vec![b.clone()], ..Default::default() });
    assert!(sim.status.is_converged(), "cantilever: {}", sim.status);
    let tip: Vec<f64> =
        mesh.nodes.iter().zip(&sim.positions).filter(|(x, _)| x.x > l - 1e-9).map(|(x, y)| x.z - y.z).collect();
    let tip = tip.iter().sum::<f64>() / tip.len() as f64;
    let i = h.powi(4) / 12.0;
    let g = b.material.mu();
    let shear = 10.0 * (1.0 + nu) / (12.0 + 11.0 * nu);
    let exact = load * l.powi(3) / (3.0 * e * i) + load * l / (shear * g * h * h);
    CantileverRow { cells, nodes: mesh.nodes.len(), formulation, ratio: tip / exact }
}

/// What a contact test found.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct ContactResult {
    /// `|contact force + load| / |load|` along the load; the rest of the contact force is held
    /// by the two nodes that keep the block from sliding.
    pub balance: f64,
    /// The contact force across the load, over the load: zero for an ideal frictionless
    /// contact, non-zero where the summed pair barriers of a triangulated surface push sideways.
    pub lateral: f64,
    /// Vertices inside the obstacle or edges through a surface.
    pub crossings: usize,
    /// The smallest gap between the surfaces (mm).
    pub min_gap: f64,
    pub iterations: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Obstacle {
    /// A rigid triangulated square.
    TrianglePlane,
    /// An analytic half-space.
    HalfSpace,
    /// An analytic sphere under the block's centre.
    Sphere,
    /// A second deformable block, its bottom fixed.
    Block,
}

/// A 4 x 4 x 2 mm block above an obstacle, pushed onto it by a load spread over its volume.
/// Two nodes are held in plane so that the frictionless block cannot slide or spin.
pub fn pressed_block(obstacle: Obstacle) -> ContactResult {
    let mesh = generate::block([4.0, 4.0, 2.0], [4, 4, 2]);
    let gap = 0.3;
    let lift = V::new(-2.0, -2.0, gap);
    let mesh = TetMesh { nodes: mesh.nodes.iter().map(|x| x + lift).collect(), tets: mesh.tets };
    let mut b = Body::new("block", mesh.clone(), Material::new(Model::NeoHookean, 1.0, 0.45));
    let load = V::new(0.0, 0.0, -2.0);
    b.force = load;
    let centre = mesh.nodes.iter().position(|x| x.x.abs() < 1e-9 && x.y.abs() < 1e-9 && (x.z - gap - 2.0).abs() < 1e-9);
    let side =
        mesh.nodes.iter().position(|x| (x.x - 2.0).abs() < 1e-9 && x.y.abs() < 1e-9 && (x.z - gap - 2.0).abs() < 1e-9);
    if let (Some(c), Some(s)) = (centre, side) {
        b.fixed[c] = 0b011;
        b.fixed[s] = 0b010;
    }
    let mut scene = Scene { bodies: vec![b], ..Default::default() };
    scene.contact.distance = 0.5;
    match obstacle {
        Obstacle::TrianglePlane => {
            // Rotated and shifted against the block's grid: a vertex exactly above a plane
            // vertex or edge sits on a ridge of the summed barrier (an IPC artefact), and a
            // solver leaves such a balance point only slowly.
            let (n, half) = (7, 7.0);
            let turn = Rotation3::from_axis_angle(&V::z_axis(), 0.3);
            let mut vertices = Vec::new();
            for j in 0..=n {
                for i in 0..=n {
                    let (u, v) = (i as f64 / n as f64, j as f64 / n as f64);
                    vertices.push(turn * V::new(-half + 2.0 * half * u + 0.37, -half + 2.0 * half * v + 0.61, 0.0));
                }
            }
            let id = |i: usize, j: usize| (i + (n + 1) * j) as u32;
            let mut triangles = Vec::new();
            for j in 0..n {
                for i in 0..n {
                    triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                    triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
                }
            }
            scene.rigid.push(RigidSurface { name: "plane".into(), vertices, triangles });
        }
        Obstacle::HalfSpace => scene.planes.push(Plane { point: V::zeros(), normal: V::z() }),
        Obstacle::Sphere => scene.spheres.push(Sphere { center: V::new(0.0, 0.0, -5.0), radius: 5.0 }),
        Obstacle::Block => {
            let below = generate::block([3.0, 3.0, 1.0], [3, 3, 1]);
            let below =
                TetMesh { nodes: below.nodes.iter().map(|x| x + V::new(-1.5, -1.5, -1.0)).collect(), tets: below.tets };
            let mut support = Body::new("support", below.clone(), Material::new(Model::NeoHookean, 2.0, 0.45));
            support.fixed = below.nodes.iter().map(|x| if x.z < -1.0 + 1e-9 { 0b111 } else { 0 }).collect();
            scene.bodies.push(support);
        }
    }
    let sim = run(&scene);
    assert!(sim.status.is_converged(), "pressed block on {obstacle:?}: {}", sim.status);
    let system = System::new(&scene).unwrap_or_else(|e| panic!("{e}"));
    let x = &sim.positions;
    let constraints = system.contact.constraints(x);
    let mut g = vec![V::zeros(); x.len()];
    system.contact.add_gradient(&constraints, x, &mut g);
    // The barrier's push on the upper block (its nodes come first).
    let upper = system.body_nodes(0);
    let push: V = -g[upper.clone()].iter().sum::<V>();
    let min_gap = constraints.iter().map(|c| c.distance(x).0).fold(f64::INFINITY, f64::min);
    let mut crossings = system.contact.intersections(x);
    if obstacle == Obstacle::TrianglePlane {
        crossings += x[upper].iter().filter(|p| p.z < 0.0).count();
    }
    let along = load.normalize();
    let lateral = (push - along * push.dot(&along)).norm() / load.norm();
    ContactResult {
        balance: (push + load).dot(&along).abs() / load.norm(),
        lateral,
        crossings,
        min_gap,
        iterations: sim.stats.iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [(Model, Formulation); 4] = [
        (Model::Corotational, Formulation::Standard),
        (Model::Corotational, Formulation::NodalPressure),
        (Model::NeoHookean, Formulation::Standard),
        (Model::NeoHookean, Formulation::NodalPressure),
    ];

    #[test]
    fn affine_boundary_motion_is_reproduced_inside() {
        for (m, f) in ALL {
            let e = patch_test(m, f);
            assert!(e < 1e-9, "{m:?} {f:?}: {e:e}");
        }
    }

    #[test]
    fn rigid_rotation_produces_no_force() {
        for (m, f) in ALL {
            let r = rotation_force(m, f);
            assert!(r < 1e-12, "{m:?} {f:?}: {r:e}");
        }
    }

    #[test]
    fn uniaxial_bar_matches_fl_over_ea() {
        for (m, f) in ALL {
            let e = bar(m, f);
            assert!(e < 1e-6, "{m:?} {f:?}: {e:e}");
        }
    }

    fn order(rows: &[SphereRow]) -> Vec<f64> {
        rows.windows(2)
            .map(|w| (w[0].error.abs() / w[1].error.abs()).ln() / ((w[1].nodes as f64 / w[0].nodes as f64).ln() / 3.0))
            .collect()
    }

    #[test]
    fn thick_sphere_nodal_pressure_beats_plain_p1_and_converges() {
        let meshes = [(4, 2), (6, 3), (8, 4)];
        let plain: Vec<SphereRow> =
            meshes.iter().map(|&(c, l)| thick_sphere(c, l, 0.45, Formulation::Standard)).collect();
        let nodal: Vec<SphereRow> =
            meshes.iter().map(|&(c, l)| thick_sphere(c, l, 0.45, Formulation::NodalPressure)).collect();
        for (p, n) in plain.iter().zip(&nodal) {
            assert!(n.error.abs() <= 0.5 * p.error.abs(), "{n:?} against {p:?}");
            // The pressure that holds the prescribed volume is as accurate as the displacement.
            assert!((n.pressure_error.abs() - n.error.abs()).abs() <= 0.5 * n.error.abs(), "{n:?}");
        }
        for o in order(&nodal) {
            assert!(o >= 1.7, "order {o} in {nodal:?}");
        }
    }

    #[test]
    fn cantilever_converges_and_locks_less_with_nodal_pressure() {
        let plain: Vec<f64> =
            CANTILEVER_MESHES[..2].iter().map(|&c| cantilever(c, Formulation::Standard).ratio).collect();
        let nodal: Vec<f64> =
            CANTILEVER_MESHES[..2].iter().map(|&c| cantilever(c, Formulation::NodalPressure).ratio).collect();
        for k in 0..2 {
            assert!(nodal[k] > plain[k] && nodal[k] < 1.05, "{nodal:?} {plain:?}");
        }
        assert!(nodal[1] > nodal[0] && plain[1] > plain[0]);
    }

    #[test]
    fn contact_forces_balance_the_load_without_crossings() {
        for obstacle in [Obstacle::HalfSpace, Obstacle::TrianglePlane, Obstacle::Sphere, Obstacle::Block] {
            let r = pressed_block(obstacle);
            assert!(r.balance < 1e-6, "{obstacle:?}: {r:?}");
            assert_eq!(r.crossings, 0, "{obstacle:?}: {r:?}");
            assert!(r.min_gap > 0.0 && r.min_gap < 0.5, "{obstacle:?}: {r:?}");
        }
    }

    #[test]
    fn a_lumen_that_hits_its_cavity_is_infeasible_with_its_shortfall() {
        let mesh = generate::spherical_shell(5.0, 6.0, 4, 1);
        let mut b = Body::new("bladder", mesh.clone(), Material::new(Model::NeoHookean, 0.5, 0.45));
        let start = mesh.lumen_volume();
        b.lumen_volume = Some(3.0 * start);
        b.fixed[0] = 0b111;
        let (vertices, triangles) = generate::ellipsoid_surface(V::zeros(), V::repeat(7.0), 6);
        let scene = Scene {
            bodies: vec![b],
            rigid: vec![RigidSurface { name: "cavity".into(), vertices, triangles }],
            ..Default::default()
        };
        let mut options = StaticOptions::default();
        options.newton.max_iterations = 40;
        options.max_bisections = 2;
        let sim = solve(&scene, &options).unwrap_or_else(|e| panic!("{e}"));
        let crate::status::Status::Infeasible { shortfall } = sim.status else { panic!("{}", sim.status) };
        let target = 3.0 * start;
        // The lumen stays inside the cavity's polyhedron, itself inside the sphere of r = 7;
        // how much less it reaches depends on how far the pressure squeezed the compressible
        // (nu = 0.45) wall before the rounds stopped, so only these bounds are physics.
        let cavity = 4.0 / 3.0 * std::f64::consts::PI * 7f64.powi(3);
        assert!(shortfall > target - cavity && shortfall < target - start, "shortfall {shortfall} of {start}");
        let reached = sim.lumen_volumes[0];
        assert!((reached + shortfall - target).abs() < 1e-9 * target, "{reached} + {shortfall} vs {target}");
    }

    #[test]
    fn a_lumen_short_of_its_volume_while_merely_touching_a_plane_is_not_converged() {
        // A solve cut short while inflating a shell that rests on a plane: the plane holds a
        // patch of the wall, not the volume, so the shortfall is the solver's, not the scene's.
        let mesh = generate::spherical_shell(5.0, 6.0, 4, 1);
        let mut b = Body::new("bladder", mesh.clone(), Material::new(Model::NeoHookean, 0.5, 0.45));
        b.lumen_volume = Some(3.0 * mesh.lumen_volume());
        b.fixed[0] = 0b111;
        let bottom = mesh.nodes.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
        let scene = Scene {
            bodies: vec![b],
            planes: vec![Plane { point: V::new(0.0, 0.0, bottom - 0.3), normal: V::z() }],
            ..Default::default()
        };
        let mut options = StaticOptions::default();
        options.newton.max_iterations = 3;
        options.max_bisections = 0;
        let sim = solve(&scene, &options).unwrap_or_else(|e| panic!("{e}"));
        assert!(matches!(sim.status, crate::status::Status::NotConverged { .. }), "{}", sim.status);
        let system = System::new(&scene).unwrap();
        assert!(!system.contact.constraints(&sim.positions).is_empty(), "the wall should rest on the plane");
    }

    #[test]
    fn bad_scenes_are_errors_not_panics() {
        let mesh = generate::block([1.0, 1.0, 1.0], [1, 1, 1]);
        let mut b = Body::new("organ", mesh, Material::new(Model::NeoHookean, 1.0, 0.45));
        b.force = V::new(f64::NAN, 0.0, 0.0);
        let err =
            solve(&Scene { bodies: vec![b.clone()], ..Default::default() }, &StaticOptions::default()).unwrap_err();
        assert!(err.to_string().contains("organ") && err.to_string().contains("force"), "{err}");
        b.force = V::zeros();
        b.lumen_volume = Some(10.0);
        let err = solve(&Scene { bodies: vec![b], ..Default::default() }, &StaticOptions::default()).unwrap_err();
        assert!(err.to_string().contains("no lumen"), "{err}");
        assert!(solve(&Scene::default(), &StaticOptions::default()).is_err());
    }
}
