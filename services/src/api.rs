//! The JSON bodies of the servers' endpoints, typed: the servers write
//! them and the clients (and the browser viewer's page) read them, so a
//! field cannot be renamed on one side only. Binary bodies (volumes,
//! messages) are the formats' own.

use serde::{Deserialize, Serialize};

use crypt3d_protocol::public::VolumeInfo;

/// `GET /health`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Health {
    /// `ok`.
    pub status: String,
    /// `public` or `private`.
    pub role: String,
}

/// A refusal (any status ≥ 400): one line, the reason.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Refusal {
    /// Why.
    pub error: String,
}

/// `POST /v1/admin/users/NAME` answered: the user is enrolled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Enrolled {
    /// Always true.
    pub enrolled: bool,
}

/// `DELETE /v1/admin/users/NAME` answered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Revoked {
    /// Always true.
    pub revoked: bool,
    /// The user's jobs that were failed (the public cloud's count; the
    /// private cloud gives none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jobs_failed: Option<u64>,
}

/// `POST`/`DELETE /v1/admin/writers/NAME` answered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Changed {
    /// Always true.
    pub changed: bool,
}

/// `PUT /v1/volumes/NAME` answered: the volume is stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Uploaded {
    /// Its name.
    pub volume: String,
    /// Whether it replaced a volume of that name.
    pub replaced: bool,
    /// Who may render it now.
    pub allowed: Vec<String>,
    /// What its header says.
    pub info: VolumeInfo,
    /// Bytes received.
    pub uploaded_bytes: u64,
}

/// `POST /v1/volumes/NAME/policy`: who to allow and deny.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PolicyChange {
    /// Users to allow.
    #[serde(default)]
    pub allow: Vec<String>,
    /// Users to deny (denying the owner does nothing).
    #[serde(default)]
    pub deny: Vec<String>,
}

/// `POST /v1/volumes/NAME/policy` answered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grants {
    /// The volume.
    pub volume: String,
    /// Who may render it now.
    pub allowed: Vec<String>,
}

/// `GET /v1/volumes` answered: what the caller may render.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VolumeList {
    /// In name order.
    pub volumes: Vec<VolumeEntry>,
}

/// A volume a user may render, as the public cloud lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VolumeEntry {
    /// Its name.
    pub name: String,
    /// Its owner.
    pub owner: String,
    /// Voxels along x, y, z.
    pub dims: [u32; 3],
    /// Voxel spacing.
    pub spacing: [f32; 3],
    /// `shared` or `per-voxel`.
    pub layout: String,
    /// Bits of n.
    pub modulus_bits: u32,
    /// Directions of its index axes in patient space (text form); absent
    /// for the identity.
    #[serde(default)]
    pub orientation: Option<String>,
}

impl VolumeEntry {
    /// The entry of a stored volume `name` whose header says `info`.
    pub fn of(name: &str, info: &VolumeInfo) -> Self {
        Self {
            name: name.into(),
            owner: info.owner.clone(),
            dims: info.dims,
            spacing: info.spacing,
            layout: info.layout.clone(),
            modulus_bits: info.modulus_bits,
            orientation: info.orientation.clone(),
        }
    }

    /// Its orientation (the identity when absent or unreadable: the public
    /// cloud renders with the stored file's own).
    pub fn orientation(&self) -> crypt3d_render::Orientation {
        crypt3d_render::Orientation::from_text_or_identity(self.orientation.as_deref())
    }

    /// Its physical size along its index axes, `(d − 1)·spacing`.
    pub fn extent(&self) -> [f64; 3] {
        crypt3d_render::sampling::physical_extent(self.dims, self.spacing)
    }
}

/// `POST /v1/volumes/NAME/render` answered: the job is queued.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Accepted {
    /// Its id (the request's, in hex).
    pub job: String,
    /// `queued`.
    pub state: String,
}

/// `GET /v1/jobs/ID` at either cloud: where the job stands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobStatus {
    /// Its id.
    pub job: String,
    /// The volume (the public cloud's; empty at the private cloud).
    pub volume: String,
    /// `per-sample` or `per-pixel`.
    pub mode: String,
    /// The state's name (`crypt3d_protocol::jobs`).
    pub state: String,
    /// Work done.
    pub done: u64,
    /// Work in all (0 until known).
    pub total: u64,
    /// Samples its partial render holds (once rendered).
    pub samples: u64,
    /// Why it failed.
    pub error: Option<String>,
}

/// `GET /v1/private/next` answered: the job the private cloud claimed,
/// if any, and the lease it must renew.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Claim {
    /// The job, or none within the wait.
    pub job: Option<String>,
    /// Seconds the claim lasts without a renewal.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lease_s: Option<f64>,
}

/// `POST /v1/private/restarted` answered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Released {
    /// Jobs whose claims went back.
    pub released: u64,
}

/// `POST /v1/private/done/ID`: the private cloud's report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DoneReport {
    /// Why it failed; none: it finished.
    #[serde(default)]
    pub error: Option<String>,
}

/// `POST /v1/private/pixels/ID` answered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Predecrypted {
    /// Always true.
    pub predecrypted: bool,
}

/// An acknowledgement (`POST /v1/private/lease/ID`, `…/done/ID`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ack {
    /// Always true.
    pub ok: bool,
}
