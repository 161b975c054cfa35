//! Measures how much of the image's layout the private cloud recovers
//! from opacity profiles alone (SECURITY.md, "Pixel positions"):
//! `cargo run --release -p crypt3d-render --example ray_chaining [SIDE IMAGE]`.
#![allow(clippy::unwrap_used)]

use crypt3d_core::FixedPoint;
use crypt3d_render::{
    Camera, Projection, TransferFunction, View,
    attack::{opacity_profiles, profile_chaining},
    classify, shepp_logan,
};

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| a.parse().unwrap())
        .collect();
    let side = args.first().copied().unwrap_or(64);
    let image = args.get(1).copied().unwrap_or(64) as u32;
    let v = classify(&shepp_logan(side), &TransferFunction::phantom(), None).unwrap();
    let e = (side - 1) as f64;
    for (az, el) in [(30.0, 20.0), (0.0, 0.0), (120.0, -30.0)] {
        let view = View {
            camera: Camera::orbit(
                [e; 3],
                az,
                el,
                1.1,
                Projection::Perspective {
                    fov_y_degrees: 40.0,
                },
            ),
            width: image,
            height: image,
            step: 1.0,
        };
        let profiles = opacity_profiles(&v, &view, &FixedPoint::DEFAULT).unwrap();
        let r = profile_chaining(&profiles, image as usize);
        println!(
            "phantom {side}³, {image}² view az {az} el {el}: {} rays, {} informative, nearest \
             profile is an image neighbour for {} ({:.1} %; chance {:.2} %)",
            r.rays,
            r.informative,
            r.nearest_is_neighbour,
            100.0 * r.recovered(),
            100.0 * r.chance
        );
    }
}
