//! Volume Outsourcer: encrypts V′ with the owner's encryption keys (no
//! secret share needed) into a user-encrypted volume file.

use std::path::{Path, PathBuf};

use crypt3d_core::FixedPoint;
use crypt3d_format::Layout;
use crypt3d_render::{
    Classified, Shading, TransferFunction, classify,
    messages::SLOT_BITS,
    parties::{Writer, encrypt_volume},
    shepp_logan,
};

use crate::{Error, Result, Rng, fsio, fsio::Staged, user::UserDir};

/// Where the outsourcer's scalar volume comes from.
#[derive(Debug, Clone)]
pub enum Source {
    /// A file (or DICOM series directory) read by `crypt3d-readers`.
    File(PathBuf),
    /// The built-in Shepp–Logan phantom of this many voxels per side.
    Phantom(usize),
}

/// What V′ is made with: a transfer function (a preset name or a file in
/// the text format; default `mri-head` for files, `phantom` for the
/// phantom) and whether to shade.
#[derive(Debug, Clone, Default)]
pub struct Looks {
    /// Preset name or path of a transfer-function file.
    pub transfer_function: Option<String>,
    /// No shading.
    pub no_shading: bool,
}

/// Largest transfer-function file read.
const MAX_TF_BYTES: u64 = 1 << 20;

/// Data preparation (SPEC §3): reads the scalar volume, classifies it with
/// the transfer function and shades it, giving V′ and the metadata the
/// volume header records (`transfer_function`, `shading`). The transfer
/// function is resolved before the volume is read, so a bad one fails
/// first.
pub fn prepare(source: &Source, looks: &Looks) -> Result<(Classified, Vec<(String, String)>)> {
    let default_tf = match source {
        Source::File(_) => "mri-head",
        Source::Phantom(_) => "phantom",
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
    let vol = match source {
        Source::File(p) => crypt3d_readers::read_any(p).map_err(Error::Input)?,
        Source::Phantom(n) => shepp_logan(*n),
    };
    let shading = (!looks.no_shading).then(Shading::default);
    let v = classify(&vol, &tf, shading.as_ref())?;
    let mut meta = vec![("transfer_function".to_string(), tf.to_text())];
    if let Some(s) = shading {
        meta.push(("shading".to_string(), s.to_text()));
    }
    Ok((v, meta))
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
/// key file. `progress(done, total)` counts voxels.
#[allow(clippy::too_many_arguments)]
pub fn pack<const H: usize, const L: usize, const W: usize>(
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
