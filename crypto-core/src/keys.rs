//! Secret keys: the KMA's master secret and the per-user additive split
//! (the 3DCrypt paper, `KeyGen`).
//!
//! All three types zeroize on drop, print redacted `Debug`, implement no
//! `PartialEq`, and are only ever used as exponents by constant-time code.

use core::fmt;

use crypto_bigint::{
    Choice, Limb, NonZero, RandomMod, Uint,
    ctutils::{CtEq, CtLt},
};
use rand_core::CryptoRng;
use zeroize::{Zeroize, ZeroizeOnDrop};

use crate::{Error, Fingerprint, GroupOrder, Params, Profile, Result};

/// The master secret `x` of one instance, below `2^{secret_bits}` of its
/// [`Profile`] (for [`Profile::Full`], in `[1, φ(n)/2]`); a generated one is
/// even (uniform among the even values of that range). Held by the KMA
/// only.
#[derive(Clone, Zeroize, ZeroizeOnDrop)]
pub struct MasterSecret<const L: usize> {
    x: Uint<L>,
    #[zeroize(skip)]
    fingerprint: Fingerprint,
    #[zeroize(skip)]
    profile: Profile,
}

/// A user-side key `K_U = x_{i1}`, uniform in `[1, 2^{share_bits})` of its
/// [`Profile`]: 128 bits longer than the master secret, which makes the
/// server's share statistically independent of `x` (distance ≤ 2^{-128}).
///
/// `W` is the limb count of the exponent type (`W = L + 2`, room for the
/// longest profile).
#[derive(Clone, Zeroize, ZeroizeOnDrop)]
pub struct UserKey<const W: usize> {
    x1: Uint<W>,
    #[zeroize(skip)]
    fingerprint: Fingerprint,
    #[zeroize(skip)]
    profile: Profile,
}

/// A server-side key `K_S = x_{i2}`: a signed integer stored as magnitude
/// and sign. The KMA's split ([`MasterSecret::split_annihilating`]) makes
/// it `2n·y`, non-negative and below `2^{2·|n|}`; the plain split
/// ([`MasterSecret::split`]) makes it `x − x_{i1}`, almost always negative
/// and below `2^{share_bits}`.
#[derive(Clone, Zeroize, ZeroizeOnDrop)]
pub struct ServerKey<const W: usize> {
    magnitude: Uint<W>,
    /// 1 if `x_{i2} < 0`, else 0.
    negative: u8,
    #[zeroize(skip)]
    fingerprint: Fingerprint,
    #[zeroize(skip)]
    profile: Profile,
}

macro_rules! redacted_debug {
    ($t:ident, $g:ident) => {
        impl<const $g: usize> fmt::Debug for $t<$g> {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.debug_struct(stringify!($t))
                    .field("params", &self.fingerprint)
                    .field("profile", &self.profile)
                    .field("secret", &"<redacted>")
                    .finish()
            }
        }
    };
}
redacted_debug!(MasterSecret, L);
redacted_debug!(UserKey, W);
redacted_debug!(ServerKey, W);

/// `2^{bits} − 1` as a non-zero bound, `None` if `bits` is 0 or does not fit.
fn below_pow2<const W: usize>(bits: u32) -> Option<NonZero<Uint<W>>> {
    if bits == 0 || bits > Uint::<W>::BITS {
        return None;
    }
    let b = Uint::<W>::MAX.shr_vartime(Uint::<W>::BITS - bits);
    Option::from(b.to_nz())
}

/// A uniform value in `[1, 2^{bits})` (rejection sampling: the number of
/// rejections leaks, never the value).
fn random_below_pow2<const W: usize, R: CryptoRng + ?Sized>(
    bits: u32,
    rng: &mut R,
) -> Result<Uint<W>> {
    let bound = below_pow2::<W>(bits).ok_or(Error::InvalidKey)?;
    Ok(Uint::<W>::random_mod_vartime(rng, &bound).wrapping_add(&Uint::ONE))
}

/// The public bound on a share's bits for its constant-time
/// exponentiation, after checking `v` against the largest bound (and
/// `v ≠ 0` for a user share): the smallest of `bounds` (ascending) that `v`
/// fits under. The bounds are the profile's `share_bits` (a share of
/// [`MasterSecret::split`]), `|n| − 1` (a user share, or a server share of
/// the old split, modulo the group order) and, for a server share,
/// `2·|n|` (an annihilating share, [`MasterSecret::split_annihilating`]).
/// Which bound applies is the one thing the timing shows: it tells which
/// split made the key, nothing of its value.
fn share_exponent_bits<const W: usize>(v: &Uint<W>, bounds: &[u32], nonzero: bool) -> Result<u32> {
    let max = bounds.iter().copied().max().ok_or(Error::InvalidKey)?;
    check_exponent(v, max, nonzero)?;
    let width = v.bit_width();
    let mut sorted = [0u32; 3];
    let n = bounds.len().min(3);
    sorted[..n].copy_from_slice(&bounds[..n]);
    sorted[..n].sort_unstable();
    Ok(sorted[..n]
        .iter()
        .copied()
        .find(|b| bool::from(!b.ct_lt(&width)))
        .unwrap_or(max))
}

/// The bounds a user share may lie under (see [`share_exponent_bits`]).
fn user_share_bounds(profile: Profile, k: u32) -> [u32; 2] {
    [
        profile.share_bits(k),
        profile.annihilating_user_share_bits(k),
    ]
}

/// The bounds a server share's magnitude may lie under.
fn server_share_bounds(profile: Profile, k: u32) -> [u32; 3] {
    [
        profile.share_bits(k),
        k - 1,
        profile.annihilating_server_share_bits(k),
    ]
}

/// Checks `0 < v < 2^{bits}` (in constant time: only the verdict shows).
pub(crate) fn check_exponent<const W: usize>(v: &Uint<W>, bits: u32, nonzero: bool) -> Result<()> {
    let ok = !bits.ct_lt(&v.bit_width()) & (v.is_nonzero() | Choice::from(u8::from(!nonzero)));
    if bool::from(ok) {
        Ok(())
    } else {
        Err(Error::InvalidKey)
    }
}

impl<const L: usize> MasterSecret<L> {
    /// Draws `x` for `profile`: uniform in `[1, φ(n)/2]` for
    /// [`Profile::Full`] (so `g^x` is exactly uniform in the group of `g`),
    /// in `[1, 2^{secret_bits})` otherwise.
    pub fn generate<const H: usize, R: CryptoRng + ?Sized>(
        params: &Params<H, L>,
        order: &GroupOrder<H>,
        profile: Profile,
        rng: &mut R,
    ) -> Result<Self> {
        params.check_fingerprint(&order.fingerprint())?;
        // x = 2·u: an even secret, so that the user share of an
        // annihilating split (x − 2n·y mod φ(n)/2, always ≡ x mod 2) tells
        // its holder nothing of x, not even its parity.
        let x: Uint<L> = match profile {
            Profile::Full => {
                let mut multiple = order.multiple();
                let half = multiple.shr_vartime(1);
                let m = Option::<NonZero<Uint<H>>>::from(half.to_nz());
                multiple.zeroize();
                let m = m.ok_or(Error::InvalidKey)?;
                // u uniform in [1, M/2], x = 2u in [2, M].
                let mut u = Uint::<H>::random_mod_vartime(rng, &m).wrapping_add(&Uint::ONE);
                let wide: Uint<L> = u.resize();
                u.zeroize();
                wide.shl_vartime(1)
            }
            _ => {
                let bits = profile.secret_bits(Params::<H, L>::MODULUS_BITS);
                let mut u: Uint<L> = random_below_pow2(bits - 1, rng)?;
                let x = u.shl_vartime(1);
                u.zeroize();
                x
            }
        };
        Ok(Self {
            x,
            fingerprint: params.fingerprint(),
            profile,
        })
    }

    /// A master secret with a given value (known-answer tests, key import):
    /// `x` must lie in `[1, 2^{secret_bits})` of `profile`.
    pub fn from_uint<const H: usize>(
        params: &Params<H, L>,
        x: Uint<L>,
        profile: Profile,
    ) -> Result<Self> {
        check_exponent(&x, profile.secret_bits(Params::<H, L>::MODULUS_BITS), true)?;
        Ok(Self {
            x,
            fingerprint: params.fingerprint(),
            profile,
        })
    }

    /// Fingerprint of the parameters this secret belongs to.
    pub fn fingerprint(&self) -> Fingerprint {
        self.fingerprint
    }

    /// The exponent-length profile.
    pub fn profile(&self) -> Profile {
        self.profile
    }

    /// `KeyGen(x, i)` as the paper states it: splits `x` into a fresh
    /// user-side key `x_{i1}` (uniform in `[1, 2^{share_bits})`) and
    /// server-side key `x_{i2} = x − x_{i1}`.
    ///
    /// Not for a public cloud that pre-decrypts or re-encrypts what others
    /// submit: a crafted `e1·(1 + n)` makes such a share show itself modulo
    /// `n` (SECURITY.md, "Against active parties"), and the public cloud
    /// refuses to use it. Deployments use
    /// [`MasterSecret::split_annihilating`].
    pub fn split<const H: usize, const W: usize, R: CryptoRng + ?Sized>(
        &self,
        params: &Params<H, L>,
        rng: &mut R,
    ) -> Result<(UserKey<W>, ServerKey<W>)> {
        const { assert!(W >= L + 2, "the user share needs two limbs more than n²") };
        params.check_fingerprint(&self.fingerprint)?;
        let bits = self.profile.share_bits(Params::<H, L>::MODULUS_BITS);
        let mut x1 = random_below_pow2::<W, R>(bits, rng)?;
        let out = self.split_with(params, &x1);
        x1.zeroize();
        out
    }

    /// `KeyGen` with an **annihilating** server share, with the instance's
    /// [`Trapdoor`](crate::Trapdoor) (the KMA's): for `M = φ(n)/2` (a
    /// multiple of the order of `g`), `y` uniform in `[1, M)`, the server
    /// share is the integer `x_{i2} = 2n·y` and the user share
    /// `x_{i1} = (x − x_{i2}) mod M`. For every element `e` of `⟨g⟩`,
    /// `e^{x_{i1}}·e^{x_{i2}} = e^{x}`, so the pipeline's algebra is
    /// unchanged.
    ///
    /// Why `2n·y`: every unit of `Z*_{n²}` is uniquely `u·(1 + n)^a` with
    /// `u` of order dividing `λ(n)` and `a ∈ Z_n` (`λ(n)` and `n` are
    /// coprime); a power by a multiple of `2n` sends the `(1 + n)`-part and
    /// every element of order 2 (such as `−1`) to 1. So whatever `e1` a party
    /// submits to the public cloud (`g·(1 + n)`, say), `e1^{x_{i2}}` is a
    /// power of the `⟨g²⟩`-part of `e1` only and carries no function of
    /// `x_{i2} mod n`: pre-decryption and re-encryption are no oracle on the
    /// share (SECURITY.md, "Annihilating server shares"). A decryption of such
    /// an `e1` by the user gives `D − a·x_{i1} (mod n)`, a function of the
    /// user's own share only, which clients refuse as out of range.
    ///
    /// Each share alone hides `x`: `x_{i1}` is uniform among the residues
    /// `≡ x (mod 2)` of `[0, M)` (and a generated `x` is even), and
    /// `x_{i2}` is a uniform `y` times a public constant. The server share
    /// has `2·|n|` bits, so an exponentiation by it costs about twice one by
    /// `x_{i1}` (`|n| − 1` bits in every profile).
    pub fn split_annihilating<const H: usize, const W: usize, R: CryptoRng + ?Sized>(
        &self,
        params: &Params<H, L>,
        trapdoor: &crate::Trapdoor<H>,
        rng: &mut R,
    ) -> Result<(UserKey<W>, ServerKey<W>)> {
        const { assert!(W >= L + 2, "the user share needs two limbs more than n²") };
        params.check_fingerprint(&self.fingerprint)?;
        trapdoor.check(params)?;
        let mut m = trapdoor.order_multiple();
        let (Some(m_nz), Some(m1_nz), Some(m_wide)) = (
            Option::<NonZero<Uint<H>>>::from(m.to_nz()),
            Option::<NonZero<Uint<H>>>::from(m.wrapping_sub(&Uint::ONE).to_nz()),
            Option::<NonZero<Uint<L>>>::from(m.resize::<L>().to_nz()),
        ) else {
            return Err(Error::InvalidKey);
        };
        // 2n as an L-limb integer (n has |n| bits, 2n one more), and
        // 2n mod M: both public.
        let two_n: Uint<L> = params.n().resize::<L>().shl_vartime(1);
        let two_n_mod_m: Uint<H> = two_n.rem(&m_wide).resize();
        let mut xr: Uint<H> = self.x.rem(&m_wide).resize();
        loop {
            // y uniform in [1, M); x2 = 2n·y < 2n·M < n²; x1 = x − x2 mod M.
            let mut y = Uint::<H>::random_mod_vartime(rng, &m1_nz).wrapping_add(&Uint::ONE);
            let mut x2m = two_n_mod_m.mul_mod(&y, &m_nz);
            let mut x1 = xr.sub_mod(&x2m, &m_nz);
            x2m.zeroize();
            if bool::from(x1.is_nonzero()) {
                let mut x2: Uint<L> = two_n.wrapping_mul(&y.resize::<L>());
                y.zeroize();
                let out = (
                    UserKey {
                        x1: x1.resize(),
                        fingerprint: self.fingerprint,
                        profile: self.profile,
                    },
                    ServerKey {
                        magnitude: x2.resize(),
                        negative: 0,
                        fingerprint: self.fingerprint,
                        profile: self.profile,
                    },
                );
                x1.zeroize();
                x2.zeroize();
                xr.zeroize();
                m.zeroize();
                return Ok(out);
            }
            // x1 = 0 would hand the user x itself (probability 1/M).
            y.zeroize();
        }
    }

    /// The deterministic half of [`MasterSecret::split`]: the split for a
    /// given user share `x1` (known-answer tests). `x1` must lie in
    /// `[1, 2^{share_bits})`; draw it as `split` does or the server's share
    /// leaks `x`.
    pub fn split_with<const H: usize, const W: usize>(
        &self,
        params: &Params<H, L>,
        x1: &Uint<W>,
    ) -> Result<(UserKey<W>, ServerKey<W>)> {
        const { assert!(W >= L + 2, "the user share needs two limbs more than n²") };
        params.check_fingerprint(&self.fingerprint)?;
        check_exponent(
            x1,
            self.profile.share_bits(Params::<H, L>::MODULUS_BITS),
            true,
        )?;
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
                profile: self.profile,
            },
            ServerKey {
                magnitude,
                negative: negative.to_u8(),
                fingerprint: self.fingerprint,
                profile: self.profile,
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
            pub(crate) profile: Profile,
        }

        impl<const L: usize> $name<L> {
            /// The key from its element `h` and the profile of its exponent
            /// (key import; validate it with
            #[doc = concat!("[`", stringify!($name), "::validate`]).")]
            pub fn new<const H: usize>(
                params: &Params<H, L>,
                h: crate::Element<L>,
                profile: Profile,
            ) -> Self {
                Self {
                    h,
                    fingerprint: params.fingerprint(),
                    profile,
                }
            }

            /// The exponent-length profile of the key, and so of the
            /// randomness encryptions under it draw.
            pub fn profile(&self) -> Profile {
                self.profile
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
    /// Not needed by the paper's pipeline. It lets a party that holds no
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

impl<const L: usize> EncryptionKey<L> {
    /// The master public key `h = g^x` as an encryption key: encrypting
    /// under it gives `(g^r, g^{r·x}·(1 + D·n))`, a server-encrypted
    /// ciphertext directly — for the same `r`, exactly the ciphertext that
    /// encrypting under a user's `g^{x_{i1}}` and re-encrypting with
    /// `x_{i2}` gives. For trusted outsourcers (the "direct" ingest path):
    /// whoever holds `h` can write volumes the public cloud cannot tell
    /// from re-encrypted ones, until `x` is rotated (SECURITY.md).
    pub fn from_master(key: &MasterPublicKey<L>) -> Self {
        Self {
            h: key.h,
            fingerprint: key.fingerprint,
            profile: key.profile,
        }
    }
}

impl<const W: usize> UserKey<W> {
    /// The encryption key `h_i = g^{x_{i1}}`, constant-time in `x_{i1}`.
    pub fn encryption_key<const H: usize, const L: usize>(
        &self,
        params: &Params<H, L>,
    ) -> Result<EncryptionKey<L>> {
        params.check_fingerprint(&self.fingerprint)?;
        let h = g_power_ct(params, &self.x1, self.exponent_bits::<H, L>()?);
        Ok(EncryptionKey::new(params, h, self.profile))
    }
}

impl<const L: usize> MasterSecret<L> {
    /// The master public key `h = g^x`, constant-time in `x`.
    pub fn public_key<const H: usize>(&self, params: &Params<H, L>) -> Result<MasterPublicKey<L>> {
        params.check_fingerprint(&self.fingerprint)?;
        let h = g_power_ct(params, &self.x, self.exponent_bits::<H>()?);
        Ok(MasterPublicKey::new(params, h, self.profile))
    }
}

/// `g^e` for a secret `e < 2^{bits}`, constant-time in `e` (the public key
/// of a secret exponent).
fn g_power_ct<const H: usize, const L: usize, const E: usize>(
    params: &Params<H, L>,
    e: &Uint<E>,
    bits: u32,
) -> crate::Element<L> {
    let mt = params.raw_monty();
    let mut h = mt.pow_ct_bits(params.g_monty().as_montgomery(), e, bits);
    let out = crate::Element(mt.leave(&h));
    h.zeroize();
    out
}

impl<const L: usize> MasterSecret<L> {
    /// The master secret as a user-side key: `x` itself, which decrypts
    /// ciphertexts under the master key (`e2 = e1^x·(1 + D·n)`) with
    /// [`Params::decrypt`]. What the private cloud holds for the opacity
    /// instance, so that partial renders carry opacity still under the
    /// master key (SECURITY.md). Never give it to an image user.
    pub fn decryption_key<const W: usize>(&self) -> UserKey<W> {
        const { assert!(W >= L, "the key type must hold the master secret") };
        UserKey {
            x1: self.x.resize(),
            fingerprint: self.fingerprint,
            profile: self.profile,
        }
    }

    /// The public bound on `x`'s bits at these params' size, after checking
    /// that `x` is below it.
    pub(crate) fn exponent_bits<const H: usize>(&self) -> Result<u32> {
        let bits = self.profile.secret_bits(Params::<H, L>::MODULUS_BITS);
        check_exponent(&self.x, bits, true)?;
        Ok(bits)
    }
}

impl<const W: usize> UserKey<W> {
    /// A user key with a given value (known-answer tests, key import):
    /// `x1` must lie in `[1, 2^{b})` for `b` the larger of `profile`'s
    /// `share_bits` and `|n| − 1`.
    pub fn from_uint<const H: usize, const L: usize>(
        params: &Params<H, L>,
        x1: Uint<W>,
        profile: Profile,
    ) -> Result<Self> {
        share_exponent_bits(
            &x1,
            &user_share_bounds(profile, Params::<H, L>::MODULUS_BITS),
            true,
        )?;
        Ok(Self {
            x1,
            fingerprint: params.fingerprint(),
            profile,
        })
    }

    /// Fingerprint of the parameters this key belongs to.
    pub fn fingerprint(&self) -> Fingerprint {
        self.fingerprint
    }

    /// The exponent-length profile.
    pub fn profile(&self) -> Profile {
        self.profile
    }

    pub(crate) fn exponent(&self) -> &Uint<W> {
        &self.x1
    }

    /// The public bound on the share's bits at `Params<H, L>`'s size,
    /// after checking that the share is below it (a decoded key is
    /// unchecked until used).
    pub(crate) fn exponent_bits<const H: usize, const L: usize>(&self) -> Result<u32> {
        share_exponent_bits(
            &self.x1,
            &user_share_bounds(self.profile, Params::<H, L>::MODULUS_BITS),
            true,
        )
    }
}

impl<const W: usize> ServerKey<W> {
    /// A server key `±magnitude` (known-answer tests, key import):
    /// `magnitude` must be below `2^{2·|n|}` (the bound of an annihilating
    /// share; [`ServerKey::annihilates`] tells whether it is one).
    pub fn from_parts<const H: usize, const L: usize>(
        params: &Params<H, L>,
        magnitude: Uint<W>,
        negative: bool,
        profile: Profile,
    ) -> Result<Self> {
        share_exponent_bits(
            &magnitude,
            &server_share_bounds(profile, Params::<H, L>::MODULUS_BITS),
            false,
        )?;
        Ok(Self {
            magnitude,
            negative: u8::from(negative),
            fingerprint: params.fingerprint(),
            profile,
        })
    }

    /// Fingerprint of the parameters this key belongs to.
    pub fn fingerprint(&self) -> Fingerprint {
        self.fingerprint
    }

    /// The exponent-length profile.
    pub fn profile(&self) -> Profile {
        self.profile
    }

    pub(crate) fn magnitude(&self) -> &Uint<W> {
        &self.magnitude
    }

    /// 1 if the share is negative, else 0.
    pub(crate) fn negative_byte(&self) -> u8 {
        self.negative
    }

    /// Whether this is an annihilating share of `params`' instance
    /// ([`MasterSecret::split_annihilating`]): non-negative, non-zero and a
    /// multiple of `2n`, so that no `e1` raised to it carries a function of
    /// the share modulo `n`. Constant-time in the share (only the verdict
    /// shows). A public cloud must hold only such shares: with any other,
    /// its pre-decryption of a chosen `(e1·(1 + n), e2)` reveals the share
    /// modulo `n` (SECURITY.md).
    pub fn annihilates<const H: usize, const L: usize>(&self, params: &Params<H, L>) -> bool {
        if params.check_fingerprint(&self.fingerprint).is_err() {
            return false;
        }
        let two_n: Uint<L> = params.n().resize::<L>().shl_vartime(1);
        let Some(two_n) = Option::<NonZero<Uint<W>>>::from(two_n.resize::<W>().to_nz()) else {
            return false;
        };
        let mut r = self.magnitude.rem(&two_n);
        let ok = r.is_zero() & self.magnitude.is_nonzero() & Choice::from_u8_eq(self.negative, 0);
        r.zeroize();
        bool::from(ok)
    }

    pub(crate) fn is_negative(&self) -> Choice {
        Choice::from_u8_lsb(self.negative)
    }

    /// The public bound on the magnitude's bits at `Params<H, L>`'s size,
    /// after checking that the magnitude is below it.
    pub(crate) fn exponent_bits<const H: usize, const L: usize>(&self) -> Result<u32> {
        share_exponent_bits(
            &self.magnitude,
            &server_share_bounds(self.profile, Params::<H, L>::MODULUS_BITS),
            false,
        )
    }
}

/// Constant-time equality, for tests and key-file round trips.
impl<const W: usize> CtEq for UserKey<W> {
    fn ct_eq(&self, other: &Self) -> Choice {
        self.x1.ct_eq(&other.x1)
            & Choice::from(u8::from(
                self.fingerprint == other.fingerprint && self.profile == other.profile,
            ))
    }
}

/// Constant-time equality, for tests and key-file round trips.
impl<const W: usize> CtEq for ServerKey<W> {
    fn ct_eq(&self, other: &Self) -> Choice {
        self.magnitude.ct_eq(&other.magnitude)
            & Choice::from_u8_eq(self.negative, other.negative)
            & Choice::from(u8::from(
                self.fingerprint == other.fingerprint && self.profile == other.profile,
            ))
    }
}

#[cfg(feature = "serde")]
mod serde_impl {
    use super::{EncryptionKey, MasterPublicKey, MasterSecret, ServerKey, UserKey};
    use crate::{Fingerprint, Profile};
    use crypto_bigint::Uint;
    use serde::{Deserialize, Deserializer, Serialize, Serializer, de::Error as _};
    use zeroize::{Zeroize, ZeroizeOnDrop};

    #[derive(Serialize, Deserialize, Zeroize, ZeroizeOnDrop)]
    struct Repr<const W: usize> {
        #[zeroize(skip)]
        params: Fingerprint,
        #[zeroize(skip)]
        profile: Profile,
        #[serde(with = "crate::encoding::serde_uint")]
        value: Uint<W>,
        negative: bool,
    }

    #[derive(Serialize, Deserialize)]
    struct PublicRepr<const L: usize> {
        params: Fingerprint,
        profile: Profile,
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
                        profile: self.profile,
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
                        profile: r.profile,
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
                profile: self.profile,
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
                profile: r.profile,
            })
        }
    }
    impl<const W: usize> Serialize for UserKey<W> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            Repr {
                params: self.fingerprint,
                profile: self.profile,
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
                profile: r.profile,
            })
        }
    }
    impl<const W: usize> Serialize for ServerKey<W> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            Repr {
                params: self.fingerprint,
                profile: self.profile,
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
                profile: r.profile,
            })
        }
    }
}

#[cfg(all(test, feature = "alloc"))]
mod tests {
    use super::*;
    use crate::PrimeKind;
    use rand_chacha::ChaCha8Rng;
    use rand_core::SeedableRng;

    /// The annihilating split: the user share below `M = φ(n)/2` (its
    /// exponentiations run over `|n| − 1` bits), the server share a
    /// non-zero multiple of `2n` (`2·|n|` bits), `x1 + x2 ≡ x (mod M)`, and
    /// the algebra of the pipeline holds (encrypt under the user,
    /// re-encrypt, pre-decrypt for another user split the old way,
    /// decrypt).
    #[test]
    fn annihilating_splits_are_exact_and_kill_the_plaintext_part() {
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let (p, order) = crate::n1024::Params::generate_with_order(&mut rng, PrimeKind::Plain);
        let t = order.trapdoor(&p).unwrap();
        let m = order.multiple();
        assert_eq!(t.order_multiple(), m);
        let x = MasterSecret::generate(&p, &order, Profile::Full, &mut rng).unwrap();
        let xm: Uint<16> = x.exponent().resize();
        assert!(!bool::from(xm.is_odd()), "a generated x is even");
        let (old_u, old_s): (UserKey<34>, ServerKey<34>) = x.split(&p, &mut rng).unwrap();
        assert_eq!(old_u.exponent_bits::<16, 32>().unwrap(), 1152);
        assert_eq!(old_s.exponent_bits::<16, 32>().unwrap(), 1152);
        assert!(
            !old_s.annihilates(&p),
            "the integer split's share does not annihilate"
        );
        let two_n: Uint<34> = p.n().resize::<34>().shl_vartime(1);
        let mnz = NonZero::new(m).unwrap();
        for _ in 0..8 {
            let (u, s): (UserKey<34>, ServerKey<34>) =
                x.split_annihilating(&p, &t, &mut rng).unwrap();
            assert!(s.annihilates(&p));
            let x1: Uint<16> = u.exponent().resize();
            assert!(x1 < m && !bool::from(s.is_negative()));
            assert!(s.magnitude().rem_vartime(&NonZero::new(two_n).unwrap()) == Uint::ZERO);
            let x2m: Uint<16> = s
                .magnitude()
                .rem_vartime(&NonZero::new(m.resize::<16>()).unwrap())
                .resize();
            assert_eq!(x1.add_mod(&x2m, &mnz), xm.rem_vartime(&mnz));
            assert_eq!(u.exponent_bits::<16, 32>().unwrap(), 1023);
            assert_eq!(s.exponent_bits::<16, 32>().unwrap(), 2048);
            let d = Uint::from_u64(777);
            let ct = p.encrypt(&d, &u, &mut rng).unwrap();
            assert_eq!(p.decrypt(&ct, &u).unwrap(), d);
            let re = p.reencrypt(&ct, &s).unwrap();
            assert_eq!(p.decrypt_master(&re, &x).unwrap(), d);
            let pre = p.predecrypt(&re, &old_s).unwrap();
            assert_eq!(p.decrypt(&pre, &old_u).unwrap(), d);
            let pre = p
                .predecrypt(
                    &p.reencrypt(&p.encrypt(&d, &old_u, &mut rng).unwrap(), &old_s)
                        .unwrap(),
                    &s,
                )
                .unwrap();
            assert_eq!(p.decrypt(&pre, &u).unwrap(), d);
        }
        // The other trapdoor is refused; every profile's user share is
        // below M (|n| − 1 bits).
        let (p2, o2) = crate::n1024::Params::generate_with_order(&mut rng, PrimeKind::Plain);
        assert!(
            x.split_annihilating::<16, 34, _>(&p, &o2.trapdoor(&p2).unwrap(), &mut rng)
                .is_err()
        );
        for profile in [Profile::Half, Profile::Short] {
            let short = MasterSecret::generate(&p, &order, profile, &mut rng).unwrap();
            let (u, s): (UserKey<34>, ServerKey<34>) =
                short.split_annihilating(&p, &t, &mut rng).unwrap();
            assert_eq!(u.exponent_bits::<16, 32>().unwrap(), 1023);
            assert!(s.annihilates(&p));
            let d = Uint::from_u64(31);
            let re = p
                .reencrypt(&p.encrypt(&d, &u, &mut rng).unwrap(), &s)
                .unwrap();
            assert_eq!(p.decrypt_master(&re, &short).unwrap(), d);
        }
    }

    /// The review's pre-decryption oracle (H2): submitting `(g, 1)` and
    /// `(g·(1 + n), 1)` for pre-decryption gives `1 − x_{i2}·n` as the
    /// ratio of the results. With the integer split that ratio is the
    /// share modulo `n`, and with the user's `x_{i1}` the master secret;
    /// with an annihilating share the ratio is 1 and nothing is learnt.
    #[test]
    fn predecryption_of_a_crafted_e1_reveals_nothing_of_an_annihilating_share() {
        let mut rng = ChaCha8Rng::seed_from_u64(15);
        let (p, order) = crate::n1024::Params::generate_with_order(&mut rng, PrimeKind::Plain);
        let t = order.trapdoor(&p).unwrap();
        let x = MasterSecret::generate(&p, &order, Profile::Full, &mut rng).unwrap();
        let n = p.n().resize::<32>();
        let n2 = NonZero::new(n.widening_mul(&n).0).unwrap();
        let g = p.g();
        let g1n = g.mul_mod(&n.wrapping_add(&Uint::ONE), &n2);
        let one = crate::Element(Uint::<32>::ONE);
        let oracle = |s: &ServerKey<34>| -> Uint<32> {
            let a = p
                .predecrypt(&crate::Ciphertext::new(crate::Element(g), one), s)
                .unwrap();
            let b = p
                .predecrypt(&crate::Ciphertext::new(crate::Element(g1n), one), s)
                .unwrap();
            // ratio b/a = (1 + n)^{−x2} = 1 − x2·n (mod n²).
            let inv = a.e2.0.invert_mod(&n2).unwrap();
            b.e2.0.mul_mod(&inv, &n2)
        };
        // The integer split: the ratio gives x2 mod n, and x1 + x2 = x.
        let (old_u, old_s): (UserKey<34>, ServerKey<34>) = x.split(&p, &mut rng).unwrap();
        let r = oracle(&old_s);
        let minus_x2 = (r.wrapping_sub(&Uint::ONE)).wrapping_div_vartime(&NonZero::new(n).unwrap());
        let x1_mod_n = old_u
            .exponent()
            .rem_vartime(&NonZero::new(n.resize::<34>()).unwrap());
        let nnz = NonZero::new(n).unwrap();
        let recovered = x1_mod_n
            .resize::<32>()
            .sub_mod(&minus_x2.rem_vartime(&nnz), &nnz);
        assert_eq!(
            recovered,
            x.exponent().resize::<32>(),
            "the attack works on the old split"
        );
        // The annihilating split: the ratio is 1.
        let (u, s): (UserKey<34>, ServerKey<34>) = x.split_annihilating(&p, &t, &mut rng).unwrap();
        assert_eq!(oracle(&s), Uint::ONE);
        // And a user's decryption of such a ciphertext is a function of
        // its own share only: D − a·x1 (mod n), the same whatever the
        // server share (M1, M2: no two users' results differ by a multiple
        // of φ(n)/2).
        let (u2, s2): (UserKey<34>, ServerKey<34>) =
            x.split_annihilating(&p, &t, &mut rng).unwrap();
        let d = Uint::from_u64(5);
        let honest = p
            .reencrypt(&p.encrypt(&d, &u, &mut rng).unwrap(), &s)
            .unwrap();
        let planted = crate::Ciphertext::new(
            crate::Element(honest.e1.0.mul_mod(&n.wrapping_add(&Uint::ONE), &n2)),
            honest.e2,
        );
        let x1a = u
            .exponent()
            .rem_vartime(&NonZero::new(n.resize::<34>()).unwrap())
            .resize::<32>();
        let x1b = u2
            .exponent()
            .rem_vartime(&NonZero::new(n.resize::<34>()).unwrap())
            .resize::<32>();
        for (uk, sk, x1) in [(&u, &s, x1a), (&u2, &s2, x1b)] {
            let pre = p.predecrypt(&planted, sk).unwrap();
            let got: Uint<16> = p.decrypt(&pre, uk).unwrap();
            let want = d.resize::<32>().sub_mod(&x1.rem_vartime(&nnz), &nnz);
            assert_eq!(got.resize::<32>(), want);
        }
    }

    /// Why [`Profile::Full`]'s `x` gives exactly the distribution of longer
    /// exponents: `φ(n)/2` is a multiple of the order of `g` (`g^{φ(n)/2} =
    /// 1`), so `x` uniform in `[1, φ(n)/2]` is uniform modulo that order,
    /// and `h = g^x` (and so every ciphertext) is uniform in `⟨g⟩`, as with
    /// `x` uniform in `[1, n²/2]`, up to that range's own distance
    /// `ord(g)/(n²/2) < 2^{-1022}`. Checked for safe and plain primes, with
    /// every drawn `x` in range and every share within its bound.
    #[test]
    fn full_profile_secrets_are_uniform_modulo_the_order_of_g() {
        for (seed, kind) in [
            (11, PrimeKind::Safe),
            (12, PrimeKind::Plain),
            (13, PrimeKind::Plain),
        ] {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let (p, order) = crate::n1024::Params::generate_with_order(&mut rng, kind);
            let m = order.multiple();
            let mt = p.raw_monty();
            let g_m = mt.pow_ct_bits(p.g_monty().as_montgomery(), &m, 1024);
            assert_eq!(mt.leave(&g_m), Uint::ONE, "g^(phi/2) = 1");
            // phi/2 has |n| − 1 bits: below the profile's bound.
            assert!(m.bit_width_vartime() <= Profile::Full.secret_bits(1024));
            for _ in 0..8 {
                let x = MasterSecret::generate(&p, &order, Profile::Full, &mut rng).unwrap();
                let xh: Uint<16> = x.exponent().resize();
                assert!(bool::from(xh.is_nonzero()) && xh <= m);
                let (u, s): (UserKey<34>, ServerKey<34>) = x.split(&p, &mut rng).unwrap();
                assert!(u.exponent_bits::<16, 32>().is_ok());
                assert!(s.exponent_bits::<16, 32>().is_ok());
            }
        }
    }
}
