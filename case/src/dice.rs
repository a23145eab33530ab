//! Dice overlap of a simulated organ with its planning contour: the optimiser's objectives.
//!
//! The organ is the region its outer surface encloses (the lumen included, as contours are
//! drawn), sampled at the planning grid's voxel centres (`voxelize`). The contour side is
//! fixed for a whole run, so it is prepared once as prefix counts along each scanline of its
//! bounding box: the overlap of a run of voxels is then one subtraction, and a Dice costs
//! the surface's crossings, not the grid's 7.5 million voxels.

use crate::grid::LabelMap;
use crate::voxelize::Runs;

/// One label of a label map, ready for overlaps.
#[derive(Clone, Debug)]
pub struct Target {
    pub count: usize,
    dims: [usize; 3],
    lo: [usize; 3],
    hi: [usize; 3],
    /// Per scanline of the box, `prefix[n]` = labelled voxels among its first `n`.
    prefix: Vec<u32>,
}

impl Target {
    /// `label` of `map`; `None` if no voxel holds it.
    pub fn new(map: &LabelMap, label: u16) -> Option<Target> {
        let (lo, hi) = map.bounds(label)?;
        let width = hi[0] - lo[0] + 1;
        let mut prefix = Vec::with_capacity(width * (hi[1] - lo[1]) * (hi[2] - lo[2]));
        let mut count = 0;
        for k in lo[2]..hi[2] {
            for j in lo[1]..hi[1] {
                let row = map.grid.index(0, j, k);
                let mut n = 0u32;
                prefix.push(0);
                for i in lo[0]..hi[0] {
                    n += (map.labels[row + i] == label) as u32;
                    prefix.push(n);
                }
                count += n as usize;
            }
        }
        Some(Target { count, dims: map.grid.dims, lo, hi, prefix })
    }

    /// Labelled voxels among `runs`.
    pub fn overlap(&self, runs: &Runs) -> usize {
        assert_eq!(runs.dims, self.dims, "runs and target on different grids");
        let width = self.hi[0] - self.lo[0] + 1;
        let rows = self.hi[1] - self.lo[1];
        let mut total = 0;
        for r in &runs.runs {
            let (j, k) = (r.j as usize, r.k as usize);
            if j < self.lo[1] || j >= self.hi[1] || k < self.lo[2] || k >= self.hi[2] {
                continue;
            }
            let i0 = (r.i0 as usize).clamp(self.lo[0], self.hi[0]) - self.lo[0];
            let i1 = (r.i1 as usize).clamp(self.lo[0], self.hi[0]) - self.lo[0];
            let row = width * ((j - self.lo[1]) + rows * (k - self.lo[2]));
            total += (self.prefix[row + i1] - self.prefix[row + i0]) as usize;
        }
        total
    }

    /// `2 |A n B| / (|A| + |B|)`; 1 when both are empty.
    pub fn dice(&self, runs: &Runs) -> f64 {
        let sum = runs.count() + self.count;
        if sum == 0 { 1.0 } else { 2.0 * self.overlap(runs) as f64 / sum as f64 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;
    use crate::voxelize::tests::sphere;
    use crate::voxelize::voxelize;
    use nalgebra::Vector3;
    use std::f64::consts::PI;

    /// The study's planning voxels, the grid placed off the shapes' symmetry; `phase` in
    /// [0, 1) shifts it by that fraction of a voxel.
    fn planning_grid_at(phase: f64) -> Grid {
        let origin = Vector3::new(-41.3, -39.77, -47.1) - phase * Vector3::new(0.5324, 0.5324, 4.0);
        Grid::axis_aligned([160, 160, 25], [0.5324, 0.5324, 4.0], origin)
    }

    fn planning_grid() -> Grid {
        planning_grid_at(0.0)
    }

    fn mask_of(grid: &Grid, v: &[Vector3<f64>], t: &[[u32; 3]], label: u16) -> LabelMap {
        voxelize(grid, v, t).unwrap().labels(grid, label)
    }

    #[test]
    fn overlaps_by_prefix_equal_voxel_by_voxel_counts() {
        let g = planning_grid();
        let (va, ta) = sphere(Vector3::new(3.0, -2.0, 1.0), 22.0, 20);
        let (vb, tb) = sphere(Vector3::new(-6.0, 4.0, 9.0), 17.0, 20);
        let a = voxelize(&g, &va, &ta).unwrap();
        let target = mask_of(&g, &vb, &tb, 2);
        let t = Target::new(&target, 2).unwrap();
        let both = a.mask().iter().zip(&target.labels).filter(|(m, l)| **m && **l == 2).count();
        assert!(both > 1000);
        assert_eq!(t.overlap(&a), both);
        assert_eq!(t.count, target.count(2));
        assert!(Target::new(&target, 7).is_none());
    }

    /// Two spheres (the lens formula), and a triaxial ellipsoid against a sphere offset along
    /// its axis (their cross-sections concentric: the overlap is a 2-D integral done finely).
    #[test]
    fn dice_of_analytic_shapes_on_the_planning_grid_is_within_0_005() {
        // Spheres of radius r1, r2 at distance d.
        let (r1, r2, d): (f64, f64, f64) = (24.0, 18.0, 15.0);
        let lens = PI
            * (r1 + r2 - d).powi(2)
            * (d * d + 2.0 * d * r2 - 3.0 * r2 * r2 + 2.0 * d * r1 + 6.0 * r1 * r2 - 3.0 * r1 * r1)
            / (12.0 * d);
        let spheres = 2.0 * lens / (4.0 / 3.0 * PI * (r1.powi(3) + r2.powi(3)));
        let offset = Vector3::new(9.0, -12.0, 0.0) / 15.0 * d;
        let (va, ta) = sphere(Vector3::new(1.1, 0.3, -0.7), r1, 48);
        let (vb, tb) = sphere(Vector3::new(1.1, 0.3, -0.7) + offset, r2, 48);

        let (a, b, c, r, z0) = (26.0, 19.0, 36.0, 21.0, 12.0);
        let centre = Vector3::new(-0.4, 0.9, 0.3);
        let (dirs, te) = brachyfit_fem::generate::cube_sphere(48);
        let ve: Vec<_> = dirs.iter().map(|u| centre + u.component_mul(&Vector3::new(a, b, c))).collect();
        let (vs, ts) = sphere(centre + Vector3::new(0.0, 0.0, z0), r, 48);
        // Overlap = integral over z and angle of min(ellipse radius, circle radius)^2 / 2.
        let (nz, nt) = (4000, 2000);
        let (z_lo, z_hi) = ((z0 - r).max(-c), (z0 + r).min(c));
        let mut overlap = 0.0;
        for iz in 0..nz {
            let z = z_lo + (z_hi - z_lo) * (iz as f64 + 0.5) / nz as f64;
            let s = (1.0 - (z / c).powi(2)).max(0.0).sqrt();
            let (ea, eb) = (a * s, b * s);
            let rc2 = (r * r - (z - z0).powi(2)).max(0.0);
            let mut area = 0.0;
            for it in 0..nt {
                let t = 2.0 * PI * (it as f64 + 0.5) / nt as f64;
                let re2 = (ea * eb).powi(2) / ((eb * t.cos()).powi(2) + (ea * t.sin()).powi(2));
                area += 0.5 * re2.min(rc2) * 2.0 * PI / nt as f64;
            }
            overlap += area * (z_hi - z_lo) / nz as f64;
        }
        let ellipsoid = 2.0 * overlap / (4.0 / 3.0 * PI * (a * b * c + r.powi(3)));

        // Where the slices fall decides how the 4 mm sampling rounds the ends: try several.
        let mut worst: f64 = 0.0;
        for phase in [0.0, 0.2, 0.4, 0.6, 0.8] {
            let g = planning_grid_at(phase);
            let dice = |v: &[Vector3<f64>], t: &[[u32; 3]], tv: &[Vector3<f64>], tt: &[[u32; 3]]| {
                Target::new(&mask_of(&g, tv, tt, 1), 1).unwrap().dice(&voxelize(&g, v, t).unwrap())
            };
            let measured = dice(&va, &ta, &vb, &tb);
            assert!((measured - spheres).abs() < 0.005, "spheres at phase {phase}: {measured} vs {spheres}");
            worst = worst.max((measured - spheres).abs());
            let measured = dice(&ve, &te, &vs, &ts);
            assert!((measured - ellipsoid).abs() < 0.005, "ellipsoid at phase {phase}: {measured} vs {ellipsoid}");
            worst = worst.max((measured - ellipsoid).abs());
        }
        eprintln!("largest Dice error over 5 grid phases: {worst:.4}");
    }
}
