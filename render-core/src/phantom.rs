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
