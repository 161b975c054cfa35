//! What long work will cost, said before it starts.

use crypt3d_protocol::{human_bytes, public::RenderEstimate};

/// `3 min 20 s`, `12.4 s`, `0.35 s`.
pub fn duration(s: f64) -> String {
    if s >= 3600.0 {
        format!(
            "{} h {} min",
            (s / 3600.0) as u64,
            ((s % 3600.0) / 60.0) as u64
        )
    } else if s >= 60.0 {
        format!("{} min {} s", (s / 60.0) as u64, (s % 60.0) as u64)
    } else if s >= 10.0 {
        format!("{s:.0} s")
    } else {
        format!("{s:.2} s")
    }
}

/// `1,234,567`.
pub fn count(n: u64) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// One line on a render's work, estimated time and outputs.
pub fn render(e: &RenderEstimate) -> String {
    format!(
        "render: {} rays, {} samples; about {} on this machine (timed on {} samples); \
         partial render {}, encrypted image {}",
        count(e.plan.rays),
        count(e.plan.samples),
        duration(e.seconds()),
        count(e.calibration.0),
        human_bytes(e.plan.partial_bytes),
        human_bytes(e.plan.image_bytes)
    )
}

/// A refusal for too many samples, with the option that raises the limit.
pub fn raise_hint(e: anyhow::Error, option: &str) -> anyhow::Error {
    let s = e.to_string();
    if s.contains("samples exceed") {
        anyhow::anyhow!("{s}; or raise {option}")
    } else {
        e
    }
}

/// One line on what `pack` will encrypt and write.
pub fn pack(v: &crypt3d_render::Classified, layout: crypt3d_format::Layout, bytes: u64) -> String {
    let n = v.voxels.len() as u64;
    let per = match layout {
        crypt3d_format::Layout::SharedE1 => "one multiplication",
        crypt3d_format::Layout::PerVoxelE1 => "two fixed-base exponentiations per instance",
    };
    format!(
        "pack: {} voxels ({}x{}x{}), {per} each; volume file {}",
        count(n),
        v.dims[0],
        v.dims[1],
        v.dims[2],
        human_bytes(bytes)
    )
}

/// One line on a render another machine (the public cloud) will do: the
/// rays and samples, counted here from the volume's public header (the
/// public cloud checks them against its own limit); and the samples.
pub fn remote_render(
    view: &crypt3d_render::View,
    dims: [u32; 3],
    spacing: [f32; 3],
    orientation: crypt3d_render::Orientation,
) -> anyhow::Result<(String, u64)> {
    let grid = crypt3d_render::sampling::Grid::new(dims.map(|d| d as usize), spacing)?
        .with_orientation(orientation);
    let samples = crypt3d_render::sampling::count_samples(view, &grid, u32::MAX);
    let line = format!(
        "render: {} rays, {} samples at the public cloud",
        count(view.pixels() as u64),
        count(samples)
    );
    Ok((line, samples))
}
