//! Scalar volumes as read from CT/MRI files.

use crate::{Error, Orientation, Result};

/// Voxel values of one of the supported scalar types, x fastest.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum ScalarData {
    /// Unsigned 8-bit.
    U8(Vec<u8>),
    /// Unsigned 16-bit.
    U16(Vec<u16>),
    /// Signed 16-bit (CT Hounsfield units, for instance).
    I16(Vec<i16>),
    /// 32-bit float.
    F32(Vec<f32>),
}

impl ScalarData {
    /// Number of values.
    pub fn len(&self) -> usize {
        match self {
            ScalarData::U8(v) => v.len(),
            ScalarData::U16(v) => v.len(),
            ScalarData::I16(v) => v.len(),
            ScalarData::F32(v) => v.len(),
        }
    }

    /// Whether there are no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Value `i` as `f32` (NaN for an out-of-range index).
    pub fn get(&self, i: usize) -> f32 {
        match self {
            ScalarData::U8(v) => v.get(i).map_or(f32::NAN, |x| f32::from(*x)),
            ScalarData::U16(v) => v.get(i).map_or(f32::NAN, |x| f32::from(*x)),
            ScalarData::I16(v) => v.get(i).map_or(f32::NAN, |x| f32::from(*x)),
            ScalarData::F32(v) => v.get(i).copied().unwrap_or(f32::NAN),
        }
    }

    /// The type's name.
    pub fn type_name(&self) -> &'static str {
        match self {
            ScalarData::U8(_) => "u8",
            ScalarData::U16(_) => "u16",
            ScalarData::I16(_) => "i16",
            ScalarData::F32(_) => "f32",
        }
    }
}

/// A scalar volume with voxel spacing and patient orientation.
#[derive(Debug, Clone, PartialEq)]
pub struct ScalarVolume {
    dims: [usize; 3],
    spacing: [f32; 3],
    orientation: Option<Orientation>,
    data: ScalarData,
}

impl ScalarVolume {
    /// A volume of `dims` (x fastest) with physical `spacing` per axis.
    pub fn new(dims: [usize; 3], spacing: [f32; 3], data: ScalarData) -> Result<Self> {
        if dims.contains(&0) {
            return Err(Error::InvalidVolume("a dimension is zero".into()));
        }
        let n = dims[0]
            .checked_mul(dims[1])
            .and_then(|v| v.checked_mul(dims[2]))
            .ok_or_else(|| Error::InvalidVolume("dimensions overflow".into()))?;
        if n != data.len() {
            return Err(Error::InvalidVolume(format!(
                "{}x{}x{} needs {n} values, found {}",
                dims[0],
                dims[1],
                dims[2],
                data.len()
            )));
        }
        if !spacing.iter().all(|s| s.is_finite() && *s > 0.0) {
            return Err(Error::InvalidVolume(
                "spacing must be finite and positive".into(),
            ));
        }
        if let ScalarData::F32(v) = &data
            && v.iter().any(|x| !x.is_finite())
        {
            return Err(Error::InvalidVolume("non-finite f32 voxel value".into()));
        }
        Ok(Self {
            dims,
            spacing,
            orientation: None,
            data,
        })
    }

    /// The same volume with its index axes pointing along `orientation` in
    /// patient space (as its file says).
    pub fn with_orientation(mut self, orientation: Orientation) -> Self {
        self.orientation = Some(orientation);
        self
    }

    /// The orientation its file gave, if it gave one.
    pub fn orientation(&self) -> Option<Orientation> {
        self.orientation
    }

    /// For generators whose output is valid by construction.
    pub(crate) fn from_parts_unchecked(
        dims: [usize; 3],
        spacing: [f32; 3],
        data: ScalarData,
    ) -> Self {
        debug_assert_eq!(dims[0] * dims[1] * dims[2], data.len());
        Self {
            dims,
            spacing,
            orientation: None,
            data,
        }
    }

    /// Voxels along x, y, z.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// Voxel spacing along x, y, z.
    pub fn spacing(&self) -> [f32; 3] {
        self.spacing
    }

    /// The values.
    pub fn data(&self) -> &ScalarData {
        &self.data
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// Whether the volume has no voxels (never, once constructed).
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Linear index of `(x, y, z)`.
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        x + self.dims[0] * (y + self.dims[1] * z)
    }

    /// Value at `(x, y, z)` with coordinates clamped into the volume.
    pub fn get_clamped(&self, x: isize, y: isize, z: isize) -> f32 {
        let c = |v: isize, d: usize| v.clamp(0, d as isize - 1) as usize;
        self.data
            .get(self.index(c(x, self.dims[0]), c(y, self.dims[1]), c(z, self.dims[2])))
    }

    /// Smallest and largest value.
    pub fn value_range(&self) -> (f32, f32) {
        (0..self.len()).fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), i| {
            let v = self.data.get(i);
            (lo.min(v), hi.max(v))
        })
    }
}
