//! Public cloud → private cloud: the partial render, whole or streamed ray
//! by ray.

use std::io::{Read, Seek, SeekFrom, Write};

use serde::Serialize;

use super::{
    Field, Header, Message, MessageKind, MessageLayout, Problem,
    header::{check_params, element_bytes},
    problem::bad,
    wire,
};
use crate::{Error, Result};

const KIND: MessageKind = MessageKind::PartialRender;

/// The fields of a [`PartialRender`] before its samples, validated: params
/// and `sample_e1` of the sizes the header implies, one length per ray,
/// each at most the fixed point's `max_samples`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PartialRenderHead {
    header: Header,
    params: [Vec<u8>; 2],
    sample_e1: [Vec<u8>; 2],
    ray_lengths: Vec<u32>,
    /// Bytes the samples must have (not encoded).
    #[serde(skip)]
    samples_len: u64,
}

impl PartialRenderHead {
    /// The shared header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Encoded params `n ‖ g` of the colour and opacity instances (their
    /// group structure is checked by whoever parses them).
    pub fn params(&self) -> &[Vec<u8>; 2] {
        &self.params
    }

    /// Shared layout: `e1^{2^{3q}}` of each instance (the `e1`-part of every
    /// sample); per-voxel: both empty.
    pub fn sample_e1(&self) -> &[Vec<u8>; 2] {
        &self.sample_e1
    }

    /// Samples in each permuted ray, in permuted order.
    pub fn ray_lengths(&self) -> &[u32] {
        &self.ray_lengths
    }

    /// Elements per sample: 2 (shared) or 4 (per-voxel).
    pub fn elements_per_sample(&self) -> usize {
        match self.header.layout() {
            MessageLayout::SharedE1 => 2,
            MessageLayout::PerVoxelE1 => 4,
        }
    }

    /// Bytes of one element.
    pub fn element_bytes(&self) -> usize {
        self.header.element_bytes()
    }

    /// Bytes of one sample.
    pub fn sample_bytes(&self) -> usize {
        self.elements_per_sample() * self.element_bytes()
    }

    /// Bytes all samples together must have.
    pub fn samples_len(&self) -> u64 {
        self.samples_len
    }
}

impl TryFrom<wire::PartialRenderHead> for PartialRenderHead {
    type Error = Error;

    fn try_from(w: wire::PartialRenderHead) -> Result<Self> {
        let header = Header::validate(KIND, w.header)?;
        let bits = header.modulus_bits();
        let eb = element_bytes(KIND, bits)?;
        for p in &w.params {
            check_params(KIND, bits, p)?;
        }
        let want_e1 = match header.layout() {
            MessageLayout::SharedE1 => eb,
            MessageLayout::PerVoxelE1 => 0,
        };
        if w.sample_e1.iter().any(|e| e.len() != want_e1) {
            return bad(KIND, Problem::Length(Field::SampleE1));
        }
        if w.ray_lengths.len() != header.pixels() {
            return bad(KIND, Problem::Length(Field::RayLengths));
        }
        let max = header.fixed().max_samples;
        let mut total = 0u64;
        for &length in &w.ray_lengths {
            if length > max {
                return bad(KIND, Problem::RayTooLong { length, max });
            }
            total += u64::from(length);
        }
        let mut head = Self {
            header,
            params: w.params,
            sample_e1: w.sample_e1,
            ray_lengths: w.ray_lengths,
            samples_len: 0,
        };
        // At most 2^26 rays of 2^16 samples of 4·768 bytes: no overflow.
        head.samples_len = total * head.sample_bytes() as u64;
        Ok(head)
    }
}

impl From<PartialRenderHead> for wire::PartialRenderHead {
    fn from(h: PartialRenderHead) -> Self {
        wire::PartialRenderHead {
            header: h.header.into(),
            params: h.params,
            sample_e1: h.sample_e1,
            ray_lengths: h.ray_lengths,
        }
    }
}

/// Public cloud → private cloud: pre-decrypted samples of each ray, rays in
/// permuted order, no coordinates. Validated: the samples have exactly the
/// bytes the head's ray lengths imply.
///
/// The encoding is the head's followed by the samples as one byte string,
/// so a partial render can be written and read ray by ray without holding
/// it in memory ([`PartialRenderWriter`], [`PartialRenderReader`]); the
/// in-memory [`Message`] encoding is the same bytes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PartialRender {
    head: PartialRenderHead,
    #[serde(serialize_with = "wire::bytes::serialize")]
    samples: Vec<u8>,
}

impl PartialRender {
    /// A partial render of `samples` (per sample `e2_C ‖ e2_A` (shared) or
    /// `e1_C ‖ e2_C ‖ e1_A ‖ e2_A` (per-voxel), rays in the head's order),
    /// refused unless their length is what the head implies.
    pub fn new(head: PartialRenderHead, samples: Vec<u8>) -> Result<Self> {
        if samples.len() as u64 != head.samples_len() {
            return bad(KIND, Problem::Length(Field::Samples));
        }
        Ok(Self { head, samples })
    }

    /// The head.
    pub fn head(&self) -> &PartialRenderHead {
        &self.head
    }

    /// All samples, ray after ray.
    pub fn samples(&self) -> &[u8] {
        &self.samples
    }
}

impl TryFrom<wire::PartialRender> for PartialRender {
    type Error = Error;

    fn try_from(w: wire::PartialRender) -> Result<Self> {
        PartialRender::new(w.head.try_into()?, w.samples)
    }
}

impl From<PartialRender> for wire::PartialRender {
    fn from(p: PartialRender) -> Self {
        wire::PartialRender {
            head: p.head.into(),
            samples: p.samples,
        }
    }
}

impl Message for PartialRender {
    const MAGIC: [u8; 4] = *b"3DPR";
    const KIND: MessageKind = KIND;
    type Wire = wire::PartialRender;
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
    /// Writes `head`.
    pub fn new(head: &PartialRenderHead, mut out: W) -> Result<Self> {
        let mut prefix = Vec::with_capacity(64 + head.ray_lengths.len() * 2);
        super::write_preamble::<PartialRender, _>(&mut prefix)?;
        super::encode_into(KIND, head, &mut prefix)?;
        // The samples' byte-string length, as postcard writes it: a
        // little-endian base-128 varint.
        let mut n = head.samples_len();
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
        if slot >= self.written.len() {
            return Err(Error::Stream("more rays than the head names"));
        }
        if self.written[slot] {
            return Err(Error::Stream("a ray written twice"));
        }
        if samples.len() as u64 != self.offsets[slot + 1] - self.offsets[slot] {
            return Err(Error::Stream("a ray's bytes disagree with its length"));
        }
        Ok(())
    }

    /// Writes the next ray's samples (exactly its length's worth of bytes).
    pub fn write_ray(&mut self, samples: &[u8]) -> Result<()> {
        if self.placed {
            return Err(Error::Stream(
                "rays placed out of order cannot be followed by in-order rays",
            ));
        }
        self.check(self.count, samples)?;
        self.out.write_all(samples)?;
        self.written[self.count] = true;
        self.count += 1;
        Ok(())
    }

    /// Flushes the output (what is written so far reaches it whole).
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush()?;
        Ok(())
    }

    /// Checks that every ray was written and returns the output (after
    /// out-of-order placement it is positioned at the end of the last ray
    /// written, not necessarily at the end of the message).
    pub fn finish(mut self) -> Result<W> {
        if self.count != self.written.len() {
            return Err(Error::Stream("fewer rays written than the head names"));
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
                    .ok_or(Error::Stream("the output moved"))?;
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
        let mut pre = [0u8; 6];
        if input.read_exact(&mut pre).is_err() {
            return bad(KIND, Problem::Truncated);
        }
        super::check_preamble::<PartialRender>(&pre)?;
        let mut scratch = [0u8; 1024];
        let mut limited = (&mut input).take(max_head_bytes);
        let decoded = postcard::from_io((&mut limited, &mut scratch[..])).map(|(w, _)| w);
        let wire: wire::PartialRenderHead = match decoded {
            Ok(w) => w,
            // Ran out of bytes: of the input or of the limit.
            Err(postcard::Error::DeserializeUnexpectedEnd) if limited.limit() == 0 => {
                return bad(
                    KIND,
                    Problem::TooLarge {
                        bytes: max_head_bytes.saturating_add(1),
                        limit: max_head_bytes,
                    },
                );
            }
            Err(e) => return Err(super::decode_error(KIND, &e)),
        };
        let head = PartialRenderHead::try_from(wire)?;
        let mut len = 0u64;
        for i in 0..10 {
            let mut b = [0u8; 1];
            if input.read_exact(&mut b).is_err() {
                return bad(KIND, Problem::Truncated);
            }
            // postcard's varint rules: at most 10 bytes, the 10th at most 1.
            len |= u64::from(b[0] & 0x7f) << (7 * i);
            if b[0] & 0x80 == 0 {
                if i == 9 && b[0] > 1 {
                    return bad(KIND, Problem::Malformed);
                }
                break;
            }
            if i == 9 {
                return bad(KIND, Problem::Malformed);
            }
        }
        if len != head.samples_len() {
            return bad(KIND, Problem::Length(Field::Samples));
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
            .map_err(|_| Error::Stream("a batch of rays too large for this machine"))?;
        buf.clear();
        buf.resize(bytes, 0);
        if self.input.read_exact(buf).is_err() {
            return bad(KIND, Problem::Truncated);
        }
        self.next += take;
        Ok(take)
    }

    /// Checks that every ray was read and nothing follows them.
    pub fn finish(mut self) -> Result<()> {
        if self.rays_left() != 0 {
            return Err(Error::Stream("rays left unread"));
        }
        let mut b = [0u8; 1];
        match self.input.read(&mut b)? {
            0 => Ok(()),
            _ => bad(KIND, Problem::TrailingBytes(1)),
        }
    }
}
