//! The run store: one SQLite file through sqlx, written by one connection. Every accepted
//! evaluation and every committed optimiser state lives here, so a coordinator killed at
//! any instant restarts from the file alone.
//!
//! WAL with `synchronous=FULL`: a commit survives power loss, and readers (exports, a
//! report) never block the writer.

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{Connection, Row, SqliteConnection, SqlitePool};

use crate::optimizer::Mamalgam;

#[derive(Clone)]
pub struct Store {
    pool: SqlitePool,
}

/// One accepted result, as recorded.
#[derive(Clone, Debug)]
pub struct Evaluation {
    pub run_id: i64,
    pub generation: u64,
    pub index: u32,
    pub params: Vec<f64>,
    /// `None` when the evaluation failed.
    pub objectives: Option<Vec<f64>>,
    pub violation: Option<f64>,
    pub status: &'static str,
    pub error: Option<String>,
    pub worker: String,
    pub attempt: u32,
    pub seconds: f64,
    /// The evaluator's report beside the objectives (JSON), if it gave one.
    pub details: Option<String>,
}

/// A wall-clock stop of a task, as recorded: not a result (`dispatch::WALL_CLOCK_STOPS`).
#[derive(Clone, Debug)]
pub struct Stop {
    pub run_id: i64,
    pub generation: u64,
    pub index: u32,
    /// 1 for the task's first stop.
    pub stop: u32,
    pub worker: String,
    pub seconds: f64,
    pub reason: String,
}

/// A result waiting to be committed, with the state it completes, if any.
#[derive(Clone, Debug)]
pub struct Pending {
    pub evaluation: Evaluation,
    /// The next generation's number and serialised optimiser state.
    pub next_state: Option<(u64, String)>,
    pub finished: bool,
}

pub struct RunRow {
    pub id: i64,
    pub study_id: i64,
    pub seed: u64,
    pub problem: String,
    pub budget: u64,
    pub finished: bool,
    /// The identity of the build that evaluates it (`identity::this_build`); `None` for
    /// runs created before builds were recorded.
    pub build: Option<String>,
}

/// Opening a store migrates it, and migrating writes. A file that is some other SQLite
/// database (a `--db` typed wrong) is refused before anything is written to it; so is an
/// empty one, unless the store is to be created there (a reader, such as the report, would
/// otherwise turn it into an empty store and then say it holds no runs).
async fn refuse_other_databases(path: &Path, create: bool) -> Result<()> {
    let options = file_options(path).read_only(true);
    let mut connection = SqliteConnection::connect_with(&options)
        .await
        .with_context(|| format!("opening database {}", path.display()))?;
    let tables: Vec<String> = sqlx::query_scalar(
        "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%' ORDER BY name",
    )
    .fetch_all(&mut connection)
    .await
    .with_context(|| format!("opening database {}", path.display()))?;
    connection.close().await.ok();
    if tables.is_empty() && !create {
        anyhow::bail!("database {} is empty: it is not a brachyfit store", path.display());
    }
    if !tables.is_empty() && !tables.iter().any(|t| t == "_sqlx_migrations") {
        anyhow::bail!(
            "database {} is not a brachyfit store (it holds other tables: {}); choose another file",
            path.display(),
            tables.join(", ")
        );
    }
    Ok(())
}

/// The file at `path`, taken as a name: not a URL (whose `?` and `%` sqlx would read as
/// options and escapes) and not SQLite's `:memory:`, so that the store is the file the
/// checks above looked at.
fn file_options(path: &Path) -> SqliteConnectOptions {
    let file = if path.is_relative() { Path::new(".").join(path) } else { path.to_path_buf() };
    SqliteConnectOptions::new().filename(file)
}

impl Store {
    /// Opens (creating if needed) and migrates the database.
    pub async fn open(path: &Path, create: bool) -> Result<Self> {
        if path.exists() {
            refuse_other_databases(path, create).await?;
        } else if !create {
            anyhow::bail!("database {} does not exist", path.display());
        }
        let options = file_options(path)
            .create_if_missing(create)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .busy_timeout(Duration::from_secs(10))
            .foreign_keys(true);
        let pool = SqlitePoolOptions::new()
            .max_connections(1)
            .connect_with(options)
            .await
            .with_context(|| format!("opening database {}", path.display()))?;
        sqlx::migrate!("./migrations").run(&pool).await.with_context(|| format!("migrating {}", path.display()))?;
        Ok(Self { pool })
    }

    pub async fn put_problem(&self, digest: &str, definition: &[u8]) -> Result<()> {
        sqlx::query("INSERT OR IGNORE INTO problems (digest, definition) VALUES (?, ?)")
            .bind(digest)
            .bind(definition)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    pub async fn problem(&self, digest: &str) -> Result<Option<Vec<u8>>> {
        let row = sqlx::query("SELECT definition FROM problems WHERE digest = ?")
            .bind(digest)
            .fetch_optional(&self.pool)
            .await?;
        Ok(row.map(|r| r.get::<Vec<u8>, _>(0)))
    }

    pub async fn put_scene(&self, digest: &str, bundle: &[u8]) -> Result<()> {
        sqlx::query("INSERT OR IGNORE INTO scenes (digest, bundle) VALUES (?, ?)")
            .bind(digest)
            .bind(bundle)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// A scene bundle file's bytes by digest.
    pub async fn scene(&self, digest: &str) -> Result<Option<Vec<u8>>> {
        let row =
            sqlx::query("SELECT bundle FROM scenes WHERE digest = ?").bind(digest).fetch_optional(&self.pool).await?;
        Ok(row.map(|r| r.get::<Vec<u8>, _>(0)))
    }

    pub async fn has_scene(&self, digest: &str) -> Result<bool> {
        let row = sqlx::query("SELECT 1 FROM scenes WHERE digest = ?").bind(digest).fetch_optional(&self.pool).await?;
        Ok(row.is_some())
    }

    /// Creates a study and its runs with their initial optimiser states, in one
    /// transaction. Returns the study id and the run ids in seed order.
    pub async fn create_study(
        &self,
        name: &str,
        problem: &str,
        budget: u64,
        build: &str,
        runs: &[(u64, &Mamalgam)],
    ) -> Result<(i64, Vec<i64>)> {
        let mut tx = self.pool.begin().await?;
        let study: i64 = sqlx::query("INSERT INTO studies (name, problem, budget) VALUES (?, ?, ?) RETURNING id")
            .bind(name)
            .bind(problem)
            .bind(budget as i64)
            .fetch_one(&mut *tx)
            .await?
            .get(0);
        let mut ids = Vec::new();
        for (seed, state) in runs {
            let id: i64 = sqlx::query("INSERT INTO runs (study_id, seed, build) VALUES (?, ?, ?) RETURNING id")
                .bind(study)
                .bind(*seed as i64)
                .bind(build)
                .fetch_one(&mut *tx)
                .await?
                .get(0);
            insert_state(&mut tx, id, state).await?;
            ids.push(id);
        }
        tx.commit().await?;
        Ok((study, ids))
    }

    pub async fn runs(&self) -> Result<Vec<RunRow>> {
        let rows = sqlx::query(
            "SELECT runs.id, runs.study_id, runs.seed, studies.problem, studies.budget, runs.finished, runs.build
             FROM runs JOIN studies ON studies.id = runs.study_id ORDER BY runs.id",
        )
        .fetch_all(&self.pool)
        .await?;
        Ok(rows
            .into_iter()
            .map(|r| RunRow {
                id: r.get(0),
                study_id: r.get(1),
                seed: r.get::<i64, _>(2) as u64,
                problem: r.get(3),
                budget: r.get::<i64, _>(4) as u64,
                finished: r.get::<i64, _>(5) != 0,
                build: r.get(6),
            })
            .collect())
    }

    /// Records the build of a run that has none recorded (one created before builds were).
    pub async fn adopt_build(&self, run: i64, build: &str) -> Result<()> {
        sqlx::query("UPDATE runs SET build = ? WHERE id = ? AND build IS NULL")
            .bind(build)
            .bind(run)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// The last committed optimiser state of a run.
    pub async fn latest_state(&self, run: i64) -> Result<Mamalgam> {
        let row = sqlx::query("SELECT state FROM generations WHERE run_id = ? ORDER BY generation DESC LIMIT 1")
            .bind(run)
            .fetch_one(&self.pool)
            .await
            .with_context(|| format!("run {run} has no committed state"))?;
        let text: String = row.get(0);
        serde_json::from_str(&text).with_context(|| format!("run {run}: stored optimiser state does not parse"))
    }

    /// Accepted results of one generation, in index order.
    pub async fn evaluations(&self, run: i64, generation: Option<u64>) -> Result<Vec<Evaluation>> {
        let rows = sqlx::query(
            "SELECT run_id, generation, idx, params, objectives, violation, status, error, worker, attempt, seconds, details
             FROM evaluations WHERE run_id = ? AND (? IS NULL OR generation = ?) ORDER BY generation, idx",
        )
        .bind(run)
        .bind(generation.map(|g| g as i64))
        .bind(generation.map(|g| g as i64))
        .fetch_all(&self.pool)
        .await?;
        rows.into_iter()
            .map(|r| {
                let params: String = r.get(3);
                let objectives: Option<String> = r.get(4);
                let status: String = r.get(6);
                Ok(Evaluation {
                    run_id: r.get(0),
                    generation: r.get::<i64, _>(1) as u64,
                    index: r.get::<i64, _>(2) as u32,
                    params: serde_json::from_str(&params)?,
                    objectives: objectives.map(|o| serde_json::from_str(&o)).transpose()?,
                    violation: r.get(5),
                    status: if status == "ok" { "ok" } else { "failed" },
                    error: r.get(7),
                    worker: r.get(8),
                    attempt: r.get::<i64, _>(9) as u32,
                    seconds: r.get(10),
                    details: r.get(11),
                })
            })
            .collect()
    }

    /// Wall-clock stops per task of a run, in task order, of one generation or of all:
    /// (generation, index, stops).
    pub async fn stops(&self, run: i64, generation: Option<u64>) -> Result<Vec<(u64, u32, u32)>> {
        let rows = sqlx::query(
            "SELECT generation, idx, COUNT(*) FROM stops WHERE run_id = ? AND (? IS NULL OR generation = ?)
             GROUP BY generation, idx ORDER BY generation, idx",
        )
        .bind(run)
        .bind(generation.map(|g| g as i64))
        .bind(generation.map(|g| g as i64))
        .fetch_all(&self.pool)
        .await?;
        Ok(rows
            .into_iter()
            .map(|r| (r.get::<i64, _>(0) as u64, r.get::<i64, _>(1) as u32, r.get::<i64, _>(2) as u32))
            .collect())
    }

    /// Every evaluation's wall time of a run, in task order.
    pub async fn seconds(&self, run: i64) -> Result<Vec<f64>> {
        Ok(sqlx::query_scalar("SELECT seconds FROM evaluations WHERE run_id = ? ORDER BY generation, idx")
            .bind(run)
            .fetch_all(&self.pool)
            .await?)
    }

    /// Records wall-clock stops and accepted results and, for each result that closed its
    /// generation, the optimiser state of the next one (generation number and JSON), all in
    /// one transaction: one fsync for the whole batch. A result whose task already has one
    /// fails the whole batch: `dispatch` keeps duplicates from getting this far, so one
    /// that does is a bug, and nothing of it is written.
    pub async fn record_batch(&self, stops: &[Stop], batch: &[Pending]) -> Result<()> {
        let mut tx = self.pool.begin().await?;
        for s in stops {
            sqlx::query(
                "INSERT INTO stops (run_id, generation, idx, stop, worker, seconds, reason) VALUES (?, ?, ?, ?, ?, ?, ?)",
            )
            .bind(s.run_id)
            .bind(s.generation as i64)
            .bind(s.index as i64)
            .bind(s.stop as i64)
            .bind(&s.worker)
            .bind(s.seconds)
            .bind(&s.reason)
            .execute(&mut *tx)
            .await?;
        }
        for p in batch {
            let e = &p.evaluation;
            let done = sqlx::query(
                "INSERT OR IGNORE INTO evaluations
                 (run_id, generation, idx, params, objectives, violation, status, error, worker, attempt, seconds, details)
                 VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            )
            .bind(e.run_id)
            .bind(e.generation as i64)
            .bind(e.index as i64)
            .bind(serde_json::to_string(&e.params)?)
            .bind(e.objectives.as_ref().map(serde_json::to_string).transpose()?)
            .bind(e.violation)
            .bind(e.status)
            .bind(e.error.as_deref())
            .bind(&e.worker)
            .bind(e.attempt as i64)
            .bind(e.seconds)
            .bind(e.details.as_deref())
            .execute(&mut *tx)
            .await?;
            anyhow::ensure!(
                done.rows_affected() == 1,
                "run {} task {}:{} already had a stored result",
                e.run_id,
                e.generation,
                e.index
            );
            if let Some((generation, state)) = &p.next_state {
                sqlx::query("INSERT INTO generations (run_id, generation, state) VALUES (?, ?, ?)")
                    .bind(e.run_id)
                    .bind(*generation as i64)
                    .bind(state)
                    .execute(&mut *tx)
                    .await?;
            }
            if p.finished {
                sqlx::query("UPDATE runs SET finished = 1 WHERE id = ?").bind(e.run_id).execute(&mut *tx).await?;
            }
        }
        tx.commit().await?;
        Ok(())
    }

    pub async fn record_leases(&self, epoch: i64, leases: &[(u64, i64, u64, u32, String, u32)]) -> Result<()> {
        let mut tx = self.pool.begin().await?;
        for (id, run, generation, idx, worker, attempt) in leases {
            sqlx::query(
                "INSERT INTO leases (id, epoch, run_id, generation, idx, worker, attempt) VALUES (?, ?, ?, ?, ?, ?, ?)",
            )
            .bind(*id as i64)
            .bind(epoch)
            .bind(*run)
            .bind(*generation as i64)
            .bind(*idx as i64)
            .bind(worker)
            .bind(*attempt as i64)
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        Ok(())
    }

    /// The last attempt handed out of each task of a run's generation that has a lease on
    /// record: (index, attempt). A restarted coordinator numbers the next attempt on from it.
    pub async fn attempts(&self, run: i64, generation: u64) -> Result<Vec<(u32, u32)>> {
        let rows = sqlx::query(
            "SELECT idx, MAX(attempt) FROM leases WHERE run_id = ? AND generation = ? GROUP BY idx ORDER BY idx",
        )
        .bind(run)
        .bind(generation as i64)
        .fetch_all(&self.pool)
        .await?;
        Ok(rows.into_iter().map(|r| (r.get::<i64, _>(0) as u32, r.get::<i64, _>(1) as u32)).collect())
    }

    /// A number that grows with every coordinator start, so lease ids never repeat.
    pub async fn next_epoch(&self) -> Result<i64> {
        let row = sqlx::query("SELECT COALESCE(MAX(epoch), 0) + 1 FROM leases").fetch_one(&self.pool).await?;
        Ok(row.get(0))
    }
}

async fn insert_state(tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>, run: i64, state: &Mamalgam) -> Result<()> {
    sqlx::query("INSERT INTO generations (run_id, generation, state) VALUES (?, ?, ?)")
        .bind(run)
        .bind(state.generation() as i64)
        .bind(serde_json::to_string(state)?)
        .execute(&mut **tx)
        .await?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn another_database_is_refused_and_left_as_it_was() {
        let dir = crate::scratch::dir("store-other");
        let db = dir.join("other.db");
        let options = file_options(&db).create_if_missing(true);
        let mut connection = SqliteConnection::connect_with(&options).await.unwrap();
        sqlx::query("CREATE TABLE patients (id INTEGER PRIMARY KEY)").execute(&mut connection).await.unwrap();
        connection.close().await.unwrap();
        let before = std::fs::read(&db).unwrap();
        for create in [true, false] {
            let error = format!("{:#}", Store::open(&db, create).await.err().expect("refused"));
            assert!(error.contains("is not a brachyfit store (it holds other tables: patients)"), "{error}");
        }
        assert_eq!(std::fs::read(&db).unwrap(), before, "not a byte written");
        assert!(!dir.join("other.db-wal").exists());
    }

    /// A `--db` is the file it names, whatever its characters: nothing in it is read as a
    /// URL's options or escapes.
    #[tokio::test]
    async fn a_store_is_the_file_its_path_names() {
        let dir = crate::scratch::dir("store-names");
        for name in ["r.db?mode=memory", "%41.db", "a b#c.db"] {
            let path = dir.join(name);
            Store::open(&path, true).await.unwrap().put_problem("d", b"{}").await.unwrap();
            assert!(path.is_file(), "{name}");
            let again = Store::open(&path, false).await.unwrap();
            assert_eq!(again.problem("d").await.unwrap().as_deref(), Some(&b"{}"[..]), "{name}");
        }
        assert!(!dir.join("r.db").exists() && !dir.join("A.db").exists());
    }

    #[tokio::test]
    async fn an_empty_file_becomes_a_store_only_where_one_is_to_be_created() {
        let dir = crate::scratch::dir("store-empty");
        let db = dir.join("empty.db");
        std::fs::write(&db, b"").unwrap();
        let error = format!("{:#}", Store::open(&db, false).await.err().expect("refused"));
        assert!(error.contains("is empty: it is not a brachyfit store"), "{error}");
        assert_eq!(std::fs::metadata(&db).unwrap().len(), 0);
        assert!(!dir.join("empty.db-wal").exists());
        let store = Store::open(&db, true).await.unwrap();
        assert!(store.runs().await.unwrap().is_empty());
        drop(store);
        Store::open(&db, false).await.expect("a store now");
    }
}
