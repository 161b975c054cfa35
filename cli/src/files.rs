//! The cli's own files: typed containers for params, keys, stores and
//! messages; owner-only secret files; memory-mapped volume files.

use std::{
    fs,
    io::{self, Write},
    path::{Path, PathBuf},
};

use anyhow::{Context, Result, bail};
use serde::{Serialize, de::DeserializeOwned};

/// What a container holds, and whether it is secret.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Public params of both instances.
    Params,
    /// The KMA's master secrets.
    MasterSecret,
    /// A user's user-side keys (both instances).
    UserKeys,
    /// The public cloud's key store.
    KeyStore,
    /// The private cloud's opacity keys.
    OpacityKeys,
    /// A volume's access policy.
    Policy,
    /// An image user's pending request (holds the permutation seed).
    Pending,
    /// The colour instance's master public key, at the private cloud.
    ColourPublicKey,
    /// The public cloud's record of a per-pixel render awaiting its
    /// pixels' pre-decryption (holds the request, permutation seed included).
    RenderRecord,
}

impl Kind {
    fn code(self) -> u8 {
        match self {
            Kind::Params => 1,
            Kind::MasterSecret => 2,
            Kind::UserKeys => 3,
            Kind::KeyStore => 4,
            Kind::OpacityKeys => 5,
            Kind::Policy => 6,
            Kind::Pending => 7,
            Kind::ColourPublicKey => 8,
            Kind::RenderRecord => 9,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Kind::Params => "public params",
            Kind::MasterSecret => "master secret",
            Kind::UserKeys => "user keys",
            Kind::KeyStore => "key store",
            Kind::OpacityKeys => "opacity keys",
            Kind::Policy => "access policy",
            Kind::Pending => "pending request",
            Kind::ColourPublicKey => "colour public key",
            Kind::RenderRecord => "render record",
        }
    }

    /// Whether files of this kind hold secrets (owner-only, checked on read).
    pub fn secret(self) -> bool {
        matches!(
            self,
            Kind::MasterSecret
                | Kind::UserKeys
                | Kind::KeyStore
                | Kind::OpacityKeys
                | Kind::Pending
                | Kind::RenderRecord
        )
    }
}

const MAGIC: &[u8; 6] = b"3DCKEY";
const VERSION: u16 = 1;
/// Largest container accepted (key stores of many users stay far below).
const MAX_CONTAINER: u64 = 256 << 20;

/// Writes `bytes` to `path` atomically (temporary file, fsync, rename);
/// owner-only (0600) when `secret`.
pub fn write_atomic(path: &Path, bytes: &[u8], secret: bool) -> Result<()> {
    let mut f = AtomicFile::create(path, secret)?;
    f.write_all(bytes)
        .with_context(|| format!("writing {}", path.display()))?;
    f.commit()
}

/// A file written under a temporary name and renamed into place only when
/// complete ([`AtomicFile::commit`]: flush, fsync, rename); dropped
/// uncommitted, the temporary file is removed. Buffered.
pub struct AtomicFile {
    path: PathBuf,
    tmp: PathBuf,
    file: Option<io::BufWriter<fs::File>>,
}

impl AtomicFile {
    /// Creates the temporary file for `path` (0600 when `secret`, else
    /// 0644), creating the parent directory if needed.
    pub fn create(path: &Path, secret: bool) -> Result<Self> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let tmp = crypt3d_format::temp_path_for(path);
        let mut opts = fs::OpenOptions::new();
        opts.write(true).create(true).truncate(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            opts.mode(if secret { 0o600 } else { 0o644 });
        }
        let f = opts
            .open(&tmp)
            .with_context(|| format!("creating {}", tmp.display()))?;
        #[cfg(unix)]
        if secret {
            use std::os::unix::fs::PermissionsExt;
            f.set_permissions(fs::Permissions::from_mode(0o600))?;
        }
        Ok(Self {
            path: path.to_path_buf(),
            tmp,
            file: Some(io::BufWriter::with_capacity(1 << 20, f)),
        })
    }

    /// Flushes, syncs and renames the file into place.
    pub fn commit(mut self) -> Result<()> {
        let result = (|| -> io::Result<()> {
            if let Some(w) = self.file.take() {
                let f = w.into_inner().map_err(io::IntoInnerError::into_error)?;
                f.sync_all()?;
            }
            fs::rename(&self.tmp, &self.path)
        })();
        result.with_context(|| format!("writing {}", self.path.display()))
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
        }
    }
}

/// Refuses a secret file that group or others can read.
pub fn check_owner_only(path: &Path) -> Result<()> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = fs::metadata(path)
            .with_context(|| format!("reading {}", path.display()))?
            .permissions()
            .mode();
        if mode & 0o077 != 0 {
            bail!(
                "secret key file {} is accessible by other users (mode {:o}); \
                 restrict it with `chmod 600 {}` and try again",
                path.display(),
                mode & 0o777,
                path.display()
            );
        }
    }
    Ok(())
}

/// Writes a typed container: `3DCKEY ‖ version u16 ‖ kind u8 ‖ modulus_bits u16 ‖ postcard`.
pub fn save<T: Serialize>(path: &Path, kind: Kind, modulus_bits: u32, value: &T) -> Result<()> {
    let mut out = Vec::new();
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.push(kind.code());
    out.extend_from_slice(&(modulus_bits as u16).to_le_bytes());
    postcard::to_io(value, &mut out).context("encoding")?;
    let r = write_atomic(path, &out, kind.secret());
    zeroize::Zeroize::zeroize(&mut out);
    r
}

/// Reads the modulus size of a container without decoding it.
pub fn peek_bits(path: &Path, kind: Kind) -> Result<u32> {
    let bytes = read_container(path, kind)?;
    Ok(u32::from(u16::from_le_bytes([bytes[9], bytes[10]])))
}

fn read_container(path: &Path, kind: Kind) -> Result<Vec<u8>> {
    if kind.secret() {
        check_owner_only(path)?;
    }
    let len = fs::metadata(path)
        .with_context(|| format!("{} {} not found", kind.name(), path.display()))?
        .len();
    if len > MAX_CONTAINER {
        bail!(
            "{} is too large to be a {} file",
            path.display(),
            kind.name()
        );
    }
    let bytes = fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    if bytes.len() < 11 || &bytes[..6] != MAGIC {
        bail!("{} is not a 3dcrypt {} file", path.display(), kind.name());
    }
    let version = u16::from_le_bytes([bytes[6], bytes[7]]);
    if version != VERSION {
        bail!("{}: unsupported file version {version}", path.display());
    }
    if bytes[8] != kind.code() {
        bail!(
            "{} is not a {} file (wrong kind)",
            path.display(),
            kind.name()
        );
    }
    Ok(bytes)
}

/// Reads a typed container, checking kind, version, modulus size and, for
/// secrets, owner-only permissions.
pub fn load<T: DeserializeOwned>(path: &Path, kind: Kind, modulus_bits: u32) -> Result<T> {
    let mut bytes = read_container(path, kind)?;
    let bits = u32::from(u16::from_le_bytes([bytes[9], bytes[10]]));
    if bits != modulus_bits {
        bail!(
            "{} holds {bits}-bit keys, but {modulus_bits}-bit ones are needed: wrong key for this volume",
            path.display()
        );
    }
    let value = postcard::from_bytes(&bytes[11..]).with_context(|| {
        format!(
            "{} is corrupted ({} could not be decoded)",
            path.display(),
            kind.name()
        )
    });
    zeroize::Zeroize::zeroize(&mut bytes);
    value
}

/// A read-only memory map of a volume file.
pub struct Mapped {
    map: memmap2::Mmap,
}

impl Mapped {
    /// Maps `path` read-only.
    pub fn open(path: &Path) -> Result<Self> {
        let f = fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
        // SAFETY: the map is read-only and private to this process. The
        // project's files are written to a temporary name and renamed into
        // place, never modified in place, so the mapped bytes do not change
        // underneath us unless another program truncates the file on
        // purpose; the format's parser checks lengths before every access.
        #[allow(unsafe_code)]
        let map = unsafe { memmap2::Mmap::map(&f) }
            .with_context(|| format!("mapping {}", path.display()))?;
        Ok(Self { map })
    }

    /// The file's bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.map
    }

    /// Tells the kernel that reads will be scattered (no read-ahead around
    /// each fault), as the public cloud's ray casting reads records.
    pub fn expect_random_access(&self) {
        // Advice only: on failure the kernel just keeps its default.
        let _ = self.map.advise(memmap2::Advice::Random);
    }

    /// Drops the mapped pages from this process's memory (they stay in the
    /// page cache; later reads fault them back in). Long passes over large
    /// volumes call this between batches so that resident memory stays
    /// bounded by a batch's pages rather than growing to the file's size.
    pub fn release(&self) {
        // SAFETY: MADV_DONTNEED on a read-only mapping of a file only
        // discards page-table entries: a later access reads the same file
        // contents again (nothing was written through this mapping), so the
        // bytes behind existing slices do not change. Failure is harmless
        // (the pages simply stay resident), so the result is ignored.
        #[allow(unsafe_code)]
        let _ = unsafe {
            self.map
                .unchecked_advise(memmap2::UncheckedAdvice::DontNeed)
        };
    }
}
