//! Read-only memory maps of volume files: the crate's only `unsafe`.

use std::path::Path;

use crate::{Error, Result, fsio};

/// A read-only memory map of a volume file.
#[derive(Debug)]
pub struct Mapped {
    map: memmap2::Mmap,
}

impl Mapped {
    /// Maps `path` read-only (a regular file only).
    pub fn open(path: &Path) -> Result<Self> {
        let f = fsio::open_regular(path, "volume file")?;
        // SAFETY: the map is read-only and private to this process. The
        // project's files are written to a temporary name and renamed into
        // place, never modified in place, so the mapped bytes do not change
        // underneath us unless another program truncates the file on
        // purpose; the format's parser checks lengths before every access.
        #[allow(unsafe_code)]
        let map = unsafe { memmap2::Mmap::map(&f) }.map_err(|e| Error::io("mapping", path, e))?;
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
