//! Cameras, views and rays (glam, double precision).

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// How rays leave the camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Projection {
    /// Rays from the eye through each pixel; vertical field of view in degrees.
    Perspective {
        /// Vertical field of view, in degrees, in `(0, 180)`.
        fov_y_degrees: f64,
    },
    /// Parallel rays; height of the view in world units.
    Orthographic {
        /// Height of the image plane in world units.
        height: f64,
    },
}

/// A look-at camera in world coordinates (the volume is centred at the
/// origin, world units are the volume's spacing units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Eye position.
    pub eye: [f64; 3],
    /// Point looked at.
    pub target: [f64; 3],
    /// Up direction (need not be orthogonal to the view direction).
    pub up: [f64; 3],
    /// Projection.
    pub projection: Projection,
}

/// What the image user asks for: camera, image size, sampling step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct View {
    /// The camera.
    pub camera: Camera,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Distance between samples along a ray, in voxel units.
    pub step: f64,
}

/// Largest image side accepted.
pub const MAX_IMAGE_SIDE: u32 = 8192;

impl Camera {
    /// A camera orbiting the volume centre: `azimuth` around the volume's y
    /// axis and `elevation` above its equator (degrees), at `distance`
    /// times the volume's diagonal `extent` from the centre, with y up.
    pub fn orbit(
        extent: [f64; 3],
        azimuth: f64,
        elevation: f64,
        distance: f64,
        projection: Projection,
    ) -> Self {
        let diag = DVec3::from(extent).length().max(1e-9);
        let (az, el) = (azimuth.to_radians(), elevation.to_radians());
        let (saz, caz, sel, cel) = (libm::sin(az), libm::cos(az), libm::sin(el), libm::cos(el));
        let dir = DVec3::new(cel * saz, sel, -cel * caz);
        Self {
            eye: (dir * diag * distance).to_array(),
            target: [0.0; 3],
            up: [0.0, 1.0, 0.0],
            projection,
        }
    }

    /// Forward, right and up unit vectors.
    fn basis(&self) -> Option<(DVec3, DVec3, DVec3)> {
        let f = (DVec3::from(self.target) - DVec3::from(self.eye)).try_normalize()?;
        let r = f.cross(DVec3::from(self.up)).try_normalize()?;
        let u = r.cross(f);
        Some((f, r, u))
    }
}

impl View {
    /// Checks every value a hostile request could abuse.
    pub fn validate(&self) -> Result<()> {
        if self.width == 0
            || self.height == 0
            || self.width > MAX_IMAGE_SIDE
            || self.height > MAX_IMAGE_SIDE
        {
            return Err(Error::InvalidView(
                "image sides must be between 1 and 8192 pixels",
            ));
        }
        if !(self.step.is_finite() && self.step >= 0.01 && self.step <= 1000.0) {
            return Err(Error::InvalidView(
                "step must be between 0.01 and 1000 voxels",
            ));
        }
        let c = &self.camera;
        if c.eye
            .iter()
            .chain(&c.target)
            .chain(&c.up)
            .any(|v| !v.is_finite() || v.abs() > 1e9)
        {
            return Err(Error::InvalidView("camera vectors must be finite"));
        }
        if c.basis().is_none() {
            return Err(Error::InvalidView(
                "eye equals target, or up is parallel to the view direction",
            ));
        }
        match c.projection {
            Projection::Perspective { fov_y_degrees }
                if !(fov_y_degrees > 0.1 && fov_y_degrees < 179.0) =>
            {
                Err(Error::InvalidView(
                    "field of view must be between 0.1 and 179 degrees",
                ))
            }
            Projection::Orthographic { height }
                if !(height.is_finite() && height > 0.0 && height < 1e9) =>
            {
                Err(Error::InvalidView("orthographic height must be positive"))
            }
            _ => Ok(()),
        }
    }

    /// Pixels in the image.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The ray through the centre of pixel `(px, py)` (row 0 at the top):
    /// origin and unit direction, in world coordinates. `None` only for an
    /// invalid view.
    pub fn ray(&self, px: u32, py: u32) -> Option<(DVec3, DVec3)> {
        let (f, r, u) = self.camera.basis()?;
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        let sx = (2.0 * (f64::from(px) + 0.5) / w - 1.0) * (w / h);
        let sy = 1.0 - 2.0 * (f64::from(py) + 0.5) / h;
        let eye = DVec3::from(self.camera.eye);
        Some(match self.camera.projection {
            Projection::Perspective { fov_y_degrees } => {
                let k = (fov_y_degrees.to_radians() / 2.0).tan();
                (eye, (f + r * (sx * k) + u * (sy * k)).normalize())
            }
            Projection::Orthographic { height } => {
                let half = height / 2.0;
                (eye + r * (sx * half) + u * (sy * half), f)
            }
        })
    }
}
