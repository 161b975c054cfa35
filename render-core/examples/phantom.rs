//! Renders the built-in phantom with both plaintext references and writes
//! PNGs: `cargo run --release -p crypt3d-render --example phantom -- [size] [image] [out-dir]`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crypt3d_render::{
    Camera, Image, Projection, RenderOptions, Shading, TransferFunction, View, classify, psnr,
    render_float, render_integer, shepp_logan,
};

fn write_png(path: &std::path::Path, img: &Image) {
    let f = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), img.width, img.height);
    enc.set_color(png::ColorType::Rgba);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()
        .unwrap()
        .write_image_data(&img.to_rgba_bytes())
        .unwrap();
}

fn main() {
    let mut a = std::env::args().skip(1);
    let size: usize = a.next().and_then(|s| s.parse().ok()).unwrap_or(64);
    let side: u32 = a.next().and_then(|s| s.parse().ok()).unwrap_or(128);
    let out = std::path::PathBuf::from(a.next().unwrap_or_else(|| ".".into()));
    let vol = shepp_logan(size);
    let v = classify(
        &vol,
        &TransferFunction::phantom(),
        Some(&Shading::default()),
    )
    .unwrap();
    let extent = [size as f64 - 1.0; 3];
    let view = View {
        camera: Camera::orbit(
            extent,
            30.0,
            20.0,
            1.1,
            Projection::Perspective {
                fov_y_degrees: 40.0,
            },
        ),
        width: side,
        height: side,
        step: 1.0,
    };
    let opts = RenderOptions::default();
    let t = std::time::Instant::now();
    let int = render_integer(&v, &view, &opts).unwrap();
    let ti = t.elapsed();
    let fl = render_float(&v, &view, &opts).unwrap();
    println!(
        "integer render {ti:?}; PSNR integer vs float: {:.2} dB",
        psnr(&int, &fl).unwrap()
    );
    write_png(&out.join("phantom-integer.png"), &int);
    write_png(&out.join("phantom-float.png"), &fl);
}
