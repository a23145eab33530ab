//! The scene as one energy over one vector of node positions, shared by every solver.
//!
//! Global nodes are the bodies' nodes, then the rigid surfaces' vertices, then the spheres'
//! centres; only body nodes have free components. The energy is elastic + the work of the
//! external loads + contact barrier + lumen-volume augmented Lagrangian (+ inertia, added by
//! the dynamic solvers). The volume term's Hessian is a dense rank one per lumen; it is kept
//! out of the sparse matrix and returned as a vector for a Woodbury update.

use crate::contact::{Constraint, Contact, Surfaces};
use crate::elastic::{Curvature, Elastic, ElasticReport, HessianSink};
use crate::isotropic::{Matrix9, SigmaDerivatives, Svd3};
use crate::mesh::enclosed_volume;
use crate::scene::{Scene, SceneError};
use crate::sparse::{Dofs, Pattern};
use nalgebra::{Matrix3, Vector3};

type V = Vector3<f64>;

/// A lumen whose enclosed volume is prescribed.
pub struct Lumen {
    pub body: usize,
    /// Global node ids, oriented out of the solid (into the cavity).
    pub triangles: Vec<[u32; 3]>,
    pub target: f64,
}

/// The state of a lumen constraint during a solve: `-lambda (V - V*) + rho/2 (V - V*)^2`.
/// `lambda` is the pressure (N/mm^2) that holds the volume.
#[derive(Clone, Copy, Debug, Default)]
pub struct VolumeLoad {
    pub target: f64,
    pub lambda: f64,
    pub rho: f64,
    /// The volume error (mm^3) that counts as met. While a lumen misses its target by more,
    /// Newton need only solve as accurately as the next multiplier update will disturb.
    pub allowed: f64,
}

/// Loads of one increment: a fraction of the external forces and the volume targets.
#[derive(Clone, Debug, Default)]
pub struct Load {
    pub force_scale: f64,
    pub volumes: Vec<VolumeLoad>,
}

/// Inertia of an implicit step: `sum_a m_a / (2 h^2) |x_a - predicted_a|^2`.
pub struct Inertia<'a> {
    pub mass: &'a [f64],
    pub predicted: &'a [V],
    pub h: f64,
}

pub struct System {
    pub node_count: usize,
    pub body_offsets: Vec<usize>,
    pub elastic: Vec<Elastic>,
    pub dofs: Dofs,
    pub start: Vec<V>,
    /// External force per node at full load.
    pub force: Vec<V>,
    pub lumens: Vec<Lumen>,
    pub contact: Contact,
    base_pairs: Vec<(u32, u32)>,
    /// Each nodal-pressure node (global) with the nodes of its patch: the rank-one terms that
    /// the sparse system keeps as extra unknowns.
    pressure_patches: Vec<(u32, Vec<u32>)>,
    /// Lumped mass per node (tonne).
    pub mass: Vec<f64>,
    /// Bounding-box diagonal of the start state (mm): the scale for divergence checks.
    pub size: f64,
}

/// One evaluation at `x`.
pub struct Evaluation {
    pub energy: f64,
    pub gradient: Vec<V>,
    pub constraints: Vec<Constraint>,
    pub elastic: Vec<ElasticReport>,
    /// Current lumen volumes and their gradients (per node).
    pub volumes: Vec<f64>,
    pub volume_gradients: Vec<Vec<V>>,
    /// Largest nodal force of the elastic and external terms: the scale of the residual.
    pub force_scale: f64,
}

impl System {
    pub fn new(scene: &Scene) -> Result<System, SceneError> {
        scene.validate()?;
        let mut start = Vec::new();
        let mut fixed = Vec::new();
        let mut force = Vec::new();
        let mut mass = Vec::new();
        let mut body_offsets = Vec::new();
        let mut elastic = Vec::new();
        let mut surfaces = Surfaces::default();
        let mut lumens = Vec::new();
        let mut base_pairs = Vec::new();
        let mut pressure_patches = Vec::new();
        let mut stiffest: f64 = 0.0;
        let mut area_sum = 0.0;
        let mut area_count = 0usize;
        for (b, body) in scene.bodies.iter().enumerate() {
            let offset = start.len();
            body_offsets.push(offset);
            let e = Elastic::new(&body.mesh, body.material, body.formulation);
            let total: f64 = e.reference.nodal_volume.iter().sum();
            for (a, x) in body.start_positions().iter().enumerate() {
                start.push(*x);
                fixed.push(body.fixed[a] & 0b111);
                let share = e.reference.nodal_volume[a] / total;
                force.push(body.force * share);
                mass.push(e.reference.nodal_volume[a] * body.material.density);
            }
            for (n, f) in &body.point_loads {
                force[offset + *n as usize] += f;
            }
            let mut pairs = Vec::new();
            e.coupled_pairs(&mut pairs);
            base_pairs.extend(pairs.into_iter().map(|(i, j)| (i + offset as u32, j + offset as u32)));
            let o = offset as u32;
            pressure_patches.extend(
                e.pressure_patches().into_iter().map(|(a, nodes)| (a + o, nodes.into_iter().map(|n| n + o).collect())),
            );
            let shift = |t: &[u32; 3]| t.map(|i| i + offset as u32);
            let mut lumen_triangles = Vec::new();
            for s in body.mesh.surfaces() {
                let tris: Vec<[u32; 3]> = s.triangles.iter().map(shift).collect();
                for t in &s.triangles {
                    let [p, q, r] = t.map(|i| body.mesh.nodes[i as usize]);
                    area_sum += (q - p).cross(&(r - p)).norm() / 2.0;
                    area_count += 1;
                }
                if s.is_lumen() {
                    lumen_triangles.extend_from_slice(&tris);
                }
                surfaces.add(&tris, Some(b));
            }
            if let Some(target) = body.lumen_volume {
                lumens.push(Lumen { body: b, triangles: lumen_triangles, target });
            }
            stiffest = stiffest.max(body.material.youngs_modulus);
            elastic.push(e);
        }
        let body_node_count = start.len();
        for r in &scene.rigid {
            let offset = start.len() as u32;
            start.extend_from_slice(&r.vertices);
            fixed.extend(std::iter::repeat_n(0b111, r.vertices.len()));
            force.extend(std::iter::repeat_n(V::zeros(), r.vertices.len()));
            mass.extend(std::iter::repeat_n(0.0, r.vertices.len()));
            let tris: Vec<[u32; 3]> = r.triangles.iter().map(|t| t.map(|i| i + offset)).collect();
            surfaces.add(&tris, None);
        }
        for s in &scene.spheres {
            if s.radius > 0.0 {
                surfaces.spheres.push((start.len() as u32, s.radius));
                start.push(s.center);
                fixed.push(0b111);
                force.push(V::zeros());
                mass.push(0.0);
            }
        }
        for p in &scene.planes {
            let n = p.normal.normalize();
            surfaces.planes.push((n, n.dot(&p.point)));
        }
        let node_count = start.len();
        let deformable: Vec<bool> = (0..node_count).map(|i| i < body_node_count).collect();
        let dhat = scene.contact.distance;
        let mean_area = if area_count > 0 { area_sum / area_count as f64 } else { 1.0 };
        // CHOICE: at half the contact distance the barrier pushes a vertex with about its
        // area times the stiffest modulus, so organs rest at a gap close to the contact distance.
        let kappa = scene.contact.stiffness.unwrap_or(stiffest * mean_area / dhat);
        let contact = Contact::new(surfaces, dhat, kappa, scene.contact.self_contact, deformable, start.clone());
        base_pairs.sort_unstable();
        base_pairs.dedup();
        let (lo, hi) = start.iter().fold((start[0], start[0]), |(lo, hi), x| (lo.inf(x), hi.sup(x)));
        Ok(System {
            node_count,
            body_offsets,
            elastic,
            dofs: Dofs::new(&fixed),
            start,
            force,
            lumens,
            contact,
            base_pairs,
            pressure_patches,
            mass,
            size: (hi - lo).norm().max(1e-9),
        })
    }

    pub fn body_nodes(&self, b: usize) -> std::ops::Range<usize> {
        self.body_offsets[b]..self.body_offsets[b] + self.elastic[b].node_count()
    }

    pub fn pressure_patches(&self) -> &[(u32, Vec<u32>)] {
        &self.pressure_patches
    }

    /// The sparse pattern for the given contact pairs.
    pub fn pattern(&self, constraints: &[Constraint]) -> Pattern {
        Pattern::new(&self.dofs, self.pattern_pairs(constraints), &self.pressure_patches)
    }

    /// Node pairs of the sparse pattern for the given contact pairs, sorted and unique.
    pub fn pattern_pairs(&self, constraints: &[Constraint]) -> Vec<(u32, u32)> {
        if constraints.is_empty() {
            return self.base_pairs.clone();
        }
        let mut pairs = self.base_pairs.clone();
        Contact::node_pairs(constraints, &mut pairs);
        // A pair with a rigid node adds no entry: keeping it out keeps the pattern, and with
        // it the symbolic analysis, unchanged while the organs slide over rigid surfaces
        // (on the study-size scene 41 of 42 analyses were of an identical matrix pattern).
        pairs.retain(|&(a, b)| self.dofs.moves(a as usize) && self.dofs.moves(b as usize));
        pairs.sort_unstable();
        pairs.dedup();
        pairs
    }

    pub fn lumen_volume(&self, lumen: &Lumen, x: &[V]) -> f64 {
        -enclosed_volume(x, &lumen.triangles)
    }

    /// The lumen volume's gradient by node (zero off its wall).
    pub fn lumen_volume_gradient(&self, lumen: &Lumen, x: &[V]) -> Vec<V> {
        let mut gv = vec![V::zeros(); self.node_count];
        for t in &lumen.triangles {
            let [i, j, k] = t.map(|n| n as usize);
            // d(-x_i . (x_j x x_k) / 6)
            gv[i] -= x[j].cross(&x[k]) / 6.0;
            gv[j] -= x[k].cross(&x[i]) / 6.0;
            gv[k] -= x[i].cross(&x[j]) / 6.0;
        }
        gv
    }

    /// The full load at the end of a solve, with the volumes held by the penalty alone (no
    /// multiplier updates, so every Newton solve is a tight one).
    pub fn final_load(&self) -> Load {
        Load {
            force_scale: 1.0,
            volumes: self
                .lumens
                .iter()
                .map(|l| VolumeLoad { target: l.target, lambda: 0.0, rho: 0.0, allowed: f64::INFINITY })
                .collect(),
        }
    }

    /// Energy alone (for line searches); infinite where the barrier forbids `x`.
    pub fn energy(&self, x: &[V], load: &Load, inertia: Option<&Inertia>) -> f64 {
        self.energy_with(x, &self.contact.constraints(x), load, inertia)
    }

    /// Energy alone with the contact pairs at `x` already found.
    pub fn energy_with(&self, x: &[V], constraints: &[Constraint], load: &Load, inertia: Option<&Inertia>) -> f64 {
        let mut e = self.contact.energy(constraints, x);
        if !e.is_finite() {
            return e;
        }
        for (b, el) in self.elastic.iter().enumerate() {
            e += el.evaluate(&x[self.body_nodes(b)], None, None).energy;
        }
        e += self.external_and_volume(x, load, inertia);
        e
    }

    fn external_and_volume(&self, x: &[V], load: &Load, inertia: Option<&Inertia>) -> f64 {
        let mut e = 0.0;
        for (xa, fa) in x.iter().zip(&self.force) {
            e -= load.force_scale * fa.dot(xa);
        }
        for (lumen, vl) in self.lumens.iter().zip(&load.volumes) {
            let c = self.lumen_volume(lumen, x) - vl.target;
            e += -vl.lambda * c + 0.5 * vl.rho * c * c;
        }
        if let Some(inertia) = inertia {
            let s = 0.5 / (inertia.h * inertia.h);
            for a in 0..self.node_count {
                e += s * inertia.mass[a] * (x[a] - inertia.predicted[a]).norm_squared();
            }
        }
        e
    }

    /// Energy, gradient and, given a sink, the Hessian of the sparse part.
    /// `constraints` are the contact pairs at `x` (from `contact.constraints`), found first
    /// because the sparse pattern depends on them.
    pub fn evaluate(
        &self,
        x: &[V],
        constraints: Vec<Constraint>,
        load: &Load,
        inertia: Option<&Inertia>,
        mut hessian: Option<(&mut dyn HessianSink, Curvature)>,
    ) -> Evaluation {
        let curvature = hessian.as_ref().map_or(Curvature::Projected, |h| h.1);
        let mut energy = self.contact.energy(&constraints, x);
        let mut gradient = vec![V::zeros(); self.node_count];
        let mut reports = Vec::with_capacity(self.elastic.len());
        for (b, el) in self.elastic.iter().enumerate() {
            let range = self.body_nodes(b);
            let offset = range.start;
            let sink: Option<(&mut dyn HessianSink, usize, Curvature)> = match hessian {
                Some((ref mut h, c)) => Some((&mut **h, offset, c)),
                None => None,
            };
            let report = el.evaluate(&x[range.clone()], Some(&mut gradient[range]), sink);
            energy += report.energy;
            reports.push(report);
        }
        let mut force_scale = gradient
            .iter()
            .zip(&self.force)
            .map(|(g, f)| g.amax().max(load.force_scale * f.amax()))
            .fold(0.0, f64::max);
        energy += self.external_and_volume(x, load, inertia);
        for (g, f) in gradient.iter_mut().zip(&self.force) {
            *g -= f * load.force_scale;
        }
        if energy.is_finite() {
            self.contact.add_gradient(&constraints, x, &mut gradient);
            if let Some((h, _)) = hessian.as_mut() {
                self.contact.add_hessian(&constraints, x, &mut **h, curvature);
            }
        }
        if let Some(inertia) = inertia {
            let s = 1.0 / (inertia.h * inertia.h);
            for a in 0..self.node_count {
                let m = s * inertia.mass[a];
                let inertial = (x[a] - inertia.predicted[a]) * m;
                // Inertia is a force like the others: it sets the residual's scale too.
                force_scale = force_scale.max(inertial.amax());
                gradient[a] += inertial;
                if let Some((h, _)) = hessian.as_mut() {
                    if m > 0.0 {
                        h.add(a, a, &Matrix3::from_diagonal_element(m));
                    }
                }
            }
        }
        let mut volumes = Vec::new();
        let mut volume_gradients = Vec::new();
        for (lumen, vl) in self.lumens.iter().zip(&load.volumes) {
            let v = self.lumen_volume(lumen, x);
            let c = v - vl.target;
            let gv = self.lumen_volume_gradient(lumen, x);
            let coefficient = vl.rho * c - vl.lambda;
            for (g, d) in gradient.iter_mut().zip(&gv) {
                *g += d * coefficient;
            }
            if let Some((h, _)) = hessian.as_mut() {
                if coefficient != 0.0 {
                    // Any fixed origin splits the volume into triangle shares; the lumen's
                    // centroid keeps each share's curvature small, so projecting it per
                    // triangle discards little.
                    let mut centre = V::zeros();
                    for t in &lumen.triangles {
                        centre += x[t[0] as usize];
                    }
                    centre /= lumen.triangles.len().max(1) as f64;
                    for t in &lumen.triangles {
                        add_volume_curvature(&mut **h, t, x, &centre, coefficient, curvature);
                    }
                }
            }
            volumes.push(v);
            volume_gradients.push(gv);
        }
        Evaluation { energy, gradient, constraints, elastic: reports, volumes, volume_gradients, force_scale }
    }
}

/// `coefficient * d^2 V_t` (made PSD when projected), where
/// `V_t = -(x_i - o) . ((x_j - o) x (x_k - o)) / 6` is a lumen triangle's share of the volume
/// seen from the fixed point `o`: the follower-pressure stiffness. The share is `-det(F) / 6`
/// of `F = [x_i - o, x_j - o, x_k - o]`, so its Hessian has the volume's closed-form
/// eigensystem in the singular values of `F`; projecting it that way costs a 3x3 SVD instead
/// of a 9x9 eigensolve per lumen triangle and iteration.
fn add_volume_curvature(
    sink: &mut dyn HessianSink,
    t: &[u32; 3],
    x: &[V],
    origin: &V,
    coefficient: f64,
    curvature: Curvature,
) {
    let [i, j, k] = t.map(|n| n as usize);
    let exact = || {
        // d^2 (x_i . x_j x x_k) / dx_i dx_j = -[x_k]x, and cyclically.
        let mut h = Matrix9::zeros();
        for (a, b, c) in [(0, 1, k), (1, 2, i), (2, 0, j)] {
            let m = -(x[c] - origin).cross_matrix() * (-coefficient / 6.0);
            h.fixed_view_mut::<3, 3>(3 * a, 3 * b).copy_from(&m);
            h.fixed_view_mut::<3, 3>(3 * b, 3 * a).copy_from(&m.transpose());
        }
        h
    };
    let projected = || {
        let f = Matrix3::from_columns(&[x[i] - origin, x[j] - origin, x[k] - origin]);
        let svd = Svd3::new(&f);
        let mut share = SigmaDerivatives::default();
        share.add_scaled(-coefficient / 6.0, &SigmaDerivatives::volume(&svd.sigma));
        share.hessian_f(&svd, true)
    };
    let (p, second) = match curvature {
        Curvature::Exact => (exact(), None),
        Curvature::Projected => (projected(), None),
        Curvature::Both => (exact(), Some(projected())),
    };
    let nodes = [i, j, k];
    for a in 0..3 {
        for b in 0..3 {
            if nodes[a] < nodes[b] || a == b {
                let block = p.fixed_view::<3, 3>(3 * a, 3 * b).into_owned();
                let projected = second.map(|q| q.fixed_view::<3, 3>(3 * a, 3 * b).into_owned());
                sink.add_both(nodes[a], nodes[b], &block, projected.as_ref());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::SymmetricEigen;

    /// A dense 9x9 over nodes 0..3, mirrored from the upper blocks a sink receives.
    struct Dense(Matrix9);

    impl HessianSink for Dense {
        fn add(&mut self, a: usize, b: usize, m: &Matrix3<f64>) {
            let mut view = self.0.fixed_view_mut::<3, 3>(3 * a, 3 * b);
            view += m;
            if a != b {
                let mut view = self.0.fixed_view_mut::<3, 3>(3 * b, 3 * a);
                view += m.transpose();
            }
        }
    }

    fn curvature_of(x: &[V], origin: &V, coefficient: f64, curvature: Curvature) -> Matrix9 {
        let mut sink = Dense(Matrix9::zeros());
        add_volume_curvature(&mut sink, &[0, 1, 2], x, origin, coefficient, curvature);
        sink.0
    }

    #[test]
    fn both_curvatures_in_one_pass_equal_each_assembled_alone() {
        // Elastic, contact and follower-pressure terms, at a state a few iterations into the
        // study-size scene's solve, where the organs touch the rod and each other.
        let scene = crate::generate::study_scene(0.1, crate::generate::Applicator::Rod);
        let system = System::new(&scene).unwrap();
        let mut options = crate::statics::StaticOptions::default();
        options.newton.max_iterations = 8;
        options.max_bisections = 0;
        let x = crate::statics::solve_system(&system, &options).positions;
        let constraints = system.contact.constraints(&x);
        assert!(!constraints.is_empty(), "no contact to check");
        let mut load = system.final_load();
        for v in &mut load.volumes {
            v.rho = 0.3;
            v.lambda = 0.02;
        }
        let pattern = system.pattern(&constraints);
        let assemble = |matrix: &mut crate::sparse::Matrix, curvature| {
            system.evaluate(&x, constraints.clone(), &load, None, Some((matrix, curvature)));
        };
        let mut both = crate::sparse::Matrix::with_projected(&system.dofs, &pattern);
        assemble(&mut both, Curvature::Both);
        let mut exact = crate::sparse::Matrix::new(&system.dofs, &pattern);
        assemble(&mut exact, Curvature::Exact);
        let mut projected = crate::sparse::Matrix::new(&system.dofs, &pattern);
        assemble(&mut projected, Curvature::Projected);
        assert_eq!(both.missed + exact.missed + projected.missed, 0);
        assert!(both.values == exact.values, "exact values differ");
        assert!(both.projected.as_ref() == Some(&projected.values), "projected values differ");
        assert!(exact.values != projected.values, "the two curvatures should differ here");
    }

    #[test]
    fn projected_volume_curvature_is_the_psd_part_of_the_exact_one() {
        let origin = V::new(0.3, -0.2, 0.1);
        let triangles = [
            [V::new(1.0, 0.1, 0.0), V::new(0.0, 1.2, 0.2), V::new(0.1, 0.0, 0.9)],
            // Nearly in the plane of the origin: one singular value close to zero.
            [V::new(1.3, -0.2, 0.1), V::new(-0.7, 0.8, 0.1), V::new(0.3, -1.2, 0.1001)],
            // Reversed orientation: a negative determinant.
            [V::new(0.0, 1.2, 0.2), V::new(1.0, 0.1, 0.0), V::new(0.1, 0.0, 0.9)],
        ];
        for x in &triangles {
            for coefficient in [-2.5, 0.7] {
                let exact = curvature_of(x, &origin, coefficient, Curvature::Exact);
                let eig = SymmetricEigen::new(exact);
                let mut reference = Matrix9::zeros();
                for (l, v) in eig.eigenvalues.iter().zip(eig.eigenvectors.column_iter()) {
                    reference += v * v.transpose() * l.max(0.0);
                }
                let projected = curvature_of(x, &origin, coefficient, Curvature::Projected);
                let error = (projected - reference).norm() / reference.norm();
                assert!(error < 1e-12, "relative error {error:e}");
            }
        }
    }
}
