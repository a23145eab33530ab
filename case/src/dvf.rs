//! The ground-truth deformation: a simulated placement as a dense displacement field on the
//! planning grid, the thing a deformable image registration is validated against.
//!
//! Inside the simulated organs the field is exact to the mesh: each planning voxel centre in
//! a deformed tetrahedron maps to the same barycentric point of that tetrahedron in the
//! diagnostic scan (the organ as it was meshed there, before the rigid move and the
//! applicator's insertion). Everywhere else nothing was simulated, so the field is the rigid
//! transform between the scans plus the organs' own motion extended smoothly: their residual
//! from the rigid map, averaged by a normalised Gaussian convolution and faded out where the
//! organs' weight falls below a half, so that it reaches zero within three widths of them.
//!
//! The field follows ITK's displacement-field convention: fixed image = planning, moving
//! image = diagnostic, and a planning point `x` corresponds to `x + u(x)` in the diagnostic
//! scan (the direction an image is resampled in).

use crate::grid::{Grid, LabelMap};
use crate::transform::apply;
use nalgebra::{Matrix3, Matrix4, Vector3};

type V = Vector3<f64>;

/// The extension's Gaussian width (mm): wide enough to carry an organ's motion across the
/// few millimetres of fat between organs, narrow enough to leave the far field rigid.
pub const SIGMA: f64 = 10.0;

/// One organ: its tetrahedra, their nodes where the simulation left them (planning frame)
/// and where the same nodes are in the diagnostic scan.
pub struct Mapped<'a> {
    pub tets: &'a [[u32; 4]],
    pub deformed: &'a [V],
    pub diagnostic: &'a [V],
}

/// A displacement per voxel of `grid`, in its world frame (mm).
pub struct Field {
    pub grid: Grid,
    pub displacement: Vec<V>,
    /// Per voxel, `k + 1` where organ `k` gave the value, 0 where it was extended.
    pub source: Vec<u8>,
}

/// The field of `organs` on `grid`; `to_diagnostic` maps planning world to diagnostic world
/// (the inverse of the case's rigid transform). Where organs overlap, the first listed wins,
/// as in the masks that Dice scores.
pub fn field(grid: &Grid, organs: &[Mapped], to_diagnostic: &Matrix4<f64>, sigma: f64) -> Field {
    let n = grid.len();
    let mut target = vec![V::zeros(); n];
    let mut source = vec![0u8; n];
    let to_index = grid.world_to_index();
    let dims = grid.dims;
    for (k, organ) in organs.iter().enumerate() {
        for t in organ.tets {
            let c = t.map(|i| organ.deformed[i as usize]);
            // A diverged state's nodes may not be finite; its tetrahedra cover nothing.
            if !c.iter().all(|x| x.iter().all(|v| v.is_finite())) {
                continue;
            }
            let Some(inverse) = Matrix3::from_columns(&[c[1] - c[0], c[2] - c[0], c[3] - c[0]]).try_inverse() else {
                continue;
            };
            let corners = c.map(|x| apply(&to_index, &x));
            // The voxel centres in the tetrahedron's box, as an inclusive range per axis.
            let range = |a: usize| {
                let lo = corners.iter().map(|q| q[a]).fold(f64::INFINITY, f64::min).ceil().max(0.0);
                let hi = corners.iter().map(|q| q[a]).fold(f64::NEG_INFINITY, f64::max).floor();
                lo as i64..=hi.min(dims[a] as f64 - 1.0) as i64
            };
            for kk in range(2) {
                for j in range(1) {
                    for i in range(0) {
                        let v = grid.index(i as usize, j as usize, kk as usize);
                        if source[v] != 0 {
                            continue;
                        }
                        let p = grid.world(V::new(i as f64, j as f64, kk as f64));
                        let l = inverse * (p - c[0]);
                        let l0 = 1.0 - l.x - l.y - l.z;
                        if l0 < -1e-9 || l.min() < -1e-9 {
                            continue;
                        }
                        let d = t.map(|i| organ.diagnostic[i as usize]);
                        target[v] = d[0] * l0 + d[1] * l.x + d[2] * l.y + d[3] * l.z;
                        source[v] = k as u8 + 1;
                    }
                }
            }
        }
    }
    // The organs' residual from the rigid map, extended over a box three widths around them.
    let mut residual = vec![V::zeros(); n];
    for v in 0..n {
        if source[v] != 0 {
            residual[v] = target[v] - apply(to_diagnostic, &grid.centre(v));
        }
    }
    if let Some((lo, hi)) = grid.bounds_of(|v| source[v] != 0) {
        extend(grid, &source, &mut residual, (lo, hi.map(|h| h - 1)), sigma);
    }
    let displacement = (0..n)
        .map(|v| {
            let x = grid.centre(v);
            apply(to_diagnostic, &x) + residual[v] - x
        })
        .collect();
    Field { grid: grid.clone(), displacement, source }
}

/// Fills the voxels without a source in the organs' box (widened by three widths) with the
/// normalised Gaussian average of the residuals, faded out where the weight is below a half.
fn extend(grid: &Grid, source: &[u8], residual: &mut [V], (lo, hi): ([usize; 3], [usize; 3]), sigma: f64) {
    let dims = grid.dims;
    let spacing = grid.spacing();
    let widths: [f64; 3] = std::array::from_fn(|a| sigma / spacing[a]);
    let mut start = [0usize; 3];
    let mut size = [0usize; 3];
    for a in 0..3 {
        let margin = (3.0 * widths[a]).ceil() as usize;
        start[a] = lo[a].saturating_sub(margin);
        size[a] = (hi[a] + margin).min(dims[a] - 1) + 1 - start[a];
    }
    let boxed = |i: usize, j: usize, k: usize| grid.index(start[0] + i, start[1] + j, start[2] + k);
    // Four channels per voxel: the weight and the weighted residual.
    let mut values = vec![[0.0f64; 4]; size[0] * size[1] * size[2]];
    for k in 0..size[2] {
        for j in 0..size[1] {
            for i in 0..size[0] {
                let v = boxed(i, j, k);
                if source[v] != 0 {
                    let r = residual[v];
                    values[i + size[0] * (j + size[1] * k)] = [1.0, r.x, r.y, r.z];
                }
            }
        }
    }
    for (a, &width) in widths.iter().enumerate() {
        blur(&mut values, size, a, width);
    }
    for k in 0..size[2] {
        for j in 0..size[1] {
            for i in 0..size[0] {
                let v = boxed(i, j, k);
                if source[v] == 0 {
                    let [w, x, y, z] = values[i + size[0] * (j + size[1] * k)];
                    residual[v] = V::new(x, y, z) / w.max(0.5);
                }
            }
        }
    }
}

/// A Gaussian of `width` voxels along axis `a` of a `size` box, truncated at three widths,
/// zero beyond the box.
fn blur(values: &mut [[f64; 4]], size: [usize; 3], a: usize, width: f64) {
    let radius = (3.0 * width).ceil() as i64;
    let kernel: Vec<f64> = (-radius..=radius).map(|d| (-0.5 * (d as f64 / width).powi(2)).exp()).collect();
    let total: f64 = kernel.iter().sum();
    let stride = [1, size[0], size[0] * size[1]][a];
    let len = size[a];
    let mut line = vec![[0.0; 4]; len];
    for base in 0..values.len() {
        // Each line once, from its first voxel.
        if (base / stride) % len != 0 {
            continue;
        }
        for (t, slot) in line.iter_mut().enumerate() {
            *slot = values[base + t * stride];
        }
        for t in 0..len {
            let mut sum = [0.0; 4];
            for (d, w) in kernel.iter().enumerate() {
                let s = t as i64 + d as i64 - radius;
                if s < 0 || s >= len as i64 {
                    continue;
                }
                let x = line[s as usize];
                for c in 0..4 {
                    sum[c] += w * x[c];
                }
            }
            values[base + t * stride] = sum.map(|s| s / total);
        }
    }
}

/// `labels` (the diagnostic map) resampled on the field's grid through it: each planning
/// voxel takes the label of the diagnostic voxel nearest to `x + u(x)`, 0 outside the scan.
pub fn warp(labels: &LabelMap, field: &Field) -> LabelMap {
    let to_index = labels.grid.world_to_index();
    let mut out = LabelMap::new(field.grid.clone());
    for (v, l) in out.labels.iter_mut().enumerate() {
        let q = apply(&to_index, &(field.grid.centre(v) + field.displacement[v])).map(f64::round);
        let inside = (0..3).all(|a| q[a] >= 0.0 && q[a] < labels.grid.dims[a] as f64);
        if inside {
            *l = labels.labels[labels.grid.index(q.x as usize, q.y as usize, q.z as usize)];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use brachyfit_fem::generate::block;

    #[test]
    fn inside_a_mesh_the_field_is_its_affine_map_and_outside_it_fades_to_the_rigid_one() {
        let mesh = block([10.0, 10.0, 10.0], [4, 4, 4]);
        // The simulation moved the block by an affine map; the scans differ by a shift.
        let a = Matrix3::new(1.1, 0.05, 0.0, -0.02, 0.95, 0.03, 0.0, 0.04, 1.05);
        let b = V::new(2.0, -1.0, 0.5);
        let deformed: Vec<V> = mesh.nodes.iter().map(|y| a * y + b).collect();
        let mut to_diagnostic = Matrix4::identity();
        to_diagnostic[(0, 3)] = -3.0;
        let diagnostic: Vec<V> = mesh.nodes.iter().map(|y| apply(&to_diagnostic, y)).collect();
        let grid = Grid::axis_aligned([40, 36, 30], [1.0, 1.0, 1.5], V::new(-15.0, -15.0, -15.0));
        let f = field(
            &grid,
            &[Mapped { tets: &mesh.tets, deformed: &deformed, diagnostic: &diagnostic }],
            &to_diagnostic,
            3.0,
        );
        let inverse = a.try_inverse().unwrap();
        let mut inside = 0;
        let mut far = 0;
        for v in 0..grid.len() {
            let x = grid.centre(v);
            let u = f.displacement[v];
            if f.source[v] == 1 {
                inside += 1;
                let expected = apply(&to_diagnostic, &(inverse * (x - b))) - x;
                assert!((u - expected).norm() < 1e-9, "{u} vs {expected}");
            } else {
                assert!(u.iter().all(|c| c.is_finite()));
                // Three widths (9 mm) beyond the block, only the scans' shift is left.
                let gap = (0..3).map(|c| (x[c] - 13.0).max(-2.0 - x[c]).max(0.0)).fold(0.0, f64::max);
                if gap > 12.0 {
                    far += 1;
                    assert!((u - V::new(-3.0, 0.0, 0.0)).norm() < 1e-12, "{u} at {x}");
                }
            }
        }
        assert!(inside > 700 && far > 0, "{inside} inside, {far} far");

        // The diagnostic block's label, warped, lands where the deformed block is.
        let dgrid = Grid::axis_aligned([30, 30, 30], [1.0, 1.0, 1.0], V::new(-20.0, -10.0, -10.0));
        let mut labels = LabelMap::new(dgrid.clone());
        for v in 0..dgrid.len() {
            let x = dgrid.centre(v);
            let y = x + V::new(3.0, 0.0, 0.0);
            if (0..3).all(|c| y[c] > 0.0 && y[c] < 10.0) {
                labels.labels[v] = 5;
            }
        }
        let warped = warp(&labels, &f);
        let (mut deep, mut outside) = (0, 0);
        for v in 0..grid.len() {
            let x = grid.centre(v);
            let y = inverse * (x - b);
            if f.source[v] == 1 && (0..3).all(|c| y[c] > 1.0 && y[c] < 9.0) {
                deep += 1;
                assert_eq!(warped.labels[v], 5, "at {x}");
            } else if (0..3).any(|c| y[c] < -15.0 || y[c] > 25.0) {
                outside += 1;
                assert_eq!(warped.labels[v], 0, "at {x}");
            }
        }
        assert!(deep > 200 && outside > 1000, "{deep} deep inside, {outside} far outside");
    }
}
