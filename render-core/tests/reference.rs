//! Plaintext references: quality of the fixed-point pipeline, determinism
//! across thread counts, transfer functions, party views.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crypt3d_core::FixedPoint;
use crypt3d_render::{
    Camera, Projection, RenderOptions, Shading, TransferFunction, View, classify, psnr,
    render_float, render_integer, shepp_logan,
};

fn view(n: usize, side: u32, az: f64) -> View {
    View {
        camera: Camera::orbit(
            [n as f64 - 1.0; 3],
            az,
            20.0,
            1.1,
            Projection::Perspective {
                fov_y_degrees: 40.0,
            },
        ),
        width: side,
        height: side,
        step: 0.5,
    }
}

#[test]
fn integer_reference_is_within_40_db_of_float_on_the_phantom() {
    let v = classify(
        &shepp_logan(48),
        &TransferFunction::phantom(),
        Some(&Shading::default()),
    )
    .unwrap();
    for az in [0.0, 30.0, 120.0] {
        let vw = view(48, 64, az);
        let opts = RenderOptions::default();
        let int = render_integer(&v, &vw, &opts).unwrap();
        let fl = render_float(&v, &vw, &opts).unwrap();
        let p = psnr(&int, &fl).unwrap();
        eprintln!("azimuth {az}: PSNR integer vs float {p:.2} dB");
        assert!(p >= 40.0, "PSNR {p:.2} dB below 40");
        // The image shows the head: a good part of the pixels are covered.
        let covered = int.pixels.iter().filter(|p| p[3] > 16).count();
        assert!(
            covered > int.pixels.len() / 5,
            "only {covered} pixels covered"
        );
        // Coarser weights cost quality measurably (the comparison can fail).
        let coarse = RenderOptions {
            fixed: FixedPoint {
                weight_bits: 2,
                ..FixedPoint::DEFAULT
            },
            ..opts
        };
        let pc = psnr(&render_integer(&v, &vw, &coarse).unwrap(), &fl).unwrap();
        assert!(
            pc < p,
            "q=2 ({pc:.2} dB) should be worse than q=8 ({p:.2} dB)"
        );
    }
}

#[test]
fn output_does_not_depend_on_the_thread_count() {
    let v = classify(
        &shepp_logan(24),
        &TransferFunction::phantom(),
        Some(&Shading::default()),
    )
    .unwrap();
    let vw = view(24, 40, 45.0);
    let opts = RenderOptions::default();
    let many = render_integer(&v, &vw, &opts).unwrap();
    let one_pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let one = one_pool.install(|| render_integer(&v, &vw, &opts).unwrap());
    assert_eq!(one, many);
    let f1 = one_pool.install(|| render_float(&v, &vw, &opts).unwrap());
    assert_eq!(f1, render_float(&v, &vw, &opts).unwrap());
}

#[test]
fn transfer_functions_round_trip_and_reject_garbage() {
    for name in ["phantom", "ct-skin", "ct-bone", "mri-head"] {
        let tf = TransferFunction::preset(name).unwrap();
        let back = TransferFunction::from_text(&tf.to_text()).unwrap();
        assert_eq!(back, tf, "{name}");
    }
    assert!(TransferFunction::preset("nope").is_none());
    for bad in [
        "",
        "3dcrypt-tf 2\nwindow 0 1\npoint 0 0 0 0 0\n",
        "3dcrypt-tf 1\npoint 0 0 0 0 0\n",
        "3dcrypt-tf 1\nwindow 1 0\npoint 0 0 0 0 0\n",
        "3dcrypt-tf 1\nwindow 0 1\npoint 0 0 0 0\n",
        "3dcrypt-tf 1\nwindow 0 1\npoint 2 0 0 0 0\n",
        "3dcrypt-tf 1\nwindow 0 1\npoint 0.5 0 0 0 0\npoint 0.2 0 0 0 0\n",
        "3dcrypt-tf 1\nwindow 0 x\n",
        "3dcrypt-tf 1\nwindow 0 1\n",
    ] {
        assert!(
            TransferFunction::from_text(bad).is_err(),
            "{bad:?} accepted"
        );
    }
    let tf = TransferFunction::phantom();
    assert_eq!(tf.eval(-5.0), tf.eval(0.0));
    assert_eq!(tf.eval(1e9), [1.0, 1.0, 1.0, 0.12]);
}

#[test]
fn classification_stores_associated_colours() {
    let v = classify(
        &shepp_logan(16),
        &TransferFunction::phantom(),
        Some(&Shading::default()),
    )
    .unwrap();
    assert!(
        v.voxels
            .iter()
            .all(|p| p[0] <= p[3] && p[1] <= p[3] && p[2] <= p[3])
    );
    assert!(v.voxels.iter().any(|p| p[3] > 0));
    assert_eq!(
        v.voxels[0],
        [0, 0, 0, 0],
        "the corner is air: transparent black"
    );
    assert_eq!(v.to_raw().len(), 16 * 16 * 16 * 4);
}

#[test]
fn bad_views_are_refused() {
    let v = classify(&shepp_logan(8), &TransferFunction::phantom(), None).unwrap();
    let good = view(8, 8, 0.0);
    let opts = RenderOptions::default();
    let mut bad = good;
    bad.width = 0;
    assert!(render_integer(&v, &bad, &opts).is_err());
    let mut bad = good;
    bad.step = 0.0;
    assert!(render_integer(&v, &bad, &opts).is_err());
    let mut bad = good;
    bad.camera.eye = bad.camera.target;
    assert!(render_integer(&v, &bad, &opts).is_err());
    let mut bad = good;
    bad.camera.eye[0] = f64::NAN;
    assert!(render_integer(&v, &bad, &opts).is_err());
    let mut bad = good;
    bad.camera.projection = Projection::Perspective {
        fov_y_degrees: 180.0,
    };
    assert!(render_integer(&v, &bad, &opts).is_err());
}
