//! The one file store every party writes through: atomic replacement,
//! owner-only permissions, permission checks on read, output-target checks,
//! directory locks, and removal of temporary files on error and on
//! SIGINT/SIGTERM.
//!
//! Every file is written under a fresh temporary name in its directory
//! (`create_new`, so an existing path, symbolic links included, is never
//! followed or truncated), synced, renamed into place, and the directory
//! synced: a reader sees the old file or the new one, never a mix, and a
//! crash leaves at most a `.*.tmp` file that no reader opens.

use std::{
    collections::BTreeSet,
    fs,
    io::{self, Write},
    path::{Path, PathBuf},
    sync::{
        Mutex,
        atomic::{AtomicU64, Ordering},
    },
};

use crate::{Error, Result};

/// Temporary files (and directories) in flight, removed by
/// [`remove_temporaries`] when the process is told to stop.
static IN_FLIGHT: Mutex<BTreeSet<PathBuf>> = Mutex::new(BTreeSet::new());
static COUNTER: AtomicU64 = AtomicU64::new(0);

fn registry() -> std::sync::MutexGuard<'static, BTreeSet<PathBuf>> {
    IN_FLIGHT.lock().unwrap_or_else(|p| p.into_inner())
}

/// Registers a temporary path for removal on SIGINT/SIGTERM.
pub(crate) fn register(path: &Path) {
    registry().insert(path.to_path_buf());
}

/// Forgets a temporary path (renamed into place, or removed).
pub(crate) fn unregister(path: &Path) {
    registry().remove(path);
}

/// Removes every temporary file and directory this process has in flight.
/// [`install_signal_cleanup`] calls it on SIGINT/SIGTERM; a caller with its
/// own signal handling may call it itself.
pub fn remove_temporaries() {
    let paths: Vec<PathBuf> = std::mem::take(&mut *registry()).into_iter().collect();
    for p in paths {
        match fs::symlink_metadata(&p) {
            Ok(m) if m.is_dir() => {
                let _ = fs::remove_dir_all(&p);
            }
            Ok(_) => {
                let _ = fs::remove_file(&p);
            }
            Err(_) => {}
        }
    }
}

type SignalHook = Box<dyn Fn() + Send>;

fn hooks() -> std::sync::MutexGuard<'static, Vec<(u64, SignalHook)>> {
    static HOOKS: Mutex<Vec<(u64, SignalHook)>> = Mutex::new(Vec::new());
    HOOKS
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Work to do before the process exits on SIGINT or SIGTERM (stopping
/// child processes it started, say), run by [`install_signal_cleanup`]'s
/// thread, the latest registered first; forgotten when the guard drops.
#[must_use = "the hook is removed when the guard is dropped"]
#[derive(Debug)]
pub struct OnSignal(u64);

impl OnSignal {
    /// Registers `f`.
    pub fn new(f: impl Fn() + Send + 'static) -> Self {
        static NEXT: AtomicU64 = AtomicU64::new(0);
        let id = NEXT.fetch_add(1, Ordering::Relaxed);
        hooks().push((id, Box::new(f)));
        Self(id)
    }
}

impl Drop for OnSignal {
    fn drop(&mut self) {
        hooks().retain(|(id, _)| *id != self.0);
    }
}

/// Installs a handler thread that, on SIGINT or SIGTERM, runs the
/// [`OnSignal`] hooks, removes every temporary file in flight and exits
/// with status 128 + the signal number. For binaries; call once, early.
pub fn install_signal_cleanup() -> Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])
        .map_err(|e| Error::io("installing signal handlers for", "this process", e))?;
    std::thread::Builder::new()
        .name("cleanup-on-signal".into())
        .spawn(move || {
            if let Some(sig) = signals.forever().next() {
                let hooks = std::mem::take(&mut *hooks());
                for (_, f) in hooks.iter().rev() {
                    f();
                }
                remove_temporaries();
                std::process::exit(128 + sig);
            }
        })
        .map_err(|e| Error::io("starting the signal thread for", "this process", e))?;
    Ok(())
}

/// A fresh temporary name beside `path`.
fn temp_name(path: &Path, tag: &str) -> PathBuf {
    let name = path
        .file_name()
        .map_or_else(|| "file".into(), |n| n.to_string_lossy().into_owned());
    let k = COUNTER.fetch_add(1, Ordering::Relaxed);
    path.with_file_name(format!(".{name}.{}-{k}.{tag}", std::process::id()))
}

/// What a path is, in words, when it is not a regular file.
fn kind_of(m: &fs::Metadata) -> Option<&'static str> {
    let t = m.file_type();
    if t.is_file() {
        return None;
    }
    if t.is_dir() {
        return Some("a directory");
    }
    if t.is_symlink() {
        return Some("a symbolic link");
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return Some("a named pipe");
        }
        if t.is_block_device() || t.is_char_device() {
            return Some("a device");
        }
        if t.is_socket() {
            return Some("a socket");
        }
    }
    Some("not a regular file")
}

/// Refuses a path that exists and is not a regular file (a directory,
/// link, pipe or device would be replaced or written through).
pub fn check_replaceable(path: &Path) -> Result<()> {
    match fs::symlink_metadata(path) {
        Ok(m) => match kind_of(&m) {
            None => Ok(()),
            Some(found) => Err(Error::NotRegular {
                path: path.to_path_buf(),
                found,
                wanted: "a regular file",
            }),
        },
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(Error::io("inspecting", path, e)),
    }
}

/// The same file, by device and inode (both must exist).
fn same_file(a: &Path, b: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        if let (Ok(x), Ok(y)) = (fs::metadata(a), fs::metadata(b)) {
            return x.dev() == y.dev() && x.ino() == y.ino();
        }
        false
    }
    #[cfg(not(unix))]
    {
        matches!((fs::canonicalize(a), fs::canonicalize(b)), (Ok(x), Ok(y)) if x == y)
    }
}

/// Whether two paths name the same file: by device and inode when both
/// exist, else by their absolute form (parent resolved, file name compared).
pub fn same_path(a: &Path, b: &Path) -> bool {
    if same_file(a, b) {
        return true;
    }
    let abs = |p: &Path| -> Option<PathBuf> {
        let parent = p
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        Some(fs::canonicalize(parent).ok()?.join(p.file_name()?))
    };
    matches!((abs(a), abs(b)), (Some(x), Some(y)) if x == y)
}

/// The files whose presence makes a directory a party's, with the party
/// in words: the key files and state each party's directory keeps (see
/// the KMA's, the clouds' and the user's directory modules).
const PARTY_MARKERS: &[(&str, &str)] = &[
    ("master.3dk", "the KMA's"),
    ("trapdoors.3dk", "the KMA's"),
    ("public-cloud-seal.3dk", "the KMA's"),
    ("keystore.3dk", "the public cloud's"),
    ("seal.3dk", "the public cloud's"),
    ("writers.3dk", "the public cloud's"),
    ("opacity-keys.3dk", "the private cloud's"),
    ("opacity-trapdoors.3dk", "the private cloud's"),
    ("colour-public.3dk", "the private cloud's"),
    ("keys.3dk", "a user's"),
    ("viewer.3dk", "a user's"),
    ("writer.3dk", "a user's"),
    ("public-cloud.3dk", "a user's"),
    ("cloud.db", "a server's"),
];

/// The names a party keeps state under at the top of its directory (its
/// key files, database and folders): an output may never take one, even
/// where the file does not exist yet.
const PARTY_STATE_NAMES: &[&str] = &[
    "params.3dk",
    "enrolments.log",
    "cloud.db",
    "cloud.db-wal",
    "cloud.db-shm",
    "cloud.db-journal",
    ".lock",
    ".server.lock",
    "volumes",
    "policies",
    "renders",
    "uploads",
    "partials",
    "pixels",
    "images",
    "tls",
    "ca",
    "users",
];

/// The party directory `path` lies in, if any (the nearest enclosing
/// directory holding one of a party's key files or its database), with
/// the party in words.
pub fn party_directory(path: &Path) -> Option<(PathBuf, &'static str)> {
    let parent = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    // The nearest existing ancestor, resolved (links and `..` followed),
    // so that a path through a link into a party's directory is seen.
    let mut dir = parent;
    let resolved = loop {
        if let Ok(d) = fs::canonicalize(dir) {
            break d;
        }
        dir = dir.parent().filter(|d| !d.as_os_str().is_empty())?;
    };
    resolved.ancestors().find_map(|d| {
        PARTY_MARKERS
            .iter()
            .find(|(marker, _)| fs::symlink_metadata(d.join(marker)).is_ok())
            .map(|(_, who)| (d.to_path_buf(), *who))
    })
}

/// Refuses an output that would replace or add to a party's state: inside
/// a party's directory an output may only be a new file at its top level
/// under a name the party does not use. `--force` does not lift it.
fn check_not_party_state(path: &Path) -> Result<()> {
    let Some((dir, party)) = party_directory(path) else {
        return Ok(());
    };
    let refuse = || {
        Err(Error::OutputIsPartyState {
            path: path.to_path_buf(),
            party,
            dir: dir.clone(),
        })
    };
    let parent = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if fs::canonicalize(parent).ok().as_deref() != Some(dir.as_path()) {
        return refuse();
    }
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
    let taken = name.as_deref().is_none_or(|n| {
        PARTY_STATE_NAMES.contains(&n)
            || PARTY_MARKERS.iter().any(|(m, _)| *m == n)
            || n.ends_with(".partial")
            || n.starts_with('.')
    });
    if taken || fs::symlink_metadata(path).is_ok() {
        return refuse();
    }
    Ok(())
}

/// The checks on a file a user names as a step's output, run before any
/// work: it must not be one of the step's inputs or key files, nor any
/// file of a party's directory (see [`party_directory`]), it must be a
/// regular file if it exists, and it may exist only with `force`.
pub fn check_output(path: &Path, force: bool, inputs: &[(&Path, &'static str)]) -> Result<()> {
    check_not_party_state(path)?;
    for (input, what) in inputs {
        if same_path(path, input) {
            return Err(Error::OutputIsInput {
                path: path.to_path_buf(),
                input: what,
            });
        }
    }
    check_replaceable(path)?;
    if !force && fs::symlink_metadata(path).is_ok() {
        return Err(Error::OutputExists {
            path: path.to_path_buf(),
        });
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
        && let Ok(m) = fs::metadata(dir)
        && !m.is_dir()
    {
        return Err(Error::NotRegular {
            path: dir.to_path_buf(),
            found: "a file",
            wanted: "a directory",
        });
    }
    Ok(())
}

fn create_private_dirs(dir: &Path) -> Result<()> {
    let mut b = fs::DirBuilder::new();
    b.recursive(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::DirBuilderExt;
        b.mode(0o700);
    }
    b.create(dir).map_err(|e| Error::io("creating", dir, e))
}

/// Creates `dir` (and missing parents) owner-only (0700); an existing
/// directory that group or others can write is refused (they could swap
/// the files in it).
pub fn ensure_private_dir(dir: &Path) -> Result<()> {
    match fs::symlink_metadata(dir) {
        Ok(m) if m.is_dir() => check_not_writable_by_others(dir),
        Ok(m) => Err(Error::NotRegular {
            path: dir.to_path_buf(),
            found: kind_of(&m).unwrap_or("a file"),
            wanted: "a directory",
        }),
        Err(e) if e.kind() == io::ErrorKind::NotFound => create_private_dirs(dir),
        Err(e) => Err(Error::io("inspecting", dir, e)),
    }
}

#[cfg(unix)]
fn mode_of(path: &Path) -> Result<u32> {
    use std::os::unix::fs::PermissionsExt;
    let m = fs::metadata(path).map_err(|e| Error::io("reading", path, e))?;
    Ok(m.permissions().mode())
}

/// Refuses a secret file that group or others can read or write.
pub fn check_owner_only(path: &Path) -> Result<()> {
    #[cfg(unix)]
    {
        let mode = mode_of(path)?;
        if mode & 0o077 != 0 {
            return Err(Error::Exposed {
                path: path.to_path_buf(),
                mode,
            });
        }
    }
    let _ = path;
    Ok(())
}

/// Refuses a file or directory that group or others can write.
pub fn check_not_writable_by_others(path: &Path) -> Result<()> {
    #[cfg(unix)]
    {
        let mode = mode_of(path)?;
        if mode & 0o022 != 0 {
            return Err(Error::WritableByOthers {
                path: path.to_path_buf(),
                mode,
            });
        }
    }
    let _ = path;
    Ok(())
}

/// Reads a whole file of at most `limit` bytes (a larger one is refused
/// before it is read).
pub fn read_limited(path: &Path, what: &'static str, limit: u64) -> Result<Vec<u8>> {
    use std::io::Read;
    let f = open_regular(path, what)?;
    let len = f
        .metadata()
        .map_err(|e| Error::io("reading", path, e))?
        .len();
    if len > limit {
        return Err(Error::TooLarge {
            path: path.to_path_buf(),
            what,
        });
    }
    let mut out = Vec::new();
    out.try_reserve_exact(len as usize)
        .map_err(|_| Error::TooLarge {
            path: path.to_path_buf(),
            what,
        })?;
    f.take(limit + 1)
        .read_to_end(&mut out)
        .map_err(|e| Error::io("reading", path, e))?;
    if out.len() as u64 > limit {
        return Err(Error::TooLarge {
            path: path.to_path_buf(),
            what,
        });
    }
    Ok(out)
}

/// Opens a regular file for reading (a directory, pipe or device is
/// refused with what it is, not an operating-system code).
pub fn open_regular(path: &Path, what: &'static str) -> Result<fs::File> {
    let m = fs::metadata(path).map_err(|e| {
        if e.kind() == io::ErrorKind::NotFound {
            Error::Missing {
                what,
                path: path.to_path_buf(),
            }
        } else {
            Error::io("reading", path, e)
        }
    })?;
    if let Some(found) = kind_of(&m) {
        return Err(Error::NotRegular {
            path: path.to_path_buf(),
            found,
            wanted: "a regular file",
        });
    }
    fs::File::open(path).map_err(|e| Error::io("opening", path, e))
}

/// Appends `line` and a newline to the log at `path` (created owner-only,
/// 0600), synced before returning: a record that is not lost on a crash.
/// Refuses a `path` that is a link or not a regular file.
pub fn append_line(path: &Path, line: &str) -> Result<()> {
    use std::os::unix::fs::OpenOptionsExt;
    if let Ok(m) = fs::symlink_metadata(path)
        && !m.file_type().is_file()
    {
        return Err(Error::io(
            "appending to",
            path,
            io::Error::other("not a regular file"),
        ));
    }
    let mut f = fs::OpenOptions::new()
        .append(true)
        .create(true)
        .mode(0o600)
        .custom_flags(nix::fcntl::OFlag::O_NOFOLLOW.bits())
        .open(path)
        .map_err(|e| Error::io("opening", path, e))?;
    f.write_all(format!("{line}\n").as_bytes())
        .and_then(|()| f.sync_all())
        .map_err(|e| Error::io("appending to", path, e))
}

/// Writes `bytes` to `path` atomically, owner-only (0600).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.write_all(bytes)
        .map_err(|e| Error::io("writing", path, e))?;
    f.commit()
}

/// A file written under a temporary name and renamed into place only when
/// complete ([`AtomicFile::commit`]: flush, fsync, rename, directory
/// fsync). Dropped uncommitted, or on SIGINT/SIGTERM once
/// [`install_signal_cleanup`] runs, the temporary file is removed.
/// Owner-only (0600): every file a party writes holds secrets, ciphertexts
/// or patient images. Buffered.
#[derive(Debug)]
pub struct AtomicFile {
    path: PathBuf,
    tmp: PathBuf,
    file: Option<io::BufWriter<fs::File>>,
}

impl AtomicFile {
    /// Creates the temporary file for `path`; refuses a `path` that exists
    /// and is not a regular file. A missing parent directory is created
    /// owner-only.
    pub fn create(path: &Path) -> Result<Self> {
        check_replaceable(path)?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
            && fs::symlink_metadata(dir).is_err()
        {
            create_private_dirs(dir)?;
        }
        let tmp = temp_name(path, "tmp");
        let mut opts = fs::OpenOptions::new();
        opts.write(true).create_new(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            opts.mode(0o600);
        }
        register(&tmp);
        let f = match opts.open(&tmp) {
            Ok(f) => f,
            Err(e) => {
                unregister(&tmp);
                let dir = path.parent().unwrap_or(Path::new("."));
                return Err(if e.kind() == io::ErrorKind::NotFound {
                    Error::Missing {
                        what: "directory",
                        path: dir.to_path_buf(),
                    }
                } else {
                    Error::io("creating a file in", dir, e)
                });
            }
        };
        Ok(Self {
            path: path.to_path_buf(),
            tmp,
            file: Some(io::BufWriter::with_capacity(1 << 20, f)),
        })
    }

    /// Flushes, syncs and renames the file into place, then syncs the
    /// directory.
    pub fn commit(mut self) -> Result<()> {
        let result = (|| -> io::Result<()> {
            if let Some(w) = self.file.take() {
                let f = w.into_inner().map_err(io::IntoInnerError::into_error)?;
                f.sync_all()?;
            }
            fs::rename(&self.tmp, &self.path)
        })();
        if let Err(e) = result {
            let _ = fs::remove_file(&self.tmp);
            unregister(&self.tmp);
            return Err(Error::io("writing", &self.path, e));
        }
        unregister(&self.tmp);
        sync_dir(&self.path);
        Ok(())
    }
}

/// Syncs the directory holding `path` (durability of a rename); not every
/// platform can open a directory, so failure is ignored.
pub(crate) fn sync_dir(path: &Path) {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match &mut self.file {
            Some(f) => f.write(buf),
            None => Err(io::Error::other("file already committed")),
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        match &mut self.file {
            Some(f) => f.flush(),
            None => Ok(()),
        }
    }
}

impl io::Seek for AtomicFile {
    fn seek(&mut self, pos: io::SeekFrom) -> io::Result<u64> {
        match &mut self.file {
            Some(f) => f.seek(pos),
            None => Err(io::Error::other("file already committed")),
        }
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            let _ = fs::remove_file(&self.tmp);
            unregister(&self.tmp);
        }
    }
}

/// A staging path beside `path` for a writer that renames on its own (the
/// volume format's writer): registered for removal on a signal, removed on
/// drop unless [`Staged::commit`] renamed it into place.
#[derive(Debug)]
pub(crate) struct Staged {
    pub(crate) staging: PathBuf,
    /// The format writer's own temporary file for `staging`.
    partial: PathBuf,
    done: bool,
}

impl Staged {
    pub(crate) fn new(path: &Path) -> Result<Self> {
        check_replaceable(path)?;
        let staging = temp_name(path, "staging");
        let partial = crypt3d_format::temp_path_for(&staging);
        register(&staging);
        register(&partial);
        Ok(Self {
            staging,
            partial,
            done: false,
        })
    }

    /// Renames the finished staging file to `path` and syncs the directory.
    pub(crate) fn commit(mut self, path: &Path) -> Result<()> {
        check_replaceable(path)?;
        fs::rename(&self.staging, path).map_err(|e| Error::io("writing", path, e))?;
        self.done = true;
        sync_dir(path);
        Ok(())
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if !self.done {
            let _ = fs::remove_file(&self.staging);
        }
        let _ = fs::remove_file(&self.partial);
        unregister(&self.staging);
        unregister(&self.partial);
    }
}

/// An exclusive lock on a party's directory (its `.lock` file), held until
/// dropped: every read-modify-write of a party's state (key store, opacity
/// keys, policies, volume catalogue, render records) runs under it, so
/// concurrent commands serialise instead of losing updates.
#[derive(Debug)]
pub struct DirLock {
    _file: fs::File,
}

impl DirLock {
    /// Blocks until this process holds `dir`'s lock. `dir` must exist.
    pub fn exclusive(dir: &Path) -> Result<Self> {
        let path = dir.join(".lock");
        let mut opts = fs::OpenOptions::new();
        opts.read(true).write(true).create(true).truncate(false);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            opts.mode(0o600);
        }
        let file = opts.open(&path).map_err(|e| {
            if e.kind() == io::ErrorKind::NotFound {
                Error::Missing {
                    what: "directory",
                    path: dir.to_path_buf(),
                }
            } else {
                Error::io("locking", &path, e)
            }
        })?;
        file.lock().map_err(|e| Error::io("locking", &path, e))?;
        Ok(Self { _file: file })
    }

    /// [`DirLock::exclusive`] on a party's directory, created owner-only
    /// first if it does not exist yet.
    ///
    /// What stopped processes left there is removed once the lock is held
    /// ([`remove_leftovers`]).
    pub fn party(dir: &Path) -> Result<Self> {
        ensure_private_dir(dir)?;
        let lock = Self::exclusive(dir)?;
        remove_leftovers(dir);
        Ok(lock)
    }
}

/// A server's hold on its party's directory for as long as it runs (its
/// `.server.lock` file, locked without waiting): a second server on the
/// same directory is refused instead of cleaning up under the first.
/// Separate from [`DirLock`], which a running server itself takes around
/// each change of its state.
#[derive(Debug)]
pub struct ServerLock {
    _file: fs::File,
}

impl ServerLock {
    /// Takes `dir`'s server lock for `party` ("public cloud"), or fails at
    /// once with [`Error::DirectoryInUse`] if another process holds it;
    /// then removes what stopped processes left in `dir`
    /// ([`remove_leftovers`]).
    pub fn acquire(dir: &Path, party: &'static str) -> Result<Self> {
        ensure_private_dir(dir)?;
        let lock = Self::at(&dir.join(".server.lock"), dir, party)?;
        remove_leftovers(dir);
        Ok(lock)
    }

    /// The lock file `path` guarding `what` (a directory, or a database
    /// file outside one), for `party`.
    pub fn at(path: &Path, what: &Path, party: &'static str) -> Result<Self> {
        let mut opts = fs::OpenOptions::new();
        opts.read(true).write(true).create(true).truncate(false);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            opts.mode(0o600);
        }
        let mut file = opts.open(path).map_err(|e| Error::io("locking", path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = io::Read::read_to_string(&mut file, &mut text);
                return Err(Error::DirectoryInUse {
                    dir: what.to_path_buf(),
                    party,
                    pid: text.trim().parse().ok(),
                });
            }
            Err(fs::TryLockError::Error(e)) => return Err(Error::io("locking", path, e)),
        }
        // Which process holds it, for the next one's message.
        let _ = file.set_len(0);
        let _ = file.write_all(format!("{}\n", std::process::id()).as_bytes());
        Ok(Self { _file: file })
    }
}

/// The process that made temporary file `name` (one of this crate's
/// `.NAME.PID-K.TAG` or the format writer's `.NAME.PID.partial`), if the
/// name is one.
fn temporary_owner(name: &str) -> Option<u32> {
    let rest = name.strip_prefix('.')?;
    let (stem, tag) = rest.rsplit_once('.')?;
    let (_, id) = stem.rsplit_once('.')?;
    match tag {
        "partial" => id.parse().ok(),
        "tmp" | "staging" | "init" => {
            let (pid, k) = id.split_once('-')?;
            k.parse::<u64>().ok()?;
            pid.parse().ok()
        }
        _ => None,
    }
}

/// Whether process `pid` is running (where that can be told: elsewhere
/// than Linux every process counts as running, and nothing is removed).
fn process_alive(pid: u32) -> bool {
    if cfg!(target_os = "linux") {
        pid == std::process::id() || Path::new("/proc").join(pid.to_string()).exists()
    } else {
        true
    }
}

/// Removes the temporary files and directories that processes no longer
/// running left in `dir` and its folders (a write cut by SIGKILL leaves its
/// staging file): those of a running process, this one included, stay.
/// Returns how many were removed.
pub fn remove_leftovers(dir: &Path) -> usize {
    let mut removed = 0;
    let mut dirs = vec![dir.to_path_buf()];
    if let Ok(rd) = fs::read_dir(dir) {
        dirs.extend(
            rd.flatten()
                .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
                .map(|e| e.path()),
        );
    }
    for d in dirs {
        let Ok(rd) = fs::read_dir(&d) else { continue };
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let Some(pid) = temporary_owner(&name) else {
                continue;
            };
            if process_alive(pid) {
                continue;
            }
            let gone = match e.file_type() {
                Ok(t) if t.is_dir() => fs::remove_dir_all(e.path()).is_ok(),
                Ok(_) => fs::remove_file(e.path()).is_ok(),
                Err(_) => false,
            };
            removed += usize::from(gone);
        }
    }
    removed
}

/// A directory built under a temporary name and renamed into place when
/// complete (`kma init`): a failure or a signal leaves nothing behind.
#[derive(Debug)]
pub(crate) struct StagedDir {
    pub(crate) tmp: PathBuf,
    done: bool,
}

impl StagedDir {
    pub(crate) fn new(dir: &Path) -> Result<Self> {
        let tmp = temp_name(dir, "init");
        register(&tmp);
        let mut b = fs::DirBuilder::new();
        #[cfg(unix)]
        {
            use std::os::unix::fs::DirBuilderExt;
            b.mode(0o700);
        }
        if let Err(e) = b.create(&tmp) {
            unregister(&tmp);
            return Err(Error::io("creating", &tmp, e));
        }
        Ok(Self { tmp, done: false })
    }

    /// Renames the directory into place: `dir` must not exist, or be empty.
    pub(crate) fn commit(mut self, dir: &Path) -> Result<()> {
        if fs::symlink_metadata(dir).is_ok() {
            // An empty directory is replaced; anything else is refused.
            let empty = fs::read_dir(dir)
                .map(|mut d| d.next().is_none())
                .unwrap_or(false);
            if !empty {
                return Err(Error::AlreadyInitialised {
                    dir: dir.to_path_buf(),
                });
            }
            fs::remove_dir(dir).map_err(|e| Error::io("replacing", dir, e))?;
        }
        fs::rename(&self.tmp, dir).map_err(|e| Error::io("creating", dir, e))?;
        self.done = true;
        unregister(&self.tmp);
        sync_dir(dir);
        Ok(())
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if !self.done {
            let _ = fs::remove_dir_all(&self.tmp);
            unregister(&self.tmp);
        }
    }
}

/// Bytes free to an unprivileged writer on the file system holding `dir`
/// (its nearest existing ancestor, for a directory not yet made).
pub fn available_bytes(dir: &Path) -> Result<u64> {
    let mut d = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    while fs::symlink_metadata(d).is_err() {
        match d.parent() {
            Some(p) if !p.as_os_str().is_empty() => d = p,
            _ => {
                d = Path::new(".");
                break;
            }
        }
    }
    let st = nix::sys::statvfs::statvfs(d)
        .map_err(|e| Error::io("checking free space of", d, io::Error::from(e)))?;
    #[allow(clippy::useless_conversion)] // the field types differ by platform
    Ok(u64::from(st.blocks_available()).saturating_mul(u64::from(st.fragment_size())))
}

/// Refuses, before any work, to write `need` bytes of `what` into `dir`
/// when its file system has less free (with 1 % and 16 MiB to spare).
pub fn check_space(dir: &Path, what: &'static str, need: u64) -> Result<()> {
    let available = available_bytes(dir)?;
    let want = need.saturating_add(need / 100).saturating_add(16 << 20);
    if available < want {
        return Err(Error::NoSpace {
            dir: dir.to_path_buf(),
            what,
            need,
            available,
        });
    }
    Ok(())
}

#[cfg(test)]
mod space_tests {
    use super::*;

    #[test]
    fn free_space_is_measured_and_checked() {
        let dir = tempfile::tempdir().unwrap();
        let free = available_bytes(dir.path()).unwrap();
        assert!(free > 0);
        // A directory not made yet is measured at its nearest ancestor.
        assert_eq!(
            available_bytes(&dir.path().join("a/b/c")).unwrap() / (1 << 30),
            free / (1 << 30)
        );
        check_space(dir.path(), "a small file", 1).unwrap();
        let err = check_space(dir.path(), "a huge file", free.saturating_add(1 << 40)).unwrap_err();
        assert!(matches!(err, Error::NoSpace { .. }), "{err}");
        let msg = err.to_string();
        assert!(msg.starts_with("a huge file needs "), "{msg}");
        assert!(
            msg.contains("free; free some space or write elsewhere"),
            "{msg}"
        );
    }
}
