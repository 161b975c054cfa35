//! A deterministic 3D Shepp–Logan head phantom of any size.

use crate::{ScalarData, ScalarVolume};

/// `(intensity, semi-axes a b c, centre x0 y0 z0, Euler angles phi theta psi in degrees)`
/// of the modified (high-contrast) 3D Shepp–Logan phantom, in the unit cube
/// `[-1, 1]³`.
const ELLIPSOIDS: [[f64; 10]; 10] = [
    [1.0, 0.6900, 0.920, 0.810, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [-0.8, 0.6624, 0.874, 0.780, 0.0, -0.0184, 0.0, 0.0, 0.0, 0.0],
    [-0.2, 0.1100, 0.310, 0.220, 0.22, 0.0, 0.0, -18.0, 0.0, 10.0],
    [-0.2, 0.1600, 0.410, 0.280, -0.22, 0.0, 0.0, 18.0, 0.0, 10.0],
    [0.1, 0.2100, 0.250, 0.410, 0.0, 0.35, -0.15, 0.0, 0.0, 0.0],
    [0.1, 0.0460, 0.046, 0.050, 0.0, 0.1, 0.25, 0.0, 0.0, 0.0],
    [0.1, 0.0460, 0.046, 0.050, 0.0, -0.1, 0.25, 0.0, 0.0, 0.0],
    [0.1, 0.0460, 0.023, 0.050, -0.08, -0.605, 0.0, 0.0, 0.0, 0.0],
    [0.1, 0.0230, 0.023, 0.020, 0.0, -0.606, 0.0, 0.0, 0.0, 0.0],
    [0.1, 0.0230, 0.046, 0.020, 0.06, -0.605, 0.0, 0.0, 0.0, 0.0],
];

/// The phantom's density at a point of `[-1, 1]³` (0 outside the head, 1 in
/// the skull, 0.2 in the brain, 0.3 in the small features).
pub fn density(p: [f64; 3]) -> f64 {
    let mut v = 0.0;
    for e in &ELLIPSOIDS {
        let (phi, theta, psi) = (e[7].to_radians(), e[8].to_radians(), e[9].to_radians());
        let (cphi, sphi, cth, sth, cpsi, spsi) = (
            phi.cos(),
            phi.sin(),
            theta.cos(),
            theta.sin(),
            psi.cos(),
            psi.sin(),
        );
        let r = [
            [
                cpsi * cphi - cth * sphi * spsi,
                cpsi * sphi + cth * cphi * spsi,
                spsi * sth,
            ],
            [
                -spsi * cphi - cth * sphi * cpsi,
                -spsi * sphi + cth * cphi * cpsi,
                cpsi * sth,
            ],
            [sth * sphi, -sth * cphi, cth],
        ];
        let d = [p[0] - e[4], p[1] - e[5], p[2] - e[6]];
        let mut s = 0.0;
        for (row, axis) in r.iter().zip([e[1], e[2], e[3]]) {
            let q = row[0] * d[0] + row[1] * d[1] + row[2] * d[2];
            s += (q / axis) * (q / axis);
        }
        if s <= 1.0 {
            v += e[0];
        }
    }
    v
}

/// An `n³` u8 phantom: density `[0, 1]` scaled to `[0, 255]`, unit spacing.
/// Deterministic: the same `n` always gives the same bytes.
pub fn shepp_logan(n: usize) -> ScalarVolume {
    let n = n.max(2);
    let mut data = Vec::with_capacity(n * n * n);
    let c = |i: usize| (i as f64 + 0.5) / n as f64 * 2.0 - 1.0;
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                // y flipped so that the phantom's "top" (y = +1) is up in images.
                let d = density([c(x), -c(y), c(z)]).clamp(0.0, 1.0);
                data.push((d * 255.0).round() as u8);
            }
        }
    }
    // Dimensions are non-zero and match the data by construction.
    ScalarVolume::from_parts_unchecked([n; 3], [1.0; 3], ScalarData::U8(data))
}

/// Hounsfield units of the head phantom's tissues.
mod hu {
    pub const AIR: f64 = -1000.0;
    pub const FAT: f64 = -90.0;
    pub const SKIN: f64 = 40.0;
    pub const BRAIN: f64 = 35.0;
    pub const CSF: f64 = 8.0;
    pub const EYE: f64 = 15.0;
    pub const BONE: f64 = 1000.0;
}

/// Whether `p` lies in the ellipsoid of centre `c` and semi-axes `r`,
/// scaled by `k`.
fn inside(p: [f64; 3], c: [f64; 3], r: [f64; 3], k: f64) -> bool {
    (0..3)
        .map(|a| ((p[a] - c[a]) / (r[a] * k)).powi(2))
        .sum::<f64>()
        <= 1.0
}

/// The head phantom's value (HU) at a point of `[-1, 1]³` in patient
/// space (LPS: `+x` the patient's left, `+y` posterior, `+z` superior).
pub fn head_hu(p: [f64; 3]) -> f64 {
    let [x, y, z] = p;
    const CRANIUM: ([f64; 3], [f64; 3]) = ([0.0, 0.05, 0.18], [0.6, 0.74, 0.7]);
    const FACE: ([f64; 3], [f64; 3]) = ([0.0, -0.08, -0.32], [0.48, 0.6, 0.52]);
    const NECK: ([f64; 3], [f64; 3]) = ([0.0, 0.15, -0.8], [0.3, 0.32, 0.45]);
    let nose = ([0.0, -0.7, -0.28], [0.08, 0.15, 0.18]);
    let ear = |s: f64| ([0.6 * s, 0.08, -0.02], [0.06, 0.13, 0.19]);
    let eye = |s: f64| ([0.23 * s, -0.47, -0.02], [0.1, 0.1, 0.1]);
    let in_head = inside(p, CRANIUM.0, CRANIUM.1, 1.0)
        || inside(p, FACE.0, FACE.1, 1.0)
        || (inside(p, NECK.0, NECK.1, 1.0) && z > -1.0);
    let in_nose = inside(p, nose.0, nose.1, 1.0);
    let in_ear = inside(p, ear(1.0).0, ear(1.0).1, 1.0) || inside(p, ear(-1.0).0, ear(-1.0).1, 1.0);
    if !(in_head || in_nose || in_ear) {
        return hu::AIR;
    }
    // Nostrils: two small air channels under the nose.
    let nostril = |s: f64| inside(p, [0.035 * s, -0.7, -0.42], [0.025, 0.06, 0.04], 1.0);
    if nostril(1.0) || nostril(-1.0) {
        return hu::AIR;
    }
    let (cc, cr) = CRANIUM;
    // Under the skin (the head shrunk by 3 %): eyes in orbits of fat.
    if inside(p, cc, cr, 0.97) || inside(p, FACE.0, FACE.1, 0.97) {
        for s in [1.0, -1.0] {
            let (c, r) = eye(s);
            if inside(p, c, r, 1.0) {
                return hu::EYE;
            }
            if inside(p, c, r, 1.4) {
                return hu::FAT;
            }
        }
    }
    if inside(p, cc, cr, 0.97) {
        if !inside(p, cc, cr, 0.89) {
            return hu::BONE;
        }
        // Lateral ventricles, and the third between them.
        let lat = |s: f64| inside(p, [0.11 * s, 0.08, 0.22], [0.06, 0.3, 0.11], 1.0);
        if lat(1.0) || lat(-1.0) || inside(p, [0.0, 0.1, 0.08], [0.02, 0.12, 0.07], 1.0) {
            return hu::CSF;
        }
        return hu::BRAIN;
    }
    // The jaw: a bony arch in the lower face.
    let (fc, fr) = FACE;
    if z < -0.42 && y < 0.2 && inside(p, fc, fr, 0.93) && !inside(p, fc, fr, 0.82) {
        return hu::BONE;
    }
    // The spine: a column of vertebrae behind the throat.
    if (x * x + (y - 0.2) * (y - 0.2)).sqrt() < 0.09
        && z < -0.45
        && (z * 12.0).rem_euclid(1.0) < 0.7
    {
        return hu::BONE;
    }
    hu::SKIN
}

/// An `n³` CT-like head phantom in Hounsfield units (i16): skin, skull,
/// brain, ventricles, eyes in their orbits, nose, ears, jaw and spine; the
/// patient faces `−y` (anterior, LPS), unit spacing, identity orientation.
/// Each voxel is the mean of 2×2×2 samples (partial-volume edges, as a
/// scanner gives, so surfaces shade smoothly). Deterministic. For the
/// `ct-*` presets.
pub fn head_phantom(n: usize) -> ScalarVolume {
    let n = n.max(2);
    let mut data = Vec::with_capacity(n * n * n);
    let c = |i: usize, k: usize| (i as f64 + 0.25 + 0.5 * k as f64) / n as f64 * 2.0 - 1.0;
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                let mut sum = 0.0;
                for k in 0..8 {
                    sum += head_hu([c(x, k & 1), c(y, (k >> 1) & 1), c(z, k >> 2)]);
                }
                data.push(sum / 8.0);
            }
        }
    }
    // A [1 2 1]/4 blur along each axis: surfaces a scanner's point-spread
    // wide, so that samples one voxel apart see them smoothly.
    let idx = |x: usize, y: usize, z: usize| x + n * (y + n * z);
    for axis in 0..3 {
        let src = data.clone();
        for z in 0..n {
            for y in 0..n {
                for x in 0..n {
                    let p = [x, y, z];
                    let at = |d: isize| {
                        let mut q = p;
                        q[axis] = (p[axis] as isize + d).clamp(0, n as isize - 1) as usize;
                        src[idx(q[0], q[1], q[2])]
                    };
                    data[idx(x, y, z)] = (at(-1) + 2.0 * at(0) + at(1)) / 4.0;
                }
            }
        }
    }
    let data: Vec<i16> = data.into_iter().map(|v| v.round() as i16).collect();
    ScalarVolume::from_parts_unchecked([n; 3], [1.0; 3], ScalarData::I16(data))
        .with_orientation(crate::Orientation::IDENTITY)
}
