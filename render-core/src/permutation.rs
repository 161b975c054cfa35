//! The image user's ray permutation (the 3DCrypt paper's pipeline): ChaCha20-seeded
//! Fisher–Yates, so that the private cloud sees no pixel positions.

use rand_chacha::ChaCha20Rng;
use rand_core::{Rng, SeedableRng};
use zeroize::{Zeroize, ZeroizeOnDrop};

/// The 32-byte seed of a permutation, chosen fresh by the image user for
/// each request and never sent to the private cloud.
#[derive(Clone, PartialEq, Eq, Zeroize, ZeroizeOnDrop)]
pub struct PermutationSeed(pub [u8; 32]);

impl core::fmt::Debug for PermutationSeed {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("PermutationSeed(<redacted>)")
    }
}

impl PermutationSeed {
    /// A fresh seed from a cryptographic RNG.
    pub fn random<R: rand_core::CryptoRng + ?Sized>(rng: &mut R) -> Self {
        let mut s = [0u8; 32];
        rng.fill_bytes(&mut s);
        Self(s)
    }
}

/// A uniform integer in `[0, n)` by rejection (no modulo bias).
fn below(rng: &mut ChaCha20Rng, n: u64) -> u64 {
    let zone = u64::MAX - (u64::MAX % n);
    loop {
        let v = rng.next_u64();
        if v < zone {
            return v % n;
        }
    }
}

/// The permutation of `n` rays for `seed`: slot `j` of the permuted order
/// carries pixel `perm[j]`.
pub fn permutation(n: usize, seed: &PermutationSeed) -> Vec<u32> {
    let mut rng = ChaCha20Rng::from_seed(seed.0);
    let mut perm: Vec<u32> = (0..n as u32).collect();
    for i in (1..n).rev() {
        let j = below(&mut rng, i as u64 + 1) as usize;
        perm.swap(i, j);
    }
    perm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn is_a_permutation_and_depends_on_the_seed() {
        let a = permutation(1000, &PermutationSeed([1; 32]));
        let b = permutation(1000, &PermutationSeed([2; 32]));
        let mut s = a.clone();
        s.sort_unstable();
        assert_eq!(s, (0..1000).collect::<Vec<u32>>());
        assert_ne!(a, b);
        assert_eq!(a, permutation(1000, &PermutationSeed([1; 32])));
        assert_ne!(a, (0..1000).collect::<Vec<u32>>());
        assert_eq!(
            format!("{:?}", PermutationSeed([7; 32])),
            "PermutationSeed(<redacted>)"
        );
    }
}
