//! The messages between the parties, versioned and validated; specified
//! for other implementations in `MESSAGES.md` (beside this crate's
//! `Cargo.toml`).
//!
//! Each message is `magic (4) ‖ version (u16 LE) ‖ postcard body`. Decoding
//! refuses a wrong magic, an unknown version, an input above the caller's
//! size limit, and bodies whose lengths disagree (samples vs ray lengths,
//! pixels vs image size). Ciphertext bytes are validated as group elements
//! by the party that uses them, against the parameters the message names.

use crypt3d_core::{Fingerprint, FixedPoint};
use std::io::{Read, Seek, SeekFrom, Write};

use serde::{Deserialize, Serialize, de::DeserializeOwned};

use crate::{Error, Result, View};

/// Version of every message format below (2: colour pre-decryption mode
/// and the per-pixel pre-decryption messages; 3: partial renders and images
/// carry the digest of the request they answer).
pub const MESSAGE_VERSION: u16 = 3;

/// Most bytes a render request may have.
pub const MAX_REQUEST_BYTES: usize = 64 << 10;

/// Randomness layout of the rendered volume, as messages carry it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum MessageLayout {
    /// One `e1` per instance; samples and pixels carry only `e2`.
    SharedE1,
    /// Every sample and pixel carries its own `e1`.
    PerVoxelE1,
}

impl From<crypt3d_format::Layout> for MessageLayout {
    fn from(l: crypt3d_format::Layout) -> Self {
        match l {
            crypt3d_format::Layout::SharedE1 => MessageLayout::SharedE1,
            crypt3d_format::Layout::PerVoxelE1 => MessageLayout::PerVoxelE1,
        }
    }
}

/// Where the public cloud pre-decrypts the colour of a render.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum ColourPredecryption {
    /// SPEC §3: every colour sample, before the private cloud composites.
    #[default]
    PerSample,
    /// Per-voxel layout only: the private cloud composites colour samples
    /// still under the master key and re-randomises each pixel; the public
    /// cloud then pre-decrypts one ciphertext per pixel
    /// ([`PixelPredecryptionRequest`] → [`PredecryptedPixels`]) instead of
    /// one per sample. SECURITY.md says what each party sees.
    PerPixel,
}

/// Image user → public cloud: render this volume from this view for me.
#[derive(Clone, PartialEq, Serialize, Deserialize)]
pub struct RenderRequest {
    /// The requesting user's id.
    pub user: String,
    /// Fresh random id binding the partial render and image to this request.
    pub request_id: [u8; 16],
    /// The view.
    pub view: View,
    /// The ray permutation seed (the public cloud sees positions anyway; the
    /// private cloud must never get it).
    pub seed: [u8; 32],
    /// Fingerprints of the colour and opacity params the user holds keys
    /// for: a request for a volume under other keys is refused before work.
    pub fingerprints: [Fingerprint; 2],
    /// Where the colour is pre-decrypted.
    pub colour_predecryption: ColourPredecryption,
}

impl Drop for RenderRequest {
    fn drop(&mut self) {
        zeroize::Zeroize::zeroize(&mut self.seed);
    }
}

impl RenderRequest {
    /// SHA-256 of the request's encoding (domain-separated): what the
    /// public cloud rendered, as the partial render and image carry it.
    /// The seed has 256 bits of entropy, so the digest reveals nothing of
    /// it to the private cloud.
    pub fn digest(&self) -> Result<[u8; 32]> {
        use sha2::{Digest, Sha256};
        let mut h = Sha256::new();
        h.update(b"3dcrypt-render-request-v1\0");
        h.update(self.encode()?);
        Ok(h.finalize().into())
    }
}

impl core::fmt::Debug for RenderRequest {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RenderRequest")
            .field("user", &self.user)
            .field("view", &self.view)
            .field("colour_predecryption", &self.colour_predecryption)
            .field("seed", &"<redacted>")
            .finish_non_exhaustive()
    }
}

/// Public cloud → private cloud: pre-decrypted samples of each ray, rays in
/// permuted order, no coordinates.
///
/// The encoding is the head's followed by the samples as one byte string,
/// so a partial render can be written and read ray by ray without holding
/// it in memory ([`PartialRenderWriter`], [`PartialRenderReader`]); the
/// in-memory [`Message`] encoding is the same bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartialRender {
    /// Everything but the samples.
    pub head: PartialRenderHead,
    /// All samples, ray after ray: per sample `e2_C ‖ e2_A` (shared) or
    /// `e1_C ‖ e2_C ‖ e1_A ‖ e2_A` (per-voxel), fixed-width little-endian.
    #[serde(with = "serde_bytes_vec")]
    pub samples: Vec<u8>,
}

/// The fields of a [`PartialRender`] before its samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartialRenderHead {
    /// The user the samples were pre-decrypted for.
    pub user: String,
    /// The request this answers.
    pub request_id: [u8; 16],
    /// Bits of `n`.
    pub modulus_bits: u32,
    /// Randomness layout.
    pub layout: MessageLayout,
    /// Whether colour samples are pre-decrypted (per sample) or still under
    /// the master key (per pixel).
    pub colour_predecryption: ColourPredecryption,
    /// Fixed-point parameters.
    pub fixed: FixedPoint,
    /// Width of each colour slot of the packed plaintext (the volume
    /// header's `slot_bits`, 8–64): the user unpacks with it.
    pub slot_bits: u32,
    /// Public params `n ‖ g` of the colour and opacity instances.
    pub params: [Vec<u8>; 2],
    /// Shared layout: the `e1`-part common to every sample of each instance
    /// (`e1^{2^{3q}}`); empty in the per-voxel layout.
    pub sample_e1: [Vec<u8>; 2],
    /// Image width (rays = width × height).
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Samples in each permuted ray.
    pub ray_lengths: Vec<u32>,
    /// [`RenderRequest::digest`] of the request rendered: the user checks
    /// it against the request it sent, so an altered request (another
    /// seed, another view) is refused instead of decrypting to a scrambled
    /// image.
    pub request_digest: [u8; 32],
}

/// Private cloud → image user: composited colour ciphertexts and plaintext
/// transmittance per permuted pixel.
///
/// With [`ColourPredecryption::PerPixel`] the private cloud sends the
/// pixels to the public cloud instead ([`PixelPredecryptionRequest`]) and
/// this message without them; the user attaches the public cloud's
/// [`PredecryptedPixels`] ([`EncryptedImage::attach_pixels`]) before
/// decrypting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EncryptedImage {
    /// The user the image is for.
    pub user: String,
    /// The request this answers.
    pub request_id: [u8; 16],
    /// Bits of `n`.
    pub modulus_bits: u32,
    /// Randomness layout.
    pub layout: MessageLayout,
    /// Where the colour was pre-decrypted.
    pub colour_predecryption: ColourPredecryption,
    /// Fixed-point parameters.
    pub fixed: FixedPoint,
    /// The partial render's [`PartialRenderHead::slot_bits`].
    pub slot_bits: u32,
    /// Public params `n ‖ g` of the colour instance.
    pub colour_params: Vec<u8>,
    /// Shared layout: the colour `e1`-part of one sample (`e1^{2^{3q}}`).
    pub sample_e1: Vec<u8>,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Per permuted pixel: `e2` (shared) or `e1 ‖ e2` (per-voxel); empty
    /// in a per-pixel pre-decryption image until its pixels are attached.
    #[serde(with = "serde_bytes_vec")]
    pub pixels: Vec<u8>,
    /// Shared layout: per permuted pixel, `K = Σ weights` (the pixel's
    /// `e1`-part is `sample_e1^K`); empty in the per-voxel layout.
    pub weight_sums: Vec<u64>,
    /// Per permuted pixel, the remaining transmittance `T`.
    pub transmittance: Vec<u64>,
    /// The partial render's [`PartialRenderHead::request_digest`].
    pub request_digest: [u8; 32],
}

/// Private cloud → public cloud (per-pixel colour pre-decryption): the
/// composited colour of each permuted pixel, under the master key and
/// freshly re-randomised, without the transmittance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PixelPredecryptionRequest {
    /// The user to pre-decrypt for.
    pub user: String,
    /// The render request this answers.
    pub request_id: [u8; 16],
    /// Bits of `n`.
    pub modulus_bits: u32,
    /// Public params `n ‖ g` of the colour instance.
    pub colour_params: Vec<u8>,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Per permuted pixel, `e1 ‖ e2`.
    #[serde(with = "serde_bytes_vec")]
    pub pixels: Vec<u8>,
}

/// Public cloud → image user (per-pixel colour pre-decryption): the
/// pixels of a [`PixelPredecryptionRequest`], pre-decrypted for the user.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredecryptedPixels {
    /// The user they were pre-decrypted for.
    pub user: String,
    /// The render request they answer.
    pub request_id: [u8; 16],
    /// Bits of `n`.
    pub modulus_bits: u32,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Per permuted pixel, `e1 ‖ e2`.
    #[serde(with = "serde_bytes_vec")]
    pub pixels: Vec<u8>,
}

mod serde_bytes_vec {
    use serde::{Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[u8], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(v)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = Vec<u8>;
            fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str("bytes")
            }
            fn visit_bytes<E: serde::de::Error>(self, v: &[u8]) -> Result<Vec<u8>, E> {
                Ok(v.to_vec())
            }
            fn visit_byte_buf<E: serde::de::Error>(self, v: Vec<u8>) -> Result<Vec<u8>, E> {
                Ok(v)
            }
        }
        d.deserialize_bytes(V)
    }
}

/// A message type with its magic and validation.
pub trait Message: Serialize + DeserializeOwned {
    /// The four bytes that start an encoding of this message.
    const MAGIC: [u8; 4];
    /// What the message is called in errors.
    const NAME: &'static str;
    /// Checks the consistency of the decoded fields.
    fn validate(&self) -> Result<()>;

    /// `magic ‖ version ‖ postcard body`.
    fn encode(&self) -> Result<Vec<u8>> {
        let mut out = Vec::with_capacity(64);
        out.extend_from_slice(&Self::MAGIC);
        out.extend_from_slice(&MESSAGE_VERSION.to_le_bytes());
        postcard::to_io(self, &mut out)
            .map_err(|e| Error::Message(format!("{}: encoding failed: {e}", Self::NAME)))?;
        Ok(out)
    }

    /// Decodes and validates, refusing inputs above `max_bytes`.
    fn decode(bytes: &[u8], max_bytes: usize) -> Result<Self> {
        let m = |s: String| Error::Message(format!("{}: {s}", Self::NAME));
        if bytes.len() > max_bytes {
            return Err(m(format!(
                "{} bytes exceed the limit of {max_bytes}",
                bytes.len()
            )));
        }
        let pre: &[u8; 6] = bytes
            .first_chunk()
            .ok_or_else(|| m("truncated header".into()))?;
        check_preamble::<Self>(pre)?;
        let (msg, rest): (Self, &[u8]) = postcard::take_from_bytes(&bytes[6..])
            .map_err(|e| m(format!("malformed body: {e}")))?;
        if !rest.is_empty() {
            return Err(m(format!("{} trailing bytes", rest.len())));
        }
        msg.validate()?;
        Ok(msg)
    }
}

/// Slot width of the packed colour plaintext the outsourcer packs with
/// (recorded in the volume header; partial renders and images carry it on
/// to the user).
pub const SLOT_BITS: u32 = 64;

fn check_slot_bits(
    fixed: &FixedPoint,
    slot_bits: u32,
    modulus_bits: u32,
    what: &str,
) -> Result<()> {
    crypt3d_core::Packing::for_pipeline(fixed, slot_bits, modulus_bits)
        .map(|_| ())
        .map_err(|e| Error::Message(format!("{what}: colour slots of {slot_bits} bits: {e}")))
}

/// The modulus size of a partial render, encrypted image or pixel message,
/// read from its first bytes (magic, version, then the `user, request_id,
/// modulus_bits` every one of them starts with), without decoding the
/// rest: a caller picks the key size before decoding and validating the
/// whole message.
pub fn peek_modulus_bits(bytes: &[u8]) -> Result<u32> {
    #[derive(serde::Deserialize)]
    struct Prefix {
        _user: String,
        _request_id: [u8; 16],
        modulus_bits: u32,
    }
    let known = bytes.len() > 6
        && [
            PartialRender::MAGIC,
            EncryptedImage::MAGIC,
            PixelPredecryptionRequest::MAGIC,
            PredecryptedPixels::MAGIC,
        ]
        .contains(&[bytes[0], bytes[1], bytes[2], bytes[3]]);
    if !known {
        return Err(Error::Message(
            "not a partial render, encrypted image or pixel message".into(),
        ));
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != MESSAGE_VERSION {
        return Err(Error::Message(format!(
            "message version {version}; this build reads version {MESSAGE_VERSION}"
        )));
    }
    let (p, _): (Prefix, _) = postcard::take_from_bytes(&bytes[6..])
        .map_err(|_| Error::Message("malformed message header".into()))?;
    Ok(p.modulus_bits)
}

fn element_bytes(modulus_bits: u32) -> Result<usize> {
    match modulus_bits {
        1024 | 2048 | 3072 => Ok((modulus_bits / 4) as usize),
        _ => Err(Error::Message(
            "modulus_bits must be 1024, 2048 or 3072".into(),
        )),
    }
}

/// Fixed-point parameters a message may carry: within what the pipeline
/// uses ([`FixedPoint::DEFAULT`] bounds `max_samples`), so that a sender
/// cannot widen a receiver's bounds.
fn check_fixed(fp: &FixedPoint) -> Result<()> {
    let ok = (1..=16).contains(&fp.weight_bits)
        && (1..=32).contains(&fp.transmittance_bits)
        && (1..=FixedPoint::DEFAULT.max_samples).contains(&fp.max_samples);
    if ok {
        Ok(())
    } else {
        Err(Error::Message("fixed-point parameters out of range".into()))
    }
}

fn check_user(user: &str) -> Result<()> {
    if user.is_empty() || user.len() > 256 {
        return Err(Error::Message("user id must be 1 to 256 bytes".into()));
    }
    Ok(())
}

/// Per-pixel colour pre-decryption exists only in the per-voxel layout (in
/// the shared one a sample's pre-decryption is already one product).
fn check_mode(layout: MessageLayout, mode: ColourPredecryption, what: &str) -> Result<()> {
    if layout == MessageLayout::SharedE1 && mode == ColourPredecryption::PerPixel {
        return Err(Error::Message(format!(
            "{what}: per-pixel colour pre-decryption needs the per-voxel layout"
        )));
    }
    Ok(())
}

fn pixel_count(width: u32, height: u32) -> Result<usize> {
    if width == 0 || height == 0 || width > crate::MAX_IMAGE_SIDE || height > crate::MAX_IMAGE_SIDE
    {
        return Err(Error::Message("image size out of range".into()));
    }
    Ok(width as usize * height as usize)
}

impl Message for RenderRequest {
    const MAGIC: [u8; 4] = *b"3DRQ";
    const NAME: &'static str = "render request";
    fn validate(&self) -> Result<()> {
        check_user(&self.user)?;
        self.view.validate()
    }
}

impl PartialRenderHead {
    /// Elements per sample: 2 (shared) or 4 (per-voxel).
    pub fn elements_per_sample(&self) -> usize {
        match self.layout {
            MessageLayout::SharedE1 => 2,
            MessageLayout::PerVoxelE1 => 4,
        }
    }

    /// Bytes of one element.
    pub fn element_bytes(&self) -> usize {
        (self.modulus_bits / 4) as usize
    }

    /// Bytes of one sample.
    pub fn sample_bytes(&self) -> usize {
        self.elements_per_sample() * self.element_bytes()
    }

    /// Checks the head's fields and returns the byte length its samples
    /// must have.
    pub fn validate(&self) -> Result<u64> {
        check_user(&self.user)?;
        let eb = element_bytes(self.modulus_bits)?;
        check_fixed(&self.fixed)?;
        check_slot_bits(
            &self.fixed,
            self.slot_bits,
            self.modulus_bits,
            "partial render",
        )?;
        let n = pixel_count(self.width, self.height)?;
        if self.params.iter().any(|p| p.len() != eb / 2 * 3) {
            return Err(Error::Message(
                "partial render: params of the wrong size".into(),
            ));
        }
        let want_e1 = match self.layout {
            MessageLayout::SharedE1 => eb,
            MessageLayout::PerVoxelE1 => 0,
        };
        if self.sample_e1.iter().any(|e| e.len() != want_e1) {
            return Err(Error::Message(
                "partial render: sample e1 of the wrong size".into(),
            ));
        }
        check_mode(self.layout, self.colour_predecryption, "partial render")?;
        if self.ray_lengths.len() != n {
            return Err(Error::Message(
                "partial render: ray count differs from the image size".into(),
            ));
        }
        let mut total = 0u64;
        for l in &self.ray_lengths {
            if *l > self.fixed.max_samples {
                return Err(Error::Message(
                    "partial render: a ray exceeds max_samples".into(),
                ));
            }
            total += u64::from(*l);
        }
        total
            .checked_mul(self.sample_bytes() as u64)
            .ok_or_else(|| Error::Message("partial render: too many samples".into()))
    }
}

impl Message for PartialRender {
    const MAGIC: [u8; 4] = *b"3DPR";
    const NAME: &'static str = "partial render";
    fn validate(&self) -> Result<()> {
        if self.head.validate()? != self.samples.len() as u64 {
            return Err(Error::Message(
                "partial render: sample bytes disagree with ray lengths".into(),
            ));
        }
        Ok(())
    }
}

/// Checks `magic ‖ version` of message type `M`.
fn check_preamble<M: Message>(pre: &[u8; 6]) -> Result<()> {
    let m = |s: String| Error::Message(format!("{}: {s}", M::NAME));
    if pre[..4] != M::MAGIC {
        return Err(m("wrong magic: not this kind of message".into()));
    }
    let version = u16::from_le_bytes([pre[4], pre[5]]);
    if version != MESSAGE_VERSION {
        return Err(m(format!(
            "unsupported version {version} (this build speaks {MESSAGE_VERSION})"
        )));
    }
    Ok(())
}

/// Writes `magic ‖ version` of message type `M`.
fn write_preamble<M: Message, W: Write>(out: &mut W) -> Result<()> {
    out.write_all(&M::MAGIC)?;
    out.write_all(&MESSAGE_VERSION.to_le_bytes())?;
    Ok(())
}

/// Streams a [`PartialRender`] out ray by ray: the head first (it fixes
/// every ray's length), then each ray's samples, either in order
/// ([`PartialRenderWriter::write_ray`]) or, on a seekable output, in any
/// order at their places ([`PartialRenderWriter::write_ray_at`]). The bytes
/// are exactly [`Message::encode`]'s for the same render.
#[derive(Debug)]
pub struct PartialRenderWriter<W: Write> {
    out: W,
    /// Offset of each ray's samples from the start of the samples, and of
    /// their end (one more entry than rays).
    offsets: Vec<u64>,
    /// Output position of the first sample byte.
    samples_at: u64,
    written: Vec<bool>,
    count: usize,
    /// Whether rays were placed out of order (then `write_ray` is refused).
    placed: bool,
    /// Output position where the message starts (known once a ray is placed).
    base: Option<u64>,
}

impl<W: Write> PartialRenderWriter<W> {
    /// Validates `head` and writes it.
    pub fn new(head: &PartialRenderHead, mut out: W) -> Result<Self> {
        let total = head.validate()?;
        let mut prefix = Vec::with_capacity(64 + head.ray_lengths.len() * 2);
        write_preamble::<PartialRender, _>(&mut prefix)?;
        postcard::to_io(head, &mut prefix)
            .map_err(|e| Error::Message(format!("partial render: encoding failed: {e}")))?;
        // The samples' byte-string length, as postcard writes it: a
        // little-endian base-128 varint.
        let mut n = total;
        loop {
            let byte = (n & 0x7f) as u8;
            n >>= 7;
            if n == 0 {
                prefix.push(byte);
                break;
            }
            prefix.push(byte | 0x80);
        }
        out.write_all(&prefix)?;
        let per = head.sample_bytes() as u64;
        let mut offsets = Vec::with_capacity(head.ray_lengths.len() + 1);
        let mut at = 0u64;
        offsets.push(0);
        for l in &head.ray_lengths {
            at += u64::from(*l) * per;
            offsets.push(at);
        }
        Ok(Self {
            out,
            offsets,
            samples_at: prefix.len() as u64,
            written: vec![false; head.ray_lengths.len()],
            count: 0,
            placed: false,
            base: None,
        })
    }

    fn check(&self, slot: usize, samples: &[u8]) -> Result<()> {
        let m = |s: &str| Error::Message(format!("partial render: {s}"));
        if slot >= self.written.len() {
            return Err(m("more rays than the head names"));
        }
        if self.written[slot] {
            return Err(m("a ray written twice"));
        }
        if samples.len() as u64 != self.offsets[slot + 1] - self.offsets[slot] {
            return Err(m("a ray's bytes disagree with its length"));
        }
        Ok(())
    }

    /// Writes the next ray's samples (exactly its length's worth of bytes).
    pub fn write_ray(&mut self, samples: &[u8]) -> Result<()> {
        if self.placed {
            return Err(Error::Message(
                "partial render: rays placed out of order cannot be followed by in-order rays"
                    .into(),
            ));
        }
        self.check(self.count, samples)?;
        self.out.write_all(samples)?;
        self.written[self.count] = true;
        self.count += 1;
        Ok(())
    }

    /// Checks that every ray was written and returns the output (after
    /// out-of-order placement it is positioned at the end of the last ray
    /// written, not necessarily at the end of the message).
    pub fn finish(mut self) -> Result<W> {
        if self.count != self.written.len() {
            return Err(Error::Message(
                "partial render: fewer rays written than the head names".into(),
            ));
        }
        self.out.flush()?;
        Ok(self.out)
    }
}

impl<W: Write + Seek> PartialRenderWriter<W> {
    /// Writes ray `slot`'s samples at their place in the output: rays may
    /// come in any order, each exactly once.
    pub fn write_ray_at(&mut self, slot: usize, samples: &[u8]) -> Result<()> {
        self.check(slot, samples)?;
        let base = match self.base {
            Some(b) => b,
            // Before the first placement the output is just past the
            // in-order part: the head and `count` rays.
            None => {
                let here = self.out.stream_position()?;
                let b = here
                    .checked_sub(self.samples_at + self.offsets[self.count])
                    .ok_or_else(|| Error::Message("partial render: output moved".into()))?;
                self.base = Some(b);
                b
            }
        };
        self.out
            .seek(SeekFrom::Start(base + self.samples_at + self.offsets[slot]))?;
        self.out.write_all(samples)?;
        self.written[slot] = true;
        self.count += 1;
        self.placed = true;
        Ok(())
    }
}

/// Reads a [`PartialRender`] ray by ray from a byte stream, validating the
/// head before any sample is read and refusing heads above a size limit,
/// sample lengths that disagree with the head, and trailing bytes.
#[derive(Debug)]
pub struct PartialRenderReader<R: Read> {
    input: R,
    head: PartialRenderHead,
    next: usize,
}

impl<R: Read> PartialRenderReader<R> {
    /// Reads and validates the head, reading at most `max_head_bytes` for
    /// it. `input` should be buffered (the head is read in small pieces).
    pub fn new(mut input: R, max_head_bytes: u64) -> Result<Self> {
        let m = |s: String| Error::Message(format!("partial render: {s}"));
        let mut pre = [0u8; 6];
        input
            .read_exact(&mut pre)
            .map_err(|_| m("truncated header".into()))?;
        check_preamble::<PartialRender>(&pre)?;
        let mut scratch = [0u8; 1024];
        let limited = (&mut input).take(max_head_bytes);
        let (head, _): (PartialRenderHead, _) = postcard::from_io((limited, &mut scratch[..]))
            .map_err(|e| m(format!("malformed or oversized head: {e}")))?;
        let total = head.validate()?;
        let mut len = 0u64;
        for i in 0..10 {
            let mut b = [0u8; 1];
            input
                .read_exact(&mut b)
                .map_err(|_| m("truncated before the samples".into()))?;
            // postcard's varint rules: at most 10 bytes, the 10th at most 1.
            len |= u64::from(b[0] & 0x7f) << (7 * i);
            if b[0] & 0x80 == 0 {
                if i == 9 && b[0] > 1 {
                    return Err(m("malformed sample length".into()));
                }
                break;
            }
            if i == 9 {
                return Err(m("malformed sample length".into()));
            }
        }
        if len != total {
            return Err(m("sample bytes disagree with ray lengths".into()));
        }
        Ok(Self {
            input,
            head,
            next: 0,
        })
    }

    /// The validated head.
    pub fn head(&self) -> &PartialRenderHead {
        &self.head
    }

    /// Rays not read yet.
    pub fn rays_left(&self) -> usize {
        self.head.ray_lengths.len() - self.next
    }

    /// Reads the next `rays` rays (fewer at the end) into `buf` (replacing
    /// its contents) and returns how many were read.
    pub fn read_rays(&mut self, rays: usize, buf: &mut Vec<u8>) -> Result<usize> {
        let take = rays.min(self.rays_left());
        let samples: u64 = self.head.ray_lengths[self.next..self.next + take]
            .iter()
            .map(|l| u64::from(*l))
            .sum();
        let bytes = usize::try_from(samples * self.head.sample_bytes() as u64)
            .map_err(|_| Error::Message("partial render: batch too large".into()))?;
        buf.clear();
        buf.resize(bytes, 0);
        self.input
            .read_exact(buf)
            .map_err(|_| Error::Message("partial render: truncated samples".into()))?;
        self.next += take;
        Ok(take)
    }

    /// Checks that every ray was read and nothing follows them.
    pub fn finish(mut self) -> Result<()> {
        if self.rays_left() != 0 {
            return Err(Error::Message("partial render: rays left unread".into()));
        }
        let mut b = [0u8; 1];
        match self.input.read(&mut b)? {
            0 => Ok(()),
            _ => Err(Error::Message("partial render: trailing bytes".into())),
        }
    }
}

impl EncryptedImage {
    /// Bytes per pixel ciphertext.
    pub fn pixel_bytes(&self) -> usize {
        let eb = (self.modulus_bits / 4) as usize;
        match self.layout {
            MessageLayout::SharedE1 => eb,
            MessageLayout::PerVoxelE1 => 2 * eb,
        }
    }

    /// Whether the pixels are missing (a per-pixel pre-decryption image
    /// before [`EncryptedImage::attach_pixels`]).
    pub fn pixels_detached(&self) -> bool {
        self.colour_predecryption == ColourPredecryption::PerPixel && self.pixels.is_empty()
    }

    /// Attaches the public cloud's pre-decrypted pixels to a per-pixel
    /// pre-decryption image, after checking that they answer the same
    /// request for the same user and image.
    pub fn attach_pixels(&mut self, p: PredecryptedPixels) -> Result<()> {
        if !self.pixels_detached() {
            return Err(Error::Mismatch(
                "this image already has its pixels (not a per-pixel pre-decryption image)",
            ));
        }
        if p.user != self.user || p.request_id != self.request_id {
            return Err(Error::Mismatch(
                "the pre-decrypted pixels answer another request or user",
            ));
        }
        if p.modulus_bits != self.modulus_bits || p.width != self.width || p.height != self.height {
            return Err(Error::Mismatch(
                "the pre-decrypted pixels are for another image size or modulus",
            ));
        }
        // Validated messages have n · 2·eb pixel bytes, as this image needs.
        if p.pixels.len() != self.transmittance.len() * self.pixel_bytes() {
            return Err(Error::Mismatch(
                "the pre-decrypted pixels disagree with the image size",
            ));
        }
        self.pixels = p.pixels;
        Ok(())
    }
}

/// Checks the fields both per-pixel messages share: the user, and
/// `width · height` pixels of `e1 ‖ e2`.
fn check_pixel_message(
    user: &str,
    modulus_bits: u32,
    (width, height): (u32, u32),
    pixels: &[u8],
    what: &str,
) -> Result<()> {
    check_user(user)?;
    let eb = element_bytes(modulus_bits)?;
    let n = pixel_count(width, height)?;
    if pixels.len() as u64 != n as u64 * 2 * eb as u64 {
        return Err(Error::Message(format!(
            "{what}: pixel data disagrees with the image size"
        )));
    }
    Ok(())
}

impl Message for PixelPredecryptionRequest {
    const MAGIC: [u8; 4] = *b"3DPP";
    const NAME: &'static str = "pixel pre-decryption request";
    fn validate(&self) -> Result<()> {
        let size = (self.width, self.height);
        check_pixel_message(
            &self.user,
            self.modulus_bits,
            size,
            &self.pixels,
            Self::NAME,
        )?;
        if self.colour_params.len() != element_bytes(self.modulus_bits)? / 2 * 3 {
            return Err(Error::Message(format!(
                "{}: params of the wrong size",
                Self::NAME
            )));
        }
        Ok(())
    }
}

impl Message for PredecryptedPixels {
    const MAGIC: [u8; 4] = *b"3DPX";
    const NAME: &'static str = "pre-decrypted pixels";
    fn validate(&self) -> Result<()> {
        let size = (self.width, self.height);
        check_pixel_message(
            &self.user,
            self.modulus_bits,
            size,
            &self.pixels,
            Self::NAME,
        )
    }
}

impl Message for EncryptedImage {
    const MAGIC: [u8; 4] = *b"3DEI";
    const NAME: &'static str = "encrypted image";
    fn validate(&self) -> Result<()> {
        check_user(&self.user)?;
        let eb = element_bytes(self.modulus_bits)?;
        check_fixed(&self.fixed)?;
        check_slot_bits(
            &self.fixed,
            self.slot_bits,
            self.modulus_bits,
            "encrypted image",
        )?;
        let n = pixel_count(self.width, self.height)?;
        if self.colour_params.len() != eb / 2 * 3 {
            return Err(Error::Message(
                "encrypted image: params of the wrong size".into(),
            ));
        }
        let (want_e1, want_k) = match self.layout {
            MessageLayout::SharedE1 => (eb, n),
            MessageLayout::PerVoxelE1 => (0, 0),
        };
        if self.sample_e1.len() != want_e1 || self.weight_sums.len() != want_k {
            return Err(Error::Message(
                "encrypted image: e1 data of the wrong size".into(),
            ));
        }
        check_mode(self.layout, self.colour_predecryption, "encrypted image")?;
        let detached =
            self.colour_predecryption == ColourPredecryption::PerPixel && self.pixels.is_empty();
        if (!detached && self.pixels.len() as u64 != n as u64 * self.pixel_bytes() as u64)
            || self.transmittance.len() != n
        {
            return Err(Error::Message(
                "encrypted image: pixel data disagrees with the image size".into(),
            ));
        }
        let full = 1u64 << self.fixed.transmittance_bits;
        if self.transmittance.iter().any(|t| *t > full) {
            return Err(Error::Message(
                "encrypted image: transmittance above 2^f".into(),
            ));
        }
        let k_max = full.saturating_mul(u64::from(self.fixed.max_samples));
        if self.weight_sums.iter().any(|k| *k > k_max) {
            return Err(Error::Message(
                "encrypted image: weight sum above its bound".into(),
            ));
        }
        Ok(())
    }
}
