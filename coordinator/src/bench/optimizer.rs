//! `brachyfit bench optimizer`: MAMaLGaM on problems with known fronts, scored by the
//! hypervolume of its final archive relative to the true front's, over several seeds.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;

use crate::optimizer::{Config, Mamalgam};
use brachyfit_common::benchmark::{Benchmark, Kind};
use brachyfit_common::hypervolume::hypervolume_2d;
use brachyfit_common::outcome::Outcome;

pub use crate::quality::BENCHMARK_REFERENCE as REFERENCE;
/// Samples of the true front for its hypervolume: error below 1e-6 relative.
const FRONT_SAMPLES: usize = 1_000_001;

pub struct Options {
    pub problems: Vec<Kind>,
    pub dims: usize,
    pub budgets: Vec<u64>,
    pub seeds: u64,
    pub front_out: Option<PathBuf>,
    pub population_size: Option<usize>,
    pub clusters: Option<usize>,
    pub threads: usize,
}

#[derive(Debug, Serialize)]
pub struct Row {
    pub problem: String,
    pub dims: usize,
    pub budget: u64,
    pub seeds: u64,
    pub population_size: usize,
    pub clusters: usize,
    pub true_hv: f64,
    pub hv_median: f64,
    pub hv_min: f64,
    pub hv_max: f64,
    pub ratio_median: f64,
    pub ratio_min: f64,
    pub ratio_max: f64,
    pub front_points_median: f64,
    pub seconds_per_run_median: f64,
}

struct SeedResult {
    hv: f64,
    front: Vec<[f64; 2]>,
    seconds: f64,
}

/// Runs one seeded optimisation to its budget and returns its final non-dominated set.
pub fn optimise(problem: &Benchmark, config: Config, seed: u64) -> Result<(Mamalgam, Vec<[f64; 2]>)> {
    let mut opt = Mamalgam::new(problem.space(), 2, config, seed)?;
    while !opt.is_finished() {
        let batch: Vec<(usize, Vec<f64>)> = opt.ask().iter().map(|c| (c.index, c.params.clone())).collect();
        for (index, x) in batch {
            let f = problem.evaluate(&x)?;
            opt.tell(index, Outcome::feasible(f.to_vec()))?;
        }
    }
    let mut front: Vec<[f64; 2]> = opt.archive().iter().map(|e| [e.objectives[0], e.objectives[1]]).collect();
    front.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    Ok((opt, front))
}

/// Over the seeds, of which there is at least one.
fn median(v: &mut [f64]) -> f64 {
    super::median(v).unwrap_or(f64::NAN)
}

/// Writes `f1,f2` rows through a temporary file, so an interrupted run leaves no torn file.
fn write_front(path: &Path, front: &[[f64; 2]]) -> Result<()> {
    let mut text = String::from("f1,f2\n");
    for p in front {
        text.push_str(&format!("{},{}\n", p[0], p[1]));
    }
    let tmp = path.with_extension("csv.tmp");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
}

pub fn run(opts: &Options) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    for &budget in &opts.budgets {
        for &kind in &opts.problems {
            let problem = Benchmark::new(kind, opts.dims)?;
            let true_hv = hypervolume_2d(&problem.true_front(FRONT_SAMPLES), REFERENCE);
            let config =
                Config { budget, population_size: opts.population_size, clusters: opts.clusters, ..Config::default() };
            // Validate the settings once before spawning threads.
            let settings = Mamalgam::new(problem.space(), 2, config.clone(), 0)?.settings().clone();
            let seeds: Vec<u64> = (1..=opts.seeds).collect();
            let results = run_seeds(&problem, &config, &seeds, opts.threads)?;
            if let Some(dir) = &opts.front_out {
                let dir = if opts.budgets.len() > 1 { dir.join(budget.to_string()) } else { dir.clone() };
                std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
                for (seed, r) in seeds.iter().zip(&results) {
                    write_front(&dir.join(format!("{kind}-{seed}.csv")), &r.front)?;
                }
            }
            let mut hv: Vec<f64> = results.iter().map(|r| r.hv).collect();
            let mut points: Vec<f64> = results.iter().map(|r| r.front.len() as f64).collect();
            let mut secs: Vec<f64> = results.iter().map(|r| r.seconds).collect();
            let hv_median = median(&mut hv);
            rows.push(Row {
                problem: kind.to_string(),
                dims: opts.dims,
                budget,
                seeds: opts.seeds,
                population_size: settings.population_size,
                clusters: settings.clusters,
                true_hv,
                hv_median,
                hv_min: hv[0],
                hv_max: hv[hv.len() - 1],
                ratio_median: hv_median / true_hv,
                ratio_min: hv[0] / true_hv,
                ratio_max: hv[hv.len() - 1] / true_hv,
                front_points_median: median(&mut points),
                seconds_per_run_median: median(&mut secs),
            });
        }
    }
    Ok(rows)
}

/// Seeds are independent runs: spread them over threads; each result depends only on its
/// seed, so the thread count never changes a figure.
fn run_seeds(problem: &Benchmark, config: &Config, seeds: &[u64], threads: usize) -> Result<Vec<SeedResult>> {
    let threads = threads.max(1).min(seeds.len().max(1));
    let chunks: Vec<Vec<u64>> =
        (0..threads).map(|t| seeds.iter().copied().skip(t).step_by(threads).collect()).collect();
    let per_thread: Vec<Result<Vec<(u64, SeedResult)>>> = std::thread::scope(|scope| {
        let handles: Vec<_> = chunks
            .iter()
            .map(|chunk| {
                scope.spawn(move || {
                    chunk
                        .iter()
                        .map(|&seed| {
                            let start = Instant::now();
                            let (_, front) = optimise(problem, config.clone(), seed)?;
                            let seconds = start.elapsed().as_secs_f64();
                            Ok((seed, SeedResult { hv: hypervolume_2d(&front, REFERENCE), front, seconds }))
                        })
                        .collect()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("benchmark thread panicked")).collect()
    });
    let mut all = Vec::new();
    for r in per_thread {
        all.extend(r?);
    }
    all.sort_by_key(|(seed, _)| *seed);
    Ok(all.into_iter().map(|(_, r)| r).collect())
}

/// The table as printed.
pub fn table(rows: &[Row]) -> String {
    let mut out = format!(
        "{:<8} {:>5} {:>7} {:>5} {:>5} {:>10} {:>10} {:>10} {:>9} {:>9} {:>9} {:>7} {:>8}\n",
        "problem",
        "dims",
        "budget",
        "pop",
        "K",
        "hv_median",
        "hv_min",
        "hv_max",
        "ratio_med",
        "ratio_min",
        "ratio_max",
        "points",
        "s/run"
    );
    for r in rows {
        out.push_str(&format!(
            "{:<8} {:>5} {:>7} {:>5} {:>5} {:>10.6} {:>10.6} {:>10.6} {:>9.4} {:>9.4} {:>9.4} {:>7} {:>8.2}\n",
            r.problem,
            r.dims,
            r.budget,
            r.population_size,
            r.clusters,
            r.hv_median,
            r.hv_min,
            r.hv_max,
            r.ratio_median,
            r.ratio_min,
            r.ratio_max,
            r.front_points_median,
            r.seconds_per_run_median
        ));
    }
    out
}
