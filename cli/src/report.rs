//! What the demo deployments report: each step's time and bytes, bob's
//! render, the plaintext references and what each party holds, as images.

use std::{path::Path, time::Instant};

use anyhow::{Context, Result};
use crypt3d_format::{Limits, VolumeView};
use crypt3d_protocol::{Mapped, user::MAX_MESSAGE};
use crypt3d_render::{
    RenderOptions, View, difference,
    messages::{ColourPredecryption, EncryptedImage, Message},
    psnr, render_float, render_integer,
    views::{private_view, private_view_unpermuted, public_view},
};

use crate::{
    args::{Background, DemoArgs},
    image_io,
};

/// The steps of a deployment, timed, with the bytes each wrote.
pub(crate) struct Steps {
    pub(crate) rows: Vec<(&'static str, f64, Option<u64>)>,
}

impl Steps {
    pub(crate) fn time<T>(
        &mut self,
        name: &'static str,
        f: impl FnOnce() -> Result<T>,
    ) -> Result<T> {
        let t = Instant::now();
        let out = f().with_context(|| format!("demo step {name:?} failed"))?;
        self.rows.push((name, t.elapsed().as_secs_f64(), None));
        Ok(out)
    }

    pub(crate) fn bytes(&mut self, n: u64) {
        if let Some(last) = self.rows.last_mut() {
            last.2 = Some(n);
        }
    }

    /// Seconds per step, for the summary.
    pub(crate) fn timings_json(&self) -> serde_json::Map<String, serde_json::Value> {
        self.rows
            .iter()
            .map(|(n, t, _)| ((*n).to_string(), serde_json::json!(t)))
            .collect()
    }

    /// Bytes per step that wrote some, for the summary.
    pub(crate) fn bytes_json(&self) -> serde_json::Map<String, serde_json::Value> {
        self.rows
            .iter()
            .filter_map(|(n, _, b)| b.map(|b| ((*n).to_string(), serde_json::json!(b))))
            .collect()
    }
}

pub(crate) fn size_of(p: &Path) -> u64 {
    std::fs::metadata(p).map(|m| m.len()).unwrap_or(0)
}

/// What bob's render produced.
pub(crate) struct Rendered {
    pub(crate) view: View,
    pub(crate) mode: ColourPredecryption,
    pub(crate) image: Vec<u8>,
    pub(crate) pending: crypt3d_protocol::PendingFile,
    pub(crate) decrypted: crypt3d_render::Image,
    pub(crate) samples: u64,
}

/// The files of the party views and references, for the summary.
pub(crate) struct Files {
    pub(crate) user: std::path::PathBuf,
    pub(crate) public_view: std::path::PathBuf,
    pub(crate) private_view: std::path::PathBuf,
    pub(crate) private_unpermuted: std::path::PathBuf,
    pub(crate) reference: std::path::PathBuf,
    pub(crate) difference: std::path::PathBuf,
}

impl Files {
    /// The summary's `files`: these images, the stored volume and the
    /// classified volume as raw bytes.
    pub(crate) fn to_json(
        &self,
        stored: &Path,
        raw: &Path,
    ) -> serde_json::Map<String, serde_json::Value> {
        let rel = |p: &Path| serde_json::Value::from(p.display().to_string());
        [
            ("user", rel(&self.user)),
            ("public_view", rel(&self.public_view)),
            ("private_view", rel(&self.private_view)),
            ("private_view_unpermuted", rel(&self.private_unpermuted)),
            ("reference", rel(&self.reference)),
            ("difference", rel(&self.difference)),
            ("stored_volume", rel(stored)),
            ("classified_raw", rel(raw)),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }
}

/// The plaintext references and what each party holds, as images.
/// Returns (exact, PSNR, files).
pub(crate) fn references_and_views(
    a: &DemoArgs,
    steps: &mut Steps,
    v: &crypt3d_render::Classified,
    r: &Rendered,
    stored: &Path,
) -> Result<(bool, f64, Files)> {
    {
        let d = &a.out;
        let user = d.join("user.png");
        let bg = a.background;
        image_io::write_png(&user, &r.decrypted, bg)?;
        steps.bytes(size_of(&user));
        let opts = RenderOptions {
            background: bg.colour(),
            ..RenderOptions::default()
        };
        let (int, fl) = steps.time("plaintext references", || {
            Ok((
                render_integer(v, &r.view, &opts)?,
                render_float(v, &r.view, &opts)?,
            ))
        })?;
        let exact = int == r.decrypted;
        let psnr_db = psnr(&int, &fl).unwrap_or(0.0);
        let files = Files {
            user,
            public_view: d.join("public_view.png"),
            private_view: d.join("private_view.png"),
            private_unpermuted: d.join("private_view_unpermuted.png"),
            reference: d.join("reference.png"),
            difference: d.join("difference.png"),
        };
        image_io::write_png(&files.reference, &fl, bg)?;
        // Diagnostic images are opaque.
        let opaque = Background::Opaque([0, 0, 0]);
        if let Some(di) = difference(&int, &fl, 16) {
            image_io::write_png(&files.difference, &di, opaque)?;
        }
        let m = Mapped::open(stored)?;
        let sv = VolumeView::parse(m.bytes(), &Limits::DEFAULT)?;
        if let Some(pv) = public_view(&sv, sv.header().dims[2] / 2) {
            image_io::write_png(&files.public_view, &pv, opaque)?;
        }
        let ei = EncryptedImage::decode(&r.image, MAX_MESSAGE as usize)?;
        image_io::write_png(&files.private_view, &private_view(&ei), opaque)?;
        image_io::write_png(
            &files.private_unpermuted,
            &private_view_unpermuted(&ei, &r.pending.seed()),
            opaque,
        )?;
        Ok((exact, psnr_db, files))
    }
}

/// The table of steps and the checks' outcomes.
pub(crate) fn print_report(
    rows: &[(&'static str, f64, Option<u64>)],
    exact: bool,
    psnr_db: f64,
    refused: bool,
    summary: &Path,
) {
    println!("{:<24} {:>10} {:>14}", "step", "time (s)", "bytes");
    for (n, t, b) in rows {
        println!(
            "{n:<24} {t:>10.3} {:>14}",
            b.map(|b| b.to_string()).unwrap_or_default()
        );
    }
    println!();
    println!("decrypted image equals the integer reference: {exact}");
    println!("PSNR integer vs float reference: {psnr_db:.2} dB");
    println!("revoked user refused: {refused}");
    println!("summary: {}", summary.display());
}
