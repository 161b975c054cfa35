//! The sample count in constant time agrees with the sampler, ray by ray.
#![allow(clippy::unwrap_used)]

use crypt3d_render::{
    Camera, Projection, View,
    sampling::{Grid, count_samples, ray_length, ray_samples},
};
use proptest::prelude::*;

fn view(extent: [f64; 3], az: f64, el: f64, dist: f64, ortho: bool, step: f64, side: u32) -> View {
    let projection = if ortho {
        Projection::Orthographic {
            height: 1.5 * extent[1],
        }
    } else {
        Projection::Perspective {
            fov_y_degrees: 40.0,
        }
    };
    View {
        camera: Camera::orbit(extent, az, el, dist, projection),
        width: side,
        height: side,
        step,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Every ray's length is the number of samples the sampler gives it,
    /// for steps from a thousandth of a voxel to several voxels, odd
    /// spacings and caps that cut rays short.
    #[test]
    fn ray_length_is_the_samplers_count(
        dims in prop::array::uniform3(2usize..40),
        spacing in prop::array::uniform3(0.3f32..3.0),
        az in -180.0f64..180.0,
        el in -89.0f64..89.0,
        dist in 0.3f64..4.0,
        ortho in any::<bool>(),
        step in prop_oneof![0.001f64..0.05, 0.05f64..1.0, 1.0f64..7.0],
        cap in prop_oneof![Just(u32::MAX), 1u32..200],
    ) {
        let grid = Grid::new(dims, spacing).unwrap();
        let v = view(grid.extent(), az, el, dist, ortho, step, 7);
        let mut sum = 0u64;
        for py in 0..v.height {
            for px in 0..v.width {
                let n = ray_samples(&v, &grid, px, py, 8, cap.min(1 << 20)).len();
                let m = ray_length(&v, &grid, px, py, cap.min(1 << 20));
                prop_assert_eq!(n as u64, u64::from(m), "pixel ({}, {})", px, py);
                sum += n as u64;
            }
        }
        prop_assert_eq!(count_samples(&v, &grid, cap.min(1 << 20)), sum);
    }
}

/// A tiny step on a large image is counted at once (the count no longer
/// walks the samples): 2048² rays of about 10⁵ samples each.
#[test]
fn a_tiny_step_on_a_large_image_is_counted_without_sampling() {
    let grid = Grid::new([256, 256, 256], [1.0; 3]).unwrap();
    let v = view(grid.extent(), 30.0, 20.0, 1.5, false, 0.002, 2048);
    let n = count_samples(&v, &grid, u32::MAX);
    assert!(n > 1 << 33, "{n}");
}
