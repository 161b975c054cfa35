//! Reading a volume front to back from a byte stream (an upload, a pipe,
//! a file read in order): the same checks as [`VolumeView`], made as the
//! bytes arrive, with memory bounded by one chunk.

use std::io::Read;

use crate::{
    CRC_BYTES, Error, Geometry, Header, Limits, PREAMBLE_BYTES, Preamble, Result, VolumeView,
    parse_header, parse_preamble,
};

/// Chunks of records read front to back, each after its checksum is
/// checked: a parsed file ([`ViewChunks`]) or a stream ([`VolumeStream`]).
/// What [`crate::transform`] and the validations of whole volumes read.
pub trait ChunkReader {
    /// The header.
    fn header(&self) -> &Header;
    /// Sizes and offsets.
    fn geometry(&self) -> &Geometry;
    /// The records of the next chunk, its checksum checked; `None` after
    /// the last one (a stream is then checked to end exactly there).
    fn next_chunk(&mut self) -> Result<Option<&[u8]>>;
}

/// The chunks of a parsed file, in order ([`VolumeView::chunk_reader`]).
#[derive(Debug, Clone)]
pub struct ViewChunks<'v, 'a> {
    view: &'v VolumeView<'a>,
    next: u64,
}

impl<'a> VolumeView<'a> {
    /// Its chunks front to back, as a [`ChunkReader`].
    pub fn chunk_reader(&self) -> ViewChunks<'_, 'a> {
        ViewChunks {
            view: self,
            next: 0,
        }
    }
}

impl ChunkReader for ViewChunks<'_, '_> {
    fn header(&self) -> &Header {
        self.view.header()
    }

    fn geometry(&self) -> &Geometry {
        self.view.geometry()
    }

    fn next_chunk(&mut self) -> Result<Option<&[u8]>> {
        if self.next >= self.view.geometry().chunks {
            return Ok(None);
        }
        let data = self.view.checked_chunk(self.next)?;
        self.next += 1;
        Ok(Some(data))
    }
}

/// A volume read from a stream. [`VolumeStream::open`] reads and checks
/// the preamble, header and header checksum, and the limits on what the
/// header implies, before anything of the payload is read or allocated;
/// [`ChunkReader::next_chunk`] then reads one chunk at a time, checking
/// its checksum, and after the last one requires the stream to end.
/// A short stream is an [`Error::LengthMismatch`] naming the bytes that
/// came; so is one with bytes after the last chunk.
#[derive(Debug)]
pub struct VolumeStream<R: Read> {
    input: R,
    preamble: Preamble,
    header: Header,
    geometry: Geometry,
    next: u64,
    /// Bytes read so far.
    read: u64,
    buf: Vec<u8>,
}

impl<R: Read> VolumeStream<R> {
    /// Reads the header from `input` (which should be buffered or deliver
    /// large pieces) under `limits`.
    pub fn open(mut input: R, limits: &Limits) -> Result<Self> {
        let mut head = vec![0u8; PREAMBLE_BYTES];
        let got = read_full(&mut input, &mut head)?;
        if got < PREAMBLE_BYTES {
            return Err(Error::Truncated {
                what: "preamble",
                needed: PREAMBLE_BYTES as u64,
                found: got as u64,
            });
        }
        // The header length is capped by the limits before it is allocated.
        let pre = parse_preamble(&head, limits)?;
        let rest = pre.header_len as usize + CRC_BYTES;
        head.resize(PREAMBLE_BYTES + rest, 0);
        let got = read_full(&mut input, &mut head[PREAMBLE_BYTES..])?;
        if got < rest {
            return Err(Error::Truncated {
                what: "header",
                needed: (PREAMBLE_BYTES + rest) as u64,
                found: (PREAMBLE_BYTES + got) as u64,
            });
        }
        let (preamble, header) = parse_header(&head, limits)?;
        let geometry = Geometry::new(&header, preamble.header_len, limits)?;
        Ok(Self {
            input,
            preamble,
            header,
            geometry,
            next: 0,
            read: head.len() as u64,
            buf: Vec::new(),
        })
    }

    /// The preamble (version, header length).
    pub fn preamble(&self) -> &Preamble {
        &self.preamble
    }

    /// Bytes read from the stream so far.
    pub fn bytes_read(&self) -> u64 {
        self.read
    }

    /// Reads the rest of the volume, checking every chunk's checksum.
    pub fn verify(&mut self) -> Result<()> {
        while self.next_chunk()?.is_some() {}
        Ok(())
    }

    fn short(&self) -> Error {
        Error::LengthMismatch {
            expected: self.geometry.file_bytes,
            found: self.read,
        }
    }
}

impl<R: Read> ChunkReader for VolumeStream<R> {
    fn header(&self) -> &Header {
        &self.header
    }

    fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    fn next_chunk(&mut self) -> Result<Option<&[u8]>> {
        let g = self.geometry;
        if self.next == FAILED {
            return Err(Error::Io(std::io::Error::other(
                "the volume stream was refused earlier",
            )));
        }
        if self.next >= g.chunks {
            if self.next == g.chunks {
                // Exactly at the end: nothing may follow.
                let mut one = [0u8; 1];
                if read_full(&mut self.input, &mut one)? != 0 {
                    self.next = FAILED;
                    return Err(Error::LengthMismatch {
                        expected: g.file_bytes,
                        found: g.file_bytes + 1,
                    });
                }
                self.next += 1;
            }
            return Ok(None);
        }
        // Bounded by the file length the limits allowed.
        let len = (g.chunk_len(self.next) * g.record_bytes) as usize;
        self.buf.resize(len + CRC_BYTES, 0);
        let got = read_full(&mut self.input, &mut self.buf)?;
        self.read += got as u64;
        if got < self.buf.len() {
            self.next = FAILED;
            return Err(self.short());
        }
        let stored = u32::from_le_bytes([
            self.buf[len],
            self.buf[len + 1],
            self.buf[len + 2],
            self.buf[len + 3],
        ]);
        let computed = crc32fast::hash(&self.buf[..len]);
        if stored != computed {
            let chunk = self.next;
            self.next = FAILED;
            return Err(Error::ChunkChecksum {
                chunk,
                stored,
                computed,
            });
        }
        self.next += 1;
        Ok(Some(&self.buf[..len]))
    }
}

/// `VolumeStream::next` after a refusal: every later call fails too.
const FAILED: u64 = u64::MAX;

/// Reads until `buf` is full or the stream ends; the bytes read.
fn read_full(input: &mut impl Read, buf: &mut [u8]) -> Result<usize> {
    let mut at = 0;
    while at < buf.len() {
        match input.read(&mut buf[at..]) {
            Ok(0) => break,
            Ok(n) => at += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(Error::Io(e)),
        }
    }
    Ok(at)
}
