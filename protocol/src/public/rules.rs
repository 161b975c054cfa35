//! The public cloud's rules, each written once: who may store or replace a
//! volume, who may change and who holds its grants, who may render it, and
//! which ids may become users or trusted writers. Each rule is one
//! function over a [`Catalogue`], whatever keeps the cloud's state (the
//! directory of the file flow, [`super::DirCatalogue`]; a server's
//! database). A caller runs the rule and the change it allows in one
//! transaction (under the directory's lock, or in one database
//! transaction), so that no other change comes between.
//!
//! | rule | function |
//! |---|---|
//! | an upload names its uploader as owner; a writer's is server-encrypted; a server-encrypted one comes from a trusted writer; a stored name is replaced only on request and only by its owner | [`admit_volume`] |
//! | a new volume may be rendered by its owner and those it names; a replacement keeps its grants | [`grant_stored`] |
//! | only enrolled users are granted (on storing or later) | [`grant_stored`], [`change_grants`] |
//! | only the owner changes the grants; the owner cannot be denied, a user is not both allowed and denied, and a change that changes nothing is refused, by name | [`change_grants`] |
//! | only a granted user renders | [`authorise_render`] |
//! | users and trusted writers share one namespace of owner ids | [`admit_user`], [`admit_writer`] |

use crypt3d_render::parties::AccessPolicy;

use super::VolumeInfo;
use crate::{Error, names::check_name};

/// What the public cloud keeps that its rules read and change. Every
/// method sees the state of the caller's transaction.
pub trait Catalogue {
    /// The store's error ([`Error`]s of the rules convert into it).
    type Error: From<Error>;

    /// The owner of the stored volume `name`, if one is stored.
    fn volume_owner(&mut self, name: &str) -> Result<Option<String>, Self::Error>;

    /// Who may render the stored volume `name` (empty if none is stored).
    fn grants(&mut self, name: &str) -> Result<AccessPolicy, Self::Error>;

    /// Replaces who may render volume `name`.
    fn set_grants(&mut self, name: &str, grants: &AccessPolicy) -> Result<(), Self::Error>;

    /// Whether `id` is a trusted writer here.
    fn is_writer(&mut self, id: &str) -> Result<bool, Self::Error>;

    /// Whether `id` is, or was, a user here (enrolled, or revoked).
    fn is_or_was_user(&mut self, id: &str) -> Result<bool, Self::Error>;

    /// Whether `id` is enrolled here now (holds keys).
    fn is_user(&mut self, id: &str) -> Result<bool, Self::Error>;
}

/// Who hands the public cloud a volume to store.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Uploader<'a> {
    /// An enrolled user, authenticated (a server's client).
    User(&'a str),
    /// A trusted writer, authenticated (a server's client).
    Writer(&'a str),
    /// The cloud's operator, storing a file it was handed (the file flow):
    /// the owner the file names is believed, and the operator answers for
    /// it.
    Operator,
}

/// What [`admit_volume`] allowed.
#[derive(Debug, Clone, PartialEq, Eq)]
#[must_use]
pub struct Admission {
    /// The owner the volume names.
    pub owner: String,
    /// The grants of the stored volume of that name it replaces (`None`:
    /// nothing is replaced).
    pub replaces: Option<AccessPolicy>,
}

/// Whether the volume `info` describes may be stored as `name`, handed
/// over by `by`; `replace` says whether a stored volume of that name may
/// be replaced. The rules:
///
/// - the owner the volume names is an id (protocol/KEYS.md §2);
/// - an authenticated uploader uploads its own volumes only (the file names
///   it as owner);
/// - a trusted writer uploads server-encrypted volumes only (`pack
///   --direct`), and a server-encrypted volume is accepted only from a
///   trusted writer (it is validated, not re-encrypted: anyone else could
///   plant ciphertexts of their choice under a key of someone else's);
/// - a stored name is replaced only when asked for, and only by a volume
///   of the same owner.
///
/// Callers check again, in the transaction that commits the volume, what
/// they checked before the (long) re-encryption.
pub fn admit_volume<C: Catalogue + ?Sized>(
    c: &mut C,
    name: &str,
    info: &VolumeInfo,
    by: Uploader<'_>,
    replace: bool,
) -> Result<Admission, C::Error> {
    check_name(name, "volume name")?;
    let owner = info.owner.as_str();
    // The owner becomes a key of the catalogue and is matched against
    // enrolled ids: it must be one (the format bounds only its length).
    check_name(owner, "volume owner")?;
    match by {
        Uploader::User(u) | Uploader::Writer(u) if u != owner => {
            return Err(Error::NotTheUploader {
                owner: owner.into(),
                uploader: u.into(),
            }
            .into());
        }
        Uploader::Writer(w) if !info.direct => {
            return Err(Error::WriterUploadsDirectOnly { writer: w.into() }.into());
        }
        _ => {}
    }
    if info.direct && !c.is_writer(owner)? {
        return Err(Error::NotATrustedWriter {
            owner: owner.into(),
        }
        .into());
    }
    let replaces = match c.volume_owner(name)? {
        None => None,
        Some(stored) if !replace => {
            return Err(Error::VolumeExists {
                name: name.into(),
                owner: stored,
            }
            .into());
        }
        Some(stored) if stored != owner => {
            return Err(Error::NotVolumeOwner {
                name: name.into(),
                owner: stored,
                user: owner.into(),
            }
            .into());
        }
        Some(_) => Some(c.grants(name)?),
    };
    Ok(Admission {
        owner: owner.into(),
        replaces,
    })
}

/// The grants of a volume just stored under `name` as `admitted` allowed,
/// recorded: a new volume may be rendered by its owner and by `allow`
/// (grants left from an earlier volume of the name are dropped); a
/// replacement keeps its grants and adds `allow` (and its owner).
pub fn grant_stored<C: Catalogue + ?Sized>(
    c: &mut C,
    name: &str,
    admitted: &Admission,
    allow: &[String],
) -> Result<AccessPolicy, C::Error> {
    for u in allow {
        check_name(u, "user id")?;
        check_enrolled(c, u)?;
    }
    let mut grants = admitted.replaces.clone().unwrap_or_default();
    grants.allow(&admitted.owner);
    for u in allow {
        grants.allow(u);
    }
    c.set_grants(name, &grants)?;
    Ok(grants)
}

/// Refuses a grant to `id` unless it is enrolled now: an id never enrolled
/// or revoked would hold the grant for whoever is enrolled under it next.
fn check_enrolled<C: Catalogue + ?Sized>(c: &mut C, id: &str) -> Result<(), C::Error> {
    if c.is_user(id)? {
        return Ok(());
    }
    Err(Error::NotEnrolled {
        user: id.into(),
        at: "at the public cloud",
        revoked: c.is_or_was_user(id)?,
    }
    .into())
}

/// `policy`: `by` (the owner; [`Uploader::Operator`] in the file flow)
/// changes who may render volume `name`, allowing `allow` and denying
/// `deny`; returns the grants that result. Only the owner changes them;
/// refused, by name: denying the owner (it may always render its volume),
/// allowing and denying one user, allowing an id that is not enrolled,
/// and a change that would change nothing.
pub fn change_grants<C: Catalogue + ?Sized>(
    c: &mut C,
    name: &str,
    by: Uploader<'_>,
    allow: &[String],
    deny: &[String],
) -> Result<AccessPolicy, C::Error> {
    check_name(name, "volume name")?;
    for u in allow.iter().chain(deny) {
        check_name(u, "user id")?;
    }
    let owner = c
        .volume_owner(name)?
        .ok_or_else(|| Error::NoSuchVolume { name: name.into() })?;
    if let Uploader::User(u) | Uploader::Writer(u) = by
        && u != owner
    {
        return Err(Error::NotYourVolume {
            name: name.into(),
            owner,
            user: u.into(),
        }
        .into());
    }
    if deny.contains(&owner) {
        return Err(Error::PolicyRefused(format!(
            "{owner} owns {name:?} and cannot be denied it (an owner may always render its volume)"
        ))
        .into());
    }
    if let Some(u) = allow.iter().find(|u| deny.contains(u)) {
        return Err(Error::PolicyRefused(format!(
            "{u} is both allowed and denied {name:?}; name each user once"
        ))
        .into());
    }
    for u in allow {
        check_enrolled(c, u)?;
    }
    let before = c.grants(name)?;
    let mut grants = before.clone();
    for u in allow {
        grants.allow(u);
    }
    for u in deny {
        grants.deny(u);
    }
    if grants == before {
        let mut said: Vec<String> = allow
            .iter()
            .map(|u| format!("{u} may render it already"))
            .collect();
        said.extend(deny.iter().map(|u| format!("{u} may not render it anyway")));
        if said.is_empty() {
            said.push("no user was named".into());
        }
        return Err(Error::PolicyRefused(format!(
            "nothing to change for {name:?}: {}",
            said.join("; ")
        ))
        .into());
    }
    c.set_grants(name, &grants)?;
    Ok(grants)
}

/// Whether `user` may render volume `name`: it must be stored, and its
/// grants must name the user. Returns the grants (for the renderer, which
/// checks them again with the user's keys).
pub fn authorise_render<C: Catalogue + ?Sized>(
    c: &mut C,
    name: &str,
    user: &str,
) -> Result<AccessPolicy, C::Error> {
    check_name(name, "volume name")?;
    if c.volume_owner(name)?.is_none() {
        return Err(Error::NoSuchVolume { name: name.into() }.into());
    }
    let grants = c.grants(name)?;
    if !grants.allows(user) {
        // Revocation took the grants: say so, naming the user.
        if !c.is_user(user)? && c.is_or_was_user(user)? {
            return Err(Error::Render(crypt3d_render::Error::Revoked { user: user.into() }).into());
        }
        return Err(Error::MayNotRender {
            user: user.into(),
            name: name.into(),
        }
        .into());
    }
    Ok(grants)
}

/// Whether `id` may be enrolled as a user: it must not name a trusted
/// writer (users and writers share one namespace of volume owners, so a
/// user named like a writer would own the writer's volumes).
pub fn admit_user<C: Catalogue + ?Sized>(c: &mut C, id: &str) -> Result<(), C::Error> {
    check_name(id, "user id")?;
    if c.is_writer(id)? {
        return Err(Error::IdTaken {
            id: id.into(),
            by: "a trusted writer",
        }
        .into());
    }
    Ok(())
}

/// Whether `id` may become a trusted writer: it must not be one already,
/// nor name a user, enrolled or revoked (a writer named like a user
/// would own that user's volumes).
pub fn admit_writer<C: Catalogue + ?Sized>(c: &mut C, id: &str) -> Result<(), C::Error> {
    check_name(id, "writer id")?;
    if c.is_writer(id)? {
        return Err(Error::WriterExists { writer: id.into() }.into());
    }
    if c.is_or_was_user(id)? {
        return Err(Error::IdTaken {
            id: id.into(),
            by: "a user (enrolled or revoked)",
        }
        .into());
    }
    Ok(())
}

/// The rules' behaviour over any [`Catalogue`], as one scenario: every
/// store the rules run over passes it, so the file flow and the servers
/// cannot disagree. `stored(c, name, info)` records that a volume of
/// `info` is now stored under `name` (what the store does after
/// [`grant_stored`]: a file renamed into place, a catalogue row);
/// `enrol(c, id)` and `add_writer(c, id)` make `id` a user or a trusted
/// writer there. Panics, naming the step, where a rule is not followed.
#[doc(hidden)]
#[allow(clippy::panic)]
pub fn conformance<C: Catalogue + ?Sized>(
    c: &mut C,
    mut stored: impl FnMut(&mut C, &str, &VolumeInfo),
    mut enrol: impl FnMut(&mut C, &str),
    mut add_writer: impl FnMut(&mut C, &str),
) where
    C::Error: core::fmt::Display,
{
    // Kept whole: one scenario; each step reads the state the steps before left in the store.
    let info = |owner: &str, direct: bool| VolumeInfo {
        owner: owner.into(),
        modulus_bits: 1024,
        dims: [2, 2, 2],
        spacing: [1.0; 3],
        layout: "shared".into(),
        direct,
        orientation: None,
    };
    let strings = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    let users = |g: &AccessPolicy| g.users().map(String::from).collect::<Vec<_>>();
    fn refused<T, E: core::fmt::Display>(r: Result<T, E>, step: &str) {
        match r {
            Err(e) => assert!(!e.to_string().is_empty(), "{step}: an empty refusal"),
            Ok(_) => panic!("{step}: not refused"),
        }
    }
    enrol(c, "alice");
    enrol(c, "bob");
    add_writer(c, "lab");
    // Store, as alice, for bob.
    let a = admit_volume(
        c,
        "v",
        &info("alice", false),
        Uploader::User("alice"),
        false,
    )
    .unwrap_or_else(|e| panic!("alice's store: {e}"));
    assert_eq!(a.replaces, None, "a new name replaces nothing");
    let g = grant_stored(c, "v", &a, &strings(&["bob"])).unwrap_or_else(|e| panic!("grants: {e}"));
    stored(c, "v", &info("alice", false));
    assert_eq!(users(&g), ["alice", "bob"], "owner and the named users");
    assert_eq!(
        users(&c.grants("v").unwrap_or_else(|e| panic!("{e}"))),
        ["alice", "bob"]
    );
    // Refusals.
    refused(
        admit_volume(
            c,
            "v",
            &info("alice", false),
            Uploader::User("alice"),
            false,
        ),
        "the name taken",
    );
    refused(
        admit_volume(c, "v", &info("bob", false), Uploader::User("bob"), true),
        "another owner's replace",
    );
    refused(
        admit_volume(c, "w", &info("alice", false), Uploader::User("bob"), false),
        "another owner's file",
    );
    refused(
        admit_volume(c, "w", &info("alice", true), Uploader::User("alice"), false),
        "a user's direct volume",
    );
    refused(
        admit_volume(c, "w", &info("lab", false), Uploader::Writer("lab"), false),
        "a writer's two-stage volume",
    );
    refused(
        admit_volume(c, "w", &info("a b", false), Uploader::Operator, false),
        "an owner that is no id",
    );
    assert!(
        admit_volume(c, "w", &info("lab", true), Uploader::Writer("lab"), false).is_ok(),
        "a trusted writer's direct volume"
    );
    // A replacement keeps the grants.
    let a = admit_volume(c, "v", &info("alice", false), Uploader::User("alice"), true)
        .unwrap_or_else(|e| panic!("alice's replace: {e}"));
    assert!(a.replaces.is_some(), "a replacement says so");
    refused(
        grant_stored(c, "v", &a, &strings(&["carol"])),
        "a grant to an id not enrolled",
    );
    enrol(c, "carol");
    let g = grant_stored(c, "v", &a, &strings(&["carol"])).unwrap_or_else(|e| panic!("{e}"));
    stored(c, "v", &info("alice", false));
    assert_eq!(
        users(&g),
        ["alice", "bob", "carol"],
        "kept, and carol added"
    );
    // Grants: the owner only, never denied; no change that changes
    // nothing, no user both allowed and denied, no id not enrolled.
    refused(
        change_grants(
            c,
            "v",
            Uploader::User("alice"),
            &[],
            &strings(&["alice", "carol"]),
        ),
        "the owner denied",
    );
    refused(
        change_grants(
            c,
            "v",
            Uploader::User("alice"),
            &strings(&["bob"]),
            &strings(&["bob"]),
        ),
        "bob allowed and denied",
    );
    refused(
        change_grants(c, "v", Uploader::User("alice"), &strings(&["bob"]), &[]),
        "bob allowed again",
    );
    refused(
        change_grants(c, "v", Uploader::User("alice"), &strings(&["erin"]), &[]),
        "a grant to an id not enrolled",
    );
    let g = change_grants(c, "v", Uploader::User("alice"), &[], &strings(&["carol"]))
        .unwrap_or_else(|e| panic!("alice's policy: {e}"));
    assert_eq!(users(&g), ["alice", "bob"], "carol denied");
    refused(
        change_grants(c, "v", Uploader::User("alice"), &[], &strings(&["carol"])),
        "carol denied again",
    );
    refused(
        change_grants(c, "v", Uploader::User("bob"), &strings(&["bob"]), &[]),
        "bob's policy on alice's volume",
    );
    refused(
        change_grants(c, "nosuch", Uploader::User("alice"), &[], &[]),
        "a policy on no volume",
    );
    assert!(authorise_render(c, "v", "bob").is_ok(), "bob may render");
    refused(authorise_render(c, "v", "carol"), "carol was denied");
    refused(authorise_render(c, "nosuch", "alice"), "no such volume");
    // One namespace of owners.
    refused(admit_user(c, "lab"), "a user named like a writer");
    refused(admit_writer(c, "alice"), "a writer named like a user");
    refused(admit_writer(c, "lab"), "the writer twice");
    assert!(admit_user(c, "dave").is_ok() && admit_writer(c, "scanner").is_ok());
}

#[cfg(test)]
mod tests {
    use std::collections::{BTreeMap, BTreeSet};

    use super::*;

    /// The simplest store: the rules' reference model.
    #[derive(Default)]
    struct Memory {
        owners: BTreeMap<String, String>,
        grants: BTreeMap<String, AccessPolicy>,
        writers: BTreeSet<String>,
        users: BTreeSet<String>,
    }

    impl Catalogue for Memory {
        type Error = Error;
        fn volume_owner(&mut self, name: &str) -> Result<Option<String>, Error> {
            Ok(self.owners.get(name).cloned())
        }
        fn grants(&mut self, name: &str) -> Result<AccessPolicy, Error> {
            Ok(self.grants.get(name).cloned().unwrap_or_default())
        }
        fn set_grants(&mut self, name: &str, g: &AccessPolicy) -> Result<(), Error> {
            self.grants.insert(name.into(), g.clone());
            Ok(())
        }
        fn is_writer(&mut self, id: &str) -> Result<bool, Error> {
            Ok(self.writers.contains(id))
        }
        fn is_or_was_user(&mut self, id: &str) -> Result<bool, Error> {
            Ok(self.users.contains(id))
        }
        fn is_user(&mut self, id: &str) -> Result<bool, Error> {
            Ok(self.users.contains(id))
        }
    }

    fn info(owner: &str, direct: bool) -> VolumeInfo {
        VolumeInfo {
            owner: owner.into(),
            modulus_bits: 1024,
            dims: [2, 2, 2],
            spacing: [1.0; 3],
            layout: "shared".into(),
            direct,
            orientation: None,
        }
    }

    fn store(c: &mut Memory, name: &str, i: &VolumeInfo, by: Uploader<'_>, allow: &[&str]) {
        let a = admit_volume(c, name, i, by, true).unwrap();
        let allow: Vec<String> = allow.iter().map(|s| s.to_string()).collect();
        grant_stored(c, name, &a, &allow).unwrap();
        c.owners.insert(name.into(), i.owner.clone());
    }

    fn users(g: &AccessPolicy) -> Vec<&str> {
        g.users().collect()
    }

    #[test]
    fn an_upload_is_its_uploaders_and_a_direct_one_a_trusted_writers() {
        let mut c = Memory::default();
        c.writers.insert("lab".into());
        let e = admit_volume(
            &mut c,
            "v",
            &info("alice", false),
            Uploader::User("bob"),
            false,
        );
        assert!(matches!(e, Err(Error::NotTheUploader { .. })), "{e:?}");
        let e = admit_volume(
            &mut c,
            "v",
            &info("lab", false),
            Uploader::Writer("lab"),
            false,
        );
        assert!(
            matches!(e, Err(Error::WriterUploadsDirectOnly { .. })),
            "{e:?}"
        );
        for by in [Uploader::User("alice"), Uploader::Operator] {
            let e = admit_volume(&mut c, "v", &info("alice", true), by, false);
            assert!(matches!(e, Err(Error::NotATrustedWriter { .. })), "{e:?}");
        }
        assert!(
            admit_volume(
                &mut c,
                "v",
                &info("lab", true),
                Uploader::Writer("lab"),
                false
            )
            .is_ok()
        );
        assert!(admit_volume(&mut c, "v", &info("lab", true), Uploader::Operator, false).is_ok());
        assert!(
            admit_volume(
                &mut c,
                "v",
                &info("alice", false),
                Uploader::Operator,
                false
            )
            .is_ok()
        );
        let e = admit_volume(
            &mut c,
            "../v",
            &info("alice", false),
            Uploader::Operator,
            false,
        );
        assert!(matches!(e, Err(Error::InvalidName { .. })), "{e:?}");
    }

    #[test]
    fn a_stored_name_is_replaced_on_request_by_its_owner_keeping_its_grants() {
        let mut c = Memory::default();
        c.users.extend(["alice", "bob", "carol"].map(String::from));
        // Grants left by an earlier volume of the name are not inherited.
        c.grants.insert("v".into(), {
            let mut g = AccessPolicy::new();
            g.allow("mallory");
            g
        });
        store(
            &mut c,
            "v",
            &info("alice", false),
            Uploader::User("alice"),
            &["bob"],
        );
        assert_eq!(users(&c.grants("v").unwrap()), ["alice", "bob"]);
        let e = admit_volume(
            &mut c,
            "v",
            &info("alice", false),
            Uploader::User("alice"),
            false,
        );
        assert!(matches!(e, Err(Error::VolumeExists { .. })), "{e:?}");
        let e = admit_volume(
            &mut c,
            "v",
            &info("bob", false),
            Uploader::User("bob"),
            true,
        );
        assert!(matches!(e, Err(Error::NotVolumeOwner { .. })), "{e:?}");
        store(
            &mut c,
            "v",
            &info("alice", false),
            Uploader::User("alice"),
            &["carol"],
        );
        assert_eq!(users(&c.grants("v").unwrap()), ["alice", "bob", "carol"]);
    }

    #[test]
    fn only_the_owner_changes_grants_and_the_owner_is_never_denied() {
        let mut c = Memory::default();
        c.users.extend(["alice", "bob", "carol"].map(String::from));
        store(
            &mut c,
            "v",
            &info("alice", false),
            Uploader::Operator,
            &["bob"],
        );
        let refusal = |r: Result<AccessPolicy, Error>| match r {
            Err(Error::PolicyRefused(why)) => why,
            other => panic!("not refused by the policy rules: {other:?}"),
        };
        let why = refusal(change_grants(
            &mut c,
            "v",
            Uploader::User("alice"),
            &[],
            &["alice".into(), "bob".into()],
        ));
        assert!(
            why.contains("alice owns") && why.contains("cannot be denied"),
            "{why}"
        );
        let why = refusal(change_grants(
            &mut c,
            "v",
            Uploader::User("alice"),
            &["carol".into()],
            &["carol".into()],
        ));
        assert!(why.contains("carol is both allowed and denied"), "{why}");
        let why = refusal(change_grants(
            &mut c,
            "v",
            Uploader::User("alice"),
            &["bob".into()],
            &["dave".into()],
        ));
        assert!(
            why.contains("bob may render it already")
                && why.contains("dave may not render it anyway"),
            "{why}"
        );
        let e = change_grants(&mut c, "v", Uploader::User("alice"), &["erin".into()], &[]);
        assert!(
            matches!(e, Err(Error::NotEnrolled { ref user, .. }) if user == "erin"),
            "{e:?}"
        );
        assert_eq!(
            users(&c.grants("v").unwrap()),
            ["alice", "bob"],
            "a refusal changes nothing"
        );
        let g = change_grants(&mut c, "v", Uploader::User("alice"), &[], &["bob".into()]).unwrap();
        assert_eq!(users(&g), ["alice"]);
        let e = change_grants(&mut c, "v", Uploader::User("bob"), &["bob".into()], &[]);
        assert!(matches!(e, Err(Error::NotYourVolume { .. })), "{e:?}");
        let e = change_grants(&mut c, "w", Uploader::Operator, &[], &[]);
        assert!(matches!(e, Err(Error::NoSuchVolume { .. })), "{e:?}");
        let g = change_grants(&mut c, "v", Uploader::Operator, &["carol".into()], &[]).unwrap();
        assert_eq!(users(&g), ["alice", "carol"]);
        assert!(authorise_render(&mut c, "v", "carol").is_ok());
        let e = authorise_render(&mut c, "v", "bob");
        assert!(matches!(e, Err(Error::MayNotRender { .. })), "{e:?}");
        let e = authorise_render(&mut c, "w", "alice");
        assert!(matches!(e, Err(Error::NoSuchVolume { .. })), "{e:?}");
    }

    #[test]
    fn the_reference_store_passes_the_conformance_scenario() {
        let mut c = Memory::default();
        conformance(
            &mut c,
            |c, name, i| {
                c.owners.insert(name.into(), i.owner.clone());
            },
            |c, id| {
                c.users.insert(id.into());
            },
            |c, id| {
                c.writers.insert(id.into());
            },
        );
    }

    #[test]
    fn users_and_writers_share_one_namespace() {
        let mut c = Memory::default();
        c.writers.insert("lab".into());
        c.users.insert("alice".into());
        assert!(matches!(
            admit_user(&mut c, "lab"),
            Err(Error::IdTaken { .. })
        ));
        assert!(admit_user(&mut c, "bob").is_ok());
        assert!(matches!(
            admit_writer(&mut c, "alice"),
            Err(Error::IdTaken { .. })
        ));
        assert!(matches!(
            admit_writer(&mut c, "lab"),
            Err(Error::WriterExists { .. })
        ));
        assert!(admit_writer(&mut c, "scanner").is_ok());
    }
}
