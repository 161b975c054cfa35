//! Data preparation (SPEC §3): gradients, classification, view-independent
//! shading, opacity-weighted colours → V′.

use crate::{Result, ScalarVolume, TransferFunction};

/// View-independent shading: `ambient + diffuse·|n·l|` for a fixed light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shading {
    /// Ambient term.
    pub ambient: f32,
    /// Diffuse term.
    pub diffuse: f32,
    /// Direction towards the light (normalised on use).
    pub light: [f32; 3],
    /// Gradient magnitude (in scalar units per unit length) below which a
    /// voxel counts as homogeneous and is left unshaded.
    pub min_gradient: f32,
}

impl Default for Shading {
    fn default() -> Self {
        Self {
            ambient: 0.35,
            diffuse: 0.65,
            light: [0.4, 0.5, -0.75],
            min_gradient: 1e-3,
        }
    }
}

impl Shading {
    /// The text form used in volume metadata: `ambient diffuse lx ly lz`.
    pub fn to_text(&self) -> String {
        let l = self.light;
        format!(
            "{} {} {} {} {}",
            self.ambient, self.diffuse, l[0], l[1], l[2]
        )
    }
}

/// The classified volume V′: per voxel opacity-weighted colour and opacity,
/// `(C̃_R, C̃_G, C̃_B, A)` with `C̃ = round(C·A/255) ≤ A`, all u8, x fastest.
#[derive(Debug, Clone, PartialEq)]
pub struct Classified {
    /// Voxels along x, y, z.
    pub dims: [usize; 3],
    /// Voxel spacing.
    pub spacing: [f32; 3],
    /// RGBA per voxel.
    pub voxels: Vec<[u8; 4]>,
}

impl Classified {
    /// V′ as raw RGBA bytes, x fastest (what a perfect attacker wants).
    pub fn to_raw(&self) -> Vec<u8> {
        self.voxels.iter().flatten().copied().collect()
    }

    /// Linear index of `(x, y, z)`.
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        x + self.dims[0] * (y + self.dims[1] * z)
    }
}

/// Central-difference gradient at a voxel, in scalar units per unit length
/// (spacing respected; one-sided at the borders).
pub fn gradient(v: &ScalarVolume, x: usize, y: usize, z: usize) -> [f32; 3] {
    let (xi, yi, zi) = (x as isize, y as isize, z as isize);
    let d = v.dims();
    let s = v.spacing();
    let axis = |i: usize, lo: f32, hi: f32, c: usize| {
        let span = if c == 0 || c + 1 == d[i] { 1.0 } else { 2.0 };
        if d[i] == 1 {
            0.0
        } else {
            (hi - lo) / (span * s[i])
        }
    };
    [
        axis(
            0,
            v.get_clamped(xi - 1, yi, zi),
            v.get_clamped(xi + 1, yi, zi),
            x,
        ),
        axis(
            1,
            v.get_clamped(xi, yi - 1, zi),
            v.get_clamped(xi, yi + 1, zi),
            y,
        ),
        axis(
            2,
            v.get_clamped(xi, yi, zi - 1),
            v.get_clamped(xi, yi, zi + 1),
            z,
        ),
    ]
}

/// Associated colour of one channel: `round(C·A/255)`, never above `A`.
pub fn associate(c: u8, a: u8) -> u8 {
    ((u32::from(c) * u32::from(a) + 127) / 255) as u8
}

/// Classifies, shades and opacity-weights a scalar volume into V′.
pub fn classify(
    v: &ScalarVolume,
    tf: &TransferFunction,
    shading: Option<&Shading>,
) -> Result<Classified> {
    let [nx, ny, nz] = v.dims();
    let light = shading.map(|s| {
        let l = glam::Vec3::from(s.light).normalize_or_zero();
        (s, l)
    });
    let mut voxels = Vec::with_capacity(v.len());
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                let rgba = tf.eval(v.data().get(v.index(x, y, z)));
                let factor = match light {
                    Some((s, l)) => {
                        let g = glam::Vec3::from(gradient(v, x, y, z));
                        let m = g.length();
                        if m < s.min_gradient {
                            1.0
                        } else {
                            (s.ambient + s.diffuse * (g / m).dot(l).abs()).clamp(0.0, 1.0)
                        }
                    }
                    None => 1.0,
                };
                let to_u8 = |c: f32| (c.clamp(0.0, 1.0) * 255.0).round() as u8;
                let a = to_u8(rgba[3]);
                let c = |i: usize| associate(to_u8(rgba[i] * factor), a);
                voxels.push([c(0), c(1), c(2), a]);
            }
        }
    }
    Ok(Classified {
        dims: v.dims(),
        spacing: v.spacing(),
        voxels,
    })
}
