//! The shared-e1 leak, demonstrated: the public cloud recovers V′ byte for
//! byte from the stored file; the private cloud recovers every colour
//! sample; neither works on the per-voxel-e1 layout.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use crypt3d_core::{
    KeyStore, Packing, ParamsBundle, PrimeKind, UserKeyBundle, crypto_bigint::Uint, n1024,
};
use crypt3d_format::{Layout, Limits, VolumeView};
use crypt3d_render::{
    Camera, Classified, Projection, View, attack,
    parties::{AccessPolicy, ImageUser, PrivateCloud, PublicCloud},
    permutation,
    sampling::{Grid, corner_weights, ray_samples},
};
use rand_chacha::ChaCha20Rng;
use rand_core::SeedableRng;

struct Setup {
    v: Classified,
    user_file: Vec<u8>,
    server_file: Vec<u8>,
    alice: UserKeyBundle<34>,
    /// The private cloud's opacity decryption key.
    opacity: crypt3d_core::UserKey<34>,
    store: KeyStore<34>,
}

impl Setup {
    /// alice as an image user (her colour key, the opacity params, her
    /// enrolment), making requests sealed to the tests' public cloud.
    fn image_user(&self) -> ImageUser<'_, 34> {
        ImageUser::new(
            "alice",
            &self.alice.colour,
            self.alice.opacity.fingerprint(),
            self.store.get("alice").unwrap().enrolment_id("alice"),
        )
        .with_seal_key(common::seal_public())
    }
}

fn setup(layout: Layout, n: usize) -> Setup {
    let mut rng = ChaCha20Rng::seed_from_u64(11);
    let (params, master, trapdoors) = n1024::ParamsBundle::generate_with_trapdoors(
        &mut rng,
        PrimeKind::Plain,
        crypt3d_core::Profile::Full,
    )
    .unwrap();
    let (alice, sa): (UserKeyBundle<34>, _) = master
        .split_annihilating(&params, &trapdoors, &mut rng)
        .unwrap();
    let mut store = KeyStore::new();
    store.insert("alice", sa).unwrap();
    let v = common::phantom(n);
    let user_file = common::encrypt_file(&v, &params, &alice, layout, &mut rng);
    let server_file = common::store_file::<16, 32, 34>(&user_file, &store);
    let _: &ParamsBundle<16, 32> = &params;
    Setup {
        v,
        user_file,
        server_file,
        alice,
        opacity: master.opacity.decryption_key(),
        store,
    }
}

#[test]
fn public_cloud_recovers_the_classified_volume_from_a_shared_e1_file() {
    let s = setup(Layout::SharedE1, 12);
    assert_eq!(
        s.v.voxels[0],
        [0, 0, 0, 0],
        "corner voxel is transparent black"
    );
    for file in [&s.user_file, &s.server_file] {
        let view = VolumeView::parse(file, &Limits::DEFAULT).unwrap();
        let raw = attack::recover_shared::<16, 32>(&view, 0, [0, 0, 0, 0]).unwrap();
        assert_eq!(raw, s.v.to_raw(), "V' recovered byte for byte");
    }
    // A known voxel other than the corner works too.
    let view = VolumeView::parse(&s.server_file, &Limits::DEFAULT).unwrap();
    let k = s.v.index(6, 6, 6);
    assert_eq!(
        attack::recover_shared::<16, 32>(&view, k as u64, s.v.voxels[k]).unwrap(),
        s.v.to_raw()
    );
}

#[test]
fn the_attack_gets_nothing_from_a_per_voxel_file() {
    let s = setup(Layout::PerVoxelE1, 5);
    let view = VolumeView::parse(&s.server_file, &Limits::DEFAULT).unwrap();
    assert!(attack::recover_shared::<16, 32>(&view, 0, [0, 0, 0, 0]).is_err());
    // The same quotient on per-voxel e2s: not of the form 1 + D·n.
    let params = view.header().params_bundle::<16, 32>().unwrap();
    let e2 = |i: u64| match view.voxel(&params, i).unwrap() {
        crypt3d_format::VoxelCiphertexts::PerVoxel { colour, .. } => colour.e2,
        _ => unreachable!(),
    };
    let failures = (1..view.geometry().voxels)
        .filter(|i| {
            params
                .colour
                .difference_under_shared_mask(&e2(*i), &e2(0))
                .is_err()
        })
        .count() as u64;
    assert_eq!(
        failures,
        view.geometry().voxels - 1,
        "every quotient fails to decode"
    );
}

#[test]
fn private_cloud_recovers_every_colour_sample_in_the_shared_layout() {
    let s = setup(Layout::SharedE1, 10);
    let sv = VolumeView::parse(&s.server_file, &Limits::DEFAULT).unwrap();
    let mut policy = AccessPolicy::new();
    policy.allow("alice");
    let public = PublicCloud::<16, 32, 34>::new(&sv, &s.store, &policy)
        .unwrap()
        .with_seal_key(common::seal());
    let view = View {
        camera: Camera::orbit(
            [9.0; 3],
            25.0,
            15.0,
            1.1,
            Projection::Perspective {
                fov_y_degrees: 40.0,
            },
        ),
        width: 6,
        height: 6,
        step: 1.0,
    };
    let mut rng = ChaCha20Rng::seed_from_u64(12);
    let me = s.image_user();
    let (req, pending) = me.request(view, &mut rng).unwrap();
    let pr = public.render(&req).unwrap();
    let mut private = PrivateCloud::new();
    private.insert("alice", s.opacity.clone());
    let opac = private.decrypt_opacities::<16, 32>(&pr).unwrap();
    let colours = attack::private_cloud_colour_samples::<16, 32>(&pr, &opac).unwrap();
    // Check against the plaintext: the packed interpolated colour of each sample.
    let packing = Packing::new(64).unwrap();
    let grid = Grid::new(s.v.dims, s.v.spacing).unwrap();
    let off = grid.corner_offsets();
    let perm = permutation(view.pixels(), &pending.seed);
    let mut checked = 0;
    for (j, ray) in colours.iter().enumerate() {
        let px = perm[j] as usize;
        let samples = ray_samples(&view, &grid, (px % 6) as u32, (px / 6) as u32, 8, 1 << 16);
        assert_eq!(samples.len(), ray.len());
        for (si, (smp, got)) in samples.iter().zip(ray).enumerate() {
            let w = corner_weights(smp.t, 8);
            let mut c = [0u64; 4];
            for (k, wk) in w.iter().enumerate() {
                let vox = s.v.voxels[smp.base + off[k]];
                for ch in 0..4 {
                    c[ch] += wk * u64::from(vox[ch]);
                }
            }
            let want: Uint<16> = packing.pack([c[0], c[1], c[2]]).unwrap();
            assert_eq!(*got, want);
            // The private cloud's plaintext opacity is the interpolated opacity.
            assert_eq!(opac[j][si], c[3]);
            checked += 1;
        }
    }
    assert!(checked > 20, "{checked} samples checked");
}

/// The opacity profiles the private cloud decrypts from a real partial
/// render (per-voxel layout: the secure one) are, ray for ray, the
/// profiles `attack::opacity_profiles` measures in plaintext, in permuted
/// order: the chaining measurement below is of the real leak.
#[test]
fn private_cloud_profiles_are_the_measured_ones_in_permuted_order() {
    let s = setup(Layout::PerVoxelE1, 8);
    let sv = VolumeView::parse(&s.server_file, &Limits::DEFAULT).unwrap();
    let mut policy = AccessPolicy::new();
    policy.allow("alice");
    let public = PublicCloud::<16, 32, 34>::new(&sv, &s.store, &policy)
        .unwrap()
        .with_seal_key(common::seal());
    let view = View {
        camera: Camera::orbit(
            [7.0; 3],
            25.0,
            15.0,
            1.1,
            Projection::Perspective {
                fov_y_degrees: 40.0,
            },
        ),
        width: 5,
        height: 5,
        step: 1.0,
    };
    let mut rng = ChaCha20Rng::seed_from_u64(13);
    let me = s.image_user();
    let (req, pending) = me.request(view, &mut rng).unwrap();
    let pr = public.render(&req).unwrap();
    let mut private = PrivateCloud::new();
    private.insert("alice", s.opacity.clone());
    let seen = private.decrypt_opacities::<16, 32>(&pr).unwrap();
    let measured =
        attack::opacity_profiles(&s.v, &view, &crypt3d_core::FixedPoint::DEFAULT).unwrap();
    let perm = permutation(view.pixels(), &pending.seed);
    for (j, ray) in seen.iter().enumerate() {
        assert_eq!(ray, &measured[perm[j] as usize], "slot {j}");
    }
    assert!(seen.iter().any(|r| r.iter().any(|a| *a > 0)));
}

/// Without the seed, the private cloud still places rays: for most rays
/// that cross the object, the ray with the most similar opacity profile is
/// one of its eight image neighbours, far above chance (SECURITY.md gives
/// the numbers).
#[test]
fn private_cloud_chains_rays_by_opacity_profile() {
    let v = common::phantom(32);
    let view = View {
        camera: Camera::orbit(
            [31.0; 3],
            30.0,
            20.0,
            1.1,
            Projection::Perspective {
                fov_y_degrees: 40.0,
            },
        ),
        width: 32,
        height: 32,
        step: 1.0,
    };
    let profiles = attack::opacity_profiles(&v, &view, &crypt3d_core::FixedPoint::DEFAULT).unwrap();
    let r = attack::profile_chaining(&profiles, 32);
    assert!(r.informative > 100, "{r:?}");
    assert!(r.recovered() > 0.3, "{r:?}");
    assert!(r.recovered() > 10.0 * r.chance, "{r:?}");
}
