//! The voxels a closed surface encloses, by scanline parity.
//!
//! Dice is computed thousands of times per run, on a planning grid of 7.5 million voxels, so
//! a surface is never rasterised voxel by voxel: each triangle adds one crossing to every
//! scanline (along the grid's first axis) whose centre line it meets, and the crossings of a
//! scanline, sorted, bound runs of enclosed voxel centres. A centre line that passes exactly
//! through an edge or a vertex is assigned to exactly one of the triangles sharing it, by a
//! symbolic perturbation of the line evaluated the same way from both sides; so a closed
//! surface always gives an even count, and parity is exact.

use crate::grid::Grid;
use nalgebra::Vector3;

/// Enclosed voxels `[i0, i1)` of scanline `(j, k)`, sorted by `(k, j, i0)`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Runs {
    pub dims: [usize; 3],
    pub runs: Vec<Run>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Run {
    pub j: u32,
    pub k: u32,
    pub i0: u32,
    pub i1: u32,
}

impl Runs {
    /// The number of enclosed voxels.
    pub fn count(&self) -> usize {
        self.runs.iter().map(|r| (r.i1 - r.i0) as usize).sum()
    }

    /// The enclosed voxels labelled `label` on `grid` (the grid the runs were made on), for
    /// export as a NIfTI mask.
    pub fn labels(&self, grid: &crate::grid::Grid, label: u16) -> crate::grid::LabelMap {
        let mut m = crate::grid::LabelMap::new(grid.clone());
        for (l, inside) in m.labels.iter_mut().zip(self.mask()) {
            if inside {
                *l = label;
            }
        }
        m
    }

    /// The enclosed voxels as a flat mask (`i` fastest).
    pub fn mask(&self) -> Vec<bool> {
        let [nx, ny, nz] = self.dims;
        let mut mask = vec![false; nx * ny * nz];
        for r in &self.runs {
            let row = nx * (r.j as usize + ny * r.k as usize);
            mask[row + r.i0 as usize..row + r.i1 as usize].fill(true);
        }
        mask
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum VoxelizeError {
    #[error("triangle {0} refers to a vertex that does not exist")]
    VertexIndex(usize),
    #[error("vertex {0} is not finite")]
    NonFinite(usize),
    #[error("the surface is not closed: scanline (j {j}, k {k}) crosses it {crossings} times, an odd number")]
    Open { j: usize, k: usize, crossings: usize },
}

/// The voxels of `grid` whose centres `triangles` (a closed surface, world coordinates)
/// enclose. Only the scanlines within the surface's bounding box are visited.
pub fn voxelize(grid: &Grid, vertices: &[Vector3<f64>], triangles: &[[u32; 3]]) -> Result<Runs, VoxelizeError> {
    let to_index = grid.world_to_index();
    let mut p = Vec::with_capacity(vertices.len());
    for (n, v) in vertices.iter().enumerate() {
        if !v.iter().all(|c| c.is_finite()) {
            return Err(VoxelizeError::NonFinite(n));
        }
        p.push((to_index * v.push(1.0)).xyz());
    }
    let [nx, ny, nz] = grid.dims;
    let mut crossings: Vec<(u32, f64)> = Vec::new();
    for (t, tri) in triangles.iter().enumerate() {
        if tri.iter().any(|&v| v as usize >= p.len()) {
            return Err(VoxelizeError::VertexIndex(t));
        }
        let [a, b, c] = tri.map(|v| v as usize);
        let (pa, pb, pc) = (p[a], p[b], p[c]);
        let lo_j = pa.y.min(pb.y).min(pc.y).ceil().max(0.0);
        let hi_j = pa.y.max(pb.y).max(pc.y).floor().min(ny as f64 - 1.0);
        let lo_k = pa.z.min(pb.z).min(pc.z).ceil().max(0.0);
        let hi_k = pa.z.max(pb.z).max(pc.z).floor().min(nz as f64 - 1.0);
        if lo_j > hi_j || lo_k > hi_k {
            continue;
        }
        for k in lo_k as usize..=hi_k as usize {
            for j in lo_j as usize..=hi_j as usize {
                let q = (j as f64, k as f64);
                let (wa, sa) = edge(&p, b, c, q);
                let (wb, sb) = edge(&p, c, a, q);
                let (wc, sc) = edge(&p, a, b, q);
                // Inside when the three perturbed signs agree, for either orientation. (A
                // triangle edge-on to the scanlines has none inside; its neighbours hold
                // every crossing near it.)
                if sa == 0.0 || sa != sb || sb != sc {
                    continue;
                }
                let sum = wa + wb + wc;
                let x = if sum != 0.0 { (wa * pa.x + wb * pb.x + wc * pc.x) / sum } else { (pa.x + pb.x + pc.x) / 3.0 };
                crossings.push(((j + ny * k) as u32, x));
            }
        }
    }
    crossings.sort_unstable_by(|x, y| x.0.cmp(&y.0).then(x.1.total_cmp(&y.1)));
    let mut runs = Vec::new();
    for line in crossings.chunk_by(|x, y| x.0 == y.0) {
        let (j, k) = (line[0].0 as usize % ny, line[0].0 as usize / ny);
        if line.len() % 2 == 1 {
            return Err(VoxelizeError::Open { j, k, crossings: line.len() });
        }
        for pair in line.chunks_exact(2) {
            // Centre i is inside when an odd number of crossings lie below it:
            // x0 < i <= x1.
            let i0 = (pair[0].1.floor() + 1.0).clamp(0.0, nx as f64) as u32;
            let i1 = (pair[1].1.floor() + 1.0).clamp(0.0, nx as f64) as u32;
            if i1 > i0 {
                runs.push(Run { j: j as u32, k: k as u32, i0, i1 });
            }
        }
    }
    Ok(Runs { dims: grid.dims, runs })
}

/// The edge function of `(u, v)` at line `q` and its sign under the perturbation
/// `q + (e, e^2)`. Computed from the lower-numbered vertex, and negated for the other
/// direction, so both triangles sharing an edge see the same number. The sign is 0 only
/// for an edge that projects to a point.
fn edge(p: &[Vector3<f64>], u: usize, v: usize, q: (f64, f64)) -> (f64, f64) {
    let (lo, hi, flip) = if u < v { (p[u], p[v], 1.0) } else { (p[v], p[u], -1.0) };
    let w = (hi.y - lo.y) * (q.1 - lo.z) - (hi.z - lo.z) * (q.0 - lo.y);
    let sign = if w != 0.0 {
        w.signum()
    } else if hi.z != lo.z {
        -(hi.z - lo.z).signum()
    } else if hi.y != lo.y {
        (hi.y - lo.y).signum()
    } else {
        0.0
    };
    (flip * w, flip * sign)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::{Matrix3, Matrix4, Rotation3};

    /// A torus around z: `around` segments of the ring, `tube` of its cross-section.
    pub fn torus(
        centre: Vector3<f64>,
        ring: f64,
        radius: f64,
        around: usize,
        tube: usize,
    ) -> (Vec<Vector3<f64>>, Vec<[u32; 3]>) {
        let mut v = Vec::new();
        for a in 0..around {
            let t = std::f64::consts::TAU * a as f64 / around as f64;
            for b in 0..tube {
                let s = std::f64::consts::TAU * b as f64 / tube as f64;
                let r = ring + radius * s.cos();
                v.push(centre + Vector3::new(r * t.cos(), r * t.sin(), radius * s.sin()));
            }
        }
        let id = |a: usize, b: usize| ((a % around) * tube + b % tube) as u32;
        let mut t = Vec::new();
        for a in 0..around {
            for b in 0..tube {
                t.push([id(a, b), id(a + 1, b), id(a + 1, b + 1)]);
                t.push([id(a, b), id(a + 1, b + 1), id(a, b + 1)]);
            }
        }
        (v, t)
    }

    pub fn sphere(centre: Vector3<f64>, radius: f64, n: usize) -> (Vec<Vector3<f64>>, Vec<[u32; 3]>) {
        let (dirs, t) = brachyfit_fem::generate::cube_sphere(n);
        (dirs.iter().map(|d| centre + d * radius).collect(), t)
    }

    /// The generalised winding number of a closed surface at `q` (1 inside, 0 outside).
    fn winding(v: &[Vector3<f64>], t: &[[u32; 3]], q: Vector3<f64>) -> f64 {
        let mut total = 0.0;
        for tri in t {
            let [a, b, c] = tri.map(|i| v[i as usize] - q);
            let (la, lb, lc) = (a.norm(), b.norm(), c.norm());
            let num = a.dot(&b.cross(&c));
            let den = la * lb * lc + a.dot(&b) * lc + b.dot(&c) * la + c.dot(&a) * lb;
            total += 2.0 * num.atan2(den);
        }
        total / (4.0 * std::f64::consts::PI)
    }

    fn oblique_grid(dims: [usize; 3], spacing: [f64; 3], origin: Vector3<f64>) -> Grid {
        let r = Rotation3::from_euler_angles(0.2, 0.1, -0.4).into_inner();
        let mut affine = Matrix4::identity();
        affine.fixed_view_mut::<3, 3>(0, 0).copy_from(&(r * Matrix3::from_diagonal(&Vector3::from(spacing))));
        affine.fixed_view_mut::<3, 1>(0, 3).copy_from(&origin);
        Grid { dims, affine }
    }

    #[test]
    fn parity_agrees_with_the_winding_number_at_every_voxel() {
        let grid = oblique_grid([40, 36, 30], [0.9, 0.9, 1.3], Vector3::new(-18.0, -15.0, -16.0));
        let shapes = [
            sphere(Vector3::new(1.3, 0.7, -0.4), 11.0, 6),
            torus(Vector3::new(0.4, -0.3, 0.2), 9.0, 4.0, 24, 12),
            // A vertex and edges exactly on scanlines: the grid axis-aligned through them.
            sphere(Vector3::zeros(), 8.0, 4),
        ];
        for (s, (v, t)) in shapes.iter().enumerate() {
            let grids = [grid.clone(), Grid::axis_aligned([33, 33, 33], [1.0; 3], Vector3::repeat(-16.0))];
            for g in &grids {
                let mask = voxelize(g, v, t).unwrap().mask();
                let mut inside = 0;
                for k in 0..g.dims[2] {
                    for j in 0..g.dims[1] {
                        for i in 0..g.dims[0] {
                            let q = g.world(Vector3::new(i as f64, j as f64, k as f64));
                            let w = winding(v, t, q);
                            // A centre on the surface itself counts either way.
                            if (w - 0.5).abs() < 0.49 {
                                continue;
                            }
                            assert_eq!(mask[g.index(i, j, k)], w > 0.5, "shape {s} voxel ({i},{j},{k}) w {w}");
                            inside += (w > 0.5) as usize;
                        }
                    }
                }
                assert!(inside > 100, "shape {s}: {inside} voxels inside");
            }
        }
    }

    #[test]
    fn an_open_surface_is_refused() {
        let (v, mut t) = sphere(Vector3::zeros(), 10.0, 6);
        t.remove(7);
        let g = Grid::axis_aligned([30, 30, 30], [0.7; 3], Vector3::repeat(-10.5));
        assert!(matches!(voxelize(&g, &v, &t), Err(VoxelizeError::Open { .. })));
    }
}
