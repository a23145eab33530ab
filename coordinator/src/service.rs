//! The gRPC face of the dispatcher: the `Work` service workers call and the `Admin`
//! service operators call, both behind a bearer token, plus the server that hosts them.
//! The standard `grpc.health.v1.Health` service answers without the token, so that a
//! container engine, a load balancer or a systemd watchdog can probe the daemon without
//! holding its secret.

use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use tokio::sync::{Mutex, Notify};
use tokio_stream::Stream;
use tonic::{Request, Response, Status};
use tracing::{error, info};

use crate::auth::Token;
use crate::dispatch::{Dispatcher, Report, Verdict};
use brachyfit_case::EVALUATOR;
use brachyfit_case::bundle::Bundle;
use brachyfit_case::evaluation::{Evaluation, Limits};
use brachyfit_common::problem::ProblemSpec;
use brachyfit_fem::arithmetic;
use brachyfit_proto::v1::admin_server::{Admin, AdminServer};
use brachyfit_proto::v1::work_server::{Work, WorkServer};
use brachyfit_proto::v1::*;

/// The most tasks one lease call hands out.
const MAX_TASKS_PER_LEASE: usize = 64;
/// The longest a lease call waits for work.
const MAX_WAIT: Duration = Duration::from_secs(30);
const CHUNK: usize = 64 * 1024;
/// The largest scene bundle a study may bring (the study's size compresses to a few MB).
const MAX_SCENE_BYTES: usize = 256 << 20;

#[derive(Clone)]
pub struct Shared {
    pub dispatcher: Arc<Mutex<Dispatcher>>,
    /// Woken whenever tasks may have become free.
    pub work_available: Arc<Notify>,
    pub heartbeat_interval: Duration,
}

impl Shared {
    pub fn new(dispatcher: Dispatcher, heartbeat_interval: Duration) -> Self {
        Self {
            dispatcher: Arc::new(Mutex::new(dispatcher)),
            work_available: Arc::new(Notify::new()),
            heartbeat_interval,
        }
    }
}

fn worker_id() -> String {
    use rand::Rng;
    let mut rng = rand::rng();
    (0..16).map(|_| format!("{:x}", rng.random_range(0..16u8))).collect()
}

#[tonic::async_trait]
impl Work for Shared {
    async fn register(&self, request: Request<RegisterRequest>) -> Result<Response<RegisterReply>, Status> {
        let r = request.into_inner();
        if r.protocol_version != brachyfit_proto::PROTOCOL_VERSION {
            return Err(Status::failed_precondition(format!(
                "protocol version {} refused: this coordinator speaks version {}",
                r.protocol_version,
                brachyfit_proto::PROTOCOL_VERSION
            )));
        }
        // A result computed by other code, or by the same code on a machine that rounds
        // otherwise, would break the run's reproducibility.
        if r.evaluator_version != EVALUATOR {
            return Err(Status::failed_precondition(format!(
                "evaluator version {} refused: this coordinator's runs need version {EVALUATOR} \
                 (workers are built from the coordinator's sources, lock file and compiler)",
                r.evaluator_version
            )));
        }
        if r.arithmetic != arithmetic::fingerprint() {
            return Err(Status::failed_precondition(format!(
                "arithmetic {} refused: this coordinator's is {}, so the worker's machine would round \
                 evaluations differently (another CPU class, architecture or C maths library); run \
                 workers on machines like the coordinator's",
                r.arithmetic,
                arithmetic::fingerprint()
            )));
        }
        let id = format!("{}-{}", r.worker_name, worker_id());
        let mut d = self.dispatcher.lock().await;
        d.register_worker(&id);
        info!(worker = %id, cores = r.cores, "worker registered");
        Ok(Response::new(RegisterReply {
            worker_id: id,
            heartbeat_interval_ms: self.heartbeat_interval.as_millis() as u32,
            lease_timeout_ms: d.lease_timeout().as_millis() as u32,
            problems: d.active_problems(),
        }))
    }

    async fn lease(&self, request: Request<LeaseRequest>) -> Result<Response<LeaseReply>, Status> {
        let r = request.into_inner();
        let wait = Duration::from_millis(r.wait_ms as u64).min(MAX_WAIT);
        let max = (r.max_tasks as usize).clamp(1, MAX_TASKS_PER_LEASE);
        let until = Instant::now() + wait;
        loop {
            // Arm the wake-up before looking, so a notification between the look and
            // the wait is not lost.
            let notified = self.work_available.notified();
            tokio::pin!(notified);
            notified.as_mut().enable();
            {
                let mut d = self.dispatcher.lock().await;
                if !d.knows_worker(&r.worker_id) {
                    return Err(Status::failed_precondition("unknown worker: register first"));
                }
                let tasks = d.lease(&r.worker_id, &r.problems, max, Instant::now());
                let other: Vec<String> = d.active_problems().into_iter().filter(|p| !r.problems.contains(p)).collect();
                if !tasks.is_empty() || Instant::now() >= until || (!other.is_empty() && r.problems.is_empty()) {
                    return Ok(Response::new(LeaseReply {
                        tasks: tasks
                            .into_iter()
                            .map(|t| Task {
                                lease_id: t.lease_id,
                                problem: t.problem,
                                run_id: t.run_id,
                                generation: t.generation,
                                index: t.index,
                                attempt: t.attempt,
                                params: t.params,
                            })
                            .collect(),
                        other_problems: other,
                    }));
                }
            }
            // Leases may expire while we wait: look again at least every quarter second.
            let left = until.saturating_duration_since(Instant::now()).min(Duration::from_millis(250));
            let _ = tokio::time::timeout(left, notified).await;
        }
    }

    async fn heartbeat(&self, request: Request<HeartbeatRequest>) -> Result<Response<HeartbeatReply>, Status> {
        let r = request.into_inner();
        let mut d = self.dispatcher.lock().await;
        if !d.knows_worker(&r.worker_id) {
            return Err(Status::failed_precondition("unknown worker: register first"));
        }
        let lost = d.heartbeat(&r.worker_id, &r.lease_ids, Instant::now());
        Ok(Response::new(HeartbeatReply { lost }))
    }

    async fn submit(&self, request: Request<SubmitRequest>) -> Result<Response<SubmitReply>, Status> {
        let r = request.into_inner();
        let report = Report {
            worker: r.worker_id.clone(),
            lease_id: r.lease_id,
            run_id: r.run_id,
            generation: r.generation,
            index: r.index,
            objectives: r.objectives,
            violation: r.violation,
            error: (!r.error.is_empty()).then_some(r.error),
            seconds: r.seconds,
            problem: r.problem,
            details: (!r.details.is_empty()).then_some(r.details),
            timed_out: r.timed_out,
        };
        let (verdict, durable) = {
            let mut d = self.dispatcher.lock().await;
            if !d.knows_worker(&r.worker_id) {
                return Err(Status::failed_precondition("unknown worker: register first"));
            }
            d.submit(report)
        };
        if let Some(durable) = durable {
            // Acknowledged only once committed; the lock is not held meanwhile, so other
            // results join the same transaction.
            durable.await.map_err(|_| Status::unavailable("the coordinator is stopping"))?;
        }
        let reply = match verdict {
            Verdict::Accepted => SubmitReply { accepted: true, reason: String::new() },
            Verdict::Duplicate => SubmitReply { accepted: true, reason: "the task already had a result".into() },
            Verdict::Rejected(reason) | Verdict::Again(reason) => {
                self.work_available.notify_waiters();
                SubmitReply { accepted: false, reason }
            }
        };
        if reply.accepted {
            self.work_available.notify_waiters();
        }
        Ok(Response::new(reply))
    }

    async fn release(&self, request: Request<ReleaseRequest>) -> Result<Response<ReleaseReply>, Status> {
        let r = request.into_inner();
        self.dispatcher.lock().await.release(&r.worker_id, &r.lease_ids);
        self.work_available.notify_waiters();
        Ok(Response::new(ReleaseReply {}))
    }

    type FetchProblemStream = Pin<Box<dyn Stream<Item = Result<ProblemChunk, Status>> + Send>>;

    async fn fetch_problem(
        &self,
        request: Request<FetchProblemRequest>,
    ) -> Result<Response<Self::FetchProblemStream>, Status> {
        let digest = request.into_inner().digest;
        let bytes = self
            .dispatcher
            .lock()
            .await
            .problem_definition(&digest)
            .map(<[u8]>::to_vec)
            .ok_or_else(|| Status::not_found(format!("no problem with digest {digest}")))?;
        Ok(Response::new(chunked(bytes)))
    }

    type FetchSceneStream = Pin<Box<dyn Stream<Item = Result<ProblemChunk, Status>> + Send>>;

    async fn fetch_scene(
        &self,
        request: Request<FetchSceneRequest>,
    ) -> Result<Response<Self::FetchSceneStream>, Status> {
        let digest = request.into_inner().digest;
        // Read without holding the dispatcher: a bundle is megabytes.
        let store = self.dispatcher.lock().await.store();
        let bytes = store
            .scene(&digest)
            .await
            .map_err(|e| Status::internal(format!("reading scene {digest}: {e:#}")))?
            .ok_or_else(|| Status::not_found(format!("no scene bundle with digest {digest}")))?;
        Ok(Response::new(chunked(bytes)))
    }
}

/// `bytes` as a stream of chunks that each fit a message.
fn chunked(bytes: Vec<u8>) -> Pin<Box<dyn Stream<Item = Result<ProblemChunk, Status>> + Send>> {
    let total = bytes.len() as u64;
    let chunks: Vec<Result<ProblemChunk, Status>> =
        bytes.chunks(CHUNK).map(|c| Ok(ProblemChunk { data: c.to_vec(), total_size: total })).collect();
    Box::pin(tokio_stream::iter(chunks))
}

#[tonic::async_trait]
impl Admin for Shared {
    async fn submit_study(&self, request: Request<SubmitStudyRequest>) -> Result<Response<SubmitStudyReply>, Status> {
        let r = request.into_inner();
        let spec =
            ProblemSpec::from_json(r.problem_json.as_bytes()).map_err(|e| Status::invalid_argument(e.to_string()))?;
        if r.seeds.is_empty() {
            return Err(Status::invalid_argument("a study needs at least one seed"));
        }
        if r.budget == 0 {
            return Err(Status::invalid_argument("budget must be at least 1 evaluation"));
        }
        let mut seeds = r.seeds.clone();
        seeds.sort_unstable();
        seeds.dedup();
        if seeds.len() != r.seeds.len() {
            return Err(Status::invalid_argument("seeds must be distinct"));
        }
        let name = if r.name.is_empty() { "study".to_string() } else { r.name };
        if !r.scene.is_empty() {
            let Some(expected) = spec.scene().map(str::to_owned) else {
                return Err(Status::invalid_argument("a scene bundle came with a problem that names none"));
            };
            // Checked whole before it is kept: a bundle that workers would refuse is refused
            // here, and its targets are prepared as every worker prepares them before its
            // first evaluation, since a worker that cannot prepare them ends (each of them
            // would, one after the other).
            let bytes = r.scene;
            let limits = Limits::of(&spec, 1);
            let bytes = tokio::task::spawn_blocking(move || {
                let (bundle, _) = Bundle::from_file_bytes(&bytes, Some(&expected))?;
                if let Some(limits) = limits {
                    Evaluation::new(bundle, limits)?;
                }
                Ok::<_, String>(bytes)
            })
            .await
            .map_err(|e| Status::internal(e.to_string()))?
            .map_err(|e| Status::invalid_argument(format!("scene bundle: {e}")))?;
            let store = self.dispatcher.lock().await.store();
            let digest = spec.scene().unwrap_or_default();
            store.put_scene(digest, &bytes).await.map_err(|e| Status::internal(format!("storing the scene: {e:#}")))?;
        }
        let (study_id, run_ids) = self
            .dispatcher
            .lock()
            .await
            .submit_study(&name, &spec, &r.seeds, r.budget)
            .await
            .map_err(|e| Status::invalid_argument(format!("{e:#}")))?;
        self.work_available.notify_waiters();
        Ok(Response::new(SubmitStudyReply { study_id, run_ids, problem: spec.digest() }))
    }

    async fn status(&self, _: Request<StatusRequest>) -> Result<Response<StatusReply>, Status> {
        let d = self.dispatcher.lock().await;
        let runs = d
            .summaries()
            .into_iter()
            .map(|s| RunStatus {
                run_id: s.run_id,
                study_id: s.study_id,
                seed: s.seed,
                generation: s.generation,
                evaluations: s.evaluations,
                budget: s.budget,
                finished: s.finished,
                archive_size: s.archive_size as u32,
                hypervolume: s.hypervolume,
                seconds_per_evaluation_median: s.seconds_median,
                seconds_per_evaluation_p10: s.seconds_p10,
                seconds_per_evaluation_p90: s.seconds_p90,
                wall_clock_stops: s.stops,
            })
            .collect();
        Ok(Response::new(StatusReply { runs, live_leases: d.live_leases() as u32, workers: d.workers() as u32 }))
    }
}

/// Serves both services on `listener` until `shutdown` resolves; flushes the lease log
/// every second.
pub async fn serve(
    shared: Shared,
    listener: tokio::net::TcpListener,
    token: Token,
    tls: Option<tonic::transport::ServerTlsConfig>,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<()> {
    let addr: SocketAddr = listener.local_addr()?;
    let flusher = {
        let d = shared.dispatcher.clone();
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_secs(1));
            loop {
                tick.tick().await;
                if let Err(e) = d.lock().await.flush_lease_log().await {
                    error!("writing the lease log: {e:#}");
                }
            }
        })
    };
    info!(%addr, "coordinator listening");
    let check = token.interceptor();
    // Serving as soon as it listens: the dispatcher was loaded from the store before.
    let (health, health_service) = tonic_health::server::health_reporter();
    health.set_serving::<WorkServer<Shared>>().await;
    health.set_serving::<AdminServer<Shared>>().await;
    // Pings drop the connections of workers that vanished without a goodbye (a host lost,
    // a partition), whose streams would otherwise be held open.
    let mut builder = tonic::transport::Server::builder()
        .http2_keepalive_interval(Some(Duration::from_secs(10)))
        .http2_keepalive_timeout(Some(Duration::from_secs(10)));
    if let Some(tls) = tls {
        builder = builder.tls_config(tls).context("TLS configuration")?;
    }
    let result = builder
        .add_service(health_service)
        .add_service(WorkServer::with_interceptor(shared.clone(), check.clone()))
        .add_service(
            // A study may bring its scene bundle, megabytes in one message.
            tonic::service::interceptor::InterceptedService::new(
                AdminServer::new(shared).max_decoding_message_size(MAX_SCENE_BYTES),
                check,
            ),
        )
        .serve_with_incoming_shutdown(incoming(listener), shutdown)
        .await
        .context("serving gRPC");
    flusher.abort();
    result
}

/// Accepted connections with Nagle's algorithm off: small RPCs would otherwise wait for
/// the peer's delayed acknowledgement (about 40 ms) and throughput would collapse.
fn incoming(listener: tokio::net::TcpListener) -> impl Stream<Item = std::io::Result<tokio::net::TcpStream>> {
    use tokio_stream::StreamExt;
    tokio_stream::wrappers::TcpListenerStream::new(listener).map(|conn| {
        let conn = conn?;
        conn.set_nodelay(true)?;
        Ok(conn)
    })
}
