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

    /// How many voxels the transfer function left visible (opacity above
    /// zero) and fully opaque.
    pub fn opacity_counts(&self) -> OpacityCounts {
        let (mut visible, mut opaque) = (0u64, 0u64);
        for v in &self.voxels {
            visible += u64::from(v[3] > 0);
            opaque += u64::from(v[3] == 255);
        }
        OpacityCounts {
            total: self.voxels.len() as u64,
            visible,
            opaque,
        }
    }
}

/// Voxel counts by opacity after classification ([`Classified::opacity_counts`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OpacityCounts {
    /// All voxels.
    pub total: u64,
    /// Voxels of opacity above zero.
    pub visible: u64,
    /// Voxels of opacity 255.
    pub opaque: u64,
}

impl OpacityCounts {
    /// A one-line warning when the transfer function leaves (almost) nothing
    /// visible — under 0.1 % of the voxels: the render will be (nearly)
    /// empty — or (almost) everything opaque — over 90 %: the render will
    /// show only the volume's outer faces. `None` otherwise.
    pub fn warning(&self) -> Option<String> {
        if self.total == 0 {
            return None;
        }
        let pct = |k: u64| 100.0 * k as f64 / self.total as f64;
        if self.visible * 1000 < self.total {
            return Some(format!(
                "the transfer function leaves {} of {} voxels visible ({:.3} %): the render will \
                 be (nearly) empty; is it meant for this kind of volume (CT or MRI)?",
                self.visible,
                self.total,
                pct(self.visible)
            ));
        }
        if self.opaque * 10 > self.total * 9 {
            return Some(format!(
                "the transfer function makes {} of {} voxels fully opaque ({:.1} %): the render \
                 will show only the volume's outer faces",
                self.opaque,
                self.total,
                pct(self.opaque)
            ));
        }
        None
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

#[cfg(test)]
mod opacity_tests {
    use super::*;

    fn counts(opacities: &[u8]) -> OpacityCounts {
        Classified {
            dims: [opacities.len(), 1, 1],
            spacing: [1.0; 3],
            voxels: opacities.iter().map(|a| [0, 0, 0, *a]).collect(),
        }
        .opacity_counts()
    }

    #[test]
    fn warns_on_empty_and_on_opaque_only() {
        let mut a = vec![0u8; 10_000];
        let none = counts(&a);
        assert_eq!((none.visible, none.opaque), (0, 0));
        assert!(
            none.warning()
                .unwrap()
                .contains("leaves 0 of 10000 voxels visible")
        );
        a[..9].fill(30);
        assert!(counts(&a).warning().unwrap().contains("leaves 9 of 10000"));
        a[..10].fill(30);
        assert_eq!(counts(&a).warning(), None, "0.1 % visible is enough");
        a.fill(255);
        assert!(
            counts(&a)
                .warning()
                .unwrap()
                .contains("10000 of 10000 voxels fully opaque")
        );
        a[..1000].fill(200);
        assert_eq!(counts(&a).warning(), None, "90 % opaque is not yet all");
        assert_eq!(counts(&[]).warning(), None);
    }
}
