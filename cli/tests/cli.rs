//! End-to-end tests of the `3dcrypt` binary, failure cases included.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::{
    path::{Path, PathBuf},
    process::{Command, Output},
};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_3dcrypt"))
}

fn run(args: &[&str]) -> Output {
    bin().args(args).arg("--quiet").output().unwrap()
}

fn ok(args: &[&str]) -> String {
    let o = run(args);
    assert!(
        o.status.success(),
        "{args:?} failed: {}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Runs a command that must fail with exit code 1 and one clear line; returns stderr.
fn fails(args: &[&str]) -> String {
    let o = run(args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    assert!(err.starts_with("error: "), "{args:?}: {err}");
    err
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

struct Parties {
    _tmp: tempfile::TempDir,
    root: PathBuf,
}

impl Parties {
    fn p(&self, rel: &str) -> PathBuf {
        self.root.join(rel)
    }
}

/// KMA with alice and bob, alice's phantom packed and stored (bob allowed).
fn setup() -> Parties {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_path_buf();
    let w = Parties { _tmp: tmp, root };
    let (kma, public, private) = (w.p("kma"), w.p("public"), w.p("private"));
    ok(&[
        "kma",
        "init",
        "--dir",
        s(&kma),
        "--modulus-bits",
        "1024",
        "--plain-primes",
    ]);
    for u in ["alice", "bob"] {
        let d = w.p(&format!("users/{u}"));
        ok(&[
            "kma",
            "add-user",
            "--dir",
            s(&kma),
            "--user",
            u,
            "--user-dir",
            s(&d),
            "--public",
            s(&public),
            "--private",
            s(&private),
        ]);
    }
    pack_and_store(&w, "head", "6", "shared");
    w
}

/// Alice packs an N³ phantom in `layout` and the public cloud stores it as
/// `volume`, bob allowed.
fn pack_and_store(w: &Parties, volume: &str, side: &str, layout: &str) {
    let packed = w.p(&format!("alice-{volume}.3dcv"));
    ok(&[
        "pack",
        "--phantom",
        side,
        "--layout",
        layout,
        "--keys",
        s(&w.p("users/alice")),
        "--user",
        "alice",
        "--out",
        s(&packed),
    ]);
    ok(&[
        "store",
        "--public",
        s(&w.p("public")),
        "--volume",
        volume,
        "--allow",
        "bob",
        s(&packed),
    ]);
}

fn request(w: &Parties, user: &str, tag: &str) -> (PathBuf, PathBuf) {
    request_with(w, user, tag, &[])
}

/// [`request`] with `extra` arguments.
fn request_with(w: &Parties, user: &str, tag: &str, extra: &[&str]) -> (PathBuf, PathBuf) {
    let (req, pending) = (w.p(&format!("{tag}.req")), w.p(&format!("{tag}.pending")));
    let keys = w.p(&format!("users/{user}"));
    let args = [
        "request",
        "--keys",
        s(&keys),
        "--user",
        user,
        "--width",
        "4",
        "--height",
        "4",
        "--extent",
        "5,5,5",
        "--out",
        s(&req),
        "--pending",
        s(&pending),
    ];
    ok(&[&args[..], extra].concat());
    (req, pending)
}

/// The private cloud finishes `partial` into `image`, and bob decrypts it
/// into `png`.
fn finish_and_decrypt(w: &Parties, partial: &Path, image: &Path, pending: &Path, png: &Path) {
    ok(&[
        "finish",
        "--private",
        s(&w.p("private")),
        "--in",
        s(partial),
        "--out",
        s(image),
    ]);
    ok(&[
        "decrypt",
        "--keys",
        s(&w.p("users/bob")),
        "--pending",
        s(pending),
        "--in",
        s(image),
        "--out",
        s(png),
    ]);
}

/// Arguments of the public cloud's `render` of volume "head" for a request.
/// bob's `request` of a 2×2 view framed from `volume`, its pending state
/// to `pending` and the request to `out`.
fn request_args<'a>(
    bob: &'a Path,
    volume: &'a Path,
    pending: &'a Path,
    out: &'a str,
) -> Vec<&'a str> {
    vec![
        "request",
        "--keys",
        s(bob),
        "--user",
        "bob",
        "--width",
        "2",
        "--height",
        "2",
        "--volume",
        s(volume),
        "--pending",
        s(pending),
        "--out",
        out,
    ]
}

fn render_args<'a>(public: &'a Path, req: &'a Path, out: &'a Path) -> Vec<&'a str> {
    vec![
        "render",
        "--public",
        s(public),
        "--volume",
        "head",
        "--request",
        s(req),
        "--out",
        s(out),
    ]
}

#[test]
fn demo_runs_and_reports() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let stdout = ok(&["demo", "--out", s(&out), "--size", "8", "--image", "6"]);
    assert!(stdout.contains("PSNR"), "{stdout}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["exact"], true);
    assert_eq!(summary["revoked_user_refused"], true);
    assert!(
        summary["psnr_db"]
            .as_f64()
            .map_or(summary["psnr_db"] == "inf", |p| p >= 40.0),
        "{summary}"
    );
    for k in [
        "user",
        "public_view",
        "private_view",
        "reference",
        "stored_volume",
        "classified_raw",
    ] {
        let p = summary["files"][k].as_str().unwrap();
        assert!(Path::new(p).exists(), "{k}: {p}");
    }
    assert_eq!(
        std::fs::metadata(summary["files"]["classified_raw"].as_str().unwrap())
            .unwrap()
            .len(),
        8 * 8 * 8 * 4
    );
    assert!(
        summary["timings_s"]["render (public cloud)"]
            .as_f64()
            .unwrap()
            > 0.0
    );
    // The shared-e1 leak: the stored file alone gives back V' byte for byte.
    let raw = tmp.path().join("recovered.raw");
    ok(&[
        "attack",
        summary["files"]["stored_volume"].as_str().unwrap(),
        "--out",
        s(&raw),
    ]);
    assert_eq!(
        std::fs::read(&raw).unwrap(),
        std::fs::read(summary["files"]["classified_raw"].as_str().unwrap()).unwrap()
    );
    // On a per-voxel-e1 volume it gets nothing, and says why.
    let pv = tmp.path().join("demo-pv");
    ok(&[
        "demo",
        "--out",
        s(&pv),
        "--size",
        "4",
        "--image",
        "2",
        "--layout",
        "per-voxel",
    ]);
    let err = fails(&[
        "attack",
        s(&pv.join("public/volumes/demo.3dcv")),
        "--out",
        s(&tmp.path().join("nothing.raw")),
    ]);
    assert!(err.contains("own randomness"), "{err}");
    assert!(!tmp.path().join("nothing.raw").exists());
    // A second run into the same directory refuses to overwrite the master secret.
    let err = fails(&["demo", "--out", s(&out), "--size", "8", "--image", "6"]);
    assert!(err.contains("earlier demo"), "{err}");
}

/// A PNG's colour type and bytes.
fn read_png(path: &Path) -> (png::ColorType, Vec<u8>) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    let info = r.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.color_type, buf)
}

/// `decrypt`'s default PNG (over black) is opaque RGB; over white and
/// over none (straight alpha) it is what compositing that image over
/// those backgrounds gives, to rounding; a bad value is refused in one line.
fn backgrounds_agree(w: &Parties, image: &Path, pending: &Path, black_png: &Path) {
    let decrypt = |bg: &str, out: &Path| {
        ok(&[
            "--force",
            "decrypt",
            "--keys",
            s(&w.p("users/bob")),
            "--pending",
            s(pending),
            "--in",
            s(image),
            "--out",
            s(out),
            "--background",
            bg,
        ]);
        read_png(out)
    };
    let (t, black) = read_png(black_png);
    assert_eq!(t, png::ColorType::Rgb);
    assert_eq!(decrypt("0,0,0", &w.p("b.png")), (t, black.clone()));
    let (t, white) = decrypt("white", &w.p("w.png"));
    assert_eq!(t, png::ColorType::Rgb);
    let (t, straight) = decrypt("none", &w.p("n.png"));
    assert_eq!(t, png::ColorType::Rgba);
    let mut covered = 0;
    for (i, px) in straight.chunks_exact(4).enumerate() {
        let a = i32::from(px[3]);
        covered += usize::from(a > 0);
        for c in 0..3 {
            let (k, wh) = (i32::from(black[3 * i + c]), i32::from(white[3 * i + c]));
            // Over black: associated colour ≈ straight · a.
            assert!(
                (k - (i32::from(px[c]) * a + 127) / 255).abs() <= 2,
                "pixel {i}"
            );
            // Over white: associated colour plus 255·(1 − a).
            assert!(
                (wh - (k + 255 - a)).abs() <= 2,
                "pixel {i}: {wh} vs {k} + 255 − {a}"
            );
        }
    }
    assert!(covered > 0, "the view shows nothing");
    let o = run(&[
        "decrypt",
        "--keys",
        s(&w.p("users/bob")),
        "--pending",
        s(pending),
        "--in",
        s(image),
        "--out",
        s(&w.p("x.png")),
        "--background",
        "grey",
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("must be black, white, none"), "{err}");
}

#[test]
fn parties_verbs_end_to_end_then_revocation() {
    // Kept whole: one scenario through the verbs, each step reading the files the steps before
    // wrote.
    let w = setup();
    let stored = w.p("public/volumes/head.3dcv");
    assert!(ok(&["verify", s(&stored)]).contains("valid"));
    let info = ok(&["inspect", s(&stored)]);
    assert!(
        info.contains("owner:           alice")
            && info.contains("server-encrypted")
            && info.contains("shared-e1"),
        "{info}"
    );

    let (req, pending) = request(&w, "bob", "b1");
    let (partial, image, png) = (w.p("b1.partial"), w.p("b1.image"), w.p("b1.png"));
    ok(&[
        "render",
        "--public",
        s(&w.p("public")),
        "--volume",
        "head",
        "--request",
        s(&req),
        "--out",
        s(&partial),
    ]);
    finish_and_decrypt(&w, &partial, &image, &pending, &png);
    assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
    backgrounds_agree(&w, &image, &pending, &png);

    // Wrong key: alice's key file cannot stand in for bob's with bob's
    // pending state (the key file names its user).
    let err = fails(&[
        "decrypt",
        "--keys",
        s(&w.p("users/alice")),
        "--pending",
        s(&pending),
        "--in",
        s(&image),
        "--out",
        s(&w.p("x.png")),
    ]);
    assert!(
        err.contains("holds the keys of user \"alice\", not \"bob\""),
        "{err}"
    );

    // Revoke bob: his next request is refused by the public cloud, with a clear message.
    ok(&[
        "kma",
        "revoke",
        "--dir",
        s(&w.p("kma")),
        "--user",
        "bob",
        "--public",
        s(&w.p("public")),
        "--private",
        s(&w.p("private")),
    ]);
    let (req2, _) = request(&w, "bob", "b2");
    let err = fails(&render_args(&w.p("public"), &req2, &w.p("b2.partial")));
    assert!(err.contains("revoked"), "{err}");
    // And the old partial render can no longer be finished for him.
    let err = fails(&[
        "finish",
        "--private",
        s(&w.p("private")),
        "--in",
        s(&partial),
        "--out",
        s(&w.p("b3.image")),
    ]);
    assert!(err.contains("no opacity key"), "{err}");
    // Revoking at the public cloud alone is refused unless asked for.
    let (kma_dir, public_dir) = (w.p("kma"), w.p("public"));
    let revoke_public = |extra: &[&str]| {
        let mut args = vec![
            "kma",
            "revoke",
            "--dir",
            s(&kma_dir),
            "--user",
            "bob",
            "--public",
            s(&public_dir),
        ];
        args.extend_from_slice(extra);
        fails(&args)
    };
    let err = revoke_public(&[]);
    assert!(err.contains("give --private DIR"), "{err}");
    // A second revocation says the user is revoked already.
    let err = revoke_public(&["--public-only"]);
    assert!(err.contains("revoked"), "{err}");
}

#[test]
fn unauthorised_user_and_wrong_volume_keys() {
    let w = setup();
    ok(&[
        "policy",
        "--public",
        s(&w.p("public")),
        "--volume",
        "head",
        "--deny",
        "bob",
    ]);
    let (req, _) = request(&w, "bob", "u");
    let err = fails(&render_args(&w.p("public"), &req, &w.p("u.partial")));
    assert!(err.contains("not authorised"), "{err}");
    // Keys from another KMA do not belong to this volume.
    let other = w.p("other-kma");
    ok(&[
        "kma",
        "init",
        "--dir",
        s(&other),
        "--modulus-bits",
        "1024",
        "--plain-primes",
    ]);
    ok(&[
        "kma",
        "add-user",
        "--dir",
        s(&other),
        "--user",
        "alice",
        "--user-dir",
        s(&w.p("users/alice2")),
        "--public",
        s(&w.p("public2")),
    ]);
    let (req, _) = request(&w, "alice", "a-ok");
    assert!(
        run(&render_args(&w.p("public"), &req, &w.p("a.partial")))
            .status
            .success()
    );
    let (r2, p2) = (w.p("a2.req"), w.p("a2.pending"));
    ok(&[
        "request",
        "--keys",
        s(&w.p("users/alice2")),
        "--user",
        "alice",
        "--width",
        "4",
        "--height",
        "4",
        "--extent",
        "5,5,5",
        "--out",
        s(&r2),
        "--pending",
        s(&p2),
    ]);
    let err = fails(&render_args(&w.p("public"), &r2, &w.p("a2.partial")));
    assert!(err.contains("do not belong to this volume"), "{err}");
}

#[test]
fn corrupted_truncated_and_foreign_files_fail_verify() {
    let w = setup();
    let stored = w.p("public/volumes/head.3dcv");
    let bytes = std::fs::read(&stored).unwrap();
    let bad = w.p("bad.3dcv");
    for (i, mutate) in [
        Box::new(|b: &mut Vec<u8>| {
            let n = b.len();
            b[n / 2] ^= 0x10;
        }) as Box<dyn Fn(&mut Vec<u8>)>,
        Box::new(|b: &mut Vec<u8>| b.truncate(b.len() - 7)),
        Box::new(|b: &mut Vec<u8>| b[0] = b'X'),
        Box::new(|b: &mut Vec<u8>| b[8] = 9),
        Box::new(|b: &mut Vec<u8>| b.truncate(3)),
        Box::new(|b: &mut Vec<u8>| b.clear()),
    ]
    .iter()
    .enumerate()
    {
        let mut b = bytes.clone();
        mutate(&mut b);
        std::fs::write(&bad, &b).unwrap();
        let err = fails(&["verify", s(&bad)]);
        assert_eq!(err.trim_end().lines().count(), 1, "case {i}: {err}");
        assert!(err.contains(s(&bad)), "case {i} names no file: {err}");
    }
    let err = fails(&["verify", s(&w.p("does-not-exist"))]);
    assert!(err.contains("does-not-exist"), "{err}");
    // Unsupported inputs.
    std::fs::write(w.p("x.xyz"), b"hello").unwrap();
    let err = fails(&[
        "pack",
        "--input",
        s(&w.p("x.xyz")),
        "--keys",
        s(&w.p("users/alice")),
        "--user",
        "alice",
        "--out",
        s(&w.p("o.3dcv")),
    ]);
    assert!(err.contains("unsupported input"), "{err}");
    let err = fails(&[
        "pack",
        "--input",
        s(&w.p("missing.nii")),
        "--keys",
        s(&w.p("users/alice")),
        "--user",
        "alice",
        "--out",
        s(&w.p("o.3dcv")),
    ]);
    assert!(
        err.contains("missing.nii: no such file or directory"),
        "{err}"
    );
    // Usage errors exit 2.
    assert_eq!(run(&["frobnicate"]).status.code(), Some(2));
    assert_eq!(
        run(&["demo", "--modulus-bits", "999"]).status.code(),
        Some(2)
    );
}

#[cfg(unix)]
#[test]
fn readable_secret_key_files_are_refused() {
    use std::os::unix::fs::PermissionsExt;
    let w = setup();
    let keys = w.p("users/alice/keys.3dk");
    assert_eq!(
        std::fs::metadata(&keys).unwrap().permissions().mode() & 0o777,
        0o600
    );
    assert_eq!(
        std::fs::metadata(w.p("kma/master.3dk"))
            .unwrap()
            .permissions()
            .mode()
            & 0o777,
        0o600
    );
    assert_eq!(
        std::fs::metadata(w.p("public/keystore.3dk"))
            .unwrap()
            .permissions()
            .mode()
            & 0o777,
        0o600
    );
    std::fs::set_permissions(&keys, std::fs::Permissions::from_mode(0o644)).unwrap();
    let err = fails(&[
        "pack",
        "--phantom",
        "4",
        "--keys",
        s(&w.p("users/alice")),
        "--user",
        "alice",
        "--out",
        s(&w.p("o.3dcv")),
    ]);
    assert!(err.contains("chmod 600"), "{err}");
}

/// Kills `pack` and `store` mid-write: no output verifies as complete, and
/// an existing file of the same name is left intact. (An 80³ phantom: a
/// second or so to pack and to store, so that the kills land mid-write.)
#[test]
fn killed_pack_and_store_leave_no_complete_looking_output() {
    // Kept whole: one scenario: each kill is checked against the files the runs before left.
    use std::{thread::sleep, time::Duration};
    let w = setup();
    let target = w.p("victim.3dcv");
    let previous = b"an existing file that must survive".to_vec();
    let mut killed = 0;
    for (i, delay) in [10u64, 40, 120, 400].iter().enumerate() {
        std::fs::write(&target, &previous).unwrap();
        let mut child = bin()
            .args([
                "--quiet",
                "--force",
                "pack",
                "--phantom",
                "80",
                "--keys",
                s(&w.p("users/alice")),
                "--user",
                "alice",
                "--out",
                s(&target),
            ])
            .spawn()
            .unwrap();
        sleep(Duration::from_millis(*delay));
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap();
            killed += 1;
        }
        child.wait().unwrap();
        let now = std::fs::read(&target).unwrap();
        if now != previous {
            // Only a finished run may replace the file, and then it is complete.
            ok(&["verify", s(&target)]);
        }
        // A temporary file the kill left behind says it was never finished
        // (unless the kill hit the last moment, after its final fsync and
        // before the rename, when it is complete, or the first, between
        // creating the file and writing its header, when it is empty).
        for e in std::fs::read_dir(&w.root).unwrap() {
            let p = e.unwrap().path();
            if p.to_string_lossy().ends_with(".partial") {
                let o = run(&["verify", s(&p)]);
                if !o.status.success() {
                    let err = String::from_utf8_lossy(&o.stderr);
                    let empty = std::fs::metadata(&p).unwrap().len() == 0;
                    assert!(
                        err.contains("never finished") || (empty && err.contains("truncated")),
                        "{err}"
                    );
                }
                std::fs::remove_file(&p).unwrap();
            }
        }
        let _ = i;
    }
    assert!(
        killed > 0,
        "pack always finished before the kill; no crash was simulated"
    );

    // The same for store (re-encryption into the Volume Store).
    let packed = w.p("alice-head.3dcv");
    let big = w.p("big.3dcv");
    ok(&[
        "pack",
        "--phantom",
        "80",
        "--keys",
        s(&w.p("users/alice")),
        "--user",
        "alice",
        "--out",
        s(&big),
    ]);
    let stored = w.p("public/volumes/head.3dcv");
    let before = std::fs::read(&stored).unwrap();
    let mut child = bin()
        .args([
            "--quiet",
            "store",
            "--public",
            s(&w.p("public")),
            "--volume",
            "head",
            "--replace",
            s(&big),
        ])
        .spawn()
        .unwrap();
    sleep(Duration::from_millis(100));
    let was_running = child.try_wait().unwrap().is_none();
    child.kill().unwrap();
    child.wait().unwrap();
    if was_running {
        assert_eq!(
            std::fs::read(&stored).unwrap(),
            before,
            "the stored volume was replaced by a killed store"
        );
    }
    ok(&["verify", s(&stored)]);
    let _ = packed;
}

#[test]
fn per_pixel_colour_predecryption_flow() {
    // Kept whole: one scenario through the verbs, each step reading the files the steps before
    // wrote.
    let w = setup();
    let (public, private) = (w.p("public"), w.p("private"));
    pack_and_store(&w, "pv", "4", "per-voxel");
    let (req, pending) = (w.p("pp.req"), w.p("pp.pending"));
    let request = |volume_extent: &str| {
        ok(&[
            "request",
            "--keys",
            s(&w.p("users/bob")),
            "--user",
            "bob",
            "--width",
            "3",
            "--height",
            "2",
            "--extent",
            volume_extent,
            "--colour-predecryption",
            "per-pixel",
            "--out",
            s(&req),
            "--pending",
            s(&pending),
        ])
    };
    request("3,3,3");
    // The shared-layout volume refuses a per-pixel request.
    let err = fails(&render_args(&public, &req, &w.p("x.partial")));
    assert!(err.contains("per-voxel"), "{err}");
    let partial = w.p("pp.partial");
    ok(&[
        "render",
        "--public",
        s(&public),
        "--volume",
        "pv",
        "--request",
        s(&req),
        "--out",
        s(&partial),
    ]);
    let (image, pixels, pre, png) = (
        w.p("pp.image"),
        w.p("pp.pixels"),
        w.p("pp.pre"),
        w.p("pp.png"),
    );
    let finish = [
        "finish",
        "--private",
        s(&private),
        "--in",
        s(&partial),
        "--out",
        s(&image),
    ];
    let err = fails(&finish);
    assert!(err.contains("--pixels-out"), "{err}");
    assert!(!image.exists());
    let mut with_pixels = finish.to_vec();
    with_pixels.extend(["--pixels-out", s(&pixels)]);
    ok(&with_pixels);
    let bob = w.p("users/bob");
    let decrypt = [
        "decrypt",
        "--keys",
        s(&bob),
        "--pending",
        s(&pending),
        "--in",
        s(&image),
        "--out",
        s(&png),
    ];
    let err = fails(&decrypt);
    assert!(err.contains("--pixels"), "{err}");
    let predecrypt = [
        "predecrypt",
        "--public",
        s(&public),
        "--in",
        s(&pixels),
        "--out",
        s(&pre),
    ];
    ok(&predecrypt);
    let mut with_pre = decrypt.to_vec();
    with_pre.extend(["--pixels", s(&pre)]);
    ok(&with_pre);
    assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
    // One pre-decryption per render.
    let err = fails(&predecrypt);
    assert!(err.contains("already"), "{err}");
    // Pixels of a render the public cloud never made are refused.
    let err = fails(&[
        "predecrypt",
        "--public",
        s(&public),
        "--in",
        s(&image),
        "--out",
        s(&w.p("x.pre")),
    ]);
    assert!(err.contains("pixel pre-decryption request"), "{err}");
}

/// The files of one render through the file flow, tagged `tag`.
struct Flow {
    req: PathBuf,
    pending: PathBuf,
    partial: PathBuf,
    image: PathBuf,
    png: PathBuf,
    /// Per pixel: the pixels sent for pre-decryption, and those the public
    /// cloud pre-decrypted.
    pixels: Option<(PathBuf, PathBuf)>,
}

/// bob's request of `volume`, rendered, finished and decrypted by the CLI;
/// `per_pixel`: a per-pixel request (of a per-voxel volume), its pixels
/// pre-decrypted by the public cloud before decryption.
fn render_finish_decrypt(w: &Parties, volume: &str, tag: &str, per_pixel: bool) -> Flow {
    let t = |ext: &str| w.p(&format!("{tag}.{ext}"));
    let extra: &[&str] = if per_pixel {
        &["--colour-predecryption", "per-pixel"]
    } else {
        &[]
    };
    let (req, pending) = request_with(w, "bob", tag, extra);
    let f = Flow {
        req,
        pending,
        partial: t("partial"),
        image: t("image"),
        png: t("png"),
        pixels: per_pixel.then(|| (t("pixels"), t("pre"))),
    };
    let (public, bob) = (w.p("public"), w.p("users/bob"));
    let mut args = render_args(&public, &f.req, &f.partial);
    args[4] = volume;
    ok(&args);
    let private = w.p("private");
    let finish = ["finish", "--private", s(&private), "--in", s(&f.partial)];
    let decrypt = [
        "decrypt",
        "--keys",
        s(&bob),
        "--pending",
        s(&f.pending),
        "--in",
        s(&f.image),
        "--out",
        s(&f.png),
    ];
    match &f.pixels {
        None => {
            ok(&[&finish[..], &["--out", s(&f.image)]].concat());
            ok(&decrypt);
        }
        Some((pixels, pre)) => {
            ok(&[
                &finish[..],
                &["--out", s(&f.image), "--pixels-out", s(pixels)],
            ]
            .concat());
            ok(&[
                "predecrypt",
                "--public",
                s(&public),
                "--in",
                s(pixels),
                "--out",
                s(pre),
            ]);
            ok(&[&decrypt[..], &["--pixels", s(pre)]].concat());
        }
    }
    f
}

/// Runs the independent Python reader (written from KEYS.md and MESSAGES.md
/// alone) on bob's files of `f`, and, with `finished_from` (the private
/// cloud's directory), has it redo the private cloud's compositing from
/// the partial render; `None` without python3.
fn run_independent(w: &Parties, f: &Flow, finished_from: Option<&Path>) -> Option<Output> {
    let script =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/independent/decrypt_image.py");
    let mut cmd = Command::new("python3");
    cmd.arg(&script)
        .args([
            "--user-dir",
            s(&w.p("users/bob")),
            "--pending",
            s(&f.pending),
        ])
        .args([
            "--request",
            s(&f.req),
            "--image",
            s(&f.image),
            "--png",
            s(&f.png),
        ]);
    if let Some(private) = finished_from {
        cmd.args(["--partial", s(&f.partial), "--private-dir", s(private)]);
    }
    if let Some((pixels, pre)) = &f.pixels {
        cmd.args(["--pixels", s(pre), "--pixel-request", s(pixels)])
            .args(["--public-dir", s(&w.p("public"))]);
    }
    match cmd.output() {
        Ok(o) => Some(o),
        Err(_) => {
            eprintln!("skipping the independent reader: python3 is not installed");
            None
        }
    }
}

/// An implementation in another language, following the specs, reads the
/// key files and messages of both layouts, recomputes the private cloud's
/// image from the partial render byte for byte (per pixel: each product's
/// plaintext, and the public cloud's pre-decryption byte for byte) and
/// decrypts the same image as the CLI.
#[test]
fn an_independent_python_reader_decrypts_what_the_cli_decrypts() {
    let w = setup();
    pack_and_store(&w, "pv", "5", "per-voxel");
    let private = w.p("private");
    let flows = [
        render_finish_decrypt(&w, "head", "sh", false),
        render_finish_decrypt(&w, "pv", "pv", false),
        render_finish_decrypt(&w, "pv", "pp", true),
    ];
    for f in &flows {
        let Some(out) = run_independent(&w, f, Some(&private)) else {
            return;
        };
        let said = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success()
                && said.starts_with("ok: ")
                && said.contains("compositing recomputed")
                && (f.pixels.is_none() || said.contains("pre-decryption recomputed")),
            "independent reader: {said}{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // Pre-decrypted pixels that are not the public cloud's pre-decryption
    // of what it was sent are told apart (one byte of the last pixel).
    let (_, pre) = flows[2].pixels.as_ref().unwrap();
    let mut bytes = std::fs::read(pre).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(pre, &bytes).unwrap();
    if let Some(out) = run_independent(&w, &flows[2], Some(&private)) {
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("pre-decryption differs"),
            "{err}"
        );
    }
    // A private cloud's image that is not the compositing of its partial
    // render is told apart: the last transmittance varint's low bit
    // flipped, a change the image's own checks do not catch.
    let f = render_finish_decrypt(&w, "head", "tampered", false);
    let mut bytes = std::fs::read(&f.image).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&f.image, &bytes).unwrap();
    if let Some(out) = run_independent(&w, &f, Some(&private)) {
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("differs from its recomputation"),
            "{err}"
        );
    }
}

/// SIGTERM in the middle of `pack` and of `store` removes their temporary
/// files (nothing is left beside the outputs) and exits 143.
#[cfg(unix)]
#[test]
fn sigterm_leaves_no_temporary_files() {
    // Kept whole: one scenario: each signal is checked against the files the runs before left.
    use std::{thread::sleep, time::Duration};
    let w = setup();
    let out_dir = w.p("out");
    std::fs::create_dir(&out_dir).unwrap();
    let big = out_dir.join("big.3dcv");
    let leftovers = |dir: &Path| -> Vec<String> {
        std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with('.') && n != ".lock")
            .collect()
    };
    let term = |args: &[&str]| -> Option<i32> {
        let mut child = bin().args(args).spawn().unwrap();
        sleep(Duration::from_millis(700));
        if child.try_wait().unwrap().is_some() {
            return None; // finished before the signal: nothing to check
        }
        let pid = child.id().to_string();
        assert!(
            Command::new("kill")
                .args(["-TERM", &pid])
                .status()
                .unwrap()
                .success()
        );
        child.wait().unwrap().code()
    };
    let alice = w.p("users/alice");
    let pack = [
        "--quiet",
        "pack",
        "--phantom",
        "48",
        "--layout",
        "per-voxel",
        "--keys",
        s(&alice),
        "--user",
        "alice",
        "--out",
        s(&big),
    ];
    let code = term(&pack);
    assert!(
        code.is_some(),
        "pack finished before the signal; no interruption was tested"
    );
    assert_eq!(code, Some(143));
    assert!(leftovers(&out_dir).is_empty(), "{:?}", leftovers(&out_dir));
    assert!(!big.exists());
    // The same for store (re-encryption of a finished pack, shared layout:
    // fast to pack, a few seconds to store).
    ok(&[
        "pack",
        "--phantom",
        "64",
        "--keys",
        s(&alice),
        "--user",
        "alice",
        "--out",
        s(&big),
    ]);
    let public = w.p("public");
    let code = term(&[
        "--quiet",
        "store",
        "--public",
        s(&public),
        "--volume",
        "big",
        s(&big),
    ]);
    if let Some(code) = code {
        assert_eq!(code, 143);
        let vols = w.p("public/volumes");
        assert!(leftovers(&vols).is_empty(), "{:?}", leftovers(&vols));
        assert!(!vols.join("big.3dcv").exists());
    }
}

/// Six `kma add-user` processes at once and a `kma revoke` racing them:
/// every user keeps its server and opacity keys, and the revocation holds
/// (bob's next render is refused), run after run.
#[test]
fn concurrent_kma_commands_lose_no_update() {
    let w = setup();
    let (kma, public, private) = (w.p("kma"), w.p("public"), w.p("private"));
    for round in 0..2 {
        let users: Vec<String> = (0..6).map(|i| format!("u{round}{i}")).collect();
        let mut children: Vec<_> = users
            .iter()
            .map(|u| {
                bin()
                    .args([
                        "kma",
                        "add-user",
                        "--dir",
                        s(&kma),
                        "--user",
                        u,
                        "--user-dir",
                    ])
                    .arg(w.p(&format!("users/{u}")))
                    .args(["--public", s(&public), "--private", s(&private)])
                    .stdout(std::process::Stdio::null())
                    .spawn()
                    .unwrap()
            })
            .collect();
        if round == 0 {
            children.push(
                bin()
                    .args(["kma", "revoke", "--dir", s(&kma), "--user", "bob"])
                    .args(["--public", s(&public), "--private", s(&private)])
                    .stdout(std::process::Stdio::null())
                    .spawn()
                    .unwrap(),
            );
        }
        for mut c in children {
            assert!(c.wait().unwrap().success());
        }
        // Every new user can render (keys at both clouds), bob cannot.
        for u in &users {
            ok(&[
                "policy",
                "--public",
                s(&public),
                "--volume",
                "head",
                "--allow",
                u,
            ]);
            let (req, _) = request(&w, u, &format!("{u}-r"));
            let partial = w.p(&format!("{u}.partial"));
            ok(&render_args(&public, &req, &partial));
            ok(&[
                "finish",
                "--private",
                s(&private),
                "--in",
                s(&partial),
                "--out",
                s(&w.p(&format!("{u}.image"))),
            ]);
        }
        let (req, _) = request(&w, "bob", &format!("bob-{round}"));
        let err = fails(&render_args(
            &public,
            &req,
            &w.p(&format!("bob-{round}.partial")),
        ));
        assert!(err.contains("revoked"), "{err}");
    }
}

/// A trusted writer packs with `--direct`; `store` takes its volume
/// without re-encryption and bob renders it; once the writer is removed,
/// `store` refuses its file with one line naming the cause.
#[test]
fn a_trusted_writer_packs_directly_and_is_refused_once_removed() {
    // Kept whole: one scenario: the refusal at its end is of the volume its first steps made.
    let w = setup();
    let (kma, public, lab) = (w.p("kma"), w.p("public"), w.p("lab"));
    let add = ok(&[
        "kma",
        "add-writer",
        "--dir",
        s(&kma),
        "--writer",
        "lab",
        "--writer-dir",
        s(&lab),
        "--public",
        s(&public),
    ]);
    assert!(add.contains("writer \"lab\" added"), "{add}");
    let packed = w.p("lab.3dcv");
    ok(&[
        "pack",
        "--phantom",
        "5",
        "--layout",
        "per-voxel",
        "--keys",
        s(&lab),
        "--user",
        "lab",
        "--direct",
        "--out",
        s(&packed),
    ]);
    assert!(ok(&["inspect", s(&packed)]).contains("server-encrypted"));
    ok(&[
        "store",
        "--public",
        s(&public),
        "--volume",
        "labvol",
        "--allow",
        "bob",
        s(&packed),
    ]);
    assert_eq!(
        std::fs::read(public.join("volumes/labvol.3dcv")).unwrap(),
        std::fs::read(&packed).unwrap()
    );
    let (req, pending) = request(&w, "bob", "lab");
    let (partial, image, png) = (w.p("lab.partial"), w.p("lab.image"), w.p("lab.png"));
    ok(&[
        "render",
        "--public",
        s(&public),
        "--volume",
        "labvol",
        "--request",
        s(&req),
        "--out",
        s(&partial),
    ]);
    finish_and_decrypt(&w, &partial, &image, &pending, &png);
    // A user's key directory is not a writer's.
    let err = fails(&[
        "pack",
        "--phantom",
        "4",
        "--keys",
        s(&w.p("users/alice")),
        "--user",
        "alice",
        "--direct",
        "--out",
        s(&w.p("x.3dcv")),
    ]);
    assert!(err.contains("writer keys"), "{err}");
    ok(&[
        "kma",
        "revoke-writer",
        "--dir",
        s(&kma),
        "--writer",
        "lab",
        "--public",
        s(&public),
    ]);
    let err = fails(&[
        "store",
        "--public",
        s(&public),
        "--volume",
        "again",
        s(&packed),
    ]);
    assert!(err.contains("not a trusted writer"), "{err}");
}

/// List-valued options take their values as their help shows them
/// (`X Y Z`) or comma-separated, and refuse any other count in one line.
#[test]
fn list_options_parse_spaced_or_comma_separated() {
    let w = setup();
    let req = |extent: &[&str]| -> Vec<String> {
        let (out, pending) = (w.p("x.req"), w.p("x.pending"));
        let mut args: Vec<String> = [
            "request",
            "--keys",
            s(&w.p("users/bob")),
            "--user",
            "bob",
            "--width",
            "2",
            "--height",
            "2",
            "--force",
            "--out",
            s(&out),
            "--pending",
            s(&pending),
            "--extent",
        ]
        .iter()
        .map(|a| a.to_string())
        .collect();
        args.extend(extent.iter().map(|a| a.to_string()));
        args
    };
    fn strs(v: &[String]) -> Vec<&str> {
        v.iter().map(String::as_str).collect()
    }
    ok(&strs(&req(&["127", "127", "83"])));
    ok(&strs(&req(&["127,127,83"])));
    let err = fails(&strs(&req(&["127", "127"])));
    assert!(err.contains("--extent needs three values"), "{err}");
    let err = fails(&strs(&req(&["1,2,3,4"])));
    assert!(err.contains("--extent needs three values"), "{err}");
    // attack's known voxel and colour, likewise.
    let f = w.p("missing.3dcv");
    for kv in [["1", "2", "3"].as_slice(), &["1,2,3"]] {
        let mut a = vec!["attack", s(&f), "--out", "x.raw", "--known-voxel"];
        a.extend(kv);
        let err = fails(&a);
        assert!(err.contains("not found"), "{err}");
    }
    let err = fails(&["attack", s(&f), "--out", "x.raw", "--known-rgba", "1", "2"]);
    assert!(err.contains("--known-rgba four"), "{err}");
}

/// `pack` warns, in one line, when the transfer function leaves (almost)
/// nothing visible or makes (almost) everything opaque, and says nothing
/// with the phantom's own preset; the volume is packed either way.
#[test]
fn pack_warns_when_the_transfer_function_hides_everything() {
    let w = setup();
    let pack = |tf: &str, out: &str| {
        let o = run(&[
            "--force",
            "pack",
            "--phantom",
            "12",
            "--keys",
            s(&w.p("users/alice")),
            "--user",
            "alice",
            "--layout",
            "per-voxel",
            "--tf",
            tf,
            "--out",
            s(&w.p(out)),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let hide = w.p("hide.tf");
    std::fs::write(
        &hide,
        "3dcrypt-tf 1\nwindow 0 1\npoint 0 1 1 1 0\npoint 1 1 1 1 0\n",
    )
    .unwrap();
    let err = pack(s(&hide), "hidden.3dcv");
    assert!(
        err.contains("warning: the transfer function leaves 0 of 1728 voxels visible"),
        "{err}"
    );
    let solid = w.p("solid.tf");
    std::fs::write(
        &solid,
        "3dcrypt-tf 1\nwindow 0 1\npoint 0 1 1 1 1\npoint 1 1 1 1 1\n",
    )
    .unwrap();
    let err = pack(s(&solid), "solid.3dcv");
    assert!(err.contains("voxels fully opaque"), "{err}");
    let err = pack("phantom", "fine.3dcv");
    assert!(!err.contains("transfer function"), "{err}");
}

/// An oriented input (NRRD, not the identity) through the whole encrypted
/// pipeline: the stored volume carries its orientation, the public cloud
/// samples through it, and the decrypted named view equals the integer
/// reference (which uses the same orientation) bit for bit; the crop and
/// the shading options reach the header.
#[test]
fn oriented_input_renders_exactly_through_the_clouds() {
    let tmp = tempfile::tempdir().unwrap();
    let (nx, ny, nz) = (10usize, 9usize, 8usize);
    let mut bytes = format!(
        "NRRD0004\ntype: uchar\ndimension: 3\nsizes: {nx} {ny} {nz}\nspace: RAS\n\
         space directions: (0,0,1.5) (-1,0,0) (0,-2,0)\nencoding: raw\n\n"
    )
    .into_bytes();
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                let inside = (3..nx - 2).contains(&x) && (2..ny - 3).contains(&y) && z > 2;
                bytes.push(if inside {
                    (20 * x + 10 * y + 5 * z) as u8
                } else {
                    0
                });
            }
        }
    }
    let input = tmp.path().join("o.nrrd");
    std::fs::write(&input, bytes).unwrap();
    let out = tmp.path().join("demo");
    ok(&[
        "demo",
        "--out",
        s(&out),
        "--input",
        s(&input),
        "--tf",
        "mri-head",
        "--crop",
        "--specular",
        "0.4",
        "--light",
        "1,-1,0.5",
        "--view",
        "left",
        "--azimuth",
        "20",
        "--image",
        "5",
    ]);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["exact"], true, "{summary}");
    let header = ok(&[
        "inspect",
        summary["files"]["stored_volume"].as_str().unwrap(),
    ]);
    assert!(header.contains("orientation"), "{header}");
    assert!(header.contains("cropped_from"), "{header}");
    assert!(header.contains(" 0.4 16"), "{header}");
}

/// `request` frames its view from a volume file's header, or from
/// --extent; with neither it says which to give.
#[test]
fn request_frames_from_the_volume_file() {
    let w = setup();
    // The packed file's header frames as well as the stored one's.
    let packed = w.p("alice-head.3dcv");
    let (bob, out, pending) = (w.p("users/bob"), w.p("f.req"), w.p("f.pending"));
    let base = |extra: &[&str]| {
        let mut a = vec![
            "--force",
            "request",
            "--keys",
            s(&bob),
            "--user",
            "bob",
            "--width",
            "3",
            "--height",
            "3",
            "--out",
            s(&out),
            "--pending",
            s(&pending),
        ];
        a.extend_from_slice(extra);
        a.iter().map(|x| x.to_string()).collect::<Vec<_>>()
    };
    let err = fails(&base(&[]).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(err.contains("give --volume FILE"), "{err}");
    ok(&base(&["--volume", s(&packed)])
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>());
    // The framed request renders at the public cloud.
    let (public, partial) = (w.p("public"), w.p("f.partial"));
    ok(&render_args(&public, &out, &partial));
    let err = fails(
        &base(&["--volume", s(&w.p("nope.3dcv"))])
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    assert!(err.contains("nope.3dcv"), "{err}");
}

/// `render` says what it will take before it starts (rays, samples, a time
/// measured on this machine, the partial render's size) and refuses a
/// request over `--max-samples`, writing nothing, with the option named.
#[test]
fn render_prints_its_cost_and_refuses_over_budget() {
    let w = setup();
    let (req, _) = request(&w, "bob", "cost");
    let (out, public) = (w.p("cost.partial"), w.p("public"));
    let mut args = render_args(&public, &req, &out);
    args.extend(["--max-samples", "10"]);
    let o = run(&args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("samples exceed this party's limit of 10") && err.contains("--max-samples"),
        "{err}"
    );
    assert!(!out.exists());
    let o = run(&render_args(&public, &req, &out));
    assert!(o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    let line = err
        .lines()
        .find(|l| l.starts_with("render: 16 rays, "))
        .expect("a cost line before the render");
    assert!(
        line.contains("on this machine") && line.contains("partial render"),
        "{line}"
    );
    assert!(out.exists());
}

/// `--force` never lets an output land on a party's state or on the
/// step's own input: the public cloud's key store, the private cloud's
/// opacity keys, a stored volume, the request's own volume file; each
/// refusal names the file and leaves it as it was.
#[test]
fn outputs_never_replace_a_partys_state_or_an_input_even_with_force() {
    let w = setup();
    let (req, pending) = request(&w, "bob", "r");
    let bob = w.p("users/bob");
    let (public, private) = (w.p("public"), w.p("private"));
    let volume = w.p("alice-head.3dcv");
    let (keystore, stored) = (
        public.join("keystore.3dk"),
        public.join("volumes/head.3dcv"),
    );
    let cases: Vec<(Vec<&str>, PathBuf)> = vec![
        (render_args(&public, &req, &keystore), keystore.clone()),
        (render_args(&public, &req, &stored), stored.clone()),
        (
            vec![
                "finish",
                "--private",
                s(&private),
                "--in",
                s(&req),
                "--out",
                "PLACEHOLDER",
            ],
            private.join("opacity-keys.3dk"),
        ),
        (
            request_args(&bob, &volume, &pending, "PLACEHOLDER"),
            volume.clone(),
        ),
    ];
    for (args, target) in &cases {
        let before = std::fs::read(target).unwrap();
        let mut args: Vec<&str> = args
            .iter()
            .map(|a| if *a == "PLACEHOLDER" { s(target) } else { a })
            .collect();
        args.insert(0, "--force");
        let err = fails(&args);
        assert!(
            err.contains(s(target)) && (err.contains("write it outside") || err.contains("is the")),
            "{args:?}: {err}"
        );
        assert!(
            std::fs::read(target).unwrap() == before,
            "{args:?} changed {target:?}"
        );
    }
}

/// Bad view, shading and limit values are refused before any work, each
/// naming its option: the demo's output directory is not even made.
#[test]
fn bad_view_and_looks_values_are_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let cases: &[(&[&str], &str)] = &[
        (&["--step", "0"], "--step"),
        (&["--fov", "0"], "--fov"),
        (&["--ortho", "0"], "--ortho"),
        (&["--azimuth", "NaN"], "--azimuth"),
        (&["--elevation", "1e300"], "--elevation"),
        (&["--distance=-5"], "--distance"),
        (&["--max-samples", "0"], "--max-samples"),
        (&["--ambient", "2"], "--ambient"),
        (&["--tf", "nosuch"], "nosuch"),
        (&["--light", "0,0,0"], "light"),
    ];
    for (extra, named) in cases {
        let mut args = vec!["demo", "--layout", "per-voxel", "--out", s(&out)];
        args.extend_from_slice(extra);
        let o = run(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{extra:?} was accepted");
        assert!(!err.contains("panicked"), "{extra:?}: {err}");
        assert!(err.contains(named), "{extra:?}: {err}");
        assert!(!out.exists(), "{extra:?}: work began before the refusal");
    }
}

/// A request larger than any party renders is refused when it is made,
/// with the limit; one within it (a long thin image) is made.
#[test]
fn a_request_over_the_pixel_limit_is_refused_when_made() {
    let w = setup();
    let req = |wd: &str, ht: &str| {
        let (out, pending) = (w.p(&format!("{wd}.req")), w.p(&format!("{wd}.pending")));
        run(&[
            "request",
            "--keys",
            s(&w.p("users/bob")),
            "--user",
            "bob",
            "--width",
            wd,
            "--height",
            ht,
            "--extent",
            "5,5,5",
            "--out",
            s(&out),
            "--pending",
            s(&pending),
        ])
    };
    let o = req("4096", "4096");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("pixels exceed this party's limit of 4194304"),
        "{err}"
    );
    assert!(!w.p("4096.req").exists());
    let o = req("8192", "64");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// A revocation at the public cloud alone is finished later at the
/// private cloud, as its warning says; with nothing left, a revocation is
/// refused.
#[test]
fn a_public_only_revocation_is_finished_at_the_private_cloud_later() {
    let w = setup();
    let (kma, public, private) = (w.p("kma"), w.p("public"), w.p("private"));
    let revoke = |extra: &[&str]| {
        let mut args = vec![
            "kma",
            "revoke",
            "--dir",
            s(&kma),
            "--user",
            "bob",
            "--public",
            s(&public),
        ];
        args.extend_from_slice(extra);
        run(&args)
    };
    let o = revoke(&["--public-only"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("revoke there too with --private"));
    let opacity = w.p("private/opacity-keys.3dk");
    let before = std::fs::read(&opacity).unwrap();
    let o = revoke(&["--private", s(&private)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        std::fs::read(&opacity).unwrap() != before,
        "bob's opacity key was kept"
    );
    let o = revoke(&["--private", s(&private)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("revoked already"),
        "{err}"
    );
}

/// Every verb that reads a volume names every format it reads, DICOM
/// included, in its help.
#[test]
fn every_volume_reader_names_every_format_in_its_help() {
    for verb in [&["pack"][..], &["demo"], &["preview"]] {
        let mut args = verb.to_vec();
        args.push("--help");
        let o = run(&args);
        let help = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{verb:?}: {help}");
        for format in [
            ".nii.gz",
            ".nrrd",
            ".nhdr",
            ".dcm",
            "DICOM series",
            "sidecar",
        ] {
            assert!(
                help.contains(format),
                "{verb:?} --help omits {format}: {help}"
            );
        }
    }
}

/// The property behind the refusals above, over every verb that writes a
/// named output and every path of every party's state: each existing file
/// and folder of the KMA, both clouds and both users (found by walking
/// their directories, so a file added later is covered), and a new name
/// inside each of their folders. Each is refused, `--force` or not, and
/// no party directory changes by a byte.
#[test]
fn no_verb_writes_into_a_partys_directory() {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            out.push(p.clone());
            if p.is_dir() && !p.is_symlink() {
                out.push(p.join("new-output"));
                walk(&p, out);
            }
        }
    }
    fn snapshot(root: &Path) -> Vec<(PathBuf, Vec<u8>)> {
        let mut all = Vec::new();
        walk(root, &mut all);
        let mut files: Vec<(PathBuf, Vec<u8>)> = all
            .into_iter()
            .filter(|p| p.is_file())
            .map(|p| {
                let b = std::fs::read(&p).unwrap();
                (p, b)
            })
            .collect();
        files.sort();
        files
    }
    let w = setup();
    let (req, pending) = request(&w, "bob", "r");
    let parties = ["kma", "public", "private", "users/alice", "users/bob"].map(|d| w.p(d));
    let mut targets = Vec::new();
    for d in &parties {
        walk(d, &mut targets);
    }
    assert!(targets.len() > 20, "{targets:?}");
    let before: Vec<_> = parties.iter().map(|d| snapshot(d)).collect();
    let (public, private, alice, bob) = (
        w.p("public"),
        w.p("private"),
        w.p("users/alice"),
        w.p("users/bob"),
    );
    let volume = w.p("alice-head.3dcv");
    // Each verb writes a fresh output outside the parties (so a refusal
    // below is the output's, not a broken command's).
    let fresh = w.p("fresh");
    std::fs::create_dir(&fresh).unwrap();
    let partial = fresh.join("partial");
    ok(&render_args(&public, &req, &partial));
    let mut all = vec![(fresh.join("ok"), true)];
    all.extend(targets.iter().map(|t| (t.clone(), false)));
    for (target, allowed) in &all {
        let t = s(target);
        let verbs: Vec<Vec<&str>> = vec![
            render_args(&public, &req, target),
            vec![
                "finish",
                "--private",
                s(&private),
                "--in",
                s(&partial),
                "--out",
                t,
            ],
            request_args(&bob, &volume, &pending, t),
            vec![
                "pack",
                "--phantom",
                "4",
                "--keys",
                s(&alice),
                "--user",
                "alice",
                "--out",
                t,
            ],
        ];
        for args in verbs {
            for force in [false, true] {
                let mut a = args.clone();
                if force || *allowed {
                    a.insert(0, "--force");
                }
                let o = run(&a);
                let err = String::from_utf8_lossy(&o.stderr);
                assert!(!err.contains("panicked"), "{a:?}: {err}");
                if *allowed {
                    assert!(o.status.success(), "{a:?}: {err}");
                } else {
                    assert!(!o.status.success(), "{a:?} wrote into a party's state");
                }
            }
        }
    }
    let after: Vec<_> = parties.iter().map(|d| snapshot(d)).collect();
    assert!(before == after, "a party's directory changed");
}

/// One wording for who may render a volume, in store's and policy's
/// answers alike.
#[test]
fn store_and_policy_say_who_may_render_in_one_wording() {
    let w = setup();
    let packed = w.p("alice-head.3dcv");
    let public = w.p("public");
    let stored = ok(&[
        "store",
        "--public",
        s(&public),
        "--volume",
        "again",
        "--allow",
        "bob",
        s(&packed),
    ]);
    assert!(
        stored.contains("may be rendered by: alice, bob"),
        "{stored}"
    );
    let changed = ok(&[
        "policy",
        "--public",
        s(&public),
        "--volume",
        "again",
        "--deny",
        "bob",
    ]);
    assert_eq!(changed.trim(), "volume \"again\" may be rendered by: alice");
}

/// `--version` names the formats this build reads and writes.
#[test]
fn version_names_the_format_versions() {
    let long = ok(&["--version"]);
    for part in [
        env!("CARGO_PKG_VERSION"),
        "3DCRYPTV 1.",
        "3DCKEY version 3 (4 for user keys, 5 for viewer keys",
        "messages between the parties: version 7",
    ] {
        assert!(long.contains(part), "--version omits {part:?}: {long}");
    }
}
