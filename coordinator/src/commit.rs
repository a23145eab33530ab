//! Group commit: results are written by one task that gathers whatever has queued up into
//! a single transaction, so one fsync covers many results. Every result is acknowledged to
//! its worker only after the transaction holding it has committed; a run's next
//! generation is released for leasing only after the state that opens it has committed.
//! A wall-clock stop is written the same way, ahead of any later result of its task, and
//! acknowledged only once durable, so a restart counts it.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use tokio::sync::{Notify, mpsc, oneshot};
use tracing::error;

use crate::store::{Pending, Stop, Store};

enum Job {
    Record {
        pending: Box<Pending>,
        committed: Arc<AtomicU64>,
        done: oneshot::Sender<()>,
    },
    Stop {
        stop: Stop,
        done: oneshot::Sender<()>,
    },
    /// Completes once everything queued before it has committed.
    Barrier(oneshot::Sender<()>),
}

#[derive(Clone)]
pub struct Committer {
    tx: mpsc::UnboundedSender<Job>,
}

/// The most results in one transaction: bounds the latency a large backlog adds.
const MAX_BATCH: usize = 4_096;

impl Committer {
    /// Starts the writer task. `work_available` is woken after a batch that opened a new
    /// generation.
    pub fn spawn(store: Store, work_available: Arc<Notify>) -> Self {
        let (tx, mut rx) = mpsc::unbounded_channel::<Job>();
        tokio::spawn(async move {
            while let Some(first) = rx.recv().await {
                let mut jobs = vec![first];
                while jobs.len() < MAX_BATCH {
                    match rx.try_recv() {
                        Ok(j) => jobs.push(j),
                        Err(_) => break,
                    }
                }
                let mut stops = Vec::new();
                let mut batch = Vec::new();
                for job in &jobs {
                    match job {
                        Job::Record { pending, .. } => batch.push((**pending).clone()),
                        Job::Stop { stop, .. } => stops.push(stop.clone()),
                        Job::Barrier(_) => {}
                    }
                }
                if !(batch.is_empty() && stops.is_empty())
                    && let Err(e) = store.record_batch(&stops, &batch).await
                {
                    // The optimisers are now ahead of the store: stop at once; a restart
                    // resumes from what was committed.
                    error!("committing results failed, stopping: {e:#}");
                    std::process::exit(70);
                }
                let mut opened = false;
                for job in jobs {
                    match job {
                        Job::Record { pending, committed, done } => {
                            if let Some((generation, _)) = pending.next_state {
                                committed.fetch_max(generation, Ordering::Release);
                                opened = true;
                            }
                            let _ = done.send(());
                        }
                        Job::Stop { done, .. } | Job::Barrier(done) => {
                            let _ = done.send(());
                        }
                    }
                }
                if opened {
                    work_available.notify_waiters();
                }
            }
        });
        Self { tx }
    }

    /// Queues a result; the receiver completes when it is durable.
    pub fn record(&self, pending: Pending, committed: Arc<AtomicU64>) -> oneshot::Receiver<()> {
        let (done, rx) = oneshot::channel();
        if self.tx.send(Job::Record { pending: Box::new(pending), committed, done }).is_err() {
            error!("the commit task is gone, stopping");
            std::process::exit(70);
        }
        rx
    }

    /// Queues a wall-clock stop; the receiver completes when it is durable.
    pub fn stop(&self, stop: Stop) -> oneshot::Receiver<()> {
        let (done, rx) = oneshot::channel();
        if self.tx.send(Job::Stop { stop, done }).is_err() {
            error!("the commit task is gone, stopping");
            std::process::exit(70);
        }
        rx
    }

    /// Completes when everything queued so far is durable.
    pub fn barrier(&self) -> oneshot::Receiver<()> {
        let (done, rx) = oneshot::channel();
        let _ = self.tx.send(Job::Barrier(done));
        rx
    }
}
