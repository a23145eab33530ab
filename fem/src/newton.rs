//! Projected Newton minimisation of the system energy, with every step limited by CCD.
//!
//! One minimiser serves the quasi-static solver (the energy as it is) and implicit Euler
//! (the energy plus inertia). Convergence is on the force residual relative to the largest
//! nodal force; the line search is backtracking Armijo on the energy, which is infinite
//! wherever the contact barrier forbids a state.

use crate::contact::Constraint;
use crate::sparse::{Factorizer, Matrix, Pattern};
use crate::system::{Inertia, Load, System};
use nalgebra::Vector3;
use std::sync::Arc;
use std::time::{Duration, Instant};

type V = Vector3<f64>;

#[derive(Clone, Copy, Debug)]
pub struct NewtonOptions {
    pub max_iterations: usize,
    /// Force residual relative to the largest nodal force. The default, 1e-6, moves the
    /// organs' surfaces by far less than a voxel; validation problems ask for 1e-9.
    pub tolerance: f64,
    pub deadline: Option<Instant>,
}

impl Default for NewtonOptions {
    fn default() -> Self {
        NewtonOptions { max_iterations: 200, tolerance: 1e-6, deadline: None }
    }
}

/// Where the time went and how much work was done.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Stats {
    pub iterations: usize,
    pub factorizations: usize,
    pub symbolic_analyses: usize,
    pub energy_evaluations: usize,
    pub assembly: Duration,
    pub factorization: Duration,
    pub contact: Duration,
    pub line_search: Duration,
}

impl Stats {
    pub fn add(&mut self, o: &Stats) {
        self.iterations += o.iterations;
        self.factorizations += o.factorizations;
        self.symbolic_analyses += o.symbolic_analyses;
        self.energy_evaluations += o.energy_evaluations;
        self.assembly += o.assembly;
        self.factorization += o.factorization;
        self.contact += o.contact;
        self.line_search += o.line_search;
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum End {
    Converged { residual: f64 },
    MaxIterations { residual: f64 },
    Stalled { residual: f64 },
    NonFinite,
    Deadline { residual: f64 },
}

impl End {
    pub fn residual(&self) -> f64 {
        match *self {
            End::Converged { residual }
            | End::MaxIterations { residual }
            | End::Stalled { residual }
            | End::Deadline { residual } => residual,
            End::NonFinite => f64::INFINITY,
        }
    }
}

/// Keeps the pattern and the symbolic factorisation between iterations and solves.
#[derive(Default)]
pub struct Workspace {
    pattern: Option<Arc<Pattern>>,
    factorizer: Factorizer,
    pub stats: Stats,
}

impl Workspace {
    fn pattern(&mut self, system: &System, constraints: &[Constraint]) -> Arc<Pattern> {
        let pairs = system.pattern_pairs(constraints);
        match &self.pattern {
            Some(p) if p.node_pairs() == pairs.as_slice() => p.clone(),
            _ => {
                let p = Arc::new(Pattern::new(&system.dofs, pairs));
                self.pattern = Some(p.clone());
                p
            }
        }
    }
}

/// The largest free-component residual at `gradient`, relative to `scale`.
fn relative_residual(system: &System, gradient: &[V], scale: f64) -> f64 {
    let mut r: f64 = 0.0;
    for (a, g) in gradient.iter().enumerate() {
        for c in 0..3 {
            if system.dofs.is_free(3 * a + c) {
                r = r.max(g[c].abs());
            }
        }
    }
    r / scale.max(1e-300)
}

/// Minimises the energy from `x` in place. Lumens with `rho == 0` get their penalty from the
/// first Hessian: `1e3` times the volume's stiffness `1 / (g^T H^-1 g)`.
pub fn minimize(
    system: &System,
    x: &mut Vec<V>,
    load: &mut Load,
    inertia: Option<&Inertia>,
    options: &NewtonOptions,
    ws: &mut Workspace,
) -> End {
    let n = system.dofs.free();
    let mut residual = f64::INFINITY;
    for _ in 0..options.max_iterations {
        if options.deadline.is_some_and(|d| Instant::now() > d) {
            return End::Deadline { residual };
        }
        let t0 = Instant::now();
        let constraints = system.contact.constraints(x);
        ws.stats.contact += t0.elapsed();
        let t1 = Instant::now();
        let pattern = ws.pattern(system, &constraints);
        let mut matrix = Matrix::new(&system.dofs, &pattern);
        let eval = system.evaluate(x, constraints, load, inertia, Some(&mut matrix));
        ws.stats.assembly += t1.elapsed();
        ws.stats.iterations += 1;
        debug_assert_eq!(matrix.missed, 0, "Hessian entries outside the pattern");
        if !eval.energy.is_finite() || eval.gradient.iter().any(|g| !g.iter().all(|c| c.is_finite())) {
            return End::NonFinite;
        }
        residual = relative_residual(system, &eval.gradient, eval.force_scale);
        let volumes_need_penalty = load.volumes.iter().any(|v| v.rho == 0.0);
        if residual <= options.tolerance && !volumes_need_penalty {
            return End::Converged { residual };
        }
        let t2 = Instant::now();
        let (factor, _shift) = match ws.factorizer.factor(&pattern, &matrix.values) {
            Ok(f) => f,
            Err(_) => return End::Stalled { residual },
        };
        ws.stats.factorizations += 1;
        ws.stats.symbolic_analyses = ws.factorizer.symbolic_analyses;
        let to_free = |v: &[V]| {
            let mut out = vec![0.0; n];
            for (a, g) in v.iter().enumerate() {
                for c in 0..3 {
                    if let Some(i) = system.dofs.get(a, c) {
                        out[i] = g[c];
                    }
                }
            }
            out
        };
        let g = to_free(&eval.gradient);
        let mut step: Vec<f64> = g.iter().map(|v| -v).collect();
        factor.solve_in_place(&mut step);
        // Woodbury for the dense rank-one volume terms rho g_v g_v^T.
        let mut columns: Vec<Vec<f64>> = Vec::new();
        let mut us: Vec<Vec<f64>> = Vec::new();
        for (k, gv) in eval.volume_gradients.iter().enumerate() {
            let u = to_free(gv);
            let mut hu = u.clone();
            factor.solve_in_place(&mut hu);
            if load.volumes[k].rho == 0.0 {
                let compliance: f64 = u.iter().zip(&hu).map(|(a, b)| a * b).sum();
                load.volumes[k].rho = 1e3 / compliance.max(1e-300);
            }
            us.push(u);
            columns.push(hu);
        }
        if !us.is_empty() && !volumes_need_penalty {
            woodbury(&mut step, &us, &columns, &load.volumes.iter().map(|v| v.rho).collect::<Vec<_>>());
        }
        ws.stats.factorization += t2.elapsed();
        if volumes_need_penalty {
            // The new penalty changes the energy and its gradient: evaluate again.
            continue;
        }
        let mut dx = vec![V::zeros(); system.node_count];
        for (a, d) in dx.iter_mut().enumerate() {
            for c in 0..3 {
                if let Some(i) = system.dofs.get(a, c) {
                    d[c] = step[i];
                }
            }
        }
        let mut slope: f64 = g.iter().zip(&step).map(|(a, b)| a * b).sum();
        if !(slope < 0.0) {
            // Not a descent direction (a badly conditioned solve): fall back to the gradient.
            for (a, d) in dx.iter_mut().enumerate() {
                *d = -eval.gradient[a];
                for c in 0..3 {
                    if !system.dofs.is_free(3 * a + c) {
                        d[c] = 0.0;
                    }
                }
            }
            slope = -g.iter().map(|v| v * v).sum::<f64>();
        }
        let longest = dx.iter().map(|d| d.norm()).fold(0.0, f64::max);
        // A step below the resolution of the coordinates cannot lower the residual further.
        if longest <= 1e-14 * system.size {
            return End::Converged { residual };
        }
        // A step longer than a tenth of the scene is a guess, not a Newton step.
        let cap = 0.1 * system.size;
        let mut alpha = if longest > cap { cap / longest } else { 1.0 };
        let t3 = Instant::now();
        let scaled: Vec<V> = dx.iter().map(|d| d * alpha).collect();
        alpha *= system.contact.max_step(x, &scaled);
        ws.stats.contact += t3.elapsed();
        let t4 = Instant::now();
        let e0 = eval.energy;
        let mut accepted = false;
        let mut trial = x.clone();
        for _ in 0..60 {
            for a in 0..system.node_count {
                trial[a] = x[a] + dx[a] * alpha;
            }
            let e = system.energy(&trial, load, inertia);
            ws.stats.energy_evaluations += 1;
            if e.is_finite() && e <= e0 + 1e-4 * alpha * slope {
                accepted = true;
                break;
            }
            // Near the solution the energy change drops below the energy's rounding; then a
            // step counts if it lowers the residual (checked once, at the full step).
            if e.is_finite() && alpha == 1.0 && (e - e0).abs() <= 1e-12 * e0.abs() {
                let c = system.contact.constraints(&trial);
                let at_trial = system.evaluate(&trial, c, load, inertia, None);
                if relative_residual(system, &at_trial.gradient, at_trial.force_scale) < residual {
                    accepted = true;
                    break;
                }
            }
            alpha *= 0.5;
        }
        ws.stats.line_search += t4.elapsed();
        if !accepted {
            return if residual <= 10.0 * options.tolerance {
                End::Converged { residual }
            } else {
                End::Stalled { residual }
            };
        }
        std::mem::swap(x, &mut trial);
    }
    End::MaxIterations { residual }
}

/// `(H + U R U^T)^-1 b` from `y = H^-1 b` and `H^-1 U`, in place; `R = diag(rho)`.
fn woodbury(y: &mut [f64], u: &[Vec<f64>], hu: &[Vec<f64>], rho: &[f64]) {
    let k = u.len();
    // (R^-1 + U^T H^-1 U) z = U^T y
    let mut m = nalgebra::DMatrix::<f64>::zeros(k, k);
    let mut rhs = nalgebra::DVector::<f64>::zeros(k);
    for i in 0..k {
        for j in 0..k {
            m[(i, j)] = u[i].iter().zip(&hu[j]).map(|(a, b)| a * b).sum::<f64>();
        }
        m[(i, i)] += 1.0 / rho[i];
        rhs[i] = u[i].iter().zip(y.iter()).map(|(a, b)| a * b).sum();
    }
    let Some(z) = m.lu().solve(&rhs) else { return };
    for j in 0..k {
        for (yi, h) in y.iter_mut().zip(&hu[j]) {
            *yi -= h * z[j];
        }
    }
}
