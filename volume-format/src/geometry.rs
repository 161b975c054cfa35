//! Sizes and offsets derived from a header, all with checked arithmetic.

use crate::{CRC_BYTES, Error, Header, Limits, PREAMBLE_BYTES, Result};

/// Where everything is in a file, derived from its header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Geometry {
    /// Voxels: `nx·ny·nz`.
    pub voxels: u64,
    /// Bytes per voxel record.
    pub record_bytes: u64,
    /// Records per full chunk.
    pub chunk_voxels: u64,
    /// Number of chunks: `ceil(voxels / chunk_voxels)`.
    pub chunks: u64,
    /// Offset of the first payload byte.
    pub payload_offset: u64,
    /// Exact file length.
    pub file_bytes: u64,
    /// Voxels along x, y, z.
    pub dims: [u64; 3],
}

fn overflow() -> Error {
    Error::InvalidField {
        field: "dims",
        reason: "sizes overflow 64 bits",
    }
}

impl Geometry {
    /// Computes the geometry of a file with this header and header body
    /// length, checking the voxel and file-size limits.
    ///
    /// `file_bytes = 16 + header_len + 4 + voxels·record_bytes + chunks·4`.
    pub fn new(header: &Header, header_len: u32, limits: &Limits) -> Result<Self> {
        let dims = header.dims.map(u64::from);
        let voxels = dims[0]
            .checked_mul(dims[1])
            .and_then(|v| v.checked_mul(dims[2]))
            .ok_or_else(overflow)?;
        if voxels > limits.max_voxels {
            return Err(Error::TooManyVoxels {
                voxels,
                limit: limits.max_voxels,
            });
        }
        let record_bytes = header.record_bytes() as u64;
        let chunk_voxels = u64::from(header.chunk_voxels);
        if chunk_voxels == 0 {
            return Err(Error::InvalidField {
                field: "chunk_voxels",
                reason: "must be at least 1",
            });
        }
        let chunks = voxels.div_ceil(chunk_voxels);
        let payload_offset = (PREAMBLE_BYTES as u64)
            .checked_add(u64::from(header_len))
            .and_then(|v| v.checked_add(CRC_BYTES as u64))
            .ok_or_else(overflow)?;
        let file_bytes = voxels
            .checked_mul(record_bytes)
            .and_then(|p| {
                chunks
                    .checked_mul(CRC_BYTES as u64)
                    .and_then(|c| p.checked_add(c))
            })
            .and_then(|p| p.checked_add(payload_offset))
            .ok_or_else(overflow)?;
        if file_bytes > limits.max_file_bytes {
            return Err(Error::FileTooLarge {
                size: file_bytes,
                limit: limits.max_file_bytes,
            });
        }
        Ok(Self {
            voxels,
            record_bytes,
            chunk_voxels,
            chunks,
            payload_offset,
            file_bytes,
            dims,
        })
    }

    /// Bytes of one full chunk including its checksum.
    pub fn chunk_stride(&self) -> u64 {
        // Bounded by file_bytes, which did not overflow.
        self.chunk_voxels * self.record_bytes + CRC_BYTES as u64
    }

    /// Records in chunk `c` (the last one may be short).
    pub fn chunk_len(&self, c: u64) -> u64 {
        let start = c * self.chunk_voxels;
        self.chunk_voxels.min(self.voxels.saturating_sub(start))
    }

    /// Offset of the record of voxel `index`.
    pub fn record_offset(&self, index: u64) -> Result<u64> {
        if index >= self.voxels {
            return Err(Error::OutOfBounds {
                index,
                voxels: self.voxels,
            });
        }
        let c = index / self.chunk_voxels;
        let within = index % self.chunk_voxels;
        // All terms are below file_bytes, which fits u64.
        Ok(self.payload_offset + c * self.chunk_stride() + within * self.record_bytes)
    }

    /// Offset of the first record of chunk `c`.
    pub fn chunk_offset(&self, c: u64) -> u64 {
        self.payload_offset + c * self.chunk_stride()
    }

    /// Linear index of voxel `(x, y, z)`, x fastest.
    pub fn index(&self, x: u64, y: u64, z: u64) -> Result<u64> {
        let [nx, ny, nz] = self.dims;
        if x >= nx || y >= ny || z >= nz {
            return Err(Error::OutOfBounds {
                index: x.saturating_add(nx.saturating_mul(y.saturating_add(ny.saturating_mul(z)))),
                voxels: self.voxels,
            });
        }
        Ok(x + nx * (y + ny * z))
    }
}

/// Exact bytes of the volume file that encrypting `dims` voxels in
/// `layout` under `modulus_bits`-bit keys for `owner` with `metadata` will
/// write (chunks of 4096 voxels, as [`crate::Header::for_volume`] makes):
/// for a disk-space check before the work. Unlimited (no [`Limits`] apply).
pub fn volume_file_bytes(
    dims: [u32; 3],
    layout: crate::Layout,
    modulus_bits: u32,
    owner: &str,
    metadata: &[(String, String)],
) -> Result<u64> {
    let k = modulus_bits as usize;
    let header = Header {
        dims,
        spacing: [1.0; 3],
        layout,
        stage: crate::Stage::UserEncrypted,
        owner: owner.into(),
        modulus_bits,
        weight_bits: 8,
        transmittance_bits: 16,
        slot_bits: 64,
        profile: crypt3d_core::Profile::Full,
        max_samples: 1 << 16,
        chunk_voxels: 4096,
        params: [vec![0; k / 8 * 3], vec![0; k / 8 * 3]],
        shared_e1: match layout {
            crate::Layout::SharedE1 => Some([vec![0; k / 4], vec![0; k / 4]]),
            crate::Layout::PerVoxelE1 => None,
        },
        metadata: metadata.to_vec(),
    };
    let hlen = u32::try_from(header.encode_body()?.len()).map_err(|_| overflow())?;
    let unlimited = Limits {
        max_header_bytes: u32::MAX,
        max_voxels: u64::MAX,
        max_file_bytes: u64::MAX,
    };
    Ok(Geometry::new(&header, hlen, &unlimited)?.file_bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Layout, Stage};

    fn header(side: u32, bits: u32, layout: Layout) -> Header {
        Header {
            dims: [side; 3],
            spacing: [1.0; 3],
            layout,
            stage: Stage::UserEncrypted,
            owner: String::new(),
            modulus_bits: bits,
            weight_bits: 8,
            transmittance_bits: 16,
            slot_bits: 64,
            profile: crypt3d_core::Profile::Full,
            max_samples: 1 << 16,
            chunk_voxels: 4096,
            params: [
                vec![0; (bits / 8 * 3) as usize],
                vec![0; (bits / 8 * 3) as usize],
            ],
            shared_e1: match layout {
                Layout::SharedE1 => {
                    Some([vec![0; (bits / 4) as usize], vec![0; (bits / 4) as usize]])
                }
                Layout::PerVoxelE1 => None,
            },
            metadata: Vec::new(),
        }
    }

    /// The sizes FORMAT.md §5 states.
    #[test]
    fn sizes_of_format_md() {
        let limits = Limits {
            max_header_bytes: 1 << 20,
            max_voxels: u64::MAX,
            max_file_bytes: u64::MAX,
        };
        for (side, bits, layout, payload) in [
            (256, 1024, Layout::SharedE1, 8_589_934_592u64),
            (256, 1024, Layout::PerVoxelE1, 17_179_869_184),
            (256, 2048, Layout::SharedE1, 17_179_869_184),
            (256, 2048, Layout::PerVoxelE1, 34_359_738_368),
            (128, 1024, Layout::SharedE1, 1_073_741_824),
        ] {
            let h = header(side, bits, layout);
            let hlen = h.encode_body().unwrap().len() as u32;
            let g = Geometry::new(&h, hlen, &limits).unwrap();
            let n = u64::from(side).pow(3);
            assert_eq!(g.voxels * g.record_bytes, payload);
            assert_eq!(
                g.file_bytes,
                16 + u64::from(hlen) + 4 + payload + n.div_ceil(4096) * 4
            );
        }
    }

    #[test]
    fn file_bytes_before_writing_match_a_written_header() {
        let h = header(7, 1024, Layout::PerVoxelE1);
        let hlen = h.encode_body().unwrap().len() as u32;
        let limits = Limits {
            max_header_bytes: 1 << 20,
            max_voxels: u64::MAX,
            max_file_bytes: u64::MAX,
        };
        let g = Geometry::new(&h, hlen, &limits).unwrap();
        assert_eq!(
            volume_file_bytes([7; 3], Layout::PerVoxelE1, 1024, "", &[]).unwrap(),
            g.file_bytes
        );
        let meta = [("k".to_string(), "v".repeat(100))];
        assert_eq!(
            volume_file_bytes([7; 3], Layout::PerVoxelE1, 1024, "ab", &meta).unwrap(),
            g.file_bytes + 2 + 2 + 1 + 4 + 100
        );
    }

    #[test]
    fn overflowing_dims_are_refused() {
        let mut h = header(1, 1024, Layout::SharedE1);
        h.dims = [u32::MAX; 3];
        let limits = Limits {
            max_header_bytes: 1 << 20,
            max_voxels: u64::MAX,
            max_file_bytes: u64::MAX,
        };
        assert!(matches!(
            Geometry::new(&h, 100, &limits),
            Err(Error::InvalidField { .. })
        ));
    }
}
