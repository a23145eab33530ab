//! Linear tetrahedral meshes: validation, reference geometry and the boundary surface.
//!
//! A hollow organ is one tetrahedral mesh whose boundary has several closed components: the
//! outer wall and one or more lumens. The lumen is what a volume target fills, so the mesh
//! knows which boundary component encloses which side.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TetMesh {
    pub nodes: Vec<Vector3<f64>>,
    pub tets: Vec<[u32; 4]>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MeshError {
    #[error("mesh has no tetrahedra")]
    Empty,
    #[error("node {0} has a non-finite coordinate")]
    NonFinite(usize),
    #[error("tetrahedron {tet} refers to node {node}, but the mesh has {count} nodes")]
    NodeIndex { tet: usize, node: u32, count: usize },
    #[error("tetrahedron {tet} repeats a node")]
    RepeatedNode { tet: usize },
    #[error("tetrahedron {tet} is degenerate (volume {volume:e} mm^3)")]
    Degenerate { tet: usize, volume: f64 },
    #[error("tetrahedron {tet} is inverted (volume {volume:e} mm^3); all must share one orientation")]
    Inverted { tet: usize, volume: f64 },
    #[error("node {0} belongs to no tetrahedron")]
    Orphan(usize),
    #[error("a face is shared by {0} tetrahedra: the mesh is not a manifold")]
    NonManifold(usize),
}

/// A closed triangle surface that bounds the mesh, oriented with normals out of the solid.
#[derive(Clone, Debug)]
pub struct Surface {
    pub triangles: Vec<[u32; 3]>,
    /// `sum x0 . (x1 x x2) / 6` over the triangles: positive for the outer wall, negative
    /// for a lumen (whose normals, out of the solid, point into the cavity).
    pub signed_volume: f64,
}

impl Surface {
    pub fn is_lumen(&self) -> bool {
        self.signed_volume < 0.0
    }
}

/// Shape-function gradients and volumes of the reference configuration.
#[derive(Clone, Debug)]
pub struct Reference {
    /// Per tetrahedron, the inverse of `[x1 - x0, x2 - x0, x3 - x0]`.
    pub dm_inv: Vec<Matrix3<f64>>,
    pub volume: Vec<f64>,
    /// A quarter of each adjacent tetrahedron's volume.
    pub nodal_volume: Vec<f64>,
}

pub fn tet_volume(x: [&Vector3<f64>; 4]) -> f64 {
    (x[1] - x[0]).dot(&(x[2] - x[0]).cross(&(x[3] - x[0]))) / 6.0
}

/// The four faces of a positively oriented tetrahedron, each with its normal pointing out.
pub const FACES: [[usize; 3]; 4] = [[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]];

impl TetMesh {
    /// Checks indices, finiteness, orientation, degeneracy and that every face is shared by at
    /// most two tetrahedra. Degeneracy is relative to the mean tetrahedron volume.
    pub fn validate(&self) -> Result<(), MeshError> {
        if self.tets.is_empty() {
            return Err(MeshError::Empty);
        }
        if let Some(i) = self.nodes.iter().position(|x| !x.iter().all(|c| c.is_finite())) {
            return Err(MeshError::NonFinite(i));
        }
        let mut used = vec![false; self.nodes.len()];
        let mut volumes = Vec::with_capacity(self.tets.len());
        for (t, tet) in self.tets.iter().enumerate() {
            for &n in tet {
                if n as usize >= self.nodes.len() {
                    return Err(MeshError::NodeIndex { tet: t, node: n, count: self.nodes.len() });
                }
                used[n as usize] = true;
            }
            if (0..4).any(|i| (i + 1..4).any(|j| tet[i] == tet[j])) {
                return Err(MeshError::RepeatedNode { tet: t });
            }
            volumes.push(tet_volume(self.corners(t)));
        }
        let mean = volumes.iter().map(|v| v.abs()).sum::<f64>() / volumes.len() as f64;
        for (t, &volume) in volumes.iter().enumerate() {
            if volume.abs() <= 1e-9 * mean || mean == 0.0 {
                return Err(MeshError::Degenerate { tet: t, volume });
            }
            if volume < 0.0 {
                return Err(MeshError::Inverted { tet: t, volume });
            }
        }
        if let Some(i) = used.iter().position(|u| !u) {
            return Err(MeshError::Orphan(i));
        }
        let mut count: HashMap<[u32; 3], usize> = HashMap::new();
        for tet in &self.tets {
            for face in FACES {
                let mut key = face.map(|i| tet[i]);
                key.sort_unstable();
                *count.entry(key).or_default() += 1;
            }
        }
        if let Some(&n) = count.values().find(|&&n| n > 2) {
            return Err(MeshError::NonManifold(n));
        }
        Ok(())
    }

    /// Reverses negatively oriented tetrahedra, for meshes from tools that do not agree on
    /// orientation.
    pub fn orient(&mut self) {
        for t in 0..self.tets.len() {
            if tet_volume(self.corners(t)) < 0.0 {
                self.tets[t].swap(2, 3);
            }
        }
    }

    pub fn corners(&self, t: usize) -> [&Vector3<f64>; 4] {
        self.tets[t].map(|n| &self.nodes[n as usize])
    }

    pub fn reference(&self) -> Reference {
        let mut nodal_volume = vec![0.0; self.nodes.len()];
        let mut dm_inv = Vec::with_capacity(self.tets.len());
        let mut volume = Vec::with_capacity(self.tets.len());
        for (t, tet) in self.tets.iter().enumerate() {
            let x = self.corners(t);
            let dm = Matrix3::from_columns(&[x[1] - x[0], x[2] - x[0], x[3] - x[0]]);
            // validate() has ruled out degenerate tetrahedra.
            dm_inv.push(dm.try_inverse().unwrap_or_else(Matrix3::zeros));
            let v = tet_volume(x);
            volume.push(v);
            for &n in tet {
                nodal_volume[n as usize] += v / 4.0;
            }
        }
        Reference { dm_inv, volume, nodal_volume }
    }

    /// The boundary split into closed components, each oriented out of the solid.
    pub fn surfaces(&self) -> Vec<Surface> {
        let mut faces: HashMap<[u32; 3], (usize, [u32; 3])> = HashMap::new();
        for tet in &self.tets {
            for face in FACES {
                let oriented = face.map(|i| tet[i]);
                let mut key = oriented;
                key.sort_unstable();
                faces.entry(key).or_insert((0, oriented)).0 += 1;
            }
        }
        let mut boundary: Vec<[u32; 3]> = faces.into_values().filter(|(n, _)| *n == 1).map(|(_, f)| f).collect();
        // HashMap order is random; the surface order must not be.
        boundary.sort_unstable();
        let components = connected_components(&boundary, self.nodes.len());
        components
            .into_iter()
            .map(|triangles| {
                let signed_volume = enclosed_volume(&self.nodes, &triangles);
                Surface { triangles, signed_volume }
            })
            .collect()
    }

    /// Whether `p` lies in one of the tetrahedra (on a face counts as in): in the tissue,
    /// not in a lumen or outside.
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        (0..self.tets.len()).any(|t| {
            let x = self.corners(t);
            let outside_box = (0..3).any(|a| {
                let (lo, hi) =
                    x.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), c| (l.min(c[a]), h.max(c[a])));
                p[a] < lo || p[a] > hi
            });
            if outside_box {
                return false;
            }
            // In when `p` put in place of each corner leaves the volume's sign unchanged.
            let v = tet_volume(x);
            (0..4).all(|k| {
                let mut y = x;
                y[k] = p;
                tet_volume(y) * v >= 0.0
            })
        })
    }

    /// The volume its lumens enclose (mm^3): what a bladder holds at rest.
    pub fn lumen_volume(&self) -> f64 {
        self.surfaces().iter().filter(|s| s.is_lumen()).map(|s| -s.signed_volume).sum()
    }
}

/// `sum x0 . (x1 x x2) / 6`: the volume enclosed by a closed, consistently oriented surface.
pub fn enclosed_volume(nodes: &[Vector3<f64>], triangles: &[[u32; 3]]) -> f64 {
    triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| &nodes[i as usize]);
            a.dot(&b.cross(c)) / 6.0
        })
        .sum()
}

/// Groups triangles that share vertices, in order of their first triangle.
fn connected_components(triangles: &[[u32; 3]], node_count: usize) -> Vec<Vec<[u32; 3]>> {
    let mut parent: Vec<u32> = (0..node_count as u32).collect();
    fn find(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            parent[i as usize] = parent[parent[i as usize] as usize];
            i = parent[i as usize];
        }
        i
    }
    for t in triangles {
        for k in 1..3 {
            let (a, b) = (find(&mut parent, t[0]), find(&mut parent, t[k]));
            if a != b {
                parent[a.max(b) as usize] = a.min(b);
            }
        }
    }
    let mut index: HashMap<u32, usize> = HashMap::new();
    let mut out: Vec<Vec<[u32; 3]>> = Vec::new();
    for t in triangles {
        let root = find(&mut parent, t[0]);
        let k = *index.entry(root).or_insert_with(|| {
            out.push(Vec::new());
            out.len() - 1
        });
        out[k].push(*t);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generate;

    #[test]
    fn a_point_is_in_a_shell_s_tissue_only_between_its_walls() {
        let mesh = generate::spherical_shell(10.0, 20.0, 6, 3);
        for (r, inside) in [(0.0, false), (9.0, false), (15.0, true), (19.0, true), (21.0, false)] {
            let p = Vector3::new(0.6, 0.0, 0.8) * r;
            assert_eq!(mesh.contains(&p), inside, "radius {r}");
        }
    }

    #[test]
    fn a_shell_has_an_outer_wall_and_a_lumen() {
        let mesh = generate::spherical_shell(10.0, 20.0, 6, 3);
        mesh.validate().unwrap();
        let surfaces = mesh.surfaces();
        assert_eq!(surfaces.len(), 2);
        let outer = surfaces.iter().find(|s| !s.is_lumen()).unwrap();
        let lumen = surfaces.iter().find(|s| s.is_lumen()).unwrap();
        let ball = |r: f64| 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        assert!((outer.signed_volume / ball(20.0) - 1.0).abs() < 0.05);
        assert!((-lumen.signed_volume / ball(10.0) - 1.0).abs() < 0.05);
        let reference = mesh.reference();
        let solid: f64 = reference.volume.iter().sum();
        assert!((solid - outer.signed_volume - lumen.signed_volume).abs() < 1e-9 * solid);
        assert!((reference.nodal_volume.iter().sum::<f64>() - solid).abs() < 1e-9 * solid);
    }

    #[test]
    fn bad_meshes_are_rejected_by_name() {
        let mut mesh = generate::block([1.0, 1.0, 1.0], [1, 1, 1]);
        mesh.tets[0].swap(0, 1);
        assert!(matches!(mesh.validate(), Err(MeshError::Inverted { tet: 0, .. })));
        mesh.orient();
        mesh.validate().unwrap();
        mesh.tets[1][2] = 99;
        assert!(mesh.validate().unwrap_err().to_string().contains("node 99"));
        let mut flat = generate::block([1.0, 1.0, 1.0], [1, 1, 1]);
        for x in &mut flat.nodes {
            x.z = 0.0;
        }
        assert!(matches!(flat.validate(), Err(MeshError::Degenerate { .. })));
        let mut nan = generate::block([1.0, 1.0, 1.0], [1, 1, 1]);
        nan.nodes[3].x = f64::NAN;
        assert_eq!(nan.validate(), Err(MeshError::NonFinite(3)));
    }
}
