//! The public cloud's database as the protocol's rules see it
//! ([`crypt3d_protocol::public::Catalogue`]): the rules run inside the
//! transaction that makes the change they allow.

use crypt3d_protocol::public::Catalogue;
use crypt3d_render::parties::AccessPolicy;

use crate::{Error, Result, db::Sql};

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
        Ok(!self
            .0
            .query("SELECT 1 FROM users WHERE name = $1", &[id.into()])?
            .is_empty()
            || !self
                .0
                .query("SELECT 1 FROM revoked_users WHERE name = $1", &[id.into()])?
                .is_empty())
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
}
