//! The encrypted three-party pipeline, decrypted, equals the integer
//! reference bit for bit: several views, both layouts, both key sizes,
//! outsourced by one user and rendered for another.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::World;

use crypt3d_core::{
    MasterSecret, MasterSecretBundle, Profile, UserKeyBundle,
    crypto_bigint::{NonZero, Uint},
};
use crypt3d_format::{Layout, Limits, VolumeView};
use crypt3d_render::{
    Camera, Classified, Error, Image, Projection, RenderOptions, View,
    messages::{
        ColourPredecryption, EncryptedImage, Field, Message, PartialRender, PartialRenderReader,
        PartialRenderWriter, PixelPredecryptionRequest, PredecryptedPixels, Problem, RenderRequest,
    },
    parties::{
        Composited, CompositingSeed, ImagePiece, ImageUser, PrivateCloud, PublicCloud,
        encrypt_volume, store_volume, validate_direct_volume,
    },
    render_integer,
};
use rand_chacha::ChaCha20Rng;
use rand_core::SeedableRng;

fn world<const H: usize, const L: usize, const W: usize>(seed: u64) -> World<H, L, W> {
    World::new(&mut ChaCha20Rng::seed_from_u64(seed), &["alice", "bob"])
}

fn views(n: usize, side: u32) -> Vec<View> {
    let e = [n as f64 - 1.0; 3];
    vec![
        View {
            camera: Camera::orbit(
                e,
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
        },
        View {
            camera: Camera::orbit(
                e,
                -70.0,
                -35.0,
                2.0,
                Projection::Orthographic {
                    height: n as f64 * 1.2,
                },
            ),
            width: side + 1,
            height: side,
            step: 0.7,
        },
    ]
}

/// Slot ranges `(first, count)` covering `n` slots in pieces of uneven
/// sizes (1, 2, 3, … slots), as a scale-out splits a render.
fn uneven_ranges(n: usize) -> Vec<(usize, usize)> {
    let (mut out, mut at, mut size) = (Vec::new(), 0, 1);
    while at < n {
        let k = size.min(n - at);
        out.push((at, k));
        at += k;
        size += 1;
    }
    out
}

/// The partial render of `req` made range by range, as workers make it:
/// the head, then each range's rays written in order.
fn split_render<const H: usize, const L: usize, const W: usize>(
    public: &PublicCloud<'_, H, L, W>,
    req: &RenderRequest,
    ranges: &[(usize, usize)],
) -> Vec<u8> {
    let head = public.head(req).unwrap();
    let per = head.sample_bytes();
    let mut w = PartialRenderWriter::new(&head, Vec::new()).unwrap();
    for (first, count) in ranges {
        let piece = public.render_slots(req, *first, *count, |_, _| {}).unwrap();
        let mut off = 0;
        for l in &head.ray_lengths()[*first..first + count] {
            let n = *l as usize * per;
            w.write_ray(&piece[off..off + n]).unwrap();
            off += n;
        }
        assert_eq!(off, piece.len(), "a piece holds its rays' samples only");
    }
    w.finish().unwrap()
}

/// `pr` composited range by range with one seed, as workers composite it,
/// and assembled (the pieces through their stored encoding).
fn split_finish<const H: usize, const L: usize, const W: usize>(
    private: &PrivateCloud<W>,
    pr: &PartialRender,
    seed: &CompositingSeed,
    ranges: &[(usize, usize)],
) -> Composited {
    let (head, per) = (pr.head(), pr.head().sample_bytes());
    let mut off = 0;
    let mut pieces = Vec::new();
    for (first, count) in ranges {
        let bytes: usize = head.ray_lengths()[*first..first + count]
            .iter()
            .map(|l| *l as usize * per)
            .sum();
        let samples = &pr.samples()[off..off + bytes];
        off += bytes;
        let piece = private
            .composite_rays::<H, L>(head, seed, *first, *count, samples, |_, _| {})
            .unwrap();
        assert_eq!((piece.first(), piece.len()), (*first as u64, *count));
        let stored = postcard::to_allocvec(&piece).unwrap();
        pieces.push(postcard::from_bytes::<ImagePiece>(&stored).unwrap());
    }
    private.assemble::<H, L>(head, pieces).unwrap()
}

/// Alice's user-encrypted file of `v` in `layout`.
fn encrypt_file<const H: usize, const L: usize, const W: usize>(
    w: &World<H, L, W>,
    v: &Classified,
    layout: Layout,
    seed: u64,
) -> Vec<u8> {
    let mut rng = ChaCha20Rng::seed_from_u64(seed);
    common::encrypt_file(v, &w.params, w.user("alice"), layout, &mut rng)
}

/// The public cloud's stored (re-encrypted) file of a user-encrypted one.
fn store_file<const H: usize, const L: usize, const W: usize>(
    w: &World<H, L, W>,
    user_file: &[u8],
) -> Vec<u8> {
    common::store_file::<H, L, W>(user_file, &w.store)
}

/// Outsourced by alice, stored, rendered for `user` with the colour
/// pre-decrypted per sample (the 3DCrypt paper's pipeline), decrypted.
fn run<const H: usize, const L: usize, const W: usize>(
    w: &World<H, L, W>,
    v: &Classified,
    layout: Layout,
    views: &[View],
    user: &str,
) -> Vec<(Image, Image)> {
    run_with(w, v, layout, views, user, ColourPredecryption::PerSample)
}

/// [`run`] with a choice of where the colour is pre-decrypted.
fn run_with<const H: usize, const L: usize, const W: usize>(
    w: &World<H, L, W>,
    v: &Classified,
    layout: Layout,
    views: &[View],
    user: &str,
    mode: ColourPredecryption,
) -> Vec<(Image, Image)> {
    // Kept whole: the whole pipeline in the paper's order, every party's step once; what each
    // step hands on is what the next takes.
    let mut rng = ChaCha20Rng::seed_from_u64(99);
    let sbytes = store_file(w, &encrypt_file(w, v, layout, 98));
    let sv = VolumeView::parse(&sbytes, &Limits::DEFAULT).unwrap();
    sv.verify().unwrap();
    let public = PublicCloud::<H, L, W>::new(&sv, &w.store, &w.policy)
        .unwrap()
        .with_seal_key(common::seal());
    let keys = w.user(user);
    let me = ImageUser::new(
        user,
        &keys.colour,
        keys.opacity.fingerprint(),
        w.enrolment(user),
    )
    .with_seal_key(common::seal_public());
    let mut out = Vec::new();
    for view in views {
        let (req, pending) = me.request_with(*view, mode, &mut rng).unwrap();
        // Every hop goes through the wire format.
        let req = RenderRequest::decode(&req.encode().unwrap(), 1 << 16).unwrap();
        let bytes = public
            .render_to(&req, std::io::Cursor::new(Vec::new()), |_, _| {})
            .unwrap()
            .into_inner();
        // Rendered in slot order onto a plain stream: the same bytes.
        let mut batches = 0;
        let streamed = public
            .render_stream(&req, Vec::new(), |_, _| batches += 1)
            .unwrap();
        assert!(streamed == bytes, "render_stream differs from render_to");
        assert!(batches >= 1);
        let pr = PartialRender::decode(&bytes, 1 << 30).unwrap();
        let ranges = uneven_ranges(view.pixels());
        assert_eq!(split_render(&public, &req, &ranges), bytes);
        // The plan counts exactly the samples rendered, and sizes the
        // partial render within its head's slack; calibration renders some.
        let plan = public.plan(&req).unwrap();
        assert_eq!(plan.rays, view.pixels() as u64);
        assert_eq!(
            plan.samples,
            pr.head()
                .ray_lengths()
                .iter()
                .map(|l| u64::from(*l))
                .sum::<u64>()
        );
        let actual = bytes.len() as u64;
        assert!(
            plan.partial_bytes >= actual && plan.partial_bytes <= actual + actual / 10 + 4096,
            "planned {} bytes, wrote {actual}",
            plan.partial_bytes
        );
        // An image user counts the same from the public header alone.
        let grid = crypt3d_render::sampling::Grid::of_header(sv.header()).unwrap();
        assert_eq!(
            crypt3d_render::sampling::count_samples(view, &grid, u32::MAX),
            plan.samples
        );
        let (timed_plan, (timed, secs)) = public.calibrate(&req, 5).unwrap();
        assert_eq!(timed_plan, plan);
        assert!((timed >= 5 || timed == plan.samples) && secs >= 0.0);
        let done = w
            .private
            .finish::<H, L, _>(&pr, &mut ChaCha20Rng::seed_from_u64(7))
            .unwrap();
        // Compositing the stream ray batch by ray batch gives the same image
        // (and, per pixel, the same re-randomised pixels from the same seed).
        let reader = PartialRenderReader::new(&bytes[..], 1 << 20).unwrap();
        let streamed = w
            .private
            .finish_stream::<H, L, _, _>(reader, &mut ChaCha20Rng::seed_from_u64(7), |_, _| {})
            .unwrap();
        assert_eq!(streamed, done);
        // Composited in pieces, with the seed `finish` drew: the same again.
        let seed = CompositingSeed::generate(&mut ChaCha20Rng::seed_from_u64(7));
        assert_eq!(
            split_finish::<H, L, W>(&w.private, &pr, &seed, &ranges),
            done
        );
        let mut img = EncryptedImage::decode(&done.image.encode().unwrap(), 1 << 30).unwrap();
        match mode {
            ColourPredecryption::PerSample => assert!(done.predecryption.is_none()),
            ColourPredecryption::PerPixel => {
                // Without its pixels the image does not decrypt.
                assert!(matches!(
                    me.decrypt::<H, L>(&img, &pending, [0, 0, 0]),
                    Err(Error::PixelsDetached)
                ));
                let pp = done.predecryption.unwrap();
                let pp = PixelPredecryptionRequest::decode(&pp.encode().unwrap(), 1 << 30).unwrap();
                let px = public.predecrypt_pixels(&pp, &req).unwrap();
                let px = PredecryptedPixels::decode(&px.encode().unwrap(), 1 << 30).unwrap();
                img.attach_pixels(px).unwrap();
            }
        }
        let got = me.decrypt::<H, L>(&img, &pending, [0, 0, 0]).unwrap();
        let want = render_integer(v, view, &RenderOptions::default()).unwrap();
        out.push((got, want));
    }
    out
}

#[test]
fn shared_layout_1024_matches_integer_reference_for_another_user() {
    let w = world::<16, 32, 34>(1);
    let v = common::phantom(10);
    for (got, want) in run(&w, &v, Layout::SharedE1, &views(10, 10), "bob") {
        assert!(
            want.pixels.iter().any(|p| p[3] > 0),
            "the view shows something"
        );
        assert_eq!(got, want);
    }
}

#[test]
fn per_voxel_layout_1024_matches_integer_reference() {
    let w = world::<16, 32, 34>(2);
    let v = common::phantom(6);
    for (got, want) in run(&w, &v, Layout::PerVoxelE1, &views(6, 3), "bob") {
        assert!(want.pixels.iter().any(|p| p[3] > 0));
        assert_eq!(got, want);
    }
}

/// A split render refuses what does not fit it: slot ranges past the last
/// slot, a piece's samples too short or too long, and pieces out of
/// order, missing, repeated or of the wrong size.
#[test]
fn split_renders_refuse_ranges_and_pieces_that_do_not_fit() {
    let w = world::<16, 32, 34>(5);
    let v = common::phantom(6);
    let sbytes = store_file(&w, &encrypt_file(&w, &v, Layout::PerVoxelE1, 4));
    let sv = VolumeView::parse(&sbytes, &Limits::DEFAULT).unwrap();
    let public = PublicCloud::<16, 32, 34>::new(&sv, &w.store, &w.policy)
        .unwrap()
        .with_seal_key(common::seal());
    let (req, _) = w
        .image_user("bob")
        .request_with(
            views(6, 3)[0],
            ColourPredecryption::PerPixel,
            &mut ChaCha20Rng::seed_from_u64(3),
        )
        .unwrap();
    let n = req.view().pixels();
    for (first, count) in [(n, 1), (0, n + 1), (usize::MAX, 2)] {
        assert!(matches!(
            public.render_slots(&req, first, count, |_, _| {}),
            Err(Error::Stream(_))
        ));
    }
    let head = public.head(&req).unwrap();
    let seed = CompositingSeed::generate(&mut ChaCha20Rng::seed_from_u64(1));
    let piece = |first: usize, count: usize| {
        let s = public.render_slots(&req, first, count, |_, _| {}).unwrap();
        w.private
            .composite_rays::<16, 32>(&head, &seed, first, count, &s, |_, _| {})
            .unwrap()
    };
    let s = public.render_slots(&req, 0, 2, |_, _| {}).unwrap();
    for bad in [&s[..s.len() - 1], &[s.as_slice(), &[0]].concat()[..]] {
        assert!(matches!(
            w.private
                .composite_rays::<16, 32>(&head, &seed, 0, 2, bad, |_, _| {}),
            Err(Error::Stream(_))
        ));
    }
    let (a, b, c) = (piece(0, 2), piece(2, 3), piece(5, n - 5));
    assert!(
        w.private
            .assemble::<16, 32>(&head, [a.clone(), b.clone(), c.clone()])
            .is_ok()
    );
    for pieces in [
        vec![b.clone(), a.clone(), c.clone()],
        vec![a.clone(), c.clone()],
        vec![a.clone(), b.clone()],
        vec![a.clone(), a.clone(), b.clone(), c.clone()],
        vec![a.clone(), b.clone(), c.clone(), c.clone()],
    ] {
        assert!(matches!(
            w.private.assemble::<16, 32>(&head, pieces),
            Err(Error::Stream(_))
        ));
    }
    // A piece whose pixels were cut short is refused, not spliced in.
    // (A piece encodes as its fields in order.)
    type Fields = (u64, Vec<u8>, Vec<u64>, Vec<u64>);
    let mut f: Fields = postcard::from_bytes(&postcard::to_allocvec(&b).unwrap()).unwrap();
    f.1.pop();
    let short: ImagePiece = postcard::from_bytes(&postcard::to_allocvec(&f).unwrap()).unwrap();
    assert!(matches!(
        w.private.assemble::<16, 32>(&head, [a, short, c]),
        Err(Error::Stream(_))
    ));
}

/// Every exponent profile renders bit-exact, in both layouts and both
/// pre-decryption modes.
#[test]
fn every_profile_matches_integer_reference() {
    for (seed, profile) in [(31, Profile::Half), (32, Profile::Short)] {
        let w = World::<16, 32, 34>::with_profile(
            &mut ChaCha20Rng::seed_from_u64(seed),
            &["alice", "bob"],
            profile,
        );
        assert_eq!(w.user("bob").profile().unwrap(), profile);
        let v = common::phantom(6);
        for (layout, mode) in [
            (Layout::SharedE1, ColourPredecryption::PerSample),
            (Layout::PerVoxelE1, ColourPredecryption::PerSample),
            (Layout::PerVoxelE1, ColourPredecryption::PerPixel),
        ] {
            for (got, want) in run_with(&w, &v, layout, &views(6, 3), "bob", mode) {
                assert!(want.pixels.iter().any(|p| p[3] > 0));
                assert_eq!(got, want, "{profile}, {layout:?}, {mode:?}");
            }
        }
    }
}

/// The partial render, as bytes, of the first 3² view of a 6³ stored
/// volume, requested by bob with per-pixel colour pre-decryption.
fn render_for_bob(w: &World<16, 32, 34>, stored: &[u8]) -> Result<Vec<u8>, Error> {
    let sv = VolumeView::parse(stored, &Limits::DEFAULT)?;
    let public =
        PublicCloud::<16, 32, 34>::new(&sv, &w.store, &w.policy)?.with_seal_key(common::seal());
    let (req, _) = w.image_user("bob").request_with(
        views(6, 3)[0],
        ColourPredecryption::PerPixel,
        &mut ChaCha20Rng::seed_from_u64(6),
    )?;
    Ok(public
        .render_to(&req, std::io::Cursor::new(Vec::new()), |_, _| {})?
        .into_inner())
}

/// A private cloud holding the opacity instance's trapdoor decrypts every
/// sample's opacity by CRT to what the key gives, and renders bit-exact in
/// both pre-decryption modes and every profile; a trapdoor that does not
/// factor the render's `n` is refused, not used.
#[test]
fn opacity_by_trapdoor_matches_opacity_by_key() {
    for (seed, profile) in [(41, Profile::Full), (42, Profile::Short)] {
        let mut w = World::<16, 32, 34>::with_profile(
            &mut ChaCha20Rng::seed_from_u64(seed),
            &["alice", "bob"],
            profile,
        );
        let v = common::phantom(6);
        // The opacities of one partial render, both ways.
        let sbytes = store_file(&w, &encrypt_file(&w, &v, Layout::PerVoxelE1, 5));
        let bytes = render_for_bob(&w, &sbytes).unwrap();
        let pr = PartialRender::decode(&bytes, 1 << 30).unwrap();
        let by_key = w.private.decrypt_opacities::<16, 32>(&pr).unwrap();
        assert!(by_key.iter().flatten().any(|a| *a > 0));
        let mut with_t = w.private.clone();
        with_t.insert_opacity_trapdoor(w.opacity_trapdoor.clone());
        assert_eq!(with_t.decrypt_opacities::<16, 32>(&pr).unwrap(), by_key);
        // A forged trapdoor under the render's fingerprint: refused.
        let other = World::<16, 32, 34>::new(&mut ChaCha20Rng::seed_from_u64(seed + 10), &["x"]);
        let mut forged = postcard::to_allocvec(&other.opacity_trapdoor).unwrap();
        forged[..32].copy_from_slice(&w.opacity_trapdoor.fingerprint().0);
        let mut bad = w.private.clone();
        bad.insert_opacity_trapdoor(
            postcard::from_bytes::<crypt3d_core::Trapdoor<16>>(&forged).unwrap(),
        );
        assert!(bad.decrypt_opacities::<16, 32>(&pr).is_err());
        assert!(
            bad.finish::<16, 32, _>(&pr, &mut ChaCha20Rng::seed_from_u64(1))
                .is_err()
        );
        // Whole renders, bit-exact.
        w.private = with_t;
        for mode in [
            ColourPredecryption::PerSample,
            ColourPredecryption::PerPixel,
        ] {
            for (got, want) in run_with(&w, &v, Layout::PerVoxelE1, &views(6, 3), "bob", mode) {
                assert!(want.pixels.iter().any(|p| p[3] > 0));
                assert_eq!(got, want, "{profile}, {mode:?}");
            }
        }
    }
}

/// The partial render bob's request for `view` gets from a 6³ phantom
/// stored in the per-voxel layout, colour pre-decrypted per sample
/// (request randomness from `seed`).
fn per_voxel_partial_render(w: &World<16, 32, 34>, view: View, seed: u64) -> PartialRender {
    let v = common::phantom(6);
    let sbytes = store_file(w, &encrypt_file(w, &v, Layout::PerVoxelE1, 5));
    let sv = VolumeView::parse(&sbytes, &Limits::DEFAULT).unwrap();
    let public = PublicCloud::<16, 32, 34>::new(&sv, &w.store, &w.policy)
        .unwrap()
        .with_seal_key(common::seal());
    let (req, _) = w
        .image_user("bob")
        .request_with(
            view,
            ColourPredecryption::PerSample,
            &mut ChaCha20Rng::seed_from_u64(seed),
        )
        .unwrap();
    let bytes = public
        .render_to(&req, std::io::Cursor::new(Vec::new()), |_, _| {})
        .unwrap()
        .into_inner();
    PartialRender::decode(&bytes, 1 << 30).unwrap()
}

/// The private cloud decrypts per-voxel opacities of many rays at once
/// (their powers share lanes) but composites each ray as one by one would:
/// a sample past the point where its ray turned opaque is never used (a
/// corrupt one there changes nothing), a corrupt sample before it stops the
/// render, in rays across several lane groups, with the trapdoor and with
/// the key.
#[test]
fn samples_past_an_opaque_point_are_never_used() {
    let w = world::<16, 32, 34>(44);
    let mut view = views(6, 3)[0];
    (view.width, view.height) = (9, 7);
    let pr = per_voxel_partial_render(&w, view, 6);
    let head = pr.head().clone();
    let (eb, per) = (head.element_bytes(), head.sample_bytes());
    let lengths = head.ray_lengths().to_vec();
    assert!(lengths.len() > 32, "rays in three lane groups at least");
    let starts: Vec<usize> = lengths
        .iter()
        .scan(0usize, |at, l| {
            let s = *at;
            *at += *l as usize * per;
            Some(s)
        })
        .collect();
    // Every third ray with three samples or more: its second sample made
    // fully opaque (`e2 = 1 + M·n`, which the trapdoor decrypts to M), its
    // last made a non-unit.
    let po = &w.params.opacity;
    let n: Uint<32> = po.n().resize();
    let m = 255u64 << (3 * head.header().fixed().weight_bits);
    let opaque = n
        .wrapping_mul(&Uint::<32>::from_u64(m))
        .wrapping_add(&Uint::ONE);
    let marked: Vec<usize> = (0..lengths.len())
        .filter(|r| r % 3 == 1 && lengths[*r] >= 3)
        .collect();
    assert!(marked.len() >= 8);
    let set = |samples: &mut [u8], r: usize, s: usize, x: &Uint<32>| {
        let at = starts[r] + s * per + 3 * eb;
        samples[at..at + eb].copy_from_slice(&x.to_le_bytes());
    };
    let mut opaque_only = pr.samples().to_vec();
    for r in &marked {
        set(&mut opaque_only, *r, 1, &opaque);
    }
    let mut both = opaque_only.clone();
    let mut corrupt_only = pr.samples().to_vec();
    for r in &marked {
        set(&mut both, *r, lengths[*r] as usize - 1, &n);
        set(&mut corrupt_only, *r, lengths[*r] as usize - 1, &n);
    }
    let render = |samples: Vec<u8>| PartialRender::new(head.clone(), samples).unwrap();
    let mut with_t = w.private.clone();
    with_t.insert_opacity_trapdoor(w.opacity_trapdoor.clone());
    let finish = |cloud: &PrivateCloud<34>, pr: &PartialRender| {
        cloud.finish::<16, 32, _>(pr, &mut ChaCha20Rng::seed_from_u64(3))
    };
    let opaque_image = finish(&with_t, &render(opaque_only)).unwrap();
    // The marked rays are opaque from their second sample on.
    for r in &marked {
        assert_eq!(opaque_image.image.transmittance()[*r], 0, "ray {r}");
    }
    assert_eq!(finish(&with_t, &render(both)).unwrap(), opaque_image);
    // Untouched, by trapdoor and by key alike; corrupt, refused by both.
    let plain = finish(&with_t, &pr).unwrap();
    assert_eq!(finish(&w.private, &pr).unwrap(), plain);
    assert_ne!(plain, opaque_image);
    // On any number of threads (the lane groups shrink to give each thread
    // some of the 63 rays: 16, 8 and 1 rays a group here), the same image.
    for threads in [1, 8, 64] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        assert_eq!(
            pool.install(|| finish(&with_t, &pr).unwrap()),
            plain,
            "{threads} threads"
        );
    }
    // (The trapdoor's failure is the opaque decryption error; the key's
    // path checks elements first and names the field.)
    let by_trapdoor = finish(&with_t, &render(corrupt_only.clone())).unwrap_err();
    assert!(
        matches!(by_trapdoor, Error::Crypto(crypt3d_core::Error::Decryption)),
        "{by_trapdoor}"
    );
    let by_key = finish(&w.private, &render(corrupt_only)).unwrap_err();
    assert!(by_key.to_string().contains("sample"), "{by_key}");
}

/// An opacity above `M = 255·2^{3q}` (what no interpolation of stored
/// opacities gives) stops the composition with the same out-of-range error
/// whether the private cloud decrypts by key (the whole `D`) or by the
/// trapdoor's one-prime half (`D mod p`), one by one or in lane groups,
/// and in `decrypt_opacities`; `M` itself is accepted.
#[test]
fn an_opacity_above_its_bound_is_refused_by_key_and_by_trapdoor() {
    let w = world::<16, 32, 34>(45);
    let pr = per_voxel_partial_render(&w, views(6, 3)[0], 7);
    let head = pr.head().clone();
    let (eb, per) = (head.element_bytes(), head.sample_bytes());
    let po = &w.params.opacity;
    let n: Uint<32> = po.n().resize();
    let m = 255u64 << (3 * head.header().fixed().weight_bits);
    // The first sample's opacity `(e1, e2)` shifted to `D`: `e2·(1 + k·n)`
    // is a ciphertext of `D₀ + k` under the same key and randomness.
    let d0 = w.private.decrypt_opacities::<16, 32>(&pr).unwrap()[0][0];
    let n_sq = NonZero::new(*po.n_squared()).unwrap();
    let e2_at = 3 * eb..4 * eb;
    assert!(per >= 4 * eb);
    let e2 = Uint::<32>::from_le_slice(&pr.samples()[e2_at.clone()]);
    let with_first = |d: u64| {
        let shift = n
            .wrapping_mul(&Uint::<32>::from_u64(d - d0))
            .wrapping_add(&Uint::ONE);
        let mut samples = pr.samples().to_vec();
        samples[e2_at.clone()].copy_from_slice(&e2.mul_mod(&shift, &n_sq).to_le_bytes());
        PartialRender::new(head.clone(), samples).unwrap()
    };
    let mut with_t = w.private.clone();
    with_t.insert_opacity_trapdoor(w.opacity_trapdoor.clone());
    let finish = |cloud: &PrivateCloud<34>, pr: &PartialRender| {
        cloud.finish::<16, 32, _>(pr, &mut ChaCha20Rng::seed_from_u64(3))
    };
    for cloud in [&w.private, &with_t] {
        finish(cloud, &with_first(m)).unwrap();
        assert_eq!(
            cloud.decrypt_opacities::<16, 32>(&with_first(m)).unwrap()[0][0],
            m
        );
        for d in [m + 1, u64::MAX] {
            let bad = with_first(d);
            let e = finish(cloud, &bad).unwrap_err().to_string();
            assert!(e.contains("opacity sample above its bound"), "{e}");
            let e = cloud
                .decrypt_opacities::<16, 32>(&bad)
                .unwrap_err()
                .to_string();
            assert!(e.contains("opacity sample above its bound"), "{e}");
        }
    }
}

/// Direct ingest: a trusted outsourcer encrypting under the master public
/// keys writes, for the same randomness, exactly the file the two-stage path
/// stores (byte for byte, both layouts); the public cloud validates it and
/// renders it bit-exact, and refuses a user-encrypted file, a file under
/// other params and a corrupted ciphertext as direct input.
#[test]
fn direct_ingest_writes_the_stored_file_itself() {
    let w = world::<16, 32, 34>(35);
    let v = common::phantom(5);
    let master_pk = w.master.public_keys(&w.params).unwrap();
    let dir = tempfile::tempdir().unwrap();
    for (seed, layout) in [(36, Layout::SharedE1), (37, Layout::PerVoxelE1)] {
        let two_stage = store_file(&w, &encrypt_file(&w, &v, layout, seed));
        let path = dir.path().join(format!("direct-{seed}.3dcv"));
        encrypt_volume(
            &v,
            &w.params,
            &master_pk,
            "alice",
            &[],
            layout,
            &crypt3d_core::FixedPoint::DEFAULT,
            64,
            &path,
            &mut ChaCha20Rng::seed_from_u64(seed),
            |_, _| {},
        )
        .unwrap();
        let direct = std::fs::read(&path).unwrap();
        assert_eq!(direct, two_stage, "{layout:?}");
        let dv = VolumeView::parse(&direct, &Limits::DEFAULT).unwrap();
        let mut seen = 0;
        validate_direct_volume::<16, 32, 34>(&dv, &w.store, |d, _| seen = d).unwrap();
        assert_eq!(seen, 125);
        // A user-encrypted file is not direct input.
        let user_file = encrypt_file(&w, &v, layout, seed);
        let uv = VolumeView::parse(&user_file, &Limits::DEFAULT).unwrap();
        assert!(matches!(
            validate_direct_volume::<16, 32, 34>(&uv, &w.store, |_, _| {}),
            Err(Error::WrongStage { .. })
        ));
        // A ciphertext element that is 0, with its chunk's checksum fixed:
        // the element check refuses it.
        let mut bad = direct.clone();
        let at = dv.preamble().payload_offset() as usize;
        bad[at..at + 256].fill(0);
        let chunk_bytes = dv.geometry().record_bytes as usize * 125;
        let crc = crc32fast::hash(&bad[at..at + chunk_bytes]);
        bad[at + chunk_bytes..at + chunk_bytes + 4].copy_from_slice(&crc.to_le_bytes());
        let bv = VolumeView::parse(&bad, &Limits::DEFAULT).unwrap();
        assert!(matches!(
            validate_direct_volume::<16, 32, 34>(&bv, &w.store, |_, _| {}),
            Err(Error::Format(crypt3d_format::Error::Crypto { .. }))
        ));
    }
    // Under another KMA's key store, the params do not match.
    let other = world::<16, 32, 34>(38);
    let path = dir.path().join("direct-37.3dcv");
    let bytes = std::fs::read(path).unwrap();
    let dv = VolumeView::parse(&bytes, &Limits::DEFAULT).unwrap();
    assert!(validate_direct_volume::<16, 32, 34>(&dv, &other.store, |_, _| {}).is_err());
    // And it renders bit-exact for bob.
    let public = PublicCloud::<16, 32, 34>::new(&dv, &w.store, &w.policy)
        .unwrap()
        .with_seal_key(common::seal());
    let me = w.image_user("bob");
    let mut rng = ChaCha20Rng::seed_from_u64(39);
    let view = views(5, 3)[0];
    let (req, pending) = me.request(view, &mut rng).unwrap();
    let pr = public.render(&req).unwrap();
    let done = w.private.finish::<16, 32, _>(&pr, &mut rng).unwrap();
    let got = me
        .decrypt::<16, 32>(&done.image, &pending, [0, 0, 0])
        .unwrap();
    assert_eq!(
        got,
        render_integer(&v, &view, &RenderOptions::default()).unwrap()
    );
}

/// A volume records the profile it was encrypted under, and the public
/// cloud refuses keys of another profile (on the same params) to store or
/// render it.
#[test]
fn keys_of_another_profile_are_refused() {
    let w = world::<16, 32, 34>(33);
    let v = common::phantom(4);
    let mut rng = ChaCha20Rng::seed_from_u64(34);
    // Alice's keys of the short profile on the same params.
    let short = MasterSecretBundle {
        colour: MasterSecret::from_uint(
            &w.params.colour,
            Uint::from_u64(987_654_321),
            Profile::Short,
        )
        .unwrap(),
        opacity: MasterSecret::from_uint(
            &w.params.opacity,
            Uint::from_u64(123_456_789),
            Profile::Short,
        )
        .unwrap(),
    };
    let trapdoors = crypt3d_core::TrapdoorBundle {
        colour: w.colour_trapdoor.clone(),
        opacity: w.opacity_trapdoor.clone(),
    };
    let (short_alice, short_server): (UserKeyBundle<34>, _) = short
        .split_annihilating(&w.params, &trapdoors, &mut rng)
        .unwrap();
    let file = common::encrypt_file(&v, &w.params, &short_alice, Layout::PerVoxelE1, &mut rng);
    let view = VolumeView::parse(&file, &Limits::DEFAULT).unwrap();
    assert_eq!(view.header().profile, Profile::Short);
    // The full-profile key store refuses to re-encrypt it.
    let out = tempfile::NamedTempFile::new().unwrap();
    let e = store_volume::<16, 32, 34>(&view, &w.store, out.path(), |_, _| {}).unwrap_err();
    assert!(
        matches!(
            e,
            Error::Format(crypt3d_format::Error::Crypto {
                source: crypt3d_core::Error::ProfileMismatch {
                    expected: Profile::Short,
                    found: Profile::Full
                },
                ..
            })
        ),
        "{e}"
    );
    // Stored with short keys, it renders for a short-profile user only.
    let mut short_store = crypt3d_core::KeyStore::new();
    short_store.insert("alice", short_server).unwrap();
    let stored = common::store_file::<16, 32, 34>(&file, &short_store);
    let sv = VolumeView::parse(&stored, &Limits::DEFAULT).unwrap();
    let public = PublicCloud::<16, 32, 34>::new(&sv, &short_store, &w.policy)
        .unwrap()
        .with_seal_key(common::seal());
    let me = ImageUser::new(
        "alice",
        &short_alice.colour,
        short_alice.opacity.fingerprint(),
        short_store.get("alice").unwrap().enrolment_id("alice"),
    )
    .with_seal_key(common::seal_public());
    let (req, _) = me.request(views(4, 2)[0], &mut rng).unwrap();
    public.render(&req).unwrap();
    let mut mixed = crypt3d_core::KeyStore::new();
    let (_, full_server): (UserKeyBundle<34>, _) = w
        .master
        .split_annihilating(&w.params, &trapdoors, &mut rng)
        .unwrap();
    mixed.insert("alice", full_server).unwrap();
    let public = PublicCloud::<16, 32, 34>::new(&sv, &mixed, &w.policy)
        .unwrap()
        .with_seal_key(common::seal());
    assert!(matches!(
        public.render(&req),
        Err(Error::Format(crypt3d_format::Error::Crypto { .. }))
    ));
}

#[test]
fn per_voxel_layout_1024_per_pixel_predecryption_matches_integer_reference() {
    let w = world::<16, 32, 34>(2);
    let v = common::phantom(6);
    let mode = ColourPredecryption::PerPixel;
    for (got, want) in run_with(&w, &v, Layout::PerVoxelE1, &views(6, 3), "bob", mode) {
        assert!(want.pixels.iter().any(|p| p[3] > 0));
        assert_eq!(got, want);
    }
}

#[test]
fn shared_layout_2048_matches_integer_reference() {
    let w = world::<32, 64, 66>(3);
    let v = common::phantom(6);
    for (got, want) in run(&w, &v, Layout::SharedE1, &views(6, 4)[..1], "alice") {
        assert!(want.pixels.iter().any(|p| p[3] > 0));
        assert_eq!(got, want);
    }
}

#[test]
fn per_voxel_layout_2048_matches_integer_reference() {
    let w = world::<32, 64, 66>(13);
    let v = common::phantom(3);
    for mode in [
        ColourPredecryption::PerSample,
        ColourPredecryption::PerPixel,
    ] {
        for (got, want) in run_with(&w, &v, Layout::PerVoxelE1, &views(3, 2)[..1], "bob", mode) {
            assert!(want.pixels.iter().any(|p| p[3] > 0));
            assert_eq!(got, want);
        }
    }
}

#[test]
fn unauthorised_and_revoked_users_are_refused() {
    let mut w = world::<16, 32, 34>(4);
    let v = common::phantom(6);
    let mut rng = ChaCha20Rng::seed_from_u64(5);
    let sb = store_file(&w, &encrypt_file(&w, &v, Layout::SharedE1, 105));
    let sv = VolumeView::parse(&sb, &Limits::DEFAULT).unwrap();
    let view = views(6, 3)[0];

    // Not in the policy.
    w.policy.deny("bob");
    {
        let public = PublicCloud::<16, 32, 34>::new(&sv, &w.store, &w.policy)
            .unwrap()
            .with_seal_key(common::seal());
        let (req, _) = w.image_user("bob").request(view, &mut rng).unwrap();
        let e = public.render(&req).unwrap_err();
        assert!(matches!(e, Error::Unauthorized { .. }), "{e}");
    }
    // In the policy but revoked: keys gone, a clear error, no output.
    w.policy.allow("bob");
    let (old_req, _) = w.image_user("bob").request(view, &mut rng).unwrap();
    let old_partial = PublicCloud::<16, 32, 34>::new(&sv, &w.store, &w.policy)
        .unwrap()
        .with_seal_key(common::seal())
        .render(&old_req)
        .unwrap();
    w.store.revoke("bob").unwrap();
    let public = PublicCloud::<16, 32, 34>::new(&sv, &w.store, &w.policy)
        .unwrap()
        .with_seal_key(common::seal());
    let (req, _) = w.image_user("bob").request(view, &mut rng).unwrap();
    let e = public.render(&req).unwrap_err();
    assert!(matches!(e, Error::Revoked { .. }));
    assert!(e.to_string().contains("revoked"), "{e}");
    // Revocation reaches the private cloud too: an old partial render can
    // no longer be finished for the revoked user.
    w.private.remove("bob");
    assert!(matches!(
        w.private.finish::<16, 32, _>(&old_partial, &mut rng),
        Err(Error::NoOpacityKey { .. })
    ));
    // Alice still renders.
    let (req, _) = w.image_user("alice").request(view, &mut rng).unwrap();
    assert!(public.render(&req).is_ok());
    // A request under other keys is refused before any work.
    let other = world::<16, 32, 34>(6);
    let (req, _) = other.image_user("alice").request(view, &mut rng).unwrap();
    assert!(matches!(public.render(&req), Err(Error::Mismatch(_))));
}

#[test]
fn views_of_each_party() {
    use crypt3d_render::views::{private_view, private_view_unpermuted, public_view};
    let w = world::<16, 32, 34>(7);
    let v = common::phantom(10);
    let mut rng = ChaCha20Rng::seed_from_u64(8);
    let sb = store_file(&w, &encrypt_file(&w, &v, Layout::SharedE1, 108));
    let sv = VolumeView::parse(&sb, &Limits::DEFAULT).unwrap();
    let public = PublicCloud::<16, 32, 34>::new(&sv, &w.store, &w.policy)
        .unwrap()
        .with_seal_key(common::seal());
    let me = w.image_user("bob");
    let view = views(10, 12)[0];
    let (req, pending) = me.request(view, &mut rng).unwrap();
    let img = w
        .private
        .finish::<16, 32, _>(&public.render(&req).unwrap(), &mut rng)
        .unwrap()
        .image;
    let user = me.decrypt::<16, 32>(&img, &pending, [0, 0, 0]).unwrap();

    // Public cloud, shared layout: equal voxels have equal ciphertexts (the
    // mask is common), so the stored bytes show the volume's structure:
    // records are equal exactly where V' is equal. This is the shared-e1 leak (SECURITY.md).
    let pv = public_view(&sv, 5).unwrap();
    assert_eq!((pv.width, pv.height), (10, 10));
    assert!(public_view(&sv, 10).is_none());
    let g = sv.geometry();
    let slice: Vec<u64> = (0..100).map(|i| 500 + i).collect();
    for &a in &slice {
        for &b in &slice {
            let same_plain = v.voxels[a as usize] == v.voxels[b as usize];
            let same_cipher = sv.record(a).unwrap() == sv.record(b).unwrap();
            assert_eq!(same_plain, same_cipher, "voxels {a} and {b}");
        }
    }
    assert_eq!(g.voxels, 1000);

    // Private cloud: opacities, permuted; put back in order they are the
    // user's alpha channel, and the permuted order is not the pixel order.
    let unperm = private_view_unpermuted(&img, &pending.seed);
    for (a, b) in unperm.pixels.iter().zip(&user.pixels) {
        assert_eq!(a[0], b[3]);
    }
    assert_ne!(private_view(&img), unperm);
}

#[test]
fn per_voxel_public_view_is_noise() {
    use crypt3d_render::views::public_view;
    let w = world::<16, 32, 34>(9);
    let v = common::phantom(6);
    let ub = encrypt_file(&w, &v, Layout::PerVoxelE1, 10);
    let uv = VolumeView::parse(&ub, &Limits::DEFAULT).unwrap();
    // Fresh randomness: no two records are equal, even for equal voxels.
    let n = uv.geometry().voxels;
    let mut recs: Vec<&[u8]> = (0..n).map(|i| uv.record(i).unwrap()).collect();
    recs.sort_unstable();
    recs.dedup();
    assert_eq!(recs.len() as u64, n);
    let pv = public_view(&uv, 3).unwrap();
    let mut levels: Vec<u8> = pv.pixels.iter().map(|p| p[0]).collect();
    levels.sort_unstable();
    levels.dedup();
    assert!(
        levels.len() >= 25,
        "{} grey levels in 36 pixels",
        levels.len()
    );
}

/// A per-voxel volume stored for the world's users, and a per-pixel render
/// of it for bob: (stored bytes, request, partial render, composited).
fn per_pixel_render(
    w: &World<16, 32, 34>,
    v: &Classified,
    seed: u64,
) -> (Vec<u8>, RenderRequest, PartialRender, Composited) {
    let mut rng = ChaCha20Rng::seed_from_u64(seed);
    let sb = store_file(w, &encrypt_file(w, v, Layout::PerVoxelE1, seed + 1));
    let sv = VolumeView::parse(&sb, &Limits::DEFAULT).unwrap();
    let public = PublicCloud::<16, 32, 34>::new(&sv, &w.store, &w.policy)
        .unwrap()
        .with_seal_key(common::seal());
    let (req, _) = w
        .image_user("bob")
        .request_with(views(6, 3)[0], ColourPredecryption::PerPixel, &mut rng)
        .unwrap();
    let pr = public.render(&req).unwrap();
    let done = w.private.finish::<16, 32, _>(&pr, &mut rng).unwrap();
    (sb, req, pr, done)
}

/// What re-randomisation is for: the pixel of a ray with no opacity is
/// `Π_s E(C_s)^{2^f}`, a product the public cloud can compute from its own
/// samples. The pixels it gets encrypt the same value but are other
/// ciphertexts.
#[test]
fn per_pixel_pixels_are_rerandomised() {
    let w = world::<16, 32, 34>(20);
    let v = common::phantom(6);
    let (_, _, pr, done) = per_pixel_render(&w, &v, 21);
    let pp = done.predecryption.unwrap();
    let pc = &w.params.colour;
    let full = 1u64 << pr.head().header().fixed().transmittance_bits;
    let eb = pr.head().element_bytes();
    let per = pr.head().sample_bytes();
    let mut checked = 0;
    let mut off = 0;
    for (slot, len) in pr.head().ray_lengths().iter().enumerate() {
        let ray = &pr.samples()[off..off + *len as usize * per];
        off += ray.len();
        if *len == 0 || done.image.transmittance()[slot] != full {
            continue;
        }
        let part = |k: usize| -> Vec<_> {
            ray.chunks_exact(per)
                .map(|s| {
                    (
                        pc.element_from_bytes(&s[k * eb..(k + 1) * eb]).unwrap(),
                        full,
                    )
                })
                .collect()
        };
        let linked = crypt3d_core::Ciphertext::new(
            pc.multi_pow_vartime(&part(0)),
            pc.multi_pow_vartime(&part(1)),
        );
        let px = &pp.pixels()[slot * 2 * eb..(slot + 1) * 2 * eb];
        let got = crypt3d_core::Ciphertext::new(
            pc.element_from_bytes(&px[..eb]).unwrap(),
            pc.element_from_bytes(&px[eb..]).unwrap(),
        );
        let zero = Uint::ZERO;
        assert_eq!(pc.decrypt_master(&linked, &w.master.colour).unwrap(), zero);
        assert_eq!(pc.decrypt_master(&got, &w.master.colour).unwrap(), zero);
        assert_ne!(got.e1, linked.e1, "slot {slot}");
        assert_ne!(got.e2, linked.e2, "slot {slot}");
        checked += 1;
    }
    assert!(checked > 0, "the view has transparent rays with samples");
}

#[test]
fn per_pixel_predecryption_is_refused_when_it_should_be() {
    // Kept whole: one table of refusals over one rendered request; each case is a few lines.
    let mut w = world::<16, 32, 34>(22);
    let v = common::phantom(6);
    let mut rng = ChaCha20Rng::seed_from_u64(23);
    let (sb, req, pr, done) = per_pixel_render(&w, &v, 24);
    let pp = done.predecryption.clone().unwrap();
    let sv = VolumeView::parse(&sb, &Limits::DEFAULT).unwrap();
    {
        let public = PublicCloud::<16, 32, 34>::new(&sv, &w.store, &w.policy)
            .unwrap()
            .with_seal_key(common::seal());
        let px = public.predecrypt_pixels(&pp, &req).unwrap();
        // Another request, a per-sample request, another size.
        let other = req.clone().altered(|r| r.request_id[0] ^= 1).unwrap();
        assert!(matches!(
            public.predecrypt_pixels(&pp, &other),
            Err(Error::Mismatch(_))
        ));
        let other = req
            .clone()
            .altered(|r| r.colour_predecryption = ColourPredecryption::PerSample)
            .unwrap();
        assert!(matches!(
            public.predecrypt_pixels(&pp, &other),
            Err(Error::Mismatch(_))
        ));
        let other = req.clone().altered(|r| r.view.width += 1).unwrap();
        assert!(matches!(
            public.predecrypt_pixels(&pp, &other),
            Err(Error::Mismatch(_))
        ));
        // A pixel that is not a unit, and one out of range.
        let eb = pr.head().element_bytes();
        for fill in [0, 0xff] {
            let bad = pp.clone().altered(|p| p.pixels[..eb].fill(fill)).unwrap();
            assert!(matches!(
                public.predecrypt_pixels(&bad, &req),
                Err(Error::Message(m)) if matches!(
                    m.problem(),
                    Problem::Element { field: Field::Pixel, index: Some(0), .. }
                )
            ));
        }
        // Pixels of another (altered) request are refused even with the
        // same id: the digest differs.
        let other = req.clone().altered(|r| r.sealed_seed[0] ^= 1).unwrap();
        assert!(matches!(
            public.predecrypt_pixels(&pp, &other),
            Err(Error::Mismatch(_))
        ));
        // The image takes the pixels once, and only its own.
        let mut img = done.image.clone();
        let wrong = px.clone().altered(|p| p.header.request_id[0] ^= 1).unwrap();
        assert!(matches!(img.attach_pixels(wrong), Err(Error::Mismatch(_))));
        img.attach_pixels(px.clone()).unwrap();
        assert!(matches!(img.attach_pixels(px), Err(Error::Mismatch(_))));
        // A shared-layout volume refuses per-pixel requests.
        let shared = store_file(&w, &encrypt_file(&w, &v, Layout::SharedE1, 25));
        let shv = VolumeView::parse(&shared, &Limits::DEFAULT).unwrap();
        let sp = PublicCloud::<16, 32, 34>::new(&shv, &w.store, &w.policy)
            .unwrap()
            .with_seal_key(common::seal());
        assert!(matches!(sp.render(&req), Err(Error::Mismatch(_))));
    }
    // A private cloud without the colour public key cannot re-randomise.
    let mut bare = PrivateCloud::<34>::new();
    bare.insert("bob", w.master.opacity.decryption_key());
    assert!(matches!(
        bare.finish::<16, 32, _>(&pr, &mut rng),
        Err(Error::NoColourPublicKey)
    ));
    // Denied or revoked after the render: no pre-decryption.
    w.policy.deny("bob");
    let public = PublicCloud::<16, 32, 34>::new(&sv, &w.store, &w.policy)
        .unwrap()
        .with_seal_key(common::seal());
    assert!(matches!(
        public.predecrypt_pixels(&pp, &req),
        Err(Error::Unauthorized { .. })
    ));
    w.policy.allow("bob");
    w.store.revoke("bob").unwrap();
    let public = PublicCloud::<16, 32, 34>::new(&sv, &w.store, &w.policy)
        .unwrap()
        .with_seal_key(common::seal());
    assert!(matches!(
        public.predecrypt_pixels(&pp, &req),
        Err(Error::Revoked { .. })
    ));
}

/// Per-voxel layout: records are range-checked per sample and the products
/// unit-checked once per ray; a non-unit element anywhere in a record that
/// a ray interpolates is still found and named by its voxel.
#[test]
fn a_non_unit_record_in_a_per_voxel_volume_is_named_at_render() {
    let w = world::<16, 32, 34>(51);
    let v = common::phantom(6);
    let good = store_file(&w, &encrypt_file(&w, &v, Layout::PerVoxelE1, 5));
    let geometry = *VolumeView::parse(&good, &Limits::DEFAULT)
        .unwrap()
        .geometry();
    let eb = 256;
    // Each of the four elements in turn (colour e1, e2, opacity e1, e2) set
    // to its instance's n, in every record of the slab x = 2, 3.
    for k in 0..4 {
        let p = if k < 2 {
            &w.params.colour
        } else {
            &w.params.opacity
        };
        let n: Uint<32> = p.n().resize();
        let mut bad = good.clone();
        for z in 0..6 {
            for y in 0..6 {
                for x in 2..4 {
                    let off = geometry
                        .record_offset(geometry.index(x, y, z).unwrap())
                        .unwrap() as usize;
                    bad[off + k * eb..off + (k + 1) * eb].copy_from_slice(&n.to_le_bytes());
                }
            }
        }
        let err = render_for_bob(&w, &bad).unwrap_err().to_string();
        assert!(err.contains("voxel"), "element {k}: {err}");
    }
}

/// The public cloud's store validates every element it re-encrypts: a
/// record holding zero, `n` (not a unit) or `n²` (out of range) stops the
/// store with an error naming that voxel, in both layouts, and leaves no
/// output; the intact file stores and decrypts as before.
#[test]
fn store_refuses_a_bad_element_and_names_its_voxel() {
    let w = world::<16, 32, 34>(41);
    let v = common::phantom(8);
    let mut rng = ChaCha20Rng::seed_from_u64(42);
    let n: Uint<32> = w.params.colour.n().resize();
    let n_sq = *w.params.opacity.n_squared();
    for layout in [Layout::SharedE1, Layout::PerVoxelE1] {
        let file = common::encrypt_file(&v, &w.params, w.user("alice"), layout, &mut rng);
        let view = VolumeView::parse(&file, &Limits::DEFAULT).unwrap();
        let rb = view.geometry().record_bytes as usize;
        let eb = rb / layout.elements_per_record();
        // The last element of a record is an opacity e2 in both layouts.
        for (voxel, element, bad) in [
            (300u64, 0, Uint::<32>::ZERO),
            (7, 0, n),
            (511, layout.elements_per_record() - 1, n_sq),
        ] {
            let dir = tempfile::tempdir().unwrap();
            let src = dir.path().join("user.3dcv");
            let mut wr = crypt3d_format::VolumeWriter::create(&src, view.header()).unwrap();
            for i in 0..view.geometry().voxels {
                let mut rec = view.record(i).unwrap().to_vec();
                if i == voxel {
                    rec[element * eb..(element + 1) * eb]
                        .copy_from_slice(&bad.to_le_bytes().as_ref()[..eb]);
                }
                wr.write_records(&rec).unwrap();
            }
            wr.finish().unwrap();
            let bytes = std::fs::read(&src).unwrap();
            let bad_view = VolumeView::parse(&bytes, &Limits::DEFAULT).unwrap();
            let dst = dir.path().join("server.3dcv");
            let e = store_volume::<16, 32, 34>(&bad_view, &w.store, &dst, |_, _| {}).unwrap_err();
            assert!(
                matches!(
                    e,
                    Error::Format(crypt3d_format::Error::Crypto {
                        at: crypt3d_format::Location::Voxel(at),
                        ..
                    }) if at == voxel
                ),
                "{}: {e}",
                layout.name()
            );
            assert!(!dst.exists());
        }
        common::store_file::<16, 32, 34>(&file, &w.store);
    }
}

/// The user's decryption in parts (as the page's Web Workers make it):
/// any split of the image's pixels, decrypted part by part and assembled
/// in order, is the one-call decryption, in both layouts; a range outside
/// the image, or too few pixels to assemble, is refused.
#[test]
fn decryption_in_parts_assembles_to_the_whole() {
    let w = world::<16, 32, 34>(46);
    let v = common::phantom(6);
    let mut rng = ChaCha20Rng::seed_from_u64(9);
    for (layout, seed) in [(Layout::SharedE1, 5), (Layout::PerVoxelE1, 6)] {
        let sb = store_file(&w, &encrypt_file(&w, &v, layout, seed));
        let sv = VolumeView::parse(&sb, &Limits::DEFAULT).unwrap();
        let public = PublicCloud::<16, 32, 34>::new(&sv, &w.store, &w.policy)
            .unwrap()
            .with_seal_key(common::seal());
        let me = w.image_user("bob");
        let mut view = views(6, 3)[0];
        (view.width, view.height) = (7, 5);
        let (req, pending) = me.request(view, &mut rng).unwrap();
        let img = w
            .private
            .finish::<16, 32, _>(&public.render(&req).unwrap(), &mut rng)
            .unwrap()
            .image;
        let whole = me.decrypt::<16, 32>(&img, &pending, [9, 8, 7]).unwrap();
        let n = 35;
        me.check_answer::<16, 32>(&img, &pending).unwrap();
        for cuts in [vec![0, 35], vec![0, 1, 9, 16, 35], vec![0, 0, 17, 34, 35]] {
            let parts: Vec<[u8; 4]> = cuts
                .windows(2)
                .flat_map(|c| {
                    me.decrypt_pixels::<16, 32>(&img, c[0]..c[1], [9, 8, 7])
                        .unwrap()
                })
                .collect();
            assert_eq!(parts.len(), n);
            assert_eq!(
                pending.assemble(parts).unwrap(),
                whole,
                "{layout:?} {cuts:?}"
            );
        }
        assert!(me.decrypt_pixels::<16, 32>(&img, 30..36, [0; 3]).is_err());
        let short = me.decrypt_pixels::<16, 32>(&img, 0..34, [0; 3]).unwrap();
        assert!(pending.assemble(short).is_err());
        // Another request's pending is refused by the check.
        let (_, other) = me.request(view, &mut rng).unwrap();
        assert!(me.check_answer::<16, 32>(&img, &other).is_err());
    }
}
