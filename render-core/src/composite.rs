//! Exact integer front-to-back compositing (the 3DCrypt paper's pipeline), shared by the integer
//! reference renderer, the private cloud and the image user, so that the
//! encrypted result equals the reference bit for bit.

use crypt3d_core::FixedPoint;

/// Front-to-back compositing state of one ray.
///
/// With `M = 255·2^{3q}` and `T` starting at `2^f`: a sample of opacity
/// `A_s ∈ [0, M]` gets colour weight `T`, then `T ← T − ⌊T·A_s/M⌋`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Compositor {
    t: u64,
    m: u64,
}

impl Compositor {
    /// A fresh ray: `T = 2^f`.
    pub fn new(fp: &FixedPoint) -> Self {
        Self {
            t: 1u64 << fp.transmittance_bits,
            m: 255u64 << (3 * fp.weight_bits),
        }
    }

    /// The current transmittance `T` (the next sample's colour weight).
    pub fn transmittance(&self) -> u64 {
        self.t
    }

    /// Whether later samples can contribute nothing (`T = 0`).
    pub fn is_opaque(&self) -> bool {
        self.t == 0
    }

    /// Absorbs a sample of opacity `a ∈ [0, M]` (larger values count as `M`)
    /// and returns its colour weight.
    pub fn absorb(&mut self, a: u64) -> u64 {
        let w = self.t;
        let a = a.min(self.m);
        let drop = (u128::from(self.t) * u128::from(a) / u128::from(self.m)) as u64;
        self.t -= drop;
        w
    }
}

/// The final pixel from the composited channel sums `Σ T_s·C_s`, the
/// remaining transmittance `T` and a background colour:
/// `round(Σ/2^{3q+f}) + round(bg·T/2^f)` per channel (clamped to 255), and
/// alpha `round(255·(2^f − T)/2^f)`.
pub fn finish_pixel(sums: [u128; 3], t: u64, fp: &FixedPoint, background: [u8; 3]) -> [u8; 4] {
    let shift = 3 * fp.weight_bits + fp.transmittance_bits;
    let f = fp.transmittance_bits;
    let round_shift = |v: u128, s: u32| (v + (1u128 << s >> 1)) >> s;
    let mut out = [0u8; 4];
    for c in 0..3 {
        let fg = round_shift(sums[c], shift);
        let bg = round_shift(u128::from(background[c]) * u128::from(t), f);
        out[c] = (fg + bg).min(255) as u8;
    }
    let full = 1u128 << f;
    let covered = full.saturating_sub(u128::from(t));
    out[3] = round_shift(covered * 255, f).min(255) as u8;
    out
}
