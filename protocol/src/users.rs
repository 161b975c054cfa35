//! Who holds keys at a cloud, and the two rules of enrolment written once
//! for both clouds and every store (the file flow's Key Store and opacity
//! keys; a server's `users` table): a user is enrolled at a cloud once,
//! and only an enrolled user is revoked. At the public cloud, enrolment
//! also follows [`crate::public::rules::admit_user`] (one namespace of
//! owner ids).
//!
//! | rule | function |
//! |---|---|
//! | a user id is an id, and holds keys at a cloud at most once | [`may_enrol`] |
//! | a revoked id is enrolled again only as an explicit re-enrolment ([`Enrol::Again`]), and only a revoked id is | [`may_enrol`] |
//! | only a user holding keys at a cloud is revoked there; the revoked id is remembered | [`revoke`] |

use crate::{Error, names::check_name};

/// Whatever keeps a cloud's keys per user. Every method sees the state of
/// the caller's transaction.
pub trait KeyHolders {
    /// The store's error ([`Error`]s of the rules convert into it).
    type Error: From<Error>;

    /// Where the keys are, for a refusal ("at the public cloud").
    fn holder(&self) -> &'static str;

    /// Whether `id` holds keys here now.
    fn holds_keys(&mut self, id: &str) -> Result<bool, Self::Error>;

    /// Whether `id` was a user here and was revoked, and not enrolled
    /// again since (a store that keeps no memory of revoked users says no).
    fn was_revoked(&mut self, id: &str) -> Result<bool, Self::Error> {
        let _ = id;
        Ok(false)
    }

    /// Whether this store remembers revoked ids ([`KeyHolders::was_revoked`]
    /// answers): the public cloud's do.
    fn remembers_revocations(&self) -> bool {
        false
    }

    /// Deletes `id`'s keys (the rules call it only for a holder),
    /// remembering that `id` was a user where the cloud keeps such a memory
    /// (the public cloud: its owner ids stay taken).
    fn drop_keys(&mut self, id: &str) -> Result<(), Self::Error>;
}

/// Which enrolment the KMA means: of a new id, or again of a revoked one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Enrol {
    /// An id never enrolled here (`kma add-user`).
    New,
    /// An id revoked here, enrolled again for a new holder, on purpose
    /// (`kma add-user --reenrol`): new keys, none of the old holder's
    /// grants, the old holder's requests refused.
    Again,
}

impl Enrol {
    /// The decision in one word, as the KMA's log and the servers' audit
    /// record it: `enrol` or `reenrol`.
    pub fn as_str(self) -> &'static str {
        match self {
            Enrol::New => "enrol",
            Enrol::Again => "reenrol",
        }
    }
}

/// Whether `id` may be enrolled at this cloud as `how` says: it is an id
/// (KEYS.md §2) and holds no keys here yet; where the store remembers
/// revocations, a revoked id only with [`Enrol::Again`], and
/// [`Enrol::Again`] only for a revoked id. The caller then stores the
/// keys, in the same transaction.
pub fn may_enrol<K: KeyHolders + ?Sized>(k: &mut K, id: &str, how: Enrol) -> Result<(), K::Error> {
    check_name(id, "user id")?;
    if k.holds_keys(id)? {
        return Err(Error::AlreadyEnrolled {
            user: id.into(),
            at: k.holder(),
        }
        .into());
    }
    if k.remembers_revocations() {
        match (k.was_revoked(id)?, how) {
            (true, Enrol::New) => {
                return Err(Error::RevokedId {
                    user: id.into(),
                    at: k.holder(),
                }
                .into());
            }
            (false, Enrol::Again) => {
                return Err(Error::NotRevoked {
                    user: id.into(),
                    at: k.holder(),
                }
                .into());
            }
            _ => {}
        }
    }
    Ok(())
}

/// Revokes `id` at this cloud: its keys deleted, the id remembered. Refused
/// if `id` holds no keys here. Nothing is re-encrypted (the paper's
/// revocation); the caller fails the user's jobs in the same transaction
/// ([`crate::jobs::fail_jobs_of`]).
pub fn revoke<K: KeyHolders + ?Sized>(k: &mut K, id: &str) -> Result<(), K::Error> {
    check_name(id, "user id")?;
    if !k.holds_keys(id)? {
        return Err(Error::NotEnrolled {
            user: id.into(),
            at: k.holder(),
            revoked: k.was_revoked(id)?,
        }
        .into());
    }
    k.drop_keys(id)
}

/// The reference model of [`KeyHolders`]: ids in memory.
#[derive(Debug, Clone, Default)]
pub struct MemoryKeyHolders {
    /// Ids holding keys.
    pub holders: std::collections::BTreeSet<String>,
    /// Ids revoked (and not enrolled again).
    pub revoked: std::collections::BTreeSet<String>,
}

impl KeyHolders for MemoryKeyHolders {
    type Error = Error;

    fn holder(&self) -> &'static str {
        "at this cloud"
    }

    fn holds_keys(&mut self, id: &str) -> crate::Result<bool> {
        Ok(self.holders.contains(id))
    }

    fn was_revoked(&mut self, id: &str) -> crate::Result<bool> {
        Ok(self.revoked.contains(id))
    }

    fn remembers_revocations(&self) -> bool {
        true
    }

    fn drop_keys(&mut self, id: &str) -> crate::Result<()> {
        self.holders.remove(id);
        self.revoked.insert(id.into());
        Ok(())
    }
}

/// Whether a store remembers `id` as a revoked user ([`conformance`]).
#[doc(hidden)]
pub type WasUser<'a, K> = dyn FnMut(&mut K, &str) -> bool + 'a;

/// The enrolment rules' behaviour over any store, as one scenario.
/// `enrol(k, id)` stores keys for `id` (what a caller does after
/// [`may_enrol`]); `was_user(k, id)`, for a store that remembers revoked
/// users, says whether `id` is remembered. The store must hold nobody. Panics, naming the step, where
/// a rule is not followed.
#[doc(hidden)]
#[allow(clippy::panic, clippy::unwrap_used)]
pub fn conformance<K: KeyHolders + ?Sized>(
    k: &mut K,
    mut enrol: impl FnMut(&mut K, &str),
    mut was_user: Option<&mut WasUser<'_, K>>,
) where
    K::Error: core::fmt::Display,
{
    fn refused<E: core::fmt::Display>(r: Result<(), E>, step: &str, says: &str) {
        match r {
            Err(e) => assert!(e.to_string().contains(says), "{step}: {e}"),
            Ok(()) => panic!("{step}: not refused"),
        }
    }
    refused(may_enrol(k, "no/such", Enrol::New), "a bad id", "user id");
    if k.remembers_revocations() {
        refused(
            may_enrol(k, "ursula", Enrol::Again),
            "a new id enrolled as again",
            "was never revoked",
        );
    }
    may_enrol(k, "ursula", Enrol::New)
        .map_err(|e| e.to_string())
        .unwrap();
    enrol(k, "ursula");
    refused(
        may_enrol(k, "ursula", Enrol::New),
        "enrolled twice",
        "ursula",
    );
    refused(
        may_enrol(k, "ursula", Enrol::Again),
        "enrolled again while enrolled",
        "ursula",
    );
    refused(revoke(k, "victor"), "a stranger revoked", "victor");
    if let Some(w) = was_user.as_mut() {
        assert!(!w(k, "victor"), "a stranger is remembered");
    }
    revoke(k, "ursula").map_err(|e| e.to_string()).unwrap();
    assert!(
        !k.holds_keys("ursula").map_err(|e| e.to_string()).unwrap(),
        "keys kept"
    );
    if let Some(w) = was_user.as_mut() {
        assert!(w(k, "ursula"), "a revoked user is forgotten");
    }
    let remembers = was_user.is_some();
    refused(
        revoke(k, "ursula"),
        "revoked twice",
        if remembers {
            "revoked already"
        } else {
            "ursula"
        },
    );
    // A revoked id is enrolled again only on purpose (with new keys).
    if remembers {
        refused(
            may_enrol(k, "ursula", Enrol::New),
            "a revoked id enrolled as new",
            "--reenrol",
        );
        may_enrol(k, "ursula", Enrol::Again)
            .map_err(|e| e.to_string())
            .unwrap();
    } else {
        may_enrol(k, "ursula", Enrol::New)
            .map_err(|e| e.to_string())
            .unwrap();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reference_model_passes_the_enrolment_scenario() {
        conformance(
            &mut MemoryKeyHolders::default(),
            |k, id| {
                k.holders.insert(id.into());
                k.revoked.remove(id);
            },
            Some(&mut |k: &mut MemoryKeyHolders, id: &str| k.revoked.contains(id)),
        );
    }
}
