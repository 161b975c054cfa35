//! A deployment's parties on one machine, as the KMA makes them: its own
//! directory (`kma/`), both clouds' directories with their TLS identities
//! (`public/`, `private/`), and users enrolled over the network under
//! `users/NAME`. The servers are started by whoever runs them (child
//! processes, tasks of a runtime); what every single-machine deployment
//! (the CLI's `demo --services` and `load`, the tests) builds the same way
//! is here, once.

use std::path::{Path, PathBuf};

use crypt3d_core::{PrimeKind, Profile};
use crypt3d_protocol::{KeySize, Kma, Rng, UserDir};

use crate::{Result, client, pki::Role};

/// A deployment's directories under one root.
#[derive(Debug)]
pub struct Deployment {
    root: PathBuf,
    kma: Kma,
}

impl Deployment {
    /// Initialises the KMA under `root/kma` (`size`, `primes`, `profile`)
    /// and issues both clouds' TLS identities for `hosts` into
    /// `root/public` and `root/private`.
    pub fn create(
        root: &Path,
        size: KeySize,
        (primes, profile): (PrimeKind, Profile),
        hosts: &[String],
        rng: &mut Rng,
    ) -> Result<Self> {
        let kma = Kma::init(&root.join("kma"), size, primes, profile, rng)?;
        let d = Self {
            root: root.to_path_buf(),
            kma,
        };
        client::issue_server(
            d.kma.dir(),
            Role::PublicCloud,
            &d.public_dir(),
            hosts,
            false,
        )?;
        client::issue_server(
            d.kma.dir(),
            Role::PrivateCloud,
            &d.private_dir(),
            hosts,
            false,
        )?;
        Ok(d)
    }

    /// The KMA.
    pub fn kma(&self) -> &Kma {
        &self.kma
    }

    /// The root directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The public cloud's directory (`serve public --dir`).
    pub fn public_dir(&self) -> PathBuf {
        self.root.join("public")
    }

    /// The private cloud's directory (`serve private --dir`).
    pub fn private_dir(&self) -> PathBuf {
        self.root.join("private")
    }

    /// User `name`'s directory.
    pub fn user_dir(&self, name: &str) -> UserDir {
        UserDir::new(&self.root.join("users").join(name))
    }

    /// Enrols `name` with the running clouds at `public` and (an image
    /// user) `private` ([`client::add_user`]); returns its directory.
    pub async fn enrol(
        &self,
        name: &str,
        (public, private): (&str, Option<&str>),
        rng: &mut Rng,
    ) -> Result<UserDir> {
        let dir = self.user_dir(name);
        client::add_user(
            &self.kma,
            name,
            crypt3d_protocol::users::Enrol::New,
            &dir,
            public,
            private,
            rng,
        )
        .await?;
        Ok(dir)
    }
}
