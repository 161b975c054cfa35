//! One cloud's object store: a directory, or an S3 bucket, through the
//! `object_store` crate. Volumes are read by byte range into a worker's
//! bounded cache; pieces of renders are small objects under `jobs/ID/`.

use std::{
    collections::HashMap,
    ops::Range,
    path::{Path, PathBuf},
    sync::Arc,
    time::Instant,
};

use futures_util::TryStreamExt as _;
use object_store::{
    ObjectStore, ObjectStoreExt as _, PutPayload, WriteMultipart, aws::AmazonS3Builder,
    local::LocalFileSystem, path::Path as Key, prefix::PrefixStore,
};

use crate::{Error, Result};

/// Bytes read per ranged request when a volume is fetched, and written per
/// part when one is uploaded.
pub const PART_BYTES: u64 = 16 << 20;

/// One cloud's object store.
#[derive(Clone)]
pub struct Store {
    inner: Arc<dyn ObjectStore>,
    url: String,
    /// The directory of a local store.
    root: Option<PathBuf>,
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store").field("url", &self.url).finish()
    }
}

/// What a stored object is: its size and version (the store's entity
/// tag), so that a cached copy is known to be the current one.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ObjectVersion {
    /// Bytes.
    pub size: u64,
    /// The store's entity tag, where it gives one.
    pub e_tag: Option<String>,
}

impl Store {
    /// Opens the store a URL names: `s3://BUCKET[/PREFIX]` (credentials,
    /// region and endpoint from the usual `AWS_*` environment variables:
    /// `AWS_ENDPOINT` and `AWS_ALLOW_HTTP=true` for a server on loopback),
    /// or `file:///DIR` or a plain directory path (made if missing).
    pub fn open(url: &str) -> Result<Self> {
        if let Some(rest) = url.strip_prefix("s3://") {
            let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
            if bucket.is_empty() {
                return Err(Error::StoreUrl(format!("{url}: no bucket named")));
            }
            let s3 = AmazonS3Builder::from_env()
                .with_bucket_name(bucket)
                .build()
                .map_err(|e| Error::StoreUrl(format!("{url}: {e}")))?;
            let inner: Arc<dyn ObjectStore> = if prefix.trim_matches('/').is_empty() {
                Arc::new(s3)
            } else {
                Arc::new(PrefixStore::new(s3, prefix.trim_matches('/')))
            };
            return Ok(Self {
                inner,
                url: url.into(),
                root: None,
            });
        }
        if url.contains("://") && !url.starts_with("file://") {
            return Err(Error::StoreUrl(format!(
                "{url}: an object store is s3://BUCKET[/PREFIX], file:///DIR or a directory"
            )));
        }
        let dir = PathBuf::from(url.strip_prefix("file://").unwrap_or(url));
        std::fs::create_dir_all(&dir)
            .map_err(|e| Error::StoreUrl(format!("{}: {e}", dir.display())))?;
        let fs = LocalFileSystem::new_with_prefix(&dir)
            .map_err(|e| Error::StoreUrl(format!("{}: {e}", dir.display())))?;
        Ok(Self {
            inner: Arc::new(fs),
            url: url.into(),
            root: Some(dir),
        })
    }

    /// The URL it was opened from.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// The directory of a local store (`None` for S3).
    pub fn local_root(&self) -> Option<&Path> {
        self.root.as_deref()
    }

    fn key(key: &str) -> Result<Key> {
        Key::parse(key).map_err(|e| Error::Store {
            what: format!("naming {key}"),
            reason: e.to_string(),
        })
    }

    fn failed(what: String) -> impl FnOnce(object_store::Error) -> Error {
        move |e| match e {
            object_store::Error::NotFound { .. } => Error::Store {
                what,
                reason: "no such object".into(),
            },
            e => Error::Store {
                what,
                reason: one_line(&e.to_string()),
            },
        }
    }

    /// Stores `bytes` at `key`, whole (a reader sees the old object or
    /// the new one, never part of it).
    pub async fn put(&self, key: &str, bytes: Vec<u8>) -> Result<()> {
        self.inner
            .put(&Self::key(key)?, PutPayload::from(bytes))
            .await
            .map_err(Self::failed(format!("writing {key}")))?;
        Ok(())
    }

    /// Uploads the file at `path` to `key` in parts of [`PART_BYTES`]
    /// (never more than a few parts in memory).
    pub async fn put_file(&self, key: &str, path: &Path) -> Result<()> {
        use tokio::io::AsyncReadExt as _;
        let what = || format!("uploading {} to {key}", path.display());
        let mut f = tokio::fs::File::open(path)
            .await
            .map_err(|e| Error::Store {
                what: what(),
                reason: e.to_string(),
            })?;
        let upload = self
            .inner
            .put_multipart(&Self::key(key)?)
            .await
            .map_err(Self::failed(what()))?;
        let mut w = WriteMultipart::new_with_chunk_size(upload, PART_BYTES as usize);
        let mut buf = vec![0u8; 1 << 20];
        loop {
            let n = match f.read(&mut buf).await {
                Ok(0) => break,
                Ok(n) => n,
                Err(e) => {
                    w.abort().await.ok();
                    return Err(Error::Store {
                        what: what(),
                        reason: e.to_string(),
                    });
                }
            };
            w.wait_for_capacity(4).await.map_err(Self::failed(what()))?;
            w.write(&buf[..n]);
        }
        w.finish().await.map_err(Self::failed(what()))?;
        Ok(())
    }

    /// The size and version of the object at `key`, or `None` if there is
    /// none.
    pub async fn version(&self, key: &str) -> Result<Option<ObjectVersion>> {
        match self.inner.head(&Self::key(key)?).await {
            Ok(m) => Ok(Some(ObjectVersion {
                size: m.size,
                e_tag: m.e_tag,
            })),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(Self::failed(format!("looking up {key}"))(e)),
        }
    }

    /// The object at `key`, refused before it is read if it is larger
    /// than `max` bytes.
    pub async fn get(&self, key: &str, max: u64) -> Result<Vec<u8>> {
        let r = self
            .inner
            .get(&Self::key(key)?)
            .await
            .map_err(Self::failed(format!("reading {key}")))?;
        if r.meta.size > max {
            return Err(Error::TooLarge {
                what: format!("object {key}"),
                bytes: r.meta.size,
                limit: max,
            });
        }
        let b = r
            .bytes()
            .await
            .map_err(Self::failed(format!("reading {key}")))?;
        Ok(b.to_vec())
    }

    /// Bytes `range` of the object at `key`.
    pub async fn get_range(&self, key: &str, range: Range<u64>) -> Result<Vec<u8>> {
        let b = self
            .inner
            .get_range(&Self::key(key)?, range.clone())
            .await
            .map_err(Self::failed(format!(
                "reading bytes {}..{} of {key}",
                range.start, range.end
            )))?;
        if b.len() as u64 != range.end - range.start {
            return Err(Error::Store {
                what: format!("reading bytes {}..{} of {key}", range.start, range.end),
                reason: format!("{} bytes came back", b.len()),
            });
        }
        Ok(b.to_vec())
    }

    /// Deletes every object under `prefix` (a job's pieces once it ends).
    pub async fn delete_under(&self, prefix: &str) -> Result<()> {
        let p = Self::key(prefix)?;
        let what = || format!("deleting {prefix}");
        let keys: Vec<_> = self
            .inner
            .list(Some(&p))
            .map_ok(|m| m.location)
            .try_collect()
            .await
            .map_err(Self::failed(what()))?;
        for k in keys {
            match self.inner.delete(&k).await {
                Ok(()) | Err(object_store::Error::NotFound { .. }) => {}
                Err(e) => return Err(Self::failed(what())(e)),
            }
        }
        // A directory store keeps the emptied directories otherwise.
        if let Some(root) = &self.root {
            let _ = std::fs::remove_dir_all(root.join(prefix));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cache_removes_only_its_own_copies_and_keeps_its_bound() {
        let tmp = tempfile::tempdir().unwrap_or_else(|e| unreachable!("{e}"));
        let d = tmp.path();
        for f in [
            "0123456789abcdef.3dcv",
            "fedcba9876543210.part",
            "notes.txt",
            "0123.3dcv",
        ] {
            std::fs::write(d.join(f), b"x").unwrap_or_else(|e| unreachable!("{e}"));
        }
        let c = VolumeCache::new(d, 10).unwrap_or_else(|e| unreachable!("{e}"));
        let mut left: Vec<String> = std::fs::read_dir(d)
            .unwrap_or_else(|e| unreachable!("{e}"))
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, ["0123.3dcv", "notes.txt"]);
        assert_eq!(c.bytes(), 0);
    }

    #[tokio::test]
    async fn a_volume_over_the_bound_is_refused_and_the_oldest_copy_goes_first() {
        let tmp = tempfile::tempdir().unwrap_or_else(|e| unreachable!("{e}"));
        let store = Store::open(tmp.path().join("s").to_str().unwrap_or_default())
            .unwrap_or_else(|e| unreachable!("{e}"));
        for (k, n) in [
            ("volumes/a", 4),
            ("volumes/b", 4),
            ("volumes/c", 4),
            ("volumes/big", 11),
        ] {
            store
                .put(k, vec![7; n])
                .await
                .unwrap_or_else(|e| unreachable!("{e}"));
        }
        let mut c =
            VolumeCache::new(&tmp.path().join("c"), 10).unwrap_or_else(|e| unreachable!("{e}"));
        let v = |n| ObjectVersion {
            size: n,
            e_tag: None,
        };
        let big = c.get(&store, "volumes/big", &v(11)).await;
        assert!(matches!(big, Err(Error::TooLarge { .. })));
        let (a, _) = c
            .get(&store, "volumes/a", &v(4))
            .await
            .unwrap_or_else(|e| unreachable!("{e}"));
        assert_eq!(std::fs::read(&a).unwrap_or_default(), vec![7; 4]);
        c.get(&store, "volumes/b", &v(4))
            .await
            .unwrap_or_else(|e| unreachable!("{e}"));
        // a used again: b is now the least recently used, and goes for c.
        c.get(&store, "volumes/a", &v(4))
            .await
            .unwrap_or_else(|e| unreachable!("{e}"));
        c.get(&store, "volumes/c", &v(4))
            .await
            .unwrap_or_else(|e| unreachable!("{e}"));
        assert_eq!(c.bytes(), 8);
        assert!(a.exists());
        assert!(c.entries.contains_key("volumes/a") && !c.entries.contains_key("volumes/b"));
        // A version the object does not have is refused, not taken.
        assert!(c.get(&store, "volumes/a", &v(5)).await.is_err());
    }
}

/// The first line of an error's text (the crate's messages may carry a
/// response body).
fn one_line(s: &str) -> String {
    s.lines().next().unwrap_or_default().to_string()
}

/// A worker's copies of the volumes it renders, in a directory of its own,
/// within a byte bound: the least recently used copy goes first. A copy is
/// fetched by ranged reads of [`PART_BYTES`] into a temporary file, then
/// renamed into place, and is used only while its object has the version
/// it was fetched at.
#[derive(Debug)]
pub struct VolumeCache {
    dir: PathBuf,
    max_bytes: u64,
    entries: HashMap<String, Cached>,
}

#[derive(Debug)]
struct Cached {
    file: PathBuf,
    version: ObjectVersion,
    verified: bool,
    used: Instant,
}

impl VolumeCache {
    /// A cache in `dir` (made if missing; copies an earlier run left there
    /// are removed, and nothing else) holding at most `max_bytes`.
    pub fn new(dir: &Path, max_bytes: u64) -> Result<Self> {
        let io = |e: std::io::Error| Error::Io(format!("{}: {e}", dir.display()));
        std::fs::create_dir_all(dir).map_err(io)?;
        for e in std::fs::read_dir(dir).map_err(io)? {
            let e = e.map_err(io)?;
            if e.file_type().map_err(io)?.is_file() && is_copy_name(&e.file_name()) {
                std::fs::remove_file(e.path()).map_err(io)?;
            }
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            max_bytes,
            entries: HashMap::new(),
        })
    }

    /// Bytes held now.
    pub fn bytes(&self) -> u64 {
        self.entries.values().map(|c| c.version.size).sum()
    }

    /// A local copy of the object `key` at `version`, fetched if there is
    /// none, and whether that copy was verified already
    /// ([`VolumeCache::mark_verified`]).
    pub async fn get(
        &mut self,
        store: &Store,
        key: &str,
        version: &ObjectVersion,
    ) -> Result<(PathBuf, bool)> {
        if let Some(c) = self.entries.get_mut(key)
            && &c.version == version
        {
            c.used = Instant::now();
            return Ok((c.file.clone(), c.verified));
        }
        self.forget(key);
        if version.size > self.max_bytes {
            return Err(Error::TooLarge {
                what: format!("volume {key} for this worker's cache"),
                bytes: version.size,
                limit: self.max_bytes,
            });
        }
        while self.bytes() + version.size > self.max_bytes {
            let Some(oldest) = self
                .entries
                .iter()
                .min_by_key(|(_, c)| c.used)
                .map(|(k, _)| k.clone())
            else {
                break;
            };
            self.forget(&oldest);
        }
        let file = self.dir.join(format!("{:016x}.3dcv", fnv(key)));
        fetch(store, key, version, &file).await?;
        self.entries.insert(
            key.to_string(),
            Cached {
                file: file.clone(),
                version: version.clone(),
                verified: false,
                used: Instant::now(),
            },
        );
        Ok((file, false))
    }

    /// Records that the copy of `key` passed its checksums.
    pub fn mark_verified(&mut self, key: &str) {
        if let Some(c) = self.entries.get_mut(key) {
            c.verified = true;
        }
    }

    /// Drops the copy of `key` (after it failed: the next task fetches it
    /// again).
    pub fn forget(&mut self, key: &str) {
        if let Some(c) = self.entries.remove(key) {
            let _ = std::fs::remove_file(&c.file);
        }
    }
}

/// The object `key` at `version`, read by ranges into `file`.
async fn fetch(store: &Store, key: &str, version: &ObjectVersion, file: &Path) -> Result<()> {
    use tokio::io::AsyncWriteExt as _;
    let tmp = file.with_extension("part");
    let io = |e: std::io::Error| Error::Io(format!("{}: {e}", tmp.display()));
    let mut out = tokio::fs::File::create(&tmp).await.map_err(io)?;
    let mut at = 0u64;
    while at < version.size {
        let end = (at + PART_BYTES).min(version.size);
        let part = store.get_range(key, at..end).await;
        let part = match part {
            Ok(p) => p,
            Err(e) => {
                drop(out);
                let _ = std::fs::remove_file(&tmp);
                return Err(e);
            }
        };
        out.write_all(&part).await.map_err(io)?;
        at = end;
    }
    out.flush().await.map_err(io)?;
    out.sync_all().await.map_err(io)?;
    drop(out);
    tokio::fs::rename(&tmp, file).await.map_err(io)?;
    Ok(())
}

/// Whether `name` is one this cache gives its copies: 16 hex digits, then
/// `.3dcv` (or `.part` while it is fetched).
fn is_copy_name(name: &std::ffi::OsStr) -> bool {
    let Some(n) = name.to_str() else { return false };
    let (stem, ext) = n.split_once('.').unwrap_or((n, ""));
    stem.len() == 16
        && stem.bytes().all(|b| b.is_ascii_hexdigit())
        && matches!(ext, "3dcv" | "part")
}

/// FNV-1a of a key: a file name for its copy that names nothing.
fn fnv(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}
