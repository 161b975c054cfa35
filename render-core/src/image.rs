//! RGBA images, PSNR and difference images.

/// An 8-bit RGBA image, rows top to bottom.
///
/// Rendered images hold **associated** (premultiplied) colour composited
/// over the request's background colour, and in alpha the coverage
/// `1 − T`: over an opaque background the colour channels are the final
/// picture ([`Image::to_rgb_bytes`]); for a transparent one (background
/// black) [`Image::to_straight_rgba_bytes`] gives the straight-alpha form
/// image viewers expect. Writing the stored RGBA as it is would make
/// viewers apply the alpha a second time.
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

    /// The pixels as a flat RGBA byte buffer, as stored.
    pub fn to_rgba_bytes(&self) -> Vec<u8> {
        self.pixels.iter().flatten().copied().collect()
    }

    /// The colour channels as a flat RGB buffer: the picture of an image
    /// composited over an opaque background.
    pub fn to_rgb_bytes(&self) -> Vec<u8> {
        self.pixels
            .iter()
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect()
    }

    /// Straight (unassociated) RGBA of an image composited over a black,
    /// transparent background: each colour channel divided by the alpha,
    /// `min(255, round(255·c / a))`, and fully transparent pixels all zero.
    pub fn to_straight_rgba_bytes(&self) -> Vec<u8> {
        self.pixels
            .iter()
            .flat_map(|&[r, g, b, a]| {
                if a == 0 {
                    return [0; 4];
                }
                let s = |c: u8| {
                    let (c, a) = (u32::from(c), u32::from(a));
                    ((255 * c + a / 2) / a).min(255) as u8
                };
                [s(r), s(g), s(b), a]
            })
            .collect()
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_alpha_and_rgb() {
        let img = Image {
            width: 4,
            height: 1,
            // Opaque, half covered (associated 100 of 128 → straight 199),
            // covered by a little, and empty.
            pixels: vec![
                [10, 20, 30, 255],
                [100, 64, 0, 128],
                [3, 1, 0, 2],
                [0, 0, 0, 0],
            ],
        };
        assert_eq!(
            img.to_straight_rgba_bytes(),
            vec![
                10, 20, 30, 255, 199, 128, 0, 128, 255, 128, 0, 2, 0, 0, 0, 0
            ]
        );
        assert_eq!(
            img.to_rgb_bytes(),
            vec![10, 20, 30, 100, 64, 0, 3, 1, 0, 0, 0, 0]
        );
    }
}
