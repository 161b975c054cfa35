//! The servers' databases as the protocol's rules see them: the public
//! cloud's catalogue ([`crypt3d_protocol::public::Catalogue`]) and either
//! cloud's jobs ([`crypt3d_protocol::jobs::JobStore`]). The rules run
//! inside the transaction that makes the change they allow.

use crypt3d_protocol::{JobState, jobs::JobStore, public::Catalogue, users::KeyHolders};
use crypt3d_render::parties::AccessPolicy;

use crate::{
    Error, Result,
    db::{Sql, Value},
};

/// One transaction of the public cloud's database.
pub struct SqlCatalogue<'t>(pub &'t mut dyn Sql);

impl std::fmt::Debug for SqlCatalogue<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SqlCatalogue")
    }
}

impl Catalogue for SqlCatalogue<'_> {
    type Error = Error;

    fn volume_owner(&mut self, name: &str) -> Result<Option<String>> {
        let rows = self
            .0
            .query("SELECT owner FROM volumes WHERE name = $1", &[name.into()])?;
        rows.first().map(|r| r[0].text("owner")).transpose()
    }

    fn grants(&mut self, name: &str) -> Result<AccessPolicy> {
        let mut grants = AccessPolicy::new();
        for r in self.0.query(
            "SELECT user_id FROM grants WHERE volume = $1 ORDER BY user_id",
            &[name.into()],
        )? {
            grants.allow(&r[0].text("user_id")?);
        }
        Ok(grants)
    }

    fn set_grants(&mut self, name: &str, grants: &AccessPolicy) -> Result<()> {
        self.0
            .exec("DELETE FROM grants WHERE volume = $1", &[name.into()])?;
        for u in grants.users() {
            self.0.exec(
                "INSERT INTO grants (volume, user_id) VALUES ($1, $2)",
                &[name.into(), u.into()],
            )?;
        }
        Ok(())
    }

    fn is_writer(&mut self, id: &str) -> Result<bool> {
        Ok(!self
            .0
            .query("SELECT 1 FROM writers WHERE name = $1", &[id.into()])?
            .is_empty())
    }

    fn is_or_was_user(&mut self, id: &str) -> Result<bool> {
        // The users table as the enrolment rules read it (the revoked
        // remembered, as at the public cloud).
        let mut users = SqlUsers {
            t: &mut *self.0,
            at: "here",
            remember: true,
        };
        Ok(users.holds_keys(id)? || users.was_revoked(id)?)
    }

    fn is_user(&mut self, id: &str) -> Result<bool> {
        SqlUsers {
            t: &mut *self.0,
            at: "here",
            remember: true,
        }
        .holds_keys(id)
    }
}

/// One transaction of a cloud's `users` table, as the enrolment rules'
/// [`KeyHolders`].
pub struct SqlUsers<'t> {
    /// The transaction.
    pub t: &'t mut dyn Sql,
    /// Which cloud's ("at the public cloud").
    pub at: &'static str,
    /// Whether a revoked id is remembered (`revoked_users`: at the public
    /// cloud, owner ids stay taken).
    pub remember: bool,
}

impl std::fmt::Debug for SqlUsers<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SqlUsers")
    }
}

impl KeyHolders for SqlUsers<'_> {
    type Error = Error;

    fn holder(&self) -> &'static str {
        self.at
    }

    fn holds_keys(&mut self, id: &str) -> Result<bool> {
        Ok(!self
            .t
            .query("SELECT 1 FROM users WHERE name = $1", &[id.into()])?
            .is_empty())
    }

    fn remembers_revocations(&self) -> bool {
        self.remember
    }

    fn was_revoked(&mut self, id: &str) -> Result<bool> {
        Ok(self.remember
            && !self
                .t
                .query("SELECT 1 FROM revoked_users WHERE name = $1", &[id.into()])?
                .is_empty())
    }

    fn drop_keys(&mut self, id: &str) -> Result<()> {
        self.t
            .exec("DELETE FROM users WHERE name = $1", &[id.into()])?;
        if self.remember {
            self.t.exec(
                "INSERT INTO revoked_users (name, revoked_at) VALUES ($1, $2) ON CONFLICT (name) DO UPDATE SET revoked_at = $2",
                &[id.into(), crate::db::now().into()],
            )?;
            // Nothing of the revoked user's stays for an id enrolled again.
            self.t
                .exec("DELETE FROM grants WHERE user_id = $1", &[id.into()])?;
        }
        Ok(())
    }
}

/// One transaction of a cloud's `jobs` table (the same at both clouds:
/// the state names tell the life cycles apart).
pub struct SqlJobs<'t> {
    t: &'t mut dyn Sql,
    /// The clock, if not the system's (the rules' scenario sets it).
    clock: Option<i64>,
}

impl<'t> SqlJobs<'t> {
    /// The jobs as transaction `t` sees them.
    pub fn new(t: &'t mut dyn Sql) -> Self {
        Self { t, clock: None }
    }

    fn now(&self) -> i64 {
        self.clock.unwrap_or_else(crate::db::now)
    }
}

impl std::fmt::Debug for SqlJobs<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SqlJobs")
    }
}

impl<S: JobState> JobStore<S> for SqlJobs<'_> {
    type Error = Error;

    fn job(&mut self, id: &str) -> Result<Option<(S, String)>> {
        let rows = self.t.query(
            "SELECT state, user_id FROM jobs WHERE id = $1",
            &[id.into()],
        )?;
        let Some(r) = rows.first() else {
            return Ok(None);
        };
        let state = r[0].text("state")?;
        let state = S::parse(&state)
            .ok_or_else(|| Error::Db(format!("job {id} is in an unknown state {state:?}")))?;
        Ok(Some((state, r[1].text("user_id")?)))
    }

    fn count(&mut self, state: S, user: Option<&str>) -> Result<u64> {
        let rows = match user {
            Some(u) => self.t.query(
                "SELECT COUNT(*) FROM jobs WHERE state = $1 AND user_id = $2",
                &[state.as_str().into(), u.into()],
            )?,
            None => self.t.query(
                "SELECT COUNT(*) FROM jobs WHERE state = $1",
                &[state.as_str().into()],
            )?,
        };
        let n = rows
            .first()
            .ok_or_else(|| Error::Db("COUNT(*) gave no row".into()))?[0]
            .int("count")?;
        Ok(u64::try_from(n).unwrap_or(0))
    }

    fn in_states(&mut self, states: &[S], before: Option<i64>) -> Result<Vec<String>> {
        if states.is_empty() {
            return Ok(Vec::new());
        }
        let mut params: Vec<Value> = vec![before.unwrap_or(i64::MAX).into()];
        let mut marks = Vec::new();
        for s in states {
            params.push(s.as_str().into());
            marks.push(format!("${}", params.len()));
        }
        let sql = format!(
            "SELECT id FROM jobs WHERE updated_at < $1 AND state IN ({}) ORDER BY created_at, id",
            marks.join(", ")
        );
        self.t
            .query(&sql, &params)?
            .iter()
            .map(|r| r[0].text("id"))
            .collect()
    }

    fn of_user(&mut self, user: &str) -> Result<Vec<String>> {
        self.t
            .query("SELECT id FROM jobs WHERE user_id = $1", &[user.into()])?
            .iter()
            .map(|r| r[0].text("id"))
            .collect()
    }

    fn set_state(&mut self, id: &str, from: S, to: S, error: Option<&str>) -> Result<bool> {
        let now = self.now();
        Ok(self.t.exec(
            "UPDATE jobs SET state = $1, error = COALESCE($2, error), updated_at = $3 WHERE id = $4 AND state = $5",
            &[
                to.as_str().into(),
                error.map(String::from).into(),
                now.into(),
                id.into(),
                from.as_str().into(),
            ],
        )? > 0)
    }

    fn touch(&mut self, id: &str, state: S) -> Result<bool> {
        let now = self.now();
        Ok(self.t.exec(
            "UPDATE jobs SET updated_at = $1 WHERE id = $2 AND state = $3",
            &[now.into(), id.into(), state.as_str().into()],
        )? > 0)
    }

    fn mark_predecrypted(&mut self, id: &str) -> Result<bool> {
        Ok(self.t.exec(
            "UPDATE jobs SET predecrypted = 1 WHERE id = $1 AND predecrypted = 0",
            &[id.into()],
        )? > 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::db::Db;

    /// The servers' store follows the rules as the file flow's and the
    /// reference model do: the same scenario, over SQLite and (with
    /// `CRYPT3D_TEST_PG`) PostgreSQL.
    #[test]
    fn the_database_passes_the_rules_conformance_scenario() {
        for url in crate::testing::databases("crypt3d_catalogue") {
            let dir = tempfile::tempdir().unwrap();
            let db = Db::open(url.as_deref(), dir.path()).unwrap();
            db.tx(|t| {
                crypt3d_protocol::public::rules::conformance(
                    &mut SqlCatalogue(t),
                    |c, name, info| {
                        let json = serde_json::to_string(info).unwrap();
                        c.0.exec(
                            "INSERT INTO volumes (name, owner, file, info, stored_at) VALUES ($1, $2, $3, $4, 0)
                             ON CONFLICT (name) DO UPDATE SET owner = $2, info = $4",
                            &[name.into(), info.owner.as_str().into(), format!("{name}.3dcv").into(), json.into()],
                        )
                        .unwrap();
                    },
                    |c, id| {
                        c.0.exec(
                            "INSERT INTO users (name, cert, bits, keys, enrolled_at) VALUES ($1, '', 1024, $2, 0)",
                            &[id.into(), Vec::new().into()],
                        )
                        .unwrap();
                    },
                    |c, id| {
                        c.0.exec(
                            "INSERT INTO writers (name, added_at, cert) VALUES ($1, 0, NULL)",
                            &[id.into()],
                        )
                        .unwrap();
                    },
                );
                Ok(())
            })
            .unwrap();
        }
    }

    impl<S: JobState> crypt3d_protocol::jobs::ScenarioStore<S> for SqlJobs<'_> {
        fn insert(&mut self, id: &str, user: &str, state: S) {
            let now = self.now();
            self.t
                .exec(
                    "INSERT INTO jobs (id, user_id, volume, request, mode, state, done, total, error, created_at, updated_at)
                     VALUES ($1, $2, 'v', $3, 'per-sample', $4, 0, 0, NULL, $5, $5)",
                    &[id.into(), user.into(), Vec::new().into(), state.as_str().into(), now.into()],
                )
                .unwrap();
        }
        fn set_clock(&mut self, now: i64) {
            self.clock = Some(now);
        }
        fn error_of(&mut self, id: &str) -> Option<String> {
            let rows = self
                .t
                .query("SELECT error FROM jobs WHERE id = $1", &[id.into()])
                .unwrap();
            rows.first().and_then(|r| r[0].opt_text("error").unwrap())
        }
    }

    /// Both clouds' users tables follow the enrolment rules as the
    /// reference model does, over SQLite and (with `CRYPT3D_TEST_PG`)
    /// PostgreSQL; the public cloud's remembers the revoked.
    #[test]
    fn the_database_passes_the_enrolment_conformance_scenario() {
        for url in crate::testing::databases("crypt3d_users") {
            for remember in [true, false] {
                let dir = tempfile::tempdir().unwrap();
                let db = Db::open(url.as_deref(), dir.path()).unwrap();
                db.tx(|t| {
                    let mut was_user = |u: &mut SqlUsers<'_>, id: &str| {
                        !u.t.query("SELECT 1 FROM revoked_users WHERE name = $1", &[id.into()])
                            .unwrap()
                            .is_empty()
                    };
                    crypt3d_protocol::users::conformance(
                        &mut SqlUsers { t, at: "here", remember },
                        |u, id| {
                            u.t.exec(
                                "INSERT INTO users (name, cert, bits, keys, enrolled_at) VALUES ($1, '', 1024, $2, 0)",
                                &[id.into(), Vec::new().into()],
                            )
                            .unwrap();
                        },
                        remember.then_some(&mut was_user as _),
                    );
                    Ok(())
                })
                .unwrap();
            }
        }
    }

    /// Both clouds' job tables follow the queue's rules as the reference
    /// model does, over SQLite and (with `CRYPT3D_TEST_PG`) PostgreSQL.
    #[test]
    fn the_database_passes_the_queue_conformance_scenario() {
        for url in crate::testing::databases("crypt3d_jobs") {
            let dir = tempfile::tempdir().unwrap();
            let db = Db::open(url.as_deref(), dir.path()).unwrap();
            db.tx(|t| {
                crypt3d_protocol::jobs::conformance(&mut SqlJobs::new(t));
                Ok(())
            })
            .unwrap();
        }
    }
}
