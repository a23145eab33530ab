//! The default solver: the end state by quasi-static equilibrium, under incremental loading.
//!
//! Loads and lumen volumes ramp over increments; an increment whose Newton solve fails is
//! halved and retried from the last equilibrium. Each lumen volume is met by an augmented
//! Lagrangian whose multiplier is the lumen pressure; a volume that stops responding to its
//! pressure is infeasible (walls against an obstacle), reported with its shortfall.

use crate::newton::{End, NewtonOptions, Stats, Workspace, minimize};
use crate::scene::{Scene, SceneError};
use crate::status::Status;
use crate::system::{Load, System, VolumeLoad};
use nalgebra::Vector3;
use std::time::{Duration, Instant};

type V = Vector3<f64>;

#[derive(Clone, Copy, Debug)]
pub struct StaticOptions {
    /// Increments to start with; failures halve them down to `1 / 2^max_bisections` of the load.
    pub increments: usize,
    pub max_bisections: u32,
    pub newton: NewtonOptions,
    /// Lumen volume tolerance, relative to the target (absolute floor `volume_floor` mm^3).
    pub volume_tolerance: f64,
    pub volume_floor: f64,
    pub max_volume_rounds: usize,
    pub wall_clock: Duration,
    /// Threads for the per-element terms (`parallel`): any number gives the same bits.
    pub threads: usize,
}

impl Default for StaticOptions {
    fn default() -> Self {
        StaticOptions {
            increments: 1,
            max_bisections: 8,
            newton: NewtonOptions::default(),
            volume_tolerance: 1e-4,
            volume_floor: 1e-3,
            max_volume_rounds: 30,
            wall_clock: Duration::from_secs(600),
            threads: 1,
        }
    }
}

/// The end of a simulation.
#[derive(Clone, Debug)]
pub struct Simulation {
    pub status: Status,
    /// Global node positions (bodies, then rigid vertices, then sphere centres).
    pub positions: Vec<V>,
    pub lumen_volumes: Vec<f64>,
    /// Lumen pressures (N/mm^2), the volume constraints' multipliers.
    pub lumen_pressures: Vec<f64>,
    pub stats: Stats,
    pub increments: usize,
    pub seconds: f64,
}

pub fn solve(scene: &Scene, options: &StaticOptions) -> Result<Simulation, SceneError> {
    let system = System::new(scene)?;
    Ok(solve_system(&system, options))
}

pub fn solve_system(system: &System, options: &StaticOptions) -> Simulation {
    crate::set_threads(options.threads);
    let started = Instant::now();
    let deadline = started + options.wall_clock;
    let mut ws = Workspace::default();
    let mut x = system.start.clone();
    let start_volumes: Vec<f64> = system.lumens.iter().map(|l| system.lumen_volume(l, &x)).collect();
    let targets: Vec<f64> = system.lumens.iter().map(|l| l.target).collect();
    let mut lambdas = vec![0.0; targets.len()];
    let mut rhos = vec![0.0; targets.len()];
    let newton = NewtonOptions { deadline: Some(deadline), ..options.newton };
    let mut done = 0.0f64;
    let mut step = 1.0 / options.increments.max(1) as f64;
    let min_step = step / 2f64.powi(options.max_bisections as i32);
    let mut increments = 0;
    let mut last_residual = f64::INFINITY;
    let finish = |status: Status, x: Vec<V>, lambdas: &[f64], rhos: &[f64], ws: &Workspace, increments| {
        let lumen_volumes: Vec<f64> = system.lumens.iter().map(|l| system.lumen_volume(l, &x)).collect();
        // The multiplier estimate of the penalised problem: what the wall feels.
        let lumen_pressures =
            (0..lumen_volumes.len()).map(|k| lambdas[k] - rhos[k] * (lumen_volumes[k] - targets[k])).collect();
        Simulation {
            status,
            positions: x,
            lumen_volumes,
            lumen_pressures,
            stats: ws.stats,
            increments,
            seconds: started.elapsed().as_secs_f64(),
        }
    };
    while done < 1.0 {
        let s = (done + step).min(1.0);
        let last = s >= 1.0;
        let volumes: Vec<VolumeLoad> = (0..targets.len())
            .map(|k| {
                let target = start_volumes[k] + s * (targets[k] - start_volumes[k]);
                let tolerance = if last { options.volume_tolerance } else { 1e-2 };
                let allowed = (tolerance * target.abs()).max(options.volume_floor);
                VolumeLoad { target, lambda: lambdas[k], rho: rhos[k], allowed }
            })
            .collect();
        let mut load = Load { force_scale: s, volumes };
        let mut trial = x.clone();
        let outcome = increment(system, &mut trial, &mut load, options, &newton, &mut ws, last);
        increments += 1;
        match outcome {
            Increment::Done(residual) => {
                x = trial;
                done = s;
                last_residual = residual;
                for k in 0..targets.len() {
                    lambdas[k] = load.volumes[k].lambda;
                    rhos[k] = load.volumes[k].rho;
                }
            }
            Increment::Infeasible => {
                for k in 0..targets.len() {
                    lambdas[k] = load.volumes[k].lambda;
                    rhos[k] = load.volumes[k].rho;
                }
                // Short of the final target, not of this increment's.
                let shortfall = system.lumens.iter().map(|l| (l.target - system.lumen_volume(l, &trial)).abs()).sum();
                return finish(Status::Infeasible { shortfall }, trial, &lambdas, &rhos, &ws, increments);
            }
            Increment::Stuck(end) => {
                let status = Status::NotConverged { residual: end.residual() };
                return finish(status, trial, &lambdas, &rhos, &ws, increments);
            }
            Increment::Failed(end) => {
                if let End::Deadline { residual } = end {
                    let seconds = started.elapsed().as_secs_f64();
                    return finish(Status::Timeout { residual, seconds }, x, &lambdas, &rhos, &ws, increments);
                }
                if let End::Budget { residual } = end {
                    // Smaller increments cannot help a solve with nothing left to spend.
                    return finish(Status::NotConverged { residual }, trial, &lambdas, &rhos, &ws, increments);
                }
                if end == End::NonFinite {
                    return finish(
                        Status::Diverged { displacement: f64::INFINITY },
                        x,
                        &lambdas,
                        &rhos,
                        &ws,
                        increments,
                    );
                }
                if step / 2.0 < min_step {
                    let status = match blocked_shortfall(system, &trial, &load) {
                        Some(shortfall) => Status::Infeasible { shortfall },
                        None => Status::NotConverged { residual: end.residual() },
                    };
                    return finish(status, trial, &lambdas, &rhos, &ws, increments);
                }
                step /= 2.0;
            }
        }
    }
    let displacement = x.iter().zip(&system.start).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
    let status = if !(displacement.is_finite() && displacement < 100.0 * system.size) {
        Status::Diverged { displacement }
    } else {
        classify(system, &x).unwrap_or(Status::Converged { residual: last_residual })
    };
    finish(status, x, &lambdas, &rhos, &ws, increments)
}

/// The total shortfall (mm^3) of the lumens short of their final target by more than 1% that
/// their surroundings hold back: where the contact forces on the wall resist at least half of
/// the lumen pressure's push along the volume's gradient. A lumen short for any other reason
/// (the wall's own stiffness balances the pressure, or nothing balances it yet) is a solver
/// that did not converge, not an infeasible target. Contact only pushes, so a lumen that must
/// shrink is held back only by something inside it.
fn blocked_shortfall(system: &System, x: &[V], load: &Load) -> Option<f64> {
    let constraints = system.contact.constraints(x);
    let mut contact = vec![V::zeros(); system.node_count];
    system.contact.add_gradient(&constraints, x, &mut contact);
    let mut total = 0.0;
    for (lumen, vl) in system.lumens.iter().zip(&load.volumes) {
        let volume = system.lumen_volume(lumen, x);
        let short = lumen.target - volume;
        let pressure = vl.lambda - vl.rho * (volume - vl.target);
        if !(short.abs() > 0.01 * lumen.target.abs().max(1.0)) || short * pressure <= 0.0 {
            continue;
        }
        let gradient = system.lumen_volume_gradient(lumen, x);
        let push: f64 = gradient.iter().map(|g| g.norm_squared()).sum::<f64>() * pressure.abs();
        // The contact energy's gradient along the volume's: how hard the contacts push back.
        let resisted: f64 = contact.iter().zip(&gradient).map(|(c, g)| c.dot(g)).sum::<f64>() * pressure.signum();
        if resisted >= 0.5 * push {
            total += short.abs();
        }
    }
    (total > 0.0).then_some(total)
}

/// Inversion and crossing checks of an end state.
pub fn classify(system: &System, x: &[V]) -> Option<Status> {
    let crossings = system.contact.intersections(x);
    if crossings > 0 {
        return Some(Status::Interpenetration { crossings });
    }
    let mut count = 0;
    let mut min_j = f64::INFINITY;
    for (b, e) in system.elastic.iter().enumerate() {
        let r = e.evaluate(&x[system.body_nodes(b)], None, None);
        count += r.inverted;
        min_j = min_j.min(r.min_volume_ratio);
    }
    (count > 0).then_some(Status::InvertedElements { count, min_volume_ratio: min_j })
}

enum Increment {
    Done(f64),
    Failed(End),
    /// Failed where smaller increments cannot help, with the volume short but not held back.
    Stuck(End),
    Infeasible,
}

/// One load increment: Newton, then multiplier updates until every lumen volume is met
/// (tightly at the last increment, to 1% before it).
fn increment(
    system: &System,
    x: &mut Vec<V>,
    load: &mut Load,
    options: &StaticOptions,
    newton: &NewtonOptions,
    ws: &mut Workspace,
    last: bool,
) -> Increment {
    // Each round starts from the last one's equilibrium, where the exact Hessian is the
    // better guess; a new increment starts from scratch.
    ws.exact_hint = false;
    let mut previous_error: Vec<f64> = vec![f64::INFINITY; load.volumes.len()];
    let mut stalls = 0;
    for round in 0..options.max_volume_rounds.max(1) {
        let end = minimize(system, x, load, None, newton, ws);
        let End::Converged { residual } = end else {
            // Once the pressure has been raised, a solve that fails with the volume still short
            // has failed at the full load after a converged round: smaller increments would
            // only repeat it. Infeasible if the surroundings hold the wall back, else not
            // converged.
            let short = system
                .lumens
                .iter()
                .zip(&load.volumes)
                .any(|(l, v)| (system.lumen_volume(l, x) - v.target).abs() > v.allowed);
            if last && round > 0 && short && !matches!(end, End::Deadline { .. } | End::Budget { .. } | End::NonFinite)
            {
                return match blocked_shortfall(system, x, load) {
                    Some(_) => Increment::Infeasible,
                    None => Increment::Stuck(end),
                };
            }
            return Increment::Failed(end);
        };
        let mut all_met = true;
        let mut stalled = false;
        for (k, lumen) in system.lumens.iter().enumerate() {
            let vl = &mut load.volumes[k];
            let v = system.lumen_volume(lumen, x);
            let error = v - vl.target;
            if error.abs() > vl.allowed {
                all_met = false;
                if error.abs() > 0.5 * previous_error[k] {
                    stalled = true;
                }
                vl.lambda -= vl.rho * error;
            }
            previous_error[k] = error.abs();
        }
        if all_met {
            return Increment::Done(residual);
        }
        stalls = if stalled { stalls + 1 } else { 0 };
        if stalls >= 3 {
            return Increment::Infeasible;
        }
    }
    Increment::Infeasible
}
