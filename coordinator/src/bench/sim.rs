//! `brachyfit bench sim`: the default solve on a procedurally built scene of the study's
//! size, and at multiples of it, with the time split by phase.

use anyhow::Result;
use brachyfit_fem::generate::{Applicator, study_scene};
use brachyfit_fem::scene::STUDY_BASES;
use brachyfit_fem::statics::{StaticOptions, solve_system};
use brachyfit_fem::system::System;
use serde::Serialize;

#[derive(Debug, Serialize)]
pub struct Row {
    pub scale: f64,
    /// The vagina-uterus's external force (N).
    pub force: [f64; 3],
    pub applicator: Applicator,
    /// How the organs' bases are held: "anchored" (as in every prepared scene) or "study"
    /// (in z only).
    pub base: &'static str,
    pub nodes: usize,
    pub tets: usize,
    pub rigid_triangles: usize,
    pub status: String,
    pub iterations: usize,
    pub factorizations: usize,
    pub symbolic_analyses: usize,
    pub factorization_attempts: usize,
    pub symbolic_seconds: f64,
    pub exact_attempts: usize,
    pub exact_fallbacks: usize,
    pub trust_region_steps: usize,
    pub cg_iterations: usize,
    pub contacts_at_end: usize,
    /// Median wall time over the repeats (s) and its split in the median run (s).
    pub median_seconds: f64,
    pub assembly: f64,
    pub factorization: f64,
    pub contact: f64,
    pub line_search: f64,
    pub runs: Vec<f64>,
}

/// What may vary in the bench scene.
pub struct SceneChoice {
    /// The vagina-uterus's external force (N); the scene's own if none.
    pub force: Option<[f64; 3]>,
    pub applicator: Applicator,
    /// The study's bases, fixed in z only, without the anchors.
    pub study_base: bool,
}

pub fn run(scales: &[f64], repeats: usize, threads: usize, choice: &SceneChoice) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    let applicator = choice.applicator;
    for &scale in scales {
        let mut scene = study_scene(scale, applicator);
        if let Some(f) = choice.force {
            scene.bodies[0].force = f.into();
        }
        if choice.study_base {
            for (body, height) in scene.bodies.iter_mut().zip(STUDY_BASES) {
                body.fix_base(height, 0.0);
            }
        }
        let system = System::new(&scene)?;
        let mut runs = Vec::new();
        for _ in 0..repeats.max(1) {
            let sim = solve_system(&system, &StaticOptions { threads, ..StaticOptions::default() });
            runs.push(sim);
        }
        let mut order: Vec<usize> = (0..runs.len()).collect();
        order.sort_by(|&a, &b| runs[a].seconds.total_cmp(&runs[b].seconds));
        let median = &runs[order[order.len() / 2]];
        rows.push(Row {
            scale,
            force: scene.bodies[0].force.into(),
            applicator,
            base: if choice.study_base { "study" } else { "anchored" },
            nodes: scene.bodies.iter().map(|b| b.mesh.nodes.len()).sum(),
            tets: scene.bodies.iter().map(|b| b.mesh.tets.len()).sum(),
            rigid_triangles: scene.rigid.iter().map(|r| r.triangles.len()).sum(),
            status: median.status.to_string(),
            iterations: median.stats.iterations,
            factorizations: median.stats.factorizations,
            symbolic_analyses: median.stats.symbolic_analyses,
            factorization_attempts: median.stats.factorization_attempts,
            symbolic_seconds: median.stats.symbolic.as_secs_f64(),
            exact_attempts: median.stats.exact_attempts,
            exact_fallbacks: median.stats.exact_fallbacks,
            trust_region_steps: median.stats.trust_region_steps,
            cg_iterations: median.stats.cg_iterations,
            contacts_at_end: system.contact.constraints(&median.positions).len(),
            median_seconds: median.seconds,
            assembly: median.stats.assembly.as_secs_f64(),
            factorization: median.stats.factorization.as_secs_f64(),
            contact: median.stats.contact.as_secs_f64(),
            line_search: median.stats.line_search.as_secs_f64(),
            runs: runs.iter().map(|r| r.seconds).collect(),
        });
    }
    Ok(rows)
}

pub fn table(rows: &[Row]) -> String {
    let mut out = String::from(
        "scale  nodes   tets  rigid-tris  iters  median s  assembly  factor  contact  line-search  status\n",
    );
    for r in rows {
        out += &format!(
            "{:>5}  {:>5}  {:>5}  {:>10}  {:>5}  {:>8.3}  {:>8.3}  {:>6.3}  {:>7.3}  {:>11.3}  {}\n",
            r.scale,
            r.nodes,
            r.tets,
            r.rigid_triangles,
            r.iterations,
            r.median_seconds,
            r.assembly,
            r.factorization,
            r.contact,
            r.line_search,
            r.status
        );
    }
    out
}
