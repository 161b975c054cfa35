//! The servers' SQL stores: SQLite (embedded, the default: WAL, one
//! transaction per change) or PostgreSQL (selected by a `postgres://`
//! URL) behind one small interface, so that every query is written once
//! and the same tests run against both. Transactions are serialised on
//! both (SQLite's `BEGIN IMMEDIATE`; a transaction-scoped advisory lock
//! on PostgreSQL), so a check and the change it guards cannot interleave
//! with another's. Schema changes are numbered migrations, applied in
//! order at open and recorded in `schema_version`.

use std::{
    path::{Path, PathBuf},
    sync::Mutex,
    time::{SystemTime, UNIX_EPOCH},
};

use crate::{Error, Result};

/// A value bound to or read from a query.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// SQL NULL.
    Null,
    /// An integer.
    Int(i64),
    /// Text.
    Text(String),
    /// Bytes.
    Blob(Vec<u8>),
}

impl From<&str> for Value {
    fn from(s: &str) -> Self {
        Value::Text(s.into())
    }
}
impl From<String> for Value {
    fn from(s: String) -> Self {
        Value::Text(s)
    }
}
impl From<i64> for Value {
    fn from(i: i64) -> Self {
        Value::Int(i)
    }
}
impl From<Vec<u8>> for Value {
    fn from(b: Vec<u8>) -> Self {
        Value::Blob(b)
    }
}
impl<T: Into<Value>> From<Option<T>> for Value {
    fn from(v: Option<T>) -> Self {
        v.map_or(Value::Null, Into::into)
    }
}

impl Value {
    /// The integer, or an error naming the column.
    pub fn int(&self, what: &str) -> Result<i64> {
        match self {
            Value::Int(i) => Ok(*i),
            _ => Err(Error::Db(format!("column {what} is not an integer"))),
        }
    }
    /// The text, or an error naming the column.
    pub fn text(&self, what: &str) -> Result<String> {
        match self {
            Value::Text(s) => Ok(s.clone()),
            _ => Err(Error::Db(format!("column {what} is not text"))),
        }
    }
    /// The text, `None` for NULL.
    pub fn opt_text(&self, what: &str) -> Result<Option<String>> {
        match self {
            Value::Null => Ok(None),
            v => v.text(what).map(Some),
        }
    }
    /// The bytes, or an error naming the column.
    pub fn blob(&self, what: &str) -> Result<Vec<u8>> {
        match self {
            Value::Blob(b) => Ok(b.clone()),
            _ => Err(Error::Db(format!("column {what} is not bytes"))),
        }
    }
}

/// One row.
pub type Row = Vec<Value>;

/// Seconds since the Unix epoch.
pub fn now() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_secs()).unwrap_or(i64::MAX))
}

/// Statements run inside one transaction. Parameters are `$1`, `$2`, …
/// in order.
pub trait Sql {
    /// Runs a statement; returns the rows it changed.
    fn exec(&mut self, sql: &str, params: &[Value]) -> Result<u64>;
    /// Runs a query; returns its rows.
    fn query(&mut self, sql: &str, params: &[Value]) -> Result<Vec<Row>>;
}

struct Sqlite<'c>(&'c rusqlite::Transaction<'c>);

fn to_sqlite(v: &Value) -> rusqlite::types::Value {
    match v {
        Value::Null => rusqlite::types::Value::Null,
        Value::Int(i) => rusqlite::types::Value::Integer(*i),
        Value::Text(s) => rusqlite::types::Value::Text(s.clone()),
        Value::Blob(b) => rusqlite::types::Value::Blob(b.clone()),
    }
}

impl Sql for Sqlite<'_> {
    fn exec(&mut self, sql: &str, params: &[Value]) -> Result<u64> {
        let p: Vec<_> = params.iter().map(to_sqlite).collect();
        let n = self.0.execute(sql, rusqlite::params_from_iter(p))?;
        Ok(n as u64)
    }

    fn query(&mut self, sql: &str, params: &[Value]) -> Result<Vec<Row>> {
        let p: Vec<_> = params.iter().map(to_sqlite).collect();
        let mut st = self.0.prepare_cached(sql)?;
        let cols = st.column_count();
        let rows = st.query_map(rusqlite::params_from_iter(p), |r| {
            (0..cols)
                .map(|i| {
                    Ok(match r.get::<_, rusqlite::types::Value>(i)? {
                        rusqlite::types::Value::Null => Value::Null,
                        rusqlite::types::Value::Integer(i) => Value::Int(i),
                        rusqlite::types::Value::Real(f) => Value::Int(f as i64),
                        rusqlite::types::Value::Text(s) => Value::Text(s),
                        rusqlite::types::Value::Blob(b) => Value::Blob(b),
                    })
                })
                .collect::<rusqlite::Result<Row>>()
        })?;
        Ok(rows.collect::<rusqlite::Result<Vec<_>>>()?)
    }
}

struct Pg<'t, 'c>(&'t mut postgres::Transaction<'c>);

fn pg_params(params: &[Value]) -> Vec<Box<dyn postgres::types::ToSql + Sync>> {
    params
        .iter()
        .map(|v| -> Box<dyn postgres::types::ToSql + Sync> {
            match v {
                Value::Null => Box::new(None::<String>),
                Value::Int(i) => Box::new(*i),
                Value::Text(s) => Box::new(s.clone()),
                Value::Blob(b) => Box::new(b.clone()),
            }
        })
        .collect()
}

fn pg_err(e: postgres::Error) -> Error {
    Error::Db(match e.as_db_error() {
        Some(d) => d.message().to_string(),
        None => e.to_string(),
    })
}

impl Sql for Pg<'_, '_> {
    fn exec(&mut self, sql: &str, params: &[Value]) -> Result<u64> {
        let p = pg_params(params);
        let refs: Vec<&(dyn postgres::types::ToSql + Sync)> =
            p.iter().map(|b| b.as_ref()).collect();
        self.0.execute(sql, &refs).map_err(pg_err)
    }

    fn query(&mut self, sql: &str, params: &[Value]) -> Result<Vec<Row>> {
        use postgres::types::Type;
        let p = pg_params(params);
        let refs: Vec<&(dyn postgres::types::ToSql + Sync)> =
            p.iter().map(|b| b.as_ref()).collect();
        let rows = self.0.query(sql, &refs).map_err(pg_err)?;
        rows.iter()
            .map(|r| {
                (0..r.len())
                    .map(|i| {
                        let t = r.columns()[i].type_();
                        Ok(if *t == Type::INT8 {
                            r.try_get::<_, Option<i64>>(i)
                                .map_err(pg_err)?
                                .map_or(Value::Null, Value::Int)
                        } else if *t == Type::INT4 {
                            r.try_get::<_, Option<i32>>(i)
                                .map_err(pg_err)?
                                .map_or(Value::Null, |v| Value::Int(v.into()))
                        } else if *t == Type::INT2 {
                            r.try_get::<_, Option<i16>>(i)
                                .map_err(pg_err)?
                                .map_or(Value::Null, |v| Value::Int(v.into()))
                        } else if *t == Type::BYTEA {
                            r.try_get::<_, Option<Vec<u8>>>(i)
                                .map_err(pg_err)?
                                .map_or(Value::Null, Value::Blob)
                        } else if *t == Type::TEXT || *t == Type::VARCHAR || *t == Type::NAME {
                            r.try_get::<_, Option<String>>(i)
                                .map_err(pg_err)?
                                .map_or(Value::Null, Value::Text)
                        } else {
                            return Err(Error::Db(format!(
                                "column {i} has type {t}, which this store does not read"
                            )));
                        })
                    })
                    .collect()
            })
            .collect()
    }
}

enum Backend {
    Sqlite(Mutex<rusqlite::Connection>),
    /// `None` only while [`Db`] is dropped.
    Postgres(Mutex<Option<postgres::Client>>),
}

/// The advisory lock every PostgreSQL transaction takes first.
const PG_LOCK: i64 = 0x3dc4_9e7e;

/// The session-level advisory lock a server holds on its PostgreSQL
/// database while it runs ([`Db::hold_for`]).
const PG_SERVER_LOCK: i64 = 0x3dc4_5e7f;

/// The schema, one migration per entry. `{blob}` and `{serial}` become
/// each backend's types.
const MIGRATIONS: &[&str] = &[
    // 1: the public cloud's Key Store, trusted writers, volume catalogue
    // and Policy Store; the private cloud's users and keys; both clouds'
    // revoked certificates, render jobs and audit log.
    "CREATE TABLE users (name TEXT PRIMARY KEY, cert TEXT NOT NULL, bits BIGINT NOT NULL, keys {blob} NOT NULL, enrolled_at BIGINT NOT NULL);
     CREATE TABLE revoked_users (name TEXT PRIMARY KEY, revoked_at BIGINT NOT NULL);
     CREATE TABLE writers (name TEXT PRIMARY KEY, added_at BIGINT NOT NULL);
     CREATE TABLE volumes (name TEXT PRIMARY KEY, owner TEXT NOT NULL, file TEXT NOT NULL, info TEXT NOT NULL, stored_at BIGINT NOT NULL);
     CREATE TABLE grants (volume TEXT NOT NULL, user_id TEXT NOT NULL, PRIMARY KEY (volume, user_id));
     CREATE TABLE jobs (id TEXT PRIMARY KEY, user_id TEXT NOT NULL, volume TEXT NOT NULL, request {blob} NOT NULL,
                        mode TEXT NOT NULL, state TEXT NOT NULL, done BIGINT NOT NULL, total BIGINT NOT NULL, samples BIGINT NOT NULL DEFAULT 0, error TEXT,
                        created_at BIGINT NOT NULL, updated_at BIGINT NOT NULL);
     CREATE INDEX jobs_by_user ON jobs (user_id, state);
     CREATE TABLE audit (seq {serial}, at BIGINT NOT NULL, actor TEXT NOT NULL, action TEXT NOT NULL,
                         object TEXT NOT NULL, detail TEXT NOT NULL);",
    // 2: a trusted writer's certificate (it uploads over the network).
    "ALTER TABLE writers ADD COLUMN cert TEXT;",
    // 3: a per-pixel job's pixels are pre-decrypted at most once (the claim
    // is taken before the work, so a second submission is refused even
    // while the first runs).
    "ALTER TABLE jobs ADD COLUMN predecrypted BIGINT NOT NULL DEFAULT 0;",
];

/// A server's database.
pub struct Db {
    backend: Backend,
    url: String,
    /// A server's hold on a database file outside its directory, while it
    /// runs ([`Db::hold_for`]).
    hold: Option<crypt3d_protocol::fsio::ServerLock>,
    /// The SQLite file, when not PostgreSQL.
    file: Option<PathBuf>,
}

impl std::fmt::Debug for Db {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Db").field("url", &self.url).finish()
    }
}

impl Db {
    /// Opens the database a URL names (`sqlite:PATH`, or
    /// `postgres://…`/`postgresql://…`), or the embedded SQLite database
    /// `DIR/cloud.db` when `url` is `None`, and applies any migration it
    /// lacks.
    pub fn open(url: Option<&str>, dir: &Path) -> Result<Self> {
        if let Some(u) =
            url.filter(|u| u.starts_with("postgres://") || u.starts_with("postgresql://"))
        {
            return Self::open_postgres(u);
        }
        let path = match url {
            None => dir.join("cloud.db"),
            Some(u) => match u.strip_prefix("sqlite:") {
                Some(p) => p.trim_start_matches("//").into(),
                None => {
                    return Err(Error::Config(format!(
                        "{u:?} is not a database URL (sqlite:PATH or postgres://USER@HOST/DB)"
                    )));
                }
            },
        };
        // The Key Store is in here: the file (and SQLite's -wal and -shm
        // beside it, which take its mode) is owner-only from the start.
        if !path.exists() {
            create_owner_only(&path)?;
        }
        crypt3d_protocol::fsio::check_owner_only(&path)?;
        let conn = rusqlite::Connection::open(&path)
            .map_err(|e| Error::Db(format!("opening {}: {e}", path.display())))?;
        conn.busy_timeout(std::time::Duration::from_secs(10))?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "FULL")?;
        let db = Self {
            backend: Backend::Sqlite(Mutex::new(conn)),
            url: format!("sqlite:{}", path.display()),
            hold: None,
            file: (url.is_some()).then(|| path.clone()),
        };
        db.migrate()?;
        Ok(db)
    }

    fn open_postgres(url: &str) -> Result<Self> {
        // Without a password in what is logged.
        let shown = match (url.find("://"), url.rfind('@')) {
            (Some(s), Some(a)) if a > s => format!("{}://…@{}", &url[..s], &url[a + 1..]),
            _ => url.to_string(),
        };
        let client = match crate::pg_tls::for_url(url)? {
            crate::pg_tls::PgTls::Plain(u) => {
                blocking(|| postgres::Client::connect(&u, postgres::NoTls))
            }
            crate::pg_tls::PgTls::Verified(u, tls) => {
                blocking(|| postgres::Client::connect(&u, tls))
            }
        }
        .map_err(|e| Error::Db(format!("connecting to {shown}: {}", pg_err(e))))?;
        let db = Self {
            backend: Backend::Postgres(Mutex::new(Some(client))),
            url: shown,
            hold: None,
            file: None,
        };
        db.migrate()?;
        Ok(db)
    }

    /// Holds this database for one server (`party`, "public cloud") for as
    /// long as it is open, or fails with [`crate::Error::Config`] naming the
    /// database if another server holds it: PostgreSQL by a session-level
    /// advisory lock, an SQLite file named by URL by a lock file beside it
    /// (the embedded `DIR/cloud.db` is held by the directory's own lock).
    pub fn hold_for(&mut self, party: &'static str) -> Result<()> {
        match &self.backend {
            Backend::Postgres(c) => {
                let held = blocking(|| {
                    let mut client = c.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                    let client = client.as_mut().ok_or_else(lost)?;
                    client
                        .query_one("SELECT pg_try_advisory_lock($1)", &[&PG_SERVER_LOCK])
                        .map(|r| r.get::<_, bool>(0))
                        .map_err(pg_err)
                })?;
                if !held {
                    return Err(Error::Config(format!(
                        "the database {} is in use by another server; stop it first, or give this {party} a database of its own",
                        self.url
                    )));
                }
            }
            Backend::Sqlite(_) => {
                if let Some(file) = &self.file {
                    let mut lock = file.clone().into_os_string();
                    lock.push("-server.lock");
                    self.hold = Some(crypt3d_protocol::fsio::ServerLock::at(
                        Path::new(&lock),
                        file,
                        party,
                    )?);
                }
            }
        }
        Ok(())
    }

    /// The database's URL (for logs; no password).
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Runs `f` in one transaction: committed if it returns `Ok`, rolled
    /// back otherwise. Transactions run one at a time.
    pub fn tx<T>(&self, f: impl FnOnce(&mut dyn Sql) -> Result<T>) -> Result<T> {
        blocking(|| match &self.backend {
            Backend::Sqlite(c) => {
                let mut conn = c.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                let tx =
                    conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
                let out = f(&mut Sqlite(&tx))?;
                tx.commit()?;
                Ok(out)
            }
            Backend::Postgres(c) => {
                let mut client = c.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                let client = client.as_mut().ok_or_else(lost)?;
                if client.is_closed() {
                    return Err(lost());
                }
                let mut tx = client.transaction().map_err(pg_err)?;
                tx.execute("SELECT pg_advisory_xact_lock($1)", &[&PG_LOCK])
                    .map_err(pg_err)?;
                let out = f(&mut Pg(&mut tx))?;
                tx.commit().map_err(pg_err)?;
                Ok(out)
            }
        })
    }

    fn migrate(&self) -> Result<()> {
        let pg = matches!(self.backend, Backend::Postgres(_));
        self.tx(|t| {
            t.exec(
                "CREATE TABLE IF NOT EXISTS schema_version (version BIGINT NOT NULL)",
                &[],
            )?;
            let have = t.query("SELECT COALESCE(MAX(version), 0) FROM schema_version", &[])?[0][0]
                .int("version")?;
            let known = MIGRATIONS.len() as i64;
            if have > known {
                return Err(Error::Db(format!(
                    "the database is at schema version {have}, newer than this build's {known}"
                )));
            }
            for (i, m) in MIGRATIONS
                .iter()
                .enumerate()
                .skip(usize::try_from(have).unwrap_or(0))
            {
                let sql = if pg {
                    m.replace("{blob}", "BYTEA")
                        .replace("{serial}", "BIGSERIAL PRIMARY KEY")
                } else {
                    m.replace("{blob}", "BLOB")
                        .replace("{serial}", "INTEGER PRIMARY KEY AUTOINCREMENT")
                };
                for stmt in sql.split(';').map(str::trim).filter(|s| !s.is_empty()) {
                    t.exec(stmt, &[])?;
                }
                t.exec(
                    "INSERT INTO schema_version (version) VALUES ($1)",
                    &[Value::Int(i as i64 + 1)],
                )?;
            }
            Ok(())
        })
    }

    /// Appends to the audit log.
    pub fn audit(&self, actor: &str, action: &str, object: &str, detail: &str) -> Result<()> {
        self.tx(|t| audit(t, actor, action, object, detail))
    }
}

fn lost() -> Error {
    Error::Db("the connection to PostgreSQL was lost".into())
}

impl Drop for Db {
    fn drop(&mut self) {
        if let Backend::Postgres(c) = &mut self.backend
            && let Some(client) = c
                .get_mut()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .take()
        {
            // The client closes on a runtime of its own, which cannot
            // start on a thread that drives one (a server that fails to
            // start drops its database inside its async start-up).
            if tokio::runtime::Handle::try_current().is_ok() {
                let _ = std::thread::spawn(move || drop(client)).join();
            } else {
                drop(client);
            }
        }
    }
}

/// Runs blocking database work: off the async worker when called from
/// one (the servers' multi-threaded runtime), directly otherwise.
fn blocking<T>(f: impl FnOnce() -> T) -> T {
    match tokio::runtime::Handle::try_current() {
        Ok(h) if h.runtime_flavor() == tokio::runtime::RuntimeFlavor::MultiThread => {
            tokio::task::block_in_place(f)
        }
        _ => f(),
    }
}

fn create_owner_only(path: &Path) -> Result<()> {
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut o, 0o600);
    o.open(path)
        .map(drop)
        .map_err(|e| Error::Db(format!("creating {}: {e}", path.display())))
}

/// Appends to the audit log inside a transaction.
pub fn audit(t: &mut dyn Sql, actor: &str, action: &str, object: &str, detail: &str) -> Result<()> {
    t.exec(
        "INSERT INTO audit (at, actor, action, object, detail) VALUES ($1, $2, $3, $4, $5)",
        &[
            now().into(),
            actor.into(),
            action.into(),
            object.into(),
            detail.into(),
        ],
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn migrations_apply_once_and_transactions_roll_back() {
        let d = tempfile::tempdir().unwrap();
        let db = Db::open(None, d.path()).unwrap();
        drop(db);
        let db = Db::open(None, d.path()).unwrap();
        db.audit("kma kma", "enrol", "bob", "").unwrap();
        let r: Result<()> = db.tx(|t| {
            audit(t, "x", "y", "z", "")?;
            Err(Error::Db("stop".into()))
        });
        assert!(r.is_err());
        let rows = db
            .tx(|t| t.query("SELECT actor, action FROM audit ORDER BY seq", &[]))
            .unwrap();
        assert_eq!(
            rows,
            vec![vec![Value::from("kma kma"), Value::from("enrol")]]
        );
        let v = db
            .tx(|t| t.query("SELECT MAX(version) FROM schema_version", &[]))
            .unwrap();
        assert_eq!(v, vec![vec![Value::Int(MIGRATIONS.len() as i64)]]);
    }
}
