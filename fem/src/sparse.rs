//! The sparse symmetric system of the free degrees of freedom and its factorisation.
//!
//! The pattern is built from the pairs of nodes that interact (mesh stencil plus the contact
//! pairs of the moment); its symbolic factorisation (ordering, elimination tree) is kept for
//! as long as the pattern does not change, so a Newton iteration pays only the numeric part.
//! Fixed components never enter the matrix.
//!
//! Rank-one terms `c g g^T` whose vector `g` spans a node's whole patch (the nodal-pressure
//! element's volumetric stiffness) would couple every pair of nodes two rings apart. They
//! enter instead as one extra unknown each, `q = c g^T u`, in the quasi-definite system
//! `[K, c g; c g^T, -c] [u; q] = [b; 0]`, whose `u` solves `(K + c g g^T) u = b` exactly. On
//! the study-size scene that keeps the stencil one ring wide: 2.7 times less fill and a
//! numeric factorisation five times faster than the two-ring matrix. The factorisation is
//! `L D L^T`; `K + sum c g g^T` is positive definite exactly when `D` has one negative entry
//! per extra unknown and no zero (Sylvester's law of inertia), which is the test that stands
//! in for Cholesky's failure on an indefinite matrix.

use crate::elastic::{HessianSink, outer_product};
use dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::ldlt::factor::LdltRegularization;
use faer::perm::PermRef;
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LdltRef, SymbolicCholesky, SymbolicCholeskyRaw, SymmetricOrdering,
    factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Side};
use nalgebra::{Matrix3, Vector3};
use std::sync::Arc;

const FIXED: u32 = u32::MAX;

/// Numbering of the free components: node `n`, component `c` is `3 n + c` in the global
/// vector and `index[3 n + c]` in the system (or fixed).
#[derive(Clone, Debug)]
pub struct Dofs {
    index: Vec<u32>,
    free: usize,
}

impl Dofs {
    /// `fixed[n]` has bit `c` set when component `c` of node `n` is fixed.
    pub fn new(fixed: &[u8]) -> Dofs {
        let mut index = Vec::with_capacity(3 * fixed.len());
        let mut free = 0;
        for &mask in fixed {
            for c in 0..3 {
                if mask & (1 << c) != 0 {
                    index.push(FIXED);
                } else {
                    index.push(free as u32);
                    free += 1;
                }
            }
        }
        Dofs { index, free }
    }

    pub fn free(&self) -> usize {
        self.free
    }

    pub fn get(&self, node: usize, component: usize) -> Option<usize> {
        let i = self.index[3 * node + component];
        (i != FIXED).then_some(i as usize)
    }

    pub fn is_free(&self, global: usize) -> bool {
        self.index[global] != FIXED
    }

    /// Whether any component of `node` is free.
    pub fn moves(&self, node: usize) -> bool {
        self.index[3 * node..3 * node + 3].iter().any(|&i| i != FIXED)
    }
}

/// Upper-triangular CSC pattern of the free components, then of the extra unknowns of the
/// rank-one terms.
#[derive(Debug)]
pub struct Pattern {
    node_pairs: Vec<(u32, u32)>,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    /// Position of each displacement unknown's diagonal entry.
    diagonal: Vec<usize>,
    /// The extra unknown of each node's rank-one term (`FIXED` for none).
    extra_of: Vec<u32>,
    free: usize,
}

impl Pattern {
    /// `node_pairs` must be sorted, deduplicated and hold `a <= b`; the diagonal is implied.
    /// `extra` lists, per node with a rank-one term, the nodes its vector spans.
    pub fn new(dofs: &Dofs, node_pairs: Vec<(u32, u32)>, extra: &[(u32, Vec<u32>)]) -> Pattern {
        let free = dofs.free();
        let n = free + extra.len();
        let mut columns: Vec<Vec<usize>> = vec![Vec::new(); n];
        for (c, column) in columns.iter_mut().enumerate() {
            column.push(c);
        }
        let own = (0..dofs.index.len() as u32 / 3).map(|a| (a, a));
        for (a, b) in node_pairs.iter().copied().chain(own) {
            for i in 0..3 {
                for j in 0..3 {
                    if let (Some(r), Some(c)) = (dofs.get(a as usize, i), dofs.get(b as usize, j)) {
                        if r != c {
                            columns[r.max(c)].push(r.min(c));
                        }
                    }
                }
            }
        }
        let mut extra_of = vec![FIXED; dofs.index.len() / 3];
        for (k, (key, span)) in extra.iter().enumerate() {
            extra_of[*key as usize] = (free + k) as u32;
            for &b in span {
                for i in 0..3 {
                    if let Some(r) = dofs.get(b as usize, i) {
                        columns[free + k].push(r);
                    }
                }
            }
        }
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        let mut diagonal = Vec::with_capacity(free);
        col_ptr.push(0);
        for (c, mut rows) in columns.into_iter().enumerate() {
            rows.sort_unstable();
            rows.dedup();
            row_idx.extend_from_slice(&rows);
            if c < free {
                diagonal.push(row_idx.len() - 1);
            }
            col_ptr.push(row_idx.len());
        }
        Pattern { node_pairs, col_ptr, row_idx, diagonal, extra_of, free }
    }

    pub fn node_pairs(&self) -> &[(u32, u32)] {
        &self.node_pairs
    }

    pub fn nonzeros(&self) -> usize {
        self.row_idx.len()
    }

    fn dimension(&self) -> usize {
        self.col_ptr.len() - 1
    }

    fn extras(&self) -> usize {
        self.dimension() - self.free
    }

    fn position(&self, row: usize, col: usize) -> Option<usize> {
        let (start, end) = (self.col_ptr[col], self.col_ptr[col + 1]);
        self.row_idx[start..end].binary_search(&row).ok().map(|k| start + k)
    }

    fn symbolic(&self) -> SymbolicSparseColMatRef<'_, usize> {
        let n = self.dimension();
        SymbolicSparseColMatRef::new_checked(n, n, &self.col_ptr, None, &self.row_idx)
    }
}

/// A symmetric matrix on a pattern; receives Hessian blocks by node.
pub struct Matrix<'a> {
    pub dofs: &'a Dofs,
    pub pattern: &'a Pattern,
    pub values: Vec<f64>,
    /// The projected Hessian beside the exact one in `values`, for `Curvature::Both`.
    pub projected: Option<Vec<f64>>,
    /// Blocks that fell outside the pattern: a bug in whoever declared the pattern.
    pub missed: usize,
}

impl<'a> Matrix<'a> {
    pub fn new(dofs: &'a Dofs, pattern: &'a Pattern) -> Matrix<'a> {
        Matrix { dofs, pattern, values: vec![0.0; pattern.nonzeros()], projected: None, missed: 0 }
    }

    /// A matrix that also keeps the projected Hessian of a `Curvature::Both` evaluation.
    pub fn with_projected(dofs: &'a Dofs, pattern: &'a Pattern) -> Matrix<'a> {
        Matrix { projected: Some(vec![0.0; pattern.nonzeros()]), ..Matrix::new(dofs, pattern) }
    }

    /// `y = A x` over the free components, with the rank-one terms' unknowns eliminated:
    /// `(K + sum c g g^T) x`.
    pub fn multiply(&self, x: &[f64], y: &mut [f64]) {
        let p = self.pattern;
        let free = p.free;
        y.iter_mut().for_each(|v| *v = 0.0);
        let mut extra = vec![0.0; p.extras()];
        for c in 0..p.dimension() {
            for k in p.col_ptr[c]..p.col_ptr[c + 1] {
                let r = p.row_idx[k];
                if c < free {
                    y[r] += self.values[k] * x[c];
                    if r != c {
                        y[c] += self.values[k] * x[r];
                    }
                } else if r < free {
                    extra[c - free] += self.values[k] * x[r];
                } else {
                    // q = (c g)^T x / c: the diagonal holds -c.
                    extra[c - free] /= -self.values[k];
                }
            }
        }
        for c in free..p.dimension() {
            for k in p.col_ptr[c]..p.col_ptr[c + 1] {
                let r = p.row_idx[k];
                if r < free {
                    y[r] += self.values[k] * extra[c - free];
                }
            }
        }
    }

    fn add_entry(&mut self, row: usize, col: usize, value: f64) {
        match self.pattern.position(row.min(col), row.max(col)) {
            Some(k) => {
                self.values[k] += value;
                if let Some(p) = &mut self.projected {
                    p[k] += value;
                }
            }
            None => self.missed += 1,
        }
    }

    /// Adds `m` to the exact values and `projected` (or `m` again) to the projected ones.
    fn scatter(&mut self, a: usize, b: usize, m: &Matrix3<f64>, projected: Option<&Matrix3<f64>>) {
        // Upper triangle: rows from the lower node, columns from the higher. A node's free
        // components are consecutive unknowns, so each column holds them as one run of rows:
        // one search per column.
        let (lo, hi, transposed) = if a <= b { (a, b, false) } else { (b, a, true) };
        let rows: [Option<usize>; 3] = [0, 1, 2].map(|i| self.dofs.get(lo, i));
        let Some(first) = rows.iter().flatten().next().copied() else { return };
        let p = self.pattern;
        for j in 0..3 {
            let Some(c) = self.dofs.get(hi, j) else { continue };
            let (start, end) = (p.col_ptr[c], p.col_ptr[c + 1]);
            let Ok(k0) = p.row_idx[start..end].binary_search(&first) else {
                self.missed += 1;
                continue;
            };
            let mut k = start + k0;
            for (i, r) in rows.iter().enumerate() {
                let Some(r) = *r else { continue };
                if r > c {
                    break;
                }
                if k >= end || p.row_idx[k] != r {
                    self.missed += 1;
                    break;
                }
                let (r0, c0) = if transposed { (j, i) } else { (i, j) };
                self.values[k] += m[(r0, c0)];
                if let Some(p) = &mut self.projected {
                    p[k] += projected.unwrap_or(m)[(r0, c0)];
                }
                k += 1;
            }
        }
    }
}

impl HessianSink for Matrix<'_> {
    fn add(&mut self, a: usize, b: usize, m: &Matrix3<f64>) {
        self.scatter(a, b, m, None);
    }

    fn add_both(&mut self, a: usize, b: usize, exact: &Matrix3<f64>, projected: Option<&Matrix3<f64>>) {
        self.scatter(a, b, exact, projected);
    }

    fn add_rank_one(&mut self, key: usize, vector: &[(usize, Vector3<f64>)], weight: f64) {
        let extra = self.pattern.extra_of[key];
        if extra == FIXED {
            return outer_product(self, vector, weight);
        }
        let q = extra as usize;
        // A term without weight still needs its pivot: -1, decoupled.
        let pivot = if weight > 0.0 { weight } else { 1.0 };
        self.add_entry(q, q, -pivot);
        if weight > 0.0 {
            for (node, v) in vector {
                for i in 0..3 {
                    if let Some(r) = self.dofs.get(*node, i) {
                        self.add_entry(r, q, weight * v[i]);
                    }
                }
            }
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("the system matrix is not positive definite even with a diagonal shift of {0:e}")]
pub struct NotPositiveDefinite(pub f64);

/// `L D L^T` factorisation that reuses the symbolic analysis while the pattern stays the same.
#[derive(Default)]
pub struct Factorizer {
    symbolic: Option<(Arc<Pattern>, Arc<SymbolicCholesky<usize>>)>,
    pub symbolic_analyses: usize,
    /// Numeric factorisations tried, failed ones included, and the time of the symbolic ones.
    pub numeric_attempts: usize,
    pub symbolic_time: std::time::Duration,
    /// The last fill-reducing ordering.
    ordering: Option<Ordering>,
}

/// A fill-reducing ordering, and the pattern's and its factor's sizes it was made for.
#[derive(Debug)]
struct Ordering {
    forward: Vec<usize>,
    inverse: Vec<usize>,
    nonzeros: usize,
    factor: usize,
}

pub struct Factor {
    symbolic: Arc<SymbolicCholesky<usize>>,
    values: Vec<f64>,
    free: usize,
}

/// Whether the factor's `D` has exactly `negative` negative entries and no zero.
fn has_inertia(symbolic: &SymbolicCholesky<usize>, values: &[f64], negative: usize) -> bool {
    let SymbolicCholeskyRaw::Supernodal(s) = symbolic.raw() else { return false };
    let mut count = 0;
    for k in 0..s.n_supernodes() {
        let (begin, end) = (s.supernode_begin()[k], s.supernode_end()[k]);
        let width = end - begin;
        let rows = width + s.supernode(k).pattern().len();
        let block = &values[s.col_ptr_for_val()[k]..];
        for j in 0..width {
            let d = block[j * rows + j];
            if !(d.abs() > 0.0) {
                return false;
            }
            count += (d < 0.0) as usize;
        }
    }
    count == negative
}

impl Factorizer {
    /// Factors `A + shift * diag(A)` (the shift on the displacement unknowns only), from
    /// `shift = first_shift`; on failure the shift grows tenfold (from `1e-8` after zero) up
    /// to `max_shift` times the diagonal (`1e4` turns Newton into a gradient step where the
    /// Hessian has no curvature). Returns the factor and the shift used.
    pub fn factor(
        &mut self,
        pattern: &Arc<Pattern>,
        values: &[f64],
        first_shift: f64,
        max_shift: f64,
    ) -> Result<(Factor, f64), NotPositiveDefinite> {
        let reuse = matches!(&self.symbolic, Some((p, _)) if Arc::ptr_eq(p, pattern) || (p.node_pairs == pattern.node_pairs && p.extra_of == pattern.extra_of));
        if !reuse {
            let started = std::time::Instant::now();
            // Supernodal always, so that `D` has one layout to read the inertia from.
            let params = CholeskySymbolicParams {
                supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL,
                ..Default::default()
            };
            // A pattern that grew by a few contact pairs keeps the old ordering: the minimum
            // degree ordering is half of a symbolic analysis, and barely changes. Unless the
            // factor grows: a contact between distant parts of a wall (the vaginal lumen
            // closing on itself) couples unknowns the old ordering put far apart, and the
            // insertion's factors grew from 0.66 to 1.1 million entries that way.
            let n = pattern.dimension();
            let reusable =
                self.ordering.as_ref().filter(|o| o.forward.len() == n && pattern.nonzeros() * 4 <= o.nonzeros * 5);
            let analyse = |ordering| {
                factorize_symbolic_cholesky(pattern.symbolic(), Side::Upper, ordering, params)
                    .map_err(|_| NotPositiveDefinite(0.0))
            };
            let mut symbolic = None;
            if let Some(o) = reusable {
                let s = analyse(SymmetricOrdering::Custom(PermRef::new_checked(&o.forward, &o.inverse, n)))?;
                if s.len_val() * 5 <= o.factor * 6 {
                    symbolic = Some(s);
                }
            }
            let reused = symbolic.is_some();
            let symbolic = match symbolic {
                Some(s) => s,
                None => {
                    let s = analyse(SymmetricOrdering::Amd)?;
                    self.ordering = s.perm().map(|p| {
                        let (forward, inverse) = p.arrays();
                        Ordering {
                            forward: forward.to_vec(),
                            inverse: inverse.to_vec(),
                            nonzeros: pattern.nonzeros(),
                            factor: s.len_val(),
                        }
                    });
                    s
                }
            };
            tracing::debug!(
                n,
                nonzeros = pattern.nonzeros(),
                factor = symbolic.len_val(),
                reused_ordering = reused,
                "symbolic analysis"
            );
            self.symbolic = Some((pattern.clone(), Arc::new(symbolic)));
            self.symbolic_analyses += 1;
            self.symbolic_time += started.elapsed();
        }
        let Some((_, symbolic)) = &self.symbolic else { unreachable!("set above") };
        let par = faer::get_global_parallelism();
        let mut buffer = MemBuffer::new(symbolic.factorize_numeric_ldlt_scratch::<f64>(par, Default::default()));
        let mut factor = vec![0.0; symbolic.len_val()];
        let mut shift = first_shift;
        let mut shifted = values.to_vec();
        loop {
            shifted.copy_from_slice(values);
            if shift > 0.0 {
                for &k in &pattern.diagonal {
                    shifted[k] += shift * values[k].abs().max(1e-300);
                }
            }
            let matrix = SparseColMatRef::new(pattern.symbolic(), &shifted);
            self.numeric_attempts += 1;
            let ok = symbolic
                .factorize_numeric_ldlt(
                    &mut factor,
                    matrix,
                    Side::Upper,
                    LdltRegularization::default(),
                    par,
                    MemStack::new(&mut buffer),
                    Default::default(),
                )
                .is_ok()
                && has_inertia(symbolic, &factor, pattern.extras());
            if ok {
                return Ok((Factor { symbolic: symbolic.clone(), values: factor, free: pattern.free }, shift));
            }
            if shift < max_shift {
                shift = if shift == 0.0 { 1e-8 } else { shift * 10.0 };
            } else {
                return Err(NotPositiveDefinite(shift));
            }
        }
    }
}

impl Factor {
    /// Solves `(K + sum c g g^T) u = rhs` in place over the free components.
    pub fn solve_in_place(&self, rhs: &mut [f64]) {
        let n = self.symbolic.nrows();
        let mut full = vec![0.0; n];
        full[..self.free].copy_from_slice(rhs);
        let par = faer::get_global_parallelism();
        let mut buffer = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f64>(1, par));
        let view = MatMut::from_column_major_slice_mut(&mut full, n, 1);
        LdltRef::new(&self.symbolic, &self.values).solve_in_place_with_conj(
            Conj::No,
            view,
            par,
            MemStack::new(&mut buffer),
        );
        rhs.copy_from_slice(&full[..self.free]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_block_system_solves_and_fixed_components_stay_out() {
        // Two nodes; node 1 has its z fixed: five free components.
        let dofs = Dofs::new(&[0, 0b100]);
        assert_eq!(dofs.free(), 5);
        assert_eq!(dofs.get(1, 2), None);
        let pattern = Arc::new(Pattern::new(&dofs, vec![(0, 1)], &[]));
        let mut m = Matrix::new(&dofs, &pattern);
        let d = Matrix3::new(4.0, 1.0, 0.0, 1.0, 5.0, 0.5, 0.0, 0.5, 6.0);
        let off = Matrix3::new(0.3, 0.0, 0.1, -0.2, 0.4, 0.0, 0.0, 0.1, 0.2);
        m.add(0, 0, &d);
        m.add(1, 1, &d);
        m.add(0, 1, &off);
        assert_eq!(m.missed, 0);
        let x = [1.0, -2.0, 0.5, 3.0, 0.25];
        let mut b = [0.0; 5];
        m.multiply(&x, &mut b);
        let mut factorizer = Factorizer::default();
        let (factor, shift) = factorizer.factor(&pattern, &m.values, 0.0, 1e4).unwrap();
        assert_eq!(shift, 0.0);
        factor.solve_in_place(&mut b);
        for (u, v) in b.iter().zip(x) {
            assert!((u - v).abs() < 1e-12);
        }
        // Same pattern: no new symbolic analysis.
        factorizer.factor(&pattern, &m.values, 0.0, 1e4).unwrap();
        assert_eq!(factorizer.symbolic_analyses, 1);
    }

    /// Adds a node block to a dense free-DOF matrix (both triangles).
    fn dense_add(dense: &mut nalgebra::DMatrix<f64>, dofs: &Dofs, a: usize, b: usize, block: &Matrix3<f64>) {
        for i in 0..3 {
            for j in 0..3 {
                if let (Some(r), Some(c)) = (dofs.get(a, i), dofs.get(b, j)) {
                    dense[(r, c)] += block[(i, j)];
                    if a != b {
                        dense[(c, r)] += block[(i, j)];
                    }
                }
            }
        }
    }

    /// Three nodes, node 2's z fixed; `K` block-diagonal plus one coupling, less `dent` times
    /// the first term's `g g^T`, and two rank-one terms kept as extra unknowns. Returns the
    /// matrix's values, the dense free-DOF matrix `K + sum c g g^T` it stands for, and
    /// whether `K` alone is positive definite.
    fn rank_one_system(dofs: &Dofs, pattern: &Pattern, dent: f64) -> (Vec<f64>, nalgebra::DMatrix<f64>, bool) {
        let mut m = Matrix::new(dofs, pattern);
        let mut k = nalgebra::DMatrix::<f64>::zeros(8, 8);
        let d = Matrix3::new(4.0, 1.0, 0.0, 1.0, 5.0, 0.5, 0.0, 0.5, 6.0);
        let off = Matrix3::new(0.3, 0.0, 0.1, -0.2, 0.4, 0.0, 0.0, 0.1, 0.2);
        for a in 0..3 {
            m.add(a, a, &d);
            dense_add(&mut k, dofs, a, a, &d);
        }
        m.add(0, 1, &off);
        dense_add(&mut k, dofs, 0, 1, &off);
        let terms: [(usize, Vec<(usize, Vector3<f64>)>, f64); 2] = [
            (
                0,
                vec![
                    (0, Vector3::new(1.0, -0.5, 0.2)),
                    (1, Vector3::new(0.3, 0.8, -1.0)),
                    (2, Vector3::new(-0.4, 0.1, 0.9)),
                ],
                2.5,
            ),
            (1, vec![(1, Vector3::new(0.2, 0.2, 0.7)), (2, Vector3::new(1.1, -0.3, 0.4))], 7.0),
        ];
        let rank_one = |dense: &mut nalgebra::DMatrix<f64>, vector: &[(usize, Vector3<f64>)], weight: f64| {
            for (a, ga) in vector {
                for (b, gb) in vector {
                    if a <= b {
                        dense_add(dense, dofs, *a, *b, &(ga * gb.transpose() * weight));
                    }
                }
            }
        };
        outer_product(&mut m, &terms[0].1, -dent);
        rank_one(&mut k, &terms[0].1, -dent);
        let mut full = k.clone();
        for (key, vector, weight) in &terms {
            m.add_rank_one(*key, vector, *weight);
            rank_one(&mut full, vector, *weight);
        }
        assert_eq!(m.missed, 0);
        (m.values, full, k.cholesky().is_some())
    }

    #[test]
    fn rank_one_terms_as_extra_unknowns_solve_the_full_system() {
        let dofs = Dofs::new(&[0, 0, 0b100]);
        let extra = [(0u32, vec![0u32, 1, 2]), (1u32, vec![1u32, 2])];
        let pattern = Arc::new(Pattern::new(&dofs, vec![(0, 1), (0, 2), (1, 2)], &extra));
        let (values, dense, _) = rank_one_system(&dofs, &pattern, 0.0);
        let x: Vec<f64> = (0..8).map(|i| (i as f64 * 0.7).sin() + 0.3).collect();
        let mut y = vec![0.0; 8];
        Matrix { values: values.clone(), ..Matrix::new(&dofs, &pattern) }.multiply(&x, &mut y);
        let expected = &dense * nalgebra::DVector::from_vec(x.clone());
        for i in 0..8 {
            assert!((y[i] - expected[i]).abs() < 1e-12, "multiply {i}");
        }
        let (factor, shift) = Factorizer::default().factor(&pattern, &values, 0.0, 0.0).unwrap();
        assert_eq!(shift, 0.0);
        factor.solve_in_place(&mut y);
        for i in 0..8 {
            assert!((y[i] - x[i]).abs() < 1e-12, "solve {i}");
        }
        // K alone indefinite, K + c g g^T still positive definite: the inertia says so.
        let (values, dense, k_definite) = rank_one_system(&dofs, &pattern, 2.0);
        assert!(!k_definite && dense.clone().cholesky().is_some());
        Factorizer::default().factor(&pattern, &values, 0.0, 0.0).unwrap();
        // And a system that is indefinite is refused.
        let (values, dense, _) = rank_one_system(&dofs, &pattern, 4.0);
        assert!(dense.cholesky().is_none());
        assert!(Factorizer::default().factor(&pattern, &values, 0.0, 0.0).is_err());
    }

    #[test]
    fn an_indefinite_matrix_is_shifted_until_it_factors() {
        let dofs = Dofs::new(&[0]);
        let pattern = Arc::new(Pattern::new(&dofs, vec![], &[]));
        let mut m = Matrix::new(&dofs, &pattern);
        m.add(0, 0, &Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0, -1e-6, 2.0)));
        let (_, shift) = Factorizer::default().factor(&pattern, &m.values, 0.0, 1e4).unwrap();
        assert!(shift > 1.0);
    }
}
