//! Secret keys: the KMA's master secret and the per-user additive split
//! (SPEC §2, `KeyGen`).
//!
//! All three types zeroize on drop, print redacted `Debug`, implement no
//! `PartialEq`, and are only ever used as exponents by constant-time code.

use core::fmt;

use crypto_bigint::{
    Choice, Limb, NonZero, RandomMod, Uint,
    ctutils::{CtEq, CtGt},
};
use rand_core::CryptoRng;
use zeroize::{Zeroize, ZeroizeOnDrop};

use crate::{Error, Fingerprint, Params, Result};

/// The master secret `x` of one instance, uniform in `[1, n²/2]`.
/// Held by the KMA only.
#[derive(Clone, Zeroize, ZeroizeOnDrop)]
pub struct MasterSecret<const L: usize> {
    x: Uint<L>,
    #[zeroize(skip)]
    fingerprint: Fingerprint,
}

/// A user-side key `K_U = x_{i1}`, uniform in `[1, 2^{127}·n²]`.
///
/// `W` is the limb count of the widened exponent (`W = L + 2`): drawing
/// `x_{i1}` from a range `2^{128}` times larger than `x`'s makes the
/// server's share statistically independent of `x` (distance ≤ 2^{-128}).
#[derive(Clone, Zeroize, ZeroizeOnDrop)]
pub struct UserKey<const W: usize> {
    x1: Uint<W>,
    #[zeroize(skip)]
    fingerprint: Fingerprint,
}

/// A server-side key `K_S = x_{i2} = x − x_{i1}`: a signed integer, almost
/// always negative, stored as magnitude and sign.
#[derive(Clone, Zeroize, ZeroizeOnDrop)]
pub struct ServerKey<const W: usize> {
    magnitude: Uint<W>,
    /// 1 if `x_{i2} < 0`, else 0.
    negative: u8,
    #[zeroize(skip)]
    fingerprint: Fingerprint,
}

macro_rules! redacted_debug {
    ($t:ident, $g:ident) => {
        impl<const $g: usize> fmt::Debug for $t<$g> {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.debug_struct(stringify!($t))
                    .field("params", &self.fingerprint)
                    .field("secret", &"<redacted>")
                    .finish()
            }
        }
    };
}
redacted_debug!(MasterSecret, L);
redacted_debug!(UserKey, W);
redacted_debug!(ServerKey, W);

impl<const L: usize> MasterSecret<L> {
    /// Draws `x` uniformly from `[1, n²/2]`.
    pub fn generate<const H: usize, R: CryptoRng + ?Sized>(
        params: &Params<H, L>,
        rng: &mut R,
    ) -> Self {
        let half = params.n_squared().shr_vartime(1);
        // n² ≥ 2^{2·64H − 2}, so half is far from zero.
        let bound =
            Option::<NonZero<Uint<L>>>::from(half.to_nz()).unwrap_or(NonZero::<Uint<L>>::ONE);
        let x = Uint::<L>::random_mod_vartime(rng, &bound).wrapping_add(&Uint::ONE);
        Self {
            x,
            fingerprint: params.fingerprint(),
        }
    }

    /// A master secret with a given value (known-answer tests, key import).
    /// `x` must lie in `[1, n²/2]`.
    pub fn from_uint<const H: usize>(params: &Params<H, L>, x: Uint<L>) -> Result<Self> {
        let half = params.n_squared().shr_vartime(1);
        let ok = x.is_nonzero() & !x.ct_gt(&half);
        if !bool::from(ok) {
            return Err(Error::InvalidKey);
        }
        Ok(Self {
            x,
            fingerprint: params.fingerprint(),
        })
    }

    /// Fingerprint of the parameters this secret belongs to.
    pub fn fingerprint(&self) -> Fingerprint {
        self.fingerprint
    }

    /// `KeyGen(x, i)`: splits `x` into a fresh user-side key `x_{i1}`
    /// (uniform in `[1, 2^{127}·n²]`) and server-side key `x_{i2} = x − x_{i1}`.
    pub fn split<const H: usize, const W: usize, R: CryptoRng + ?Sized>(
        &self,
        params: &Params<H, L>,
        rng: &mut R,
    ) -> Result<(UserKey<W>, ServerKey<W>)> {
        const { assert!(W >= L + 2, "the user share needs two limbs more than n²") };
        params.check_fingerprint(&self.fingerprint)?;
        let n_sq: Uint<W> = params.n_squared().resize();
        let bound = n_sq.shl_vartime(127);
        let bound = Option::<NonZero<Uint<W>>>::from(bound.to_nz()).ok_or(Error::InvalidKey)?;
        let mut x1 = Uint::<W>::random_mod_vartime(rng, &bound).wrapping_add(&Uint::ONE);
        let out = self.split_with(params, &x1);
        x1.zeroize();
        out
    }

    /// The deterministic half of [`MasterSecret::split`]: the split for a
    /// given user share `x1` (known-answer tests). `x1` must be non-zero;
    /// draw it as `split` does or the server's share leaks `x`.
    pub fn split_with<const H: usize, const W: usize>(
        &self,
        params: &Params<H, L>,
        x1: &Uint<W>,
    ) -> Result<(UserKey<W>, ServerKey<W>)> {
        const { assert!(W >= L + 2, "the user share needs two limbs more than n²") };
        params.check_fingerprint(&self.fingerprint)?;
        if !bool::from(x1.is_nonzero()) {
            return Err(Error::InvalidKey);
        }
        let mut x: Uint<W> = self.x.resize();
        let (mut diff, borrow) = x.borrowing_sub(x1, Limb::ZERO);
        x.zeroize();
        let negative = !borrow.is_zero();
        let magnitude = diff.wrapping_neg_if(negative);
        diff.zeroize();
        Ok((
            UserKey {
                x1: *x1,
                fingerprint: self.fingerprint,
            },
            ServerKey {
                magnitude,
                negative: negative.to_u8(),
                fingerprint: self.fingerprint,
            },
        ))
    }

    pub(crate) fn exponent(&self) -> &Uint<L> {
        &self.x
    }
}

/// A public key `h = g^e` of one instance with the fingerprint of its
/// params: the shape both public key types share.
macro_rules! public_key {
    ($(#[$m:meta])* $name:ident, $what:literal) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        pub struct $name<const L: usize> {
            pub(crate) h: crate::Element<L>,
            pub(crate) fingerprint: Fingerprint,
        }

        impl<const L: usize> $name<L> {
            /// The key from its element `h` (key import; validate it with
            #[doc = concat!("[`", stringify!($name), "::validate`]).")]
            pub fn new<const H: usize>(params: &Params<H, L>, h: crate::Element<L>) -> Self {
                Self {
                    h,
                    fingerprint: params.fingerprint(),
                }
            }

            #[doc = concat!("`", $what, "`.")]
            pub fn element(&self) -> &crate::Element<L> {
                &self.h
            }

            /// Fingerprint of the parameters this key belongs to.
            pub fn fingerprint(&self) -> Fingerprint {
                self.fingerprint
            }

            /// Checks that the key belongs to `params` and that `h` is an
            /// element of them other than 1 (a deserialized key is
            /// unchecked bytes until then; `h = 1` would leave every `e2`
            /// as it was).
            pub fn validate<const H: usize>(&self, params: &Params<H, L>) -> Result<()> {
                params.check_fingerprint(&self.fingerprint)?;
                if self.h.0 == Uint::ONE {
                    return Err(Error::InvalidKey);
                }
                params.element(self.h.0).map(|_| ())
            }
        }
    };
}

public_key!(
    /// The master public key `h = g^x` of one instance (BCP's public key).
    ///
    /// Not needed by the SPEC §3 pipeline. It lets a party that holds no
    /// secret re-randomise ciphertexts under the master key (`(e1·g^s,
    /// e2·h^s)` for a fresh `s`, see [`Rerandomizer`](crate::Rerandomizer)),
    /// which per-pixel colour pre-decryption needs. Public: ordinary `Debug`
    /// and equality. A party must get it from the KMA, not from a message:
    /// re-randomising with an `h` whose exponent the attacker knows hides
    /// nothing.
    MasterPublicKey,
    "h = g^x"
);

public_key!(
    /// A user's encryption key `h_i = g^{x_{i1}}` of one instance: the
    /// public half of its user-side key.
    ///
    /// First-stage encryption needs nothing else: `ClientEnc(D)` is
    /// `(g^r, h_i^r·(1 + D·n))`, the same ciphertext as encrypting with
    /// `x_{i1}` itself. So a Volume Outsourcer holds encryption keys only and
    /// no secret share: it can encrypt, not decrypt. Public: ordinary
    /// `Debug` and equality. Like [`MasterPublicKey`], it must come from the
    /// KMA (a party handed an `h` whose exponent an attacker knows encrypts
    /// for the attacker).
    EncryptionKey,
    "h_i = g^{x_{i1}}"
);

impl<const W: usize> UserKey<W> {
    /// The encryption key `h_i = g^{x_{i1}}`, constant-time in `x_{i1}`.
    pub fn encryption_key<const H: usize, const L: usize>(
        &self,
        params: &Params<H, L>,
    ) -> Result<EncryptionKey<L>> {
        params.check_fingerprint(&self.fingerprint)?;
        let mt = params.raw_monty();
        let mut h = mt.pow_ct(params.g_monty().as_montgomery(), &self.x1);
        let out = crate::Element(mt.leave(&h));
        h.zeroize();
        Ok(EncryptionKey::new(params, out))
    }
}

impl<const L: usize> MasterSecret<L> {
    /// The master public key `h = g^x`, constant-time in `x`.
    pub fn public_key<const H: usize>(&self, params: &Params<H, L>) -> Result<MasterPublicKey<L>> {
        params.check_fingerprint(&self.fingerprint)?;
        let mt = params.raw_monty();
        let mut h = mt.pow_ct(params.g_monty().as_montgomery(), &self.x);
        let out = crate::Element(mt.leave(&h));
        h.zeroize();
        Ok(MasterPublicKey::new(params, out))
    }
}

impl<const W: usize> UserKey<W> {
    /// A user key with a given value (known-answer tests, key import).
    pub fn from_uint<const H: usize, const L: usize>(
        params: &Params<H, L>,
        x1: Uint<W>,
    ) -> Result<Self> {
        if !bool::from(x1.is_nonzero()) {
            return Err(Error::InvalidKey);
        }
        Ok(Self {
            x1,
            fingerprint: params.fingerprint(),
        })
    }

    /// Fingerprint of the parameters this key belongs to.
    pub fn fingerprint(&self) -> Fingerprint {
        self.fingerprint
    }

    pub(crate) fn exponent(&self) -> &Uint<W> {
        &self.x1
    }
}

impl<const W: usize> ServerKey<W> {
    /// A server key `±magnitude` (known-answer tests, key import).
    pub fn from_parts<const H: usize, const L: usize>(
        params: &Params<H, L>,
        magnitude: Uint<W>,
        negative: bool,
    ) -> Result<Self> {
        Ok(Self {
            magnitude,
            negative: u8::from(negative),
            fingerprint: params.fingerprint(),
        })
    }

    /// Fingerprint of the parameters this key belongs to.
    pub fn fingerprint(&self) -> Fingerprint {
        self.fingerprint
    }

    pub(crate) fn magnitude(&self) -> &Uint<W> {
        &self.magnitude
    }

    pub(crate) fn is_negative(&self) -> Choice {
        Choice::from_u8_lsb(self.negative)
    }
}

/// Constant-time equality, for tests and key-file round trips.
impl<const W: usize> CtEq for UserKey<W> {
    fn ct_eq(&self, other: &Self) -> Choice {
        self.x1.ct_eq(&other.x1) & Choice::from(u8::from(self.fingerprint == other.fingerprint))
    }
}

/// Constant-time equality, for tests and key-file round trips.
impl<const W: usize> CtEq for ServerKey<W> {
    fn ct_eq(&self, other: &Self) -> Choice {
        self.magnitude.ct_eq(&other.magnitude)
            & Choice::from_u8_eq(self.negative, other.negative)
            & Choice::from(u8::from(self.fingerprint == other.fingerprint))
    }
}

#[cfg(feature = "serde")]
mod serde_impl {
    use super::{EncryptionKey, MasterPublicKey, MasterSecret, ServerKey, UserKey};
    use crate::Fingerprint;
    use crypto_bigint::Uint;
    use serde::{Deserialize, Deserializer, Serialize, Serializer, de::Error as _};
    use zeroize::{Zeroize, ZeroizeOnDrop};

    #[derive(Serialize, Deserialize, Zeroize, ZeroizeOnDrop)]
    struct Repr<const W: usize> {
        #[zeroize(skip)]
        params: Fingerprint,
        #[serde(with = "crate::encoding::serde_uint")]
        value: Uint<W>,
        negative: bool,
    }

    #[derive(Serialize, Deserialize)]
    struct PublicRepr<const L: usize> {
        params: Fingerprint,
        #[serde(with = "crate::encoding::serde_uint")]
        h: Uint<L>,
    }

    /// Only the encoding is checked here; validate the element against its
    /// params with the key's `validate`.
    macro_rules! public_serde {
        ($name:ident) => {
            impl<const L: usize> Serialize for $name<L> {
                fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                    PublicRepr {
                        params: self.fingerprint,
                        h: self.h.0,
                    }
                    .serialize(s)
                }
            }
            impl<'de, const L: usize> Deserialize<'de> for $name<L> {
                fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                    let r = PublicRepr::<L>::deserialize(d)?;
                    Ok($name {
                        h: crate::Element(r.h),
                        fingerprint: r.params,
                    })
                }
            }
        };
    }
    public_serde!(MasterPublicKey);
    public_serde!(EncryptionKey);

    impl<const L: usize> Serialize for MasterSecret<L> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            Repr {
                params: self.fingerprint,
                value: self.x,
                negative: false,
            }
            .serialize(s)
        }
    }
    impl<'de, const L: usize> Deserialize<'de> for MasterSecret<L> {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            let r = Repr::<L>::deserialize(d)?;
            if r.negative || r.value.is_zero_vartime() {
                return Err(D::Error::custom(crate::Error::InvalidKey));
            }
            Ok(MasterSecret {
                x: r.value,
                fingerprint: r.params,
            })
        }
    }
    impl<const W: usize> Serialize for UserKey<W> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            Repr {
                params: self.fingerprint,
                value: self.x1,
                negative: false,
            }
            .serialize(s)
        }
    }
    impl<'de, const W: usize> Deserialize<'de> for UserKey<W> {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            let r = Repr::<W>::deserialize(d)?;
            if r.negative || r.value.is_zero_vartime() {
                return Err(D::Error::custom(crate::Error::InvalidKey));
            }
            Ok(UserKey {
                x1: r.value,
                fingerprint: r.params,
            })
        }
    }
    impl<const W: usize> Serialize for ServerKey<W> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            Repr {
                params: self.fingerprint,
                value: self.magnitude,
                negative: self.negative == 1,
            }
            .serialize(s)
        }
    }
    impl<'de, const W: usize> Deserialize<'de> for ServerKey<W> {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            let r = Repr::<W>::deserialize(d)?;
            Ok(ServerKey {
                magnitude: r.value,
                negative: u8::from(r.negative),
                fingerprint: r.params,
            })
        }
    }
}
