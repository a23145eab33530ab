//! The worker's side of the lease protocol: register, fetch and cache problem definitions
//! by digest, lease with a long poll, evaluate, submit, heartbeat; reconnect with capped
//! exponential backoff whenever the coordinator is away, and hand leases back on shutdown.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};
use tonic::{Code, Request, Status};
use tracing::{info, warn};

use crate::evaluator::{self, Evaluator};
use brachyfit_case::bundle::Bundle;
use brachyfit_common::outcome::Unscored;
use brachyfit_common::problem::{ProblemSpec, is_digest};
use brachyfit_proto::v1::work_client::WorkClient;
use brachyfit_proto::v1::*;

#[derive(Clone, Debug)]
pub struct Settings {
    pub coordinator: String,
    pub token: String,
    pub name: String,
    pub cache: PathBuf,
    pub max_tasks: u32,
    /// Give up after the coordinator has been unreachable this long.
    pub give_up_after: Duration,
    pub max_backoff: Duration,
    /// CA certificate (PEM) to verify a TLS coordinator.
    pub ca: Option<Vec<u8>>,
    /// Threads for one evaluation: a worker per core at 1, or one per node or Slurm task
    /// using all of its CPUs.
    pub threads: usize,
}

type Auth = Box<dyn Fn(Request<()>) -> Result<Request<()>, Status> + Send + Sync>;
type Client = WorkClient<InterceptedService<Channel, AuthInterceptor>>;

#[derive(Clone)]
pub struct AuthInterceptor(Arc<Auth>);

impl tonic::service::Interceptor for AuthInterceptor {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        (self.0)(request)
    }
}

fn auth(token: &str) -> Result<AuthInterceptor> {
    let value: tonic::metadata::MetadataValue<_> = format!("Bearer {token}")
        .parse()
        .map_err(|_| anyhow!("the token contains characters not allowed in a header"))?;
    Ok(AuthInterceptor(Arc::new(Box::new(move |mut r: Request<()>| {
        r.metadata_mut().insert("authorization", value.clone());
        Ok(r)
    }))))
}

/// Fatal refusals end the worker; anything else is retried after a backoff.
fn is_fatal(status: &Status) -> bool {
    matches!(status.code(), Code::Unauthenticated | Code::PermissionDenied)
}

/// The current registration and the leases being evaluated, shared with the heartbeat
/// task and the shutdown path.
#[derive(Default)]
struct InFlight {
    worker_id: String,
    leases: Vec<u64>,
}

struct Held {
    problems: HashMap<String, Arc<dyn Evaluator>>,
}

/// Runs until `stop` resolves or the coordinator stays unreachable past the limit.
pub async fn run(settings: Settings, stop: impl std::future::Future<Output = ()>) -> Result<()> {
    // Before registering, so that a CPU known to round otherwise is named as such and never
    // counted among the coordinator's workers.
    brachyfit_fem::arithmetic::check()?;
    tokio::pin!(stop);
    let mut held = Held { problems: HashMap::new() };
    std::fs::create_dir_all(&settings.cache)
        .with_context(|| format!("creating problem cache {}", settings.cache.display()))?;
    // Mistakes of configuration end the worker here, named, rather than being retried as
    // an unreachable coordinator until `give_up_after`.
    let probe = settings.cache.join(format!(".probe.{}", std::process::id()));
    std::fs::write(&probe, b"")
        .with_context(|| format!("problem cache {} is not writable", settings.cache.display()))?;
    let _ = std::fs::remove_file(&probe);
    endpoint(&settings)?;
    let mut backoff = Duration::from_millis(100);
    // Tokio's clock, which a test can pause and advance.
    let mut unreachable_since: Option<tokio::time::Instant> = None;
    let in_flight: Arc<Mutex<InFlight>> = Arc::new(Mutex::new(InFlight::default()));
    loop {
        let session = session(&settings, &mut held, in_flight.clone());
        let outcome = tokio::select! {
            r = session => r,
            _ = &mut stop => {
                release_in_flight(&settings, &in_flight).await;
                info!("stopped");
                return Ok(());
            }
        };
        match outcome {
            Ok(()) => return Ok(()),
            Err(SessionEnd::Fatal(e)) => return Err(e),
            Err(SessionEnd::Retry(e, worked)) => {
                if worked {
                    backoff = Duration::from_millis(100);
                    unreachable_since = None;
                }
                let since = *unreachable_since.get_or_insert_with(tokio::time::Instant::now);
                if since.elapsed() > settings.give_up_after {
                    bail!("coordinator unreachable for {:?}, giving up: {e:#}", since.elapsed());
                }
                warn!("coordinator session ended ({e:#}); retrying in {backoff:?}");
                tokio::select! {
                    _ = tokio::time::sleep(backoff) => {}
                    _ = &mut stop => return Ok(()),
                }
                backoff = (backoff * 2).min(settings.max_backoff);
            }
        }
    }
}

enum SessionEnd {
    Fatal(anyhow::Error),
    /// The error, and whether the session did any work before it (resets the backoff).
    Retry(anyhow::Error, bool),
}

/// The coordinator's endpoint, with TLS where the address asks for it; any error is one of
/// configuration (`--coordinator`, `--ca-file`), which trying again cannot mend.
fn endpoint(settings: &Settings) -> Result<Endpoint> {
    Ok(brachyfit_proto::endpoint::endpoint(&settings.coordinator, settings.ca.as_deref())?)
}

async fn connect(settings: &Settings) -> Result<Client> {
    let channel =
        endpoint(settings)?.connect().await.with_context(|| format!("connecting to {}", settings.coordinator))?;
    Ok(WorkClient::with_interceptor(channel, auth(&settings.token)?))
}

async fn session(settings: &Settings, held: &mut Held, in_flight: Arc<Mutex<InFlight>>) -> Result<(), SessionEnd> {
    let retry = |worked: bool| move |e: anyhow::Error| SessionEnd::Retry(e, worked);
    let mut client = connect(settings).await.map_err(retry(false))?;
    let reply = client
        .register(RegisterRequest {
            worker_name: settings.name.clone(),
            protocol_version: brachyfit_proto::PROTOCOL_VERSION,
            evaluator_version: brachyfit_case::EVALUATOR.into(),
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()) as u32,
            arithmetic: brachyfit_fem::arithmetic::fingerprint().into(),
        })
        .await
        .map_err(|s| {
            // A failed precondition at registration refuses the worker as built (another
            // protocol, evaluator build or arithmetic): trying again cannot change it.
            if is_fatal(&s) || s.code() == Code::FailedPrecondition {
                SessionEnd::Fatal(anyhow!("registration refused: {}", s.message()))
            } else {
                SessionEnd::Retry(s.into(), false)
            }
        })?
        .into_inner();
    let id = reply.worker_id;
    in_flight.lock().expect("in-flight list").worker_id = id.clone();
    let heartbeat_every = Duration::from_millis(reply.heartbeat_interval_ms.max(100) as u64);
    info!(worker = %id, "registered");
    let heartbeats = {
        let mut hb = client.clone();
        let id = id.clone();
        let in_flight = in_flight.clone();
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(heartbeat_every).await;
                let ids = in_flight.lock().expect("in-flight list").leases.clone();
                if !ids.is_empty() {
                    let _ = hb.heartbeat(HeartbeatRequest { worker_id: id.clone(), lease_ids: ids }).await;
                }
            }
        })
    };
    let result = serve(settings, held, &mut client, &id, &in_flight, reply.problems).await;
    heartbeats.abort();
    result
}

async fn serve(
    settings: &Settings,
    held: &mut Held,
    client: &mut Client,
    id: &str,
    in_flight: &Arc<Mutex<InFlight>>,
    mut wanted: Vec<String>,
) -> Result<(), SessionEnd> {
    let mut worked = false;
    let status_end = |s: Status, worked: bool| {
        if is_fatal(&s) {
            SessionEnd::Fatal(anyhow!("refused: {}", s.message()))
        } else {
            SessionEnd::Retry(s.into(), worked)
        }
    };
    loop {
        for digest in std::mem::take(&mut wanted) {
            if let std::collections::hash_map::Entry::Vacant(slot) = held.problems.entry(digest) {
                let spec = fetch(settings, client, slot.key()).await.map_err(|e| SessionEnd::Retry(e, worked))?;
                let scene = match spec.scene() {
                    Some(scene) => {
                        Some(fetch_scene(settings, client, scene).await.map_err(|e| SessionEnd::Retry(e, worked))?)
                    }
                    None => None,
                };
                // Preparing a scene's targets takes a second or so: off the runtime's threads.
                let threads = settings.threads;
                let evaluator = tokio::task::spawn_blocking(move || evaluator::for_problem(&spec, scene, threads))
                    .await
                    .map_err(|e| SessionEnd::Fatal(anyhow!("preparing the evaluator panicked: {e}")))?
                    .map_err(|e| SessionEnd::Fatal(e.into()))?;
                slot.insert(Arc::from(evaluator));
            }
        }
        let problems: Vec<String> = held.problems.keys().cloned().collect();
        let reply = client
            .lease(LeaseRequest { worker_id: id.into(), problems, max_tasks: settings.max_tasks, wait_ms: 10_000 })
            .await
            .map_err(|s| status_end(s, worked))?
            .into_inner();
        wanted = reply.other_problems;
        worked = true;
        // Results go back as soon as each is computed, without waiting for the previous
        // one's acknowledgement: commits are grouped on the coordinator, so the lease's
        // results share fsyncs. All are acknowledged before the next lease.
        let mut submits = tokio::task::JoinSet::new();
        // Every task of the lease is held from now on, not only the one being evaluated: a
        // task waiting its turn behind simulations of minutes would otherwise expire, be
        // leased again elsewhere and be computed twice.
        in_flight.lock().expect("in-flight list").leases.extend(reply.tasks.iter().map(|t| t.lease_id));
        for task in reply.tasks {
            let evaluator = held.problems.get(&task.problem).cloned();
            let params = task.params.clone();
            let start = Instant::now();
            let result = match evaluator {
                Some(e) => tokio::task::spawn_blocking(move || e.evaluate(&params))
                    .await
                    .unwrap_or_else(|e| Err(Unscored::Failed(format!("evaluation panicked: {e}")))),
                None => Err(Unscored::Failed(format!("worker does not hold problem {}", task.problem))),
            };
            let seconds = start.elapsed().as_secs_f64();
            let (objectives, violation, error, details, timed_out) = match result {
                Ok(r) => (r.objectives, r.violation, String::new(), r.details.unwrap_or_default(), false),
                Err(u) => (Vec::new(), 0.0, u.reason().to_string(), String::new(), matches!(u, Unscored::WallClock(_))),
            };
            let request = SubmitRequest {
                worker_id: id.into(),
                lease_id: task.lease_id,
                run_id: task.run_id,
                generation: task.generation,
                index: task.index,
                objectives,
                violation,
                error,
                seconds,
                problem: task.problem.clone(),
                details,
                timed_out,
            };
            let mut client = client.clone();
            let in_flight = in_flight.clone();
            submits.spawn(async move {
                let reply = client.submit(request).await?.into_inner();
                in_flight.lock().expect("in-flight list").leases.retain(|l| *l != task.lease_id);
                if !reply.accepted && timed_out {
                    info!(lease = task.lease_id, reason = %reply.reason, "not a result");
                } else if !reply.accepted {
                    warn!(lease = task.lease_id, reason = %reply.reason, "result refused");
                }
                Ok::<(), Status>(())
            });
        }
        while let Some(done) = submits.join_next().await {
            match done {
                Ok(Ok(())) => {}
                Ok(Err(s)) => return Err(status_end(s, worked)),
                Err(e) => return Err(SessionEnd::Retry(anyhow!("submit task failed: {e}"), worked)),
            }
        }
    }
}

/// The problem definition with `digest`, from the local cache or the coordinator; either
/// way verified against the digest before use.
async fn fetch(settings: &Settings, client: &mut Client, digest: &str) -> Result<ProblemSpec> {
    if !is_digest(digest) {
        bail!("coordinator named a malformed problem digest {digest:?}");
    }
    let path = settings.cache.join(format!("{digest}.json"));
    if let Ok(bytes) = std::fs::read(&path) {
        match ProblemSpec::verified(&bytes, digest) {
            Ok(spec) => return Ok(spec),
            Err(e) => warn!("cached problem {} is unusable ({e}); fetching again", path.display()),
        }
    }
    let stream = client.fetch_problem(FetchProblemRequest { digest: digest.into() }).await?.into_inner();
    let bytes = collect(stream, digest).await?;
    let spec = ProblemSpec::verified(&bytes, digest)?;
    cache(&path, &bytes)?;
    info!(problem = digest, "problem fetched");
    Ok(spec)
}

/// The scene bundle with `digest`, from the local cache or the coordinator, checked whole.
async fn fetch_scene(settings: &Settings, client: &mut Client, digest: &str) -> Result<Bundle> {
    if !is_digest(digest) {
        bail!("a problem named a malformed scene digest {digest:?}");
    }
    let path = settings.cache.join(format!("{digest}.scene"));
    let check = |bytes: Vec<u8>| {
        let digest = digest.to_owned();
        tokio::task::spawn_blocking(move || Bundle::from_file_bytes(&bytes, Some(&digest)).map(|(b, _)| (b, bytes)))
    };
    if let Ok(bytes) = std::fs::read(&path) {
        match check(bytes).await? {
            Ok((bundle, _)) => return Ok(bundle),
            Err(e) => warn!("cached scene {} is unusable ({e}); fetching again", path.display()),
        }
    }
    let stream = client.fetch_scene(FetchSceneRequest { digest: digest.into() }).await?.into_inner();
    let bytes = collect(stream, digest).await?;
    let (bundle, bytes) = check(bytes).await?.map_err(|e| anyhow!("scene {digest} from the coordinator: {e}"))?;
    cache(&path, &bytes)?;
    info!(scene = digest, bytes = bytes.len(), "scene fetched");
    Ok(bundle)
}

async fn collect(mut stream: tonic::Streaming<ProblemChunk>, digest: &str) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    while let Some(chunk) = stream.message().await? {
        bytes.extend_from_slice(&chunk.data);
        if bytes.len() as u64 > chunk.total_size {
            bail!("{digest}: more bytes than announced");
        }
    }
    Ok(bytes)
}

/// Several workers may share a cache directory: each writes its own temporary file and
/// renames it into place.
fn cache(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!("{name}.{}.tmp", std::process::id()));
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {}", tmp.display()))
}

/// On shutdown: hand back the leases still held, so their tasks go out at once instead of
/// waiting for expiry. Best effort: the coordinator may be gone.
async fn release_in_flight(settings: &Settings, in_flight: &Arc<Mutex<InFlight>>) {
    let (worker_id, ids) = {
        let f = in_flight.lock().expect("in-flight list");
        (f.worker_id.clone(), f.leases.clone())
    };
    if ids.is_empty() {
        return;
    }
    if let Ok(mut client) = connect(settings).await {
        let _ =
            tokio::time::timeout(Duration::from_secs(5), client.release(ReleaseRequest { worker_id, lease_ids: ids }))
                .await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A worker's settings for `coordinator`, retrying for five minutes.
    fn probe(coordinator: &str, ca: Option<&[u8]>, cache: &std::path::Path) -> Settings {
        Settings {
            coordinator: coordinator.into(),
            token: "token".into(),
            name: "probe".into(),
            cache: cache.to_path_buf(),
            max_tasks: 1,
            give_up_after: Duration::from_secs(300),
            max_backoff: Duration::from_secs(30),
            ca: ca.map(<[u8]>::to_vec),
            threads: 1,
        }
    }

    /// A mistaken address or CA file (`brachyfit_proto::endpoint` words each) ends the
    /// worker at once, before any attempt to connect, instead of being retried as an
    /// unreachable coordinator.
    #[tokio::test(start_paused = true)]
    async fn a_mistaken_address_or_ca_file_ends_the_worker_at_once() {
        let cache = std::env::temp_dir().join(format!("brachyfit-address-{}", std::process::id()));
        for (coordinator, ca, want) in [
            ("head-node:7070", None, "needs its scheme, http:// or https://"),
            ("https://head-node:7070", None, "needs --ca-file"),
            ("https://head-node:7070", Some(&b"not a certificate"[..]), "--ca-file: holds no PEM certificate"),
        ] {
            let started = tokio::time::Instant::now();
            let error = format!("{:#}", run(probe(coordinator, ca, &cache), std::future::pending()).await.unwrap_err());
            assert!(error.contains(want) && !error.contains("giving up"), "{coordinator}: {error}");
            assert_eq!(started.elapsed(), Duration::ZERO, "{coordinator}: not retried");
        }
        let _ = std::fs::remove_dir_all(&cache);
    }

    /// While a coordinator restarts, a worker keeps trying for `give_up_after` (ten minutes
    /// by default; here five, on tokio's paused clock), at most `max_backoff` apart, so it
    /// is back within that of the coordinator's return; then it gives up.
    #[tokio::test(start_paused = true)]
    async fn an_unreachable_coordinator_is_retried_with_capped_backoff_until_the_limit() {
        let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let cache = std::env::temp_dir().join(format!("brachyfit-backoff-{}", std::process::id()));
        let settings = probe(&format!("http://127.0.0.1:{closed}"), None, &cache);
        let started = tokio::time::Instant::now();
        let error = run(settings, std::future::pending()).await.unwrap_err();
        let waited = started.elapsed();
        let _ = std::fs::remove_dir_all(&cache);
        assert!(format!("{error:#}").contains("giving up"), "{error:#}");
        // Doubling without the cap would pass 300 s only at 409 s (0.1 s times 2^12).
        assert!(waited >= Duration::from_secs(300) && waited <= Duration::from_secs(340), "gave up after {waited:?}");
    }
}
