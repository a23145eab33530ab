//! `brachyfit bench coordinator`: the coordinator's own cost. A benchmark problem whose
//! evaluation takes microseconds, so that the figures are the dispatch, gRPC and SQLite
//! commit path alone: evaluations per second dispatched and persisted, and coordinator CPU
//! per evaluation (the workers are separate processes and not counted).

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;

use crate::daemon::{Problem, RunOptions, run_local};
use brachyfit_common::problem::ProblemSpec;

#[derive(Debug, Serialize)]
pub struct Figures {
    pub workers: usize,
    pub evaluations: u64,
    pub seconds: f64,
    pub evaluations_per_second: f64,
    pub coordinator_cpu_seconds: f64,
    pub coordinator_cpu_microseconds_per_evaluation: f64,
}

/// CPU time (user + system) of this process so far, from /proc (Linux).
fn cpu_seconds() -> Result<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").context("reading /proc/self/stat")?;
    // Fields after the parenthesised command name; utime and stime are the 14th and 15th.
    let rest = stat.rsplit_once(')').map(|(_, r)| r).context("parsing /proc/self/stat")?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields[11].parse::<f64>()? + fields[12].parse::<f64>()?;
    Ok(ticks / 100.0)
}

pub async fn run(spec: ProblemSpec, budget: u64, workers: usize, dir: Option<PathBuf>) -> Result<Figures> {
    let dir =
        dir.unwrap_or_else(|| std::env::temp_dir().join(format!("brachyfit-bench-coordinator-{}", std::process::id())));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let cpu_before = cpu_seconds()?;
    // Microsecond evaluations: leases of several tasks, so round trips do not dominate.
    let opts = RunOptions {
        problem: Problem::benchmark(spec),
        budget,
        seed: 1,
        db: dir.join("bench.db"),
        workers,
        worker_batch: 4,
    };
    let report = run_local(&opts, false).await?.context("interrupted")?;
    let cpu = cpu_seconds()? - cpu_before;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(Figures {
        workers,
        evaluations: report.evaluations,
        seconds: report.seconds,
        evaluations_per_second: report.evaluations as f64 / report.seconds,
        coordinator_cpu_seconds: cpu,
        coordinator_cpu_microseconds_per_evaluation: cpu / report.evaluations as f64 * 1e6,
    })
}
