//! PNG output.

use std::path::Path;

use anyhow::{Context, Result};
use crypt3d_render::Image;

use crate::args::Background;

/// Writes a rendered image as an 8-bit PNG (atomically): RGB when it was
/// composited over an opaque background, straight-alpha RGBA when over
/// none (see [`Image`] on associated colour).
pub fn write_png(path: &Path, img: &Image, background: Background) -> Result<()> {
    let (colour, data) = match background {
        Background::Opaque(_) => (png::ColorType::Rgb, img.to_rgb_bytes()),
        Background::Transparent => (png::ColorType::Rgba, img.to_straight_rgba_bytes()),
    };
    let mut buf = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut buf, img.width, img.height);
        enc.set_color(colour);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().context("encoding PNG")?;
        w.write_image_data(&data).context("encoding PNG")?;
    }
    Ok(crypt3d_protocol::fsio::write_atomic(path, &buf)?)
}
