//! Two-instance bundles: one instance for colour, one for opacity (the 3DCrypt paper).

use rand_core::CryptoRng;

#[cfg(feature = "alloc")]
use crate::PrimeKind;
use crate::{
    EncryptionKey, MasterPublicKey, MasterSecret, Params, Profile, Result, ServerKey, Trapdoor,
    UserKey,
};

/// Which of the two scheme instances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Instance {
    /// Packed RGB colours.
    Colour,
    /// Opacities.
    Opacity,
}

impl Instance {
    /// Both instances, colour first.
    pub const ALL: [Instance; 2] = [Instance::Colour, Instance::Opacity];
}

macro_rules! bundle {
    ($(#[$m:meta])* $name:ident < $($g:ident),+ > $inner:ty) => {
        $(#[$m])*
        #[derive(Clone, Debug)]
        #[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
        pub struct $name<$(const $g: usize),+> {
            /// The colour instance.
            pub colour: $inner,
            /// The opacity instance.
            pub opacity: $inner,
        }

        impl<$(const $g: usize),+> $name<$($g),+> {
            /// The given instance.
            pub fn get(&self, instance: Instance) -> &$inner {
                match instance {
                    Instance::Colour => &self.colour,
                    Instance::Opacity => &self.opacity,
                }
            }
        }
    };
}

bundle!(
    /// Public parameters of both instances.
    ParamsBundle<H, L> Params<H, L>
);
bundle!(
    /// The KMA's master secrets of both instances.
    MasterSecretBundle<L> MasterSecret<L>
);
bundle!(
    /// A user's user-side keys of both instances.
    UserKeyBundle<W> UserKey<W>
);
bundle!(
    /// A user's encryption keys `g^{x_{i1}}` of both instances (what a
    /// Volume Outsourcer needs: no secret).
    EncryptionKeyBundle<L> EncryptionKey<L>
);
bundle!(
    /// A user's server-side keys of both instances (what the Key Store holds).
    ServerKeyBundle<W> ServerKey<W>
);
bundle!(
    /// The master public keys `g^x` of both instances.
    MasterPublicKeyBundle<L> MasterPublicKey<L>
);
bundle!(
    /// The factorisations of both instances' moduli: the KMA's, for
    /// splitting keys with annihilating server shares; the private
    /// cloud gets the opacity one only (SECURITY.md).
    TrapdoorBundle<H> Trapdoor<H>
);

/// `profile()` of a bundle of keys: the profile both keys share.
macro_rules! bundle_profile {
    ($name:ident < $g:ident >) => {
        impl<const $g: usize> $name<$g> {
            /// The exponent-length profile of both keys
            /// ([`crate::Error::ProfileMismatch`] if they differ).
            pub fn profile(&self) -> Result<Profile> {
                let (c, o) = (self.colour.profile(), self.opacity.profile());
                if c != o {
                    return Err(crate::Error::ProfileMismatch {
                        expected: c,
                        found: o,
                    });
                }
                Ok(c)
            }
        }
    };
}
bundle_profile!(MasterSecretBundle<L>);
bundle_profile!(UserKeyBundle<W>);
bundle_profile!(EncryptionKeyBundle<L>);
bundle_profile!(ServerKeyBundle<W>);

/// Names one enrolment of a user: the KMA derives it from the server
/// shares it gives the public cloud ([`ServerKeyBundle::enrolment_id`]) and
/// writes it into the user's key file; a render request carries it, and the
/// public cloud refuses a request whose id is not its Key Store entry's. An
/// id revoked and enrolled again gets new shares and so a new enrolment id:
/// requests made under the old keys are dead.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct EnrolmentId(pub [u8; 16]);

impl core::fmt::Display for EnrolmentId {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        for b in &self.0 {
            write!(f, "{b:02x}")?;
        }
        Ok(())
    }
}

impl core::fmt::Debug for EnrolmentId {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "EnrolmentId({self})")
    }
}

impl<const W: usize> ServerKeyBundle<W> {
    /// The enrolment these shares were made for: the first 16 bytes of
    /// SHA-256 over `"3dcrypt-enrolment-v1\0" ‖ len(user) (u64 LE) ‖ user`,
    /// then per share, colour first, `params fingerprint ‖ magnitude
    /// (W·8 bytes LE) ‖ negative (1 byte)`. The shares are secret and fresh
    /// at every enrolment (at least `|n|` random bits each), so the id
    /// tells nothing of them and never repeats; hashing is constant-time in
    /// them.
    pub fn enrolment_id(&self, user: &str) -> EnrolmentId {
        use sha2::{Digest, Sha256};
        let mut h = Sha256::new();
        h.update(b"3dcrypt-enrolment-v1\0");
        h.update((user.len() as u64).to_le_bytes());
        h.update(user.as_bytes());
        for k in [&self.colour, &self.opacity] {
            h.update(k.fingerprint().as_bytes());
            let mut m = k.magnitude().to_le_bytes();
            h.update(m.as_ref());
            zeroize::Zeroize::zeroize(m.as_mut());
            h.update([k.negative_byte()]);
        }
        let d: [u8; 32] = h.finalize().into();
        let mut id = [0u8; 16];
        id.copy_from_slice(&d[..16]);
        EnrolmentId(id)
    }

    /// Whether both shares are annihilating shares of their instances
    /// ([`ServerKey::annihilates`]): the only server shares a public cloud
    /// may use.
    pub fn annihilates<const H: usize, const L: usize>(&self, params: &ParamsBundle<H, L>) -> bool {
        self.colour.annihilates(&params.colour) & self.opacity.annihilates(&params.opacity)
    }
}

impl<const H: usize, const L: usize> ParamsBundle<H, L> {
    /// `Init` for both instances, independently.
    #[cfg(feature = "alloc")]
    pub fn generate<R: CryptoRng + ?Sized>(rng: &mut R, kind: PrimeKind) -> Self {
        Self {
            colour: Params::generate(rng, kind),
            opacity: Params::generate(rng, kind),
        }
    }
}

impl<const H: usize, const L: usize> ParamsBundle<H, L> {
    /// `Init` for both instances and their master secrets of `profile`
    /// (what the KMA does once), the secret group orders wiped.
    #[cfg(feature = "alloc")]
    pub fn generate_with_masters<R: CryptoRng + ?Sized>(
        rng: &mut R,
        kind: PrimeKind,
        profile: Profile,
    ) -> Result<(Self, MasterSecretBundle<L>)> {
        let (params, masters, _) = Self::generate_with_trapdoors(rng, kind, profile)?;
        Ok((params, masters))
    }

    /// [`ParamsBundle::generate_with_masters`], also returning the
    /// factorisations of both moduli (the KMA keeps them: the colour one
    /// to split full-profile keys modulo the group order, the opacity one
    /// also for the private cloud's CRT decryption of opacity; SECURITY.md).
    #[cfg(feature = "alloc")]
    pub fn generate_with_trapdoors<R: CryptoRng + ?Sized>(
        rng: &mut R,
        kind: PrimeKind,
        profile: Profile,
    ) -> Result<(Self, MasterSecretBundle<L>, TrapdoorBundle<H>)> {
        let (colour, oc) = Params::generate_with_order(rng, kind);
        let (opacity, oo) = Params::generate_with_order(rng, kind);
        let masters = MasterSecretBundle {
            colour: MasterSecret::generate(&colour, &oc, profile, rng)?,
            opacity: MasterSecret::generate(&opacity, &oo, profile, rng)?,
        };
        let trapdoors = TrapdoorBundle {
            colour: oc.trapdoor(&colour)?,
            opacity: oo.trapdoor(&opacity)?,
        };
        Ok((Self { colour, opacity }, masters, trapdoors))
    }
}

impl<const L: usize> MasterSecretBundle<L> {
    /// `KeyGen` for both instances with annihilating server shares
    /// ([`MasterSecret::split_annihilating`]), the split a KMA uses: no
    /// ciphertext submitted to the public cloud turns its pre-decryption or
    /// re-encryption into an oracle on a share.
    pub fn split_annihilating<const H: usize, const W: usize, R: CryptoRng + ?Sized>(
        &self,
        params: &ParamsBundle<H, L>,
        trapdoors: &TrapdoorBundle<H>,
        rng: &mut R,
    ) -> Result<(UserKeyBundle<W>, ServerKeyBundle<W>)> {
        self.split_each(|m, i| m.split_annihilating(params.get(i), trapdoors.get(i), rng))
    }

    /// `KeyGen` for both instances over the integers (no trapdoor needed):
    /// a new user's user-side and server-side keys. Its server shares do
    /// not annihilate, so a public cloud must not hold them (known-answer
    /// tests and the scheme's algebra only); a KMA uses
    /// [`MasterSecretBundle::split_annihilating`].
    pub fn split<const H: usize, const W: usize, R: CryptoRng + ?Sized>(
        &self,
        params: &ParamsBundle<H, L>,
        rng: &mut R,
    ) -> Result<(UserKeyBundle<W>, ServerKeyBundle<W>)> {
        self.split_each(|m, i| m.split(params.get(i), rng))
    }

    /// Both instances split by `one`, colour first.
    fn split_each<const W: usize>(
        &self,
        mut one: impl FnMut(&MasterSecret<L>, Instance) -> Result<(UserKey<W>, ServerKey<W>)>,
    ) -> Result<(UserKeyBundle<W>, ServerKeyBundle<W>)> {
        let (uc, sc) = one(&self.colour, Instance::Colour)?;
        let (uo, so) = one(&self.opacity, Instance::Opacity)?;
        Ok((
            UserKeyBundle {
                colour: uc,
                opacity: uo,
            },
            ServerKeyBundle {
                colour: sc,
                opacity: so,
            },
        ))
    }
}

impl<const W: usize> UserKeyBundle<W> {
    /// The encryption keys `g^{x_{i1}}` of both instances.
    pub fn encryption_keys<const H: usize, const L: usize>(
        &self,
        params: &ParamsBundle<H, L>,
    ) -> Result<EncryptionKeyBundle<L>> {
        Ok(EncryptionKeyBundle {
            colour: self.colour.encryption_key(&params.colour)?,
            opacity: self.opacity.encryption_key(&params.opacity)?,
        })
    }
}

impl<const L: usize> MasterSecretBundle<L> {
    /// The master public keys `g^x` of both instances.
    pub fn public_keys<const H: usize>(
        &self,
        params: &ParamsBundle<H, L>,
    ) -> Result<MasterPublicKeyBundle<L>> {
        Ok(MasterPublicKeyBundle {
            colour: self.colour.public_key(&params.colour)?,
            opacity: self.opacity.public_key(&params.opacity)?,
        })
    }
}

impl<const L: usize> EncryptionKeyBundle<L> {
    /// The master public keys as encryption keys (direct ingest: see
    /// [`EncryptionKey::from_master`]).
    pub fn from_master(keys: &MasterPublicKeyBundle<L>) -> Self {
        Self {
            colour: EncryptionKey::from_master(&keys.colour),
            opacity: EncryptionKey::from_master(&keys.opacity),
        }
    }

    /// Validates both keys against their params.
    pub fn validate<const H: usize>(&self, params: &ParamsBundle<H, L>) -> Result<()> {
        self.colour.validate(&params.colour)?;
        self.opacity.validate(&params.opacity)
    }
}
