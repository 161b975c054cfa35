//! PNG output.

use std::path::Path;

use anyhow::{Context, Result};
use crypt3d_render::Image;

/// Writes an 8-bit RGBA PNG (atomically).
pub fn write_png(path: &Path, img: &Image) -> Result<()> {
    let mut buf = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut buf, img.width, img.height);
        enc.set_color(png::ColorType::Rgba);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().context("encoding PNG")?;
        w.write_image_data(&img.to_rgba_bytes())
            .context("encoding PNG")?;
    }
    Ok(crypt3d_protocol::fsio::write_atomic(path, &buf)?)
}
