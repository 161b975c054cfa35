//! RGBA images, PSNR and difference images.

/// An 8-bit RGBA image, rows top to bottom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Pixels, row-major.
    pub pixels: Vec<[u8; 4]>,
}

impl Image {
    /// A black, transparent image.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            pixels: vec![[0; 4]; width as usize * height as usize],
        }
    }

    /// The pixels as a flat RGBA byte buffer (for PNG encoders).
    pub fn to_rgba_bytes(&self) -> Vec<u8> {
        self.pixels.iter().flatten().copied().collect()
    }
}

/// Peak signal-to-noise ratio of the RGB channels of two images of the same
/// size, in dB (infinite for identical images; `None` if the sizes differ).
pub fn psnr(a: &Image, b: &Image) -> Option<f64> {
    if a.width != b.width || a.height != b.height || a.pixels.is_empty() {
        return None;
    }
    let mut se = 0.0f64;
    for (p, q) in a.pixels.iter().zip(&b.pixels) {
        for c in 0..3 {
            let d = f64::from(p[c]) - f64::from(q[c]);
            se += d * d;
        }
    }
    let mse = se / (a.pixels.len() as f64 * 3.0);
    Some(if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0 * 255.0 / mse).log10()
    })
}

/// `|a − b|` per RGB channel, amplified by `gain`, opaque (`None` if sizes differ).
pub fn difference(a: &Image, b: &Image, gain: u8) -> Option<Image> {
    if a.width != b.width || a.height != b.height {
        return None;
    }
    let pixels = a
        .pixels
        .iter()
        .zip(&b.pixels)
        .map(|(p, q)| {
            let d = |c: usize| (p[c].abs_diff(q[c]) as u16 * u16::from(gain)).min(255) as u8;
            [d(0), d(1), d(2), 255]
        })
        .collect();
    Some(Image {
        width: a.width,
        height: a.height,
        pixels,
    })
}
