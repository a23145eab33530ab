//! Time integration, for comparing with the study's dynamic setup and for charting where
//! each method fails.
//!
//! Implicit Euler is a minimisation per step (energy + inertia, the incremental potential), so
//! it inherits Newton's robustness and the CCD-limited line search. Symplectic Euler is the
//! study's kind of method: explicit, one force evaluation per step, stable only below a
//! critical step; a step that would cross surfaces ends the run as interpenetration.

use crate::elastic::HessianSink;
use crate::newton::{End, NewtonOptions, Workspace, minimize};
use crate::sparse::{Dofs, Factorizer, Matrix, Pattern};
use crate::statics::{Simulation, classify};
use crate::status::Status;
use crate::system::{Inertia, System};
use nalgebra::{Matrix3, Vector3};
use std::sync::Arc;
use std::time::{Duration, Instant};

type V = Vector3<f64>;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mass {
    Lumped,
    Consistent,
}

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Integrator {
    ImplicitEuler,
    SymplecticEuler(Mass),
}

#[derive(Clone, Copy, Debug)]
pub struct DynamicOptions {
    pub integrator: Integrator,
    /// Time step (s).
    pub step: f64,
    pub steps: usize,
    /// Mass-proportional damping (1/s): `f -= damping * M v`.
    pub damping: f64,
    pub newton: NewtonOptions,
    pub wall_clock: Duration,
}

/// Runs `steps` steps from rest at the start state under the full load.
pub fn run(system: &System, options: &DynamicOptions) -> Simulation {
    crate::set_threads(1);
    let started = Instant::now();
    let deadline = started + options.wall_clock;
    let mut x = system.start.clone();
    let mut v = vec![V::zeros(); system.node_count];
    let mut ws = Workspace::default();
    let mut load = system.final_load();
    let h = options.step;
    let consistent = match options.integrator {
        Integrator::SymplecticEuler(Mass::Consistent) => ConsistentMass::new(system),
        _ => None,
    };
    let mut status = None;
    let mut steps_done = 0;
    for _ in 0..options.steps {
        if Instant::now() > deadline {
            status = Some(Status::Timeout { residual: f64::NAN, seconds: started.elapsed().as_secs_f64() });
            break;
        }
        match options.integrator {
            Integrator::ImplicitEuler => {
                let damping = 1.0 / (1.0 + options.damping * h);
                let predicted: Vec<V> = x.iter().zip(&v).map(|(a, b)| a + b * (h * damping)).collect();
                let inertia = Inertia { mass: &system.mass, predicted: &predicted, h };
                let before = x.clone();
                let newton = NewtonOptions { deadline: Some(deadline), ..options.newton };
                match minimize(system, &mut x, &mut load, Some(&inertia), &newton, &mut ws) {
                    End::Converged { .. } => {}
                    End::NonFinite => {
                        status = Some(Status::Diverged { displacement: f64::INFINITY });
                        break;
                    }
                    other => {
                        status = Some(Status::NotConverged { residual: other.residual() });
                        break;
                    }
                }
                for a in 0..system.node_count {
                    v[a] = (x[a] - before[a]) / h;
                }
            }
            Integrator::SymplecticEuler(_) => {
                let constraints = system.contact.constraints(&x);
                let eval = system.evaluate(&x, constraints, &load, None, None);
                if !eval.energy.is_finite() {
                    status = Some(Status::Interpenetration { crossings: system.contact.intersections(&x).max(1) });
                    break;
                }
                let mut accel: Vec<V> = eval.gradient.iter().map(|g| -g).collect();
                match &consistent {
                    Some(m) => m.solve(system, &mut accel),
                    None => {
                        for (a, f) in accel.iter_mut().enumerate() {
                            let m = system.mass[a];
                            *f = if m > 0.0 { *f / m } else { V::zeros() };
                        }
                    }
                }
                for a in 0..system.node_count {
                    for c in 0..3 {
                        if system.dofs.is_free(3 * a + c) {
                            v[a][c] += h * (accel[a][c] - options.damping * v[a][c]);
                        }
                    }
                }
                let dx: Vec<V> = v.iter().map(|vi| vi * h).collect();
                // An explicit step cannot be shortened: if it would cross, the run has failed.
                if system.contact.max_step(&x, &dx) < 1.0 {
                    for a in 0..system.node_count {
                        x[a] += dx[a];
                    }
                    status = Some(Status::Interpenetration { crossings: system.contact.intersections(&x).max(1) });
                    break;
                }
                for a in 0..system.node_count {
                    x[a] += dx[a];
                }
            }
        }
        steps_done += 1;
        let displacement = x.iter().zip(&system.start).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
        if !(displacement.is_finite() && displacement < 100.0 * system.size) {
            status = Some(Status::Diverged { displacement });
            break;
        }
    }
    let status = status.unwrap_or_else(|| classify(system, &x).unwrap_or(Status::Converged { residual: 0.0 }));
    let lumen_volumes = system.lumens.iter().map(|l| system.lumen_volume(l, &x)).collect();
    Simulation {
        status,
        positions: x,
        lumen_volumes,
        lumen_pressures: load.volumes.iter().map(|v| v.lambda).collect(),
        stats: ws.stats,
        increments: steps_done,
        seconds: started.elapsed().as_secs_f64(),
    }
}

/// The consistent mass matrix `rho V / 20 (1 + delta_ab)` of linear tetrahedra, factored once.
struct ConsistentMass {
    factor: crate::sparse::Factor,
}

impl ConsistentMass {
    /// `None` only if the matrix does not factor, which a validated scene rules out.
    fn new(system: &System) -> Option<ConsistentMass> {
        let mut pairs = Vec::new();
        // The mass couples the nodes of each tetrahedron: the standard element's stencil.
        for (b, e) in system.elastic.iter().enumerate() {
            let offset = system.body_nodes(b).start as u32;
            for tet in e.tets() {
                for &i in tet {
                    for &j in tet {
                        if i <= j {
                            pairs.push((i + offset, j + offset));
                        }
                    }
                }
            }
        }
        pairs.sort_unstable();
        pairs.dedup();
        let dofs: &Dofs = &system.dofs;
        let pattern = Arc::new(Pattern::new(dofs, pairs, &[]));
        let mut m = Matrix::new(dofs, &pattern);
        for (b, e) in system.elastic.iter().enumerate() {
            let offset = system.body_nodes(b).start;
            let rho = e.material.density;
            for (t, tet) in e.tets().iter().enumerate() {
                let base = rho * e.reference.volume[t] / 20.0;
                for (k, &i) in tet.iter().enumerate() {
                    for (l, &j) in tet.iter().enumerate() {
                        if i < j || (i == j && k == l) {
                            let s = if i == j { 2.0 * base } else { base };
                            m.add(i as usize + offset, j as usize + offset, &Matrix3::from_diagonal_element(s));
                        }
                    }
                }
            }
        }
        let (factor, shift) = Factorizer::default().factor(&pattern, &m.values, 0.0, 1e4).ok()?;
        (shift == 0.0).then_some(ConsistentMass { factor })
    }

    fn solve(&self, system: &System, force: &mut [V]) {
        let mut rhs = vec![0.0; system.dofs.free()];
        for (a, f) in force.iter().enumerate() {
            for c in 0..3 {
                if let Some(i) = system.dofs.get(a, c) {
                    rhs[i] = f[c];
                }
            }
        }
        self.factor.solve_in_place(&mut rhs);
        for (a, f) in force.iter_mut().enumerate() {
            for c in 0..3 {
                f[c] = system.dofs.get(a, c).map_or(0.0, |i| rhs[i]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generate::ellipsoidal_shell;
    use crate::material::{Material, Model};
    use crate::scene::{Body, Scene};

    fn shell() -> System {
        let mesh = ellipsoidal_shell(V::zeros(), V::new(10.0, 8.0, 12.0), 1.0, 3);
        let mut body = Body::new("shell", mesh.clone(), Material::new(Model::Corotational, 1.0, 0.45));
        body.fixed = mesh.nodes.iter().map(|x| if x.z < -6.0 { 0b111 } else { 0 }).collect();
        body.force = V::new(0.0, 0.0, -0.05);
        System::new(&Scene { bodies: vec![body], ..Default::default() }).unwrap_or_else(|e| panic!("{e}"))
    }

    fn run_with(system: &System, integrator: Integrator, step: f64, steps: usize) -> Status {
        let options = DynamicOptions {
            integrator,
            step,
            steps,
            damping: 0.0,
            newton: NewtonOptions::default(),
            wall_clock: Duration::from_secs(60),
        };
        run(system, &options).status
    }

    #[test]
    fn explicit_fails_above_its_critical_step_and_implicit_does_not() {
        let system = shell();
        // c_d = 61.6 m/s and the 1 mm wall give a critical step near 1.6e-5 s.
        let lumped = Integrator::SymplecticEuler(Mass::Lumped);
        assert!(run_with(&system, lumped, 0.5e-5, 150).is_converged());
        assert!(!run_with(&system, lumped, 5e-5, 150).is_converged());
        assert!(run_with(&system, Integrator::ImplicitEuler, 5e-4, 10).is_converged());
        assert!(run_with(&system, Integrator::SymplecticEuler(Mass::Consistent), 0.2e-5, 50).is_converged());
    }

    #[test]
    fn runs_are_bit_identical() {
        let system = shell();
        let options = DynamicOptions {
            integrator: Integrator::ImplicitEuler,
            step: 1e-3,
            steps: 3,
            damping: 0.0,
            newton: NewtonOptions::default(),
            wall_clock: Duration::from_secs(60),
        };
        let (a, b) = (run(&system, &options), run(&system, &options));
        let bits = |s: &Simulation| s.positions.iter().flat_map(|p| p.iter().map(|c| c.to_bits())).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&b));
    }
}
