//! Data preparation (the 3DCrypt paper's pipeline): gradients, classification, view-independent
//! shading, opacity-weighted colours → V′.

use crate::{Result, ScalarVolume, TransferFunction};

/// View-independent (pre-classification) shading of a fixed light:
/// `colour · (ambient + diffuse·|n·l|) + specular·|n·l|^shininess`, `n` the
/// unit gradient and `l` the unit direction towards the light, in patient
/// space (LPS: `+x` left, `+y` posterior, `+z` superior). Two-sided (`|n·l|`)
/// because a gradient's sign says nothing of which side is seen. The
/// specular term is the highlight a viewer looking along the light would
/// see: shading happens once, before encryption, so it cannot follow the
/// camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shading {
    /// Ambient term.
    pub ambient: f32,
    /// Diffuse term.
    pub diffuse: f32,
    /// Specular term (added to every colour channel, white light).
    pub specular: f32,
    /// Specular exponent (sharpness of the highlight), at least 1.
    pub shininess: f32,
    /// Direction towards the light in patient space (normalised on use).
    pub light: [f32; 3],
    /// Gradient magnitude (in scalar units per unit length) below which a
    /// voxel counts as homogeneous and is left unshaded.
    pub min_gradient: f32,
}

impl Default for Shading {
    /// A light in front of the patient, above and to the patient's left
    /// (the anterior view's upper right), mostly diffuse.
    fn default() -> Self {
        Self {
            ambient: 0.3,
            diffuse: 0.6,
            specular: 0.15,
            shininess: 16.0,
            light: [0.4, -0.75, 0.5],
            min_gradient: 1e-3,
        }
    }
}

impl Shading {
    /// The text form used in volume metadata:
    /// `ambient diffuse lx ly lz specular shininess`.
    pub fn to_text(&self) -> String {
        let l = self.light;
        format!(
            "{} {} {} {} {} {} {}",
            self.ambient, self.diffuse, l[0], l[1], l[2], self.specular, self.shininess
        )
    }

    /// Checks the terms: each finite, ambient, diffuse and specular in
    /// `[0, 1]`, shininess in `[1, 1000]`, a non-zero light direction.
    pub fn validate(&self) -> Result<()> {
        let unit = |v: f32| v.is_finite() && (0.0..=1.0).contains(&v);
        if !(unit(self.ambient) && unit(self.diffuse) && unit(self.specular)) {
            return Err(crate::Error::InvalidVolume(
                "ambient, diffuse and specular must each be between 0 and 1".into(),
            ));
        }
        if !(self.shininess.is_finite() && (1.0..=1000.0).contains(&self.shininess)) {
            return Err(crate::Error::InvalidVolume(
                "shininess must be between 1 and 1000".into(),
            ));
        }
        let l = glam::Vec3::from(self.light);
        if !l.is_finite() || l.length() < 1e-6 {
            return Err(crate::Error::InvalidVolume(
                "the light direction must be finite and non-zero".into(),
            ));
        }
        Ok(())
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
    /// Directions of the index axes in patient space (the identity when the
    /// input said nothing).
    pub orientation: crate::Orientation,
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

    /// The physical size along the index axes, `(d − 1)·spacing`.
    pub fn extent(&self) -> [f64; 3] {
        [0, 1, 2].map(|i| (self.dims[i] as f64 - 1.0) * f64::from(self.spacing[i]))
    }

    /// The smallest box holding every visible voxel (opacity above zero),
    /// widened by one voxel of transparent margin on each side where the
    /// volume has it (so interpolation at the box's faces still reaches
    /// zero), and at least 2 voxels along each axis: `(first, last)`
    /// indices, inclusive. `None` when nothing is visible.
    pub fn visible_box(&self) -> Option<([usize; 3], [usize; 3])> {
        let [nx, ny, _] = self.dims;
        let (mut lo, mut hi) = ([usize::MAX; 3], [0usize; 3]);
        for (i, v) in self.voxels.iter().enumerate() {
            if v[3] == 0 {
                continue;
            }
            let p = [i % nx, (i / nx) % ny, i / (nx * ny)];
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        if lo[0] == usize::MAX {
            return None;
        }
        for a in 0..3 {
            lo[a] = lo[a].saturating_sub(1);
            hi[a] = (hi[a] + 1).min(self.dims[a] - 1);
            // Two voxels at least (trilinear interpolation needs them).
            if hi[a] == lo[a] {
                if hi[a] + 1 < self.dims[a] {
                    hi[a] += 1;
                } else {
                    lo[a] = lo[a].saturating_sub(1);
                }
            }
        }
        Some((lo, hi))
    }

    /// The voxels of the box `(first, last)` (inclusive, as
    /// [`Classified::visible_box`] gives), as a volume of their own with
    /// the same spacing and orientation. `None` if the box is not inside
    /// the volume.
    pub fn crop(&self, (lo, hi): ([usize; 3], [usize; 3])) -> Option<Classified> {
        if (0..3).any(|a| lo[a] > hi[a] || hi[a] >= self.dims[a]) {
            return None;
        }
        let dims = [0, 1, 2].map(|a| hi[a] - lo[a] + 1);
        let mut voxels = Vec::with_capacity(dims.iter().product());
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                let row = self.index(lo[0], y, z);
                voxels.extend_from_slice(self.voxels.get(row..row + dims[0])?);
            }
        }
        Some(Classified {
            dims,
            spacing: self.spacing,
            orientation: self.orientation,
            voxels,
        })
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
    let tf = &tf.resolve(v);
    if let Some(s) = shading {
        s.validate()?;
    }
    let orientation = v.orientation().unwrap_or_default();
    // The light in the index-aligned frame the gradient is computed in.
    let light = shading.map(|s| {
        let l = glam::DVec3::from(s.light.map(f64::from));
        let l = orientation.to_index_frame(l).as_vec3().normalize_or_zero();
        (s, l)
    });
    let mut voxels = Vec::with_capacity(v.len());
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                let rgba = tf.eval(v.data().get(v.index(x, y, z)));
                let (factor, highlight) = match light {
                    Some((s, l)) => {
                        let g = glam::Vec3::from(gradient(v, x, y, z));
                        let m = g.length();
                        if m < s.min_gradient {
                            (1.0, 0.0)
                        } else {
                            let nl = (g / m).dot(l).abs();
                            (
                                (s.ambient + s.diffuse * nl).clamp(0.0, 1.0),
                                s.specular * nl.powf(s.shininess),
                            )
                        }
                    }
                    None => (1.0, 0.0),
                };
                let to_u8 = |c: f32| (c.clamp(0.0, 1.0) * 255.0).round() as u8;
                let a = to_u8(rgba[3]);
                let c = |i: usize| associate(to_u8(rgba[i] * factor + highlight), a);
                voxels.push([c(0), c(1), c(2), a]);
            }
        }
    }
    Ok(Classified {
        dims: v.dims(),
        spacing: v.spacing(),
        orientation: v.orientation().unwrap_or_default(),
        voxels,
    })
}

#[cfg(test)]
mod opacity_tests {
    use super::*;

    #[test]
    fn visible_box_keeps_a_margin_and_crop_keeps_the_voxels() {
        let dims = [6, 5, 4];
        let mut v = Classified {
            dims,
            spacing: [1.0, 2.0, 3.0],
            orientation: Default::default(),
            voxels: vec![[0; 4]; 120],
        };
        assert_eq!(v.visible_box(), None);
        let i = v.index(2, 3, 0);
        v.voxels[i] = [9, 8, 7, 200];
        let b = v.visible_box().unwrap();
        assert_eq!(b, ([1, 2, 0], [3, 4, 1]));
        let c = v.crop(b).unwrap();
        assert_eq!(c.dims, [3, 3, 2]);
        assert_eq!(c.voxels[c.index(1, 1, 0)], [9, 8, 7, 200]);
        assert_eq!(c.voxels.iter().filter(|x| x[3] > 0).count(), 1);
        assert_eq!(c.spacing, v.spacing);
        assert!(v.crop(([0, 0, 0], [6, 0, 0])).is_none());
        assert!(v.crop(([2, 0, 0], [1, 0, 0])).is_none());
    }

    fn counts(opacities: &[u8]) -> OpacityCounts {
        Classified {
            dims: [opacities.len(), 1, 1],
            spacing: [1.0; 3],
            orientation: Default::default(),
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
