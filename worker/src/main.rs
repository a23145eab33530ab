//! `brachyfit-worker`: evaluates parameter vectors.
//!
//! `work` pulls tasks from a coordinator over gRPC. `evaluate` evaluates a built-in
//! problem on JSON lines, one request `{"id": .., "params": [..]}` per input line and one
//! answer `{"id": .., "objectives": [..], "violation": 0}` or `{"id": .., "error": ".."}`
//! per output line: the external-command protocol, so this binary also serves as a
//! reference child for that evaluator.

use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use serde::Deserialize;
use serde_json::{Value, json};

use brachyfit_common::benchmark::{Benchmark, Kind};

#[derive(Parser)]
#[command(name = "brachyfit-worker", version, long_version = long_version(), about = "Evaluates brachyfit parameter vectors")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// `--version`: what the coordinator compares at registration, one a line.
fn long_version() -> &'static str {
    static TEXT: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    TEXT.get_or_init(|| {
        format!(
            "{}\nevaluator {}\narithmetic {}",
            env!("CARGO_PKG_VERSION"),
            brachyfit_case::EVALUATOR,
            brachyfit_fem::arithmetic::fingerprint()
        )
    })
}

#[derive(Subcommand)]
enum Command {
    /// Pull tasks from a coordinator until stopped (SIGTERM or Ctrl-C hands leases back).
    Work {
        /// The coordinator's address, e.g. http://head-node:7070.
        #[arg(long, env = "BRACHYFIT_COORDINATOR")]
        coordinator: String,
        /// File holding the coordinator's bearer token.
        #[arg(long, env = "BRACHYFIT_TOKEN_FILE")]
        token_file: PathBuf,
        /// Name reported to the coordinator (default: host name and process id).
        #[arg(long)]
        name: Option<String>,
        /// Where fetched problem definitions are cached.
        #[arg(long, env = "BRACHYFIT_CACHE", default_value = ".brachyfit-cache")]
        cache: PathBuf,
        /// Tasks leased at a time. One suits simulations that take minutes: a task waiting
        /// in a busy worker's queue is a task an idle worker cannot take. Raise it for
        /// evaluations of milliseconds, where round trips dominate.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
        max_tasks: u32,
        /// Seconds to keep retrying while the coordinator is unreachable.
        #[arg(long, default_value_t = 600)]
        give_up_after: u64,
        /// CA certificate (PEM) to verify a TLS coordinator (`https://` addresses).
        #[arg(long, env = "BRACHYFIT_CA_FILE")]
        ca_file: Option<PathBuf>,
        /// Threads for one simulation (any number gives the same bits): 1 with a worker per
        /// core; a Slurm task's CPUs (`SLURM_CPUS_PER_TASK`) with one worker per task.
        #[arg(long, env = "BRACHYFIT_THREADS", default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=brachyfit_fem::parallel::MAX_THREADS))]
        threads: u64,
    },
    /// Evaluate a benchmark problem on JSON lines from standard input.
    Evaluate {
        /// zdt1, zdt2, zdt3, zdt4, zdt6 or elli1.
        #[arg(long)]
        problem: Kind,
        /// Number of decision variables.
        #[arg(long, default_value_t = 10)]
        dims: usize,
    },
}

#[derive(Deserialize)]
struct Request {
    id: Value,
    params: Vec<f64>,
}

fn answer(problem: &Benchmark, line: &str) -> Value {
    let request: Request = match serde_json::from_str(line) {
        Ok(r) => r,
        Err(e) => {
            let id = serde_json::from_str::<Value>(line).ok().and_then(|v| v.get("id").cloned()).unwrap_or(Value::Null);
            return json!({ "id": id, "error": format!("malformed request: {e}") });
        }
    };
    if let Err(e) = problem.space().validate(&request.params) {
        return json!({ "id": request.id, "error": e.to_string() });
    }
    match problem.evaluate(&request.params) {
        Ok(f) => json!({ "id": request.id, "objectives": f, "violation": 0.0 }),
        Err(e) => json!({ "id": request.id, "error": e.to_string() }),
    }
}

fn main() -> ExitCode {
    let (problem, dims) = match Cli::parse().command {
        Command::Evaluate { problem, dims } => (problem, dims),
        Command::Work { coordinator, token_file, name, cache, max_tasks, give_up_after, ca_file, threads } => {
            return work(Work { coordinator, token_file, name, cache, max_tasks, give_up_after, ca_file, threads });
        }
    };
    let problem = match Benchmark::new(problem, dims) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let stdin = std::io::stdin();
    let mut out = std::io::stdout().lock();
    for line in stdin.lock().lines() {
        let line = match line {
            Ok(l) => l,
            Err(e) => {
                eprintln!("error: reading standard input: {e}");
                return ExitCode::FAILURE;
            }
        };
        if line.trim().is_empty() {
            continue;
        }
        // Flush per answer: the parent waits for each line.
        if writeln!(out, "{}", answer(&problem, &line)).and_then(|_| out.flush()).is_err() {
            return ExitCode::FAILURE;
        }
    }
    ExitCode::SUCCESS
}

struct Work {
    coordinator: String,
    token_file: PathBuf,
    name: Option<String>,
    cache: PathBuf,
    max_tasks: u32,
    give_up_after: u64,
    ca_file: Option<PathBuf>,
    threads: u64,
}

fn work(w: Work) -> ExitCode {
    let Work { coordinator, token_file, name, cache, max_tasks, give_up_after, ca_file, threads } = w;
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    let token = match std::fs::read_to_string(&token_file) {
        Ok(t) if !t.trim().is_empty() => t.trim().to_string(),
        Ok(_) => {
            eprintln!("error: token file {} is empty", token_file.display());
            return ExitCode::FAILURE;
        }
        Err(e) => {
            eprintln!("error: reading token file {}: {e}", token_file.display());
            return ExitCode::FAILURE;
        }
    };
    let ca = match ca_file.map(|p| brachyfit_proto::endpoint::read_ca_file(&p)) {
        Some(Err(e)) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
        Some(Ok(pem)) => Some(pem),
        None => None,
    };
    let name = name.unwrap_or_else(|| {
        let host =
            std::fs::read_to_string("/etc/hostname").map(|h| h.trim().to_string()).unwrap_or_else(|_| "worker".into());
        format!("{host}-{}", std::process::id())
    });
    let settings = brachyfit_worker::pull::Settings {
        coordinator,
        token,
        name,
        cache,
        max_tasks: max_tasks.max(1),
        give_up_after: Duration::from_secs(give_up_after),
        max_backoff: Duration::from_secs(30),
        ca,
        threads: threads as usize,
    };
    let runtime = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: starting the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let outcome = runtime.block_on(brachyfit_worker::pull::run(settings, stop_signal()));
    // The leases are handed back by now. A simulation still running on a blocking thread
    // would hold up dropping the runtime until it ended, minutes past a SIGTERM and so
    // past Slurm's KillWait or docker stop's grace: leave it to the process's exit.
    runtime.shutdown_background();
    match outcome {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// SIGTERM (Slurm's preemption, docker stop) or Ctrl-C.
async fn stop_signal() {
    #[cfg(unix)]
    {
        let mut term =
            tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).expect("SIGTERM handler");
        tokio::select! {
            _ = term.recv() => {}
            _ = tokio::signal::ctrl_c() => {}
        }
    }
    #[cfg(not(unix))]
    let _ = tokio::signal::ctrl_c().await;
}
