//! Newton minimisation of the system energy, with every step limited by CCD.
//!
//! One minimiser serves the quasi-static solver (the energy as it is) and implicit Euler
//! (the energy plus inertia). Convergence is on the force residual relative to the largest
//! nodal force; the line search is backtracking Armijo on the energy, which is infinite
//! wherever the contact barrier forbids a state.
//!
//! The Hessian is projected (each element and contact pair PSD on its own) until whole steps
//! stop halving the residual; then the exact Hessian is tried, and kept while it factors
//! without more than a tiny shift and its steps are taken whole. Projection alone converges only
//! linearly once organs rest against each other (on the study-size scene, 0.9 per
//! iteration for 90 iterations), because it discards the curvature of compressed elements and
//! of contact forces turning with the surfaces; near a stable equilibrium the exact Hessian
//! is positive definite and converges quadratically. Where it is indefinite, the step
//! minimises it within a trust region, preconditioned by the projection (`trust_region`):
//! along such steps the projection overstated the elastic curvature 1.2-3 times, while the
//! exact Hessian predicted the elastic energy at the full step within 10%.

use crate::contact::Constraint;
use crate::elastic::Curvature;
use crate::sparse::{Factorizer, Matrix, Pattern};
use crate::system::{Evaluation, Inertia, Load, System};
use crate::trust_region::{self, Ending};
use nalgebra::Vector3;
use std::sync::Arc;
use std::time::{Duration, Instant};

type V = Vector3<f64>;

#[derive(Clone, Copy, Debug)]
pub struct NewtonOptions {
    /// A solve that crawls is not stopped early: on the study-size scene, crawls at the full
    /// load converged in 105-215 iterations, while giving up after 40 without halving the
    /// residual (and halving the load step, as the loader then does) restarted the same
    /// crawl at every bisection and failed 9 of 20 load directions in 500-650 iterations.
    /// What bounds a solve that never converges is this and `deadline`.
    pub max_iterations: usize,
    /// Force residual relative to the largest nodal force. The default, 1e-6, moves the
    /// organs' surfaces by far less than a voxel; validation problems ask for 1e-9.
    pub tolerance: f64,
    pub deadline: Option<Instant>,
    /// Iterations the whole solve may spend, counted in its workspace across calls (load
    /// increments, volume rounds, sweep steps). Unlike `deadline`, it stops a crawl at the
    /// same iterate on every machine. It is checked after the convergence test, so a call
    /// that converges at its first iteration still ends converged once the budget is spent:
    /// a sweep whose later steps need no Newton step runs a few past it (301-306 of 300 in
    /// `patient2-venezia`'s stored paddings). That is deterministic, so it is left as it is.
    pub budget: Option<usize>,
}

impl Default for NewtonOptions {
    fn default() -> Self {
        NewtonOptions { max_iterations: 400, tolerance: 1e-6, deadline: None, budget: None }
    }
}

/// The model a Newton step minimised.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Model {
    Projected,
    Exact,
    /// The exact Hessian within a trust region, preconditioned by the projected one.
    TrustRegion,
}

/// Where the time went and how much work was done.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Stats {
    pub iterations: usize,
    pub factorizations: usize,
    /// Iterations that tried the exact Hessian, and those of them that fell back because it
    /// was indefinite.
    pub exact_attempts: usize,
    pub exact_fallbacks: usize,
    /// Steps on the exact Hessian within the trust region, and their conjugate-gradient
    /// iterations.
    pub trust_region_steps: usize,
    pub cg_iterations: usize,
    pub symbolic_analyses: usize,
    /// Numeric factorisations including those that failed and were shifted.
    pub factorization_attempts: usize,
    pub energy_evaluations: usize,
    pub assembly: Duration,
    pub factorization: Duration,
    /// The part of `factorization` spent in symbolic analyses.
    pub symbolic: Duration,
    pub contact: Duration,
    pub line_search: Duration,
}

impl Stats {
    pub fn add(&mut self, o: &Stats) {
        self.iterations += o.iterations;
        self.factorizations += o.factorizations;
        self.exact_attempts += o.exact_attempts;
        self.exact_fallbacks += o.exact_fallbacks;
        self.trust_region_steps += o.trust_region_steps;
        self.cg_iterations += o.cg_iterations;
        self.symbolic_analyses += o.symbolic_analyses;
        self.energy_evaluations += o.energy_evaluations;
        self.assembly += o.assembly;
        self.factorization += o.factorization;
        self.symbolic += o.symbolic;
        self.factorization_attempts += o.factorization_attempts;
        self.contact += o.contact;
        self.line_search += o.line_search;
    }
}

/// How a solve ended; `Budget`: the solve's iteration budget (`NewtonOptions::budget`) is spent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum End {
    Converged { residual: f64 },
    MaxIterations { residual: f64 },
    Stalled { residual: f64 },
    NonFinite,
    Deadline { residual: f64 },
    Budget { residual: f64 },
}

impl End {
    pub fn residual(&self) -> f64 {
        match *self {
            End::Converged { residual }
            | End::MaxIterations { residual }
            | End::Stalled { residual }
            | End::Deadline { residual }
            | End::Budget { residual } => residual,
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
    /// Whether the next solve starts with the exact Hessian, as the last one ended: the next
    /// volume round, or the next implicit Euler step, starts near that solve's equilibrium.
    /// The static solver clears it at each new load increment.
    pub exact_hint: bool,
}

impl Workspace {
    /// A pattern holding the pairs of `constraints`: the current one if it does, else the
    /// union of both. Contact pairs come and go from one iteration to the next; a pattern
    /// that only grows stops changing once the organs have settled, and with it the
    /// symbolic analysis (a third of a numeric factorisation here) is done for good.
    fn pattern(&mut self, system: &System, constraints: &[Constraint]) -> Arc<Pattern> {
        let pairs = system.pattern_pairs(constraints);
        if let Some(p) = &self.pattern {
            if is_sorted_subset(&pairs, p.node_pairs()) {
                return p.clone();
            }
        }
        let pairs = match &self.pattern {
            Some(p) => {
                let mut union = [p.node_pairs(), pairs.as_slice()].concat();
                union.sort_unstable();
                union.dedup();
                union
            }
            None => pairs,
        };
        let p = Arc::new(Pattern::new(&system.dofs, pairs, system.pressure_patches()));
        self.pattern = Some(p.clone());
        p
    }
}

/// Whether every element of sorted `a` is in sorted `b`.
fn is_sorted_subset<T: Ord>(a: &[T], b: &[T]) -> bool {
    let mut rest = b;
    for x in a {
        match rest.binary_search(x) {
            Ok(k) => rest = &rest[k + 1..],
            Err(_) => return false,
        }
    }
    true
}

/// The node with the largest free-component residual: where a slow solve is stuck.
fn worst_node(system: &System, gradient: &[V]) -> usize {
    let mut worst = (0.0, 0);
    for (a, g) in gradient.iter().enumerate() {
        for c in 0..3 {
            if system.dofs.is_free(3 * a + c) && g[c].abs() > worst.0 {
                worst = (g[c].abs(), a);
            }
        }
    }
    worst.1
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
    let mut exact = ws.exact_hint;
    let mut previous_residual = f64::INFINITY;
    // After the exact Hessian proved indefinite, wait before trying it again, twice as long
    // after each failure (up to 16 iterations): a solve crawling far from equilibrium would
    // otherwise pay a failed factorisation at every iteration. Meanwhile the exact Hessian
    // serves as the trust region's model.
    let (mut exact_wait, mut exact_backoff) = (0usize, 1usize);
    // The contact pairs at `x`: found from the previous step's candidates after the first.
    let mut pairs_at_x: Option<Vec<Constraint>> = None;
    // The trust region's radius in the projected Hessian's norm, from the first step that
    // needs it on.
    let mut radius: Option<f64> = None;
    for _ in 0..options.max_iterations {
        if options.deadline.is_some_and(|d| Instant::now() > d) {
            return End::Deadline { residual };
        }
        let t0 = Instant::now();
        let constraints = pairs_at_x.take().unwrap_or_else(|| system.contact.constraints(x));
        ws.stats.contact += t0.elapsed();
        let t1 = Instant::now();
        let pattern = ws.pattern(system, &constraints);
        // The projected Hessian comes along with the exact one: the trust region needs it
        // whenever the exact one proves indefinite.
        let (curvature, mut matrix) = if exact {
            (Curvature::Both, Matrix::with_projected(&system.dofs, &pattern))
        } else {
            (Curvature::Projected, Matrix::new(&system.dofs, &pattern))
        };
        let eval = system.evaluate(x, constraints, load, inertia, Some((&mut matrix, curvature)));
        ws.stats.assembly += t1.elapsed();
        ws.stats.iterations += 1;
        debug_assert_eq!(matrix.missed, 0, "Hessian entries outside the pattern");
        if !eval.energy.is_finite() || eval.gradient.iter().any(|g| !g.iter().all(|c| c.is_finite())) {
            return End::NonFinite;
        }
        residual = relative_residual(system, &eval.gradient, eval.force_scale);
        let volumes_need_penalty = load.volumes.iter().any(|v| v.rho == 0.0);
        if residual <= tolerance(options.tolerance, load, &eval) && !volumes_need_penalty {
            return End::Converged { residual };
        }
        if options.budget.is_some_and(|b| ws.stats.iterations >= b) {
            return End::Budget { residual };
        }
        let t2 = Instant::now();
        let mut cg: Option<(usize, Ending)> = None;
        // One attempt at the exact Hessian, with a shift at rounding level for the modes that
        // only contact holds; if that fails, it is indefinite here. (Shifting it further,
        // Levenberg-Marquardt style, up to 1e-2 of the diagonal, cost a third more
        // factorisations on the study-size scene and did not help at twice its size.)
        let factored = if exact && exact_wait == 0 {
            ws.stats.exact_attempts += 1;
            ws.factorizer.factor(&pattern, &matrix.values, 1e-8, 1e-8).ok()
        } else {
            None
        };
        let mut used = if factored.is_some() { Model::Exact } else { Model::Projected };
        // The exact Hessian that did not factor: the trust-region step's model.
        let mut indefinite: Option<Vec<f64>> = None;
        let (factor, shift) = match factored {
            Some(f) => f,
            None => {
                if let Some(projected) = matrix.projected.take() {
                    if exact_wait == 0 {
                        ws.stats.exact_fallbacks += 1;
                        exact_wait = exact_backoff;
                        exact_backoff = (2 * exact_backoff).min(16);
                    }
                    indefinite = Some(std::mem::replace(&mut matrix.values, projected));
                    used = Model::TrustRegion;
                }
                match ws.factorizer.factor(&pattern, &matrix.values, 0.0, 1e4) {
                    Ok(f) => f,
                    Err(_) => return End::Stalled { residual },
                }
            }
        };
        ws.stats.factorizations += 1;
        ws.stats.symbolic_analyses = ws.factorizer.symbolic_analyses;
        ws.stats.factorization_attempts = ws.factorizer.numeric_attempts;
        ws.stats.symbolic = ws.factorizer.symbolic_time;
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
        // The dense rank-one volume terms rho g_v g_v^T enter by Woodbury's identity.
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
        if volumes_need_penalty {
            // The new penalty changes the energy and its gradient: evaluate again.
            ws.stats.factorization += t2.elapsed();
            continue;
        }
        let rhos: Vec<f64> = load.volumes.iter().map(|v| v.rho).collect();
        let mut solve = |r: &mut [f64]| {
            factor.solve_in_place(r);
            if !us.is_empty() {
                woodbury(r, &us, &columns, &rhos);
            }
        };
        let mut step: Vec<f64> = g.iter().map(|v| -v).collect();
        solve(&mut step);
        // The exact model's prediction of the energy's change, for the trust region's ratio.
        let mut predicted: Option<(f64, f64, f64)> = None;
        if let Some(values) = indefinite {
            let exact = Matrix { dofs: &system.dofs, pattern: &pattern, values, projected: None, missed: 0 };
            let newton_length = g.iter().zip(&step).map(|(a, b)| -a * b).sum::<f64>().max(0.0).sqrt();
            let r = *radius.get_or_insert(4.0 * newton_length);
            let mut hessian = |p: &[f64], out: &mut [f64]| {
                exact.multiply(p, out);
                for (u, rho) in us.iter().zip(&rhos) {
                    let c = rho * u.iter().zip(p).map(|(a, b)| a * b).sum::<f64>();
                    out.iter_mut().zip(u).for_each(|(o, ui)| *o += c * ui);
                }
            };
            let forcing = residual.sqrt().min(0.1);
            let tr = trust_region::steihaug(&g, &mut hessian, &mut solve, r, forcing, 40);
            let slope: f64 = g.iter().zip(&tr.step).map(|(a, b)| a * b).sum();
            predicted = Some((slope, tr.model - slope, tr.length));
            cg = Some((tr.iterations, tr.ending));
            ws.stats.trust_region_steps += 1;
            ws.stats.cg_iterations += tr.iterations;
            // A model minimised inside the region showed no negative curvature: the exact
            // Hessian may factor again, and converge quadratically where it does.
            if tr.ending == Ending::Converged {
                exact_wait = 0;
            }
            step = tr.step;
        }
        ws.stats.factorization += t2.elapsed();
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
            predicted = None;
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
        // A step longer than a 25th of the scene is a guess, not a Newton step; it also makes
        // the broad phase sweep long boxes. Closing the first gaps, CCD cut the study-size
        // scene's steps to under 3 mm (a 40th of it) anyway; capping at a 10th instead cost
        // a tenth of the solve's time in the broad phase alone.
        let cap = 0.04 * system.size;
        let mut alpha = if longest > cap { cap / longest } else { 1.0 };
        // Crawling on the projected Hessian (the last whole step did not halve the residual):
        // the projection overstates the curvature along a slide over a curved obstacle, where
        // the best step is often 2-4 times Newton's. The broad phase and CCD then cover the
        // path to 4 steps, and a whole step is doubled while the energy keeps falling. Of 8
        // load directions on the study-size scene, 5 converged with this and 2 without,
        // before the trust region; now it serves the one step before the trust region starts.
        let slow = residual > 0.5 * previous_residual;
        let crawling = used == Model::Projected && slow;
        let reach = if crawling { 4.0 * alpha } else { alpha };
        let t3 = Instant::now();
        let path: Vec<V> = dx.iter().map(|d| d * reach).collect();
        let candidates = system.contact.candidates(x, Some(&path));
        let reachable = reach * system.contact.max_step_among(&candidates, x, &path);
        alpha = alpha.min(reachable);
        let bounded = alpha;
        ws.stats.contact += t3.elapsed();
        let t4 = Instant::now();
        let e0 = eval.energy;
        let mut accepted = false;
        let mut accepted_energy = e0;
        let mut trial = x.clone();
        for _ in 0..60 {
            for a in 0..system.node_count {
                trial[a] = x[a] + dx[a] * alpha;
            }
            let trial_pairs = system.contact.constraints_among(&candidates, &trial);
            let e = system.energy_with(&trial, &trial_pairs, load, inertia);
            ws.stats.energy_evaluations += 1;
            if e.is_finite() && e <= e0 + 1e-4 * alpha * slope {
                accepted = true;
                accepted_energy = e;
                pairs_at_x = Some(trial_pairs);
                break;
            }
            // Near the solution the energy change drops below the energy's rounding; then a
            // step counts if it lowers the residual (checked once, at the full step).
            if e.is_finite() && alpha == 1.0 && (e - e0).abs() <= 1e-12 * e0.abs() {
                let at_trial = system.evaluate(&trial, trial_pairs, load, inertia, None);
                if relative_residual(system, &at_trial.gradient, at_trial.force_scale) < residual {
                    accepted = true;
                    accepted_energy = e;
                    pairs_at_x = Some(at_trial.constraints);
                    break;
                }
            }
            alpha *= 0.5;
        }
        if accepted && alpha == 1.0 && crawling {
            let mut scale = 1.0;
            while 2.0 * scale <= reachable {
                let next = 2.0 * scale;
                let longer: Vec<V> = x.iter().zip(&dx).map(|(a, d)| a + d * next).collect();
                let pairs = system.contact.constraints_among(&candidates, &longer);
                let e = system.energy_with(&longer, &pairs, load, inertia);
                ws.stats.energy_evaluations += 1;
                if !(e < accepted_energy) {
                    break;
                }
                accepted_energy = e;
                scale = next;
                trial = longer;
                pairs_at_x = Some(pairs);
            }
            alpha = scale;
        }
        ws.stats.line_search += t4.elapsed();
        tracing::debug!(
            iteration = ws.stats.iterations,
            residual,
            contacts = eval.constraints.len(),
            worst_node = worst_node(system, &eval.gradient),
            tried_exact = exact,
            model = ?used,
            cg = ?cg,
            radius,
            shift,
            ccd = bounded,
            alpha,
            step = longest * alpha,
            energy = e0,
            "newton step"
        );
        if let (Some((slope, quadratic, length)), Some(r)) = (predicted, radius.as_mut()) {
            // The radius judges the model on what it modelled: the pairs that the step
            // brought into the band made up a third to three quarters of the worst
            // predictions' miss on the study-size scene; the line search has judged them.
            // (The accepted step's pairs; none where no step was accepted.)
            let ratio = match &pairs_at_x {
                Some(after) => {
                    let entering = system.contact.energy_entering(&eval.constraints, after, &trial);
                    (accepted_energy - entering - e0) / (alpha * slope + alpha * alpha * quadratic)
                }
                None => f64::NAN,
            };
            *r = trust_region::next_radius(*r, alpha * length, ratio);
        }
        // The exact Hessian while its steps are taken whole, or as the trust region's model
        // once it has proved indefinite; from projected once a whole step has stopped halving
        // the residual (linear convergence setting in).
        let full = accepted && alpha >= 1.0;
        if used == Model::Exact {
            exact_backoff = 1;
        }
        exact_wait = exact_wait.saturating_sub(1);
        exact = match used {
            Model::Exact => full,
            Model::TrustRegion => true,
            Model::Projected => full && slow,
        };
        ws.exact_hint = exact;
        previous_residual = residual;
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

/// The residual to stop at: `tolerance`, or while a lumen misses its volume, a tenth of the
/// force residual that its next multiplier update `lambda -= rho (V - V*)` will cause
/// (an inexact augmented Lagrangian: solving tighter is undone by that update), but no more
/// than 1e-3: the rounds judge feasibility from these states, so they must be near equilibria.
fn tolerance(tolerance: f64, load: &Load, eval: &Evaluation) -> f64 {
    let mut disturbance: f64 = 0.0;
    for ((vl, v), gv) in load.volumes.iter().zip(&eval.volumes).zip(&eval.volume_gradients) {
        let error = v - vl.target;
        if error.abs() > vl.allowed {
            let largest = gv.iter().map(|g| g.amax()).fold(0.0, f64::max);
            disturbance = disturbance.max(vl.rho * error.abs() * largest);
        }
    }
    tolerance.max((0.1 * disturbance / eval.force_scale.max(1e-300)).min(1e-3))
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
