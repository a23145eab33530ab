//! The quality report of a tetrahedral mesh: what a physicist checks before trusting a
//! simulation on it. Small dihedral angles make elements stiff and ill-conditioned; an open
//! or non-manifold boundary breaks contact and the lumen's volume.

use crate::surface::TriSurface;
use brachyfit_fem::mesh::TetMesh;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Quality {
    pub nodes: usize,
    pub tets: usize,
    /// Over all tetrahedra (degrees).
    pub min_dihedral: f64,
    pub max_dihedral: f64,
    pub below_10_degrees: usize,
    /// Solid volume (mm^3).
    pub volume: f64,
    /// Boundary components: the outer wall first, then lumens (negative enclosed volume).
    pub boundary_volumes: Vec<f64>,
    /// `None` when the mesh is valid (indices, orientation, no degenerate tetrahedra, every
    /// face in at most two) and its boundary closed and manifold; else the first problem.
    pub problem: Option<String>,
}

/// The six dihedral angles of a tetrahedron (degrees).
pub fn dihedral_angles(x: [&Vector3<f64>; 4]) -> [f64; 6] {
    const EDGES: [(usize, usize, usize, usize); 6] =
        [(0, 1, 2, 3), (0, 2, 1, 3), (0, 3, 1, 2), (1, 2, 0, 3), (1, 3, 0, 2), (2, 3, 0, 1)];
    EDGES.map(|(i, j, k, l)| {
        let e = (x[j] - x[i]).normalize();
        let u = (x[k] - x[i]) - e * e.dot(&(x[k] - x[i]));
        let v = (x[l] - x[i]) - e * e.dot(&(x[l] - x[i]));
        (u.dot(&v) / (u.norm() * v.norm())).clamp(-1.0, 1.0).acos().to_degrees()
    })
}

pub fn report(mesh: &TetMesh) -> Quality {
    let (mut lo, mut hi, mut below) = (f64::INFINITY, 0.0f64, 0);
    let mut volume = 0.0;
    for t in 0..mesh.tets.len() {
        let x = mesh.corners(t);
        let a = dihedral_angles(x);
        let m = a.iter().copied().fold(f64::INFINITY, f64::min);
        lo = lo.min(m);
        hi = a.iter().copied().fold(hi, f64::max);
        below += (m < 10.0) as usize;
        volume += brachyfit_fem::mesh::tet_volume(x);
    }
    let mut problem = mesh.validate().err().map(|e| e.to_string());
    let mut boundary_volumes = Vec::new();
    if problem.is_none() {
        for s in mesh.surfaces() {
            let surface = TriSurface { vertices: mesh.nodes.clone(), triangles: s.triangles.clone() };
            if let Err(e) = surface.check() {
                problem.get_or_insert(format!("boundary: {e}"));
            }
            boundary_volumes.push(s.signed_volume);
        }
    }
    Quality {
        nodes: mesh.nodes.len(),
        tets: mesh.tets.len(),
        min_dihedral: lo,
        max_dihedral: hi,
        below_10_degrees: below,
        volume,
        boundary_volumes,
        problem,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_regular_tetrahedron_has_equal_angles() {
        let x = [
            Vector3::new(1.0, 1.0, 1.0),
            Vector3::new(1.0, -1.0, -1.0),
            Vector3::new(-1.0, 1.0, -1.0),
            Vector3::new(-1.0, -1.0, 1.0),
        ];
        for a in dihedral_angles([&x[0], &x[1], &x[2], &x[3]]) {
            assert!((a - (1.0f64 / 3.0).acos().to_degrees()).abs() < 1e-9);
        }
        let mesh = TetMesh { nodes: x.to_vec(), tets: vec![[0, 1, 2, 3]] };
        let mut mesh = mesh;
        mesh.orient();
        let q = report(&mesh);
        assert!(q.problem.is_none(), "{:?}", q.problem);
        assert!((q.volume - 8.0 / 3.0).abs() < 1e-12);
    }
}
