//! The sparse symmetric system of the free degrees of freedom and its Cholesky factorisation.
//!
//! The pattern is built from the pairs of nodes that interact (mesh stencil plus the contact
//! pairs of the moment); its symbolic factorisation (ordering, elimination tree) is kept for
//! as long as the pattern does not change, so a Newton iteration pays only the numeric part.
//! Fixed components never enter the matrix.

use crate::elastic::HessianSink;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{MatMut, Side};
use nalgebra::Matrix3;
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
}

/// Upper-triangular CSC pattern of the free components.
#[derive(Debug)]
pub struct Pattern {
    node_pairs: Vec<(u32, u32)>,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    diagonal: Vec<usize>,
}

impl Pattern {
    /// `node_pairs` must be sorted, deduplicated and hold `a <= b`; the diagonal is implied.
    pub fn new(dofs: &Dofs, node_pairs: Vec<(u32, u32)>) -> Pattern {
        let n = dofs.free();
        let mut columns: Vec<Vec<usize>> = vec![Vec::new(); n];
        for c in 0..n {
            columns[c].push(c);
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
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        let mut diagonal = Vec::with_capacity(n);
        col_ptr.push(0);
        for mut rows in columns {
            rows.sort_unstable();
            rows.dedup();
            row_idx.extend_from_slice(&rows);
            diagonal.push(row_idx.len() - 1);
            col_ptr.push(row_idx.len());
        }
        Pattern { node_pairs, col_ptr, row_idx, diagonal }
    }

    pub fn node_pairs(&self) -> &[(u32, u32)] {
        &self.node_pairs
    }

    pub fn nonzeros(&self) -> usize {
        self.row_idx.len()
    }

    fn position(&self, row: usize, col: usize) -> Option<usize> {
        let (start, end) = (self.col_ptr[col], self.col_ptr[col + 1]);
        self.row_idx[start..end].binary_search(&row).ok().map(|k| start + k)
    }

    fn symbolic(&self) -> SymbolicSparseColMatRef<'_, usize> {
        let n = self.col_ptr.len() - 1;
        SymbolicSparseColMatRef::new_checked(n, n, &self.col_ptr, None, &self.row_idx)
    }
}

/// A symmetric matrix on a pattern; receives Hessian blocks by node.
pub struct Matrix<'a> {
    pub dofs: &'a Dofs,
    pub pattern: &'a Pattern,
    pub values: Vec<f64>,
    /// Blocks that fell outside the pattern: a bug in whoever declared the pattern.
    pub missed: usize,
}

impl<'a> Matrix<'a> {
    pub fn new(dofs: &'a Dofs, pattern: &'a Pattern) -> Matrix<'a> {
        Matrix { dofs, pattern, values: vec![0.0; pattern.nonzeros()], missed: 0 }
    }

    /// `y = A x` over the free components.
    pub fn multiply(&self, x: &[f64], y: &mut [f64]) {
        y.iter_mut().for_each(|v| *v = 0.0);
        let p = self.pattern;
        for c in 0..p.col_ptr.len() - 1 {
            for k in p.col_ptr[c]..p.col_ptr[c + 1] {
                let r = p.row_idx[k];
                y[r] += self.values[k] * x[c];
                if r != c {
                    y[c] += self.values[k] * x[r];
                }
            }
        }
    }
}

impl HessianSink for Matrix<'_> {
    fn add(&mut self, a: usize, b: usize, m: &Matrix3<f64>) {
        for i in 0..3 {
            let Some(r) = self.dofs.get(a, i) else { continue };
            for j in 0..3 {
                let Some(c) = self.dofs.get(b, j) else { continue };
                if a == b && r > c {
                    continue;
                }
                match self.pattern.position(r.min(c), r.max(c)) {
                    Some(k) => self.values[k] += m[(i, j)],
                    None => self.missed += 1,
                }
            }
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("the system matrix is not positive definite even with a diagonal shift of {0:e}")]
pub struct NotPositiveDefinite(pub f64);

/// Cholesky factorisation that reuses the symbolic analysis while the pattern stays the same.
#[derive(Default)]
pub struct Factorizer {
    symbolic: Option<(Arc<Pattern>, SymbolicLlt<usize>)>,
    pub symbolic_analyses: usize,
}

pub struct Factor(Llt<usize, f64>);

impl Factorizer {
    /// Factors `A + shift * diag(A)`; on failure the shift grows tenfold (from `1e-8`) up to
    /// `1e4` times the diagonal, which turns Newton into a gradient step where the Hessian
    /// has no curvature. Returns the factor and the shift used.
    pub fn factor(&mut self, pattern: &Arc<Pattern>, values: &[f64]) -> Result<(Factor, f64), NotPositiveDefinite> {
        let reuse =
            matches!(&self.symbolic, Some((p, _)) if Arc::ptr_eq(p, pattern) || p.node_pairs == pattern.node_pairs);
        if !reuse {
            let symbolic =
                SymbolicLlt::try_new(pattern.symbolic(), Side::Upper).map_err(|_| NotPositiveDefinite(0.0))?;
            self.symbolic = Some((pattern.clone(), symbolic));
            self.symbolic_analyses += 1;
        }
        let Some((_, symbolic)) = &self.symbolic else { unreachable!("set above") };
        let mut shift = 0.0;
        let mut shifted = values.to_vec();
        loop {
            if shift > 0.0 {
                shifted.copy_from_slice(values);
                for &k in &pattern.diagonal {
                    shifted[k] += shift * values[k].abs().max(1e-300);
                }
            }
            let matrix = SparseColMatRef::new(pattern.symbolic(), &shifted);
            match Llt::try_new_with_symbolic(symbolic.clone(), matrix, Side::Upper) {
                Ok(llt) => return Ok((Factor(llt), shift)),
                Err(_) if shift < 1e4 => shift = if shift == 0.0 { 1e-8 } else { shift * 10.0 },
                Err(_) => return Err(NotPositiveDefinite(shift)),
            }
        }
    }
}

impl Factor {
    pub fn solve_in_place(&self, rhs: &mut [f64]) {
        use faer::linalg::solvers::SolveCore;
        let n = rhs.len();
        let view = MatMut::from_column_major_slice_mut(rhs, n, 1);
        self.0.solve_in_place_with_conj(faer::Conj::No, view);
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
        let pattern = Arc::new(Pattern::new(&dofs, vec![(0, 1)]));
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
        let (factor, shift) = factorizer.factor(&pattern, &m.values).unwrap();
        assert_eq!(shift, 0.0);
        factor.solve_in_place(&mut b);
        for (u, v) in b.iter().zip(x) {
            assert!((u - v).abs() < 1e-12);
        }
        // Same pattern: no new symbolic analysis.
        factorizer.factor(&pattern, &m.values).unwrap();
        assert_eq!(factorizer.symbolic_analyses, 1);
    }

    #[test]
    fn an_indefinite_matrix_is_shifted_until_it_factors() {
        let dofs = Dofs::new(&[0]);
        let pattern = Arc::new(Pattern::new(&dofs, vec![]));
        let mut m = Matrix::new(&dofs, &pattern);
        m.add(0, 0, &Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0, -1e-6, 2.0)));
        let (_, shift) = Factorizer::default().factor(&pattern, &m.values).unwrap();
        assert!(shift > 1.0);
    }
}
