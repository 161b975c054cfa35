//! Volume Outsourcer: encrypts V′ with the owner's encryption keys (no
//! secret share needed) into a user-encrypted volume file.

use std::path::{Path, PathBuf};

use crypt3d_core::FixedPoint;
use crypt3d_format::Layout;
use crypt3d_render::{
    Classified, ScalarVolume, Shading, TransferFunction, classify,
    messages::SLOT_BITS,
    parties::{Writer, encrypt_volume},
    shepp_logan,
};

use crate::{Error, Result, Rng, fsio, fsio::Staged, user::UserDir};

/// Where the outsourcer's scalar volume comes from.
#[derive(Debug, Clone)]
#[non_exhaustive]
pub enum Source {
    /// A file (or DICOM series directory) read by `crypt3d-readers`.
    File(PathBuf),
    /// The built-in Shepp–Logan phantom of this many voxels per side.
    Phantom(usize),
    /// The built-in CT-like head phantom (HU) of this many voxels per side.
    Head(usize),
    /// A volume already in memory (from `crypt3d_readers::from_array`, say).
    Loaded(ScalarVolume),
}

/// What V′ is made with: a transfer function (a preset name or a file in
/// the text format; default `mri-head` for files, `phantom` for the
/// phantom), the shading (default [`Shading::default`], or none), and
/// whether to crop to the visible voxels.
#[derive(Debug, Clone, Default)]
pub struct Looks {
    /// Preset name or path of a transfer-function file.
    pub transfer_function: Option<String>,
    /// No shading.
    pub no_shading: bool,
    /// Shading terms and light (default: [`Shading::default`]).
    pub shading: Option<Shading>,
    /// Crop the volume to the box of its visible voxels (after
    /// classification) before encrypting: smaller files, less work per
    /// ray, and the box's size and place become public (SECURITY.md).
    pub crop: bool,
}

/// V′, ready to encrypt, with what its header should record and what the
/// user should be told.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// The classified volume.
    pub volume: Classified,
    /// Header metadata: `transfer_function`, `shading`, `orientation`
    /// (when not the identity), `cropped_from` (when cropped).
    pub metadata: Vec<(String, String)>,
    /// One-line notes: what the reader skipped or assumed, the crop.
    pub notes: Vec<String>,
    /// One-line warnings: a transfer function that leaves (almost) nothing
    /// visible, or everything opaque.
    pub warnings: Vec<String>,
}

/// Largest transfer-function file read.
const MAX_TF_BYTES: u64 = 1 << 20;

/// Checks `looks` for `source` as [`prepare`] does first (the transfer
/// function found and parsed, the shading's terms in range), without
/// reading the volume: a command checks it before any expensive step.
pub fn check_looks(source: &Source, looks: &Looks) -> Result<()> {
    chosen_looks(source, looks).map(|_| ())
}

/// The transfer function and shading `looks` names for `source`, checked.
fn chosen_looks(source: &Source, looks: &Looks) -> Result<(TransferFunction, Option<Shading>)> {
    let default_tf = match source {
        Source::File(_) | Source::Loaded(_) => "mri-head",
        Source::Phantom(_) => "phantom",
        Source::Head(_) => "ct-skin",
    };
    let name = looks.transfer_function.as_deref().unwrap_or(default_tf);
    let tf = match TransferFunction::preset(name) {
        Some(tf) => tf,
        None => {
            let path = Path::new(name);
            let bytes = fsio::read_limited(path, "transfer function", MAX_TF_BYTES).map_err(
                |e| match e {
                    Error::Missing { .. } => Error::Missing {
                        what: "transfer function (neither a preset nor a file)",
                        path: path.to_path_buf(),
                    },
                    e => e,
                },
            )?;
            let text = String::from_utf8(bytes).map_err(|_| Error::Corrupted {
                path: path.to_path_buf(),
                what: "transfer function text",
            })?;
            TransferFunction::from_text(&text)?
        }
    };
    let shading = (!looks.no_shading).then(|| looks.shading.unwrap_or_default());
    if let Some(s) = &shading {
        s.validate()?;
    }
    Ok((tf, shading))
}

/// Data preparation (the 3DCrypt paper's pipeline): reads the scalar volume, classifies it with
/// the transfer function and shades it, giving V′ and the metadata the
/// volume header records. The transfer function and shading are checked
/// before the volume is read, so a bad one fails first.
pub fn prepare(source: &Source, looks: &Looks) -> Result<Prepared> {
    let (tf, shading) = chosen_looks(source, looks)?;
    let read;
    let (vol, mut notes) = match source {
        Source::File(p) => {
            let (v, notes) = crypt3d_readers::read_any_noted(p).map_err(Error::Input)?;
            read = v;
            (&read, notes)
        }
        Source::Phantom(n) => {
            read = shepp_logan(*n);
            (&read, Vec::new())
        }
        Source::Head(n) => {
            read = crypt3d_render::head_phantom(*n);
            (&read, Vec::new())
        }
        Source::Loaded(v) => {
            let notes = if v.orientation().is_none() {
                vec![crypt3d_readers::NO_ORIENTATION_NOTE.to_string()]
            } else {
                Vec::new()
            };
            (v, notes)
        }
    };
    // A relative (percentile) window is fixed on this volume, and recorded so.
    let tf = tf.resolve(vol);
    let mut v = classify(vol, &tf, shading.as_ref())?;
    let warnings: Vec<String> = v.opacity_counts().warning().into_iter().collect();
    let mut meta = vec![("transfer_function".to_string(), tf.to_text())];
    if let Some(s) = shading {
        meta.push(("shading".to_string(), s.to_text()));
    }
    if looks.crop {
        match v.visible_box() {
            Some(b) if b != ([0; 3], v.dims.map(|d| d - 1)) => {
                let before = v.dims;
                if let Some(c) = v.crop(b) {
                    notes.push(format!(
                        "cropped to the visible voxels: {}x{}x{} of {}x{}x{}, from voxel {},{},{}",
                        c.dims[0],
                        c.dims[1],
                        c.dims[2],
                        before[0],
                        before[1],
                        before[2],
                        b.0[0],
                        b.0[1],
                        b.0[2]
                    ));
                    meta.push((
                        "cropped_from".to_string(),
                        format!(
                            "{} {} {} {} {} {}",
                            before[0], before[1], before[2], b.0[0], b.0[1], b.0[2]
                        ),
                    ));
                    v = c;
                }
            }
            Some(_) => notes.push("nothing to crop: visible voxels reach every face".to_string()),
            None => notes.push("nothing to crop to: no voxel is visible".to_string()),
        }
    }
    if !v.orientation.is_identity() {
        meta.push((
            crypt3d_render::sampling::ORIENTATION_KEY.to_string(),
            v.orientation.to_text(),
        ));
    }
    Ok(Prepared {
        volume: v,
        metadata: meta,
        notes,
        warnings,
    })
}

/// Exact bytes of the file [`pack`] writes for `v` (checked against the
/// free space before any work).
pub fn packed_bytes(
    v: &Classified,
    layout: Layout,
    modulus_bits: u32,
    owner: &str,
    metadata: &[(String, String)],
) -> Result<u64> {
    let dims = v.dims.map(|d| u32::try_from(d).unwrap_or(u32::MAX));
    crypt3d_format::volume_file_bytes(dims, layout, modulus_bits, owner, metadata)
        .map_err(|e| Error::Render(e.into()))
}

/// How `pack` encrypts a volume.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Ingest {
    /// Under the owner's encryption keys (`keys.3dk`): a user-encrypted
    /// volume, re-encrypted by the public cloud at `store` (the paper's).
    #[default]
    TwoStage,
    /// Under the master public keys of a trusted writer (`writer.3dk`): a
    /// server-encrypted volume, which the public cloud validates at
    /// `store` and re-encrypts nothing.
    Direct,
}

/// `pack`: encrypts `v` for owner `user` (whose key file must name it) and
/// writes the volume file `out` atomically, under `user`'s encryption keys
/// or, with [`Ingest::Direct`], under the master public keys of its writer
/// key file. The size is the key file's. `progress(done, total)` counts
/// voxels.
#[allow(clippy::too_many_arguments)]
pub fn pack(
    v: &Classified,
    user_dir: &UserDir,
    (user, ingest): (&str, Ingest),
    layout: Layout,
    metadata: &[(String, String)],
    out: &Path,
    rng: &mut Rng,
    progress: impl FnMut(u64, u64),
) -> Result<()> {
    let bits = match ingest {
        Ingest::TwoStage => user_dir.bits()?,
        Ingest::Direct => user_dir.writer_bits()?,
    };
    crate::with_size!(
        bits,
        pack_at,
        (
            v,
            user_dir,
            (user, ingest),
            layout,
            metadata,
            out,
            rng,
            progress
        )
    )
}

#[allow(clippy::too_many_arguments)]
fn pack_at<const H: usize, const L: usize, const W: usize>(
    v: &Classified,
    user_dir: &UserDir,
    (user, ingest): (&str, Ingest),
    layout: Layout,
    metadata: &[(String, String)],
    out: &Path,
    rng: &mut Rng,
    progress: impl FnMut(u64, u64),
) -> Result<()> {
    // Loaded before anything is written: a wrong key file fails first.
    let (owner_keys, master_keys);
    let (params, writer) = match ingest {
        Ingest::TwoStage => {
            let (p, k) = user_dir.load::<H, L, W>(user)?;
            owner_keys = k;
            (p, Writer::Owner(owner_keys.encryption()))
        }
        Ingest::Direct => {
            let (p, k) = user_dir.load_writer::<H, L>(user)?;
            master_keys = k;
            (p, Writer::Master(&master_keys))
        }
    };
    let staged = Staged::new(out)?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty())
        && std::fs::symlink_metadata(dir).is_err()
    {
        fsio::ensure_private_dir(dir)?;
    }
    let bytes = packed_bytes(
        v,
        layout,
        crypt3d_core::Params::<H, L>::MODULUS_BITS,
        user,
        metadata,
    )?;
    fsio::check_space(
        staged.staging.parent().unwrap_or(Path::new(".")),
        "the volume file",
        bytes,
    )?;
    encrypt_volume(
        v,
        &params,
        writer,
        user,
        metadata,
        layout,
        &FixedPoint::DEFAULT,
        SLOT_BITS,
        &staged.staging,
        rng,
        progress,
    )?;
    staged.commit(out)
}
