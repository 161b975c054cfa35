//! Zero-copy reading over `&[u8]` (a buffer or a memory map).

use crate::{Error, Geometry, Header, Limits, Preamble, Result, parse_header};

/// A parsed, length-checked volume file borrowed from a byte slice.
///
/// `parse` checks the preamble, header, header checksum and exact file
/// length; chunk checksums are checked by [`VolumeView::verify`] (one pass
/// over the payload) and, for the chunk touched, by
/// [`VolumeView::checked_chunk`]. Record access is offset arithmetic.
#[derive(Debug, Clone)]
pub struct VolumeView<'a> {
    bytes: &'a [u8],
    preamble: Preamble,
    header: Header,
    geometry: Geometry,
}

impl<'a> VolumeView<'a> {
    /// Parses a whole file.
    pub fn parse(bytes: &'a [u8], limits: &Limits) -> Result<Self> {
        if bytes.len() as u64 > limits.max_file_bytes {
            return Err(Error::FileTooLarge {
                size: bytes.len() as u64,
                limit: limits.max_file_bytes,
            });
        }
        let (preamble, header) = parse_header(bytes, limits)?;
        let geometry = Geometry::new(&header, preamble.header_len, limits)?;
        if geometry.file_bytes != bytes.len() as u64 {
            return Err(Error::LengthMismatch {
                expected: geometry.file_bytes,
                found: bytes.len() as u64,
            });
        }
        Ok(Self {
            bytes,
            preamble,
            header,
            geometry,
        })
    }

    /// The header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// The preamble (version, header length).
    pub fn preamble(&self) -> &Preamble {
        &self.preamble
    }

    /// Sizes and offsets.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// The whole file.
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    fn slice(&self, offset: u64, len: u64) -> &'a [u8] {
        // Offsets come from a geometry whose file length equals bytes.len().
        let start = offset as usize;
        &self.bytes[start..start + len as usize]
    }

    /// The record of voxel `index` (x fastest), not yet validated.
    pub fn record(&self, index: u64) -> Result<&'a [u8]> {
        let off = self.geometry.record_offset(index)?;
        Ok(self.slice(off, self.geometry.record_bytes))
    }

    /// The record of voxel `(x, y, z)`.
    pub fn record_at(&self, x: u64, y: u64, z: u64) -> Result<&'a [u8]> {
        self.record(self.geometry.index(x, y, z)?)
    }

    /// The records of chunk `c` and the checksum stored after them.
    pub fn chunk(&self, c: u64) -> Result<(&'a [u8], u32)> {
        if c >= self.geometry.chunks {
            return Err(Error::OutOfBounds {
                index: c.saturating_mul(self.geometry.chunk_voxels),
                voxels: self.geometry.voxels,
            });
        }
        let len = self.geometry.chunk_len(c) * self.geometry.record_bytes;
        let off = self.geometry.chunk_offset(c);
        let data = self.slice(off, len);
        let crc = self.slice(off + len, 4);
        Ok((data, u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]])))
    }

    /// The records of chunk `c`, after checking its checksum.
    pub fn checked_chunk(&self, c: u64) -> Result<&'a [u8]> {
        let (data, stored) = self.chunk(c)?;
        let computed = crc32fast::hash(data);
        if computed != stored {
            return Err(Error::ChunkChecksum {
                chunk: c,
                stored,
                computed,
            });
        }
        Ok(data)
    }

    /// Checks every chunk checksum; `progress(done, total)` is called after
    /// each chunk.
    pub fn verify_with(&self, mut progress: impl FnMut(u64, u64)) -> Result<()> {
        for c in 0..self.geometry.chunks {
            self.checked_chunk(c)?;
            progress(c + 1, self.geometry.chunks);
        }
        Ok(())
    }

    /// Checks every chunk checksum.
    pub fn verify(&self) -> Result<()> {
        self.verify_with(|_, _| {})
    }

    /// Iterates over all records in order, checking each chunk's checksum
    /// before yielding its records.
    pub fn records(&self) -> impl Iterator<Item = Result<&'a [u8]>> + '_ {
        let rb = self.geometry.record_bytes as usize;
        (0..self.geometry.chunks).flat_map(move |c| {
            let items: Box<dyn Iterator<Item = Result<&'a [u8]>>> = match self.checked_chunk(c) {
                Ok(data) => Box::new(data.chunks_exact(rb).map(Ok)),
                Err(e) => Box::new(std::iter::once(Err(e))),
            };
            items
        })
    }
}
