//! The two plaintext reference renderers over V′: float (no quantisation)
//! and integer fixed point (exactly the paper's pipeline, the definition of the
//! encrypted result).

use crypt3d_core::FixedPoint;

use crate::{
    Classified, Compositor, Image, Result, View,
    composite::finish_pixel,
    par,
    sampling::{Grid, corner_weights, corner_weights_f64, ray_samples},
};

/// Options common to the renderers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderOptions {
    /// Fixed-point parameters (`q`, `f`, most samples per ray).
    pub fixed: FixedPoint,
    /// Background colour behind the volume.
    pub background: [u8; 3],
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            fixed: FixedPoint::DEFAULT,
            background: [0, 0, 0],
        }
    }
}

fn grid_of(v: &Classified) -> Result<Grid> {
    Ok(Grid::new(v.dims, v.spacing)?.with_orientation(v.orientation))
}

/// Pixel `i` of the image as `(px, py)`.
pub(crate) fn pixel_xy(view: &View, i: usize) -> (u32, u32) {
    let w = view.width as usize;
    ((i % w) as u32, (i / w) as u32)
}

/// Integer fixed-point reference: trilinear weights quantised to `q` bits,
/// exact integer compositing. The encrypted pipeline, decrypted, must equal
/// this bit for bit.
pub fn render_integer(v: &Classified, view: &View, opts: &RenderOptions) -> Result<Image> {
    view.validate()?;
    let grid = grid_of(v)?;
    let fp = opts.fixed;
    let off = grid.corner_offsets();
    let pixels = par::map_indexed(view.pixels(), |i| {
        let (px, py) = pixel_xy(view, i);
        let mut comp = Compositor::new(&fp);
        let mut sums = [0u128; 3];
        for s in ray_samples(view, &grid, px, py, fp.weight_bits, fp.max_samples) {
            if comp.is_opaque() {
                break;
            }
            let w = corner_weights(s.t, fp.weight_bits);
            let mut c = [0u64; 4];
            for (k, wk) in w.iter().enumerate() {
                let vox = v.voxels[s.base + off[k]];
                for ch in 0..4 {
                    c[ch] += wk * u64::from(vox[ch]);
                }
            }
            let weight = comp.absorb(c[3]);
            for ch in 0..3 {
                sums[ch] += u128::from(weight) * u128::from(c[ch]);
            }
        }
        finish_pixel(sums, comp.transmittance(), &fp, opts.background)
    });
    Ok(Image {
        width: view.width,
        height: view.height,
        pixels,
    })
}

/// Float reference: the same rays and samples, exact trilinear weights,
/// floating-point compositing `C += T·C̃_s`, `T ← T·(1 − A_s)`.
pub fn render_float(v: &Classified, view: &View, opts: &RenderOptions) -> Result<Image> {
    view.validate()?;
    let grid = grid_of(v)?;
    let fp = opts.fixed;
    let off = grid.corner_offsets();
    let pixels = par::map_indexed(view.pixels(), |i| {
        let (px, py) = pixel_xy(view, i);
        let mut t = 1.0f64;
        let mut sums = [0.0f64; 3];
        for s in ray_samples(view, &grid, px, py, fp.weight_bits, fp.max_samples) {
            if t <= 0.0 {
                break;
            }
            let w = corner_weights_f64(s.frac);
            let mut c = [0.0f64; 4];
            for (k, wk) in w.iter().enumerate() {
                let vox = v.voxels[s.base + off[k]];
                for ch in 0..4 {
                    c[ch] += wk * f64::from(vox[ch]);
                }
            }
            for ch in 0..3 {
                sums[ch] += t * c[ch];
            }
            t *= 1.0 - (c[3] / 255.0).clamp(0.0, 1.0);
        }
        let mut out = [0u8; 4];
        for ch in 0..3 {
            out[ch] = (sums[ch] + f64::from(opts.background[ch]) * t)
                .round()
                .clamp(0.0, 255.0) as u8;
        }
        out[3] = (255.0 * (1.0 - t)).round().clamp(0.0, 255.0) as u8;
        out
    });
    Ok(Image {
        width: view.width,
        height: view.height,
        pixels,
    })
}
