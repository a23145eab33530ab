//! A label's boundary as a closed surface, by marching tetrahedra.
//!
//! The labels are read through trilinear interpolation of their indicator, resampled on an
//! isotropic grid in world space: the study's scans have 4 mm slices and sub-millimetre
//! pixels, and an isotropic sampling turns the slice staircase into ramps that smoothing
//! then rounds off, the same way on oblique grids as on straight ones. Tetrahedra (six per
//! cube, Kuhn's split, which neighbouring cubes share face by face) rather than marching
//! cubes: no ambiguous cases, so the surface is always watertight and manifold.

use crate::grid::LabelMap;
use crate::surface::TriSurface;
use nalgebra::Vector3;
use std::collections::HashMap;

#[derive(Clone, Copy, Debug)]
pub struct IsoOptions {
    /// The resampling grid's spacing (mm).
    pub spacing: f64,
    /// Taubin smoothing iterations after extraction.
    pub smoothing: usize,
}

impl Default for IsoOptions {
    fn default() -> Self {
        IsoOptions { spacing: 1.0, smoothing: 10 }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum IsoError {
    #[error("no voxel holds label {0:?}")]
    Absent(Vec<u16>),
    #[error("resampling spacing must be positive and finite, got {0}")]
    Spacing(f64),
    #[error("label {labels:?} spans {extent:.0} mm: {points} samples at {spacing} mm are too many")]
    TooLarge { labels: Vec<u16>, extent: f64, points: usize, spacing: f64 },
}

/// A scalar field sampled on an axis-aligned isotropic grid: positive inside.
#[derive(Clone, Debug)]
pub struct Field {
    pub n: [usize; 3],
    pub origin: Vector3<f64>,
    pub spacing: f64,
    pub values: Vec<f32>,
}

impl Field {
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.n[0] * (j + self.n[1] * k)
    }

    pub fn position(&self, g: usize) -> Vector3<f64> {
        let n = self.n;
        self.origin
            + Vector3::new((g % n[0]) as f64, ((g / n[0]) % n[1]) as f64, (g / (n[0] * n[1])) as f64) * self.spacing
    }

    /// The indicator of `labels` in `map`, trilinearly interpolated, less one half, on an
    /// isotropic grid of `spacing` mm covering those voxels with `margin` mm to spare.
    pub fn occupancy(map: &LabelMap, labels: &[u16], spacing: f64, margin: f64) -> Result<Field, IsoError> {
        let h = spacing;
        if !(h > 0.0 && h.is_finite()) {
            return Err(IsoError::Spacing(h));
        }
        let inside = |l: u16| labels.contains(&l);
        let (mut lo, mut hi) = ([usize::MAX; 3], [0usize; 3]);
        for (n, _) in map.labels.iter().enumerate().filter(|(_, l)| inside(**l)) {
            let ijk = map.grid.voxel(n);
            for a in 0..3 {
                lo[a] = lo[a].min(ijk[a]);
                hi[a] = hi[a].max(ijk[a]);
            }
        }
        if lo[0] == usize::MAX {
            return Err(IsoError::Absent(labels.to_vec()));
        }
        // The world box of the labelled voxels and one voxel around them (where the
        // indicator falls to 0), plus the margin.
        let (mut wlo, mut whi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
        for corner in 0..8 {
            let c = Vector3::new(
                if corner & 1 == 0 { lo[0] as f64 - 1.0 } else { hi[0] as f64 + 1.0 },
                if corner & 2 == 0 { lo[1] as f64 - 1.0 } else { hi[1] as f64 + 1.0 },
                if corner & 4 == 0 { lo[2] as f64 - 1.0 } else { hi[2] as f64 + 1.0 },
            );
            let w = map.grid.world(c);
            wlo = wlo.inf(&w);
            whi = whi.sup(&w);
        }
        let margin = margin.max(h);
        let origin = wlo - Vector3::repeat(margin);
        let n: [usize; 3] = std::array::from_fn(|a| ((whi[a] - wlo[a] + 2.0 * margin) / h).ceil() as usize + 1);
        let points = n[0].saturating_mul(n[1]).saturating_mul(n[2]);
        if points > 200_000_000 {
            return Err(IsoError::TooLarge { labels: labels.to_vec(), extent: (whi - wlo).max(), points, spacing: h });
        }
        let mut field = Field { n, origin, spacing: h, values: vec![0f32; points] };
        field.sample(map, labels);
        Ok(field)
    }

    /// The occupancy of `labels` in `map` on this field's grid (its values replaced).
    pub fn occupancy_like(&self, map: &LabelMap, labels: &[u16]) -> Field {
        let mut f = self.clone();
        f.sample(map, labels);
        f
    }

    fn sample(&mut self, map: &LabelMap, labels: &[u16]) {
        let inside = |l: u16| labels.contains(&l);
        let [nx, ny, nz] = map.grid.dims;
        // The threshold sits just off 0.5 so that no sample lands exactly on it (midway
        // between a labelled and an unlabelled voxel is common on aligned grids) and no
        // triangle degenerates.
        let to_index = map.grid.world_to_index();
        let indicator = |i: isize, j: isize, k: isize| -> f64 {
            if i < 0 || j < 0 || k < 0 || i >= nx as isize || j >= ny as isize || k >= nz as isize {
                return 0.0;
            }
            inside(map.labels[map.grid.index(i as usize, j as usize, k as usize)]) as u8 as f64
        };
        for g in 0..self.values.len() {
            let p = (to_index * self.position(g).push(1.0)).xyz();
            let base = p.map(f64::floor);
            let f = p - base;
            let (bi, bj, bk) = (base.x as isize, base.y as isize, base.z as isize);
            let mut v = 0.0;
            for c in 0..8 {
                let (di, dj, dk) = (c & 1, (c >> 1) & 1, (c >> 2) & 1);
                let weight = (if di == 1 { f.x } else { 1.0 - f.x })
                    * (if dj == 1 { f.y } else { 1.0 - f.y })
                    * (if dk == 1 { f.z } else { 1.0 - f.z });
                if weight > 0.0 {
                    v += weight * indicator(bi + di as isize, bj + dj as isize, bk + dk as isize);
                }
            }
            self.values[g] = (v - 0.499_9) as f32;
        }
    }

    /// The zero level set, one closed surface per component, oriented out of the positive
    /// region (a cavity's surface encloses a negative volume), Taubin-smoothed by
    /// `smoothing` iterations, largest enclosed volume first.
    pub fn surfaces(&self, smoothing: usize) -> Vec<TriSurface> {
        let mut parts = march(&self.values, self.n, self.origin, self.spacing).components();
        for p in &mut parts {
            p.smooth(smoothing);
        }
        parts
    }
}

/// The boundary of the voxels holding any of `labels`, one closed surface per component,
/// oriented out of the labelled region (a cavity's surface encloses a negative volume),
/// smoothed, largest enclosed volume first.
pub fn extract(map: &LabelMap, labels: &[u16], options: &IsoOptions) -> Result<Vec<TriSurface>, IsoError> {
    Ok(Field::occupancy(map, labels, options.spacing, options.spacing)?.surfaces(options.smoothing))
}

/// Kuhn's six tetrahedra of a cube, as paths from corner 0 to corner 7 through one axis
/// at a time (corner bits: x 1, y 2, z 4).
const KUHN: [[usize; 4]; 6] = [[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]];

/// The zero level set of `value` (positive inside) on an `n` grid at `origin`, spacing `h`.
fn march(value: &[f32], n: [usize; 3], origin: Vector3<f64>, h: f64) -> TriSurface {
    let id = |i: usize, j: usize, k: usize| i + n[0] * (j + n[1] * k);
    let position =
        |g: usize| origin + Vector3::new((g % n[0]) as f64, ((g / n[0]) % n[1]) as f64, (g / (n[0] * n[1])) as f64) * h;
    let mut out = TriSurface::default();
    let mut on_edge: HashMap<(usize, usize), u32> = HashMap::new();
    let mut cut = |a: usize, b: usize, out: &mut TriSurface| -> u32 {
        let key = (a.min(b), a.max(b));
        *on_edge.entry(key).or_insert_with(|| {
            let (fa, fb) = (value[key.0] as f64, value[key.1] as f64);
            let t = fa / (fa - fb);
            out.vertices.push(position(key.0) + (position(key.1) - position(key.0)) * t);
            out.vertices.len() as u32 - 1
        })
    };
    for k in 0..n[2] - 1 {
        for j in 0..n[1] - 1 {
            for i in 0..n[0] - 1 {
                let corner: [usize; 8] =
                    std::array::from_fn(|c| id(i + (c & 1), j + ((c >> 1) & 1), k + ((c >> 2) & 1)));
                let signs = corner.map(|g| value[g] >= 0.0);
                if signs.iter().all(|&s| s) || signs.iter().all(|&s| !s) {
                    continue;
                }
                for tet in KUHN {
                    let g = tet.map(|c| corner[c]);
                    let (ins, outs): (Vec<usize>, Vec<usize>) = g.iter().partition(|&&v| value[v] >= 0.0);
                    // Triangles whose normal must point from `from` (inside) to `to`.
                    let emit = |tri: [u32; 3], from: usize, to: usize, out: &mut TriSurface| {
                        let [a, b, c] = tri.map(|v| out.vertices[v as usize]);
                        let normal = (b - a).cross(&(c - a));
                        if normal.dot(&(position(to) - position(from))) < 0.0 {
                            out.triangles.push([tri[0], tri[2], tri[1]]);
                        } else {
                            out.triangles.push(tri);
                        }
                    };
                    match (ins.len(), outs.len()) {
                        (1, 3) => {
                            let t = [
                                cut(ins[0], outs[0], &mut out),
                                cut(ins[0], outs[1], &mut out),
                                cut(ins[0], outs[2], &mut out),
                            ];
                            emit(t, ins[0], outs[0], &mut out);
                        }
                        (3, 1) => {
                            let t = [
                                cut(ins[0], outs[0], &mut out),
                                cut(ins[1], outs[0], &mut out),
                                cut(ins[2], outs[0], &mut out),
                            ];
                            emit(t, ins[0], outs[0], &mut out);
                        }
                        (2, 2) => {
                            // The quad a0-b0, a0-b1, a1-b1, a1-b0 in cyclic order.
                            let q = [
                                cut(ins[0], outs[0], &mut out),
                                cut(ins[0], outs[1], &mut out),
                                cut(ins[1], outs[1], &mut out),
                                cut(ins[1], outs[0], &mut out),
                            ];
                            emit([q[0], q[1], q[2]], ins[0], outs[0], &mut out);
                            emit([q[0], q[2], q[3]], ins[1], outs[0], &mut out);
                        }
                        _ => {}
                    }
                }
            }
        }
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::grid::Grid;
    use crate::voxelize::tests::{sphere, torus};
    use crate::voxelize::voxelize;

    /// A label map of `shapes` (closed surfaces, label 1 inside an odd number of them).
    pub fn labels_of(grid: &Grid, shapes: &[(Vec<Vector3<f64>>, Vec<[u32; 3]>)]) -> LabelMap {
        let mut m = LabelMap::new(grid.clone());
        for (v, t) in shapes {
            for (l, inside) in m.labels.iter_mut().zip(voxelize(grid, v, t).unwrap().mask()) {
                if inside {
                    *l ^= 1;
                }
            }
        }
        m
    }

    #[test]
    fn labels_become_closed_manifold_surfaces_of_their_volume() {
        let grids = [
            Grid::axis_aligned([80, 80, 16], [0.625, 0.625, 4.0], Vector3::new(-25.0, -25.0, -30.0)),
            Grid::axis_aligned([70, 70, 70], [0.7, 0.7, 0.7], Vector3::new(-24.0, -24.0, -24.0)),
        ];
        let shapes = [
            ("sphere", vec![sphere(Vector3::new(0.3, -0.2, 0.4), 17.0, 24)]),
            ("torus", vec![torus(Vector3::new(0.0, 0.0, 0.5), 13.0, 6.0, 64, 24)]),
            ("hollow", vec![sphere(Vector3::zeros(), 19.0, 24), sphere(Vector3::zeros(), 13.0, 24)]),
        ];
        for grid in &grids {
            for (name, shape) in &shapes {
                let map = labels_of(grid, shape);
                let parts = extract(&map, &[1], &IsoOptions::default()).unwrap();
                assert_eq!(parts.len(), shape.len(), "{name}: one surface per boundary");
                parts[0].check_outward().unwrap();
                for p in &parts {
                    p.check().unwrap_or_else(|e| panic!("{name}: {e}"));
                }
                let volume: f64 = parts.iter().map(|p| p.volume()).sum();
                let want = map.volume(1);
                assert!(
                    (volume / want - 1.0).abs() < 0.02,
                    "{name} on {:?}: volume {volume} vs labelled {want}",
                    grid.dims
                );
            }
        }
    }
}
