//! Variable-time products `Π e_i^{k_i}` for public exponents, and
//! [`Candidate`]s: values that are only range-checked until a whole batch is
//! confirmed to consist of units with one gcd.

use crypto_bigint::Uint;

use crate::{Element, Error, Factor, Params, Result, encoding, monty::RawMonty};

/// Bases that share one squaring chain (their tables live on the stack).
const BLOCK: usize = 32;
/// Bases per joint table: all `2^GROUP − 1` products of a group's subsets.
const GROUP: usize = 4;

/// A value read from untrusted bytes and checked to lie below `n²`, but not
/// yet known to be a unit: what rendering works on between reading records
/// or samples and one batched unit check ([`Params::confirm_units`]).
///
/// A product `Π c_i^{k_i}` is a unit exactly when every `c_i` with `k_i > 0`
/// is, so checking the product once replaces a check per input. Like
/// [`Element`], a candidate carries no tag of its parameters and is a public
/// value.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Candidate<const L: usize>(Uint<L>);

impl<const L: usize> core::fmt::Debug for Candidate<L> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "Candidate({:x})", self.0)
    }
}

impl<const L: usize> Candidate<L> {
    /// The value, in `[0, n²)`.
    pub fn as_uint(&self) -> &Uint<L> {
        &self.0
    }

    /// Writes the fixed-width little-endian encoding into `out`
    /// (exactly [`Element::BYTES`] long).
    pub fn write_bytes(&self, out: &mut [u8]) -> Result<()> {
        encoding::write_le(&self.0, out)
    }
}

impl<const L: usize> From<Element<L>> for Candidate<L> {
    fn from(e: Element<L>) -> Self {
        Self(e.0)
    }
}

/// A candidate from a value already known to be below `n²`.
pub(crate) fn candidate<const L: usize>(x: Uint<L>) -> Candidate<L> {
    Candidate(x)
}

/// What a product may take as a base.
pub(crate) trait Base<const L: usize> {
    fn value(&self) -> &Uint<L>;
}

impl<const L: usize> Base<L> for Element<L> {
    fn value(&self) -> &Uint<L> {
        &self.0
    }
}

impl<const L: usize> Base<L> for Candidate<L> {
    fn value(&self) -> &Uint<L> {
        &self.0
    }
}

/// Straus's simultaneous exponentiation with joint tables: the bases are
/// taken in groups of [`GROUP`], each group's products of subsets are
/// computed when first needed, and every bit of the largest exponent costs
/// one squaring (shared by all bases) and one product per group whose
/// exponents have that bit set. For 8 bases of 24-bit exponents that is
/// about 24 + 2·11 + 2·24·15/16 = 91 products, against 24 + 8·12 = 120 for
/// bit-by-bit interleaving; for a ray of 60 bases of 17-bit exponents about
/// 7 per base, as a bucket (Pippenger) method with 3-bit windows.
///
/// Returns the Montgomery representative of the product. With `raw` the
/// bases' values are taken as Montgomery representatives themselves (no
/// conversion; the product is then off by `R^{1−Σk}`, which the caller
/// folds into a factor: see [`crate::ProductFactor`]).
pub(crate) fn straus_joint<const L: usize, B: Base<L>>(
    mt: &RawMonty<'_, L>,
    terms: &[(B, u64)],
    raw: bool,
) -> Uint<L> {
    let mut acc: Option<Uint<L>> = None;
    for block in terms.chunks(BLOCK) {
        let top = block
            .iter()
            .map(|(_, k)| 64 - k.leading_zeros())
            .max()
            .unwrap_or(0);
        if top == 0 {
            continue;
        }
        let mut tables = [[Uint::<L>::ZERO; 1 << GROUP]; BLOCK / GROUP];
        let mut have = [0u32; BLOCK / GROUP];
        for ((table, have), group) in tables.iter_mut().zip(&mut have).zip(block.chunks(GROUP)) {
            for (i, (e, _)) in group.iter().enumerate() {
                table[1 << i] = if raw { *e.value() } else { mt.enter(e.value()) };
                *have |= 1 << (1 << i);
            }
        }
        let mut part: Option<Uint<L>> = None;
        for bit in (0..top).rev() {
            if let Some(p) = &mut part {
                *p = mt.square(p);
            }
            for ((table, have), group) in tables.iter_mut().zip(&mut have).zip(block.chunks(GROUP))
            {
                let mut idx = 0usize;
                for (i, (_, k)) in group.iter().enumerate() {
                    idx |= (((k >> bit) & 1) as usize) << i;
                }
                if idx == 0 {
                    continue;
                }
                let entry = table_entry(mt, table, have, idx);
                part = Some(match &part {
                    None => entry,
                    Some(p) => mt.mul(p, &entry),
                });
            }
        }
        if let Some(p) = part {
            acc = Some(match &acc {
                None => p,
                Some(a) => mt.mul(a, &p),
            });
        }
    }
    acc.unwrap_or_else(|| mt.one())
}

/// The product of the group's bases selected by `idx`, computed (and kept)
/// on first use from the entry without its lowest base.
fn table_entry<const L: usize>(
    mt: &RawMonty<'_, L>,
    table: &mut [Uint<L>; 1 << GROUP],
    have: &mut u32,
    idx: usize,
) -> Uint<L> {
    if *have & (1 << idx) == 0 {
        let low = idx & idx.wrapping_neg();
        let rest = table_entry(mt, table, have, idx & !low);
        table[idx] = mt.mul(&rest, &table[low]);
        *have |= 1 << idx;
    }
    table[idx]
}

impl<const H: usize, const L: usize> Params<H, L> {
    pub(crate) fn raw_monty(&self) -> RawMonty<'_, L> {
        RawMonty::new(self.monty_sq())
    }

    /// `Π e_i^{k_i}` by simultaneous exponentiation with joint tables of
    /// four bases (see the module's source for the cost): one squaring per
    /// bit of the largest exponent, shared by all bases.
    ///
    /// **Variable-time in the exponents** (their bits decide which products
    /// are taken): use it only with exponents the caller may reveal, such as
    /// the public cloud's interpolation weights or the private cloud's
    /// compositing weights, which those parties know anyway. The bases may
    /// be secret-derived. An empty product is `1`.
    pub fn multi_pow_vartime(&self, terms: &[(Element<L>, u64)]) -> Element<L> {
        let mt = self.raw_monty();
        Element(mt.leave(&straus_joint(&mt, terms, false)))
    }

    /// [`Params::multi_pow_vartime`] on candidates: the product is a unit
    /// exactly when every base with a non-zero exponent is one, which
    /// [`Params::confirm_units`] checks later for many products at once.
    ///
    /// **Variable-time in the exponents**, as [`Params::multi_pow_vartime`].
    pub fn multi_pow_candidates_vartime(&self, terms: &[(Candidate<L>, u64)]) -> Candidate<L> {
        let mt = self.raw_monty();
        Candidate(mt.leave(&straus_joint(&mt, terms, false)))
    }

    /// Reads a candidate from exactly [`Element::BYTES`] little-endian bytes,
    /// checking only that it is below `n²`.
    pub fn candidate_from_bytes(&self, bytes: &[u8]) -> Result<Candidate<L>> {
        let x: Uint<L> = encoding::read_le(bytes)?;
        if x >= *self.n_squared() {
            return Err(Error::ElementOutOfRange);
        }
        Ok(Candidate(x))
    }

    /// Checks that every candidate is a unit (non-zero and prime to `n`):
    /// one reduction and one product modulo `n` per candidate and one gcd
    /// in all (see
    /// [`Params::validate_batch`]), then returns them as elements.
    ///
    /// Variable-time: candidates are public.
    pub fn confirm_units<const N: usize>(&self, cs: &[Candidate<L>; N]) -> Result<[Element<L>; N]> {
        self.validate_batch(&cs.map(|c| c.0))?;
        Ok(cs.map(|c| Element(c.0)))
    }

    /// [`Params::confirm_units`] for a slice; returns nothing but the verdict.
    pub fn confirm_units_slice(&self, cs: &[Candidate<L>]) -> Result<()> {
        let mut acc = crate::element::UnitCheck::new(self);
        for c in cs {
            if c.0.is_zero_vartime() {
                return Err(Error::ElementOutOfRange);
            }
            acc.push(&c.0);
        }
        acc.finish(cs.iter().map(|c| c.0))
    }

    /// Decryption with a precomputed factor of a candidate `e2`: no unit
    /// check is needed first, because a non-unit can never pass the final
    /// `≡ 1 (mod n)` check (the result is the same opaque
    /// [`Error::Decryption`]).
    pub fn decrypt_candidate_with_factor(
        &self,
        e2: &Candidate<L>,
        factor: &Factor<L>,
    ) -> Result<Uint<H>> {
        self.l_function(&factor.apply_raw(&self.raw_monty(), &e2.0))
    }
}
