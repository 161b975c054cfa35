//! The work a party accepts from one request or partial render.

use crate::{Error, Result, error::Work};

/// Bounds on one render: checked by the public cloud before it renders a
/// request and by the private cloud before it composites a partial render,
/// so that a request or message cannot make either run away (`8192²` rays
/// on a `16³` volume) or allocate an image its input did not justify.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderLimits {
    /// Most pixels (rays) of one render.
    pub max_pixels: u64,
    /// Most samples of one render, all rays together.
    pub max_samples: u64,
}

impl RenderLimits {
    /// 2048² pixels and 2²⁶ samples (about 20 times the paper's 256² view
    /// of a 256³ volume, 3.4 M samples).
    pub const DEFAULT: Self = Self {
        max_pixels: 2048 * 2048,
        max_samples: 1 << 26,
    };

    /// Refuses more pixels than the limit.
    pub fn check_pixels(&self, pixels: u64) -> Result<()> {
        if pixels > self.max_pixels {
            return Err(Error::TooMuchWork {
                what: Work::Pixels,
                asked: pixels,
                limit: self.max_pixels,
            });
        }
        Ok(())
    }

    /// Refuses more samples than the limit.
    pub fn check_samples(&self, samples: u64) -> Result<()> {
        if samples > self.max_samples {
            return Err(Error::TooMuchWork {
                what: Work::Samples,
                asked: samples,
                limit: self.max_samples,
            });
        }
        Ok(())
    }
}

impl Default for RenderLimits {
    fn default() -> Self {
        Self::DEFAULT
    }
}
