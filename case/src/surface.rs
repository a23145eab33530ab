//! Closed triangle surfaces: what a label becomes before it is meshed, and what every
//! metric reads. Meshing needs a surface that is watertight, manifold and consistently
//! oriented; `check` says which of these fails and where, so a bad input is named before a
//! mesher trips on it.

use nalgebra::Vector3;
use std::collections::HashMap;

#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriSurface {
    pub vertices: Vec<Vector3<f64>>,
    pub triangles: Vec<[u32; 3]>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SurfaceError {
    #[error("the surface has no triangles")]
    Empty,
    #[error("triangle {0} refers to a vertex that does not exist")]
    VertexIndex(usize),
    #[error("triangle {0} repeats a vertex")]
    Degenerate(usize),
    #[error("vertex {0} is not finite")]
    NonFinite(usize),
    #[error("not watertight: edge ({0}, {1}) borders only one triangle")]
    Open(u32, u32),
    #[error("not manifold: edge ({0}, {1}) borders {2} triangles")]
    NonManifoldEdge(u32, u32, usize),
    #[error("not manifold: the triangles around vertex {0} form {1} fans, not one")]
    NonManifoldVertex(u32, usize),
    #[error("inconsistently oriented: edge ({0}, {1}) runs the same way in both its triangles")]
    Orientation(u32, u32),
    #[error("encloses a negative volume ({0:.1} mm^3): its normals point inward")]
    Inward(f64),
}

impl TriSurface {
    /// Adds `part`'s vertices and triangles: several components as one surface.
    pub fn append(&mut self, part: TriSurface) {
        let offset = self.vertices.len() as u32;
        self.vertices.extend(part.vertices);
        self.triangles.extend(part.triangles.into_iter().map(|t| t.map(|i| i + offset)));
    }

    /// `check`, and the normals point outward (a positive enclosed volume).
    pub fn check_outward(&self) -> Result<(), SurfaceError> {
        self.check()?;
        let volume = self.volume();
        if volume < 0.0 {
            return Err(SurfaceError::Inward(volume));
        }
        Ok(())
    }

    /// Checks the surface is closed, manifold (at edges and vertices) and consistently
    /// oriented.
    pub fn check(&self) -> Result<(), SurfaceError> {
        if self.triangles.is_empty() {
            return Err(SurfaceError::Empty);
        }
        if let Some(n) = self.vertices.iter().position(|v| !v.iter().all(|c| c.is_finite())) {
            return Err(SurfaceError::NonFinite(n));
        }
        let mut edges: HashMap<(u32, u32), (usize, usize)> = HashMap::new();
        for (t, tri) in self.triangles.iter().enumerate() {
            if tri.iter().any(|&v| v as usize >= self.vertices.len()) {
                return Err(SurfaceError::VertexIndex(t));
            }
            if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] {
                return Err(SurfaceError::Degenerate(t));
            }
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                let e = edges.entry((a.min(b), a.max(b))).or_insert((0, 0));
                if a < b { e.0 += 1 } else { e.1 += 1 }
            }
        }
        let mut sorted: Vec<_> = edges.into_iter().collect();
        sorted.sort_unstable();
        for ((a, b), (forward, backward)) in sorted {
            match (forward, backward) {
                (1, 1) => {}
                (1, 0) | (0, 1) => return Err(SurfaceError::Open(a, b)),
                (2, 0) | (0, 2) => return Err(SurfaceError::Orientation(a, b)),
                _ => return Err(SurfaceError::NonManifoldEdge(a, b, forward + backward)),
            }
        }
        // Edge-manifold and closed: a vertex is manifold when its triangles form one fan.
        let mut around: Vec<Vec<(u32, u32)>> = vec![Vec::new(); self.vertices.len()];
        for tri in &self.triangles {
            for k in 0..3 {
                around[tri[k] as usize].push((tri[(k + 1) % 3], tri[(k + 2) % 3]));
            }
        }
        for (v, fan) in around.iter().enumerate() {
            if fan.is_empty() {
                continue;
            }
            let next: HashMap<u32, u32> = fan.iter().copied().collect();
            let (mut at, mut steps) = (fan[0].0, 0);
            loop {
                at = next[&at];
                steps += 1;
                if at == fan[0].0 {
                    break;
                }
            }
            if steps != fan.len() {
                return Err(SurfaceError::NonManifoldVertex(v as u32, fans(fan)));
            }
        }
        Ok(())
    }

    /// The enclosed volume (mm^3), positive for outward normals.
    pub fn volume(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices[i as usize]);
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }

    pub fn area(&self) -> f64 {
        self.triangles.iter().map(|t| self.triangle_area(t)).sum()
    }

    pub fn triangle_area(&self, t: &[u32; 3]) -> f64 {
        let [a, b, c] = t.map(|i| self.vertices[i as usize]);
        0.5 * (b - a).cross(&(c - a)).norm()
    }

    /// The vertices each vertex shares an edge with, sorted.
    pub fn neighbours(&self) -> Vec<Vec<u32>> {
        let mut n: Vec<Vec<u32>> = vec![Vec::new(); self.vertices.len()];
        for t in &self.triangles {
            for k in 0..3 {
                n[t[k] as usize].push(t[(k + 1) % 3]);
                n[t[k] as usize].push(t[(k + 2) % 3]);
            }
        }
        for l in &mut n {
            l.sort_unstable();
            l.dedup();
        }
        n
    }

    /// Taubin's lambda-mu smoothing: removes the voxel staircase without the shrinking of
    /// plain Laplacian smoothing.
    pub fn smooth(&mut self, iterations: usize) {
        let neighbours = self.neighbours();
        for _ in 0..iterations {
            for factor in [0.5, -0.53] {
                let moved: Vec<Vector3<f64>> = (0..self.vertices.len())
                    .map(|v| {
                        let n = &neighbours[v];
                        if n.is_empty() {
                            return self.vertices[v];
                        }
                        let mean = n.iter().map(|&u| self.vertices[u as usize]).sum::<Vector3<f64>>() / n.len() as f64;
                        self.vertices[v] + factor * (mean - self.vertices[v])
                    })
                    .collect();
                self.vertices = moved;
            }
        }
    }

    /// The connected components (by shared vertices), largest enclosed volume first.
    pub fn components(&self) -> Vec<TriSurface> {
        let mut parent: Vec<u32> = (0..self.vertices.len() as u32).collect();
        fn find(p: &mut [u32], mut x: u32) -> u32 {
            while p[x as usize] != x {
                p[x as usize] = p[p[x as usize] as usize];
                x = p[x as usize];
            }
            x
        }
        for t in &self.triangles {
            for k in 1..3 {
                let (a, b) = (find(&mut parent, t[0]), find(&mut parent, t[k]));
                parent[a.max(b) as usize] = a.min(b);
            }
        }
        let mut groups: Vec<(u32, Vec<[u32; 3]>)> = Vec::new();
        let mut slot: HashMap<u32, usize> = HashMap::new();
        for t in &self.triangles {
            let root = find(&mut parent, t[0]);
            let s = *slot.entry(root).or_insert_with(|| {
                groups.push((root, Vec::new()));
                groups.len() - 1
            });
            groups[s].1.push(*t);
        }
        let mut parts: Vec<TriSurface> = groups.into_iter().map(|(_, t)| self.subset(&t)).collect();
        parts.sort_by(|a, b| b.volume().abs().total_cmp(&a.volume().abs()));
        parts
    }

    /// The surface of `triangles` with only the vertices they use, renumbered in order.
    fn subset(&self, triangles: &[[u32; 3]]) -> TriSurface {
        let mut map = vec![u32::MAX; self.vertices.len()];
        let mut out = TriSurface::default();
        for t in triangles {
            let t = t.map(|v| {
                if map[v as usize] == u32::MAX {
                    map[v as usize] = out.vertices.len() as u32;
                    out.vertices.push(self.vertices[v as usize]);
                }
                map[v as usize]
            });
            out.triangles.push(t);
        }
        out
    }
}

/// A tetrahedral mesh's outer wall at `positions`: the boundary component enclosing the
/// most (lumens enclose negative volumes), with the mesh's node numbering kept.
pub fn outer_wall(mesh: &brachyfit_fem::mesh::TetMesh, positions: &[Vector3<f64>]) -> TriSurface {
    let triangles = mesh
        .surfaces()
        .into_iter()
        .max_by(|a, b| a.signed_volume.total_cmp(&b.signed_volume))
        .map(|s| s.triangles)
        .unwrap_or_default();
    TriSurface { vertices: positions.to_vec(), triangles }
}

/// The number of separate fans in a vertex's link `(next, previous)` pairs.
fn fans(fan: &[(u32, u32)]) -> usize {
    let next: HashMap<u32, u32> = fan.iter().copied().collect();
    let mut seen = std::collections::HashSet::new();
    let mut count = 0;
    for &(start, _) in fan {
        if seen.contains(&start) {
            continue;
        }
        count += 1;
        let mut at = start;
        while seen.insert(at) {
            at = next[&at];
        }
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;

    pub fn cube() -> TriSurface {
        let vertices = (0..8).map(|i| Vector3::new((i & 1) as f64, ((i >> 1) & 1) as f64, (i >> 2) as f64)).collect();
        let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let triangles = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
        TriSurface { vertices, triangles }
    }

    #[test]
    fn a_cube_is_closed_manifold_and_outward() {
        let c = cube();
        c.check_outward().unwrap();
        assert!((c.volume() - 1.0).abs() < 1e-12);
        assert!((c.area() - 6.0).abs() < 1e-12);
    }

    #[test]
    fn each_defect_is_named() {
        let mut c = cube();
        c.triangles.pop();
        assert!(matches!(c.check(), Err(SurfaceError::Open(..))));
        let mut c = cube();
        c.triangles[0].swap(1, 2);
        assert!(matches!(c.check(), Err(SurfaceError::Orientation(..))));
        let mut c = cube();
        for t in &mut c.triangles {
            t.swap(1, 2);
        }
        c.check().unwrap();
        assert!(matches!(c.check_outward(), Err(SurfaceError::Inward(_))));
        // Two cubes sharing one corner: manifold at edges, not at that vertex.
        let mut two = cube();
        let other = cube();
        let offset = two.vertices.len() as u32;
        two.vertices.extend(other.vertices.iter().map(|v| v + Vector3::repeat(1.0)));
        two.triangles.extend(other.triangles.iter().map(|t| t.map(|v| if v == 0 { 7 } else { v + offset })));
        assert!(matches!(two.check(), Err(SurfaceError::NonManifoldVertex(7, 2))));
    }

    #[test]
    fn components_are_split_largest_first() {
        let mut two = cube();
        let small = cube();
        let offset = two.vertices.len() as u32;
        two.vertices.extend(small.vertices.iter().map(|v| v * 0.5 + Vector3::repeat(3.0)));
        two.triangles.extend(small.triangles.iter().take(12).map(|t| t.map(|v| v + offset)));
        let parts = two.components();
        assert_eq!(parts.len(), 2);
        assert!((parts[0].volume() - 1.0).abs() < 1e-12 && (parts[1].volume() - 0.125).abs() < 1e-12);
    }
}
