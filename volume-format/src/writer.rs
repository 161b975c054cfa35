//! Streaming, crash-safe writing.

use std::{
    fs::{self, File, OpenOptions},
    io::{BufWriter, Seek, SeekFrom, Write},
    path::{Path, PathBuf},
};

use crate::{Error, Geometry, Header, Limits, Result};

/// The temporary file a writer for `path` fills before renaming it into
/// place: `.<name>.<pid>.partial` in the same directory.
pub fn temp_path_for(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map_or_else(|| "volume".into(), |n| n.to_string_lossy().into_owned());
    let tmp = format!(".{name}.{}.partial", std::process::id());
    path.with_file_name(tmp)
}

/// Encodes a volume to any byte sink, record by record, with memory that
/// does not grow with the volume: the header on creation, then records and
/// a checksum after each chunk. [`VolumeWriter`] wraps it for files.
#[derive(Debug)]
pub struct VolumeEncoder<W: Write> {
    out: W,
    geometry: Geometry,
    written: u64,
    in_chunk: u64,
    crc: crc32fast::Hasher,
}

impl<W: Write> VolumeEncoder<W> {
    /// Validates and writes the preamble, header and header checksum.
    pub fn new(out: W, header: &Header) -> Result<Self> {
        Self::with_magic(out, header, false)
    }

    /// As `new`; with `pending`, the first eight bytes are
    /// [`crate::PENDING_MAGIC`] instead of the magic, so that the file cannot
    /// verify until the writer patches them.
    pub(crate) fn with_magic(mut out: W, header: &Header, pending: bool) -> Result<Self> {
        let mut head = header.encode()?;
        if pending {
            head[..8].copy_from_slice(&crate::PENDING_MAGIC);
        }
        let header_len = u32::try_from(head.len() - crate::PREAMBLE_BYTES - crate::CRC_BYTES)
            .map_err(|_| Error::HeaderTooLarge {
                found: head.len() as u64,
                limit: u64::from(crate::HEADER_HARD_CAP),
            })?;
        let limits = Limits {
            max_header_bytes: crate::HEADER_HARD_CAP,
            max_voxels: u64::MAX,
            max_file_bytes: u64::MAX,
        };
        let geometry = Geometry::new(header, header_len, &limits)?;
        out.write_all(&head)?;
        Ok(Self {
            out,
            geometry,
            written: 0,
            in_chunk: 0,
            crc: crc32fast::Hasher::new(),
        })
    }

    /// Sizes and offsets of the file being written.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// Records written so far.
    pub fn written(&self) -> u64 {
        self.written
    }

    /// Appends the next voxel's record (x fastest).
    pub fn write_record(&mut self, record: &[u8]) -> Result<()> {
        if record.len() as u64 != self.geometry.record_bytes {
            return Err(Error::RecordSize {
                expected: self.geometry.record_bytes as usize,
                found: record.len(),
            });
        }
        if self.written >= self.geometry.voxels {
            return Err(Error::VoxelCount {
                expected: self.geometry.voxels,
                written: self.written + 1,
            });
        }
        self.out.write_all(record)?;
        self.crc.update(record);
        self.written += 1;
        self.in_chunk += 1;
        if self.in_chunk == self.geometry.chunk_voxels || self.written == self.geometry.voxels {
            let crc = std::mem::take(&mut self.crc).finalize();
            self.out.write_all(&crc.to_le_bytes())?;
            self.in_chunk = 0;
        }
        Ok(())
    }

    /// Appends consecutive records (x fastest) at once: `records` holds a
    /// whole number of records. The same file as one
    /// [`VolumeEncoder::write_record`] per record.
    pub fn write_records(&mut self, records: &[u8]) -> Result<()> {
        let rb = self.geometry.record_bytes as usize;
        if rb == 0 || !records.len().is_multiple_of(rb) {
            return Err(Error::RecordSize {
                expected: rb,
                found: records.len() % rb.max(1),
            });
        }
        let count = (records.len() / rb) as u64;
        if self.written + count > self.geometry.voxels {
            return Err(Error::VoxelCount {
                expected: self.geometry.voxels,
                written: self.written + count,
            });
        }
        let mut rest = records;
        while !rest.is_empty() {
            // Up to the end of the current chunk (the last chunk ends with
            // the volume, which the count check above bounds).
            let room = (self.geometry.chunk_voxels - self.in_chunk) as usize;
            let take = room.min(rest.len() / rb) * rb;
            let (part, tail) = rest.split_at(take);
            self.out.write_all(part)?;
            self.crc.update(part);
            self.written += (take / rb) as u64;
            self.in_chunk += (take / rb) as u64;
            if self.in_chunk == self.geometry.chunk_voxels || self.written == self.geometry.voxels {
                let crc = std::mem::take(&mut self.crc).finalize();
                self.out.write_all(&crc.to_le_bytes())?;
                self.in_chunk = 0;
            }
            rest = tail;
        }
        Ok(())
    }

    /// The sink (to flush or sync what was written so far).
    pub(crate) fn sink_mut(&mut self) -> &mut W {
        &mut self.out
    }

    /// Checks that every record was written and returns the sink.
    pub fn finish(self) -> Result<W> {
        if self.written != self.geometry.voxels {
            return Err(Error::VoxelCount {
                expected: self.geometry.voxels,
                written: self.written,
            });
        }
        Ok(self.out)
    }
}

/// Writes a volume file record by record with memory that does not grow
/// with the volume.
///
/// Records go to a temporary file in the target's directory that starts
/// with [`crate::PENDING_MAGIC`]; `finish` checks the record count, flushes
/// and fsyncs, writes the real magic, fsyncs again, renames the file into
/// place and fsyncs the directory. A writer dropped before `finish` (an error, a
/// panic, a crash) removes its temporary file, and in every case the target
/// path is either untouched or a complete file: never one that verifies
/// while incomplete.
#[derive(Debug)]
pub struct VolumeWriter {
    enc: Option<VolumeEncoder<BufWriter<File>>>,
    geometry: Geometry,
    tmp: PathBuf,
    path: PathBuf,
    /// Whether the temporary file still needs removing on drop.
    armed: bool,
}

impl VolumeWriter {
    /// Starts writing a file with this header at `path`.
    pub fn create(path: &Path, header: &Header) -> Result<Self> {
        header.encode()?; // refuse an invalid header before touching the disk
        let tmp = temp_path_for(path);
        // A stale temporary file of an earlier process with this id is
        // replaced; the new one is created exclusively (a link planted at
        // its name is not followed) and owner-only: it holds ciphertexts.
        let _ = fs::remove_file(&tmp);
        let mut opts = OpenOptions::new();
        opts.write(true).create_new(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            opts.mode(0o600);
        }
        let file = opts.open(&tmp)?;
        // The header goes to the file at once: from here on a crash leaves
        // a file that says it was never finished.
        let enc =
            match VolumeEncoder::with_magic(BufWriter::with_capacity(1 << 20, file), header, true)
                .and_then(|mut enc| {
                    enc.sink_mut().flush()?;
                    Ok(enc)
                }) {
                Ok(enc) => enc,
                Err(e) => {
                    let _ = fs::remove_file(&tmp);
                    return Err(e);
                }
            };
        Ok(Self {
            geometry: *enc.geometry(),
            enc: Some(enc),
            tmp,
            path: path.to_path_buf(),
            armed: true,
        })
    }

    fn enc(&mut self) -> Result<&mut VolumeEncoder<BufWriter<File>>> {
        self.enc.as_mut().ok_or(Error::VoxelCount {
            expected: 0,
            written: 0,
        })
    }

    /// Sizes and offsets of the file being written.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// Records written so far.
    pub fn written(&self) -> u64 {
        self.enc.as_ref().map_or(0, VolumeEncoder::written)
    }

    /// Appends the next voxel's record (x fastest).
    pub fn write_record(&mut self, record: &[u8]) -> Result<()> {
        self.enc()?.write_record(record)
    }

    /// Appends consecutive records at once ([`VolumeEncoder::write_records`]).
    pub fn write_records(&mut self, records: &[u8]) -> Result<()> {
        self.enc()?.write_records(records)
    }

    /// Flushes what was written so far and asks the system to make it
    /// durable (`fdatasync`), so that [`VolumeWriter::finish`] has less
    /// left to wait for. The file stays incomplete-looking until `finish`.
    pub fn sync_data(&mut self) -> Result<()> {
        let out = self.enc()?.sink_mut();
        out.flush()?;
        out.get_ref().sync_data()?;
        Ok(())
    }

    /// Checks that every record was written, makes the file durable and
    /// moves it into place (replacing any file of that name atomically).
    pub fn finish(mut self) -> Result<()> {
        let enc = self.enc.take().ok_or(Error::VoxelCount {
            expected: 0,
            written: 0,
        })?;
        let result = (|| -> Result<()> {
            let mut file = enc
                .finish()?
                .into_inner()
                .map_err(|e| Error::Io(e.into_error()))?;
            // Make every record durable first, then the real magic: a crash
            // at any earlier point leaves a file that cannot verify.
            file.sync_all()?;
            file.seek(SeekFrom::Start(0))?;
            file.write_all(&crate::MAGIC)?;
            file.sync_all()?;
            drop(file);
            fs::rename(&self.tmp, &self.path)?;
            Ok(())
        })();
        if let Err(e) = result {
            let _ = fs::remove_file(&self.tmp);
            self.armed = false;
            return Err(e);
        }
        self.armed = false;
        if let Some(dir) = self.path.parent() {
            let dir = if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            };
            // Durability of the rename; not every platform can open a directory.
            if let Ok(d) = File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(())
    }
}

impl Drop for VolumeWriter {
    fn drop(&mut self) {
        if self.armed {
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

/// Streams `input` (a parsed file's [`crate::VolumeView::chunk_reader`]
/// or a [`crate::VolumeStream`]) into a new file at `path` with header `header` (same
/// dimensions and layout, typically another stage), one chunk at a time:
/// `f(first_voxel, records_in, records_out)` fills the output records of
/// each chunk (`records_out` is zeroed, `record_bytes` per voxel).
/// `progress(done, total)` is called after each chunk, counting voxels. Memory: two chunks.
/// `f` may fail with its own error type, which then aborts the transform
/// (leaving no output file).
pub fn transform<E: From<Error>>(
    mut input: impl crate::ChunkReader,
    path: &Path,
    header: &Header,
    mut f: impl FnMut(u64, &[u8], &mut [u8]) -> std::result::Result<(), E>,
    mut progress: impl FnMut(u64, u64),
) -> std::result::Result<(), E> {
    let ih = input.header();
    if ih.dims != header.dims
        || ih.layout != header.layout
        || ih.modulus_bits != header.modulus_bits
    {
        return Err(Error::WrongKind {
            expected: "file of the same dimensions, layout and modulus size",
            found: "different one",
        }
        .into());
    }
    let mut w = BackgroundWriter::new(VolumeWriter::create(path, header)?);
    let g = *input.geometry();
    let mut c = 0;
    while let Some(data) = input.next_chunk()? {
        let mut out = w.buffer();
        out.resize(data.len(), 0);
        f(c * g.chunk_voxels, data, &mut out)?;
        w.write_records(out)?;
        c += 1;
        progress((c * g.chunk_voxels).min(g.voxels), g.voxels);
    }
    Ok(w.finish()?)
}

/// A [`VolumeWriter`] on its own thread: [`BackgroundWriter::write_records`]
/// hands a buffer of whole records over and returns at once, so the next
/// chunk is computed while this one is written; every
/// [`BackgroundWriter::SYNC_BYTES`] written it also starts making them
/// durable, so that the final `fsync` has little left. The file is the one
/// the writer would write; an error is returned by the next call, and
/// dropping the writer (after an error) waits for the thread and removes
/// the temporary file, as the writer does.
#[derive(Debug)]
pub struct BackgroundWriter {
    tx: Option<std::sync::mpsc::SyncSender<Vec<u8>>>,
    free: std::sync::mpsc::Receiver<Vec<u8>>,
    thread: Option<std::thread::JoinHandle<Result<VolumeWriter>>>,
}

impl BackgroundWriter {
    /// Bytes between two `fdatasync`s of the thread.
    pub const SYNC_BYTES: u64 = 8 << 20;

    /// Moves `w` to a writing thread.
    pub fn new(mut w: VolumeWriter) -> Self {
        use std::sync::mpsc::sync_channel;
        // One buffer queued while one is written; used buffers come back.
        let (tx, rx) = sync_channel::<Vec<u8>>(1);
        let (back, free) = sync_channel::<Vec<u8>>(2);
        let thread = std::thread::spawn(move || -> Result<VolumeWriter> {
            let mut since_sync = 0u64;
            for mut buf in rx {
                w.write_records(&buf)?;
                since_sync += buf.len() as u64;
                if since_sync >= Self::SYNC_BYTES {
                    w.sync_data()?;
                    since_sync = 0;
                }
                buf.clear();
                let _ = back.try_send(buf);
            }
            Ok(w)
        });
        Self {
            tx: Some(tx),
            free,
            thread: Some(thread),
        }
    }

    /// An empty buffer to fill (one the thread has finished with, when
    /// there is one).
    pub fn buffer(&self) -> Vec<u8> {
        self.free.try_recv().unwrap_or_default()
    }

    /// Queues `records` (a whole number of records) to be written.
    pub fn write_records(&mut self, records: Vec<u8>) -> Result<()> {
        let sent = self.tx.as_ref().map(|tx| tx.send(records));
        match sent {
            Some(Ok(())) => Ok(()),
            // The thread stopped: it failed, and says why.
            _ => Err(self.join().err().unwrap_or_else(stopped)),
        }
    }

    /// Waits for the queued records, then [`VolumeWriter::finish`].
    pub fn finish(mut self) -> Result<()> {
        self.join()?.finish()
    }

    fn join(&mut self) -> Result<VolumeWriter> {
        self.tx = None;
        match self.thread.take().map(std::thread::JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(Error::Io(std::io::Error::other(
                "the volume writing thread panicked",
            ))),
            None => Err(stopped()),
        }
    }
}

fn stopped() -> Error {
    Error::Io(std::io::Error::other(
        "the volume writing thread has stopped",
    ))
}

impl Drop for BackgroundWriter {
    fn drop(&mut self) {
        // Closing the queue ends the thread; its writer, dropped unfinished,
        // removes the temporary file before this returns.
        let _ = self.join();
    }
}
