//! Typed access: header params and voxel records as validated crypt3d-core
//! values, for one key size at a time.

use crypt3d_core::{Ciphertext, Element, Fingerprint, Instance, Params, ParamsBundle};

use crate::{Error, Header, Layout, Location, Result, VolumeView};

/// The ciphertexts of one voxel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VoxelCiphertexts<const L: usize> {
    /// Shared-e1 layout: the per-voxel `e2` of each instance.
    Shared {
        /// Colour `e2`.
        colour: Element<L>,
        /// Opacity `e2`.
        opacity: Element<L>,
    },
    /// Per-voxel-e1 layout: a full ciphertext per instance.
    PerVoxel {
        /// Colour ciphertext.
        colour: Ciphertext<L>,
        /// Opacity ciphertext.
        opacity: Ciphertext<L>,
    },
}

impl<const L: usize> VoxelCiphertexts<L> {
    /// The layout this record belongs to.
    pub fn layout(&self) -> Layout {
        match self {
            VoxelCiphertexts::Shared { .. } => Layout::SharedE1,
            VoxelCiphertexts::PerVoxel { .. } => Layout::PerVoxelE1,
        }
    }

    /// Writes the record bytes (`e2_C ‖ e2_A`, or `e1_C ‖ e2_C ‖ e1_A ‖ e2_A`).
    pub fn write_record(&self, out: &mut [u8]) -> Result<()> {
        let eb = Element::<L>::BYTES;
        let parts: &[&Element<L>] = match self {
            VoxelCiphertexts::Shared { colour, opacity } => &[colour, opacity],
            VoxelCiphertexts::PerVoxel { colour, opacity } => {
                &[&colour.e1, &colour.e2, &opacity.e1, &opacity.e2]
            }
        };
        if out.len() != parts.len() * eb {
            return Err(Error::RecordSize {
                expected: parts.len() * eb,
                found: out.len(),
            });
        }
        for (e, chunk) in parts.iter().zip(out.chunks_exact_mut(eb)) {
            e.write_bytes(chunk).map_err(|source| Error::Crypto {
                at: Location::Header("record"),
                source,
            })?;
        }
        Ok(())
    }
}

fn instance_name(i: Instance) -> &'static str {
    match i {
        Instance::Colour => "colour",
        Instance::Opacity => "opacity",
    }
}

impl Header {
    fn check_modulus<const H: usize, const L: usize>(&self) -> Result<()> {
        let expected_bits = Params::<H, L>::MODULUS_BITS;
        if self.modulus_bits != expected_bits {
            return Err(Error::ModulusMismatch {
                file_bits: self.modulus_bits,
                expected_bits,
            });
        }
        Ok(())
    }

    /// The stored public params of both instances, validated.
    pub fn params_bundle<const H: usize, const L: usize>(&self) -> Result<ParamsBundle<H, L>> {
        self.check_modulus::<H, L>()?;
        let p = |i: usize, field| {
            Params::<H, L>::from_bytes(&self.params[i]).map_err(|source| Error::Crypto {
                at: Location::Header(field),
                source,
            })
        };
        Ok(ParamsBundle {
            colour: p(0, "params.colour")?,
            opacity: p(1, "params.opacity")?,
        })
    }

    /// Fingerprints of the stored params (colour, opacity).
    pub fn fingerprints<const H: usize, const L: usize>(&self) -> Result<[Fingerprint; 2]> {
        let pb = self.params_bundle::<H, L>()?;
        Ok([pb.colour.fingerprint(), pb.opacity.fingerprint()])
    }

    /// Checks that keys with these fingerprints (colour, opacity) belong to
    /// this volume's params: "wrong key for this volume" before any work.
    pub fn check_keys<const H: usize, const L: usize>(
        &self,
        params: &ParamsBundle<H, L>,
        keys: [Fingerprint; 2],
    ) -> Result<()> {
        for (inst, fp) in Instance::ALL.into_iter().zip(keys) {
            if params.get(inst).fingerprint() != fp {
                return Err(Error::KeyMismatch {
                    instance: instance_name(inst),
                });
            }
        }
        Ok(())
    }

    /// Checks that keys of `profile` may be used with this volume: the
    /// profile it was encrypted under.
    pub fn check_profile(&self, profile: crypt3d_core::Profile) -> Result<()> {
        if profile != self.profile {
            return Err(Error::Crypto {
                at: Location::Header("profile"),
                source: crypt3d_core::Error::ProfileMismatch {
                    expected: self.profile,
                    found: profile,
                },
            });
        }
        Ok(())
    }

    /// The validated shared `e1` of both instances (shared-e1 files only).
    pub fn shared_e1<const H: usize, const L: usize>(
        &self,
        params: &ParamsBundle<H, L>,
    ) -> Result<[Element<L>; 2]> {
        let e1 = self.shared_e1.as_ref().ok_or(Error::WrongKind {
            expected: Layout::SharedE1.name(),
            found: self.layout.name(),
        })?;
        let el = |i: usize, inst, field| {
            params
                .get(inst)
                .element_from_bytes(&e1[i])
                .map_err(|source| Error::Crypto {
                    at: Location::Header(field),
                    source,
                })
        };
        Ok([
            el(0, Instance::Colour, "shared_e1.colour")?,
            el(1, Instance::Opacity, "shared_e1.opacity")?,
        ])
    }

    /// A header for an encrypted volume: params and (for the shared layout)
    /// `e1`s taken from crypt3d-core values, encrypted under keys of
    /// `profile`. `chunk_voxels` defaults to 4096.
    #[allow(clippy::too_many_arguments)]
    pub fn for_volume<const H: usize, const L: usize>(
        dims: [u32; 3],
        spacing: [f32; 3],
        stage: crate::Stage,
        owner: &str,
        params: &ParamsBundle<H, L>,
        shared_e1: Option<[Element<L>; 2]>,
        fixed: &crypt3d_core::FixedPoint,
        packing: &crypt3d_core::Packing,
        profile: crypt3d_core::Profile,
    ) -> Result<Self> {
        let small = |v: u32, field| {
            u8::try_from(v).map_err(|_| Error::InvalidField {
                field,
                reason: "does not fit a byte",
            })
        };
        let header = Header {
            dims,
            spacing,
            layout: if shared_e1.is_some() {
                Layout::SharedE1
            } else {
                Layout::PerVoxelE1
            },
            stage,
            owner: owner.into(),
            modulus_bits: Params::<H, L>::MODULUS_BITS,
            weight_bits: small(fixed.weight_bits, "weight_bits")?,
            transmittance_bits: small(fixed.transmittance_bits, "transmittance_bits")?,
            slot_bits: small(packing.slot_bits(), "slot_bits")?,
            profile,
            max_samples: fixed.max_samples,
            chunk_voxels: 4096,
            params: [params.colour.to_bytes(), params.opacity.to_bytes()],
            shared_e1: shared_e1.map(|e| [e[0].to_bytes(), e[1].to_bytes()]),
            metadata: Vec::new(),
        };
        header.validate()?;
        Ok(header)
    }

    /// The fixed-point parameters stored in the header.
    pub fn fixed_point(&self) -> crypt3d_core::FixedPoint {
        crypt3d_core::FixedPoint {
            weight_bits: u32::from(self.weight_bits),
            transmittance_bits: u32::from(self.transmittance_bits),
            max_samples: self.max_samples,
        }
    }
}

impl VolumeView<'_> {
    /// The ciphertexts of voxel `index`, each validated against `params`
    /// (which should come from [`Header::params_bundle`]).
    pub fn voxel<const H: usize, const L: usize>(
        &self,
        params: &ParamsBundle<H, L>,
        index: u64,
    ) -> Result<VoxelCiphertexts<L>> {
        self.header().check_modulus::<H, L>()?;
        decode_record(self.header().layout, params, self.record(index)?, index)
    }
}

/// Decodes and validates one record of the given layout.
pub fn decode_record<const H: usize, const L: usize>(
    layout: Layout,
    params: &ParamsBundle<H, L>,
    record: &[u8],
    index: u64,
) -> Result<VoxelCiphertexts<L>> {
    let eb = Element::<L>::BYTES;
    let expected = layout.elements_per_record() * eb;
    if record.len() != expected {
        return Err(Error::RecordSize {
            expected,
            found: record.len(),
        });
    }
    let el = |k: usize, inst| {
        params
            .get(inst)
            .element_from_bytes(&record[k * eb..(k + 1) * eb])
            .map_err(|source| Error::Crypto {
                at: Location::Voxel(index),
                source,
            })
    };
    Ok(match layout {
        Layout::SharedE1 => VoxelCiphertexts::Shared {
            colour: el(0, Instance::Colour)?,
            opacity: el(1, Instance::Opacity)?,
        },
        Layout::PerVoxelE1 => VoxelCiphertexts::PerVoxel {
            colour: Ciphertext::new(el(0, Instance::Colour)?, el(1, Instance::Colour)?),
            opacity: Ciphertext::new(el(2, Instance::Opacity)?, el(3, Instance::Opacity)?),
        },
    })
}

/// Decodes and validates consecutive records of the given layout (a chunk's
/// worth, say) with one batched unit check per instance: much cheaper than
/// [`decode_record`] per record. On failure the records are decoded one by
/// one so that the error names the first bad voxel.
pub fn decode_records<const H: usize, const L: usize>(
    layout: Layout,
    params: &ParamsBundle<H, L>,
    data: &[u8],
    first_index: u64,
) -> Result<Vec<VoxelCiphertexts<L>>> {
    let eb = Element::<L>::BYTES;
    let per = layout.elements_per_record();
    let rb = per * eb;
    if !data.len().is_multiple_of(rb) {
        return Err(Error::RecordSize {
            expected: rb,
            found: data.len() % rb,
        });
    }
    let half = per / 2;
    let mut colour: Vec<&[u8]> = Vec::with_capacity(data.len() / rb * half);
    let mut opacity: Vec<&[u8]> = Vec::with_capacity(data.len() / rb * half);
    for rec in data.chunks_exact(rb) {
        for (k, e) in rec.chunks_exact(eb).enumerate() {
            if k < half {
                colour.push(e)
            } else {
                opacity.push(e)
            }
        }
    }
    let (c, o) = match (
        params.colour.elements_from_bytes_many(&colour),
        params.opacity.elements_from_bytes_many(&opacity),
    ) {
        (Ok(c), Ok(o)) => (c, o),
        _ => {
            // Find and report the first bad record precisely.
            for (j, rec) in data.chunks_exact(rb).enumerate() {
                decode_record(layout, params, rec, first_index + j as u64)?;
            }
            return Err(Error::Crypto {
                at: Location::Voxel(first_index),
                source: crypt3d_core::Error::ElementNotUnit,
            });
        }
    };
    Ok(match layout {
        Layout::SharedE1 => c
            .into_iter()
            .zip(o)
            .map(|(colour, opacity)| VoxelCiphertexts::Shared { colour, opacity })
            .collect(),
        Layout::PerVoxelE1 => c
            .chunks_exact(2)
            .zip(o.chunks_exact(2))
            .map(|(c, o)| VoxelCiphertexts::PerVoxel {
                colour: Ciphertext::new(c[0], c[1]),
                opacity: Ciphertext::new(o[0], o[1]),
            })
            .collect(),
    })
}
