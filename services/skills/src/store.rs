//! Persistent storage of demonstrations and versioned skills in SQLite.
//!
//! One database file (`skills.sqlite3`) under the data directory, in WAL mode with
//! `synchronous = FULL`: a committed write survives a crash or SIGKILL of the process, and every
//! write is one transaction, so a write that fails half-way (or a process killed half-way)
//! leaves nothing behind. Readers never block the writer (WAL).
//!
//! Layout: `demonstrations` (metadata as JSON) with one `demonstration_arms` row per arm whose
//! samples are a blob of little-endian `f64`s, 9 per sample (`t`, then the UDQ
//! `[w x y z | w x y z]`); `skills` keyed by (name, version) with the summary and the full
//! skill as JSON; `skill_names` remembers the last version ever given to a name, so a name that
//! is deleted and learned again never reuses a version number; `executions` keeps each
//! execution's status and final report, so a finished execution can be read after a restart.
//!
//! Schema changes are migrations: `meta.schema_version` says which have run, each later one
//! runs once in its own transaction at [`Store::open`], and a file from a newer build is
//! refused rather than misread.

use dqdmp_dmp::io::Sample;
use dqdmp_dq::Udq;
use dqdmp_msgs::{ExecutionState, ExecutionStatus, SkillSummary};
// Demonstration metadata is a wire payload (replies of the Zenoh queryables), so it is defined
// in the msgs crate.
pub use dqdmp_msgs::{DemoArmInfo, DemoSource, DemonstrationInfo};
use rusqlite::{Connection, OptionalExtension, params};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use thiserror::Error;

/// File name of the database inside the data directory.
pub const DB_FILE: &str = "skills.sqlite3";

/// Version 1: demonstrations and skills. Version 2 adds `executions`.
const SCHEMA_VERSION: i64 = 2;

/// The message an execution gets when the service finds it unfinished at start-up.
pub const INTERRUPTED: &str = "interrupted: the service stopped before the execution ended";

/// Why a storage operation failed.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum StoreError {
    /// SQLite failed (I/O, constraint, corruption).
    #[error("sqlite: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// The data directory cannot be created.
    #[error("data directory {path}: {source}")]
    Dir {
        /// The directory.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A stored row does not decode (a newer schema, or a damaged file).
    #[error("corrupt row in {table}: {reason}")]
    Corrupt {
        /// Table name.
        table: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The database was written by a newer dqdmp.
    #[error("database schema version {found} is newer than this build's {SCHEMA_VERSION}")]
    SchemaTooNew {
        /// Version found in the file.
        found: i64,
    },
    /// Two arms of one demonstration share a name.
    #[error("duplicate arm {0:?} in one demonstration")]
    DuplicateArm(String),
    /// Another process (or another store in this one) has the data directory open.
    #[error(
        "data directory {path} is in use by another dqdmp process (lock file {lock}); \
         stop it first or give this one another --data-dir"
    )]
    Locked {
        /// The directory.
        path: PathBuf,
        /// The lock file.
        lock: PathBuf,
    },
}

/// One arm of a demonstration to store.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoArm {
    /// Arm name (`left`, `right`, ...).
    pub arm: String,
    /// Origin format: `tum`, `csv`, `qtm`, `setpoint`, `mocap`, `synthetic`.
    pub format: String,
    /// Time-stamped poses, strictly increasing in time.
    pub samples: Vec<Sample>,
}

/// A demonstration to store.
#[derive(Debug, Clone, PartialEq)]
pub struct NewDemonstration {
    /// Human-readable name (not unique).
    pub name: String,
    /// Where it came from.
    pub source: DemoSource,
    /// One entry per arm.
    pub arms: Vec<DemoArm>,
}

impl NewDemonstration {
    /// A synthetic two-arm demonstration (`left`, `right`).
    pub fn bimanual(name: &str, left: Vec<Sample>, right: Vec<Sample>) -> Self {
        let arm = |arm: &str, samples| DemoArm {
            arm: arm.into(),
            format: "synthetic".into(),
            samples,
        };
        Self {
            name: name.into(),
            source: DemoSource::Synthetic,
            arms: vec![arm("left", left), arm("right", right)],
        }
    }
}

/// A stored demonstration with its samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Demonstration {
    /// Metadata.
    pub info: DemonstrationInfo,
    /// Samples per arm, in the order of `info.arms`.
    pub arms: Vec<(String, Vec<Sample>)>,
}

/// A stored skill version: its summary and the full skill as JSON (the DMP crate's type).
#[derive(Debug, Clone, PartialEq)]
pub struct StoredSkill {
    /// The summary (name, version, parameters, training errors).
    pub summary: SkillSummary,
    /// The serialized skill.
    pub skill_json: String,
}

/// The skills database. Cheap operations run under one mutex-guarded connection; SQLite
/// serialises writers anyway.
#[derive(Debug)]
pub struct Store {
    conn: Mutex<Connection>,
    path: PathBuf,
    /// Held (an advisory exclusive lock) for as long as the store is open: a second process
    /// on the same directory would mark this one's running executions interrupted.
    _lock: std::fs::File,
    #[cfg(test)]
    fail_skill_after_insert: std::sync::atomic::AtomicBool,
}

fn parse_state(s: &str) -> Option<ExecutionState> {
    ExecutionState::ALL.into_iter().find(|st| st.as_str() == s)
}

/// Median rate of a sample list (0 when undefined).
pub fn median_rate(samples: &[Sample]) -> f64 {
    let mut dts: Vec<f64> = samples.windows(2).map(|w| w[1].t - w[0].t).collect();
    if dts.is_empty() {
        return 0.0;
    }
    dts.sort_by(f64::total_cmp);
    let m = dts[dts.len() / 2];
    if m > 0.0 { 1.0 / m } else { 0.0 }
}

fn encode_samples(samples: &[Sample]) -> Vec<u8> {
    let mut out = Vec::with_capacity(samples.len() * 72);
    for s in samples {
        out.extend_from_slice(&s.t.to_le_bytes());
        for c in s.pose.to_array() {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    out
}

fn decode_samples(blob: &[u8]) -> Result<Vec<Sample>, StoreError> {
    let corrupt = |reason: String| StoreError::Corrupt {
        table: "demonstration_arms",
        reason,
    };
    if !blob.len().is_multiple_of(72) {
        return Err(corrupt(format!("sample blob of {} bytes", blob.len())));
    }
    blob.chunks_exact(72)
        .map(|c| {
            let mut v = [0.0; 9];
            for (i, x) in v.iter_mut().enumerate() {
                let mut b = [0u8; 8];
                b.copy_from_slice(&c[i * 8..i * 8 + 8]);
                *x = f64::from_le_bytes(b);
            }
            let mut a = [0.0; 8];
            a.copy_from_slice(&v[1..]);
            let pose = Udq::try_from_array(a).map_err(|e| corrupt(e.to_string()))?;
            Ok(Sample { t: v[0], pose })
        })
        .collect()
}

/// Name of the lock file in the data directory.
pub const LOCK_FILE: &str = "dqdmp.lock";

/// Takes the data directory's lock, without waiting. The lock is the OS's (`flock`), so it
/// goes away with the process however it ends; the file itself stays and is harmless.
fn lock_dir(data_dir: &Path) -> Result<std::fs::File, StoreError> {
    let lock = data_dir.join(LOCK_FILE);
    let dir_err = |source| StoreError::Dir {
        path: data_dir.to_owned(),
        source,
    };
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock)
        .map_err(dir_err)?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => Err(StoreError::Locked {
            path: data_dir.to_owned(),
            lock,
        }),
        Err(std::fs::TryLockError::Error(e)) => Err(dir_err(e)),
    }
}

impl Store {
    /// Opens (creating if needed) the database under `data_dir`, which it locks against
    /// every other store (in this or another process) until dropped
    /// ([`StoreError::Locked`]).
    pub fn open(data_dir: &Path) -> Result<Self, StoreError> {
        std::fs::create_dir_all(data_dir).map_err(|source| StoreError::Dir {
            path: data_dir.to_owned(),
            source,
        })?;
        let _lock = lock_dir(data_dir)?;
        let path = data_dir.join(DB_FILE);
        let conn = Connection::open(&path)?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "FULL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        conn.execute_batch(
            "BEGIN;
             CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value INTEGER NOT NULL);
             CREATE TABLE IF NOT EXISTS demonstrations (
                 seq INTEGER PRIMARY KEY AUTOINCREMENT,
                 name TEXT NOT NULL,
                 created_unix_ms INTEGER NOT NULL,
                 source TEXT NOT NULL);
             CREATE TABLE IF NOT EXISTS demonstration_arms (
                 seq INTEGER NOT NULL REFERENCES demonstrations(seq) ON DELETE CASCADE,
                 arm TEXT NOT NULL,
                 format TEXT NOT NULL,
                 samples INTEGER NOT NULL,
                 duration_s REAL NOT NULL,
                 rate_hz REAL NOT NULL,
                 data BLOB NOT NULL,
                 PRIMARY KEY (seq, arm));
             CREATE TABLE IF NOT EXISTS skill_names (
                 name TEXT PRIMARY KEY, last_version INTEGER NOT NULL);
             CREATE TABLE IF NOT EXISTS skills (
                 name TEXT NOT NULL,
                 version INTEGER NOT NULL,
                 created_unix_ms INTEGER NOT NULL,
                 summary TEXT NOT NULL,
                 skill TEXT NOT NULL,
                 PRIMARY KEY (name, version));
             INSERT OR IGNORE INTO meta (key, value) VALUES ('schema_version', 1);
             COMMIT;",
        )?;
        let found: i64 = conn.query_row(
            "SELECT value FROM meta WHERE key = 'schema_version'",
            [],
            |r| r.get(0),
        )?;
        if found > SCHEMA_VERSION {
            return Err(StoreError::SchemaTooNew { found });
        }
        if found < 2 {
            // `seq` orders executions and keeps ids unique across restarts (see
            // `max_execution_seq`); the status columns mirror `ExecutionStatus`.
            conn.execute_batch(
                "BEGIN;
                 CREATE TABLE IF NOT EXISTS executions (
                     id TEXT PRIMARY KEY,
                     seq INTEGER NOT NULL,
                     skill TEXT NOT NULL,
                     version INTEGER NOT NULL,
                     state TEXT NOT NULL,
                     progress REAL NOT NULL,
                     message TEXT NOT NULL,
                     report TEXT,
                     created_unix_ms INTEGER NOT NULL,
                     updated_unix_ms INTEGER NOT NULL);
                 CREATE INDEX IF NOT EXISTS executions_seq ON executions (seq);
                 UPDATE meta SET value = 2 WHERE key = 'schema_version';
                 COMMIT;",
            )?;
            tracing::info!(path = %path.display(), "skills database migrated to schema 2");
        }
        tracing::info!(path = %path.display(), "skills database open");
        Ok(Self {
            conn: Mutex::new(conn),
            path,
            _lock,
            #[cfg(test)]
            fail_skill_after_insert: std::sync::atomic::AtomicBool::new(false),
        })
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn conn(&self) -> std::sync::MutexGuard<'_, Connection> {
        // A panic while holding the lock cannot leave SQLite inconsistent (the transaction
        // rolls back on drop), so a poisoned lock is safe to reuse.
        self.conn.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Stores a demonstration in one transaction; returns its metadata.
    pub fn put_demonstration(
        &self,
        demo: &NewDemonstration,
    ) -> Result<DemonstrationInfo, StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let created = dqdmp_msgs::unix_ms();
        let source = serde_json::to_value(demo.source)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default();
        tx.execute(
            "INSERT INTO demonstrations (name, created_unix_ms, source) VALUES (?1, ?2, ?3)",
            params![demo.name, created as i64, source],
        )?;
        let seq = tx.last_insert_rowid();
        let mut arms = Vec::with_capacity(demo.arms.len());
        for a in &demo.arms {
            let duration = match (a.samples.first(), a.samples.last()) {
                (Some(f), Some(l)) => l.t - f.t,
                _ => 0.0,
            };
            let rate = median_rate(&a.samples);
            let res = tx.execute(
                "INSERT INTO demonstration_arms (seq, arm, format, samples, duration_s, rate_hz, data)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                params![
                    seq,
                    a.arm,
                    a.format,
                    a.samples.len() as i64,
                    duration,
                    rate,
                    encode_samples(&a.samples)
                ],
            );
            if let Err(rusqlite::Error::SqliteFailure(e, _)) = &res
                && e.code == rusqlite::ErrorCode::ConstraintViolation
            {
                return Err(StoreError::DuplicateArm(a.arm.clone()));
            }
            res?;
            arms.push(DemoArmInfo {
                arm: a.arm.clone(),
                format: a.format.clone(),
                samples: a.samples.len(),
                duration_s: duration,
                rate_hz: rate,
            });
        }
        tx.commit()?;
        arms.sort_by(|a, b| a.arm.cmp(&b.arm));
        Ok(DemonstrationInfo {
            id: format!("demo-{seq}"),
            name: demo.name.clone(),
            created_unix_ms: created,
            source: demo.source,
            arms,
        })
    }

    fn parse_demo_id(id: &str) -> Option<i64> {
        let n = id.strip_prefix("demo-")?;
        if n.is_empty() || !n.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        n.parse().ok()
    }

    fn demo_info(conn: &Connection, seq: i64) -> Result<Option<DemonstrationInfo>, StoreError> {
        let head = conn
            .query_row(
                "SELECT name, created_unix_ms, source FROM demonstrations WHERE seq = ?1",
                [seq],
                |r| {
                    Ok((
                        r.get::<_, String>(0)?,
                        r.get::<_, i64>(1)?,
                        r.get::<_, String>(2)?,
                    ))
                },
            )
            .optional()?;
        let Some((name, created, source)) = head else {
            return Ok(None);
        };
        let source: DemoSource = serde_json::from_value(serde_json::Value::String(source))
            .map_err(|e| StoreError::Corrupt {
                table: "demonstrations",
                reason: e.to_string(),
            })?;
        let mut stmt = conn.prepare(
            "SELECT arm, format, samples, duration_s, rate_hz FROM demonstration_arms
             WHERE seq = ?1 ORDER BY arm",
        )?;
        let arms = stmt
            .query_map([seq], |r| {
                Ok(DemoArmInfo {
                    arm: r.get(0)?,
                    format: r.get(1)?,
                    samples: r.get::<_, i64>(2)?.max(0) as usize,
                    duration_s: r.get(3)?,
                    rate_hz: r.get(4)?,
                })
            })?
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Some(DemonstrationInfo {
            id: format!("demo-{seq}"),
            name,
            created_unix_ms: created.max(0) as u64,
            source,
            arms,
        }))
    }

    /// All demonstrations' metadata, oldest first.
    pub fn list_demonstrations(&self) -> Result<Vec<DemonstrationInfo>, StoreError> {
        let conn = self.conn();
        let seqs: Vec<i64> = conn
            .prepare("SELECT seq FROM demonstrations ORDER BY seq")?
            .query_map([], |r| r.get(0))?
            .collect::<Result<_, _>>()?;
        let mut out = Vec::with_capacity(seqs.len());
        for s in seqs {
            if let Some(i) = Self::demo_info(&conn, s)? {
                out.push(i);
            }
        }
        Ok(out)
    }

    /// One demonstration's metadata.
    pub fn demonstration_info(&self, id: &str) -> Result<Option<DemonstrationInfo>, StoreError> {
        let Some(seq) = Self::parse_demo_id(id) else {
            return Ok(None);
        };
        Self::demo_info(&self.conn(), seq)
    }

    /// One demonstration with its samples.
    pub fn demonstration(&self, id: &str) -> Result<Option<Demonstration>, StoreError> {
        let Some(seq) = Self::parse_demo_id(id) else {
            return Ok(None);
        };
        let conn = self.conn();
        let Some(info) = Self::demo_info(&conn, seq)? else {
            return Ok(None);
        };
        let mut stmt =
            conn.prepare("SELECT arm, data FROM demonstration_arms WHERE seq = ?1 ORDER BY arm")?;
        let rows = stmt
            .query_map([seq], |r| {
                Ok((r.get::<_, String>(0)?, r.get::<_, Vec<u8>>(1)?))
            })?
            .collect::<Result<Vec<_>, _>>()?;
        let arms = rows
            .into_iter()
            .map(|(arm, blob)| Ok((arm, decode_samples(&blob)?)))
            .collect::<Result<Vec<_>, StoreError>>()?;
        Ok(Some(Demonstration { info, arms }))
    }

    /// Stores a new version of the skill `summary.name` in one transaction. The version in
    /// `summary` is ignored and replaced by the next one; the stored summary is returned.
    /// `skill_json` is produced by `make_json(&summary_with_version)`, so the skill body can
    /// carry its own version.
    pub fn put_skill(
        &self,
        mut summary: SkillSummary,
        make_json: impl FnOnce(&SkillSummary) -> Result<String, serde_json::Error>,
    ) -> Result<StoredSkill, StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let last: Option<i64> = tx
            .query_row(
                "SELECT last_version FROM skill_names WHERE name = ?1",
                [&summary.name],
                |r| r.get(0),
            )
            .optional()?;
        let version = last.unwrap_or(0) + 1;
        summary.version = u32::try_from(version).map_err(|_| StoreError::Corrupt {
            table: "skill_names",
            reason: format!("version {version} out of range"),
        })?;
        tx.execute(
            "INSERT INTO skill_names (name, last_version) VALUES (?1, ?2)
             ON CONFLICT(name) DO UPDATE SET last_version = excluded.last_version",
            params![summary.name, version],
        )?;
        let summary_json = serde_json::to_string(&summary).map_err(|e| StoreError::Corrupt {
            table: "skills",
            reason: e.to_string(),
        })?;
        let skill_json = make_json(&summary).map_err(|e| StoreError::Corrupt {
            table: "skills",
            reason: e.to_string(),
        })?;
        tx.execute(
            "INSERT INTO skills (name, version, created_unix_ms, summary, skill)
             VALUES (?1, ?2, ?3, ?4, ?5)",
            params![
                summary.name,
                version,
                summary.created_unix_ms as i64,
                summary_json,
                skill_json
            ],
        )?;
        #[cfg(test)]
        if self
            .fail_skill_after_insert
            .load(std::sync::atomic::Ordering::SeqCst)
        {
            // Dropping `tx` without commit rolls back, as a crash would.
            return Err(StoreError::Corrupt {
                table: "skills",
                reason: "injected failure".into(),
            });
        }
        tx.commit()?;
        Ok(StoredSkill {
            summary,
            skill_json,
        })
    }

    fn row_to_skill(summary: String, skill: String) -> Result<StoredSkill, StoreError> {
        let summary = serde_json::from_str(&summary).map_err(|e| StoreError::Corrupt {
            table: "skills",
            reason: e.to_string(),
        })?;
        Ok(StoredSkill {
            summary,
            skill_json: skill,
        })
    }

    /// A skill: the given version, or the latest when `version` is `None`.
    pub fn skill(
        &self,
        name: &str,
        version: Option<u32>,
    ) -> Result<Option<StoredSkill>, StoreError> {
        let conn = self.conn();
        let row = match version {
            Some(v) => conn
                .query_row(
                    "SELECT summary, skill FROM skills WHERE name = ?1 AND version = ?2",
                    params![name, v],
                    |r| Ok((r.get(0)?, r.get(1)?)),
                )
                .optional()?,
            None => conn
                .query_row(
                    "SELECT summary, skill FROM skills WHERE name = ?1
                     ORDER BY version DESC LIMIT 1",
                    [name],
                    |r| Ok((r.get(0)?, r.get(1)?)),
                )
                .optional()?,
        };
        row.map(|(s, k)| Self::row_to_skill(s, k)).transpose()
    }

    /// The latest version of every skill, by name.
    pub fn list_skills(&self) -> Result<Vec<SkillSummary>, StoreError> {
        let conn = self.conn();
        let mut stmt = conn.prepare(
            "SELECT s.summary FROM skills s
             JOIN (SELECT name, MAX(version) AS v FROM skills GROUP BY name) m
               ON s.name = m.name AND s.version = m.v
             ORDER BY s.name",
        )?;
        let rows = stmt
            .query_map([], |r| r.get::<_, String>(0))?
            .collect::<Result<Vec<_>, _>>()?;
        rows.into_iter()
            .map(|s| {
                serde_json::from_str(&s).map_err(|e| StoreError::Corrupt {
                    table: "skills",
                    reason: e.to_string(),
                })
            })
            .collect()
    }

    /// The versions stored under a name, ascending.
    pub fn skill_versions(&self, name: &str) -> Result<Vec<u32>, StoreError> {
        let conn = self.conn();
        let mut stmt =
            conn.prepare("SELECT version FROM skills WHERE name = ?1 ORDER BY version")?;
        let v = stmt
            .query_map([name], |r| r.get::<_, u32>(0))?
            .collect::<Result<Vec<_>, _>>()?;
        Ok(v)
    }

    /// Deletes every version of a skill; returns how many were deleted.
    pub fn delete_skill(&self, name: &str) -> Result<usize, StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let n = tx.execute("DELETE FROM skills WHERE name = ?1", [name])?;
        tx.commit()?;
        Ok(n)
    }

    /// Records a new execution (normally `pending`); `seq` is its number, unique per store.
    pub fn insert_execution(&self, seq: u64, st: &ExecutionStatus) -> Result<(), StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let now = dqdmp_msgs::unix_ms() as i64;
        tx.execute(
            "INSERT INTO executions
               (id, seq, skill, version, state, progress, message, report, created_unix_ms, updated_unix_ms)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?9)",
            params![
                st.id,
                i64::try_from(seq).unwrap_or(i64::MAX),
                st.skill,
                st.version,
                st.state.as_str(),
                st.progress,
                st.message,
                st.report_json,
                now
            ],
        )?;
        tx.commit()?;
        Ok(())
    }

    /// Overwrites an execution's state, progress, message and report; `false` when no such
    /// execution is stored.
    pub fn update_execution(&self, st: &ExecutionStatus) -> Result<bool, StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let n = tx.execute(
            "UPDATE executions SET state = ?2, progress = ?3, message = ?4, report = ?5,
                 updated_unix_ms = ?6
             WHERE id = ?1",
            params![
                st.id,
                st.state.as_str(),
                st.progress,
                st.message,
                st.report_json,
                dqdmp_msgs::unix_ms() as i64
            ],
        )?;
        tx.commit()?;
        Ok(n == 1)
    }

    /// A stored execution's last recorded status.
    pub fn execution(&self, id: &str) -> Result<Option<ExecutionStatus>, StoreError> {
        let conn = self.conn();
        let row = conn
            .query_row(
                "SELECT id, skill, version, state, progress, message, report FROM executions
                 WHERE id = ?1",
                [id],
                |r| {
                    Ok((
                        r.get::<_, String>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, u32>(2)?,
                        r.get::<_, String>(3)?,
                        r.get::<_, f64>(4)?,
                        r.get::<_, String>(5)?,
                        r.get::<_, Option<String>>(6)?,
                    ))
                },
            )
            .optional()?;
        row.map(
            |(id, skill, version, state, progress, message, report_json)| {
                Ok(ExecutionStatus {
                    state: parse_state(&state).ok_or_else(|| StoreError::Corrupt {
                        table: "executions",
                        reason: format!("state {state:?}"),
                    })?,
                    id,
                    skill,
                    version,
                    progress,
                    message,
                    report_json,
                })
            },
        )
        .transpose()
    }

    /// The largest execution number stored (0 when none): new ones continue after it.
    pub fn max_execution_seq(&self) -> Result<u64, StoreError> {
        let n: Option<i64> = self
            .conn()
            .query_row("SELECT MAX(seq) FROM executions", [], |r| r.get(0))?;
        Ok(n.map_or(0, |n| u64::try_from(n).unwrap_or(0)))
    }

    /// Marks every execution still `pending` or `running` as `failed` with [`INTERRUPTED`]:
    /// at start-up nothing is executing yet, so such a row was cut off by a crash or a kill.
    /// Returns the ids.
    pub fn fail_unfinished_executions(&self) -> Result<Vec<String>, StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let ids: Vec<String> = tx
            .prepare(
                "SELECT id FROM executions WHERE state IN ('pending', 'running') ORDER BY seq",
            )?
            .query_map([], |r| r.get(0))?
            .collect::<Result<_, _>>()?;
        tx.execute(
            "UPDATE executions SET state = 'failed', message = ?1, updated_unix_ms = ?2
             WHERE state IN ('pending', 'running')",
            params![INTERRUPTED, dqdmp_msgs::unix_ms() as i64],
        )?;
        tx.commit()?;
        Ok(ids)
    }

    #[cfg(test)]
    pub(crate) fn inject_skill_failure(&self, on: bool) {
        self.fail_skill_after_insert
            .store(on, std::sync::atomic::Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};
    use dqdmp_msgs::{LearnMethod, TrainingError};

    fn samples(n: usize, dx: f64) -> Vec<Sample> {
        (0..n)
            .map(|i| {
                let t = i as f64 * 0.01;
                let r = UnitQuaternion::from_euler_angles(0.1 * t, -0.2 * t, 0.3);
                Sample {
                    t,
                    pose: Udq::from_rt(&r, &Vector3::new(dx + t, 0.5 * t, 1.0)),
                }
            })
            .collect()
    }

    fn demo() -> NewDemonstration {
        NewDemonstration {
            name: "foam".into(),
            source: DemoSource::Upload,
            arms: vec![
                DemoArm {
                    arm: "right".into(),
                    format: "tum".into(),
                    samples: samples(11, 0.0),
                },
                DemoArm {
                    arm: "left".into(),
                    format: "csv".into(),
                    samples: samples(7, 1.0),
                },
            ],
        }
    }

    fn summary(name: &str) -> SkillSummary {
        SkillSummary {
            name: name.into(),
            version: 0,
            method: LearnMethod::Coupled,
            arms: vec!["left".into()],
            basis: 20,
            k: 25.0,
            alpha_s: 0.1,
            duration_s: 1.5,
            demonstration: "demo-1".into(),
            created_unix_ms: 1234,
            training_errors: vec![TrainingError {
                arm: "left".into(),
                position_rms_m: 1e-4,
                position_max_m: 2e-4,
                rotation_rms_rad: 1e-3,
                rotation_max_rad: 2e-3,
            }],
        }
    }

    #[test]
    fn one_store_per_data_directory() {
        let dir = tempfile::tempdir().unwrap();
        let first = Store::open(dir.path()).unwrap();
        let e = Store::open(dir.path()).unwrap_err();
        assert!(matches!(e, StoreError::Locked { .. }), "{e}");
        assert!(
            e.to_string().contains("in use by another dqdmp process"),
            "{e}"
        );
        drop(first);
        Store::open(dir.path()).unwrap();
    }

    #[test]
    fn demonstrations_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let d = demo();
        let info = store.put_demonstration(&d).unwrap();
        assert_eq!(info.id, "demo-1");
        let got = store.demonstration(&info.id).unwrap().unwrap();
        assert_eq!(got.info, info);
        // Sorted by arm name: left, then right.
        assert_eq!(got.arms[0].0, "left");
        // Renormalised on the way in (the stored file is not trusted), so equal to rounding.
        let close = |a: &[Sample], b: &[Sample]| {
            assert_eq!(a.len(), b.len());
            for (x, y) in a.iter().zip(b) {
                assert_eq!(x.t, y.t);
                for (p, q) in x.pose.to_array().iter().zip(y.pose.to_array()) {
                    assert!((p - q).abs() < 1e-15, "{p} vs {q}");
                }
            }
        };
        close(&got.arms[0].1, &d.arms[1].samples);
        close(&got.arms[1].1, &d.arms[0].samples);
        assert_eq!(info.arms[1].samples, 11);
        assert!((info.arms[1].duration_s - 0.1).abs() < 1e-12);
        assert!((info.arms[1].rate_hz - 100.0).abs() < 1e-6);
        assert!(store.demonstration("demo-2").unwrap().is_none());
        assert!(store.demonstration("nope").unwrap().is_none());
        assert_eq!(store.list_demonstrations().unwrap(), vec![info]);
    }

    #[test]
    fn failed_demonstration_write_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let mut d = demo();
        d.arms[1].arm = "right".into();
        let err = store.put_demonstration(&d).unwrap_err();
        assert!(
            matches!(err, StoreError::DuplicateArm(ref a) if a == "right"),
            "{err}"
        );
        assert!(store.list_demonstrations().unwrap().is_empty());
        // Nothing orphaned in the arms table either.
        let n: i64 = store
            .conn()
            .query_row("SELECT COUNT(*) FROM demonstration_arms", [], |r| r.get(0))
            .unwrap();
        assert_eq!(n, 0);
    }

    #[test]
    fn skills_are_versioned_and_deletable() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let a1 = store
            .put_skill(summary("pick"), |_| Ok("{\"w\":1}".into()))
            .unwrap();
        let mut s2 = summary("pick");
        s2.basis = 30;
        let a2 = store
            .put_skill(s2, |s| Ok(format!("{{\"v\":{}}}", s.version)))
            .unwrap();
        store
            .put_skill(summary("place"), |_| Ok("{}".into()))
            .unwrap();
        assert_eq!((a1.summary.version, a2.summary.version), (1, 2));
        assert_eq!(a2.skill_json, "{\"v\":2}");
        assert_eq!(store.skill("pick", None).unwrap().unwrap(), a2);
        assert_eq!(store.skill("pick", Some(1)).unwrap().unwrap(), a1);
        assert!(store.skill("pick", Some(3)).unwrap().is_none());
        let list = store.list_skills().unwrap();
        assert_eq!(
            list.iter()
                .map(|s| (s.name.as_str(), s.version))
                .collect::<Vec<_>>(),
            vec![("pick", 2), ("place", 1)]
        );
        assert_eq!(store.skill_versions("pick").unwrap(), vec![1, 2]);
        assert_eq!(store.delete_skill("pick").unwrap(), 2);
        assert!(store.skill("pick", None).unwrap().is_none());
        assert_eq!(store.delete_skill("pick").unwrap(), 0);
        // A deleted name never reuses a version number.
        let again = store
            .put_skill(summary("pick"), |_| Ok("{}".into()))
            .unwrap();
        assert_eq!(again.summary.version, 3);
    }

    #[test]
    fn failed_skill_write_leaves_nothing_and_reopen_sees_committed_data() {
        let dir = tempfile::tempdir().unwrap();
        let (info, first) = {
            let store = Store::open(dir.path()).unwrap();
            let info = store.put_demonstration(&demo()).unwrap();
            let first = store
                .put_skill(summary("pick"), |_| Ok("{}".into()))
                .unwrap();
            store.inject_skill_failure(true);
            assert!(
                store
                    .put_skill(summary("pick"), |_| Ok("{}".into()))
                    .is_err()
            );
            store.inject_skill_failure(false);
            // A serialisation failure inside the transaction also rolls back.
            assert!(
                store
                    .put_skill(summary("pick"), |_| serde_json::from_str::<String>("boom"))
                    .is_err()
            );
            assert_eq!(store.skill_versions("pick").unwrap(), vec![1]);
            (info, first)
        };
        let store = Store::open(dir.path()).unwrap();
        assert_eq!(store.skill("pick", None).unwrap().unwrap(), first);
        assert_eq!(store.skill_versions("pick").unwrap(), vec![1]);
        assert_eq!(store.demonstration_info(&info.id).unwrap().unwrap(), info);
        // The rolled-back attempts did not consume version numbers.
        let next = store
            .put_skill(summary("pick"), |_| Ok("{}".into()))
            .unwrap();
        assert_eq!(next.summary.version, 2);
        let mode: String = store
            .conn()
            .query_row("PRAGMA journal_mode", [], |r| r.get(0))
            .unwrap();
        assert_eq!(mode.to_lowercase(), "wal");
    }

    #[test]
    fn a_schema_1_file_gains_the_executions_table_and_keeps_its_skills() {
        let dir = tempfile::tempdir().unwrap();
        let first = {
            let store = Store::open(dir.path()).unwrap();
            let first = store
                .put_skill(summary("pick"), |_| Ok("{}".into()))
                .unwrap();
            // Back to what a build before executions were stored wrote.
            store
                .conn()
                .execute_batch(
                    "DROP TABLE executions; UPDATE meta SET value = 1 WHERE key = 'schema_version';",
                )
                .unwrap();
            first
        };
        let store = Store::open(dir.path()).unwrap();
        let version: i64 = store
            .conn()
            .query_row(
                "SELECT value FROM meta WHERE key = 'schema_version'",
                [],
                |r| r.get(0),
            )
            .unwrap();
        assert_eq!(version, 2);
        assert_eq!(store.skill("pick", None).unwrap().unwrap(), first);
        assert_eq!(store.max_execution_seq().unwrap(), 0);
        let st = ExecutionStatus {
            id: "exec-1".into(),
            skill: "pick".into(),
            version: 1,
            state: ExecutionState::Pending,
            progress: 0.0,
            message: "planned".into(),
            report_json: None,
        };
        store.insert_execution(1, &st).unwrap();
        assert_eq!(store.execution("exec-1").unwrap().unwrap(), st);
        // An id is recorded once.
        assert!(store.insert_execution(2, &st).is_err());
        assert!(
            !store
                .update_execution(&ExecutionStatus {
                    id: "exec-9".into(),
                    ..st
                })
                .unwrap()
        );
        assert!(store.execution("exec-9").unwrap().is_none());
        store
            .conn()
            .execute("UPDATE meta SET value = 3 WHERE key = 'schema_version'", [])
            .unwrap();
        drop(store);
        assert!(matches!(
            Store::open(dir.path()),
            Err(StoreError::SchemaTooNew { found: 3 })
        ));
    }
}
