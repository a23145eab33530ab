//! `brachyfit bench stability`: where explicit and implicit integration fail on a hollow
//! shell, against the predicted critical step, and whether the quasi-static default holds
//! over the study's whole range of Young's modulus.
//!
//! The predicted critical step of symplectic Euler with lumped mass is `2 / omega_max`,
//! `omega_max^2` the largest eigenvalue of `M^-1 K` (power iteration at rest). Written as
//! `k h_min / c_d` it gives the constant `k` for this element and mesh.

use anyhow::{Context, Result};
use brachyfit_fem::dynamics::{self, DynamicOptions, Integrator, Mass};
use brachyfit_fem::elastic::Curvature;
use brachyfit_fem::generate::ellipsoidal_shell;
use brachyfit_fem::material::{Material, Model};
use brachyfit_fem::newton::NewtonOptions;
use brachyfit_fem::scene::{Body, Scene};
use brachyfit_fem::sparse::Matrix;
use brachyfit_fem::statics::{StaticOptions, solve_system};
use brachyfit_fem::system::System;
use nalgebra::Vector3;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Duration;

pub struct Options {
    pub moduli: Vec<f64>,
    pub steps: Vec<f64>,
    pub explicit_steps: usize,
    pub implicit_steps: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            moduli: (0..=5).map(|k| 1e-3 * 10f64.powi(k)).collect(),
            steps: (0..=10).map(|k| 1e-7 * 10f64.powf(k as f64 / 2.0)).collect(),
            explicit_steps: 200,
            implicit_steps: 20,
        }
    }
}

#[derive(Debug, serde::Serialize)]
pub struct Row {
    pub method: String,
    pub youngs_modulus: f64,
    pub step: f64,
    pub status: String,
    pub magnitude: f64,
    pub steps_done: usize,
    pub seconds: f64,
}

#[derive(Debug, serde::Serialize)]
pub struct Prediction {
    pub youngs_modulus: f64,
    pub wave_speed: f64,
    pub h_min: f64,
    pub critical_step: f64,
    pub k: f64,
    /// Smallest step of the grid at which explicit lumped-mass integration failed.
    pub first_failure: Option<f64>,
}

/// The test body: a hollow ellipsoidal shell (1 mm wall), its lower 10 mm held, loaded by a
/// force proportional to its modulus, so every run deforms it alike (a few per cent strain)
/// and only the time scale changes with `E`.
fn scene(youngs: f64) -> Scene {
    let mesh = ellipsoidal_shell(Vector3::zeros(), Vector3::new(15.0, 12.0, 20.0), 1.0, 4);
    let mut body = Body::new("shell", mesh.clone(), Material::new(Model::Corotational, youngs, 0.45));
    body.fixed = mesh.nodes.iter().map(|x| if x.z < -10.0 { 0b111 } else { 0 }).collect();
    body.force = Vector3::new(0.02, 0.0, -0.05) * youngs;
    Scene { bodies: vec![body], ..Default::default() }
}

fn shortest_edge(scene: &Scene) -> f64 {
    let mesh = &scene.bodies[0].mesh;
    let mut h = f64::INFINITY;
    for tet in &mesh.tets {
        for i in 0..4 {
            for j in i + 1..4 {
                h = h.min((mesh.nodes[tet[i] as usize] - mesh.nodes[tet[j] as usize]).norm());
            }
        }
    }
    h
}

/// `omega_max^2` of `M^-1 K` at rest by power iteration on `M^-1/2 K M^-1/2`.
fn largest_frequency(system: &System) -> f64 {
    let pattern = system.pattern(&[]);
    let mut k = Matrix::new(&system.dofs, &pattern);
    let load = system.final_load();
    system.evaluate(&system.start, Vec::new(), &load, None, Some((&mut k, Curvature::Projected)));
    let n = system.dofs.free();
    let mut inv_sqrt_m = vec![0.0; n];
    for a in 0..system.node_count {
        for c in 0..3 {
            if let Some(i) = system.dofs.get(a, c) {
                inv_sqrt_m[i] = 1.0 / system.mass[a].sqrt();
            }
        }
    }
    let mut v: Vec<f64> = (0..n).map(|i| 1.0 + (i as f64 * 0.618).sin()).collect();
    let mut lambda = 0.0;
    let mut w = vec![0.0; n];
    for _ in 0..300 {
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.iter_mut().for_each(|x| *x /= norm);
        let scaled: Vec<f64> = v.iter().zip(&inv_sqrt_m).map(|(a, b)| a * b).collect();
        k.multiply(&scaled, &mut w);
        w.iter_mut().zip(&inv_sqrt_m).for_each(|(a, b)| *a *= b);
        lambda = v.iter().zip(&w).map(|(a, b)| a * b).sum();
        std::mem::swap(&mut v, &mut w);
    }
    lambda.sqrt()
}

pub fn run(options: &Options, out: &Path) -> Result<(Vec<Row>, Vec<Prediction>)> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let methods = [
        ("explicit-lumped", Integrator::SymplecticEuler(Mass::Lumped)),
        ("explicit-consistent", Integrator::SymplecticEuler(Mass::Consistent)),
        ("implicit-euler", Integrator::ImplicitEuler),
    ];
    let mut rows = Vec::new();
    let mut predictions = Vec::new();
    for &e in &options.moduli {
        let scene = scene(e);
        let system = System::new(&scene)?;
        let statics = solve_system(&system, &StaticOptions::default());
        rows.push(Row {
            method: "quasi-static".into(),
            youngs_modulus: e,
            step: f64::NAN,
            status: statics.status.name().into(),
            magnitude: statics.status.magnitude(),
            steps_done: statics.stats.iterations,
            seconds: statics.seconds,
        });
        for (name, integrator) in methods {
            for &h in &options.steps {
                let steps = if integrator == Integrator::ImplicitEuler {
                    options.implicit_steps
                } else {
                    options.explicit_steps
                };
                let dynamic = DynamicOptions {
                    integrator,
                    step: h,
                    steps,
                    damping: 0.0,
                    newton: NewtonOptions { max_iterations: 50, ..NewtonOptions::default() },
                    wall_clock: Duration::from_secs(60),
                };
                let sim = dynamics::run(&system, &dynamic);
                rows.push(Row {
                    method: name.into(),
                    youngs_modulus: e,
                    step: h,
                    status: sim.status.name().into(),
                    magnitude: sim.status.magnitude(),
                    steps_done: sim.increments,
                    seconds: sim.seconds,
                });
            }
        }
        let c = scene.bodies[0].material.dilatational_wave_speed();
        let h_min = shortest_edge(&scene);
        let critical = 2.0 / largest_frequency(&system);
        let first_failure = rows
            .iter()
            .filter(|r| r.method == "explicit-lumped" && r.youngs_modulus == e && r.status != "converged")
            .map(|r| r.step)
            .fold(None, |m: Option<f64>, h| Some(m.map_or(h, |m| m.min(h))));
        predictions.push(Prediction {
            youngs_modulus: e,
            wave_speed: c,
            h_min,
            critical_step: critical,
            k: critical * c / h_min,
            first_failure,
        });
    }
    let mut csv = String::from("method,youngs_modulus_n_per_mm2,step_s,status,magnitude,steps_done,seconds\n");
    for r in &rows {
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{:.4}",
            r.method, r.youngs_modulus, r.step, r.status, r.magnitude, r.steps_done, r.seconds
        );
    }
    std::fs::write(out.join("stability.csv"), csv)?;
    let mut pcsv = String::from(
        "youngs_modulus_n_per_mm2,wave_speed_mm_per_s,h_min_mm,critical_step_s,k,first_explicit_failure_s\n",
    );
    for p in &predictions {
        let _ = writeln!(
            pcsv,
            "{},{},{},{},{},{}",
            p.youngs_modulus,
            p.wave_speed,
            p.h_min,
            p.critical_step,
            p.k,
            p.first_failure.map_or(String::new(), |h| h.to_string())
        );
    }
    std::fs::write(out.join("critical_step.csv"), pcsv)?;
    std::fs::write(out.join("stability.svg"), chart(options, &rows, &predictions))?;
    Ok((rows, predictions))
}

/// One panel per method: time step (x, log) against Young's modulus (y, log), a filled
/// circle where the run completed, a cross where it failed, and the predicted critical step.
fn chart(options: &Options, rows: &[Row], predictions: &[Prediction]) -> String {
    let methods = ["explicit-lumped", "explicit-consistent", "implicit-euler"];
    let (pw, ph, left, top) = (300.0, 260.0, 70.0, 40.0);
    let width = left + methods.len() as f64 * (pw + 40.0) + 150.0;
    let height = top + ph + 70.0;
    let (h0, h1) = (options.steps[0].log10() - 0.25, options.steps[options.steps.len() - 1].log10() + 0.25);
    let (e0, e1) = (options.moduli[0].log10() - 0.5, options.moduli[options.moduli.len() - 1].log10() + 0.5);
    let mut svg = format!(
        "<svg xmlns='http://www.w3.org/2000/svg' width='{width}' height='{height}' font-family='sans-serif' font-size='12'>\n<rect width='100%' height='100%' fill='white'/>\n"
    );
    for (m, method) in methods.iter().enumerate() {
        let x0 = left + m as f64 * (pw + 40.0);
        let px = |h: f64| x0 + (h.log10() - h0) / (h1 - h0) * pw;
        let py = |e: f64| top + ph - (e.log10() - e0) / (e1 - e0) * ph;
        let _ = writeln!(svg, "<rect x='{x0}' y='{top}' width='{pw}' height='{ph}' fill='none' stroke='black'/>");
        let _ = writeln!(
            svg,
            "<text x='{}' y='{}' text-anchor='middle' font-weight='bold'>{method}</text>",
            x0 + pw / 2.0,
            top - 12.0
        );
        for k in (h0.ceil() as i32)..=(h1.floor() as i32) {
            let x = px(10f64.powi(k));
            let _ = writeln!(
                svg,
                "<line x1='{x}' y1='{}' x2='{x}' y2='{}' stroke='black'/><text x='{x}' y='{}' text-anchor='middle'>1e{k}</text>",
                top + ph,
                top + ph + 5.0,
                top + ph + 18.0
            );
        }
        let _ = writeln!(
            svg,
            "<text x='{}' y='{}' text-anchor='middle'>time step (s)</text>",
            x0 + pw / 2.0,
            top + ph + 36.0
        );
        if m == 0 {
            for k in (e0.ceil() as i32)..=(e1.floor() as i32) {
                let y = py(10f64.powi(k));
                let _ = writeln!(
                    svg,
                    "<line x1='{}' y1='{y}' x2='{x0}' y2='{y}' stroke='black'/><text x='{}' y='{}' text-anchor='end'>1e{k}</text>",
                    x0 - 5.0,
                    x0 - 8.0,
                    y + 4.0
                );
            }
            let _ = writeln!(
                svg,
                "<text transform='translate({},{}) rotate(-90)' text-anchor='middle'>Young's modulus (N/mm²)</text>",
                18.0,
                top + ph / 2.0
            );
        }
        let mut line = String::new();
        for p in predictions {
            let _ = write!(line, "{},{} ", px(p.critical_step).clamp(x0, x0 + pw), py(p.youngs_modulus));
        }
        let _ = writeln!(
            svg,
            "<polyline points='{line}' fill='none' stroke='#1f77b4' stroke-dasharray='5,3' stroke-width='2'/>"
        );
        for r in rows.iter().filter(|r| r.method == *method) {
            let (x, y) = (px(r.step), py(r.youngs_modulus));
            if r.status == "converged" {
                let _ = writeln!(svg, "<circle cx='{x}' cy='{y}' r='4' fill='#2ca02c'/>");
            } else {
                let _ = writeln!(
                    svg,
                    "<path d='M{} {} L{} {} M{} {} L{} {}' stroke='#d62728' stroke-width='2'/>",
                    x - 4.0,
                    y - 4.0,
                    x + 4.0,
                    y + 4.0,
                    x - 4.0,
                    y + 4.0,
                    x + 4.0,
                    y - 4.0
                );
            }
        }
    }
    let lx = left + methods.len() as f64 * (pw + 40.0);
    let _ = writeln!(
        svg,
        "<circle cx='{}' cy='{}' r='4' fill='#2ca02c'/><text x='{}' y='{}'>completed</text>",
        lx,
        top + 10.0,
        lx + 10.0,
        top + 14.0
    );
    let _ = writeln!(
        svg,
        "<path d='M{} {} L{} {} M{} {} L{} {}' stroke='#d62728' stroke-width='2'/><text x='{}' y='{}'>failed</text>",
        lx - 4.0,
        top + 26.0,
        lx + 4.0,
        top + 34.0,
        lx - 4.0,
        top + 34.0,
        lx + 4.0,
        top + 26.0,
        lx + 10.0,
        top + 34.0
    );
    let _ = writeln!(
        svg,
        "<line x1='{}' y1='{}' x2='{}' y2='{}' stroke='#1f77b4' stroke-dasharray='5,3' stroke-width='2'/><text x='{}' y='{}'>predicted critical</text>",
        lx - 8.0,
        top + 50.0,
        lx + 6.0,
        top + 50.0,
        lx + 10.0,
        top + 54.0
    );
    let _ = writeln!(svg, "<text x='{}' y='{}'>explicit step</text>", lx + 10.0, top + 68.0);
    svg += "</svg>\n";
    svg
}
