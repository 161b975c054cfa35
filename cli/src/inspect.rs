//! `verify` and `inspect`.

use std::path::Path;

use anyhow::{Result, anyhow};
use crypt3d_format::{Layout, Limits, VolumeView};

use crypt3d_protocol::{Mapped, with_size};

use crate::progress::Progress;

fn deep_check<const H: usize, const L: usize, const W: usize>(
    view: &VolumeView<'_>,
    progress: &Progress,
) -> Result<()> {
    let params = view.header().params_bundle::<H, L>()?;
    if view.header().layout == Layout::SharedE1 {
        view.header().shared_e1(&params)?;
    }
    let n = view.geometry().voxels;
    let bar = progress.bar(n, "validating ciphertexts");
    for i in 0..n {
        view.voxel(&params, i)?;
        if i % 4096 == 0 {
            bar.set_position(i);
        }
    }
    bar.finish_and_clear();
    Ok(())
}

/// `verify FILE`: header, exact length, every chunk checksum, and every
/// ciphertext a valid group element.
pub fn verify(path: &Path, progress: &Progress) -> Result<()> {
    let m = Mapped::open(path)?;
    verify_mapped(&m, progress).map_err(|e| {
        let s = path.display().to_string();
        // Named once: an error that names the file already keeps its words.
        if e.to_string().contains(&s) {
            e
        } else {
            anyhow!("{s}: {e:#}")
        }
    })
}

fn verify_mapped(m: &Mapped, progress: &Progress) -> Result<()> {
    let view = VolumeView::parse(m.bytes(), &Limits::DEFAULT)?;
    let bar = progress.bar(view.geometry().chunks, "checking checksums");
    view.verify_with(|d, _| {
        bar.set_position(d);
        if d % 64 == 0 {
            m.release();
        }
    })?;
    bar.finish_and_clear();
    with_size!(view.header().modulus_bits, deep_check, (&view, progress))
}

/// `inspect FILE`: header, sizes, layout, owner.
pub fn inspect(path: &Path) -> Result<String> {
    let m = Mapped::open(path)?;
    let view = VolumeView::parse(m.bytes(), &Limits::DEFAULT)
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let h = view.header();
    let g = view.geometry();
    let fps = match h.modulus_bits {
        1024 => h.fingerprints::<16, 32>(),
        2048 => h.fingerprints::<32, 64>(),
        3072 => h.fingerprints::<48, 96>(),
        _ => Err(crypt3d_format::Error::InvalidField {
            field: "modulus_bits",
            reason: "unsupported",
        }),
    }
    .map_err(|e| anyhow!("{e}"))?;
    let mut s = String::new();
    let p = view.preamble();
    s += &format!("file:            {}\n", path.display());
    s += &format!("format:          3dcrypt volume {}.{}\n", p.major, p.minor);
    s += &format!(
        "dimensions:      {} x {} x {} ({} voxels)\n",
        h.dims[0], h.dims[1], h.dims[2], g.voxels
    );
    s += &format!(
        "spacing:         {} x {} x {}\n",
        h.spacing[0], h.spacing[1], h.spacing[2]
    );
    s += &format!("layout:          {}\n", h.layout.name());
    s += &format!("stage:           {}\n", h.stage.name());
    s += &format!("owner:           {}\n", h.owner);
    s += &format!("modulus:         {} bits\n", h.modulus_bits);
    s += &format!(
        "profile:         {} (x < 2^{}, shares < 2^{}, r < 2^{})\n",
        h.profile,
        h.profile.secret_bits(h.modulus_bits),
        h.profile.share_bits(h.modulus_bits),
        h.profile.randomness_bits(h.modulus_bits)
    );
    s += &format!(
        "fixed point:     q = {}, f = {}, slot = {} bits, max {} samples/ray\n",
        h.weight_bits, h.transmittance_bits, h.slot_bits, h.max_samples
    );
    s += &format!(
        "record:          {} bytes/voxel, {} voxels/chunk, {} chunks\n",
        g.record_bytes, g.chunk_voxels, g.chunks
    );
    s += &format!("file size:       {} bytes\n", g.file_bytes);
    s += &format!("colour params:   {}\n", fps[0]);
    s += &format!("opacity params:  {}\n", fps[1]);
    for (k, v) in &h.metadata {
        let first = v.lines().next().unwrap_or("");
        s += &format!(
            "metadata {k}: {first}{}\n",
            if v.lines().count() > 1 { " ..." } else { "" }
        );
    }
    if h.layout == Layout::SharedE1 {
        s += "warning:         shared-e1 layout: anyone holding this file learns all plaintext differences\n";
    }
    Ok(s)
}
