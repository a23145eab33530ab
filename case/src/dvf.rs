//! The ground-truth deformation: a simulated placement as a dense displacement field on the
//! planning grid, the thing a deformable image registration is validated against.
//!
//! Inside the simulated organs the field is exact to the mesh: each planning voxel centre in
//! a deformed tetrahedron maps to the same barycentric point of that tetrahedron in the
//! diagnostic scan (the organ as it was meshed there, before the rigid move and the
//! applicator's insertion). Everywhere else nothing was simulated, and the field extends the
//! organs' motion harmonically, the smoothest field that meets what was simulated:
//! - an organ's lumen (the urine, the vaginal canal the applicator opened) is not tissue, but
//!   a registration scores it as organ: it is filled from the organ's own walls (their
//!   residual from the rigid map between the scans), on the planning grid, so that it moves
//!   with the organ around it;
//! - between the organs and the abdomino-pelvic cavity's wall, the scene's rigid boundary,
//!   the tissue (fat, bowel, the rectum) is not modelled either. The organs' motion is cut
//!   into straight steps of at most 2 mm (`EXTENSION_SPACING`; at most `MAX_STEPS` of them),
//!   each extended harmonically to the wall on a grid of about that spacing, and each
//!   planning point follows the steps back. Beyond the wall the field is the rigid map. One
//!   extension of the whole motion, organs moving further than they are wide, would fold
//!   behind them and land points outside an organ in its diagnostic label, a ghost of it;
//!   composed small steps hardly fold (`Field::folded` counts where they do).
//!
//! The field follows ITK's displacement-field convention: fixed image = planning, moving
//! image = diagnostic, and a planning point `x` corresponds to `x + u(x)` in the diagnostic
//! scan (the direction an image is resampled in).

use crate::grid::{Grid, LabelMap};
use crate::transform::apply;
use crate::voxelize::{VoxelizeError, voxelize};
use nalgebra::{Matrix3, Matrix4, Vector3};

type V = Vector3<f64>;

/// The spacing (mm) aimed at for the extension between the organs and the cavity's wall:
/// each axis takes every `s`-th planning voxel, `s` the nearest to it. Fine enough to follow
/// the few millimetres of fat between organs, coarse enough for a solve a step over a pelvis.
pub const EXTENSION_SPACING: f64 = 2.0;

/// One organ: its tetrahedra, their nodes where the simulation left them (planning frame)
/// and where the same nodes are in the diagnostic scan.
pub struct Mapped<'a> {
    pub tets: &'a [[u32; 4]],
    pub deformed: &'a [V],
    pub diagnostic: &'a [V],
}

/// Where a voxel's displacement came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// Organ `k`'s tetrahedra, exactly.
    Tissue(u8),
    /// Organ `k`'s lumen, harmonic from the organ's tissue voxels around it.
    Lumen(u8),
    /// The organs' motion followed out to the cavity's wall in harmonic steps (outside the
    /// organs, or in a piece of lumen that touches none of its organ's tissue voxels).
    Extended,
}

/// A displacement per voxel of `grid`, in its world frame (mm).
pub struct Field {
    pub grid: Grid,
    pub displacement: Vec<V>,
    pub source: Vec<Source>,
    /// The steps the organs' motion was cut into for the extension outside them.
    pub steps: usize,
}

impl Field {
    /// How many voxels organ `k`'s tissue and lumen gave.
    pub fn voxels(&self, k: usize) -> (usize, usize) {
        let count = |s: Source| self.source.iter().filter(|&&x| x == s).count();
        (count(Source::Tissue(k as u8)), count(Source::Lumen(k as u8)))
    }

    /// The voxels (of those with both neighbours on every axis) where the map `x -> x + u(x)`
    /// folds: its Jacobian determinant, by central differences, is not positive. A
    /// registration's own field is commonly judged by the same count.
    pub fn folded(&self) -> usize {
        let linear = self.grid.linear();
        let orientation = linear.determinant().signum();
        let [nx, ny, nz] = self.grid.dims;
        let stride = [1, nx, nx * ny];
        let mut folded = 0;
        for k in 1..nz.saturating_sub(1) {
            for j in 1..ny.saturating_sub(1) {
                for i in 1..nx.saturating_sub(1) {
                    let v = self.grid.index(i, j, k);
                    // Per index step: the voxel's own step plus the displacement's change.
                    let columns: [V; 3] = std::array::from_fn(|a| {
                        linear.column(a) + (self.displacement[v + stride[a]] - self.displacement[v - stride[a]]) * 0.5
                    });
                    if Matrix3::from_columns(&columns).determinant() * orientation <= 0.0 {
                        folded += 1;
                    }
                }
            }
        }
        folded
    }
}

/// Why a field could not be made.
#[derive(Debug, thiserror::Error)]
pub enum FieldError {
    #[error("the cavity's surface: {0}")]
    Cavity(#[from] VoxelizeError),
    #[error("the map from the planning scan to the diagnostic scan is singular")]
    Singular,
}

/// The field of `organs` on `grid`; `to_diagnostic` maps planning world to diagnostic world
/// (the inverse of the case's rigid transform). `interior` holds, per voxel of `grid`, `k + 1`
/// where the voxel's centre lies inside organ `k`'s deformed outer wall (the masks that Dice
/// scores) and 0 outside both; voxels of it in none of organ `k`'s tetrahedra are its lumen.
/// Where organs overlap, the first listed wins, as in those masks. `cavity` is the closed
/// surface (planning frame) beyond which the field is the rigid map.
pub fn field(
    grid: &Grid,
    organs: &[Mapped],
    interior: &[u8],
    cavity: (&[V], &[[u32; 3]]),
    to_diagnostic: &Matrix4<f64>,
) -> Result<Field, FieldError> {
    let n = grid.len();
    assert_eq!(interior.len(), n, "one interior flag per voxel of the grid");
    let to_planning = to_diagnostic.try_inverse().ok_or(FieldError::Singular)?;
    let mut target = vec![V::zeros(); n];
    let mut source = vec![Source::Extended; n];
    for (k, organ) in organs.iter().enumerate() {
        cover(grid, organ.tets, organ.deformed, |v, t, l| {
            if source[v] == Source::Extended {
                let d = t.map(|i| organ.diagnostic[i as usize]);
                target[v] = d[0] * l[0] + d[1] * l[1] + d[2] * l[2] + d[3] * l[3];
                source[v] = Source::Tissue(k as u8);
            }
        });
    }
    // The organs' residual from the rigid map, filled into their lumens.
    let mut residual = vec![V::zeros(); n];
    for v in 0..n {
        if source[v] != Source::Extended {
            residual[v] = target[v] - apply(to_diagnostic, &grid.centre(v));
        }
    }
    for k in 0..organs.len() as u8 {
        let free = |v: usize| interior[v] == k + 1 && source[v] == Source::Extended;
        let solved = harmonic(grid, free, |v| source[v] == Source::Tissue(k), &mut residual);
        for v in solved {
            source[v] = Source::Lumen(k);
        }
    }
    let mut displacement: Vec<V> = (0..n)
        .map(|v| {
            let x = grid.centre(v);
            apply(to_diagnostic, &x) + residual[v] - x
        })
        .collect();
    // Outside the organs: where each voxel's point came from, followed back along the organs'
    // motion, then mapped rigidly to the diagnostic scan. Each organ voxel's material came
    // from its point in the start state: the diagnostic organ moved rigidly into the planning
    // frame.
    let motion: Vec<(V, V)> = (0..n)
        .filter(|&v| source[v] != Source::Extended)
        .map(|v| {
            let x = grid.centre(v);
            (x, apply(&to_planning, &(x + displacement[v])) - x)
        })
        .collect();
    let outside: Vec<usize> = (0..n).filter(|&v| source[v] == Source::Extended).collect();
    let mut points: Vec<V> = outside.iter().map(|&v| grid.centre(v)).collect();
    let steps = follow_back(grid, &motion, cavity, &mut points)?;
    for (&v, p) in outside.iter().zip(&points) {
        displacement[v] = apply(to_diagnostic, p) - grid.centre(v);
    }
    Ok(Field { grid: grid.clone(), displacement, source, steps })
}

/// Calls `hit(voxel, tetrahedron, barycentric weights)` for every voxel centre of `grid`
/// inside one of `tets` at `nodes` (world), tetrahedron by tetrahedron.
fn cover(grid: &Grid, tets: &[[u32; 4]], nodes: &[V], mut hit: impl FnMut(usize, &[u32; 4], [f64; 4])) {
    let to_index = grid.world_to_index();
    let dims = grid.dims;
    for t in tets {
        let c = t.map(|i| nodes[i as usize]);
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
                    let p = grid.world(V::new(i as f64, j as f64, kk as f64));
                    let l = inverse * (p - c[0]);
                    let l0 = 1.0 - l.x - l.y - l.z;
                    if l0 < -1e-9 || l.min() < -1e-9 {
                        continue;
                    }
                    hit(grid.index(i as usize, j as usize, kk as usize), t, [l0, l.x, l.y, l.z]);
                }
            }
        }
    }
}

/// The most steps the organs' motion is cut into for the extension outside them (each moves
/// their material by at most `EXTENSION_SPACING` below this): a bound on the work for a
/// state that went absurdly far, a failed simulation exported with `--allow-failed`.
pub const MAX_STEPS: usize = 64;

/// Moves `points` (planning frame, outside the organs) back to where the organs' motion
/// brought them from. `motion` is, per organ voxel, its centre and the way back to where its
/// material was in the start state; the material moves along that straight line, in steps of
/// at most `EXTENSION_SPACING` (up to `MAX_STEPS`; their number is returned). At each step,
/// the organs as the step finds them (their voxels' material, each on the nearest node of
/// the extension's grid) move by their step, the cavity's wall does not move, and the motion
/// between is harmonic; every point follows it. One harmonic extension of the whole motion
/// would fold behind an organ that moved further than it is wide (the extension falls from
/// the organ's motion to nothing within about its width); composed small steps hardly fold.
/// On `patient1-venezia` (up to 63 mm) 8 steps left 5,164 voxels more than 3 mm outside the
/// simulated vagina-uterus in its warped label, 32 steps (about 2 mm each) 2,885, 64 steps
/// 2,562.
fn follow_back(
    grid: &Grid,
    motion: &[(V, V)],
    cavity: (&[V], &[[u32; 3]]),
    points: &mut [V],
) -> Result<usize, FieldError> {
    let spacing = grid.spacing();
    let step: [usize; 3] = std::array::from_fn(|a| (EXTENSION_SPACING / spacing[a]).round().max(1.0) as usize);
    // Nodes every `step` voxels from the first, reaching the last voxel or past it.
    let dims: [usize; 3] = std::array::from_fn(|a| (grid.dims[a] - 1).div_ceil(step[a]) + 1);
    let scale = Matrix4::new_nonuniform_scaling(&V::new(step[0] as f64, step[1] as f64, step[2] as f64));
    let coarse = Grid { dims, affine: grid.affine * scale };
    let inside = voxelize(&coarse, cavity.0, cavity.1)?.mask();
    let to_index = coarse.world_to_index();
    let farthest = motion.iter().map(|(_, back)| back.norm()).fold(0.0, f64::max);
    let steps = ((farthest / EXTENSION_SPACING).ceil() as usize).clamp(1, MAX_STEPS);
    for s in (1..=steps).rev() {
        let now = s as f64 / steps as f64;
        // Each node the organs' material covers now takes the mean of its steps back.
        let mut values = vec![V::zeros(); coarse.len()];
        let mut count = vec![0u32; coarse.len()];
        for (x, back) in motion {
            let q = apply(&to_index, &(x + back * (1.0 - now))).map(f64::round);
            if (0..3).all(|a| q[a] >= 0.0 && q[a] < dims[a] as f64) {
                let node = coarse.index(q.x as usize, q.y as usize, q.z as usize);
                values[node] += back / steps as f64;
                count[node] += 1;
            }
        }
        for (value, &c) in values.iter_mut().zip(&count) {
            if c > 0 {
                *value /= c as f64;
            }
        }
        harmonic(
            &coarse,
            |node| inside[node] && count[node] == 0,
            |node| count[node] > 0 || !inside[node],
            &mut values,
        );
        for p in points.iter_mut() {
            *p += trilinear(&coarse, &to_index, &values, p);
        }
    }
    Ok(steps)
}

/// `values` on `grid`'s voxel centres, interpolated trilinearly at `p` (world); zero beyond
/// the outermost centres (at the planning grid's edge or a few voxels past it): a point
/// carried past them stops there.
fn trilinear(grid: &Grid, to_index: &Matrix4<f64>, values: &[V], p: &V) -> V {
    let q = apply(to_index, p);
    if !(0..3).all(|a| q[a] >= 0.0 && q[a] <= (grid.dims[a] - 1) as f64) {
        return V::zeros();
    }
    let below: [usize; 3] = std::array::from_fn(|a| (q[a].floor() as usize).min(grid.dims[a].saturating_sub(2)));
    let mut sum = V::zeros();
    for corner in 0..8 {
        let mut weight = 1.0;
        let mut node = [0usize; 3];
        for a in 0..3 {
            let t = q[a] - below[a] as f64;
            let up = corner >> a & 1 == 1;
            node[a] = (below[a] + usize::from(up)).min(grid.dims[a] - 1);
            weight *= if up { t } else { 1.0 - t };
        }
        if weight != 0.0 {
            sum += values[grid.index(node[0], node[1], node[2])] * weight;
        }
    }
    sum
}

/// The discrete Laplace equation for `values` over the voxels of `grid` that `free` takes (6
/// neighbours, weighted by the inverse squared spacing), the voxels `fixed` takes holding
/// theirs; a free voxel's other neighbours take no part (no flux through them: where an
/// organ's wall is thinner than the voxels, its lumen meets the outside between their
/// centres). Harmonic, the solution is the smoothest that meets the fixed values, and where
/// the free voxels are walled in by fixed ones it reproduces an affine field exactly (the
/// no-flux rule does not: it holds the field level across a missing neighbour). A connected
/// piece of free voxels without a fixed neighbour has nothing to follow and is left as it
/// was; the voxels solved are returned.
fn harmonic(grid: &Grid, free: impl Fn(usize) -> bool, fixed: impl Fn(usize) -> bool, values: &mut [V]) -> Vec<usize> {
    let Some((lo, hi)) = grid.bounds_of(&free) else {
        return Vec::new();
    };
    let size: [usize; 3] = std::array::from_fn(|a| hi[a] - lo[a]);
    let in_box = |q: [usize; 3]| (0..3).all(|a| q[a] >= lo[a] && q[a] < hi[a]);
    let boxed = |q: [usize; 3]| (q[0] - lo[0]) + size[0] * ((q[1] - lo[1]) + size[1] * (q[2] - lo[2]));
    let weight = grid.spacing().map(|h| 1.0 / (h * h));
    // The free voxels as unknowns, numbered in the grid's order.
    let mut number = vec![u32::MAX; size[0] * size[1] * size[2]];
    let mut voxels = Vec::new();
    for kk in lo[2]..hi[2] {
        for j in lo[1]..hi[1] {
            for i in lo[0]..hi[0] {
                let v = grid.index(i, j, kk);
                if free(v) {
                    number[boxed([i, j, kk])] = voxels.len() as u32;
                    voxels.push(v);
                }
            }
        }
    }
    let m = voxels.len();
    // Per unknown: its neighbouring unknowns (slots 2a and 2a + 1 on axis a), its diagonal,
    // the fixed neighbours' pull, and whether it has any.
    let mut links = vec![[u32::MAX; 6]; m];
    let mut diagonal = vec![0.0; m];
    let mut pull = vec![V::zeros(); m];
    let mut anchored = vec![false; m];
    for (u, &v) in voxels.iter().enumerate() {
        let ijk = grid.voxel(v);
        for a in 0..3 {
            for (side, c) in
                [ijk[a].checked_sub(1), Some(ijk[a] + 1).filter(|&c| c < grid.dims[a])].into_iter().enumerate()
            {
                let Some(c) = c else { continue };
                let mut q = ijk;
                q[a] = c;
                let w = grid.index(q[0], q[1], q[2]);
                if in_box(q) && number[boxed(q)] != u32::MAX {
                    links[u][2 * a + side] = number[boxed(q)];
                    diagonal[u] += weight[a];
                } else if fixed(w) {
                    diagonal[u] += weight[a];
                    pull[u] += values[w] * weight[a];
                    anchored[u] = true;
                }
            }
        }
    }
    // A piece without a fixed voxel would make the system singular: it drops out, as rows of
    // the identity with nothing to solve.
    let mut seen = vec![false; m];
    let mut held = vec![false; m];
    let mut stack = Vec::new();
    for seed in 0..m {
        if seen[seed] {
            continue;
        }
        seen[seed] = true;
        let mut members = vec![seed];
        stack.push(seed);
        while let Some(u) = stack.pop() {
            for &l in &links[u] {
                if l != u32::MAX && !seen[l as usize] {
                    seen[l as usize] = true;
                    members.push(l as usize);
                    stack.push(l as usize);
                }
            }
        }
        let anchor = members.iter().any(|&u| anchored[u]);
        for u in members {
            held[u] = anchor;
            if !anchor {
                links[u] = [u32::MAX; 6];
                diagonal[u] = 1.0;
            }
        }
    }
    let laplacian = |x: &[f64], y: &mut [f64]| {
        for u in 0..m {
            let mut sum = diagonal[u] * x[u];
            for (slot, &l) in links[u].iter().enumerate() {
                if l != u32::MAX {
                    sum -= weight[slot / 2] * x[l as usize];
                }
            }
            y[u] = sum;
        }
    };
    let solved: [Vec<f64>; 3] = std::array::from_fn(|c| {
        let b: Vec<f64> = pull.iter().map(|p| p[c]).collect();
        conjugate_gradient(&laplacian, &diagonal, &b)
    });
    let mut done = Vec::with_capacity(m);
    for (u, &v) in voxels.iter().enumerate() {
        if held[u] {
            values[v] = V::new(solved[0][u], solved[1][u], solved[2][u]);
            done.push(v);
        }
    }
    done
}

/// `A x = b` for a symmetric positive definite `A` given by its product, preconditioned by
/// its diagonal, to a residual of 1e-10 of `b`'s.
fn conjugate_gradient(product: &dyn Fn(&[f64], &mut [f64]), diagonal: &[f64], b: &[f64]) -> Vec<f64> {
    let m = b.len();
    let dot = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(a, b)| a * b).sum::<f64>();
    let mut x = vec![0.0; m];
    let bound = 1e-10 * dot(b, b).sqrt();
    if bound == 0.0 {
        return x;
    }
    let mut r = b.to_vec();
    let mut z: Vec<f64> = r.iter().zip(diagonal).map(|(r, d)| r / d).collect();
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    let mut q = vec![0.0; m];
    // A lumen's or a step's Laplacian converges long before; the cap only bounds the work of
    // a pathological one, whose last iterate is kept.
    for _ in 0..10_000 {
        product(&p, &mut q);
        let alpha = rz / dot(&p, &q);
        for u in 0..m {
            x[u] += alpha * p[u];
            r[u] -= alpha * q[u];
        }
        if dot(&r, &r).sqrt() <= bound {
            break;
        }
        for u in 0..m {
            z[u] = r[u] / diagonal[u];
        }
        let next = dot(&r, &z);
        let beta = next / rz;
        rz = next;
        for u in 0..m {
            p[u] = z[u] + beta * p[u];
        }
    }
    x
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
    use brachyfit_fem::generate::{block, ellipsoid_surface, spherical_shell};

    #[test]
    fn inside_a_mesh_the_field_is_its_affine_map_and_beyond_the_cavity_the_rigid_one() {
        let mesh = block([10.0, 10.0, 10.0], [4, 4, 4]);
        // The simulation moved the block by an affine map; the scans differ by a shift.
        let a = Matrix3::new(1.1, 0.05, 0.0, -0.02, 0.95, 0.03, 0.0, 0.04, 1.05);
        let b = V::new(2.0, -1.0, 0.5);
        let deformed: Vec<V> = mesh.nodes.iter().map(|y| a * y + b).collect();
        let mut to_diagnostic = Matrix4::identity();
        to_diagnostic[(0, 3)] = -3.0;
        let diagnostic: Vec<V> = mesh.nodes.iter().map(|y| apply(&to_diagnostic, y)).collect();
        let grid = Grid::axis_aligned([40, 36, 30], [1.0, 1.0, 1.5], V::new(-15.0, -15.0, -15.0));
        // A solid block (no lumen) in a ball of a cavity.
        let (centre, radius) = (V::new(5.0, 5.0, 5.0), 14.0);
        let cavity = ellipsoid_surface(centre, V::repeat(radius), 8);
        let f = field(
            &grid,
            &[Mapped { tets: &mesh.tets, deformed: &deformed, diagnostic: &diagnostic }],
            &vec![0; grid.len()],
            (&cavity.0, &cavity.1),
            &to_diagnostic,
        )
        .unwrap();
        let inverse = a.try_inverse().unwrap();
        let mut inside = 0;
        let mut far = 0;
        for v in 0..grid.len() {
            let x = grid.centre(v);
            let u = f.displacement[v];
            if f.source[v] == Source::Tissue(0) {
                inside += 1;
                let expected = apply(&to_diagnostic, &(inverse * (x - b))) - x;
                assert!((u - expected).norm() < 1e-9, "{u} vs {expected}");
            } else {
                assert!(u.iter().all(|c| c.is_finite()));
                // A cell of the extension's grid (2 x 2 x 1.5 mm) beyond the cavity's wall,
                // only the scans' shift is left.
                if (x - centre).norm() > radius + 3.2 {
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
            if f.source[v] == Source::Tissue(0) && (0..3).all(|c| y[c] > 1.0 && y[c] < 9.0) {
                deep += 1;
                assert_eq!(warped.labels[v], 5, "at {x}");
            } else if (0..3).any(|c| y[c] < -15.0 || y[c] > 25.0) {
                outside += 1;
                assert_eq!(warped.labels[v], 0, "at {x}");
            }
        }
        assert!(deep > 200 && outside > 1000, "{deep} deep inside, {outside} far outside");
    }

    #[test]
    fn a_lumen_moves_with_its_walls() {
        // A hollow sphere (lumen radius 12 mm, wall 3 mm) moved 25 mm, further than its lumen
        // is wide, and stretched: far enough that the smooth extension alone would leave the
        // lumen's centre behind, outside the organ.
        let (a, b) = (12.0, 15.0);
        let mesh = spherical_shell(a, b, 8, 2);
        let stretch = Matrix3::new(1.2, 0.05, 0.0, -0.03, 1.1, 0.02, 0.0, 0.04, 1.15);
        let shift = V::new(25.0, 0.0, 0.0);
        let deformed: Vec<V> = mesh.nodes.iter().map(|y| stretch * y + shift).collect();
        let mut to_diagnostic = Matrix4::identity();
        to_diagnostic[(0, 3)] = -3.0;
        let diagnostic: Vec<V> = mesh.nodes.iter().map(|y| apply(&to_diagnostic, y)).collect();
        let grid = Grid::axis_aligned([90, 90, 60], [1.0, 1.0, 1.5], V::new(-33.0, -45.0, -45.0));
        let cavity = ellipsoid_surface(V::new(12.0, 0.0, 0.0), V::repeat(42.0), 8);
        let inverse = stretch.try_inverse().unwrap();
        let before = |v: usize| inverse * (grid.centre(v) - shift);
        // Inside the outer wall, and a far box of "organ" that touches none of its tissue.
        let far = |v: usize| {
            let x = grid.centre(v);
            x.x < -10.0 && x.y < -20.0 && x.z < -20.0 && x.x > -14.0 && x.y > -24.0 && x.z > -24.0
        };
        let interior: Vec<u8> = (0..grid.len()).map(|v| u8::from(before(v).norm() < b - 0.2 || far(v))).collect();
        let f = field(
            &grid,
            &[Mapped { tets: &mesh.tets, deformed: &deformed, diagnostic: &diagnostic }],
            &interior,
            (&cavity.0, &cavity.1),
            &to_diagnostic,
        )
        .unwrap();
        let (tissue, lumen) = f.voxels(0);
        assert!(tissue > 3000 && lumen > 6000, "{tissue} tissue and {lumen} lumen voxels");
        // Walled in by tissue voxels, the harmonic fill of an affine motion is that motion.
        for v in (0..grid.len()).filter(|&v| f.source[v] == Source::Lumen(0)) {
            let x = grid.centre(v);
            let expected = apply(&to_diagnostic, &before(v)) - x;
            assert!((f.displacement[v] - expected).norm() < 1e-6, "{} vs {expected} at {x}", f.displacement[v]);
        }
        let stray = (0..grid.len()).filter(|&v| far(v)).collect::<Vec<_>>();
        assert!(!stray.is_empty());
        for v in stray {
            assert_eq!(f.source[v], Source::Extended);
            assert!(f.displacement[v].iter().all(|c| c.is_finite()));
        }
        // The diagnostic organ (its contour filled, as label maps are drawn), warped: the
        // whole lumen lands in it.
        let dgrid = Grid::axis_aligned([40, 40, 40], [1.0, 1.0, 1.0], V::new(-23.0, -20.0, -20.0));
        let mut labels = LabelMap::new(dgrid.clone());
        for v in 0..dgrid.len() {
            if (dgrid.centre(v) - V::new(-3.0, 0.0, 0.0)).norm() < b {
                labels.labels[v] = 5;
            }
        }
        let warped = warp(&labels, &f);
        let deep: Vec<usize> = (0..grid.len()).filter(|&v| before(v).norm() < a - 0.5).collect();
        assert!(deep.len() > 6000, "{}", deep.len());
        for v in deep {
            assert_eq!(warped.labels[v], 5, "at {}", grid.centre(v));
        }
        // Behind the organ the field does not fold back into it: no point more than 6 mm
        // outside it (two cells of the extension's grid) lands in the diagnostic organ, and the
        // field folds in few voxels.
        let ghost = (0..grid.len()).filter(|&v| before(v).norm() > b + 6.0 && warped.labels[v] == 5).count();
        let folded = f.folded();
        assert!(ghost == 0 && folded < grid.len() / 1000, "{ghost} voxels of a ghost organ, {folded} folded");
    }

    #[test]
    fn a_field_that_folds_is_counted_where_it_folds() {
        let grid = Grid::axis_aligned([10, 8, 6], [1.0, 2.0, 3.0], V::new(-5.0, 0.0, 0.0));
        let field = |u: &dyn Fn(V) -> V| Field {
            grid: grid.clone(),
            displacement: (0..grid.len()).map(|v| u(grid.centre(v))).collect(),
            source: vec![Source::Extended; grid.len()],
            steps: 1,
        };
        // The interior voxels, those with both neighbours on every axis: 8 x 6 x 4.
        assert_eq!(field(&|x| V::new(0.3 * x.y, -0.2 * x.z, 5.0)).folded(), 0);
        // x -> x - 2x turns x over: every interior voxel folds.
        assert_eq!(field(&|x| V::new(-2.0 * x.x, 0.0, 0.0)).folded(), 192);
        // Folded only where x < 0: the map x -> x - 2 min(x, 0) keeps x > 0 and turns x < 0
        // over, and the voxel at x = 0 is counted by its central difference (1 - 1 = 0).
        assert_eq!(field(&|x| V::new(-2.0 * x.x.min(0.0), 0.0, 0.0)).folded(), 4 * 6 * 4 + 6 * 4);
    }
}
