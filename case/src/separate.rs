//! Keeps a lumen inside its organ's wall, and one organ clear of another, after decimation.
//!
//! The outer wall and the lumen are decimated separately, each within a fraction of a
//! millimetre of where it was; across a 1 mm vaginal wall that is enough for the two to
//! touch or cross where the wall curves tightly (the lateral edges of the flattened
//! vagina), and a mesher cannot fill a wall that crosses itself. So lumen vertices too close
//! to the outer wall, and lumen triangles too close to its vertices, are pushed into the
//! cavity until a clearance holds: the lumen is the modelling assumption, the contour is
//! the data, and only the lumen moves. Organs whose contours touch (the bladder against the
//! uterus) come out of decimation crossing each other the same way; the simulation must
//! start with no surface crossing another, so one organ yields, locally, by the clearance.

use crate::surface::TriSurface;
use nalgebra::Vector3;
use parry3d_f64::math::{Pose, Vector as PVector};
use parry3d_f64::query::{PointQuery, PointQueryWithLocation};
use parry3d_f64::shape::{TriMesh, TriMeshFlags, Triangle, TrianglePointLocation};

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

/// Where `moving` must lie with respect to the solid `fixed` encloses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// Inside it (a lumen in its wall, oriented into its cavity).
    Inside,
    /// Outside it (another organ, oriented outward).
    Outside,
}

/// Pushes `moving` away from `fixed` until every vertex of `moving` is on `side` of it at
/// least `clearance` away, and every vertex of `fixed` is at least `clearance` from
/// `moving`. Only `moving` changes. Returns how many vertex moves it made, or an error if
/// the surfaces still cross.
pub fn separate(fixed: &TriSurface, moving: &mut TriSurface, side: Side, clearance: f64) -> Result<usize, String> {
    let inside = side == Side::Inside;
    // `moving` retreats along its own normals for a lumen (they point into its cavity,
    // away from the wall), against them for an organ (they point out, at the other one).
    let retreat = if inside { 1.0 } else { -1.0 };
    let fixed_mesh = oriented(fixed).ok_or("the fixed surface cannot be indexed")?;
    let mut moves = 0;
    // Directions fixed from the start, and steps of at most the clearance: normals
    // recomputed on a dented surface can turn over and run away.
    let n = normals(moving);
    for _ in 0..50 {
        let mut push = vec![0.0f64; moving.vertices.len()];
        for (v, x) in moving.vertices.iter().enumerate() {
            let p = fixed_mesh.project_local_point(pv(x), false);
            let d = (Vector3::new(p.point.x, p.point.y, p.point.z) - x).norm();
            let signed = if p.is_inside == inside { d } else { -d };
            if signed < clearance {
                push[v] = push[v].max(clearance - signed);
            }
        }
        let moving_mesh = oriented(moving).ok_or("the moving surface cannot be indexed")?;
        for x in &fixed.vertices {
            let (p, (triangle, location)) = moving_mesh.project_local_point_and_get_location(pv(x), false);
            let d = (Vector3::new(p.point.x, p.point.y, p.point.z) - x).norm();
            // A wall's vertices lie on the tissue side of its lumen ("inside" it, as the
            // lumen is oriented into its cavity); another organ's lie outside.
            let signed = if p.is_inside == inside { d } else { -d };
            if signed < clearance {
                // The triangle it is nearest to, or for an edge or a vertex all the
                // vertices of `moving` about as near: pushing one end of an edge alone
                // would barely move the edge.
                let near: Vec<u32> = match location {
                    TrianglePointLocation::OnFace(..) => moving.triangles[triangle as usize].to_vec(),
                    _ => {
                        let reach = d + 2.0 * clearance;
                        (0..moving.vertices.len() as u32)
                            .filter(|&v| (moving.vertices[v as usize] - x).norm() <= reach)
                            .collect()
                    }
                };
                for v in near {
                    push[v as usize] = push[v as usize].max(clearance - signed);
                }
            }
        }
        // Vertices clear, edges may still cross: push the triangles of `moving` that do.
        for (_, b) in crossings(fixed, moving) {
            for v in moving.triangles[b] {
                push[v as usize] = push[v as usize].max(clearance);
            }
        }
        let mut any = false;
        for (v, &p) in push.iter().enumerate() {
            if p > 0.0 {
                moving.vertices[v] += n[v] * (retreat * (p + 0.05 * clearance).min(clearance));
                moves += 1;
                any = true;
            }
        }
        if !any {
            return Ok(moves);
        }
    }
    match crossings(fixed, moving).first() {
        Some((a, b)) => Err(format!(
            "triangle {a} {:?} still crosses triangle {b} {:?} after 50 rounds",
            fixed.triangles[*a].map(|v| fixed.vertices[v as usize]),
            moving.triangles[*b].map(|v| moving.vertices[v as usize])
        )),
        None => Err(format!("could not keep a clearance of {clearance} mm in 50 rounds")),
    }
}

/// The points of `points` outside the solid the closed, outward-oriented `surface`
/// encloses, or `None` if the surface cannot be indexed.
pub fn outside(surface: &TriSurface, points: &[Vector3<f64>]) -> Option<Vec<usize>> {
    let mesh = oriented(surface)?;
    Some((0..points.len()).filter(|&i| !mesh.project_local_point(pv(&points[i]), false).is_inside).collect())
}

/// The pairs of triangles, one from each surface, that intersect.
pub fn crossings(a: &TriSurface, b: &TriSurface) -> Vec<(usize, usize)> {
    pairs_touching(a, b, false)
}

/// The pairs of triangles of one surface that intersect without sharing a vertex: where
/// the surface passes through itself.
pub fn self_crossings(s: &TriSurface) -> Vec<(usize, usize)> {
    pairs_touching(s, s, true)
}

fn pairs_touching(a: &TriSurface, b: &TriSurface, same: bool) -> Vec<(usize, usize)> {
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
            if same && (j <= i || a.triangles[i].iter().any(|v| b.triangles[j].contains(v))) {
                continue;
            }
            let (ta, tb) = (tri(a, &a.triangles[i]), tri(b, &b.triangles[j]));
            // GJK distance (parry has no triangle-triangle intersection test, and reports
            // that as an error rather than an answer).
            let gap = parry3d_f64::query::distance(&Pose::identity(), &ta, &Pose::identity(), &tb)
                .map_or(0.0, |d| d.distance);
            if gap <= 1e-9 {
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
    fn a_surface_through_itself_is_found_and_a_closed_sphere_is_not() {
        let (v, t) = sphere(Vector3::zeros(), 10.0, 8);
        let one = TriSurface { vertices: v.clone(), triangles: t.clone() };
        assert!(self_crossings(&one).is_empty());
        // Two overlapping spheres as one surface: their triangles cross where they meet.
        let mut two = one.clone();
        let n = v.len() as u32;
        two.vertices.extend(v.iter().map(|x| x + Vector3::new(8.0, 0.0, 0.0)));
        two.triangles.extend(t.iter().map(|f| f.map(|i| i + n)));
        let found = self_crossings(&two);
        assert!(!found.is_empty());
        assert!(found.iter().all(|&(a, b)| (a < t.len()) != (b < t.len())), "{found:?}");
    }

    #[test]
    fn points_outside_a_closed_surface_are_named() {
        let (v, t) = sphere(Vector3::zeros(), 10.0, 8);
        let ball = TriSurface { vertices: v, triangles: t };
        let points = [Vector3::new(0.0, 0.0, 0.0), Vector3::new(0.0, 11.0, 0.0), Vector3::new(9.0, 0.0, 0.0)];
        assert_eq!(outside(&ball, &points), Some(vec![1]));
        // Turned inside out, the ball encloses everything else.
        let inverted = TriSurface { triangles: ball.triangles.iter().map(|t| [t[0], t[2], t[1]]).collect(), ..ball };
        assert_eq!(outside(&inverted, &points), Some(vec![0, 2]));
    }

    #[test]
    fn a_lumen_poking_through_its_wall_is_pulled_back_inside() {
        let (v, t) = sphere(Vector3::zeros(), 10.0, 8);
        let outer = TriSurface { vertices: v, triangles: t };
        // A lumen of radius 9 shifted by 1.5 mm: it pokes 0.5 mm through one side.
        let (v, t) = sphere(Vector3::new(1.5, 0.0, 0.0), 9.0, 8);
        let mut lumen = TriSurface { vertices: v, triangles: t.iter().map(|t| [t[0], t[2], t[1]]).collect() };
        assert!(!crossings(&outer, &lumen).is_empty());
        let moves = separate(&outer, &mut lumen, Side::Inside, 0.3).unwrap();
        assert!(moves > 0);
        assert!(crossings(&outer, &lumen).is_empty());
        lumen.check().unwrap();
        // Only the side that was too close moved: the far side keeps its 2.5 mm.
        let far = lumen.vertices.iter().map(|x| x.x).fold(f64::INFINITY, f64::min);
        assert!((far - (1.5 - 9.0)).abs() < 0.2, "{far}");
    }

    #[test]
    fn an_organ_overlapping_another_yields_where_they_meet() {
        let (v, t) = sphere(Vector3::zeros(), 10.0, 8);
        let fixed = TriSurface { vertices: v, triangles: t };
        // A second ball overlapping the first by 1 mm.
        let (v, t) = sphere(Vector3::new(17.0, 0.0, 0.0), 8.0, 8);
        let mut other = TriSurface { vertices: v, triangles: t };
        assert!(!crossings(&fixed, &other).is_empty());
        separate(&fixed, &mut other, Side::Outside, 0.3).unwrap();
        assert!(crossings(&fixed, &other).is_empty());
        other.check_outward().unwrap();
        let near = other.vertices.iter().map(|x| x.x).fold(f64::INFINITY, f64::min);
        assert!(near > 10.0, "{near}");
        let far = other.vertices.iter().map(|x| x.x).fold(f64::NEG_INFINITY, f64::max);
        assert!((far - 25.0).abs() < 0.1, "{far}");
    }
}
