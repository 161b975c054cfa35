//! Exponent-length profiles: how long the secret exponent `x`, the key
//! shares and the encryption randomness `r` are.
//!
//! `g = −a^{2n}` has order dividing `λ(n)` (`2p′q′` for safe primes: one bit
//! short of `n`), so an exponent of `g` matters only modulo it. Every
//! profile draws the master secret `x` and the randomness `r` of a fixed
//! public bit length and the user share `x_{i1}` 128 bits longer than `x`,
//! which keeps the server share `x_{i2} = x − x_{i1}` within `2^{-128}` of
//! independent of `x`. The bit lengths are public; every exponentiation by
//! a share runs over exactly the profile's bits, constant-time in the value.
//! Keys record their profile, and keys of different profiles do not mix.

use core::fmt;

/// An exponent-length profile (see the module docs and SECURITY.md).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[non_exhaustive]
pub enum Profile {
    /// No assumption beyond BCP's: `x` uniform in `[1, λ(n)]` (exactly the
    /// distribution of `g^x` for `x` uniform in any multiple of the order of
    /// `g`, so `h = g^x` and every ciphertext are distributed as with longer
    /// exponents), `r` uniform in `[1, n/4]`, shares of `|n| + 128` bits.
    #[default]
    Full,
    /// Short randomness as Damgård, Jurik and Nielsen (IJIS 2010) assume
    /// (the default of pailliercryptolib, SecretFlow HEU and ABY): `x` and
    /// `r` of `|n|/2` bits, shares of `|n|/2 + 128` bits.
    Half,
    /// `x` and `r` of `2κ` bits for `κ`-bit security (160, 224 and 256
    /// bits at 1024-, 2048- and 3072-bit `n`, as NIST SP 800-56A's
    /// `≥ 2s`-bit exponents): short-exponent DDH modulo `n²`, an assumption
    /// (SECURITY.md); shares of `2κ + 128` bits.
    Short,
}

/// Bits by which a user share exceeds the master secret (the split's
/// statistical hiding: distance `≤ 2^{-128}` per share).
pub const SHARE_SLACK_BITS: u32 = 128;

impl Profile {
    /// Every profile, `Full` first.
    pub const ALL: [Profile; 3] = [Profile::Full, Profile::Half, Profile::Short];

    /// The profile's name: `full`, `half` or `short`.
    pub const fn name(self) -> &'static str {
        match self {
            Profile::Full => "full",
            Profile::Half => "half",
            Profile::Short => "short",
        }
    }

    /// The profile of a [`Profile::name`].
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }

    /// Its one-byte code in encodings: 0 full, 1 half, 2 short.
    pub const fn code(self) -> u8 {
        match self {
            Profile::Full => 0,
            Profile::Half => 1,
            Profile::Short => 2,
        }
    }

    /// The profile of a [`Profile::code`].
    pub const fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(Profile::Full),
            1 => Some(Profile::Half),
            2 => Some(Profile::Short),
            _ => None,
        }
    }

    /// `κ` at `modulus_bits`: 80, 112, 128 bits for 1024, 2048, 3072 (NIST
    /// SP 800-57 for factoring moduli; between, the lower).
    pub const fn security_bits(modulus_bits: u32) -> u32 {
        if modulus_bits >= 3072 {
            128
        } else if modulus_bits >= 2048 {
            112
        } else {
            80
        }
    }

    /// Upper bound on the bits of the master secret `x` (`x < 2^{bits}`).
    pub const fn secret_bits(self, modulus_bits: u32) -> u32 {
        match self {
            // x ≤ λ(n) < n.
            Profile::Full => modulus_bits,
            Profile::Half => modulus_bits / 2,
            Profile::Short => 2 * Self::security_bits(modulus_bits),
        }
    }

    /// Upper bound on the bits of both shares: `x_{i1} < 2^{bits}` and
    /// `|x − x_{i1}| < 2^{bits}`.
    pub const fn share_bits(self, modulus_bits: u32) -> u32 {
        self.secret_bits(modulus_bits) + SHARE_SLACK_BITS
    }

    /// The bits of an annihilating split's user share
    /// ([`crate::MasterSecret::split_annihilating`]), in every profile:
    /// `|n| − 1` (`x_{i1} < φ(n)/2 < 2^{|n|−1}`).
    pub const fn annihilating_user_share_bits(self, modulus_bits: u32) -> u32 {
        modulus_bits - 1
    }

    /// The bits of an annihilating split's server share, in every profile:
    /// `2·|n|` (`x_{i2} = 2n·y < 2n·φ(n)/2 < n² < 2^{2·|n|}`).
    pub const fn annihilating_server_share_bits(self, modulus_bits: u32) -> u32 {
        2 * modulus_bits
    }

    /// Upper bound on the bits of the encryption randomness `r` (and of a
    /// re-randomisation's `s`).
    pub const fn randomness_bits(self, modulus_bits: u32) -> u32 {
        match self {
            // r ≤ n/4.
            Profile::Full => modulus_bits - 2,
            Profile::Half => modulus_bits / 2,
            Profile::Short => 2 * Self::security_bits(modulus_bits),
        }
    }
}

impl fmt::Display for Profile {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}
