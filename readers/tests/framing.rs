//! The default request frames each given volume: the visible object's
//! bounding box fills most of the image, from the default (anterior) view
//! with the default transfer function, and every preset on its kind of
//! volume shows something without saturating.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use crypt3d_render::{
    Camera, Classified, DEFAULT_FOV_DEGREES, Image, NamedView, Projection, RenderOptions, Shading,
    TransferFunction, View, classify, head_phantom, render_float,
};

const SIDE: u32 = 64;

fn render(v: &Classified) -> Image {
    let extent = [0, 1, 2].map(|a| (v.dims[a] as f64 - 1.0) * f64::from(v.spacing[a]));
    let view = View {
        camera: Camera::framed(
            NamedView::Anterior,
            extent,
            &v.orientation,
            (0.0, 0.0),
            1.0,
            Projection::Perspective {
                fov_y_degrees: DEFAULT_FOV_DEGREES,
            },
        ),
        width: SIDE,
        height: SIDE,
        step: 1.0,
    };
    render_float(v, &view, &RenderOptions::default()).unwrap()
}

/// Width and height of the box of pixels with coverage above 10 %, as
/// fractions of the image side.
fn covered_box(img: &Image) -> (f64, f64) {
    let (mut x0, mut x1, mut y0, mut y1) = (u32::MAX, 0, u32::MAX, 0);
    for (i, p) in img.pixels.iter().enumerate() {
        if p[3] > 25 {
            let (x, y) = (i as u32 % SIDE, i as u32 / SIDE);
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
    }
    assert!(x0 <= x1, "nothing visible");
    let side = f64::from(SIDE);
    (f64::from(x1 - x0 + 1) / side, f64::from(y1 - y0 + 1) / side)
}

/// Fraction of pixels covered (alpha above 10 %) and fraction at the
/// brightest white (every channel 255: saturated).
fn coverage(img: &Image) -> (f64, f64) {
    let n = img.pixels.len() as f64;
    let covered = img.pixels.iter().filter(|p| p[3] > 25).count() as f64;
    let white = img
        .pixels
        .iter()
        .filter(|p| p[0] == 255 && p[1] == 255 && p[2] == 255)
        .count() as f64;
    (covered / n, white / n)
}

/// The object spans at least `most` of the image along its longer side
/// (the whole volume box is kept in view, so an object that does not fill
/// its box fills less: `pack --crop` makes the box the object's).
fn check_framed(name: &str, v: &Classified, most: f64) {
    let (w, h) = covered_box(&render(v));
    assert!(
        w.max(h) >= most && w.min(h) >= 0.6 * most,
        "{name}: the object covers only {:.0} % x {:.0} % of the image",
        100.0 * w,
        100.0 * h
    );
}

fn check_preset(name: &str, tf: &str, v: &Classified) {
    let img = render(v);
    let (covered, white) = coverage(&img);
    assert!(
        covered > 0.1,
        "{name} with {tf}: only {covered:.3} of the image covered"
    );
    assert!(
        white < 0.05,
        "{name} with {tf}: {white:.3} of the image saturated white"
    );
    let c = v.opacity_counts();
    assert!(
        c.warning().is_none(),
        "{name} with {tf}: {}",
        c.warning().unwrap()
    );
}

fn classified(v: &crypt3d_render::ScalarVolume, tf: &str) -> Classified {
    let tf = TransferFunction::preset(tf).unwrap();
    classify(v, &tf, Some(&Shading::default())).unwrap()
}

#[test]
fn the_head_phantom_is_framed_and_every_ct_preset_shows_it() {
    let v = head_phantom(48);
    check_framed("head phantom", &classified(&v, "ct-skin"), 0.75);
    for tf in ["ct-skin", "ct-bone", "ct-soft"] {
        check_preset("head phantom", tf, &classified(&v, tf));
    }
}

#[test]
fn the_shepp_logan_phantom_shows_with_its_preset() {
    let v = crypt3d_render::shepp_logan(48);
    check_preset("shepp-logan", "phantom", &classified(&v, "phantom"));
}

/// The real MRI volumes from Debian packages (scripts/fetch-data.sh), when present.
#[test]
fn given_mri_volumes_are_framed_and_their_presets_show_them() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data");
    let mut seen = 0;
    // ch2bet is a brain cut out of a head-sized box: framed as the head
    // would be, the brain covers about half the image, so it is checked
    // as `pack --crop` leaves it (cropped to its visible voxels).
    for (rel, presets, crop) in [
        ("mricron/ch2.nii.gz", &["mri-head"][..], false),
        (
            "mricron/ch2bet.nii.gz",
            &["mri-brain", "mri-head"][..],
            true,
        ),
        ("brainsmall.den", &["mri-head"][..], false),
        ("KmeansTest_T1UCharRaw.nii.gz", &["mri-head"][..], false),
    ] {
        let p = root.join(rel);
        if !p.exists() {
            eprintln!("skipping {rel}: absent (scripts/fetch-data.sh fetches it)");
            continue;
        }
        seen += 1;
        let v = crypt3d_readers::read_any(&p).unwrap();
        let first = classified(&v, presets[0]);
        if crop {
            check_framed(
                rel,
                &first.crop(first.visible_box().unwrap()).unwrap(),
                0.65,
            );
        } else {
            check_framed(rel, &first, 0.5);
            // Cropped, the same volume is framed tightly.
            check_framed(
                rel,
                &first.crop(first.visible_box().unwrap()).unwrap(),
                0.65,
            );
        }
        for tf in presets {
            check_preset(rel, tf, &classified(&v, tf));
        }
    }
    if seen == 0 {
        eprintln!("no real volumes present: only the phantoms were checked");
    }
}
