//! The sampling core shared by every renderer: ray–box clipping in voxel
//! index space, samples every `step`, fixed-point trilinear weights.

use glam::DVec3;

use crate::{Error, Orientation, Result, View};

/// A volume's physical size along its index axes, `(d − 1)·spacing`.
pub fn physical_extent(dims: [u32; 3], spacing: [f32; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| (f64::from(dims[i]) - 1.0) * f64::from(spacing[i]))
}

/// Metadata key of a volume's orientation ([`Orientation::to_text`]).
pub const ORIENTATION_KEY: &str = "orientation";

/// The volume's shape as the sampler needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    /// Voxels along x, y, z (each at least 2).
    pub dims: [usize; 3],
    /// Voxel spacing (world units per voxel).
    pub spacing: [f64; 3],
    /// Directions of the index axes in patient (world) space.
    pub orientation: Orientation,
}

impl Grid {
    /// A grid; every dimension must be at least 2 (trilinear interpolation
    /// needs two voxels per axis).
    pub fn new(dims: [usize; 3], spacing: [f32; 3]) -> Result<Self> {
        if dims.iter().any(|d| *d < 2) {
            return Err(Error::InvalidVolume(
                "rendering needs at least 2 voxels along every axis".into(),
            ));
        }
        if dims.iter().any(|d| *d > 1 << 20) {
            return Err(Error::InvalidVolume(
                "a dimension exceeds 2^20 voxels".into(),
            ));
        }
        Ok(Self {
            dims,
            spacing: spacing.map(f64::from),
            orientation: Orientation::IDENTITY,
        })
    }

    /// The grid of a volume file: dimensions and spacing from its header,
    /// orientation from its `orientation` metadata (the identity when the
    /// key is absent; a malformed value is refused, never ignored).
    pub fn of_header(header: &crypt3d_format::Header) -> Result<Self> {
        let grid = Self::new(header.dims.map(|d| d as usize), header.spacing)?;
        Ok(match header.metadata(ORIENTATION_KEY) {
            Some(text) => grid.with_orientation(Orientation::from_text(text)?),
            None => grid,
        })
    }

    /// The same grid with its index axes pointing along `orientation`.
    pub fn with_orientation(mut self, orientation: Orientation) -> Self {
        self.orientation = orientation;
        self
    }

    /// The volume's size in world units, `(d − 1)·spacing` per axis.
    pub fn extent(&self) -> [f64; 3] {
        [0, 1, 2].map(|i| (self.dims[i] - 1) as f64 * self.spacing[i])
    }

    /// Linear offsets of the eight corners of a cell from its corner 000,
    /// in the order 000, 100, 010, 110, 001, 101, 011, 111.
    pub fn corner_offsets(&self) -> [usize; 8] {
        let (x, y) = (1, self.dims[0]);
        let z = self.dims[0] * self.dims[1];
        [0, x, y, x + y, z, z + x, z + y, z + x + y]
    }
}

/// One sample: the cell it falls in and its position inside the cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Linear index of the cell's corner 000.
    pub base: usize,
    /// Exact fractional position in the cell, each in `[0, 1]`.
    pub frac: [f64; 3],
    /// Quantised fractions `round(frac·2^q)`, each in `[0, 2^q]`.
    pub t: [u32; 3],
}

/// The eight fixed-point corner weights of a sample (order of
/// [`Grid::corner_offsets`]); they sum to exactly `2^{3q}`.
pub fn corner_weights(t: [u32; 3], q: u32) -> [u64; 8] {
    let one = 1u64 << q;
    let w = |i: usize| [one - u64::from(t[i]), u64::from(t[i])];
    let (wx, wy, wz) = (w(0), w(1), w(2));
    let mut out = [0u64; 8];
    for (k, o) in out.iter_mut().enumerate() {
        *o = wx[k & 1] * wy[(k >> 1) & 1] * wz[(k >> 2) & 1];
    }
    out
}

/// The eight float corner weights of a sample (no quantisation).
pub fn corner_weights_f64(frac: [f64; 3]) -> [f64; 8] {
    let w = |i: usize| [1.0 - frac[i], frac[i]];
    let (wx, wy, wz) = (w(0), w(1), w(2));
    let mut out = [0.0; 8];
    for (k, o) in out.iter_mut().enumerate() {
        *o = wx[k & 1] * wy[(k >> 1) & 1] * wz[(k >> 2) & 1];
    }
    out
}

/// The samples of the ray through pixel `(px, py)`, front to back, at most
/// `max_samples` of them.
///
/// The ray is transformed into voxel index space (world = D · ((index −
/// (d−1)/2) ∘ spacing), D the grid's orientation: index = (Dᵀ·world) /
/// spacing + (d−1)/2, the direction normalised there), clipped to the box
/// `[0, d−1]³` there, and sampled every `view.step` index-space units from
/// the entry point.
pub fn ray_samples(
    view: &View,
    grid: &Grid,
    px: u32,
    py: u32,
    q: u32,
    max_samples: u32,
) -> Vec<Sample> {
    let Some(span) = Span::of(view, grid, px, py) else {
        return Vec::new();
    };
    let Span { oi, di, hi, t1, .. } = span;
    let scale = f64::from(1u32 << q);
    let mut out = Vec::new();
    let mut k = 0u64;
    while out.len() < max_samples as usize {
        let t = span.t(k, view.step);
        if t > t1 {
            break;
        }
        k += 1;
        let p = oi + di * t;
        let mut base = [0usize; 3];
        let mut frac = [0.0; 3];
        let mut tq = [0u32; 3];
        for a in 0..3 {
            let pa = p[a].clamp(0.0, hi[a]);
            let b = (pa.floor() as usize).min(grid.dims[a] - 2);
            base[a] = b;
            frac[a] = (pa - b as f64).clamp(0.0, 1.0);
            tq[a] = (frac[a] * scale).round() as u32;
        }
        out.push(Sample {
            base: base[0] + grid.dims[0] * (base[1] + grid.dims[1] * base[2]),
            frac,
            t: tq,
        });
    }
    out
}

/// How many samples [`ray_samples`] gives the ray through `(px, py)`, in
/// constant time: the first `k` whose `t0 + k·step` passes the exit point,
/// found from the quotient and corrected by the same sums the sampler
/// evaluates (they grow with `k`), so the two always agree.
pub fn ray_length(view: &View, grid: &Grid, px: u32, py: u32, max_samples: u32) -> u32 {
    let Some(span) = Span::of(view, grid, px, py) else {
        return 0;
    };
    let (step, cap) = (view.step, u64::from(max_samples));
    if !step.is_finite() || step <= 0.0 {
        // Only a view that fails validation gets here: the sampler itself.
        let n = ray_samples(view, grid, px, py, 0, max_samples).len();
        return u32::try_from(n).unwrap_or(max_samples);
    }
    let guess = ((span.t1 - span.t0) / step).floor();
    let mut k = if guess.is_finite() && guess >= 0.0 {
        (guess as u64).saturating_add(1).min(cap)
    } else {
        0
    };
    while k > 0 && span.t(k - 1, step) > span.t1 {
        k -= 1;
    }
    while k < cap && span.t(k, step) <= span.t1 {
        k += 1;
    }
    // k ≤ cap = max_samples.
    u32::try_from(k).unwrap_or(max_samples)
}

/// A ray in voxel index space, clipped to the box `[0, d−1]³`: samples at
/// `t0 + k·step` while they do not pass `t1`.
#[derive(Clone, Copy)]
struct Span {
    oi: DVec3,
    di: DVec3,
    hi: DVec3,
    t0: f64,
    t1: f64,
}

impl Span {
    fn of(view: &View, grid: &Grid, px: u32, py: u32) -> Option<Self> {
        let (o, d) = view.ray(px, py)?;
        let s = DVec3::from(grid.spacing);
        let half = DVec3::from(grid.dims.map(|v| (v - 1) as f64 / 2.0));
        let (o, d) = (
            grid.orientation.to_index_frame(o),
            grid.orientation.to_index_frame(d),
        );
        let oi = o / s + half;
        let di = (d / s).try_normalize()?;
        let hi = DVec3::from(grid.dims.map(|v| (v - 1) as f64));
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        for a in 0..3 {
            if di[a].abs() < 1e-12 {
                if oi[a] < 0.0 || oi[a] > hi[a] {
                    return None;
                }
            } else {
                let (ta, tb) = ((0.0 - oi[a]) / di[a], (hi[a] - oi[a]) / di[a]);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
        }
        if t1.is_nan() || t1 < t0 {
            return None;
        }
        Some(Self { oi, di, hi, t0, t1 })
    }

    /// The parameter of sample `k`, exactly as the sampler computes it.
    fn t(&self, k: u64, step: f64) -> f64 {
        self.t0 + k as f64 * step
    }
}

/// Samples of every ray of `view` through `grid`, each ray at most
/// `max_samples` (the lengths [`ray_samples`] gives, summed over the
/// image in parallel): the public cloud's work for the view, countable by
/// anyone who knows the volume's public header.
pub fn count_samples(view: &View, grid: &Grid, max_samples: u32) -> u64 {
    let rows: Vec<u64> = crate::par::map_indexed(view.height as usize, |py| {
        (0..view.width)
            .map(|px| u64::from(ray_length(view, grid, px, py as u32, max_samples)))
            .sum()
    });
    rows.iter().sum()
}
