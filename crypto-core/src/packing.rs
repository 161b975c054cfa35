//! Packed RGB plaintexts and the fixed-point bound (the 3DCrypt paper's pipeline).

use crypto_bigint::Uint;

use crate::{Error, Result};

/// Fixed-point parameters of the rendering pipeline (the 3DCrypt paper's pipeline).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct FixedPoint {
    /// `q`: bits of each trilinear weight fraction; the eight corner weights
    /// sum to `2^{3q}`.
    pub weight_bits: u32,
    /// `f`: bits of the transmittance; `T` starts at `2^f`.
    pub transmittance_bits: u32,
    /// Most samples one ray may have.
    pub max_samples: u32,
}

impl FixedPoint {
    /// The paper-sized default: `q = 8`, `f = 16`, up to 65 536 samples per ray.
    pub const DEFAULT: Self = Self {
        weight_bits: 8,
        transmittance_bits: 16,
        max_samples: 1 << 16,
    };

    /// `M = 255·2^{3q}`: the largest interpolated opacity (and colour channel)
    /// of one sample.
    pub fn max_sample(&self) -> Result<u128> {
        let w = self
            .weight_bits
            .checked_mul(3)
            .filter(|b| *b < 100)
            .ok_or(Error::InvalidPacking("weight bits too large"))?;
        Ok(255u128 << w)
    }

    /// The largest value one colour slot can accumulate along a ray:
    /// `255·2^{3q}·(2^f + S)`.
    ///
    /// Why: colours are opacity-weighted (`C̃ = round(C·A/255) ≤ A`), and
    /// interpolation is linear, so each sample's channel is at most its
    /// opacity `A_s`. The composite is `Σ T_s·C_s ≤ Σ T_s·A_s`, and since
    /// `T_{s+1} = T_s − ⌊T_s·A_s/M⌋ > T_s − T_s·A_s/M − 1`, the sum
    /// `Σ T_s·A_s/M < Σ (T_s − T_{s+1} + 1) ≤ 2^f + S`. The bound therefore
    /// relies on the pipeline storing associated colours, which it does.
    pub fn max_slot_value(&self) -> Result<u128> {
        if self.transmittance_bits > 32 {
            return Err(Error::InvalidPacking("transmittance bits too large"));
        }
        let m = self.max_sample()?;
        let t = (1u128 << self.transmittance_bits) + u128::from(self.max_samples);
        m.checked_mul(t)
            .ok_or(Error::InvalidPacking("slot bound overflows 128 bits"))
    }
}

/// Packing of three 8-bit-derived channels into one plaintext:
/// `P = R + G·2^w + B·2^{2w}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Packing {
    slot_bits: u32,
}

impl Packing {
    /// Three channels.
    pub const SLOTS: usize = 3;

    /// A packing with slots of `slot_bits ∈ [8, 64]` bits.
    pub fn new(slot_bits: u32) -> Result<Self> {
        if !(8..=64).contains(&slot_bits) {
            return Err(Error::InvalidPacking(
                "slot width must be between 8 and 64 bits",
            ));
        }
        Ok(Self { slot_bits })
    }

    /// A packing for the pipeline: refuses parameters whose largest
    /// accumulated slot value does not fit a slot, or whose largest packed
    /// plaintext reaches `n` (`3w` must stay below `modulus_bits − 1`, so
    /// that every packed value is `< 2^{modulus_bits − 1} ≤ n`).
    pub fn for_pipeline(fixed: &FixedPoint, slot_bits: u32, modulus_bits: u32) -> Result<Self> {
        let p = Self::new(slot_bits)?;
        let bound = fixed.max_slot_value()?;
        if bound >> slot_bits != 0 {
            return Err(Error::InvalidPacking(
                "largest accumulated channel value does not fit the slot width",
            ));
        }
        if 3 * slot_bits >= modulus_bits.saturating_sub(1) {
            return Err(Error::InvalidPacking("packed plaintext could reach n"));
        }
        if fixed.max_sample()? >> modulus_bits.saturating_sub(1).min(127) != 0 {
            return Err(Error::InvalidPacking("opacity plaintext could reach n"));
        }
        Ok(p)
    }

    /// Slot width `w` in bits.
    pub fn slot_bits(&self) -> u32 {
        self.slot_bits
    }

    /// Largest value one slot holds: `2^w − 1`.
    pub fn slot_max(&self) -> u64 {
        if self.slot_bits == 64 {
            u64::MAX
        } else {
            (1u64 << self.slot_bits) - 1
        }
    }

    /// `R + G·2^w + B·2^{2w}`. Fails if a value exceeds its slot or the
    /// packed value does not fit `Uint<H>`.
    pub fn pack<const H: usize>(&self, rgb: [u64; 3]) -> Result<Uint<H>> {
        if 3 * self.slot_bits > Uint::<H>::BITS {
            return Err(Error::InvalidPacking(
                "packed value wider than the plaintext type",
            ));
        }
        let mut out = Uint::<H>::ZERO;
        for (i, v) in rgb.iter().enumerate() {
            if *v > self.slot_max() {
                return Err(Error::SlotOverflow);
            }
            let shift = self.slot_bits * u32::try_from(i).unwrap_or(0);
            out = out.wrapping_add(&Uint::<H>::from_u64(*v).shl_vartime(shift));
        }
        Ok(out)
    }

    /// Splits a packed plaintext into its three slots; fails if any bit
    /// above the third slot is set (a slot overflowed, or it is not a packed
    /// value).
    pub fn unpack<const H: usize>(&self, p: &Uint<H>) -> Result<[u64; 3]> {
        let used = 3 * self.slot_bits;
        if used > Uint::<H>::BITS {
            return Err(Error::InvalidPacking(
                "packed value wider than the plaintext type",
            ));
        }
        // The plaintext is secret: test the high bits in constant time (the
        // shift amount is public); only the error itself is observable.
        if used < Uint::<H>::BITS && bool::from(p.shr_vartime(used).is_nonzero()) {
            return Err(Error::SlotOverflow);
        }
        let mut out = [0u64; 3];
        for (i, slot) in out.iter_mut().enumerate() {
            let shift = self.slot_bits * u32::try_from(i).unwrap_or(0);
            *slot = p.shr_vartime(shift).as_words()[0] & self.slot_max();
        }
        Ok(out)
    }
}
