//! Keeps a lumen inside its organ's wall after decimation.
//!
//! The outer wall and the lumen are decimated separately, each within a fraction of a
//! millimetre of where it was; across a 1 mm vaginal wall that is enough for the two to
//! touch or cross where the wall curves tightly (the lateral edges of the flattened
//! vagina), and a mesher cannot fill a wall that crosses itself. So lumen vertices too close
//! to the outer wall, and lumen triangles too close to its vertices, are pushed into the
//! cavity until a clearance holds: the lumen is the modelling assumption, the contour is
//! the data, and only the lumen moves.

use crate::surface::TriSurface;
use nalgebra::Vector3;
use parry3d_f64::math::{Pose, Vector as PVector};
use parry3d_f64::query::PointQuery;
use parry3d_f64::shape::{FeatureId, TriMesh, TriMeshFlags, Triangle};

fn pv(v: &Vector3<f64>) -> PVector {
    PVector::new(v.x, v.y, v.z)
}

fn oriented(s: &TriSurface) -> Option<TriMesh> {
    TriMesh::with_flags(s.vertices.iter().map(pv).collect(), s.triangles.clone(), TriMeshFlags::ORIENTED).ok()
}

/// Area-weighted vertex normals along the surface's orientation.
fn normals(s: &TriSurface) -> Vec<Vector3<f64>> {
    let mut n = vec![Vector3::zeros(); s.vertices.len()];
    for t in &s.triangles {
        let [a, b, c] = t.map(|v| s.vertices[v as usize]);
        let f = (b - a).cross(&(c - a));
        for &v in t {
            n[v as usize] += f;
        }
    }
    n.iter().map(|v| v.try_normalize(0.0).unwrap_or_else(Vector3::zeros)).collect()
}

/// Pushes `lumen` (oriented into its cavity) away from `outer` (outward) until every lumen
/// vertex is inside `outer` at least `clearance` from it and every vertex of `outer` is at
/// least `clearance` from `lumen`. Returns how many vertex moves it made, or an error if the
/// surfaces still cross.
pub fn separate(outer: &TriSurface, lumen: &mut TriSurface, clearance: f64) -> Result<usize, String> {
    let outer_mesh = oriented(outer).ok_or("the outer wall cannot be indexed")?;
    let mut moves = 0;
    for _ in 0..50 {
        let n = normals(lumen);
        let mut push = vec![0.0f64; lumen.vertices.len()];
        for (v, x) in lumen.vertices.iter().enumerate() {
            let p = outer_mesh.project_local_point(pv(x), false);
            let d = (Vector3::new(p.point.x, p.point.y, p.point.z) - x).norm();
            let signed = if p.is_inside { d } else { -d };
            if signed < clearance {
                push[v] = push[v].max(clearance - signed);
            }
        }
        let lumen_mesh = oriented(lumen).ok_or("the lumen cannot be indexed")?;
        for x in &outer.vertices {
            let (p, feature) = lumen_mesh.project_local_point_and_get_feature(pv(x));
            let d = (Vector3::new(p.point.x, p.point.y, p.point.z) - x).norm();
            // The wall's own vertices lie on the tissue side of the lumen ("inside" it,
            // as the lumen is oriented into its cavity).
            let signed = if p.is_inside { d } else { -d };
            if signed < clearance {
                let face = match feature {
                    FeatureId::Face(f) => Some(f as usize % lumen.triangles.len()),
                    _ => None,
                };
                let near: Vec<u32> = match face {
                    Some(f) => lumen.triangles[f].to_vec(),
                    None => {
                        // An edge or vertex: the lumen vertices nearest the point.
                        let mut best = (f64::INFINITY, 0u32);
                        for (v, y) in lumen.vertices.iter().enumerate() {
                            let e = (y - x).norm();
                            if e < best.0 {
                                best = (e, v as u32);
                            }
                        }
                        vec![best.1]
                    }
                };
                for v in near {
                    push[v as usize] = push[v as usize].max(clearance - signed);
                }
            }
        }
        // Vertices clear, edges may still cross: push the lumen triangles that do.
        for (_, b) in crossings(outer, lumen) {
            for v in lumen.triangles[b] {
                push[v as usize] = push[v as usize].max(clearance);
            }
        }
        let mut any = false;
        for (v, &p) in push.iter().enumerate() {
            if p > 0.0 {
                lumen.vertices[v] += n[v] * (p + 0.05 * clearance);
                moves += 1;
                any = true;
            }
        }
        if !any {
            return Ok(moves);
        }
    }
    match crossings(outer, lumen).first() {
        Some((a, b)) => Err(format!("outer triangle {a} still crosses lumen triangle {b} after 50 rounds")),
        None => Err(format!("the lumen could not be kept {clearance} mm inside the wall in 50 rounds")),
    }
}

/// The pairs of triangles, one from each surface, that intersect.
pub fn crossings(a: &TriSurface, b: &TriSurface) -> Vec<(usize, usize)> {
    let tri = |s: &TriSurface, t: &[u32; 3]| {
        let [x, y, z] = t.map(|v| pv(&s.vertices[v as usize]));
        Triangle::new(x, y, z)
    };
    let boxes = |s: &TriSurface| -> Vec<(Vector3<f64>, Vector3<f64>)> {
        s.triangles
            .iter()
            .map(|t| {
                let [x, y, z] = t.map(|v| s.vertices[v as usize]);
                (x.inf(&y).inf(&z), x.sup(&y).sup(&z))
            })
            .collect()
    };
    let (ba, bb) = (boxes(a), boxes(b));
    let mut found = Vec::new();
    for (i, (lo, hi)) in ba.iter().enumerate() {
        for (j, (lo2, hi2)) in bb.iter().enumerate() {
            if (0..3).any(|k| lo[k] > hi2[k] || lo2[k] > hi[k]) {
                continue;
            }
            let (ta, tb) = (tri(a, &a.triangles[i]), tri(b, &b.triangles[j]));
            let hit = parry3d_f64::query::intersection_test(&Pose::identity(), &ta, &Pose::identity(), &tb);
            if hit.map_or(true, |h| h.intersecting) {
                found.push((i, j));
            }
        }
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::voxelize::tests::sphere;

    #[test]
    fn a_lumen_poking_through_its_wall_is_pulled_back_inside() {
        let (v, t) = sphere(Vector3::zeros(), 10.0, 8);
        let outer = TriSurface { vertices: v, triangles: t };
        // A lumen of radius 9 shifted by 1.5 mm: it pokes 0.5 mm through one side.
        let (v, t) = sphere(Vector3::new(1.5, 0.0, 0.0), 9.0, 8);
        let mut lumen = TriSurface { vertices: v, triangles: t.iter().map(|t| [t[0], t[2], t[1]]).collect() };
        assert!(!crossings(&outer, &lumen).is_empty());
        let moves = separate(&outer, &mut lumen, 0.3).unwrap();
        assert!(moves > 0);
        assert!(crossings(&outer, &lumen).is_empty());
        lumen.check().unwrap();
        // Only the side that was too close moved: the far side keeps its 2.5 mm.
        let far = lumen.vertices.iter().map(|x| x.x).fold(f64::INFINITY, f64::min);
        assert!((far - (1.5 - 9.0)).abs() < 0.2, "{far}");
    }
}
