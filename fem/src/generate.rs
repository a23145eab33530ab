//! Procedural meshes for validation and benchmarks: blocks, and hollow shells extruded from a
//! cube-sphere, whose resolution and wall thickness are parameters rather than files.
//!
//! Shells are layers of prisms split into three tetrahedra by the smallest-index rule
//! (Dompierre et al. 1999), which makes neighbouring prisms agree on every shared face.

use crate::mesh::{TetMesh, tet_volume};
use nalgebra::Vector3;
use std::collections::HashMap;

/// A box `[0, size]` of `cells` hexahedra, each split into six tetrahedra around its main
/// diagonal (Kuhn), which is conforming because every hexahedron is split the same way.
pub fn block(size: [f64; 3], cells: [usize; 3]) -> TetMesh {
    let [nx, ny, nz] = cells;
    let id = |i: usize, j: usize, k: usize| (i + (nx + 1) * (j + (ny + 1) * k)) as u32;
    let mut nodes = Vec::new();
    for k in 0..=nz {
        for j in 0..=ny {
            for i in 0..=nx {
                nodes.push(Vector3::new(
                    size[0] * i as f64 / nx as f64,
                    size[1] * j as f64 / ny as f64,
                    size[2] * k as f64 / nz as f64,
                ));
            }
        }
    }
    let mut tets = Vec::new();
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                for axes in [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]] {
                    let mut c = [i, j, k];
                    let mut tet = [id(c[0], c[1], c[2]); 4];
                    for (step, &axis) in axes.iter().enumerate() {
                        c[axis] += 1;
                        tet[step + 1] = id(c[0], c[1], c[2]);
                    }
                    tets.push(tet);
                }
            }
        }
    }
    let mut mesh = TetMesh { nodes, tets };
    mesh.orient();
    mesh
}

/// A closed triangulation of the unit sphere: the cube's six faces with `n x n` cells each,
/// mapped equi-angularly so the triangles are of similar size.
pub fn cube_sphere(n: usize) -> (Vec<Vector3<f64>>, Vec<[u32; 3]>) {
    let mut index: HashMap<[i64; 3], u32> = HashMap::new();
    let mut points = Vec::new();
    let mut triangles = Vec::new();
    let n = n as i64;
    let mut id = |p: [i64; 3], points: &mut Vec<Vector3<f64>>| {
        *index.entry(p).or_insert_with(|| {
            let t = |c: i64| (std::f64::consts::FRAC_PI_4 * (2.0 * c as f64 / n as f64 - 1.0)).tan();
            points.push(Vector3::new(t(p[0]), t(p[1]), t(p[2])).normalize());
            (points.len() - 1) as u32
        })
    };
    for axis in 0..3 {
        for side in [0, n] {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            for a in 0..n {
                for b in 0..n {
                    let corner = |da: i64, db: i64| {
                        let mut p = [0; 3];
                        p[axis] = side;
                        p[u] = a + da;
                        p[v] = b + db;
                        p
                    };
                    let q = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)].map(|p| id(p, &mut points));
                    // Alternate the diagonal so that the sphere has no preferred direction.
                    let tris = if (a + b) % 2 == 0 {
                        [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
                    } else {
                        [[q[0], q[1], q[3]], [q[1], q[2], q[3]]]
                    };
                    for mut t in tris {
                        let [p0, p1, p2] = t.map(|i| points[i as usize]);
                        if (p1 - p0).cross(&(p2 - p0)).dot(&p0) < 0.0 {
                            t.swap(1, 2);
                        }
                        triangles.push(t);
                    }
                }
            }
        }
    }
    (points, triangles)
}

/// Extrudes a closed triangulated surface into `layers` layers of prisms; `place(k, i)` gives
/// node `i` of layer `k` (layer 0 is the inner wall).
pub fn extrude(
    surface_len: usize,
    triangles: &[[u32; 3]],
    layers: usize,
    place: impl Fn(usize, usize) -> Vector3<f64>,
) -> TetMesh {
    let mut nodes = Vec::with_capacity(surface_len * (layers + 1));
    for k in 0..=layers {
        for i in 0..surface_len {
            nodes.push(place(k, i));
        }
    }
    let mut tets = Vec::with_capacity(3 * triangles.len() * layers);
    let n = surface_len as u32;
    for k in 0..layers as u32 {
        for t in triangles {
            let bottom = t.map(|i| i + k * n);
            let top = t.map(|i| i + (k + 1) * n);
            for mut tet in split_prism(bottom, top) {
                if tet_volume(tet.map(|i| &nodes[i as usize])) < 0.0 {
                    tet.swap(2, 3);
                }
                tets.push(tet);
            }
        }
    }
    TetMesh { nodes, tets }
}

/// Three tetrahedra of the prism `bottom`-`top` whose quad-face diagonals each pass through
/// that face's smallest node index.
fn split_prism(bottom: [u32; 3], top: [u32; 3]) -> [[u32; 4]; 3] {
    // Ordering p = (p0, p1, p2) of the corners gives tets (p0 p1 p2 p0'), (p1 p2 p0' p1'),
    // (p2 p0' p1' p2'), whose diagonal on quad (pi, pj), i before j, runs from pj to pi'.
    let wants_before = |u: usize, v: usize| {
        // true if corner u must come before corner v
        let quad = [bottom[u], bottom[v], top[u], top[v]];
        let m = *quad.iter().min().unwrap_or(&0);
        // The diagonal bottom[v]-top[u] holds m when u comes first.
        m == bottom[v] || m == top[u]
    };
    let orders = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
    let p = orders
        .into_iter()
        .find(|p| wants_before(p[0], p[1]) && wants_before(p[1], p[2]) && wants_before(p[0], p[2]))
        .unwrap_or([0, 1, 2]);
    let (b, t) = (p.map(|i| bottom[i]), p.map(|i| top[i]));
    [[b[0], b[1], b[2], t[0]], [b[1], b[2], t[0], t[1]], [b[2], t[0], t[1], t[2]]]
}

/// A thick-walled sphere, inner radius `a`, outer `b`: `n x n` cells per cube face and
/// `layers` radial layers, `(6 n^2 + 2)(layers + 1)` nodes.
pub fn spherical_shell(a: f64, b: f64, n: usize, layers: usize) -> TetMesh {
    let (dirs, triangles) = cube_sphere(n);
    extrude(dirs.len(), &triangles, layers, |k, i| dirs[i] * (a + (b - a) * k as f64 / layers as f64))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn meshes_are_valid_and_fill_their_volume() {
        let block = block([2.0, 3.0, 4.0], [3, 2, 5]);
        block.validate().unwrap();
        let v: f64 = block.reference().volume.iter().sum();
        assert!((v - 24.0).abs() < 1e-12);
        let shell = spherical_shell(10.0, 20.0, 8, 5);
        shell.validate().unwrap();
        assert_eq!(shell.nodes.len(), (6 * 64 + 2) * 6);
        let v: f64 = shell.reference().volume.iter().sum();
        let exact = 4.0 / 3.0 * std::f64::consts::PI * (20f64.powi(3) - 10f64.powi(3));
        assert!((v / exact - 1.0).abs() < 0.02, "{v} vs {exact}");
        let surfaces = shell.surfaces();
        assert_eq!(surfaces.len(), 2);
    }

    #[test]
    fn the_tandem_and_ovoids_sit_in_the_lumen_clear_of_the_wall() {
        let scene = study_scene(1.0, Applicator::TandemAndOvoids);
        let applicator = &scene.rigid[0];
        assert_eq!(applicator.triangles.len(), 2464);
        let wall = &scene.bodies[0].mesh.nodes;
        let clearance = applicator
            .vertices
            .iter()
            .flat_map(|a| wall.iter().map(move |w| (a - w).norm()))
            .fold(f64::INFINITY, f64::min);
        assert!(clearance > 1.0 && clearance < 2.5, "{clearance}");
        let system = crate::system::System::new(&scene).unwrap();
        assert_eq!(system.contact.intersections(&system.start), 0);
    }

    #[test]
    fn the_rod_is_a_closed_capsule_oriented_like_the_other_surfaces() {
        let (v, t) = rod_surface(4.0, -25.0, 25.0, 40, 8, 15);
        assert_eq!(t.len(), 2400);
        let exact = std::f64::consts::PI * 16.0 * 50.0 + 4.0 / 3.0 * std::f64::consts::PI * 64.0;
        let volume = crate::mesh::enclosed_volume(&v, &t);
        let (e, et) = ellipsoid_surface(Vector3::zeros(), Vector3::new(1.0, 1.0, 1.0), 4);
        let reference = crate::mesh::enclosed_volume(&e, &et);
        assert_eq!(volume.signum(), reference.signum());
        assert!((volume.abs() / exact - 1.0).abs() < 0.01, "{volume} vs {exact}");
        // Closed: every edge in exactly two triangles.
        let mut edges = std::collections::HashMap::new();
        for tri in &t {
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                *edges.entry((a.min(b), a.max(b))).or_insert(0) += 1;
            }
        }
        assert!(edges.values().all(|&n| n == 2));
    }
}
/// An ellipsoidal shell with semi-axes `axes` (outer wall) and wall thickness `wall`, centred
/// at `centre`, one layer of prisms through the wall: the shape of a hollow organ.
pub fn ellipsoidal_shell(centre: Vector3<f64>, axes: Vector3<f64>, wall: f64, n: usize) -> TetMesh {
    let (dirs, triangles) = cube_sphere(n);
    extrude(dirs.len(), &triangles, 1, |k, i| {
        let outer = dirs[i].component_mul(&axes);
        // Offset inward along the ellipsoid's normal, so the wall has the same thickness all round.
        let normal = dirs[i].component_div(&axes).normalize();
        centre + outer - normal * (wall * (1 - k) as f64)
    })
}

/// A closed triangle surface of an ellipsoid (a rigid obstacle).
pub fn ellipsoid_surface(centre: Vector3<f64>, axes: Vector3<f64>, n: usize) -> (Vec<Vector3<f64>>, Vec<[u32; 3]>) {
    let (dirs, triangles) = cube_sphere(n);
    (dirs.iter().map(|d| centre + d.component_mul(&axes)).collect(), triangles)
}

/// A capsule (a tandem applicator) along `z` of `radius` from `z0` to `z1`: `around`
/// segments per ring, `cap` rings per hemispherical end and `length` segments along the
/// cylinder, so that no triangle is a sliver. Outward-oriented.
pub fn rod_surface(
    radius: f64,
    z0: f64,
    z1: f64,
    around: usize,
    cap: usize,
    length: usize,
) -> (Vec<Vector3<f64>>, Vec<[u32; 3]>) {
    let (around, cap, length) = (around.max(3), cap.max(1), length.max(1));
    // The profile from the bottom pole to the top pole: (ring radius, z).
    let mut profile = Vec::new();
    for k in 1..=cap {
        let phi = std::f64::consts::FRAC_PI_2 * k as f64 / cap as f64;
        profile.push((radius * phi.sin(), z0 - radius * phi.cos()));
    }
    for k in 1..length {
        profile.push((radius, z0 + (z1 - z0) * k as f64 / length as f64));
    }
    for k in (1..=cap).rev() {
        let phi = std::f64::consts::FRAC_PI_2 * k as f64 / cap as f64;
        profile.push((radius * phi.sin(), z1 + radius * phi.cos()));
    }
    let mut vertices = vec![Vector3::new(0.0, 0.0, z0 - radius)];
    for &(r, z) in &profile {
        for j in 0..around {
            let t = std::f64::consts::TAU * j as f64 / around as f64;
            vertices.push(Vector3::new(r * t.cos(), r * t.sin(), z));
        }
    }
    let top = vertices.len() as u32;
    vertices.push(Vector3::new(0.0, 0.0, z1 + radius));
    let ring = |i: usize, j: usize| (1 + i * around + j % around) as u32;
    let mut triangles = Vec::new();
    for j in 0..around {
        triangles.push([0, ring(0, j + 1), ring(0, j)]);
    }
    for i in 0..profile.len() - 1 {
        for j in 0..around {
            triangles.push([ring(i, j), ring(i, j + 1), ring(i + 1, j + 1)]);
            triangles.push([ring(i, j), ring(i + 1, j + 1), ring(i + 1, j)]);
        }
    }
    let last = profile.len() - 1;
    for j in 0..around {
        triangles.push([top, ring(last, j), ring(last, j + 1)]);
    }
    (vertices, triangles)
}

/// The rigid surface in `study_scene`'s uterine lumen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Applicator {
    /// A capsule along the organ's axis. The organ, fixed only in z, can turn about it and
    /// slide around it, held by nothing but the cavity and the bladder.
    Rod,
    /// A tandem with two ovoids beside it, as in the study: contact with three convex
    /// bodies at once.
    TandemAndOvoids,
}

/// A tandem-and-ovoids applicator of 2,464 triangles (the study's has ~2,500) in the lumen of
/// `study_scene`'s vagina-uterus (inner semi-axes 13 x 11 x 39 mm): a tandem of radius 3 mm
/// up the axis from z = -10 to 25 mm, and two ovoids of radius 3.5 mm beside it at
/// x = -7.5 and 7.5 mm, z = -10 mm, 2 mm from the wall's nearest node.
pub fn tandem_and_ovoids() -> (Vec<Vector3<f64>>, Vec<[u32; 3]>) {
    let (mut vertices, mut triangles) = rod_surface(3.0, -10.0, 25.0, 32, 7, 12);
    for x in [-7.5, 7.5] {
        let (v, t) = ellipsoid_surface(Vector3::new(x, 0.0, -10.0), Vector3::repeat(3.5), 6);
        let offset = vertices.len() as u32;
        vertices.extend(v);
        triangles.extend(t.iter().map(|t| t.map(|i| i + offset)));
    }
    (vertices, triangles)
}

/// A scene the size of the study's (Table 3), procedurally: a hollow vagina-uterus (1 mm
/// wall) pushed by an external force onto a rigid applicator in its lumen, a hollow bladder (2 mm
/// wall) filled 30% beyond its start volume against it, a rigid cavity around both, bases
/// fixed as in every prepared scene (the study's in z, anchored over their lowest 3 mm).
/// `scale` multiplies the number of tetrahedra.
pub fn study_scene(scale: f64, applicator: Applicator) -> crate::scene::Scene {
    use crate::material::{Material, Model};
    use crate::scene::{ANCHORS, Body, RigidSurface, STUDY_BASES, Scene};
    let s = scale.max(0.05).sqrt();
    let n_vu = (11.0 * s).round() as usize;
    let n_bl = (7.0 * s).round() as usize;
    let vu_axes = Vector3::new(14.0, 12.0, 40.0);
    let vu = ellipsoidal_shell(Vector3::zeros(), vu_axes, 1.0, n_vu.max(2));
    let bl_centre = Vector3::new(30.0, 0.0, 5.0);
    let bl_axes = Vector3::new(14.0, 16.0, 14.0);
    let bladder = ellipsoidal_shell(bl_centre, bl_axes, 2.0, n_bl.max(2));
    let mut vu_body = Body::new("vagina-uterus", vu.clone(), Material::new(Model::Corotational, 0.5, 0.45));
    vu_body.fix_base(STUDY_BASES[0], ANCHORS[0]);
    vu_body.force = Vector3::new(-40.0, 0.0, 20.0);
    let mut bl_body = Body::new("bladder", bladder.clone(), Material::new(Model::NeoHookean, 0.3, 0.45));
    bl_body.fix_base(STUDY_BASES[1], ANCHORS[1]);
    let lumen = bladder.lumen_volume();
    bl_body.lumen_volume = Some(1.3 * lumen);
    let (rod_v, rod_t) = match applicator {
        // 2,400 triangles, radius 4 mm, inside the lumen (inner semi-axes 13 x 11).
        Applicator::Rod => rod_surface(4.0, -25.0, 25.0, 40, 8, 15),
        Applicator::TandemAndOvoids => tandem_and_ovoids(),
    };
    let (cav_v, cav_t) = ellipsoid_surface(
        Vector3::new(14.0, 0.0, 0.0),
        Vector3::new(36.0, 22.0, 46.0),
        (9.0 * s).round().max(3.0) as usize,
    );
    Scene {
        bodies: vec![vu_body, bl_body],
        rigid: vec![
            RigidSurface { name: "applicator".into(), vertices: rod_v, triangles: rod_t },
            RigidSurface { name: "cavity".into(), vertices: cav_v, triangles: cav_t },
        ],
        ..Default::default()
    }
}
