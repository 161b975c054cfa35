//! The crate's one error type.

use std::fmt;

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// What the scale-out can fail with, each on one line.
#[non_exhaustive]
#[derive(Debug)]
pub enum Error {
    /// An object-store URL that names no store this crate opens.
    StoreUrl(String),
    /// An object-store operation failed.
    Store {
        /// What was being done ("reading jobs/…/public/3").
        what: String,
        /// The store's reason.
        reason: String,
    },
    /// An object larger than the bound set for it.
    TooLarge {
        /// The object.
        what: String,
        /// Its size.
        bytes: u64,
        /// The bound.
        limit: u64,
    },
    /// A stored job or piece that does not decode, or whose bytes differ
    /// from what its task recorded.
    Corrupt(String),
    /// The task queue failed.
    Queue(crypt3d_queue::Error),
    /// Rendering or compositing failed.
    Protocol(crypt3d_protocol::Error),
    /// A task of the job failed on its last delivery, or the job was
    /// ended: the reason recorded.
    JobFailed(String),
    /// No task of the job finished within the job's lease: its workers
    /// are gone, or too few for the lease.
    Stalled {
        /// The lease, in seconds.
        lease_s: u64,
        /// Tasks finished, of all.
        done: u32,
        /// The job's tasks.
        tasks: u32,
    },
    /// The job was cancelled while it ran.
    Cancelled,
    /// A local file (the worker's cache) could not be written or read.
    Io(String),
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::StoreUrl(e) => write!(f, "not an object store: {e}"),
            Error::Store { what, reason } => write!(f, "object store: {what}: {reason}"),
            Error::TooLarge { what, bytes, limit } => {
                write!(f, "{what} has {bytes} bytes, over the bound of {limit}")
            }
            Error::Corrupt(e) => write!(f, "a stored piece of the job is damaged: {e}"),
            Error::Queue(e) => e.fmt(f),
            Error::Protocol(e) => e.fmt(f),
            Error::JobFailed(e) => write!(f, "the job failed on a worker: {e}"),
            Error::Stalled {
                lease_s,
                done,
                tasks,
            } => write!(
                f,
                "no task of the job finished within its lease of {lease_s} s \
                 ({done} of {tasks} done): are the workers running?"
            ),
            Error::Cancelled => f.write_str("the job was cancelled"),
            Error::Io(e) => write!(f, "worker cache: {e}"),
        }
    }
}

impl std::error::Error for Error {}

impl From<crypt3d_queue::Error> for Error {
    fn from(e: crypt3d_queue::Error) -> Self {
        Error::Queue(e)
    }
}

impl From<crypt3d_protocol::Error> for Error {
    fn from(e: crypt3d_protocol::Error) -> Self {
        Error::Protocol(e)
    }
}

impl From<crypt3d_render::Error> for Error {
    fn from(e: crypt3d_render::Error) -> Self {
        Error::Protocol(crypt3d_protocol::Error::Render(e))
    }
}
