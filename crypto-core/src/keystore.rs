//! The public cloud's Key Store, with `Revoke` (the 3DCrypt paper).

use alloc::{
    collections::{BTreeMap, BTreeSet},
    string::String,
};

use crate::{Ciphertext, Error, Instance, ParamsBundle, Result, ServerKeyBundle};

/// Server-side keys of every authorised user, by user id.
///
/// `Revoke(i)` deletes user `i`'s keys; nothing is re-encrypted. The ids of
/// revoked users are remembered so that their requests get
/// [`Error::RevokedUser`] rather than [`Error::UnknownUser`].
#[derive(Clone, Debug, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct KeyStore<const W: usize> {
    keys: BTreeMap<String, ServerKeyBundle<W>>,
    revoked: BTreeSet<String>,
}

impl<const W: usize> KeyStore<W> {
    /// An empty store.
    pub fn new() -> Self {
        Self {
            keys: BTreeMap::new(),
            revoked: BTreeSet::new(),
        }
    }

    /// Stores a user's server-side keys. A user id that was revoked may be
    /// added again (with new keys); an active one may not.
    pub fn insert(&mut self, user: &str, keys: ServerKeyBundle<W>) -> Result<()> {
        if self.keys.contains_key(user) {
            return Err(Error::DuplicateUser);
        }
        self.revoked.remove(user);
        self.keys.insert(user.into(), keys);
        Ok(())
    }

    /// Takes back an [`KeyStore::insert`] whose enrolment could not be
    /// completed: the keys deleted, and the id remembered as revoked only
    /// if it was before (`revoked_before`), unlike [`KeyStore::revoke`].
    pub fn withdraw(&mut self, user: &str, revoked_before: bool) {
        self.keys.remove(user);
        if revoked_before {
            self.revoked.insert(user.into());
        }
    }

    /// `Revoke(i)`: deletes (and so zeroizes) the user's server-side keys.
    pub fn revoke(&mut self, user: &str) -> Result<()> {
        match self.keys.remove(user) {
            Some(_) => {
                self.revoked.insert(user.into());
                Ok(())
            }
            None if self.revoked.contains(user) => Err(Error::RevokedUser),
            None => Err(Error::UnknownUser),
        }
    }

    /// The user's server-side keys, or why there are none.
    pub fn get(&self, user: &str) -> Result<&ServerKeyBundle<W>> {
        match self.keys.get(user) {
            Some(k) => Ok(k),
            None if self.revoked.contains(user) => Err(Error::RevokedUser),
            None => Err(Error::UnknownUser),
        }
    }

    /// Whether `user` is active (has keys).
    pub fn is_active(&self, user: &str) -> bool {
        self.keys.contains_key(user)
    }

    /// Whether `user` was revoked (and not added again).
    pub fn is_revoked(&self, user: &str) -> bool {
        self.revoked.contains(user)
    }

    /// Ids of the active users, in order.
    pub fn users(&self) -> impl Iterator<Item = &str> {
        self.keys.keys().map(String::as_str)
    }

    /// `ServerReEnc` of a ciphertext the user encrypted.
    pub fn reencrypt<const H: usize, const L: usize>(
        &self,
        user: &str,
        instance: Instance,
        params: &ParamsBundle<H, L>,
        ct: &Ciphertext<L>,
    ) -> Result<Ciphertext<L>> {
        let key = self.get(user)?.get(instance);
        params.get(instance).reencrypt(ct, key)
    }

    /// `ServerPreDec` of a ciphertext for the user.
    pub fn predecrypt<const H: usize, const L: usize>(
        &self,
        user: &str,
        instance: Instance,
        params: &ParamsBundle<H, L>,
        ct: &Ciphertext<L>,
    ) -> Result<Ciphertext<L>> {
        let key = self.get(user)?.get(instance);
        params.get(instance).predecrypt(ct, key)
    }
}
