//! The elastic energy of one body, its gradient and its Hessian (exact, or PSD-projected per
//! element).
//!
//! With the nodal-pressure formulation the volumetric energy is `sum_a V_a U(J_a)`, where
//! `J_a` averages the volume ratios of the tetrahedra around node `a`. Its Hessian couples
//! every pair of nodes that share a neighbour (a two-ring stencil): the price of a linear
//! tetrahedron that does not lock at `nu = 0.45`. The indefinite part (`U'(J) d^2 J`) is
//! folded into each element's isotropic Hessian before projection; the nodal part
//! `V_a U'' g_a g_a^T` is PSD already, and goes to the sink as one rank-one term per node
//! (`HessianSink::add_rank_one`), which the sparse system keeps one ring wide.

use crate::isotropic::{SigmaDerivatives, Svd3, Vector9, cofactor};
use crate::material::{Formulation, Material};
use crate::mesh::{Reference, TetMesh};
use nalgebra::{Matrix3, SMatrix, Vector3};

pub type Matrix12 = SMatrix<f64, 12, 12>;

/// Elements whose stiffness is computed before it is summed: enough for two threads
/// (`parallel`), and at 1.2 MB with both Hessians, about what a core's cache holds.
const STIFFNESS_CHUNK: usize = 512;

/// Receives symmetric Hessian blocks: `add(a, b, m)` for `a != b` stands for both `(a, b)`
/// and `(b, a) = m^T`; `add(a, a, m)` for a diagonal block.
pub trait HessianSink {
    fn add(&mut self, a: usize, b: usize, m: &Matrix3<f64>);

    /// A block and, from a `Curvature::Both` evaluation, its projection (`None`: the same
    /// block): sinks that keep both Hessians take each, the others the first.
    fn add_both(&mut self, a: usize, b: usize, exact: &Matrix3<f64>, projected: Option<&Matrix3<f64>>) {
        let _ = projected;
        self.add(a, b, exact);
    }

    /// `weight g g^T`, with `g` given by node in increasing order; `key` names the term (the
    /// node whose pressure it is), for sinks that keep such terms apart.
    fn add_rank_one(&mut self, key: usize, vector: &[(usize, Vector3<f64>)], weight: f64) {
        let _ = key;
        outer_product(self, vector, weight);
    }
}

/// `weight g g^T` block by block, for `g` sorted by node.
pub fn outer_product<S: HessianSink + ?Sized>(sink: &mut S, vector: &[(usize, Vector3<f64>)], weight: f64) {
    for (i, (na, ga)) in vector.iter().enumerate() {
        for (nb, gb) in &vector[i..] {
            sink.add(*na, *nb, &(ga * gb.transpose() * weight));
        }
    }
}

/// Which second derivatives an evaluation assembles.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Curvature {
    /// Each element's and each contact pair's Hessian made positive semi-definite on its own:
    /// always factorable, and the safe choice far from equilibrium. Near it the discarded
    /// negative parts (compressed elements, contact forces turning with the surfaces) leave
    /// Newton converging only linearly.
    Projected,
    /// The true Hessian: positive semi-definite at a stable equilibrium, so it factors there
    /// and Newton converges quadratically.
    Exact,
    /// Both in one pass (`HessianSink::add_both`): where the exact Hessian proves indefinite,
    /// the trust region needs the projected one as well, and a second evaluation for it
    /// repeated the kinematics, the SVDs and every search for a matrix entry.
    Both,
}

pub struct Elastic {
    pub material: Material,
    pub formulation: Formulation,
    pub reference: Reference,
    tets: Vec<[u32; 4]>,
    /// Tetrahedra around each node (CSR).
    node_tets_start: Vec<usize>,
    node_tets: Vec<u32>,
}

/// What an evaluation produced besides the energy.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ElasticReport {
    pub energy: f64,
    pub inverted: usize,
    pub min_volume_ratio: f64,
}

impl Elastic {
    pub fn new(mesh: &TetMesh, material: Material, formulation: Formulation) -> Elastic {
        let reference = mesh.reference();
        let mut count = vec![0usize; mesh.nodes.len() + 1];
        for tet in &mesh.tets {
            for &n in tet {
                count[n as usize + 1] += 1;
            }
        }
        for i in 0..mesh.nodes.len() {
            count[i + 1] += count[i];
        }
        let mut fill = count.clone();
        let mut node_tets = vec![0u32; count[mesh.nodes.len()]];
        for (t, tet) in mesh.tets.iter().enumerate() {
            for &n in tet {
                node_tets[fill[n as usize]] = t as u32;
                fill[n as usize] += 1;
            }
        }
        Elastic { material, formulation, reference, tets: mesh.tets.clone(), node_tets_start: count, node_tets }
    }

    pub fn tets(&self) -> &[[u32; 4]] {
        &self.tets
    }

    pub fn node_count(&self) -> usize {
        self.reference.nodal_volume.len()
    }

    fn tets_of(&self, node: usize) -> &[u32] {
        &self.node_tets[self.node_tets_start[node]..self.node_tets_start[node + 1]]
    }

    /// Pairs of local nodes `(a, b)`, `a <= b`, that the element Hessians couple (one ring);
    /// the nodal-pressure terms couple each node's patch through `pressure_patches`.
    pub fn coupled_pairs(&self, out: &mut Vec<(u32, u32)>) {
        for tet in &self.tets {
            let mut nodes = *tet;
            nodes.sort_unstable();
            for (i, &a) in nodes.iter().enumerate() {
                for &b in &nodes[i..] {
                    out.push((a, b));
                }
            }
        }
    }

    /// For the nodal-pressure formulation, each node with the nodes of its patch (whose
    /// positions its averaged `J` depends on), sorted; empty otherwise.
    pub fn pressure_patches(&self) -> Vec<(u32, Vec<u32>)> {
        if self.formulation != Formulation::NodalPressure {
            return Vec::new();
        }
        (0..self.node_count())
            .map(|a| {
                let mut nodes: Vec<u32> = self.tets_of(a).iter().flat_map(|&t| self.tets[t as usize]).collect();
                nodes.sort_unstable();
                nodes.dedup();
                (a as u32, nodes)
            })
            .collect()
    }

    fn deformation_gradient(&self, t: usize, x: &[Vector3<f64>]) -> Matrix3<f64> {
        let [a, b, c, d] = self.tets[t].map(|n| x[n as usize]);
        Matrix3::from_columns(&[b - a, c - a, d - a]) * self.reference.dm_inv[t]
    }

    /// Gradients of the linear shape functions of tetrahedron `t` (reference configuration).
    fn shape_gradients(&self, t: usize) -> [Vector3<f64>; 4] {
        let m = &self.reference.dm_inv[t];
        let g1 = m.row(0).transpose();
        let g2 = m.row(1).transpose();
        let g3 = m.row(2).transpose();
        [-(g1 + g2 + g3), g1, g2, g3]
    }

    /// Energy; adds the gradient to `gradient` (indexed by local node) and the Hessian to
    /// `hessian` (with node indices offset by `offset`) when they are given.
    pub fn evaluate(
        &self,
        x: &[Vector3<f64>],
        mut gradient: Option<&mut [Vector3<f64>]>,
        mut hessian: Option<(&mut dyn HessianSink, usize, Curvature)>,
    ) -> ElasticReport {
        let m = &self.material;
        let r = &self.reference;
        let tet_count = self.tets.len();
        // The SVD serves the Hessian only: energies and forces come from `F` itself, so the
        // line search's energy-only evaluations skip it (3x3 SVDs were an eighth of the solve).
        let with_hessian = hessian.is_some();
        let kinematics: Vec<(Matrix3<f64>, f64, Option<Svd3>)> = crate::parallel::map(tet_count, |t| {
            let f = self.deformation_gradient(t, x);
            (f, f.determinant(), with_hessian.then(|| Svd3::new(&f)))
        });
        let mut report = ElasticReport { min_volume_ratio: f64::INFINITY, ..Default::default() };
        for &(_, j, _) in &kinematics {
            if j <= 0.0 {
                report.inverted += 1;
            }
            report.min_volume_ratio = report.min_volume_ratio.min(j);
        }
        // Per-element coefficient of `J_e` in the volumetric energy's first derivative, and
        // of the volumetric energy itself when it is element-wise.
        let mut pressure = vec![0.0; tet_count];
        let mut nodal_j = Vec::new();
        match self.formulation {
            Formulation::Standard => {
                for t in 0..tet_count {
                    let (u, du, _) = m.volumetric(kinematics[t].1);
                    report.energy += r.volume[t] * u;
                    pressure[t] = du;
                }
            }
            Formulation::NodalPressure => {
                nodal_j = (0..self.node_count())
                    .map(|a| {
                        let sum: f64 =
                            self.tets_of(a).iter().map(|&t| r.volume[t as usize] * kinematics[t as usize].1).sum();
                        sum / (4.0 * r.nodal_volume[a])
                    })
                    .collect();
                for (a, &j) in nodal_j.iter().enumerate() {
                    report.energy += r.nodal_volume[a] * m.volumetric(j).0;
                }
                for t in 0..tet_count {
                    pressure[t] = self.tets[t].iter().map(|&n| m.volumetric(nodal_j[n as usize]).1).sum::<f64>() / 4.0;
                }
            }
        }
        if m.inversion_barrier > 0.0 {
            for t in 0..tet_count {
                let (b, db, _) = m.barrier(kinematics[t].1);
                report.energy += r.volume[t] * b;
                pressure[t] += db;
            }
        }
        let with_gradient = gradient.is_some();
        // Each element's terms on the threads; their sums below, in element order.
        let terms: Vec<(f64, Matrix3<f64>)> = crate::parallel::map(tet_count, |t| {
            let (f, _, svd) = &kinematics[t];
            let (psi, p_dev) = m.deviatoric_stress(f, svd.as_ref());
            let p = if with_gradient { (p_dev + cofactor(f) * pressure[t]) * r.volume[t] } else { Matrix3::zeros() };
            (psi, p)
        });
        // Each element's exact stiffness, and its projection where both are asked for, a
        // chunk at a time: the whole body's matrices (2.3 KB an element with both) made a
        // vector of 14 MB at the study's size that was written and read back every iteration.
        let curvature = hessian.as_ref().map(|h| h.2);
        let stiffness = |t: usize, curvature: Curvature| {
            let (_, j, svd) = &kinematics[t];
            let svd = svd.as_ref().expect("an evaluation with a Hessian has the SVDs");
            let volume = SigmaDerivatives::volume(&svd.sigma);
            let mut d = m.deviatoric(&svd.sigma);
            d.add_scaled(pressure[t], &volume);
            let mut curvature_j = m.barrier(*j).2;
            if self.formulation == Formulation::Standard {
                curvature_j += m.volumetric(volume.psi).2;
            }
            d.hessian += curvature_j * volume.gradient * volume.gradient.transpose();
            let g = self.shape_gradients(t);
            let h = d.hessian_f(svd, curvature == Curvature::Projected) * r.volume[t];
            let projected = (curvature == Curvature::Both).then(|| expand(&(d.hessian_f(svd, true) * r.volume[t]), &g));
            (expand(&h, &g), projected)
        };
        for start in (0..tet_count).step_by(STIFFNESS_CHUNK) {
            let end = (start + STIFFNESS_CHUNK).min(tet_count);
            let chunk: Vec<(Matrix12, Option<Matrix12>)> = match curvature {
                Some(c) => crate::parallel::map(end - start, |k| stiffness(start + k, c)),
                None => Vec::new(),
            };
            for t in start..end {
                let (psi, p) = &terms[t];
                report.energy += r.volume[t] * psi;
                let g = self.shape_gradients(t);
                let nodes = self.tets[t];
                if let Some(grad) = gradient.as_deref_mut() {
                    for k in 0..4 {
                        grad[nodes[k] as usize] += p * g[k];
                    }
                }
                if let (Some((sink, offset, _)), Some((k12, projected))) = (hessian.as_mut(), chunk.get(t - start)) {
                    add_element(&mut **sink, nodes.map(|n| n as usize + *offset), k12, projected.as_ref());
                }
            }
        }
        if let (Formulation::NodalPressure, Some((sink, offset, _))) = (self.formulation, hessian.as_mut()) {
            let cofactors: Vec<Matrix3<f64>> = kinematics
                .iter()
                .filter_map(|k| k.2.as_ref())
                .map(|s| s.compose(&SigmaDerivatives::volume(&s.sigma).gradient))
                .collect();
            let mut patch: Vec<(u32, Vector3<f64>)> = Vec::new();
            for a in 0..self.node_count() {
                // g_a = dJ_a/dx over the nodes of a's patch.
                patch.clear();
                let weight = 1.0 / (4.0 * r.nodal_volume[a]);
                for &t in self.tets_of(a) {
                    let t = t as usize;
                    let g = self.shape_gradients(t);
                    let scale = r.volume[t] * weight;
                    for k in 0..4 {
                        let v = cofactors[t] * g[k] * scale;
                        let n = self.tets[t][k];
                        match patch.iter_mut().find(|(m, _)| *m == n) {
                            Some((_, acc)) => *acc += v,
                            None => patch.push((n, v)),
                        }
                    }
                }
                patch.sort_unstable_by_key(|(n, _)| *n);
                let c = r.nodal_volume[a] * m.volumetric(nodal_j[a]).2;
                let vector: Vec<(usize, Vector3<f64>)> =
                    patch.iter().map(|(n, g)| (*n as usize + *offset, *g)).collect();
                sink.add_rank_one(a + *offset, &vector, c);
            }
        }
        report
    }
}

/// An element's 12x12 stiffness (and its projection) to `sink`, block by block: the upper
/// blocks by global node, each once.
fn add_element(sink: &mut dyn HessianSink, nodes: [usize; 4], k12: &Matrix12, projected: Option<&Matrix12>) {
    for a in 0..4 {
        for b in 0..4 {
            if nodes[a] <= nodes[b] {
                let block = k12.fixed_view::<3, 3>(3 * a, 3 * b).into_owned();
                let second = projected.map(|p| p.fixed_view::<3, 3>(3 * a, 3 * b).into_owned());
                sink.add_both(nodes[a], nodes[b], &block, second.as_ref());
            }
        }
    }
}

/// `D^T H D` for `F = sum_a x_a g_a^T`, with `vec(F)` column-major: `dF_ij/dx_ai = g_a,j`.
fn expand(h: &SMatrix<f64, 9, 9>, g: &[Vector3<f64>; 4]) -> Matrix12 {
    // HD: 9x12, column (a, i) = sum_j H[:, i + 3j] g_a,j.
    let mut hd = SMatrix::<f64, 9, 12>::zeros();
    for a in 0..4 {
        for i in 0..3 {
            let mut col = Vector9::zeros();
            for j in 0..3 {
                col += h.column(i + 3 * j) * g[a][j];
            }
            hd.set_column(3 * a + i, &col);
        }
    }
    let mut k = Matrix12::zeros();
    for a in 0..4 {
        for i in 0..3 {
            for j in 0..3 {
                let row = hd.row(i + 3 * j) * g[a][j];
                let mut target = k.row_mut(3 * a + i);
                target += row;
            }
        }
    }
    k
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generate;
    use crate::material::Model;
    use std::collections::BTreeMap;

    /// A dense sink for checking the Hessian against finite differences.
    struct Dense(BTreeMap<(usize, usize), Matrix3<f64>>);

    impl HessianSink for Dense {
        fn add(&mut self, a: usize, b: usize, m: &Matrix3<f64>) {
            *self.0.entry((a, b)).or_insert_with(Matrix3::zeros) += m;
        }
    }

    fn perturbed(mesh: &TetMesh, amount: f64) -> Vec<Vector3<f64>> {
        mesh.nodes
            .iter()
            .enumerate()
            .map(|(i, x)| {
                let s = (i as f64 * 1.618).sin();
                x + Vector3::new(0.1 * x.y + s, -0.05 * x.z + 0.5 * s * s, 0.08 * x.x - s) * amount
            })
            .collect()
    }

    #[test]
    fn gradient_and_hessian_match_finite_differences() {
        let mesh = generate::block([2.0, 1.5, 1.0], [2, 2, 1]);
        for formulation in [Formulation::Standard, Formulation::NodalPressure] {
            for (model, barrier) in [(Model::Corotational, 0.0), (Model::NeoHookean, 0.0), (Model::Corotational, 0.99)]
            {
                // The barrier's volume ratio is set where the perturbed elements are, so
                // that its terms are checked too.
                let material = Material { inversion_barrier: barrier, ..Material::new(model, 10.0, 0.45) };
                let e = Elastic::new(&mesh, material, formulation);
                let x = perturbed(&mesh, 0.02);
                if barrier > 0.0 {
                    let r = e.evaluate(&x, None, None);
                    assert!(r.min_volume_ratio < barrier, "{}", r.min_volume_ratio);
                }
                let mut grad = vec![Vector3::zeros(); x.len()];
                let mut dense = Dense(BTreeMap::new());
                e.evaluate(&x, Some(&mut grad), Some((&mut dense, 0, Curvature::Exact)));
                let h = 1e-7;
                for n in 0..x.len() {
                    for c in 0..3 {
                        let (mut xp, mut xm) = (x.clone(), x.clone());
                        xp[n][c] += h;
                        xm[n][c] -= h;
                        let fd = (e.evaluate(&xp, None, None).energy - e.evaluate(&xm, None, None).energy) / (2.0 * h);
                        assert!(
                            (fd - grad[n][c]).abs() < 1e-6 * (1.0 + grad[n][c].abs()),
                            "{model:?} {formulation:?} grad"
                        );
                        let (mut gp, mut gm) = (vec![Vector3::zeros(); x.len()], vec![Vector3::zeros(); x.len()]);
                        e.evaluate(&xp, Some(&mut gp), None);
                        e.evaluate(&xm, Some(&mut gm), None);
                        for m in 0..x.len() {
                            let column = (gp[m] - gm[m]) / (2.0 * h);
                            let block = if m <= n {
                                dense.0.get(&(m, n)).map(|b| b.column(c).into_owned())
                            } else {
                                dense.0.get(&(n, m)).map(|b| b.row(c).transpose())
                            };
                            let block = block.unwrap_or_else(Vector3::zeros);
                            assert!(
                                (column - block).norm() < 1e-4 * (1.0 + column.norm()),
                                "{model:?} {formulation:?} hessian {m},{n}: {column} vs {block}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn the_inversion_barrier_grows_without_bound_as_an_element_flattens() {
        let mesh = generate::block([1.0, 1.0, 1.0], [1, 1, 1]);
        let material = Material { inversion_barrier: 0.2, ..Material::new(Model::Corotational, 1.0, 0.45) };
        let e = Elastic::new(&mesh, material, Formulation::Standard);
        let plain = Elastic::new(&mesh, Material::new(Model::Corotational, 1.0, 0.45), Formulation::Standard);
        let energy = |e: &Elastic, s: f64| -> f64 {
            let x: Vec<Vector3<f64>> = mesh.nodes.iter().map(|p| Vector3::new(p.x, p.y, p.z * s)).collect();
            e.evaluate(&x, None, None).energy
        };
        let squashed = |s: f64| energy(&e, s);
        let plain_squashed = |s: f64| energy(&plain, s);
        // Above the threshold the barrier adds nothing; below it, ever more; at and past
        // zero volume the state is refused.
        assert_eq!(squashed(0.5), plain_squashed(0.5));
        let (a, b, c) = (squashed(0.1) - plain_squashed(0.1), squashed(1e-3) - plain_squashed(1e-3), squashed(1e-6));
        assert!(a > 0.0 && b > 10.0 * a && c > b, "{a} {b} {c}");
        assert_eq!(squashed(0.0), f64::INFINITY);
        assert_eq!(squashed(-0.1), f64::INFINITY);
    }

    #[test]
    fn nodal_pressure_energy_is_softer_than_plain_p1_in_volume() {
        // Jensen: averaging J over nodes can only lower the volumetric energy.
        let mesh = generate::spherical_shell(5.0, 8.0, 4, 2);
        let x = perturbed(&mesh, 0.05);
        let m = Material::new(Model::NeoHookean, 1.0, 0.45);
        let plain = Elastic::new(&mesh, m, Formulation::Standard).evaluate(&x, None, None).energy;
        let nodal = Elastic::new(&mesh, m, Formulation::NodalPressure).evaluate(&x, None, None).energy;
        assert!(nodal < plain && nodal > 0.0, "{nodal} {plain}");
    }
}
