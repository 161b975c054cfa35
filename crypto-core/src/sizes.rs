//! The supported key sizes, as type aliases.

macro_rules! size_module {
    ($m:ident, $bits:literal, $h:literal, $l:literal, $w:literal) => {
        #[doc = concat!("Types for a ", stringify!($bits), "-bit `n` (`n²` of ", stringify!($l), " limbs, key shares of ", stringify!($w), ").")]
        pub mod $m {
            /// Limbs of `n`.
            pub const H: usize = $h;
            /// Limbs of `n²`.
            pub const L: usize = $l;
            /// Limbs of a key share.
            pub const W: usize = $w;
            /// Bits of `n`.
            pub const MODULUS_BITS: u32 = $bits;
            /// Plaintexts `D ∈ Z_n`.
            pub type Plaintext = crate::crypto_bigint::Uint<H>;
            /// Public parameters.
            pub type Params = crate::Params<H, L>;
            /// Both instances' parameters.
            pub type ParamsBundle = crate::ParamsBundle<H, L>;
            /// A ciphertext.
            pub type Ciphertext = crate::Ciphertext<L>;
            /// An unvalidated ciphertext.
            pub type RawCiphertext = crate::RawCiphertext<L>;
            /// One element of `Z*_{n²}`.
            pub type Element = crate::Element<L>;
            /// A precomputed secret multiplier.
            pub type Factor = crate::Factor<L>;
            /// The KMA's master secret.
            pub type MasterSecret = crate::MasterSecret<L>;
            /// Both master secrets.
            pub type MasterSecretBundle = crate::MasterSecretBundle<L>;
            /// A user-side key.
            pub type UserKey = crate::UserKey<W>;
            /// Both user-side keys of a user.
            pub type UserKeyBundle = crate::UserKeyBundle<W>;
            /// A server-side key.
            pub type ServerKey = crate::ServerKey<W>;
            /// Both server-side keys of a user.
            pub type ServerKeyBundle = crate::ServerKeyBundle<W>;
            /// The public cloud's key store.
            #[cfg(feature = "alloc")]
            pub type KeyStore = crate::KeyStore<W>;
            /// Shared-randomness encryption.
            pub type SharedEncryptor<'a> = crate::SharedEncryptor<'a, H, L>;
        }
    };
}

size_module!(n1024, 1024, 16, 32, 34);
size_module!(n2048, 2048, 32, 64, 66);
size_module!(n3072, 3072, 48, 96, 98);

/// A key size chosen at run time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[non_exhaustive]
pub enum KeySize {
    /// 1024-bit `n`: the paper's size.
    N1024,
    /// 2048-bit `n`: the default for new keys.
    N2048,
    /// 3072-bit `n`.
    N3072,
}

impl KeySize {
    /// Bits of `n`.
    pub const fn modulus_bits(self) -> u32 {
        match self {
            KeySize::N1024 => 1024,
            KeySize::N2048 => 2048,
            KeySize::N3072 => 3072,
        }
    }

    /// The size with `bits`-bit `n`, if supported.
    pub const fn from_modulus_bits(bits: u32) -> Option<Self> {
        match bits {
            1024 => Some(KeySize::N1024),
            2048 => Some(KeySize::N2048),
            3072 => Some(KeySize::N3072),
            _ => None,
        }
    }

    /// Bytes of one element of `Z_{n²}`.
    pub const fn element_bytes(self) -> usize {
        (self.modulus_bits() / 4) as usize
    }
}
