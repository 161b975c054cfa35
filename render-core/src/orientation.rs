//! Patient orientation: where a volume's index axes point in the body, and
//! the named views (`anterior`, `left`, …) defined from it.
//!
//! World coordinates are patient coordinates in the DICOM convention, LPS:
//! `+x` towards the patient's **l**eft, `+y` **p**osterior (towards the
//! back), `+z` **s**uperior (towards the head). A voxel at index `i` (a
//! vector of three indices) sits at `world = D · ((i − (d − 1)/2) ∘ s)`:
//! `D`'s columns are the unit directions of the index axes, `s` the
//! spacing, `∘` the per-axis product, so the volume's centre is the world
//! origin and anisotropic voxels keep their physical size.

use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

use crate::{Camera, Error, Projection, Result};

/// The directions of a volume's three index axes in patient space (LPS),
/// orthonormal. The identity (x → left, y → posterior, z → superior) is what
/// a volume without orientation information is assumed to have.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Orientation {
    /// `axes[a]`: the unit LPS direction in which index `a` increases.
    axes: [[f64; 3]; 3],
}

impl Default for Orientation {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// Largest |cosine| between two index axes accepted as "orthogonal"
/// (about 0.6°): sheared grids (gantry tilt) are refused, not silently
/// straightened.
const MAX_SHEAR_COSINE: f64 = 0.01;

impl Orientation {
    /// x → left, y → posterior, z → superior.
    pub const IDENTITY: Self = Self {
        axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    };

    /// From three index-axis directions in LPS (any non-zero lengths):
    /// normalised, checked to be orthogonal within about 0.6°, then made
    /// exactly orthonormal (Gram–Schmidt, keeping each axis's sense, so a
    /// mirrored storage order stays mirrored).
    pub fn from_axes(axes: [[f64; 3]; 3]) -> Result<Self> {
        let v = axes.map(DVec3::from);
        if v.iter().any(|a| !a.is_finite()) {
            return Err(Error::InvalidVolume(
                "orientation axes must be finite".into(),
            ));
        }
        let Some(n) = v
            .iter()
            .map(|a| a.try_normalize())
            .collect::<Option<Vec<_>>>()
        else {
            return Err(Error::InvalidVolume(
                "an orientation axis has zero length".into(),
            ));
        };
        for (i, j) in [(0, 1), (0, 2), (1, 2)] {
            if n[i].dot(n[j]).abs() > MAX_SHEAR_COSINE {
                return Err(Error::InvalidVolume(format!(
                    "index axes {i} and {j} are not orthogonal (cosine {:.3}): sheared \
                     (gantry-tilted) grids are not supported; resample the volume first",
                    n[i].dot(n[j])
                )));
            }
        }
        let x = n[0];
        let y = (n[1] - x * x.dot(n[1])).normalize();
        let z0 = x.cross(y);
        // Keep z's own sense (a left-handed storage order stays so).
        let z = if z0.dot(n[2]) >= 0.0 { z0 } else { -z0 };
        Ok(Self {
            axes: [x.to_array(), y.to_array(), z.to_array()],
        })
    }

    /// The unit LPS direction of each index axis.
    pub fn axes(&self) -> [[f64; 3]; 3] {
        self.axes
    }

    /// Whether this is the identity (index axes along L, P, S).
    pub fn is_identity(&self) -> bool {
        *self == Self::IDENTITY
    }

    /// A vector in the index-aligned frame (x, y, z along the index axes,
    /// physical units) expressed in patient space: `D · v`.
    pub fn to_patient(&self, v: DVec3) -> DVec3 {
        self.matrix() * v
    }

    /// A patient-space vector expressed in the index-aligned frame: `Dᵀ · v`
    /// (exact for the identity: every product is by 1 or 0).
    pub fn to_index_frame(&self, v: DVec3) -> DVec3 {
        let [a, b, c] = self.axes.map(DVec3::from);
        DVec3::new(a.dot(v), b.dot(v), c.dot(v))
    }

    fn matrix(&self) -> DMat3 {
        let [a, b, c] = self.axes.map(DVec3::from);
        DMat3::from_cols(a, b, c)
    }

    /// The three-letter code of the nearest patient directions of the index
    /// axes, e.g. `LPS` (the identity) or `RAS` (x → right, y → anterior,
    /// z → superior).
    pub fn code(&self) -> String {
        self.axes
            .iter()
            .map(|a| {
                let (k, v) = a
                    .iter()
                    .enumerate()
                    .max_by(|x, y| x.1.abs().total_cmp(&y.1.abs()))
                    .unwrap_or((0, &1.0));
                let pos = *v >= 0.0;
                match (k, pos) {
                    (0, true) => 'L',
                    (0, false) => 'R',
                    (1, true) => 'P',
                    (1, false) => 'A',
                    (_, true) => 'S',
                    (_, false) => 'I',
                }
            })
            .collect()
    }

    /// From a three-letter code such as `LPS`, `RAS` or `LIP`: letter `a`
    /// names the patient side index `a` increases towards (L/R, P/A,
    /// S/I), each pair used once.
    pub fn from_code(code: &str) -> Result<Self> {
        let bad = || {
            Error::InvalidVolume(format!(
                "orientation code {code:?} is not three letters naming L/R, A/P and S/I once each"
            ))
        };
        let mut axes = [[0.0; 3]; 3];
        let mut seen = [false; 3];
        let letters: Vec<char> = code.chars().map(|c| c.to_ascii_uppercase()).collect();
        if letters.len() != 3 {
            return Err(bad());
        }
        for (a, c) in letters.iter().enumerate() {
            let (k, sign) = match c {
                'L' => (0, 1.0),
                'R' => (0, -1.0),
                'P' => (1, 1.0),
                'A' => (1, -1.0),
                'S' => (2, 1.0),
                'I' => (2, -1.0),
                _ => return Err(bad()),
            };
            if seen[k] {
                return Err(bad());
            }
            seen[k] = true;
            axes[a][k] = sign;
        }
        Self::from_axes(axes)
    }

    /// A catalogue's orientation text, leniently: the identity when absent
    /// or unreadable (a catalogue is informative; the public cloud renders
    /// with the stored file's own header, which is checked).
    pub fn from_text_or_identity(text: Option<&str>) -> Self {
        text.and_then(|t| Self::from_text(t).ok())
            .unwrap_or_default()
    }

    /// The text form kept in volume metadata (key `orientation`): the nine
    /// components `x_L x_P x_S y_L y_P y_S z_L z_P z_S`, shortest
    /// round-trip decimal.
    pub fn to_text(&self) -> String {
        self.axes
            .iter()
            .flatten()
            // `+ 0.0` writes −0 as 0.
            .map(|v| format!("{:?}", v + 0.0))
            .collect::<Vec<_>>()
            .join(" ")
    }

    /// Parses [`Orientation::to_text`]'s form (nine numbers separated by
    /// spaces), checking it as [`Orientation::from_axes`] does.
    pub fn from_text(s: &str) -> Result<Self> {
        let bad = || Error::InvalidVolume("orientation metadata is not nine numbers".into());
        let v: Vec<f64> = s
            .split_ascii_whitespace()
            .map(|t| t.parse::<f64>().map_err(|_| bad()))
            .collect::<Result<_>>()?;
        let [a, b, c, d, e, f, g, h, i] = v[..] else {
            return Err(bad());
        };
        let o = Self::from_axes([[a, b, c], [d, e, f], [g, h, i]])?;
        Ok(o)
    }
}

/// A standard view of the patient, in patient space.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[non_exhaustive]
pub enum NamedView {
    /// From the front (the face), superior up; the patient's left on the
    /// image's right.
    Anterior,
    /// From behind, superior up.
    Posterior,
    /// From the patient's left side, superior up, anterior on the image's left.
    Left,
    /// From the patient's right side, superior up, anterior on the image's right.
    Right,
    /// From above the head, anterior up.
    Superior,
    /// From below (the feet), anterior up, the patient's left on the image's
    /// right (the radiological axial convention).
    Inferior,
}

impl NamedView {
    /// Every named view, in the order of their names.
    pub const ALL: [NamedView; 6] = [
        NamedView::Anterior,
        NamedView::Posterior,
        NamedView::Left,
        NamedView::Right,
        NamedView::Superior,
        NamedView::Inferior,
    ];

    /// The lower-case name.
    pub const fn name(self) -> &'static str {
        match self {
            NamedView::Anterior => "anterior",
            NamedView::Posterior => "posterior",
            NamedView::Left => "left",
            NamedView::Right => "right",
            NamedView::Superior => "superior",
            NamedView::Inferior => "inferior",
        }
    }

    /// The view of this name (lower case), if any.
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == s)
    }

    /// Unit direction from the volume's centre towards the eye, and the
    /// image's up direction, in LPS.
    pub const fn frame(self) -> ([f64; 3], [f64; 3]) {
        const S: [f64; 3] = [0.0, 0.0, 1.0];
        const A: [f64; 3] = [0.0, -1.0, 0.0];
        match self {
            NamedView::Anterior => (A, S),
            NamedView::Posterior => ([0.0, 1.0, 0.0], S),
            NamedView::Left => ([1.0, 0.0, 0.0], S),
            NamedView::Right => ([-1.0, 0.0, 0.0], S),
            NamedView::Superior => (S, A),
            NamedView::Inferior => ([0.0, 0.0, -1.0], A),
        }
    }
}

/// The default camera distance, in volume diagonals: the whole volume in
/// view at the default field of view, its front filling most of the image.
pub const DEFAULT_DISTANCE: f64 = 1.1;
/// The default vertical field of view, in degrees.
pub const DEFAULT_FOV_DEGREES: f64 = 30.0;

impl Camera {
    /// A camera looking at the volume's centre from the named view, turned
    /// by `azimuth` degrees about the view's up axis (positive: the eye
    /// moves towards the image's right) and raised by `elevation` degrees
    /// towards its up direction, at `distance` times the length of the
    /// volume's diagonal `extent` (physical size, which no orientation
    /// changes) from the centre.
    pub fn facing(
        view: NamedView,
        extent: [f64; 3],
        azimuth: f64,
        elevation: f64,
        distance: f64,
        projection: Projection,
    ) -> Self {
        let diag = DVec3::from(extent).length().max(1e-9);
        let (d0, up0) = view.frame();
        let (d0, up0) = (DVec3::from(d0), DVec3::from(up0));
        // The image's right as seen from the eye: forward × up.
        let right = (-d0).cross(up0);
        let (az, el) = (azimuth.to_radians(), elevation.to_radians());
        // libm, not the platform's: the same view gives the same bits on
        // every platform (a request made in the browser's WebAssembly
        // equals the CLI's).
        let (saz, caz, sel, cel) = (libm::sin(az), libm::cos(az), libm::sin(el), libm::cos(el));
        let horizontal = d0 * caz + right * saz;
        let dir = horizontal * cel + up0 * sel;
        let up = up0 * cel - horizontal * sel;
        Self {
            eye: (dir * diag * distance).to_array(),
            target: [0.0; 3],
            up: up.to_array(),
            projection,
        }
    }
}

impl Camera {
    /// [`Camera::facing`] at the distance that frames the volume: the
    /// nearest eye from which all eight corners of the box (physical
    /// `extent` along the index axes, turned by `orientation` into patient
    /// space) project inside the image of aspect `width / height` with 5 %
    /// to spare. For an orthographic projection the eye stays at twice the
    /// diagonal and the height is set to fit the box the same way.
    pub fn framed(
        view: NamedView,
        extent: [f64; 3],
        orientation: &Orientation,
        (azimuth, elevation): (f64, f64),
        aspect: f64,
        projection: Projection,
    ) -> Self {
        let base = Self::facing(view, [1.0, 0.0, 0.0], azimuth, elevation, 1.0, projection);
        let dir = DVec3::from(base.eye).normalize_or(DVec3::Z);
        let up = DVec3::from(base.up);
        let right = (-dir).cross(up);
        let aspect = if aspect.is_finite() && aspect > 0.0 {
            aspect
        } else {
            1.0
        };
        let half = DVec3::from(extent) / 2.0;
        let corners = (0..8).map(|k| {
            let s = DVec3::new(
                if k & 1 == 0 { -1.0 } else { 1.0 },
                if k & 2 == 0 { -1.0 } else { 1.0 },
                if k & 4 == 0 { -1.0 } else { 1.0 },
            );
            orientation.to_patient(s * half)
        });
        let diag = DVec3::from(extent).length().max(1e-9);
        let mut cam = base;
        match projection {
            Projection::Perspective { fov_y_degrees } => {
                let k = 0.97 * libm::tan(fov_y_degrees.to_radians() / 2.0).max(1e-6);
                let d = corners
                    .map(|c| {
                        let (x, y) = (c.dot(right).abs(), c.dot(up).abs());
                        c.dot(dir) + (x / (k * aspect)).max(y / k)
                    })
                    .fold(0.0f64, f64::max)
                    .max(1e-6 * diag);
                cam.eye = (dir * d).to_array();
            }
            Projection::Orthographic { .. } => {
                let h = corners
                    .map(|c| (2.0 * c.dot(up).abs()).max(2.0 * c.dot(right).abs() / aspect))
                    .fold(0.0f64, f64::max);
                cam.eye = (dir * 2.0 * diag).to_array();
                cam.projection = Projection::Orthographic {
                    height: (h * 1.03).max(1e-6),
                };
            }
        }
        cam
    }
}

/// What a user chooses of a view (the CLI's camera flags, the browser
/// viewer's controls): one computation of the [`View`](crate::View) for
/// both, its trigonometry from `libm` so that the same choice gives the
/// same bits on every platform, WebAssembly included.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewSpec {
    /// The named view the camera starts from.
    pub named: NamedView,
    /// Degrees the camera turns about the view's up axis (positive: towards
    /// the image's right).
    pub azimuth: f64,
    /// Degrees the camera rises towards the view's up direction.
    pub elevation: f64,
    /// Camera distance from the centre in volume diagonals; `None`: the
    /// nearest that keeps the whole volume in the image
    /// ([`Camera::framed`]).
    pub distance: Option<f64>,
    /// Vertical field of view (degrees); ignored when `ortho` is set.
    pub fov: f64,
    /// Orthographic projection with this view height (world units).
    pub ortho: Option<f64>,
    /// Sampling step along rays, in voxels.
    pub step: f64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl Default for ViewSpec {
    /// The anterior view, framed, at the default field of view, step 1,
    /// 256×256.
    fn default() -> Self {
        Self {
            named: NamedView::Anterior,
            azimuth: 0.0,
            elevation: 0.0,
            distance: None,
            fov: DEFAULT_FOV_DEGREES,
            ortho: None,
            step: 1.0,
            width: 256,
            height: 256,
        }
    }
}

impl ViewSpec {
    /// The view of a volume of physical size `extent` (along its index
    /// axes) turned by `orientation` into patient space. Not validated:
    /// [`View::validate`](crate::View::validate) says what is wrong with it.
    pub fn view(&self, extent: [f64; 3], orientation: &Orientation) -> crate::View {
        let projection = match self.ortho {
            Some(height) => Projection::Orthographic { height },
            None => Projection::Perspective {
                fov_y_degrees: self.fov,
            },
        };
        let camera = match self.distance {
            Some(d) => Camera::facing(
                self.named,
                extent,
                self.azimuth,
                self.elevation,
                d,
                projection,
            ),
            None => Camera {
                // An orthographic height is the user's, not the fitted one.
                projection,
                ..Camera::framed(
                    self.named,
                    extent,
                    orientation,
                    (self.azimuth, self.elevation),
                    f64::from(self.width) / f64::from(self.height.max(1)),
                    projection,
                )
            },
        };
        crate::View {
            camera,
            width: self.width,
            height: self.height,
            step: self.step,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn framing_puts_every_corner_inside_the_image_and_one_near_its_edge() {
        let o = Orientation::from_code("PIR").unwrap();
        let extent = [127.0, 127.0, 83.0];
        for proj in [
            Projection::Perspective {
                fov_y_degrees: 40.0,
            },
            Projection::Orthographic { height: 1.0 },
        ] {
            for (nv, az, el) in [
                (NamedView::Anterior, 0.0, 0.0),
                (NamedView::Left, 30.0, 20.0),
                (NamedView::Superior, -45.0, 10.0),
            ] {
                let c = Camera::framed(nv, extent, &o, (az, el), 2.0, proj);
                let view = crate::View {
                    camera: c,
                    width: 200,
                    height: 100,
                    step: 1.0,
                };
                view.validate().unwrap();
                // Project each corner back to normalised image coordinates.
                let (eye, f) = (
                    DVec3::from(c.eye),
                    (DVec3::from(c.target) - DVec3::from(c.eye)).normalize(),
                );
                let r = f.cross(DVec3::from(c.up)).normalize();
                let u = r.cross(f);
                let mut most = 0.0f64;
                for k in 0..8 {
                    let s = DVec3::new(
                        if k & 1 == 0 { -0.5 } else { 0.5 },
                        if k & 2 == 0 { -0.5 } else { 0.5 },
                        if k & 4 == 0 { -0.5 } else { 0.5 },
                    );
                    let p = o.to_patient(s * DVec3::from(extent)) - eye;
                    let (x, y) = match c.projection {
                        Projection::Perspective { fov_y_degrees } => {
                            let t = (fov_y_degrees.to_radians() / 2.0).tan() * p.dot(f);
                            (p.dot(r) / (t * 2.0), p.dot(u) / t)
                        }
                        Projection::Orthographic { height } => {
                            (p.dot(r) / height, 2.0 * p.dot(u) / height)
                        }
                    };
                    assert!(x.abs() <= 1.0 && y.abs() <= 1.0, "{nv:?} {proj:?}: {x} {y}");
                    most = most.max(x.abs()).max(y.abs());
                }
                assert!(most > 0.9, "{nv:?} {proj:?}: loose framing {most}");
            }
        }
    }

    #[test]
    fn identity_round_trips_and_is_exact() {
        let o = Orientation::from_text(&Orientation::IDENTITY.to_text()).unwrap();
        assert!(o.is_identity());
        assert_eq!(o.code(), "LPS");
        let v = DVec3::new(0.1, -7.3, 1e-7);
        assert_eq!(o.to_index_frame(v), v);
    }

    #[test]
    fn ras_storage_and_mirrors_keep_their_sense() {
        let ras =
            Orientation::from_axes([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]).unwrap();
        assert_eq!(ras.code(), "RAS");
        let las =
            Orientation::from_axes([[1.0, 0.0, 0.0], [0.0, -2.0, 0.0], [0.0, 0.0, 3.0]]).unwrap();
        assert_eq!(las.code(), "LAS");
        for code in ["LPS", "RAS", "LAS", "PIR", "sal"] {
            let o = Orientation::from_code(code).unwrap();
            assert_eq!(o.code(), code.to_ascii_uppercase());
        }
        for bad in ["", "LP", "LPSX", "LLS", "RAX", "ARA"] {
            assert!(Orientation::from_code(bad).is_err(), "{bad}");
        }
        let p = DVec3::new(1.0, 2.0, 3.0);
        let back = las.to_patient(las.to_index_frame(p));
        assert!((back - p).length() < 1e-12);
    }

    #[test]
    fn refuses_what_is_not_an_orientation() {
        for bad in [
            "1 0 0 0 1 0 0 0",
            "1 0 0 0 1 0 0 0 1 0",
            "1 0 0 0 1 0 0 0 x",
            "1 0 0 0 0 0 0 0 1",
            "1 0 0 0.5 1 0 0 0 1",
            "NaN 0 0 0 1 0 0 0 1",
            "inf 0 0 0 1 0 0 0 1",
        ] {
            assert!(Orientation::from_text(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn named_views_put_the_patients_left_where_radiologists_expect() {
        let proj = Projection::Orthographic { height: 4.0 };
        // (view, expected image-right direction, expected up) in LPS.
        for (v, right, up) in [
            (NamedView::Anterior, [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            (NamedView::Posterior, [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            (NamedView::Left, [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]),
            (NamedView::Right, [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]),
            (NamedView::Superior, [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]),
            (NamedView::Inferior, [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]),
        ] {
            let c = Camera::facing(v, [1.0; 3], 0.0, 0.0, 2.0, proj);
            let f = (DVec3::from(c.target) - DVec3::from(c.eye)).normalize();
            let r = f.cross(DVec3::from(c.up)).normalize();
            assert!((r - DVec3::from(right)).length() < 1e-12, "{v:?}");
            assert!((DVec3::from(c.up) - DVec3::from(up)).length() < 1e-12);
            assert_eq!(NamedView::from_name(v.name()), Some(v));
        }
        // Turning by 90° from anterior puts the eye on the image's right
        // (the patient's left).
        let c = Camera::facing(NamedView::Anterior, [1.0; 3], 90.0, 0.0, 1.0, proj);
        assert!(c.eye[0] > 0.9 * 3f64.sqrt() && c.eye[1].abs() < 1e-9);
        let c = Camera::facing(NamedView::Anterior, [1.0; 3], 0.0, 90.0, 1.0, proj);
        assert!(c.eye[2] > 0.9 * 3f64.sqrt());
    }
}
