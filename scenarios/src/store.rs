//! The results store: every campaign a user runs, kept in one SQLite file, so that a regression
//! is a question about change over time (`sonotwin history`, `sonotwin regress`) rather than
//! about two JSON files someone remembered to keep.
//!
//! One row per run in `runs` (when, what scenario and seed, which policy checkpoint and software
//! version, and the whole results file as written), with its per-goal summaries in `goals` and
//! its trials in `trials` for queries across runs. Writers append in one `IMMEDIATE`
//! transaction each and wait (up to [`BUSY_TIMEOUT`]) for one another, so parallel shards'
//! merges and two terminals never interleave a half-written run. The journal stays SQLite's
//! default rollback journal rather than WAL: WAL needs shared memory on one host, and a lab's
//! store often sits on a cluster's network filesystem.

use std::path::{Path, PathBuf};
use std::time::Duration;

use rusqlite::{params, Connection, OptionalExtension, TransactionBehavior};
use thiserror::Error;

use crate::results::{CampaignResults, GoalSummary, TaskKind};
use controllers::episode::EndReason;

/// The store's own schema version (`PRAGMA user_version`); a file of a newer one is refused.
pub const STORE_SCHEMA_VERSION: i64 = 1;

/// How long a writer waits for another to finish before giving up.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(60);

/// The store's file name beside a results file (`--out`), when no `--store` is given.
pub const STORE_FILE_NAME: &str = "sonotwin-runs.sqlite";

#[derive(Debug, Error)]
pub enum StoreError {
    #[error("results store {path}: {what}: {source}")]
    Sqlite {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: rusqlite::Error,
    },
    #[error(
        "results store {path} has schema version {found}; this sonotwin reads version \
         {STORE_SCHEMA_VERSION} (written by a newer sonotwin?)"
    )]
    NewerSchema { path: PathBuf, found: i64 },
    #[error("results store {path}: no run #{id}")]
    NoSuchRun { path: PathBuf, id: i64 },
    #[error("results store {path}: run #{id} holds results that do not parse: {source}")]
    BadRun {
        path: PathBuf,
        id: i64,
        #[source]
        source: serde_json::Error,
    },
    #[error("cannot read the checkpoint {path} to hash it for the results store: {source}")]
    Checkpoint {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot create the folder {path} for the results store: {source}")]
    Folder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// What a results file does not say about a run: when it was stored and with what.
#[derive(Clone, Debug, PartialEq)]
pub struct RunMeta {
    /// Seconds since the Unix epoch (UTC) when the run was stored.
    pub recorded_unix_s: i64,
    /// `sonotwin`'s version and commit, e.g. `0.1.0 (019aa71)`.
    pub software_version: String,
    /// SHA-256 of the policy's (and world model's) checkpoint files, `None` for scripted policies.
    pub policy_hash: Option<String>,
    /// Where the results came from (the `--out` file or an imported file), for people.
    pub source: Option<String>,
}

/// A stored run, without its trials.
#[derive(Clone, Debug, PartialEq)]
pub struct StoredRun {
    pub id: i64,
    pub recorded_unix_s: i64,
    pub scenario: String,
    pub scenario_hash: Option<String>,
    pub task: TaskKind,
    pub seed: u64,
    pub policy_hash: Option<String>,
    pub software_version: String,
    pub trials: u32,
    pub partial: bool,
    pub wall_time_s: f64,
    pub source: Option<String>,
    pub goals: Vec<GoalSummary>,
}

impl StoredRun {
    /// `recorded_unix_s` as RFC 3339 UTC (`2026-12-24T07:00:00Z`).
    pub fn recorded_at(&self) -> String {
        format_unix_s(self.recorded_unix_s)
    }
}

/// RFC 3339 UTC of a Unix time (the number itself where it is out of range).
pub fn format_unix_s(s: i64) -> String {
    jiff::Timestamp::from_second(s)
        .map(|t| t.to_string())
        .unwrap_or_else(|_| s.to_string())
}

/// Which runs to list.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunFilter {
    /// Only runs of this scenario (its content hash, [`crate::scenario::Scenario::content_hash`]).
    pub scenario_hash: Option<String>,
    /// Only this run.
    pub id: Option<i64>,
    /// Only complete runs (no Ctrl-C'd ones).
    pub complete_only: bool,
    /// At most this many, the newest.
    pub limit: Option<usize>,
}

/// An open results store.
#[derive(Debug)]
pub struct ResultsStore {
    conn: Connection,
    path: PathBuf,
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS runs (
    id               INTEGER PRIMARY KEY AUTOINCREMENT,
    recorded_unix_s  INTEGER NOT NULL,
    scenario         TEXT NOT NULL,
    scenario_hash    TEXT,
    task             TEXT NOT NULL,
    seed             TEXT NOT NULL,
    policy_hash      TEXT,
    software_version TEXT NOT NULL,
    trials           INTEGER NOT NULL,
    partial          INTEGER NOT NULL,
    wall_time_s      REAL NOT NULL,
    sim_time_s       REAL NOT NULL,
    source           TEXT,
    results_json     TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS runs_by_scenario ON runs (scenario_hash, id);
CREATE TABLE IF NOT EXISTS goals (
    run_id       INTEGER NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    goal         INTEGER NOT NULL,
    name         TEXT NOT NULL,
    trials       INTEGER NOT NULL,
    successes    INTEGER NOT NULL,
    success_rate REAL NOT NULL,
    ci95_low     REAL NOT NULL,
    ci95_high    REAL NOT NULL,
    avg_steps    REAL,
    avg_time_s   REAL,
    PRIMARY KEY (run_id, goal)
);
CREATE TABLE IF NOT EXISTS trials (
    run_id        INTEGER NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    trial         INTEGER NOT NULL,
    seed          TEXT NOT NULL,
    subject       TEXT NOT NULL,
    goals_reached INTEGER NOT NULL,
    end_reason    TEXT NOT NULL,
    max_force_n   REAL NOT NULL,
    sim_time_s    REAL NOT NULL,
    PRIMARY KEY (run_id, trial)
);
";

impl ResultsStore {
    /// Opens the store at `path`, creating it (and its folder) when absent. A file that is not
    /// a store, or one of a newer schema, is refused without being changed.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| StoreError::Folder {
                path: dir.to_path_buf(),
                source,
            })?;
        }
        let sql = |what| sqlite_error(path, what);
        let mut conn = Connection::open(path).map_err(sql("cannot open it"))?;
        conn.busy_timeout(BUSY_TIMEOUT)
            .map_err(sql("cannot set its busy timeout"))?;
        conn.pragma_update(None, "foreign_keys", true)
            .map_err(sql("cannot enable foreign keys"))?;
        let found: i64 = conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .map_err(sql("cannot read it (is it an SQLite file?)"))?;
        if found > STORE_SCHEMA_VERSION {
            return Err(StoreError::NewerSchema {
                path: path.to_path_buf(),
                found,
            });
        }
        if found < STORE_SCHEMA_VERSION {
            let tx = conn
                .transaction_with_behavior(TransactionBehavior::Immediate)
                .map_err(sql("cannot lock it to create its tables"))?;
            tx.execute_batch(SCHEMA)
                .map_err(sql("cannot create its tables"))?;
            tx.pragma_update(None, "user_version", STORE_SCHEMA_VERSION)
                .map_err(sql("cannot set its schema version"))?;
            tx.commit().map_err(sql("cannot create its tables"))?;
        }
        Ok(ResultsStore {
            conn,
            path: path.to_path_buf(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn err(&self, what: &'static str) -> impl FnOnce(rusqlite::Error) -> StoreError + '_ {
        sqlite_error(&self.path, what)
    }

    /// Appends one run (all of it or nothing) and returns its id.
    pub fn append(&mut self, results: &CampaignResults, meta: &RunMeta) -> Result<i64, StoreError> {
        // The transaction borrows the connection, so errors are built from a copy of the path.
        let path = self.path.clone();
        let sql = |what| sqlite_error(&path, what);
        // A results value always serialises (plain data); keep the error in the store's terms.
        let json = serde_json::to_string(results).map_err(|e| StoreError::Sqlite {
            path: path.clone(),
            what: "cannot write the results as JSON",
            source: rusqlite::Error::ToSqlConversionFailure(Box::new(e)),
        })?;
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(sql("cannot lock it to append a run"))?;
        tx.execute(
            "INSERT INTO runs (recorded_unix_s, scenario, scenario_hash, task, seed, policy_hash,
                 software_version, trials, partial, wall_time_s, sim_time_s, source, results_json)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13)",
            params![
                meta.recorded_unix_s,
                results.scenario,
                results.scenario_hash,
                task_name(results.task),
                results.seed.to_string(),
                meta.policy_hash,
                meta.software_version,
                results.trials.len() as i64,
                results.partial.is_some(),
                results.wall_time_s,
                results.sim_time_s,
                meta.source,
                json,
            ],
        )
        .map_err(sql("cannot append the run"))?;
        let id = tx.last_insert_rowid();
        {
            let mut goal = tx
                .prepare(
                    "INSERT INTO goals (run_id, goal, name, trials, successes, success_rate,
                         ci95_low, ci95_high, avg_steps, avg_time_s)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
                )
                .map_err(sql("cannot append the run's goals"))?;
            for g in &results.goals {
                goal.execute(params![
                    id,
                    g.index as i64,
                    g.name,
                    g.trials as i64,
                    g.successes as i64,
                    g.success_rate,
                    g.ci95[0],
                    g.ci95[1],
                    g.avg_steps,
                    g.avg_time_s,
                ])
                .map_err(sql("cannot append the run's goals"))?;
            }
            let mut trial = tx
                .prepare(
                    "INSERT INTO trials (run_id, trial, seed, subject, goals_reached, end_reason,
                         max_force_n, sim_time_s)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                )
                .map_err(sql("cannot append the run's trials"))?;
            for t in &results.trials {
                trial
                    .execute(params![
                        id,
                        t.trial as i64,
                        t.seed.to_string(),
                        t.subject,
                        t.goals.iter().filter(|g| g.reached).count() as i64,
                        end_reason_name(&t.outcome.end),
                        t.outcome.forces.max_force_n,
                        t.sim_time_s,
                    ])
                    .map_err(sql("cannot append the run's trials"))?;
            }
        }
        tx.commit().map_err(sql("cannot commit the run"))?;
        Ok(id)
    }

    /// The runs that pass `filter`, oldest first (the newest `limit` of them).
    pub fn runs(&self, filter: &RunFilter) -> Result<Vec<StoredRun>, StoreError> {
        let limit = filter.limit.map_or(-1, |l| l as i64);
        let mut stmt = self
            .conn
            .prepare(
                "SELECT id, recorded_unix_s, scenario, scenario_hash, task, seed, policy_hash,
                        software_version, trials, partial, wall_time_s, source
                 FROM runs
                 WHERE (?1 IS NULL OR scenario_hash = ?1) AND (?2 = 0 OR partial = 0)
                   AND (?3 IS NULL OR id = ?3)
                 ORDER BY id DESC LIMIT ?4",
            )
            .map_err(self.err("cannot list its runs"))?;
        let rows = stmt
            .query_map(
                params![filter.scenario_hash, filter.complete_only, filter.id, limit],
                |r| {
                    Ok(StoredRun {
                        id: r.get(0)?,
                        recorded_unix_s: r.get(1)?,
                        scenario: r.get(2)?,
                        scenario_hash: r.get(3)?,
                        task: parse_task(&r.get::<_, String>(4)?)
                            .ok_or_else(|| bad_column(4, "task"))?,
                        seed: r
                            .get::<_, String>(5)?
                            .parse()
                            .map_err(|_| bad_column(5, "seed"))?,
                        policy_hash: r.get(6)?,
                        software_version: r.get(7)?,
                        trials: r.get(8)?,
                        partial: r.get(9)?,
                        wall_time_s: r.get(10)?,
                        source: r.get(11)?,
                        goals: Vec::new(),
                    })
                },
            )
            .map_err(self.err("cannot list its runs"))?;
        let mut runs = rows
            .collect::<Result<Vec<_>, _>>()
            .map_err(self.err("cannot list its runs"))?;
        runs.reverse();
        for run in &mut runs {
            run.goals = self.goals(run.id)?;
        }
        Ok(runs)
    }

    fn goals(&self, id: i64) -> Result<Vec<GoalSummary>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached(
                "SELECT goal, name, trials, successes, success_rate, ci95_low, ci95_high,
                        avg_steps, avg_time_s
                 FROM goals WHERE run_id = ?1 ORDER BY goal",
            )
            .map_err(self.err("cannot read a run's goals"))?;
        let rows = stmt
            .query_map([id], |r| {
                Ok(GoalSummary {
                    index: r.get::<_, i64>(0)? as usize,
                    name: r.get(1)?,
                    trials: r.get::<_, i64>(2)? as usize,
                    successes: r.get::<_, i64>(3)? as usize,
                    success_rate: r.get(4)?,
                    ci95: [r.get(5)?, r.get(6)?],
                    avg_steps: r.get(7)?,
                    avg_time_s: r.get(8)?,
                })
            })
            .map_err(self.err("cannot read a run's goals"))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(self.err("cannot read a run's goals"))
    }

    /// One run, `None` when there is no such id.
    pub fn run(&self, id: i64) -> Result<Option<StoredRun>, StoreError> {
        let filter = RunFilter {
            id: Some(id),
            ..RunFilter::default()
        };
        Ok(self.runs(&filter)?.pop())
    }

    /// The results file of run `id`, as it was stored.
    pub fn results(&self, id: i64) -> Result<CampaignResults, StoreError> {
        let json: Option<String> = self
            .conn
            .query_row("SELECT results_json FROM runs WHERE id = ?1", [id], |r| {
                r.get(0)
            })
            .optional()
            .map_err(self.err("cannot read a run"))?;
        let json = json.ok_or_else(|| StoreError::NoSuchRun {
            path: self.path.clone(),
            id,
        })?;
        serde_json::from_str(&json).map_err(|source| StoreError::BadRun {
            path: self.path.clone(),
            id,
            source,
        })
    }

    /// How many runs the store holds.
    pub fn count(&self) -> Result<u64, StoreError> {
        self.conn
            .query_row("SELECT COUNT(*) FROM runs", [], |r| r.get::<_, i64>(0))
            .map(|n| n as u64)
            .map_err(self.err("cannot count its runs"))
    }
}

/// The store's error for an SQLite call that failed doing `what`.
fn sqlite_error<'p>(
    path: &'p Path,
    what: &'static str,
) -> impl FnOnce(rusqlite::Error) -> StoreError + 'p {
    move |source| StoreError::Sqlite {
        path: path.to_path_buf(),
        what,
        source,
    }
}

/// SHA-256 (hex) over the contents of `files` in order, each prefixed by its length, so that a
/// run's policy is named by what its checkpoints hold, not by their paths; `None` without files
/// (scripted policies).
pub fn checkpoint_hash(files: &[PathBuf]) -> Result<Option<String>, StoreError> {
    use sha2::Digest;
    if files.is_empty() {
        return Ok(None);
    }
    let mut h = sha2::Sha256::new();
    for f in files {
        let bytes = std::fs::read(f).map_err(|source| StoreError::Checkpoint {
            path: f.clone(),
            source,
        })?;
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(&bytes);
    }
    Ok(Some(
        h.finalize().iter().map(|b| format!("{b:02x}")).collect(),
    ))
}

fn task_name(t: TaskKind) -> &'static str {
    match t {
        TaskKind::Carotid => "carotid",
        TaskKind::Thyroid => "thyroid",
    }
}

fn parse_task(s: &str) -> Option<TaskKind> {
    match s {
        "carotid" => Some(TaskKind::Carotid),
        "thyroid" => Some(TaskKind::Thyroid),
        _ => None,
    }
}

/// A column whose text this build cannot read back (a task or seed written by something else).
fn bad_column(index: usize, what: &str) -> rusqlite::Error {
    rusqlite::Error::FromSqlConversionFailure(
        index,
        rusqlite::types::Type::Text,
        format!("not a {what} this sonotwin knows").into(),
    )
}

/// The end reason's name as the results file spells its variant.
pub fn end_reason_name(e: &EndReason) -> &'static str {
    match e {
        EndReason::Completed => "completed",
        EndReason::StepBudget => "step_budget",
        EndReason::TimeBudget => "time_budget",
        EndReason::PrematureStop { .. } => "premature_stop",
        EndReason::SafetyStop { .. } => "safety_stop",
        EndReason::PortFailure { .. } => "port_failure",
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::results::{SafetySummary, RESULTS_SCHEMA_VERSION};

    /// A campaign of `n` trials per goal with `successes` of them reached, no trial records.
    pub(crate) fn results(
        name: &str,
        hash: &str,
        successes: &[usize],
        n: usize,
    ) -> CampaignResults {
        let goals = successes
            .iter()
            .enumerate()
            .map(|(i, &k)| GoalSummary {
                index: i,
                name: format!("goal{}", i + 1),
                trials: n,
                successes: k,
                success_rate: k as f64 / n as f64,
                ci95: crate::report::wilson95(k, n),
                avg_steps: Some(100.0 + i as f64),
                avg_time_s: None,
            })
            .collect();
        CampaignResults {
            schema_version: RESULTS_SCHEMA_VERSION,
            scenario: name.into(),
            task: TaskKind::Carotid,
            seed: u64::MAX - 3,
            scenario_hash: Some(hash.into()),
            shard: None,
            goals,
            safety: SafetySummary::default(),
            force_hard_limit_n: 12.0,
            safety_report: None,
            force_traces: Vec::new(),
            trials: Vec::new(),
            wall_time_s: 1.5,
            sim_time_s: 30.0,
            partial: None,
            deployment: None,
        }
    }

    fn meta(t: i64) -> RunMeta {
        RunMeta {
            recorded_unix_s: t,
            software_version: "0.1.0 (test)".into(),
            policy_hash: Some("ab".repeat(32)),
            source: None,
        }
    }

    #[test]
    fn a_run_reads_back_as_it_was_stored_and_runs_filter_by_scenario() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("nested/runs.sqlite");
        let mut store = ResultsStore::open(&path).expect("open");
        let a = results("a", "hash-a", &[10, 9], 10);
        let b = results("b", "hash-b", &[3], 10);
        let ia = store.append(&a, &meta(1_800_000_000)).expect("append a");
        let ib = store.append(&b, &meta(1_800_000_100)).expect("append b");
        let ia2 = store
            .append(&a, &meta(1_800_000_200))
            .expect("append a again");
        assert!(ia < ib && ib < ia2);
        assert_eq!(store.results(ib).expect("results"), b);
        // Reopened: the same runs, oldest first, with their goals and the u64 seed intact.
        let store = ResultsStore::open(&path).expect("reopen");
        let all = store.runs(&RunFilter::default()).expect("runs");
        assert_eq!(all.iter().map(|r| r.id).collect::<Vec<_>>(), [ia, ib, ia2]);
        assert_eq!(all[0].goals, a.goals);
        assert_eq!(all[0].seed, u64::MAX - 3);
        assert_eq!(all[1].recorded_at(), "2027-01-15T08:01:40Z");
        let only_a = store
            .runs(&RunFilter {
                scenario_hash: Some("hash-a".into()),
                limit: Some(1),
                ..RunFilter::default()
            })
            .expect("runs");
        assert_eq!(only_a.iter().map(|r| r.id).collect::<Vec<_>>(), [ia2]);
        assert!(store.run(12345).expect("run").is_none());
        assert!(matches!(
            store.results(12345),
            Err(StoreError::NoSuchRun { id: 12345, .. })
        ));
    }

    #[test]
    fn a_file_that_is_not_a_store_is_refused_and_left_as_it_was() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("notes.txt");
        let text = "my notes, not a database\n".repeat(40);
        std::fs::write(&path, &text).expect("write");
        let e = ResultsStore::open(&path).expect_err("refused").to_string();
        assert!(e.contains("notes.txt"), "{e}");
        assert_eq!(std::fs::read_to_string(&path).expect("read"), text);
    }

    #[test]
    fn a_store_of_a_newer_schema_is_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("runs.sqlite");
        {
            let c = Connection::open(&path).expect("sqlite");
            c.pragma_update(None, "user_version", STORE_SCHEMA_VERSION + 1)
                .expect("pragma");
        }
        let e = ResultsStore::open(&path).expect_err("refused");
        assert!(matches!(e, StoreError::NewerSchema { found: 2, .. }), "{e}");
    }

    #[test]
    fn the_policy_hash_follows_the_checkpoints_contents_not_their_names() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (p, q) = (dir.path().join("p.bin"), dir.path().join("q.bin"));
        std::fs::write(&p, b"weights").expect("write");
        std::fs::write(&q, b"weights").expect("write");
        let hp = checkpoint_hash(std::slice::from_ref(&p)).expect("hash");
        assert_eq!(hp, checkpoint_hash(std::slice::from_ref(&q)).expect("hash"));
        std::fs::write(&q, b"weightz").expect("write");
        assert_ne!(hp, checkpoint_hash(std::slice::from_ref(&q)).expect("hash"));
        assert_eq!(checkpoint_hash(&[]).expect("hash"), None);
        let missing = dir.path().join("missing.bin");
        let e = checkpoint_hash(&[missing])
            .expect_err("refused")
            .to_string();
        assert!(e.contains("missing.bin"), "{e}");
    }
}
