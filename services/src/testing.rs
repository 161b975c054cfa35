//! Support for this workspace's tests (not a stable API).

/// The databases a test runs against: the embedded SQLite (`None`) and,
/// when `CRYPT3D_TEST_PG` names a PostgreSQL server
/// (`scripts/start-postgres.sh`), a fresh database `NAME` on it whose URL
/// keeps the server URL's query (its `sslrootcert=`).
///
/// # Panics
///
/// If the database cannot be made (`psql` missing or refused): a test
/// asked for PostgreSQL must not silently run without it.
#[allow(clippy::panic, clippy::expect_used)]
pub fn databases(name: &str) -> Vec<Option<String>> {
    let mut v = vec![None];
    if let Ok(url) = std::env::var("CRYPT3D_TEST_PG") {
        let name = format!("{name}_{}", std::process::id());
        let o = std::process::Command::new("psql")
            .arg(&url)
            .args([
                "-q",
                "-c",
                &format!("DROP DATABASE IF EXISTS {name}"),
                "-c",
                &format!("CREATE DATABASE {name}"),
            ])
            .output()
            .expect("psql (for CRYPT3D_TEST_PG)");
        assert!(
            o.status.success(),
            "creating {name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let (server, query) = url
            .split_once('?')
            .map_or((url.as_str(), None), |(s, q)| (s, Some(q)));
        let base = server.rsplit_once('/').map_or(server, |(b, _)| b);
        v.push(Some(match query {
            Some(q) => format!("{base}/{name}?{q}"),
            None => format!("{base}/{name}"),
        }));
    }
    v
}
