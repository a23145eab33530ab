//! The dispatcher: every active run's optimiser, the live leases on its open generation's
//! tasks, and the rules that turn worker calls into committed results.
//!
//! All runs of all studies share the worker pool: a lease takes free tasks from the runs in
//! turn, so while one run waits for the last results of its generation the workers serve
//! another. When nothing is free, the outstanding tasks are handed out once more (backup
//! tasks); the first valid result wins. A result is told to the optimiser and committed to
//! the store before it is acknowledged, and a generation's next state is committed in the
//! same transaction as the result that closed it, so nothing of the next generation is
//! handed out before it is durable.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::{Notify, oneshot};

use anyhow::{Context, Result};
use tracing::{info, warn};

use crate::commit::Committer;
use crate::identity;
use crate::optimizer::{Config, Mamalgam};
use crate::quality;
use crate::store::{Evaluation, Pending, Stop, Store};
use brachyfit_common::outcome::{Class, Outcome};
use brachyfit_common::problem::ProblemSpec;

/// A task handed to a worker.
#[derive(Clone, Debug, PartialEq)]
pub struct LeasedTask {
    pub lease_id: u64,
    pub problem: String,
    pub run_id: i64,
    pub generation: u64,
    pub index: u32,
    pub attempt: u32,
    pub params: Vec<f64>,
}

/// What a worker reports for a task.
#[derive(Clone, Debug)]
pub struct Report {
    pub worker: String,
    pub lease_id: u64,
    pub run_id: i64,
    pub generation: u64,
    pub index: u32,
    pub objectives: Vec<f64>,
    pub violation: f64,
    pub error: Option<String>,
    pub seconds: f64,
    /// Digest of the problem the worker evaluated.
    pub problem: String,
    /// The evaluator's report beside the objectives (a JSON object), if any.
    pub details: Option<String>,
    /// With `error`: the evaluation's wall-clock limit stopped it.
    pub timed_out: bool,
}

/// How many times a task may be stopped by the wall clock before the stop is recorded as
/// its result. A stop says more about the machine (paused, overloaded, swapping) than the
/// parameters, and told to the optimiser it changes the rest of a seeded run; the
/// iteration budget, not the clock, is what bounds an evaluation reproducibly. On
/// `patient1-venezia` four evaluations of 16 s were stopped at 600 s by 13 minutes of
/// SIGSTOP; evaluated again, two of them converged in 16.4 and 13.4 s. Three stops of
/// one task, though, is an evaluation that will not end on this cluster.
pub const WALL_CLOCK_STOPS: u32 = 3;

/// The answer to a report.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    /// Committed now.
    Accepted,
    /// The task already had a committed result; nothing written.
    Duplicate,
    /// Refused; the task goes out again.
    Rejected(String),
    /// Stopped by the wall clock: nothing written, the task goes out again.
    Again(String),
}

struct Lease {
    run_id: i64,
    generation: u64,
    index: u32,
    worker: String,
    attempt: u32,
    deadline: Instant,
}

struct Run {
    study_id: i64,
    seed: u64,
    problem: String,
    /// Where the problem's fronts are measured (`quality`), if brachyfit knows.
    reference: Option<[f64; 2]>,
    /// The start's objectives, where the problem asks for results that beat them.
    improve_on: Option<Vec<f64>>,
    budget: u64,
    opt: Mamalgam,
    /// The newest generation whose opening state is durable; tasks of a later one are
    /// not handed out yet.
    committed: Arc<AtomicU64>,
    /// Attempts handed out per open task, continued from the lease log after a restart.
    attempts: HashMap<u32, u32>,
    /// Wall-clock stops per open task, as stored.
    stops: HashMap<u32, u32>,
    /// Wall-clock stops of the whole run, for status.
    stopped: u64,
    /// Every evaluation's wall time, for status.
    seconds: Vec<f64>,
    /// The open generation's feasible objectives so far. The archive takes a generation in
    /// only when it closes, up to an hour of a placement run, so status measures these too.
    open_front: Vec<Vec<f64>>,
}

impl Run {
    /// A result as the optimiser ranks it: under the problem's constraint to beat the
    /// start, where it has one. The store keeps what the worker reported; live and replayed
    /// results pass through here alike, so a restart ranks them as before.
    fn ranked(&self, outcome: Outcome) -> Outcome {
        outcome.improving_on(self.improve_on.as_deref())
    }
}

pub struct RunSummary {
    pub run_id: i64,
    pub study_id: i64,
    pub seed: u64,
    pub generation: u64,
    pub evaluations: u64,
    pub budget: u64,
    pub finished: bool,
    pub archive_size: usize,
    /// The hypervolume (`quality`) of the archive and the open generation's feasible
    /// results; `None` where the problem has no reference.
    pub hypervolume: Option<f64>,
    pub seconds_median: f64,
    /// The 10th and 90th percentiles of the evaluation times: their spread.
    pub seconds_p10: f64,
    pub seconds_p90: f64,
    /// Wall-clock stops of the run's tasks, each handed out again or, at the last, recorded.
    pub stops: u64,
}

pub struct Dispatcher {
    store: Store,
    committer: Committer,
    work_available: Arc<Notify>,
    runs: BTreeMap<i64, Run>,
    problems: HashMap<String, Vec<u8>>,
    leases: HashMap<u64, Lease>,
    next_lease: u64,
    epoch: i64,
    lease_timeout: Duration,
    workers: HashMap<String, Instant>,
    /// Where the next lease call starts looking, so runs are served in turn.
    cursor: usize,
    lease_log: Vec<(u64, i64, u64, u32, String, u32)>,
}

impl Dispatcher {
    /// Loads every run from the store: the last committed state of each unfinished run,
    /// with the results already recorded for its open generation told again. Refuses,
    /// before writing anything, a store with an unfinished run of another build.
    pub async fn load(store: Store, lease_timeout: Duration) -> Result<Self> {
        let rows = store.runs().await?;
        let this = identity::this_build();
        for row in rows.iter().filter(|r| !r.finished) {
            if let Some(build) = row.build.as_deref().filter(|b| *b != this) {
                anyhow::bail!(
                    "run {} was evaluated by another build ({}): resuming it here would not give the \
                     bits of an uninterrupted run; resume it with that build's binaries (`brachyfit \
                     --version` names a build), or start new runs in another database",
                    row.id,
                    identity::difference(build)
                );
            }
        }
        for row in rows.iter().filter(|r| !r.finished && r.build.is_none()) {
            store.adopt_build(row.id, this).await?;
        }
        let epoch = store.next_epoch().await?;
        let mut runs = BTreeMap::new();
        let mut problems = HashMap::new();
        let mut specs = HashMap::new();
        for row in rows {
            if !problems.contains_key(&row.problem) {
                let def = store.problem(&row.problem).await?.context("a run names a problem the store lacks")?;
                // A definition this build cannot read still serves its workers; only its
                // hypervolume goes unmeasured.
                specs.insert(row.problem.clone(), ProblemSpec::from_json(&def).ok());
                problems.insert(row.problem.clone(), def);
            }
            let spec = specs[&row.problem].as_ref();
            let opt = store.latest_state(row.id).await?;
            let open = opt.generation();
            let recorded = store.evaluations(row.id, Some(open)).await?;
            let stops = store.stops(row.id, None).await?;
            let mut run = Run {
                study_id: row.study_id,
                seed: row.seed,
                reference: spec.and_then(quality::reference),
                improve_on: spec.and_then(ProblemSpec::improve_on).map(<[f64]>::to_vec),
                problem: row.problem,
                budget: row.budget,
                committed: Arc::new(AtomicU64::new(opt.generation())),
                opt,
                attempts: store.attempts(row.id, open).await?.into_iter().collect(),
                stops: stops.iter().filter(|s| s.0 == open).map(|&(_, index, n)| (index, n)).collect(),
                stopped: stops.iter().map(|s| u64::from(s.2)).sum(),
                seconds: store.seconds(row.id).await?,
                open_front: Vec::new(),
            };
            for e in &recorded {
                let outcome = run.ranked(outcome_of(e));
                let feasible = feasible_objectives(&outcome);
                // A state is committed with the result that closes its generation, so a
                // replay never closes one.
                run.opt
                    .tell(e.index as usize, outcome)
                    .with_context(|| format!("run {}: replaying results", row.id))?;
                run.open_front.extend(feasible);
            }
            if !recorded.is_empty() {
                info!(run = row.id, generation = open, replayed = recorded.len(), "resumed open generation");
            }
            runs.insert(row.id, run);
        }
        let work_available = Arc::new(Notify::new());
        Ok(Self {
            committer: Committer::spawn(store.clone(), work_available.clone()),
            work_available,
            store,
            runs,
            problems,
            leases: HashMap::new(),
            next_lease: 1,
            epoch,
            lease_timeout,
            workers: HashMap::new(),
            cursor: 0,
            lease_log: Vec::new(),
        })
    }

    /// Woken whenever tasks may have become free.
    pub fn work_available(&self) -> Arc<Notify> {
        self.work_available.clone()
    }

    pub fn lease_timeout(&self) -> Duration {
        self.lease_timeout
    }

    pub fn problem_definition(&self, digest: &str) -> Option<&[u8]> {
        self.problems.get(digest).map(Vec::as_slice)
    }

    /// The store, for reads that need not hold the dispatcher (scene bundles).
    pub fn store(&self) -> Store {
        self.store.clone()
    }

    /// Digests of problems whose runs have work left.
    pub fn active_problems(&self) -> Vec<String> {
        let mut out: Vec<String> =
            self.runs.values().filter(|r| !r.opt.is_finished()).map(|r| r.problem.clone()).collect();
        out.sort();
        out.dedup();
        out
    }

    /// The run of `problem` with this seed and budget, if one exists.
    pub fn find_run(&self, problem: &str, seed: u64, budget: u64) -> Option<i64> {
        self.runs.iter().find(|(_, r)| r.problem == problem && r.seed == seed && r.budget == budget).map(|(id, _)| *id)
    }

    pub fn register_worker(&mut self, id: &str) {
        self.workers.insert(id.to_string(), Instant::now());
    }

    pub fn knows_worker(&self, id: &str) -> bool {
        self.workers.contains_key(id)
    }

    /// Creates a study: the problem stored by digest, one run per seed with its first
    /// generation committed.
    pub async fn submit_study(
        &mut self,
        name: &str,
        spec: &ProblemSpec,
        seeds: &[u64],
        budget: u64,
    ) -> Result<(i64, Vec<i64>)> {
        let space = spec.space()?;
        if let Some(scene) = spec.scene() {
            anyhow::ensure!(
                self.store.has_scene(scene).await?,
                "the coordinator has no scene bundle {scene}: submit the bundle file with the study"
            );
        }
        let mut states = Vec::new();
        for &seed in seeds {
            states.push((
                seed,
                Mamalgam::new(space.clone(), spec.objectives(), Config { budget, ..Config::default() }, seed)?,
            ));
        }
        let digest = spec.digest();
        let definition = spec.canonical_bytes();
        self.store.put_problem(&digest, &definition).await?;
        let refs: Vec<(u64, &Mamalgam)> = states.iter().map(|(s, m)| (*s, m)).collect();
        let (study, ids) = self.store.create_study(name, &digest, budget, identity::this_build(), &refs).await?;
        self.problems.insert(digest.clone(), definition);
        for ((seed, opt), id) in states.into_iter().zip(&ids) {
            self.runs.insert(
                *id,
                Run {
                    study_id: study,
                    seed,
                    problem: digest.clone(),
                    reference: quality::reference(spec),
                    improve_on: spec.improve_on().map(<[f64]>::to_vec),
                    budget,
                    committed: Arc::new(AtomicU64::new(opt.generation())),
                    opt,
                    attempts: HashMap::new(),
                    stops: HashMap::new(),
                    stopped: 0,
                    seconds: Vec::new(),
                    open_front: Vec::new(),
                },
            );
        }
        info!(study, runs = ids.len(), problem = %digest, "study submitted");
        Ok((study, ids))
    }

    /// Drops leases whose deadline has passed; their tasks become free again.
    pub fn expire(&mut self, now: Instant) {
        let before = self.leases.len();
        self.leases.retain(|_, l| l.deadline > now);
        let expired = before - self.leases.len();
        if expired > 0 {
            warn!(expired, "leases expired");
        }
    }

    /// Up to `max` tasks of the given problems: free tasks first, then backups of tasks
    /// held by exactly one live lease.
    pub fn lease(&mut self, worker: &str, problems: &[String], max: usize, now: Instant) -> Vec<LeasedTask> {
        self.expire(now);
        let ids: Vec<i64> = self
            .runs
            .iter()
            .filter(|(_, r)| {
                !r.opt.is_finished()
                    && problems.contains(&r.problem)
                    && r.opt.generation() <= r.committed.load(Ordering::Acquire)
            })
            .map(|(id, _)| *id)
            .collect();
        if ids.is_empty() || max == 0 {
            return Vec::new();
        }
        // Live leases per open task, counted once.
        let mut live: HashMap<(i64, u32), usize> = HashMap::new();
        for l in self.leases.values() {
            if self.runs.get(&l.run_id).is_some_and(|r| r.opt.generation() == l.generation) {
                *live.entry((l.run_id, l.index)).or_default() += 1;
            }
        }
        let mut picked: Vec<(i64, u32)> = Vec::new();
        for wanted_live in [0usize, 1] {
            let start = self.cursor % ids.len();
            for k in 0..ids.len() {
                let id = ids[(start + k) % ids.len()];
                for index in self.runs[&id].opt.pending() {
                    if picked.len() >= max {
                        break;
                    }
                    let index = index as u32;
                    if live.get(&(id, index)).copied().unwrap_or(0) == wanted_live && !picked.contains(&(id, index)) {
                        picked.push((id, index));
                    }
                }
            }
            if !picked.is_empty() {
                break;
            }
        }
        self.cursor = self.cursor.wrapping_add(1);
        let deadline = now + self.lease_timeout;
        let mut out = Vec::with_capacity(picked.len());
        for (run_id, index) in picked {
            let lease_id = self.next_lease;
            self.next_lease += 1;
            let run = self.runs.get_mut(&run_id).expect("picked from live runs");
            let attempt = run.attempts.entry(index).or_insert(0);
            *attempt += 1;
            let generation = run.opt.generation();
            let candidate = &run.opt.ask()[index as usize];
            out.push(LeasedTask {
                lease_id,
                problem: run.problem.clone(),
                run_id,
                generation,
                index,
                attempt: *attempt,
                params: candidate.params.clone(),
            });
            self.leases.insert(
                lease_id,
                Lease { run_id, generation, index, worker: worker.to_string(), attempt: *attempt, deadline },
            );
            self.lease_log.push((lease_id, run_id, generation, index, worker.to_string(), *attempt));
        }
        out
    }

    /// Extends the worker's live leases; returns the ids that are no longer live.
    pub fn heartbeat(&mut self, worker: &str, lease_ids: &[u64], now: Instant) -> Vec<u64> {
        self.expire(now);
        self.workers.insert(worker.to_string(), now);
        let deadline = now + self.lease_timeout;
        let mut lost = Vec::new();
        for id in lease_ids {
            match self.leases.get_mut(id) {
                Some(l) if l.worker == worker => l.deadline = deadline,
                _ => lost.push(*id),
            }
        }
        lost
    }

    /// Hands leases back: their tasks are free at once.
    pub fn release(&mut self, worker: &str, lease_ids: &[u64]) {
        for id in lease_ids {
            if self.leases.get(id).is_some_and(|l| l.worker == worker) {
                self.leases.remove(id);
            }
        }
    }

    /// Validates a report and tells it to the run's optimiser, queueing its commit. The
    /// receiver completes when the result (for a duplicate: everything queued before it)
    /// is durable; only then may the worker be told.
    pub fn submit(&mut self, r: Report) -> (Verdict, Option<oneshot::Receiver<()>>) {
        let Some(run) = self.runs.get(&r.run_id) else {
            let reason = format!("unknown run {}", r.run_id);
            return (self.reject(&r, reason), None);
        };
        if r.problem != run.problem {
            let reason =
                format!("result for problem {} but run {} optimises problem {}", r.problem, r.run_id, run.problem);
            return (self.reject(&r, reason), None);
        }
        let open = run.opt.generation();
        let duplicate = |this: &mut Self| (Verdict::Duplicate, Some(this.committer.barrier()));
        if r.generation < open {
            // A closed generation has every result.
            return duplicate(self);
        }
        let len = run.opt.ask().len();
        if r.generation > open || r.index as usize >= len {
            let reason = format!("unknown task: run {} has no generation {} index {}", r.run_id, r.generation, r.index);
            return (self.reject(&r, reason), None);
        }
        if !run.opt.pending().contains(&(r.index as usize)) {
            self.drop_leases_of(r.run_id, r.generation, r.index);
            return duplicate(self);
        }
        let mut error = r.error.clone();
        if let Some(reason) = error.as_mut().filter(|_| r.timed_out) {
            let run = self.runs.get_mut(&r.run_id).expect("checked above");
            let stops = run.stops.entry(r.index).or_insert(0);
            *stops += 1;
            let stop = *stops;
            run.stopped += 1;
            // Committed ahead of any later result of the task, and acknowledged once durable,
            // so that a restart counts it.
            let recorded = self.committer.stop(Stop {
                run_id: r.run_id,
                generation: r.generation,
                index: r.index,
                stop,
                worker: r.worker.clone(),
                seconds: r.seconds,
                reason: reason.clone(),
            });
            if stop < WALL_CLOCK_STOPS {
                let again = format!(
                    "stopped by the wall clock ({reason}); handed out again (stop {stop} of {WALL_CLOCK_STOPS})"
                );
                warn!(run = r.run_id, generation = r.generation, index = r.index, worker = %r.worker, "{again}");
                self.drop_own_lease(&r);
                return (Verdict::Again(again), Some(recorded));
            }
            reason.push_str(&format!("; stopped by the wall clock {stop} times"));
        }
        let run = &self.runs[&r.run_id];
        let m = run.opt.objectives();
        let outcome = match &error {
            Some(reason) => Outcome::Failed { reason: reason.clone() },
            None => {
                let problem = if r.objectives.len() != m {
                    Some(format!("expected {m} objectives, got {}", r.objectives.len()))
                } else if r.objectives.iter().any(|f| !f.is_finite()) {
                    Some("non-finite objective".to_string())
                } else if !r.violation.is_finite() || r.violation < 0.0 {
                    Some(format!("constraint violation must be finite and >= 0, got {}", r.violation))
                } else if r
                    .details
                    .as_deref()
                    .is_some_and(|d| !serde_json::from_str::<serde_json::Value>(d).is_ok_and(|v| v.is_object()))
                {
                    Some("details must be a JSON object".to_string())
                } else {
                    None
                };
                if let Some(reason) = problem {
                    return (self.reject(&r, reason), None);
                }
                Outcome::Evaluated { objectives: r.objectives.clone(), violation: r.violation }
            }
        };
        // A result without a live lease (late, or from before a restart) is still the
        // task's first result, so it is taken.
        let attempt = match self.leases.get(&r.lease_id) {
            Some(l) if l.run_id == r.run_id && l.generation == r.generation && l.index == r.index => l.attempt,
            _ => 0,
        };
        let run = self.runs.get_mut(&r.run_id).expect("checked above");
        let params = run.opt.ask()[r.index as usize].params.clone();
        let outcome = run.ranked(outcome);
        let feasible = feasible_objectives(&outcome);
        let closed = match run.opt.tell(r.index as usize, outcome) {
            Ok(closed) => closed,
            Err(e) => return (self.reject(&r, e.to_string()), None),
        };
        run.seconds.push(r.seconds);
        run.open_front.extend(feasible);
        if closed {
            run.attempts.clear();
            run.stops.clear();
            run.open_front.clear();
            info!(run = r.run_id, generation = r.generation, finished = run.opt.is_finished(), "generation closed");
        }
        let next_state = closed
            .then(|| (run.opt.generation(), serde_json::to_string(&run.opt).expect("optimiser state serialises")));
        let pending = Pending {
            evaluation: Evaluation {
                run_id: r.run_id,
                generation: r.generation,
                index: r.index,
                params,
                objectives: error.is_none().then(|| r.objectives.clone()),
                violation: error.is_none().then_some(r.violation),
                status: if error.is_none() { "ok" } else { "failed" },
                error,
                worker: r.worker.clone(),
                attempt,
                seconds: r.seconds,
                details: r.details.clone(),
            },
            next_state,
            finished: run.opt.is_finished(),
        };
        let committed = run.committed.clone();
        let done = self.committer.record(pending, committed);
        self.drop_leases_of(r.run_id, r.generation, r.index);
        (Verdict::Accepted, Some(done))
    }

    fn reject(&mut self, r: &Report, reason: String) -> Verdict {
        warn!(run = r.run_id, generation = r.generation, index = r.index, worker = %r.worker, %reason, "result rejected");
        self.drop_own_lease(r);
        Verdict::Rejected(reason)
    }

    /// Only the reporting worker's own lease is dropped: a stray report must not cancel
    /// somebody else's work.
    fn drop_own_lease(&mut self, r: &Report) {
        if self.leases.get(&r.lease_id).is_some_and(|l| l.worker == r.worker) {
            self.leases.remove(&r.lease_id);
        }
    }

    fn drop_leases_of(&mut self, run: i64, generation: u64, index: u32) {
        self.leases.retain(|_, l| !(l.run_id == run && l.generation == generation && l.index == index));
    }

    /// Writes the leases handed out since the last flush.
    pub async fn flush_lease_log(&mut self) -> Result<()> {
        if self.lease_log.is_empty() {
            return Ok(());
        }
        let log = std::mem::take(&mut self.lease_log);
        self.store.record_leases(self.epoch, &log).await
    }

    pub fn live_leases(&self) -> usize {
        self.leases.len()
    }

    pub fn workers(&self) -> usize {
        self.workers.len()
    }

    pub fn summaries(&self) -> Vec<RunSummary> {
        self.runs
            .iter()
            .map(|(id, r)| {
                let mut s = r.seconds.clone();
                s.sort_by(f64::total_cmp);
                RunSummary {
                    run_id: *id,
                    study_id: r.study_id,
                    seed: r.seed,
                    generation: r.opt.generation(),
                    evaluations: r.opt.evaluations() + (r.opt.ask().len() - r.opt.pending().len()) as u64,
                    budget: r.budget,
                    finished: r.opt.is_finished(),
                    archive_size: r.opt.archive().len(),
                    hypervolume: r.reference.map(|reference| {
                        let archived = r.opt.archive().iter().map(|e| e.objectives.as_slice());
                        quality::hypervolume(archived.chain(r.open_front.iter().map(Vec::as_slice)), reference)
                    }),
                    seconds_median: percentile(&s, 0.5),
                    seconds_p10: percentile(&s, 0.1),
                    seconds_p90: percentile(&s, 0.9),
                    stops: r.stopped,
                }
            })
            .collect()
    }
}

/// The `q` quantile of sorted values, nearest rank (NaN when there are none).
pub(crate) fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((q * sorted.len() as f64) as usize).min(sorted.len() - 1)]
}

/// The objectives of a feasible outcome, the only kind the archive takes.
fn feasible_objectives(outcome: &Outcome) -> Option<Vec<f64>> {
    outcome.objectives().filter(|_| outcome.class() == Class::Feasible).map(<[f64]>::to_vec)
}

/// The outcome a stored evaluation stands for.
pub fn outcome_of(e: &Evaluation) -> Outcome {
    match (&e.objectives, e.violation) {
        (Some(objectives), Some(violation)) if e.status == "ok" => {
            Outcome::Evaluated { objectives: objectives.clone(), violation }
        }
        _ => Outcome::Failed { reason: e.error.clone().unwrap_or_else(|| "failed".into()) },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use brachyfit_common::benchmark::Kind;
    use brachyfit_common::hypervolume::hypervolume_2d;

    /// Submits `results` as the first generation's of a one-run study of `spec` and returns
    /// status's hypervolume, then again after the dispatcher is reloaded from the file.
    async fn status_hypervolume(tag: &str, spec: &ProblemSpec, results: &[([f64; 2], f64)]) -> [Option<f64>; 2] {
        let dir = crate::scratch::dir(&format!("dispatch-{tag}"));
        let db = dir.join("runs.db");
        let timeout = Duration::from_secs(60);
        let store = Store::open(&db, true).await.unwrap();
        if let Some(scene) = spec.scene() {
            store.put_scene(scene, b"a scene bundle's bytes; these tests never read them").await.unwrap();
        }
        let mut d = Dispatcher::load(store, timeout).await.unwrap();
        d.submit_study("open", spec, &[1], 1_000).await.unwrap();
        let tasks = d.lease("w", &[spec.digest()], results.len(), Instant::now());
        assert_eq!(tasks.len(), results.len());
        for (t, (objectives, violation)) in tasks.iter().zip(results) {
            let (verdict, done) = d.submit(Report {
                worker: "w".into(),
                lease_id: t.lease_id,
                run_id: t.run_id,
                generation: t.generation,
                index: t.index,
                objectives: objectives.to_vec(),
                violation: *violation,
                error: None,
                seconds: 1.0,
                problem: t.problem.clone(),
                details: None,
                timed_out: false,
            });
            assert_eq!(verdict, Verdict::Accepted);
            done.expect("an accepted result is committed").await.unwrap();
        }
        let status = &d.summaries()[0];
        assert_eq!((status.generation, status.archive_size), (0, 0), "the first generation is still open");
        let live = status.hypervolume;
        drop(d);
        let d = Dispatcher::load(Store::open(&db, false).await.unwrap(), timeout).await.unwrap();
        let reloaded = d.summaries()[0].hypervolume;
        let _ = std::fs::remove_dir_all(&dir);
        [live, reloaded]
    }

    /// Status measures the open generation's feasible results before the archive takes
    /// them in, and measures the same after a restart has replayed them from the store.
    #[tokio::test]
    async fn status_hypervolume_counts_the_open_generation_across_a_restart() {
        let spec = ProblemSpec::Benchmark { problem: Kind::Zdt1, dims: 3 };
        // The infeasible result would dominate the whole box if it were counted.
        let results = [([0.2, 0.6], 0.0), ([0.5, 0.1], 0.0), ([0.0, 0.0], 1.0)];
        let want = Some(hypervolume_2d(&[[0.2, 0.6], [0.5, 0.1]], quality::BENCHMARK_REFERENCE));
        assert_eq!(status_hypervolume("open", &spec, &results).await, [want; 2]);
    }

    /// A placement that must beat its start counts only the results that beat it on both
    /// organs, live and replayed after a restart.
    #[tokio::test]
    async fn a_result_no_better_than_the_start_is_not_on_the_front() {
        let spec = ProblemSpec::Placement {
            scene: "5e".repeat(32),
            case: "c".into(),
            iterations: 600,
            timeout_seconds: 600.0,
            improve_on: Some(vec![0.3, 0.1]),
        };
        // Beats the start; fits the vagina-uterus perfectly but the bladder worse than the
        // start; failed.
        let results = [([0.2, 0.05], 0.0), ([0.0, 0.5], 0.0), ([0.1, 0.01], 1.2)];
        let want = Some(hypervolume_2d(&[[0.2, 0.05]], quality::DICE_REFERENCE));
        assert_eq!(status_hypervolume("start", &spec, &results).await, [want; 2]);
    }

    /// A run recorded with another build is not resumed, since the rest of it would have
    /// other bits, and the refusal writes nothing; a run recorded before builds were takes
    /// the build that resumes it, and a finished run of another build is no obstacle.
    #[tokio::test]
    async fn a_run_of_another_build_is_not_resumed() {
        use sqlx::Connection;
        let dir = crate::scratch::dir("dispatch-build");
        let db = dir.join("runs.db");
        let timeout = Duration::from_secs(60);
        let store = Store::open(&db, true).await.unwrap();
        let spec = ProblemSpec::Benchmark { problem: Kind::Zdt1, dims: 3 };
        let mut d = Dispatcher::load(store.clone(), timeout).await.unwrap();
        d.submit_study("b", &spec, &[1, 2], 100).await.unwrap();
        drop(d);
        let this = identity::this_build();
        let builds = |rows: Vec<crate::store::RunRow>| rows.into_iter().map(|r| r.build).collect::<Vec<_>>();
        assert_eq!(builds(store.runs().await.unwrap()), [Some(this.to_string()), Some(this.to_string())]);

        let other = "evaluator 0.1.0+0123456789abcdef optimizer 0.1.0+fedcba9876543210 arithmetic 0000000000000000";
        let url = format!("sqlite://{}", db.display());
        let mut raw = sqlx::SqliteConnection::connect(&url).await.unwrap();
        let set = |sql: &'static str| sqlx::query(sql);
        set("UPDATE runs SET build = ? WHERE id = 1").bind(other).execute(&mut raw).await.unwrap();
        set("UPDATE runs SET build = NULL WHERE id = 2").execute(&mut raw).await.unwrap();
        let e = Dispatcher::load(store.clone(), timeout).await.err().expect("refused").to_string();
        let part = |line: &str, k: usize| line.split(' ').nth(k).unwrap().to_string();
        let want = format!(
            "run 1 was evaluated by another build (its evaluator is 0.1.0+0123456789abcdef, this build's {}; \
             its optimizer is 0.1.0+fedcba9876543210, this build's {}; its arithmetic is 0000000000000000, \
             this build's {})",
            part(this, 1),
            part(this, 3),
            part(this, 5)
        );
        assert!(e.contains(&want), "{e}");
        assert_eq!(builds(store.runs().await.unwrap()), [Some(other.to_string()), None], "nothing written");

        set("UPDATE runs SET finished = 1 WHERE id = 1").execute(&mut raw).await.unwrap();
        Dispatcher::load(store.clone(), timeout).await.unwrap();
        assert_eq!(builds(store.runs().await.unwrap()), [Some(other.to_string()), Some(this.to_string())]);
    }

    /// A report naming no task of the store (a run or an index that does not exist, as from
    /// a worker whose coordinator was replaced) is refused with the reason, and the
    /// reporter's own lease is dropped, so the task it held goes out again at once.
    #[tokio::test]
    async fn a_report_for_no_task_is_refused_and_frees_its_lease() {
        let dir = crate::scratch::dir("dispatch-unknown");
        let store = Store::open(&dir.join("runs.db"), true).await.unwrap();
        let spec = ProblemSpec::Benchmark { problem: Kind::Zdt1, dims: 3 };
        let mut d = Dispatcher::load(store, Duration::from_secs(60)).await.unwrap();
        d.submit_study("u", &spec, &[1], 100).await.unwrap();
        let problems = [spec.digest()];
        for (run_id, index, want) in
            [(99, 0, "unknown run 99"), (1, 10_000, "unknown task: run 1 has no generation 0 index 10000")]
        {
            let task = d.lease("w", &problems, 1, Instant::now()).pop().expect("a task");
            let (verdict, done) = d.submit(Report {
                worker: "w".into(),
                lease_id: task.lease_id,
                run_id,
                generation: task.generation,
                index,
                objectives: vec![0.5, 0.5],
                violation: 0.0,
                error: None,
                seconds: 1.0,
                problem: task.problem.clone(),
                details: None,
                timed_out: false,
            });
            assert_eq!(verdict, Verdict::Rejected(want.into()));
            assert!(done.is_none(), "nothing to commit");
            let again = d.lease("v", &problems, 1_000, Instant::now());
            assert!(again.iter().any(|t| t.index == task.index), "{want}: the task is free again");
            d.release("v", &again.iter().map(|t| t.lease_id).collect::<Vec<_>>());
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A task stopped by the wall clock is not told to the optimiser but handed out again;
    /// only its third stop is recorded, as a failure that says so. Any other
    /// failure is recorded at once. Stops are stored, so a restart between them changes
    /// nothing.
    #[tokio::test]
    async fn a_wall_clock_stop_hands_the_task_out_again() {
        let dir = crate::scratch::dir("dispatch-stops");
        let store = Store::open(&dir.join("runs.db"), true).await.unwrap();
        let spec = ProblemSpec::Benchmark { problem: Kind::Zdt1, dims: 3 };
        let mut d = Dispatcher::load(store.clone(), Duration::from_secs(60)).await.unwrap();
        d.submit_study("s", &spec, &[1], 100).await.unwrap();
        let problems = [spec.digest()];
        let stopped = |t: &LeasedTask, timed_out: bool| Report {
            worker: "w".into(),
            lease_id: t.lease_id,
            run_id: t.run_id,
            generation: t.generation,
            index: t.index,
            objectives: Vec::new(),
            violation: 0.0,
            error: Some("Timeout after 600 s".into()),
            seconds: 600.0,
            problem: t.problem.clone(),
            details: None,
            timed_out,
        };
        let mut task = d.lease("w", &problems, 1, Instant::now()).remove(0);
        let first = task.clone();
        let mut others = Vec::new();
        for stop in 1..=WALL_CLOCK_STOPS {
            let (verdict, done) = d.submit(stopped(&task, true));
            done.expect("every stop is written").await.unwrap();
            assert_eq!(store.stops(1, None).await.unwrap(), vec![(0, first.index, stop)]);
            assert_eq!(d.summaries()[0].stops, u64::from(stop));
            if stop == WALL_CLOCK_STOPS {
                assert_eq!(verdict, Verdict::Accepted);
                break;
            }
            assert!(matches!(&verdict, Verdict::Again(r) if r.contains(&format!("stop {stop} of 3"))), "{verdict:?}");
            assert!(store.evaluations(1, None).await.unwrap().is_empty(), "a stop is not a result");
            assert!(d.runs[&task.run_id].opt.pending().contains(&(task.index as usize)), "nothing told");
            if stop == 1 {
                // A restarted coordinator counts the stops stored before it, and numbers
                // attempts on from the lease log.
                d.flush_lease_log().await.unwrap();
                drop(d);
                d = Dispatcher::load(store.clone(), Duration::from_secs(60)).await.unwrap();
                assert_eq!(d.summaries()[0].stops, 1);
            }
            let (again, rest): (Vec<_>, Vec<_>) =
                d.lease("w", &problems, 1_000, Instant::now()).into_iter().partition(|t| t.index == first.index);
            task = again.into_iter().next().expect("the stopped task is free again");
            assert_eq!((task.params.clone(), task.attempt), (first.params.clone(), stop + 1));
            others.extend(rest);
        }
        let (verdict, done) = d.submit(stopped(&others[0], false));
        assert_eq!(verdict, Verdict::Accepted, "a failure that is not the clock's is a result");
        done.unwrap().await.unwrap();
        let rows = store.evaluations(1, Some(0)).await.unwrap();
        let error = |i: u32| rows.iter().find(|e| e.index == i).and_then(|e| e.error.clone()).unwrap();
        assert_eq!(error(first.index), "Timeout after 600 s; stopped by the wall clock 3 times");
        assert_eq!(error(others[0].index), "Timeout after 600 s");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
