//! The preamble and header: encoding and hardened decoding.

use crate::{Error, Limits, Result};

/// The eight bytes every volume file starts with.
pub const MAGIC: [u8; 8] = *b"3DCRYPTV";
/// What a file being written starts with until it is complete (FORMAT.md §6).
pub const PENDING_MAGIC: [u8; 8] = *b"3DCRYPT~";
/// The major version this crate reads and writes.
pub const MAJOR: u16 = 1;
/// The minor version this crate writes (1: byte 31 of the header, reserved
/// in 1.0, is the keys' exponent profile).
pub const MINOR: u16 = 1;
/// Bytes of the preamble: magic, major, minor, header length.
pub const PREAMBLE_BYTES: usize = 16;
/// Bytes of a CRC-32.
pub const CRC_BYTES: usize = 4;
/// Hard cap on the header length, whatever the limits say (16 MiB).
pub const HEADER_HARD_CAP: u32 = 16 << 20;
/// Longest owner id, in bytes.
pub const MAX_OWNER_BYTES: usize = 256;
/// Most metadata entries.
pub const MAX_METADATA_ENTRIES: usize = 1024;
/// Most voxels per chunk.
pub const MAX_CHUNK_VOXELS: u32 = 1 << 24;

/// How randomness is laid out (SECURITY.md, the shared-e1 leak).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Layout {
    /// One `e1` per instance per volume in the header, one `e2` per voxel
    /// and instance in the payload: the paper's layout. Leaks plaintext
    /// differences to anyone holding the file.
    SharedE1,
    /// `e1` and `e2` per voxel and instance: semantically secure, twice the size.
    PerVoxelE1,
}

impl Layout {
    /// The byte that encodes the layout.
    pub const fn code(self) -> u8 {
        match self {
            Layout::SharedE1 => 0,
            Layout::PerVoxelE1 => 1,
        }
    }

    /// Elements of `Z_{n²}` per voxel record.
    pub const fn elements_per_record(self) -> usize {
        match self {
            Layout::SharedE1 => 2,
            Layout::PerVoxelE1 => 4,
        }
    }

    /// A short name.
    pub const fn name(self) -> &'static str {
        match self {
            Layout::SharedE1 => "shared-e1",
            Layout::PerVoxelE1 => "per-voxel-e1",
        }
    }
}

/// Which encryption stage the ciphertexts are at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stage {
    /// `ClientEnc` by the owner: `e2 = e1^{x_{i1}}·(1 + D·n)`.
    UserEncrypted,
    /// After `ServerReEnc`: `e2 = e1^{x}·(1 + D·n)`.
    ServerEncrypted,
}

impl Stage {
    /// The byte that encodes the stage.
    pub const fn code(self) -> u8 {
        match self {
            Stage::UserEncrypted => 0,
            Stage::ServerEncrypted => 1,
        }
    }

    /// A short name.
    pub const fn name(self) -> &'static str {
        match self {
            Stage::UserEncrypted => "user-encrypted",
            Stage::ServerEncrypted => "server-encrypted",
        }
    }
}

/// Everything in a volume file besides the voxel records.
#[derive(Debug, Clone, PartialEq)]
pub struct Header {
    /// Voxels along x, y, z (x fastest in the payload).
    pub dims: [u32; 3],
    /// Voxel spacing along x, y, z (finite, positive; any unit, usually mm).
    pub spacing: [f32; 3],
    /// Randomness layout.
    pub layout: Layout,
    /// Encryption stage.
    pub stage: Stage,
    /// Id of the user who encrypted the volume (the outsourcer).
    pub owner: String,
    /// Bits of `n`: 1024, 2048 or 3072.
    pub modulus_bits: u32,
    /// `q`: bits of each trilinear weight fraction.
    pub weight_bits: u8,
    /// `f`: bits of the compositing transmittance.
    pub transmittance_bits: u8,
    /// Slot width `w` of the packed colour plaintext.
    pub slot_bits: u8,
    /// Exponent-length profile of the keys and randomness the volume was
    /// encrypted with: keys of another profile are refused.
    pub profile: crypt3d_core::Profile,
    /// Most samples a ray may take.
    pub max_samples: u32,
    /// Voxel records per checksummed chunk.
    pub chunk_voxels: u32,
    /// Public params `n ‖ g` of the colour and opacity instances, each
    /// fixed-width little-endian (`3·modulus_bits/8` bytes).
    pub params: [Vec<u8>; 2],
    /// `SharedE1` only: the volume's `e1` of each instance (`modulus_bits/4` bytes each).
    pub shared_e1: Option<[Vec<u8>; 2]>,
    /// Classification and other metadata: UTF-8 key/value pairs, in order.
    pub metadata: Vec<(String, String)>,
}

impl Header {
    /// Bytes of one element of `Z_{n²}`.
    pub fn element_bytes(&self) -> usize {
        (self.modulus_bits / 4) as usize
    }

    /// Bytes of one instance's params.
    pub fn params_bytes(&self) -> usize {
        (self.modulus_bits / 8 * 3) as usize
    }

    /// Bytes of one voxel record.
    pub fn record_bytes(&self) -> usize {
        self.layout.elements_per_record() * self.element_bytes()
    }

    /// A metadata value by key (the first, if repeated).
    pub fn metadata(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    /// Checks every rule of FORMAT.md that concerns the header alone.
    pub fn validate(&self) -> Result<()> {
        let inv = |field, reason| Err(Error::InvalidField { field, reason });
        if self.dims.contains(&0) {
            return inv("dims", "every dimension must be at least 1");
        }
        if !self.spacing.iter().all(|s| s.is_finite() && *s > 0.0) {
            return inv("spacing", "must be finite and positive");
        }
        if !matches!(self.modulus_bits, 1024 | 2048 | 3072) {
            return inv("modulus_bits", "must be 1024, 2048 or 3072");
        }
        if self.owner.len() > MAX_OWNER_BYTES {
            return inv("owner", "longer than 256 bytes");
        }
        if !(1..=16).contains(&self.weight_bits) {
            return inv("weight_bits", "must be between 1 and 16");
        }
        if !(1..=32).contains(&self.transmittance_bits) {
            return inv("transmittance_bits", "must be between 1 and 32");
        }
        if !(8..=64).contains(&self.slot_bits) {
            return inv("slot_bits", "must be between 8 and 64");
        }
        // A render carries the volume's fixed point in every message, whose
        // readers take at most the pipeline's default (2^16).
        if !(1..=crypt3d_core::FixedPoint::DEFAULT.max_samples).contains(&self.max_samples) {
            return inv("max_samples", "must be between 1 and 65536");
        }
        if !(1..=MAX_CHUNK_VOXELS).contains(&self.chunk_voxels) {
            return inv("chunk_voxels", "must be between 1 and 2^24");
        }
        if self.params.iter().any(|p| p.len() != self.params_bytes()) {
            return inv("params", "wrong length for the modulus size");
        }
        match (&self.shared_e1, self.layout) {
            (Some(e1), Layout::SharedE1) => {
                if e1.iter().any(|e| e.len() != self.element_bytes()) {
                    return inv("shared_e1", "wrong length for the modulus size");
                }
            }
            (None, Layout::PerVoxelE1) => {}
            (None, Layout::SharedE1) => return inv("shared_e1", "missing in a shared-e1 file"),
            (Some(_), Layout::PerVoxelE1) => {
                return inv("shared_e1", "present in a per-voxel-e1 file");
            }
        }
        if self.metadata.len() > MAX_METADATA_ENTRIES {
            return inv("metadata", "more than 1024 entries");
        }
        if self
            .metadata
            .iter()
            .any(|(k, v)| k.len() > usize::from(u16::MAX) || v.len() > u32::MAX as usize)
        {
            return inv("metadata", "key or value too long");
        }
        Ok(())
    }

    /// Encodes the header body (without preamble and checksum).
    pub fn encode_body(&self) -> Result<Vec<u8>> {
        self.validate()?;
        let mut b = Vec::with_capacity(256 + 2 * self.params_bytes() + 2 * self.element_bytes());
        for d in self.dims {
            b.extend_from_slice(&d.to_le_bytes());
        }
        for s in self.spacing {
            b.extend_from_slice(&s.to_le_bytes());
        }
        b.push(self.layout.code());
        b.push(self.stage.code());
        // Validated to be 1024, 2048 or 3072: fits u16.
        b.extend_from_slice(&(self.modulus_bits as u16).to_le_bytes());
        b.extend_from_slice(&[
            self.weight_bits,
            self.transmittance_bits,
            self.slot_bits,
            self.profile.code(),
        ]);
        b.extend_from_slice(&self.max_samples.to_le_bytes());
        b.extend_from_slice(&self.chunk_voxels.to_le_bytes());
        b.extend_from_slice(&(self.owner.len() as u16).to_le_bytes());
        b.extend_from_slice(self.owner.as_bytes());
        for p in &self.params {
            b.extend_from_slice(p);
        }
        if let Some(e1) = &self.shared_e1 {
            for e in e1 {
                b.extend_from_slice(e);
            }
        }
        b.extend_from_slice(&(self.metadata.len() as u16).to_le_bytes());
        for (k, v) in &self.metadata {
            b.extend_from_slice(&(k.len() as u16).to_le_bytes());
            b.extend_from_slice(k.as_bytes());
            b.extend_from_slice(&(v.len() as u32).to_le_bytes());
            b.extend_from_slice(v.as_bytes());
        }
        if b.len() > HEADER_HARD_CAP as usize {
            return Err(Error::HeaderTooLarge {
                found: b.len() as u64,
                limit: u64::from(HEADER_HARD_CAP),
            });
        }
        Ok(b)
    }

    /// Encodes preamble, header and header checksum: the bytes before the payload.
    pub fn encode(&self) -> Result<Vec<u8>> {
        let body = self.encode_body()?;
        let mut out = Vec::with_capacity(PREAMBLE_BYTES + body.len() + CRC_BYTES);
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&MAJOR.to_le_bytes());
        out.extend_from_slice(&MINOR.to_le_bytes());
        out.extend_from_slice(&(body.len() as u32).to_le_bytes());
        out.extend_from_slice(&body);
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        Ok(out)
    }
}

/// A bounds-checked little-endian reader over the header body.
struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|e| *e <= self.bytes.len());
        match end {
            Some(end) => {
                let s = &self.bytes[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(Error::Truncated {
                what,
                needed: (self.pos as u64).saturating_add(n as u64),
                found: self.bytes.len() as u64,
            }),
        }
    }

    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N]> {
        let s = self.take(N, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    fn u8(&mut self, what: &'static str) -> Result<u8> {
        Ok(self.array::<1>(what)?[0])
    }
    fn u16(&mut self, what: &'static str) -> Result<u16> {
        Ok(u16::from_le_bytes(self.array(what)?))
    }
    fn u32(&mut self, what: &'static str) -> Result<u32> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }
    fn f32(&mut self, what: &'static str) -> Result<f32> {
        Ok(f32::from_le_bytes(self.array(what)?))
    }
    fn string(&mut self, n: usize, what: &'static str) -> Result<String> {
        let s = self.take(n, what)?;
        String::from_utf8(s.to_vec()).map_err(|_| Error::InvalidField {
            field: what,
            reason: "not valid UTF-8",
        })
    }
}

/// Where the header ends and the payload begins, as parsed from the preamble.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Preamble {
    /// Major version.
    pub major: u16,
    /// Minor version.
    pub minor: u16,
    /// Declared header body length.
    pub header_len: u32,
}

impl Preamble {
    /// Offset of the first payload byte.
    pub fn payload_offset(&self) -> u64 {
        PREAMBLE_BYTES as u64 + u64::from(self.header_len) + CRC_BYTES as u64
    }
}

/// Parses the preamble: magic, version (unknown majors refused), header
/// length (capped by `limits`).
pub fn parse_preamble(bytes: &[u8], limits: &Limits) -> Result<Preamble> {
    if bytes.len() < PREAMBLE_BYTES {
        return Err(Error::Truncated {
            what: "preamble",
            needed: PREAMBLE_BYTES as u64,
            found: bytes.len() as u64,
        });
    }
    let mut c = Cursor { bytes, pos: 0 };
    let magic = c.array::<8>("magic")?;
    if magic == PENDING_MAGIC {
        return Err(Error::Incomplete);
    }
    if magic != MAGIC {
        return Err(Error::BadMagic { found: magic });
    }
    let major = c.u16("major")?;
    let minor = c.u16("minor")?;
    if major != MAJOR {
        return Err(Error::UnsupportedVersion {
            major,
            minor,
            supported: MAJOR,
        });
    }
    let header_len = c.u32("header_len")?;
    let limit = limits.max_header_bytes.min(HEADER_HARD_CAP);
    if header_len > limit {
        return Err(Error::HeaderTooLarge {
            found: u64::from(header_len),
            limit: u64::from(limit),
        });
    }
    Ok(Preamble {
        major,
        minor,
        header_len,
    })
}

/// Parses and checks the preamble, header and header checksum at the start
/// of `bytes` (which may hold just those, or the whole file). Every
/// allocation is bounded by the header length, itself capped by `limits`.
pub fn parse_header(bytes: &[u8], limits: &Limits) -> Result<(Preamble, Header)> {
    let pre = parse_preamble(bytes, limits)?;
    let body_end = PREAMBLE_BYTES + pre.header_len as usize;
    let crc_end = body_end + CRC_BYTES;
    if bytes.len() < crc_end {
        return Err(Error::Truncated {
            what: "header",
            needed: crc_end as u64,
            found: bytes.len() as u64,
        });
    }
    let mut crc = [0u8; 4];
    crc.copy_from_slice(&bytes[body_end..crc_end]);
    let stored = u32::from_le_bytes(crc);
    let computed = crc32fast::hash(&bytes[..body_end]);
    if stored != computed {
        return Err(Error::HeaderChecksum { stored, computed });
    }
    let body = &bytes[PREAMBLE_BYTES..body_end];
    let header = decode_body(body, pre.minor)?;
    Ok((pre, header))
}

/// The header body, field after field in FORMAT.md §3's order (long on
/// purpose: one straight read mirrors the table, each bound checked as
/// its field is read).
fn decode_body(body: &[u8], minor: u16) -> Result<Header> {
    let mut c = Cursor {
        bytes: body,
        pos: 0,
    };
    let dims = [c.u32("dims")?, c.u32("dims")?, c.u32("dims")?];
    let spacing = [c.f32("spacing")?, c.f32("spacing")?, c.f32("spacing")?];
    let layout = match c.u8("layout")? {
        0 => Layout::SharedE1,
        1 => Layout::PerVoxelE1,
        _ => {
            return Err(Error::InvalidField {
                field: "layout",
                reason: "unknown layout code",
            });
        }
    };
    let stage = match c.u8("stage")? {
        0 => Stage::UserEncrypted,
        1 => Stage::ServerEncrypted,
        _ => {
            return Err(Error::InvalidField {
                field: "stage",
                reason: "unknown stage code",
            });
        }
    };
    let modulus_bits = u32::from(c.u16("modulus_bits")?);
    if !matches!(modulus_bits, 1024 | 2048 | 3072) {
        return Err(Error::InvalidField {
            field: "modulus_bits",
            reason: "must be 1024, 2048 or 3072",
        });
    }
    let [weight_bits, transmittance_bits, slot_bits, profile] = c.array::<4>("fixed_point")?;
    // Reserved (zero) in 1.0, which is what the full profile's code is.
    let Some(profile) = crypt3d_core::Profile::from_code(profile)
        .filter(|p| minor >= 1 || *p == crypt3d_core::Profile::Full)
    else {
        return Err(Error::InvalidField {
            field: "profile",
            reason: "unknown exponent profile code",
        });
    };
    let max_samples = c.u32("max_samples")?;
    let chunk_voxels = c.u32("chunk_voxels")?;
    let owner_len = usize::from(c.u16("owner_len")?);
    if owner_len > MAX_OWNER_BYTES {
        return Err(Error::InvalidField {
            field: "owner",
            reason: "longer than 256 bytes",
        });
    }
    let owner = c.string(owner_len, "owner")?;
    let pb = (modulus_bits / 8 * 3) as usize;
    let eb = (modulus_bits / 4) as usize;
    let params = [
        c.take(pb, "params")?.to_vec(),
        c.take(pb, "params")?.to_vec(),
    ];
    let shared_e1 = match layout {
        Layout::SharedE1 => Some([
            c.take(eb, "shared_e1")?.to_vec(),
            c.take(eb, "shared_e1")?.to_vec(),
        ]),
        Layout::PerVoxelE1 => None,
    };
    let count = usize::from(c.u16("metadata_count")?);
    if count > MAX_METADATA_ENTRIES {
        return Err(Error::InvalidField {
            field: "metadata",
            reason: "more than 1024 entries",
        });
    }
    let mut metadata = Vec::with_capacity(count);
    for _ in 0..count {
        let kl = usize::from(c.u16("metadata")?);
        let k = c.string(kl, "metadata")?;
        let vl = c.u32("metadata")? as usize;
        let v = c.string(vl, "metadata")?;
        metadata.push((k, v));
    }
    let rest = body.len() - c.pos;
    // Fields appended by a later minor version are skipped; in a version
    // this reader knows, every byte must be accounted for.
    #[allow(clippy::absurd_extreme_comparisons)]
    let known_minor = minor <= MINOR;
    if rest != 0 && known_minor {
        return Err(Error::TrailingHeaderBytes { count: rest as u64 });
    }
    let header = Header {
        dims,
        spacing,
        layout,
        stage,
        owner,
        modulus_bits,
        weight_bits,
        transmittance_bits,
        slot_bits,
        profile,
        max_samples,
        chunk_voxels,
        params,
        shared_e1,
        metadata,
    };
    header.validate()?;
    Ok(header)
}
