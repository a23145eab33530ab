//! The commands that run or talk to a coordinator: `serve` (the daemon), `run` (a
//! coordinator and local worker processes in one command), `study submit`, `status`,
//! `health` and `export`.

use std::io::{IsTerminal, Write};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

use crate::auth::Token;
use crate::dispatch::Dispatcher;
use crate::service::{self, Shared};
use crate::store::Store;
use brachyfit_common::problem::ProblemSpec;
use brachyfit_proto::v1::admin_client::AdminClient;
use brachyfit_proto::v1::{StatusReply, StatusRequest, SubmitStudyRequest};

pub struct ServeOptions {
    pub listen: SocketAddr,
    pub db: PathBuf,
    pub token_file: PathBuf,
    pub lease_timeout: Duration,
    pub heartbeat: Duration,
    /// Certificate and key (PEM) to serve TLS with.
    pub tls: Option<(PathBuf, PathBuf)>,
}

fn server_tls(tls: &Option<(PathBuf, PathBuf)>) -> Result<Option<tonic::transport::ServerTlsConfig>> {
    let Some((cert, key)) = tls else { return Ok(None) };
    let read = |p: &PathBuf| std::fs::read(p).with_context(|| format!("reading {}", p.display()));
    let identity = tonic::transport::Identity::from_pem(read(cert)?, read(key)?);
    Ok(Some(tonic::transport::ServerTlsConfig::new().identity(identity)))
}

/// A channel to a coordinator; `https://` addresses verify the server against `ca_file`.
/// The address and the CA file are checked before connecting (`brachyfit_proto::endpoint`),
/// so a mistake is named by its flag rather than reported as a failed connection.
pub async fn channel(coordinator: &str, ca_file: Option<&Path>) -> Result<Channel> {
    let pem = ca_file.map(brachyfit_proto::endpoint::read_ca_file).transpose()?;
    let endpoint = brachyfit_proto::endpoint::endpoint(coordinator, pem.as_deref())?;
    endpoint.connect().await.with_context(|| format!("connecting to {coordinator}"))
}

/// `brachyfit health`: the coordinator's overall serving status, an error unless serving.
pub async fn health(coordinator: &str, ca_file: Option<&Path>) -> Result<&'static str> {
    use tonic_health::pb::health_check_response::ServingStatus;
    let mut client = tonic_health::pb::health_client::HealthClient::new(channel(coordinator, ca_file).await?);
    let request = tonic::Request::new(tonic_health::pb::HealthCheckRequest { service: String::new() });
    let status = client.check(request).await.with_context(|| format!("health check of {coordinator}"))?;
    match status.into_inner().status() {
        ServingStatus::Serving => Ok("serving"),
        other => bail!("{coordinator} is not serving: {}", other.as_str_name()),
    }
}

/// The token file used when none is named: beside the database.
pub fn default_token_file(db: &Path) -> PathBuf {
    let mut name = db.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".token");
    db.with_file_name(name)
}

async fn start(opts: &ServeOptions) -> Result<(Shared, tokio::net::TcpListener, Token)> {
    // The coordinator's arithmetic is its workers' reference (`identity`).
    brachyfit_fem::arithmetic::check()?;
    // Every listener, loopback or not, requires the token; it is created on first start.
    // The store first: a `--db` that is some other file is refused before the token is
    // written beside it.
    let store = Store::open(&opts.db, true).await?;
    let token = Token::load_or_create(&opts.token_file)?;
    let dispatcher = Dispatcher::load(store, opts.lease_timeout).await?;
    let listener =
        tokio::net::TcpListener::bind(opts.listen).await.with_context(|| format!("listening on {}", opts.listen))?;
    Ok((Shared::new(dispatcher, opts.heartbeat), listener, token))
}

/// `brachyfit serve`: runs until SIGTERM or Ctrl-C.
pub async fn serve(opts: ServeOptions) -> Result<()> {
    let tls = server_tls(&opts.tls)?;
    let (shared, listener, token) = start(&opts).await?;
    println!("listening on {}", listener.local_addr()?);
    service::serve(shared, listener, token, tls, stop_signal()).await
}

pub async fn stop_signal() {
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

pub async fn admin(
    coordinator: &str,
    token_file: &Path,
    ca_file: Option<&Path>,
) -> Result<AdminClient<InterceptedService<Channel, impl tonic::service::Interceptor + Clone>>> {
    let token = Token::read(token_file)?;
    Ok(AdminClient::with_interceptor(channel(coordinator, ca_file).await?, token.attach()))
}

/// Where and how to reach a running coordinator.
pub struct Remote<'a> {
    pub coordinator: &'a str,
    pub token_file: &'a Path,
    pub ca_file: Option<&'a Path>,
}

/// A problem as submitted: its definition and, for a placement, the scene bundle file.
#[derive(Clone)]
pub struct Problem {
    pub spec: ProblemSpec,
    pub scene: Option<Vec<u8>>,
}

impl Problem {
    pub fn benchmark(spec: ProblemSpec) -> Problem {
        Problem { spec, scene: None }
    }
}

pub async fn submit_study(
    remote: &Remote<'_>,
    name: &str,
    problem: &Problem,
    seeds: &[u64],
    budget: u64,
) -> Result<()> {
    let mut client = admin(remote.coordinator, remote.token_file, remote.ca_file).await?;
    let reply = client
        .submit_study(SubmitStudyRequest {
            problem_json: String::from_utf8(problem.spec.canonical_bytes()).expect("JSON is UTF-8"),
            seeds: seeds.to_vec(),
            budget,
            name: name.to_string(),
            scene: problem.scene.clone().unwrap_or_default(),
        })
        .await
        .map_err(|s| anyhow::anyhow!("study refused: {}", s.message()))?
        .into_inner();
    println!("{}", serde_json::json!({ "study": reply.study_id, "runs": reply.run_ids, "problem": reply.problem }));
    Ok(())
}

pub async fn status(remote: &Remote<'_>) -> Result<StatusReply> {
    let mut client = admin(remote.coordinator, remote.token_file, remote.ca_file).await?;
    Ok(client
        .status(StatusRequest {})
        .await
        .map_err(|s| anyhow::anyhow!("status refused: {}", s.message()))?
        .into_inner())
}

pub fn print_status(s: &StatusReply) {
    println!(
        "{:>5} {:>5} {:>6} {:>5} {:>12} {:>8} {:>12} {:>8} {:>10} {:>21} {:>6}",
        "run",
        "study",
        "seed",
        "gen",
        "evaluations",
        "archive",
        "hypervolume",
        "done",
        "s/eval",
        "10%-90% s/eval",
        "stops"
    );
    for r in &s.runs {
        println!(
            "{:>5} {:>5} {:>6} {:>5} {:>5}/{:<6} {:>8} {:>12} {:>8} {:>10.2e} {:>10.2e}-{:<10.2e} {:>6}",
            r.run_id,
            r.study_id,
            r.seed,
            r.generation,
            r.evaluations,
            r.budget,
            r.archive_size,
            r.hypervolume.map_or_else(|| "-".into(), |h| format!("{h:.4}")),
            r.finished,
            r.seconds_per_evaluation_median,
            r.seconds_per_evaluation_p10,
            r.seconds_per_evaluation_p90,
            r.wall_clock_stops
        );
    }
    println!("workers {} live leases {}", s.workers, s.live_leases);
}

pub struct RunOptions {
    pub problem: Problem,
    pub budget: u64,
    pub seed: u64,
    pub db: PathBuf,
    pub workers: usize,
    /// Tasks each local worker leases at a time.
    pub worker_batch: u32,
}

/// `brachyfit run`: a coordinator on a loopback port and `workers` worker processes that go
/// through the same lease protocol; the same command again resumes from the database.
/// A finished placement run also writes its report, beside the database as `STEM-report`.
pub async fn run(opts: RunOptions) -> Result<()> {
    if let Some(done) = run_local(&opts, true).await? {
        let mut written = None;
        if opts.problem.scene.is_some() {
            let stem = opts.db.file_stem().map_or_else(|| "brachyfit".into(), |s| s.to_string_lossy().into_owned());
            let out = opts.db.with_file_name(format!("{stem}-report"));
            if out.exists() {
                eprintln!(
                    "{} exists, so the report was not written again: `brachyfit report --db {} --out DIR` writes it anew",
                    out.display(),
                    opts.db.display()
                );
            } else {
                eprintln!("writing the report to {}", out.display());
                let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
                let o = crate::report::ReportOptions {
                    db: opts.db.clone(),
                    out: out.clone(),
                    solution: None,
                    allow_failed: false,
                    threads,
                };
                crate::report::write_report(&o).await?;
                eprintln!("report written: open {}", out.join("index.html").display());
                written = Some(out);
            }
        }
        println!(
            "{}",
            serde_json::json!({ "run": done.run_id, "evaluations": done.evaluations, "archive": done.archive_size, "seconds": done.seconds, "report": written })
        );
    }
    Ok(())
}

/// The unfinished runs in `store` of `spec`'s problem, or of a placement of the same scene
/// under other settings, each with the flags of `brachyfit run` that resume it.
async fn unfinished_runs_like(store: &Store, spec: &ProblemSpec) -> Result<Vec<String>> {
    let digest = spec.digest();
    let mut found = Vec::new();
    for r in store.runs().await?.into_iter().filter(|r| !r.finished) {
        let mut flags = format!("--seed {} --budget {}", r.seed, r.budget);
        if r.problem != digest {
            let Some(scene) = spec.scene() else { continue };
            let Some(definition) = store.problem(&r.problem).await? else { continue };
            let Ok(ProblemSpec::Placement { scene: theirs, iterations, timeout_seconds, improve_on, .. }) =
                ProblemSpec::from_json(&definition)
            else {
                continue;
            };
            if theirs != scene {
                continue;
            }
            flags += &format!(" --iterations {iterations} --timeout {timeout_seconds}");
            if improve_on.is_none() {
                flags += " --allow-worse-than-start";
            }
        }
        found.push(format!("run {} ({flags})", r.id));
    }
    Ok(found)
}

/// What a local run did.
pub struct LocalReport {
    pub run_id: i64,
    pub evaluations: u64,
    pub archive_size: usize,
    /// Wall time from the first progress check to the end.
    pub seconds: f64,
}

/// The body of `brachyfit run`; `None` when interrupted. `progress` draws the bar.
pub async fn run_local(opts: &RunOptions, progress: bool) -> Result<Option<LocalReport>> {
    let cache = opts.db.with_extension("cache");
    if cache == opts.db {
        bail!(
            "--db {}: the local workers keep their cache beside the store with the extension .cache; \
             name the store otherwise (brachyfit.db, say)",
            opts.db.display()
        );
    }
    let token_file = default_token_file(&opts.db);
    let serve = ServeOptions {
        listen: "127.0.0.1:0".parse().expect("loopback address"),
        db: opts.db.clone(),
        token_file: token_file.clone(),
        lease_timeout: Duration::from_secs(30),
        heartbeat: Duration::from_secs(5),
        tls: None,
    };
    let (shared, listener, token) = start(&serve).await?;
    let spec = &opts.problem.spec;
    let digest = spec.digest();
    let run_id = {
        let mut d = shared.dispatcher.lock().await;
        if let (Some(scene), Some(bytes)) = (spec.scene(), &opts.problem.scene) {
            d.store().put_scene(scene, bytes).await?;
        }
        match d.find_run(&digest, opts.seed, opts.budget) {
            Some(id) => {
                eprintln!("resuming run {id} from {}", opts.db.display());
                id
            }
            None => {
                // A resume typed with other flags starts a new run from nothing; say so
                // while it is cheap to stop, naming what the store already holds.
                let unfinished = unfinished_runs_like(&d.store(), spec).await?;
                let id = d.submit_study("run", spec, &[opts.seed], opts.budget).await?.1[0];
                if !unfinished.is_empty() {
                    eprintln!(
                        "starting run {id} in {}, which also holds unfinished runs of this problem: {}; \
                         to resume one instead, stop this and give its flags",
                        opts.db.display(),
                        unfinished.join(", ")
                    );
                }
                id
            }
        }
    };
    let addr = listener.local_addr()?;
    let exe = std::env::current_exe().context("locating the brachyfit executable")?;
    let worker_exe = exe.with_file_name(format!("brachyfit-worker{}", std::env::consts::EXE_SUFFIX));
    if !worker_exe.exists() {
        bail!("worker executable {} not found beside {}", worker_exe.display(), exe.display());
    }
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(service::serve(shared.clone(), listener, token, None, async {
        let _ = stop_rx.await;
    }));
    let mut children = Vec::new();
    for i in 0..opts.workers.max(1) {
        let child = tokio::process::Command::new(&worker_exe)
            .args(["work", "--coordinator", &format!("http://{addr}"), "--name", &format!("local{i}")])
            .args(["--max-tasks", &opts.worker_batch.to_string()])
            .arg("--token-file")
            .arg(&token_file)
            .arg("--cache")
            .arg(&cache)
            .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()))
            .stdin(Stdio::null())
            .kill_on_drop(true)
            .spawn()
            .with_context(|| format!("starting {}", worker_exe.display()))?;
        children.push(child);
    }
    let started = Instant::now();
    let mut first: Option<u64> = None;
    let tty = progress && std::io::stderr().is_terminal();
    let mut last_line = Instant::now();
    let mut exited: Vec<Option<std::process::ExitStatus>> = vec![None; children.len()];
    let interrupted = loop {
        let (done, evals, budget, hypervolume) = {
            let d = shared.dispatcher.lock().await;
            let s = d.summaries().into_iter().find(|s| s.run_id == run_id).context("run vanished")?;
            (s.finished, s.evaluations, s.budget, s.hypervolume)
        };
        // How far the front has got, for a reader deciding whether the budget still buys.
        let front = hypervolume.map_or_else(String::new, |h| format!(", hypervolume {h:.4}"));
        let base = *first.get_or_insert(evals);
        let secs = started.elapsed().as_secs_f64();
        let rate = (evals - base) as f64 / secs.max(1e-9);
        let eta = remaining(budget.saturating_sub(evals), rate);
        if tty {
            let width = 30usize;
            let filled = ((width as f64 * evals as f64 / budget as f64) as usize).min(width);
            eprint!(
                "\r[{}{}] {evals}/{budget} evaluations{front}  {}  ETA {eta}   ",
                "#".repeat(filled),
                " ".repeat(width - filled),
                pace(rate)
            );
            let _ = std::io::stderr().flush();
        } else if progress && (done || last_line.elapsed() >= Duration::from_secs(10)) {
            // Logs and batch jobs get a line every ten seconds instead of a redrawn bar.
            eprintln!("{evals}/{budget} evaluations{front}, {}, ETA {eta}", pace(rate));
            last_line = Instant::now();
        }
        if done {
            if tty {
                eprintln!();
            }
            break false;
        }
        // A worker ends of itself only on an error it cannot retry (its own message is
        // above, on the same terminal); the others go on, and when none is left nothing
        // would ever evaluate the run.
        for (i, child) in children.iter_mut().enumerate() {
            if exited[i].is_none()
                && let Some(status) = child.try_wait().context("checking a local worker")?
            {
                exited[i] = Some(status);
                eprintln!("{}local worker local{i} exited ({status})", if tty { "\n" } else { "" });
            }
        }
        if exited.iter().all(Option::is_some) {
            let _ = stop_tx.send(());
            server.await.context("server task")??;
            bail!(
                "every local worker exited before the run finished (their errors are above); \
                 it resumes from {} with the same command",
                opts.db.display()
            );
        }
        tokio::select! {
            _ = tokio::time::sleep(Duration::from_millis(200)) => {}
            _ = stop_signal() => { eprintln!("\ninterrupted: the run resumes from {} with the same command", opts.db.display()); break true; }
        }
    };
    for child in &mut children {
        let _ = child.start_kill();
    }
    for child in &mut children {
        let _ = child.wait().await;
    }
    let _ = stop_tx.send(());
    server.await.context("server task")??;
    if interrupted {
        return Ok(None);
    }
    let d = shared.dispatcher.lock().await;
    let s = d.summaries().into_iter().find(|s| s.run_id == run_id).context("run vanished")?;
    Ok(Some(LocalReport {
        run_id,
        evaluations: s.evaluations,
        archive_size: s.archive_size,
        seconds: started.elapsed().as_secs_f64(),
    }))
}

/// The time left at `rate` evaluations a second, in the unit a reader of a run of hours wants;
/// `-` until the first evaluation gives a rate.
fn remaining(left: u64, rate: f64) -> String {
    if rate.is_nan() || rate <= 0.0 {
        return "-".into();
    }
    let s = left as f64 / rate;
    if s < 120.0 {
        format!("{s:.0} s")
    } else if s < 7200.0 {
        format!("{:.0} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

/// Evaluations per second, or seconds per evaluation when they are slower than one a second.
fn pace(rate: f64) -> String {
    if rate >= 1.0 {
        format!("{rate:.0}/s")
    } else if rate > 0.0 {
        format!("{:.0} s each", 1.0 / rate)
    } else {
        "-".into()
    }
}

/// `brachyfit export`: every evaluation of a run, or its final non-dominated set.
pub async fn export(db: &Path, run: i64, what: &str, out: &Path) -> Result<()> {
    let store = Store::open(db, false).await?;
    let Some(row) = store.runs().await?.into_iter().find(|r| r.id == run) else {
        bail!("database {} has no run {run}", db.display());
    };
    let definition = store.problem(&row.problem).await?.with_context(|| format!("run {run}'s problem is missing"))?;
    let spec = ProblemSpec::from_json(&definition).with_context(|| format!("run {run}'s problem"))?;
    // One column per objective: an external problem may have up to 16.
    let m = spec.objectives();
    let header = (1..=m).map(|k| format!("f{k}")).collect::<Vec<_>>().join(",");
    let row = |f: &[f64]| f.iter().map(f64::to_string).collect::<Vec<_>>().join(",");
    let field = |s: &str| s.replace(['"', ',', '\n', '\r'], " ");
    let mut text = String::new();
    match what {
        "front" => {
            let state = store.latest_state(run).await?;
            let mut pts: Vec<&[f64]> = state.archive().iter().map(|e| &e.objectives[..]).collect();
            pts.sort_by(|a, b| {
                a.iter()
                    .zip(b.iter())
                    .map(|(x, y)| x.total_cmp(y))
                    .find(|o| o.is_ne())
                    .unwrap_or(std::cmp::Ordering::Equal)
            });
            text.push_str(&format!("{header}\n"));
            for f in pts {
                text.push_str(&format!("{}\n", row(f)));
            }
        }
        "evaluations" => {
            let space = spec.space()?;
            let rows = store.evaluations(run, None).await?;
            text.push_str(&format!("run,generation,index,status,{header},violation,error,worker,attempt,seconds"));
            for p in space.params() {
                text.push_str(&format!(",{}", p.name));
            }
            text.push_str(",details\n");
            for r in rows {
                let f = r.objectives.as_deref().map_or_else(|| ",".repeat(m - 1), row);
                let (err, worker) = (field(&r.error.unwrap_or_default()), field(&r.worker));
                text.push_str(&format!(
                    "{},{},{},{},{f},{},{err},{worker},{},{}",
                    r.run_id,
                    r.generation,
                    r.index,
                    r.status,
                    r.violation.map_or(String::new(), |v| v.to_string()),
                    r.attempt,
                    r.seconds
                ));
                for x in &r.params {
                    text.push_str(&format!(",{x}"));
                }
                // The evaluator's JSON as one quoted field.
                let details = r.details.unwrap_or_default();
                text.push_str(&format!(",\"{}\"\n", details.replace('"', "\"\"")));
            }
        }
        other => bail!("--what must be `evaluations` or `front`, got `{other}`"),
    }
    brachyfit_case::file::write_atomically(out, |tmp| std::fs::write(tmp, &text).map_err(|e| e.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use brachyfit_common::benchmark::Kind;

    #[tokio::test]
    async fn a_new_run_names_the_unfinished_runs_it_could_have_resumed() {
        let dir = crate::scratch::dir("daemon-unfinished");
        let store = Store::open(&dir.join("runs.db"), true).await.unwrap();
        let scene = "5e".repeat(32);
        store.put_scene(&scene, b"a scene bundle's bytes; this test never reads them").await.unwrap();
        let placement = |scene: &str, iterations, improve_on: Option<Vec<f64>>| ProblemSpec::Placement {
            scene: scene.into(),
            case: "c".into(),
            iterations,
            timeout_seconds: 600.0,
            improve_on,
        };
        let zdt1 = ProblemSpec::Benchmark { problem: Kind::Zdt1, dims: 4 };
        let mut d = Dispatcher::load(store.clone(), Duration::from_secs(60)).await.unwrap();
        d.submit_study("run", &placement(&scene, 600, Some(vec![0.3, 0.1])), &[1], 3000).await.unwrap();
        d.submit_study("run", &placement(&scene, 300, None), &[2], 3000).await.unwrap();
        d.submit_study("run", &zdt1, &[1], 100).await.unwrap();
        assert_eq!(
            unfinished_runs_like(&store, &placement(&scene, 300, Some(vec![0.3, 0.1]))).await.unwrap(),
            [
                "run 1 (--seed 1 --budget 3000 --iterations 600 --timeout 600)",
                "run 2 (--seed 2 --budget 3000 --iterations 300 --timeout 600 --allow-worse-than-start)"
            ]
        );
        assert_eq!(unfinished_runs_like(&store, &zdt1).await.unwrap(), ["run 3 (--seed 1 --budget 100)"]);
        let other_scene = placement(&"a0".repeat(32), 600, None);
        assert!(unfinished_runs_like(&store, &other_scene).await.unwrap().is_empty());
    }

    #[test]
    fn remaining_time_reads_in_the_unit_of_its_size() {
        assert_eq!(remaining(10, 0.0), "-");
        assert_eq!(remaining(10, f64::NAN), "-");
        assert_eq!(remaining(30, 1.0), "30 s");
        assert_eq!(remaining(3000, 1.0), "50 min");
        assert_eq!(remaining(3000, 1.0 / 18.0), "15.0 h");
    }
}
