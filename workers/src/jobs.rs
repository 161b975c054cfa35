//! What a job leaves in its cloud's object store for the workers, the
//! objects' keys, and the one computation a task is at each cloud.
//!
//! Keys name the job (its request's random id) and task numbers, which
//! are ranges of slots in permuted order: nothing names a pixel position.

use std::path::Path;

use crypt3d_core::{KeyStore, ServerKeyBundle};
use crypt3d_protocol::{
    PrivateShare,
    private::{self as proto_private, FinishKeys},
    public as proto_public, with_size,
};
use crypt3d_queue::Task;
use crypt3d_render::{
    SealSecretKey,
    messages::{MAX_REQUEST_BYTES, Message, PartialRenderHead, RenderRequest, wire},
    parties::{AccessPolicy, CompositingSeed, ImagePiece},
};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::{Error, Result, store::ObjectVersion};

/// The largest job description read back (the private cloud's holds one
/// ray length per pixel).
pub const MAX_JOB_BYTES: u64 = 256 << 20;

/// Where a job's objects live: everything of job `id` is under it.
pub fn job_prefix(id: &str) -> String {
    format!("jobs/{id}")
}

/// The job's description for its workers.
pub fn job_key(id: &str) -> String {
    format!("jobs/{id}/job")
}

/// The public cloud's piece of task `k`: its rays' samples.
pub fn rendered_key(id: &str, k: u32) -> String {
    format!("jobs/{id}/public/{k}")
}

/// The private cloud's input of task `k`: the same rays' samples, as
/// received.
pub fn partial_key(id: &str, k: u32) -> String {
    format!("jobs/{id}/partial/{k}")
}

/// The private cloud's piece of task `k`: its pixels.
pub fn image_key(id: &str, k: u32) -> String {
    format!("jobs/{id}/image/{k}")
}

/// What a worker records for a task it finished: the size and SHA-256 of
/// the piece it stored, so that the gatherer takes only that piece.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PieceRecord {
    /// Bytes of the piece.
    pub bytes: u64,
    /// Its SHA-256.
    pub sha256: [u8; 32],
}

impl PieceRecord {
    /// The record of `piece`.
    pub fn of(piece: &[u8]) -> Self {
        Self {
            bytes: piece.len() as u64,
            sha256: Sha256::digest(piece).into(),
        }
    }

    /// Whether `piece` is the one recorded.
    pub fn matches(&self, piece: &[u8]) -> bool {
        *self == Self::of(piece)
    }
}

/// A render job at the public cloud, for its workers: the request, the
/// requesting user's server keys (the public cloud's own Key Store row),
/// and where the volume is. Access was checked by the API server when it
/// wrote this. The keys are zeroized on drop.
#[derive(Serialize, Deserialize)]
pub struct PublicJob {
    /// The encoded render request.
    pub request: Vec<u8>,
    /// The requesting user.
    pub user: String,
    /// The modulus size.
    pub bits: u32,
    /// The user's server key bundle, encoded.
    pub server_keys: Vec<u8>,
    /// The volume's object key.
    pub volume: String,
    /// Its version when the job was made.
    pub version: ObjectVersion,
}

impl Drop for PublicJob {
    fn drop(&mut self) {
        zeroize::Zeroize::zeroize(&mut self.server_keys);
    }
}

impl std::fmt::Debug for PublicJob {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PublicJob")
            .field("user", &self.user)
            .field("bits", &self.bits)
            .field("volume", &self.volume)
            .finish_non_exhaustive()
    }
}

impl PublicJob {
    /// Task `task`'s rays rendered from the volume's copy at `volume`
    /// (its checksums checked first when `verify`).
    pub fn render(
        &self,
        seal: &SealSecretKey,
        volume: &Path,
        verify: bool,
        task: &Task,
        progress: impl FnMut(u64, u64),
    ) -> Result<Vec<u8>> {
        let range = task_range(task)?;
        with_size!(
            self.bits,
            render_at,
            (self, seal, volume, verify, range, progress)
        )
    }
}

fn render_at<const H: usize, const L: usize, const W: usize>(
    job: &PublicJob,
    seal: &SealSecretKey,
    volume: &Path,
    verify: bool,
    range: (usize, usize),
    progress: impl FnMut(u64, u64),
) -> Result<Vec<u8>> {
    let keys: ServerKeyBundle<W> = postcard::from_bytes(&job.server_keys)
        .map_err(|e| Error::Corrupt(format!("the job's server keys: {e}")))?;
    let mut store = KeyStore::<W>::new();
    store
        .insert(&job.user, keys)
        .map_err(|e| Error::Corrupt(format!("the job's server keys: {e}")))?;
    let mut policy = AccessPolicy::new();
    policy.allow(&job.user);
    let req = RenderRequest::decode(&job.request, MAX_REQUEST_BYTES)?;
    Ok(proto_public::render_stored_slots::<H, L, W>(
        volume, &store, &policy, seal, &req, range, verify, progress,
    )?)
}

/// A render job at the private cloud, for its workers: the partial
/// render's head, the user's private share (the private cloud's own users
/// row) and the render's compositing seed. Zeroized on drop.
#[derive(Serialize, Deserialize)]
pub struct PrivateJob {
    /// The partial render's head, as it came.
    pub head: wire::PartialRenderHead,
    /// The modulus size.
    pub bits: u32,
    /// The user's private share, encoded.
    pub share: Vec<u8>,
    /// The render's one compositing seed.
    pub seed: CompositingSeed,
}

impl Drop for PrivateJob {
    fn drop(&mut self) {
        zeroize::Zeroize::zeroize(&mut self.share);
    }
}

impl std::fmt::Debug for PrivateJob {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PrivateJob")
            .field("user", &self.head.header.user)
            .field("bits", &self.bits)
            .finish_non_exhaustive()
    }
}

impl PrivateJob {
    /// The validated head.
    pub fn head(&self) -> Result<PartialRenderHead> {
        Ok(PartialRenderHead::try_from(self.head.clone())?)
    }

    /// Task `task`'s rays composited from their samples, as the encoded
    /// [`ImagePiece`].
    pub fn composite(
        &self,
        task: &Task,
        samples: &[u8],
        progress: impl FnMut(u64, u64),
    ) -> Result<Vec<u8>> {
        let head = self.head()?;
        let range = task_range(task)?;
        let piece: ImagePiece = with_size!(
            self.bits,
            composite_at,
            (self, &head, range, samples, progress)
        )?;
        postcard::to_allocvec(&piece).map_err(|e| Error::Corrupt(e.to_string()))
    }

    /// The users' keys the gatherer assembles with (this job's user's).
    pub(crate) fn keys<const H: usize, const L: usize, const W: usize>(
        &self,
    ) -> Result<FinishKeys<H, L, W>> {
        let share: PrivateShare<H, L, W> = postcard::from_bytes(&self.share)
            .map_err(|e| Error::Corrupt(format!("the job's private share: {e}")))?;
        let mut keys = FinishKeys::default();
        keys.serve(self.head.header.user.clone(), share);
        Ok(keys)
    }
}

fn composite_at<const H: usize, const L: usize, const W: usize>(
    job: &PrivateJob,
    head: &PartialRenderHead,
    range: (usize, usize),
    samples: &[u8],
    progress: impl FnMut(u64, u64),
) -> Result<ImagePiece> {
    Ok(proto_private::composite_piece::<H, L, W>(
        job.keys::<H, L, W>()?,
        head,
        &job.seed,
        range,
        samples,
        progress,
    )?)
}

/// A task's slots as `(first, count)` in memory's sizes.
fn task_range(task: &Task) -> Result<(usize, usize)> {
    match (
        usize::try_from(task.first_slot),
        usize::try_from(task.slots),
    ) {
        (Ok(f), Ok(n)) => Ok((f, n)),
        _ => Err(Error::Corrupt(
            "a task's slots past this machine's memory".into(),
        )),
    }
}

/// The slot ranges `(first, count)` of a job of `rays` rays in tasks of
/// `per_task` rays (the last may be shorter).
pub fn split(rays: u64, per_task: u64) -> Vec<(u64, u64)> {
    let per = per_task.max(1);
    (0..rays.div_ceil(per))
        .map(|k| (k * per, per.min(rays - k * per)))
        .collect()
}
