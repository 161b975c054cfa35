//! The crate's error type: one `#[non_exhaustive]` enum, one line each.

use std::{fmt, io, path::PathBuf};

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// Everything a party's step can refuse or fail with.
#[non_exhaustive]
#[derive(Debug)]
pub enum Error {
    /// An operating-system call on a file failed.
    Io {
        /// What was being done ("reading", "creating", ...).
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The cause.
        source: io::Error,
    },
    /// A file a step needs is not there.
    Missing {
        /// What the file should hold.
        what: &'static str,
        /// Where it was looked for.
        path: PathBuf,
    },
    /// A path that must be a regular file (or directory) is something else.
    NotRegular {
        /// The path.
        path: PathBuf,
        /// What it is ("a directory", "a symbolic link", ...).
        found: &'static str,
        /// What it should be.
        wanted: &'static str,
    },
    /// Not enough free disk space for what a step will write.
    NoSpace {
        /// The directory written to.
        dir: PathBuf,
        /// What would be written.
        what: &'static str,
        /// Bytes it needs.
        need: u64,
        /// Bytes free there.
        available: u64,
    },
    /// An output exists and overwriting was not asked for.
    OutputExists {
        /// The output.
        path: PathBuf,
    },
    /// An output names one of the step's inputs or a key file.
    OutputIsInput {
        /// The output.
        path: PathBuf,
        /// Which input it is.
        input: &'static str,
    },
    /// An output would replace or add to a party's state (a file of its
    /// directory), which no step may write, `--force` or not.
    OutputIsPartyState {
        /// The output.
        path: PathBuf,
        /// Whose directory, in words ("the public cloud's").
        party: &'static str,
        /// The party's directory.
        dir: PathBuf,
    },
    /// A change of a volume's grants that the rules refuse (the owner
    /// denied, a user both allowed and denied, a change of nothing), in
    /// words naming the users.
    PolicyRefused(String),
    /// Another server runs on this party's directory (or database).
    DirectoryInUse {
        /// The directory or database file.
        dir: PathBuf,
        /// Whose server, in words ("public cloud").
        party: &'static str,
        /// The process holding it, where it said.
        pid: Option<u32>,
    },
    /// A secret file that group or others can read or write.
    Exposed {
        /// The file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// An integrity-critical public file (or a directory holding secrets)
    /// that group or others can write.
    WritableByOthers {
        /// The file or directory.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// A file is not a 3dcrypt key container of the kind wanted.
    WrongFile {
        /// The file.
        path: PathBuf,
        /// The kind wanted.
        wanted: &'static str,
        /// What was found instead.
        found: String,
    },
    /// A container of a version this build does not read.
    Version {
        /// The file.
        path: PathBuf,
        /// Its version.
        version: u16,
        /// What it is.
        kind: crate::container::Kind,
    },
    /// A container whose body does not decode.
    Corrupted {
        /// The file.
        path: PathBuf,
        /// What it should hold.
        what: &'static str,
    },
    /// A file larger than any valid file of its kind.
    TooLarge {
        /// The file.
        path: PathBuf,
        /// What it should hold.
        what: &'static str,
    },
    /// Keys or messages of another modulus size.
    ModulusMismatch {
        /// The file.
        path: PathBuf,
        /// Its size.
        found: u32,
        /// The size needed.
        expected: u32,
    },
    /// A modulus size this build has no instance for.
    UnsupportedModulus {
        /// The size.
        bits: u32,
    },
    /// A user id or volume name that cannot be a file name.
    InvalidName {
        /// What it names.
        what: &'static str,
        /// The name.
        name: String,
    },
    /// `kma init` on a directory that holds (part of) a KMA already.
    AlreadyInitialised {
        /// The directory.
        dir: PathBuf,
    },
    /// The user is enrolled already (keys at a cloud or in the user directory).
    AlreadyEnrolled {
        /// The user.
        user: String,
        /// Where their keys were found.
        at: &'static str,
    },
    /// Enrolling, as a new user, an id that was revoked (it needs an
    /// explicit re-enrolment).
    RevokedId {
        /// The user.
        user: String,
        /// Where the revocation is remembered ("at the public cloud").
        at: &'static str,
    },
    /// A re-enrolment of an id that was never revoked.
    NotRevoked {
        /// The user.
        user: String,
        /// Where revocations are remembered.
        at: &'static str,
    },
    /// Revoking a user who holds no keys at that cloud.
    NotEnrolled {
        /// The user.
        user: String,
        /// Where keys were looked for ("at the public cloud").
        at: &'static str,
        /// Whether the user was enrolled there and revoked.
        revoked: bool,
    },
    /// A key file belongs to another user than the one named.
    KeyFileUser {
        /// The key file.
        path: PathBuf,
        /// The user it belongs to.
        holder: String,
        /// The user named on the command line.
        given: String,
    },
    /// A volume of that name is stored already.
    VolumeExists {
        /// The name.
        name: String,
        /// Its owner.
        owner: String,
    },
    /// `--replace` by another user than the stored volume's owner.
    NotVolumeOwner {
        /// The name.
        name: String,
        /// Its owner.
        owner: String,
        /// The owner of the replacement.
        user: String,
    },
    /// An upload that names another owner than its authenticated uploader.
    NotTheUploader {
        /// The owner the volume names.
        owner: String,
        /// Who uploaded it.
        uploader: String,
    },
    /// A trusted writer's upload that is not server-encrypted (a writer
    /// writes with `pack --direct`; a user-encrypted volume is a user's).
    WriterUploadsDirectOnly {
        /// The writer.
        writer: String,
    },
    /// A change of a volume's grants by another than its owner.
    NotYourVolume {
        /// The volume.
        name: String,
        /// Its owner.
        owner: String,
        /// Who asked.
        user: String,
    },
    /// A render of a volume whose grants do not name the user.
    MayNotRender {
        /// The user.
        user: String,
        /// The volume.
        name: String,
    },
    /// The public cloud stores no volume of that name.
    NoSuchVolume {
        /// The name.
        name: String,
    },
    /// A server-encrypted (directly written) volume whose owner is not one
    /// of the public cloud's trusted writers.
    NotATrustedWriter {
        /// The volume's owner.
        owner: String,
    },
    /// A writer is enrolled already (its key file exists, or the public
    /// cloud lists it).
    WriterExists {
        /// The writer.
        writer: String,
    },
    /// Pixels for pre-decryption of a render that was never made here or
    /// whose pixels were pre-decrypted already (the one-shot rule).
    NoPendingRender,
    /// A per-pixel render finished without anywhere to put its pixels.
    PixelsOutNeeded,
    /// A per-pixel image decrypted without the public cloud's pixels.
    PixelsNeeded,
    /// Pixels given for an image that carries its own.
    PixelsNotExpected,
    /// A public cloud's directory holds another KMA's seal key.
    OtherSealKey {
        /// The seal key file.
        path: PathBuf,
    },
    /// An id is taken in the one namespace of owners that users and
    /// trusted writers share.
    IdTaken {
        /// The id.
        id: String,
        /// Who holds it.
        by: &'static str,
    },
    /// A render request over the server's cap of unended jobs per user.
    TooManyJobs {
        /// The user.
        user: String,
        /// The cap.
        limit: usize,
    },
    /// A render request over the server's cap of unended jobs in all.
    QueueFull,
    /// A render request whose request id made a job already.
    JobExists,
    /// A per-pixel job's pixels submitted for pre-decryption a second time.
    PredecryptedAlready,
    /// A KMA initialised without the moduli's factorisations cannot split
    /// keys with annihilating server shares, and any other split makes the
    /// public cloud a decryption oracle on the share (SECURITY.md).
    NoTrapdoors,
    /// Revoking a user at the public cloud only (the private cloud would
    /// keep its opacity key): refused unless asked for explicitly.
    RevokeNeedsPrivate,
    /// The user's colour key does not open this image.
    WrongKey {
        /// The key file.
        keys: PathBuf,
    },
    /// The operating system gave no randomness.
    NoRandomness(String),
    /// A volume file failed to parse or validate.
    Volume {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: crypt3d_format::Error,
    },
    /// An input volume was refused.
    Input(crypt3d_readers::Error),
    /// A rendering stage or message failed.
    Render(crypt3d_render::Error),
    /// A cryptographic operation failed.
    Crypto(crypt3d_core::Error),
}

impl Error {
    /// Whether the step was refused because the user was revoked.
    pub fn is_revoked(&self) -> bool {
        matches!(
            self,
            Error::Render(crypt3d_render::Error::Revoked { .. })
                | Error::Crypto(crypt3d_core::Error::RevokedUser)
        )
    }

    /// `action` ("reading", "writing", …) on `path` failed with `source`
    /// (a missing file being read is [`Error::Missing`]).
    pub fn io(action: &'static str, path: impl Into<PathBuf>, source: io::Error) -> Self {
        let path = path.into();
        if source.kind() == io::ErrorKind::NotFound && action == "reading" {
            return Error::Missing { what: "file", path };
        }
        Error::Io {
            action,
            path,
            source,
        }
    }
}

fn io_cause(e: &io::Error) -> String {
    match e.kind() {
        io::ErrorKind::NotFound => "no such file or directory".into(),
        io::ErrorKind::PermissionDenied => "permission denied".into(),
        io::ErrorKind::AlreadyExists => "it exists already".into(),
        io::ErrorKind::IsADirectory => "it is a directory".into(),
        io::ErrorKind::NotADirectory => "a parent is not a directory".into(),
        io::ErrorKind::StorageFull => "no space left on the device".into(),
        io::ErrorKind::ReadOnlyFilesystem => "the file system is read-only".into(),
        _ => {
            // Drop the "(os error N)" tail: the sentence is what users read.
            let s = e.to_string();
            match s.find(" (os error") {
                Some(i) => s[..i].to_lowercase(),
                None => s,
            }
        }
    }
}

impl fmt::Display for Error {
    // Long by design: one arm per variant, each its one-line message, so
    // that every message of the crate reads in one place.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Io {
                action,
                path,
                source,
            } => write!(f, "{action} {}: {}", path.display(), io_cause(source)),
            Error::Missing { what, path } => write!(f, "{what} {} not found", path.display()),
            Error::NotRegular {
                path,
                found,
                wanted,
            } => write!(f, "{} is {found}, not {wanted}", path.display()),
            Error::NoSpace {
                dir,
                what,
                need,
                available,
            } => write!(
                f,
                "{what} needs {} but {} has {} free; free some space or write elsewhere",
                human_bytes(*need),
                dir.display(),
                human_bytes(*available)
            ),
            Error::OutputExists { path } => write!(
                f,
                "{} exists already; pass --force to overwrite it",
                path.display()
            ),
            Error::PolicyRefused(why) => write!(f, "policy refused: {why}"),
            Error::DirectoryInUse { dir, party, pid } => write!(
                f,
                "{} is in use by another {party} server{}; stop it first, or give this one a directory of its own",
                dir.display(),
                pid.map(|p| format!(" (process {p})")).unwrap_or_default()
            ),
            Error::OutputIsPartyState { path, party, dir } => write!(
                f,
                "output {} would replace or add to {party} state in {}; write it outside that directory",
                path.display(),
                dir.display()
            ),
            Error::OutputIsInput { path, input } => write!(
                f,
                "output {} is the {input}; choose another output path",
                path.display()
            ),
            Error::Exposed { path, mode } => write!(
                f,
                "secret file {} is accessible by other users (mode {:o}); restrict it with \
                 `chmod 600 {}` and try again",
                path.display(),
                mode & 0o777,
                path.display()
            ),
            Error::WritableByOthers { path, mode } => write!(
                f,
                "{} can be changed by other users (mode {:o}); remove their write permission \
                 with `chmod go-w {}` and try again",
                path.display(),
                mode & 0o777,
                path.display()
            ),
            Error::WrongFile {
                path,
                wanted,
                found,
            } => write!(
                f,
                "{} is {found}, not a 3dcrypt {wanted} file",
                path.display()
            ),
            Error::Version {
                path,
                version,
                kind,
            } => write!(
                f,
                "{} is a version {version} {} file; this build reads version {} ({})",
                path.display(),
                kind.name(),
                kind.version(),
                kind.version_hint()
            ),
            Error::Corrupted { path, what } => {
                write!(
                    f,
                    "{} is corrupted ({what} could not be decoded)",
                    path.display()
                )
            }
            Error::TooLarge { path, what } => {
                write!(f, "{} is too large to be a {what} file", path.display())
            }
            Error::ModulusMismatch {
                path,
                found,
                expected,
            } => write!(
                f,
                "{} holds {found}-bit keys, but {expected}-bit ones are needed: wrong keys for this volume",
                path.display()
            ),
            Error::UnsupportedModulus { bits } => write!(
                f,
                "unsupported modulus size: {bits} bits (use 1024, 2048 or 3072)"
            ),
            Error::InvalidName { what, name } => write!(
                f,
                "{what} {name:?} must be 1 to 64 characters of letters, digits, '-', '_' or '.', \
                 not starting with '.'"
            ),
            Error::AlreadyInitialised { dir } => write!(
                f,
                "{} holds a KMA already; refusing to overwrite its master secrets",
                dir.display()
            ),
            Error::AlreadyEnrolled { user, at } => {
                write!(f, "user {user:?} is enrolled already ({at})")
            }
            Error::RevokedId { user, at } => write!(
                f,
                "user {user:?} was revoked {at}: enrolling the id again gives it to a new \
                 holder; say --reenrol to do so (new keys, none of the old grants, the old \
                 requests refused)"
            ),
            Error::NotRevoked { user, at } => write!(
                f,
                "user {user:?} was never revoked {at}: --reenrol is for a revoked id \
                 (leave it out to enrol a new user)"
            ),
            Error::NotEnrolled { user, at, revoked } => {
                if *revoked {
                    write!(f, "user {user:?} was revoked already {at}")
                } else {
                    write!(f, "user {user:?} is not enrolled {at}")
                }
            }
            Error::KeyFileUser {
                path,
                holder,
                given,
            } => write!(
                f,
                "{} holds the keys of user {holder:?}, not {given:?}",
                path.display()
            ),
            Error::VolumeExists { name, owner } => write!(
                f,
                "the public cloud stores a volume {name:?} of {owner:?} already; its owner may \
                 replace it (store --replace, upload --replace)"
            ),
            Error::NotVolumeOwner { name, owner, user } => write!(
                f,
                "volume {name:?} belongs to {owner:?}: a volume of {user:?} cannot replace it"
            ),
            Error::NoSuchVolume { name } => write!(f, "the public cloud has no volume {name:?}"),
            Error::NotTheUploader { owner, uploader } => write!(
                f,
                "the volume names {owner:?} as its owner, not its uploader {uploader:?}"
            ),
            Error::WriterUploadsDirectOnly { writer } => write!(
                f,
                "writer {writer:?} uploads volumes written server-encrypted (pack --direct) only"
            ),
            Error::NotYourVolume { name, owner, user } => write!(
                f,
                "volume {name:?} belongs to {owner:?}: only its owner changes who may render it, \
                 not {user:?}"
            ),
            Error::MayNotRender { user, name } => {
                write!(
                    f,
                    "user {user:?} is not authorised to render volume {name:?} (its owner grants that)"
                )
            }
            Error::NotATrustedWriter { owner } => write!(
                f,
                "the volume is already server-encrypted, but its owner {owner:?} is not a trusted \
                 writer of this public cloud (kma add-writer); user-encrypted volumes need no trust"
            ),
            Error::WriterExists { writer } => {
                write!(f, "writer {writer:?} is enrolled already")
            }
            Error::OtherSealKey { path } => write!(
                f,
                "{} holds the seal key of another KMA: this is another deployment's public cloud",
                path.display()
            ),
            Error::IdTaken { id, by } => write!(
                f,
                "the id {id:?} names {by} already: users and trusted writers share one \
                 namespace of volume owners"
            ),
            Error::TooManyJobs { user, limit } => write!(
                f,
                "{user} has {limit} render jobs in progress, this server's limit per user: \
                 retry once one has finished"
            ),
            Error::QueueFull => f.write_str("the render queue is full; try again later"),
            Error::JobExists => f.write_str("a job of this request id exists (make a new request)"),
            Error::PredecryptedAlready => f.write_str(
                "this job's pixels were submitted for pre-decryption already (one submission \
                 per job)",
            ),
            Error::NoTrapdoors => f.write_str(
                "this KMA keeps no factorisations of its moduli (initialised by an older \
                 release), so it cannot split keys safely; initialise a new KMA (kma init) and \
                 enrol the users again",
            ),
            Error::NoPendingRender => f.write_str(
                "the public cloud has no pending per-pixel render for these pixels (never \
                 rendered here, or its pixels were pre-decrypted already)",
            ),
            Error::PixelsOutNeeded => f.write_str(
                "this render pre-decrypts colour per pixel: give --pixels-out for the pixels \
                 the public cloud pre-decrypts",
            ),
            Error::PixelsNeeded => f.write_str(
                "this image's colour is pre-decrypted per pixel: pass the public cloud's \
                 pre-decrypted pixels with --pixels",
            ),
            Error::PixelsNotExpected => {
                f.write_str("this image carries its pixels already; drop --pixels")
            }
            Error::RevokeNeedsPrivate => f.write_str(
                "revoking at the public cloud only leaves the user's opacity key at the private \
                 cloud: give --private DIR (or --public-only to do it anyway)",
            ),
            Error::WrongKey { keys } => write!(
                f,
                "decryption failed: the key in {} does not open this image (wrong key for it?)",
                keys.display()
            ),
            Error::NoRandomness(e) => {
                write!(f, "the operating system gave no randomness: {e}")
            }
            Error::Volume { path, source } => write!(f, "{}: {source}", path.display()),
            Error::Input(e) => write!(f, "{e}"),
            Error::Render(e) => write!(f, "{e}"),
            Error::Crypto(e) => write!(f, "{e}"),
        }
    }
}

/// Wrapped errors are part of `Display` already, so `source` reports none:
/// chains print each message once.
impl std::error::Error for Error {}

impl From<crypt3d_render::Error> for Error {
    fn from(e: crypt3d_render::Error) -> Self {
        Error::Render(e)
    }
}

impl From<crypt3d_core::Error> for Error {
    fn from(e: crypt3d_core::Error) -> Self {
        Error::Crypto(e)
    }
}

/// `1.2 GB`, `345 MB`, `12 kB`, `17 bytes` (decimal units).
pub fn human_bytes(b: u64) -> String {
    let f = b as f64;
    if b >= 1_000_000_000 {
        format!("{:.1} GB", f / 1e9)
    } else if b >= 1_000_000 {
        format!("{:.1} MB", f / 1e6)
    } else if b >= 10_000 {
        format!("{:.0} kB", f / 1e3)
    } else {
        format!("{b} bytes")
    }
}
