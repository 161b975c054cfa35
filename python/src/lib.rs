//! The `crypt3d` Python module: each party of the 3DCrypt paper's Figure 3
//! over the same directories and key files as the `3dcrypt` command, with
//! numpy arrays in (a volume and its affine) and out (the image). The
//! work is the Rust libraries'; this crate only converts arguments and
//! results, releases the GIL around the long work (`Python::detach`: other
//! Python threads run meanwhile) and turns their errors
//! into `crypt3d.Error` with their messages.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crypt3d_format::Layout;
use crypt3d_protocol::{
    Kma as KmaDir, PendingFile, PrivateCloudDir, PublicCloudDir, UserDir, key_size, os_rng,
    outsourcer, users::Enrol,
};
use crypt3d_render::messages::{ColourPredecryption, MessageLayout};
use crypt3d_render::{Image, NamedView, Orientation, ScalarData, View, ViewSpec};
use crypt3d_services::client::{self, UserClient, block_on};
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray3, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};

pyo3::create_exception!(
    crypt3d,
    Error,
    pyo3::exceptions::PyException,
    "A refusal or failure of the 3DCrypt libraries; its message is theirs, one line naming \
     what was refused and, where there is one, the fix."
);

/// The library's error as a Python exception.
fn err(e: impl std::fmt::Display) -> PyErr {
    Error::new_err(e.to_string())
}

/// A Python progress callback, `progress(done, total)`, called from the
/// work (which runs without the GIL) at most every 0.2 s and at the end.
/// The first exception it raises stops further calls and is raised once
/// the work returns.
struct Progress {
    callback: Option<Py<PyAny>>,
    last: Option<Instant>,
    raised: Option<PyErr>,
}

impl Progress {
    fn new(callback: Option<Py<PyAny>>) -> Self {
        Self {
            callback,
            last: None,
            raised: None,
        }
    }

    fn update(&mut self, done: u64, total: u64) {
        let Some(cb) = &self.callback else { return };
        if self.raised.is_some() {
            return;
        }
        let due = self
            .last
            .is_none_or(|t| t.elapsed() >= Duration::from_millis(200));
        if !due && done < total {
            return;
        }
        self.last = Some(Instant::now());
        if let Err(e) = Python::attach(|py| cb.call1(py, (done, total)).map(drop)) {
            self.raised = Some(e);
        }
    }

    /// The work's result, or the callback's exception.
    fn finish<T>(self, r: PyResult<T>) -> PyResult<T> {
        match self.raised {
            Some(e) => Err(e),
            None => r,
        }
    }
}

/// A path or `bytes`: the bytes themselves, or the file's (at most
/// `limit`).
fn bytes_or_file(obj: &Bound<'_, PyAny>, what: &'static str, limit: u64) -> PyResult<Vec<u8>> {
    if let Ok(b) = obj.cast::<PyBytes>() {
        return Ok(b.as_bytes().to_vec());
    }
    let path: PathBuf = obj
        .extract()
        .map_err(|_| PyTypeError::new_err(format!("the {what} must be bytes or a path")))?;
    crypt3d_protocol::fsio::read_limited(&path, what, limit).map_err(err)
}

fn layout(name: &str) -> PyResult<Layout> {
    match name {
        "per-voxel" => Ok(Layout::PerVoxelE1),
        "shared" => Ok(Layout::SharedE1),
        other => Err(PyValueError::new_err(format!(
            "layout {other:?}: use \"per-voxel\" (confidential) or \"shared\" (the paper's; leaks \
             plaintext differences)"
        ))),
    }
}

fn colour_predecryption(name: Option<&str>) -> PyResult<Option<ColourPredecryption>> {
    match name {
        None => Ok(None),
        Some("per-sample") => Ok(Some(ColourPredecryption::PerSample)),
        Some("per-pixel") => Ok(Some(ColourPredecryption::PerPixel)),
        Some(other) => Err(PyValueError::new_err(format!(
            "colour_predecryption {other:?}: use \"per-sample\" or \"per-pixel\""
        ))),
    }
}

/// What the image is composited over: `"black"` (the default),
/// `"white"`, `"none"` (straight-alpha RGBA, over black), `"#rrggbb"` or
/// an `(r, g, b)` triple.
#[derive(Clone, Copy)]
enum Background {
    Opaque([u8; 3]),
    Transparent,
}

impl Background {
    fn from_py(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        const HELP: &str =
            "use \"black\", \"white\", \"none\", \"#rrggbb\" or (r, g, b) with each 0-255";
        let Some(obj) = obj else {
            return Ok(Background::Opaque([0; 3]));
        };
        if let Ok(s) = obj.extract::<String>() {
            let t = s.trim().to_ascii_lowercase();
            let hex = |i: usize| u8::from_str_radix(t.get(i..i + 2).unwrap_or("-"), 16).ok();
            return match t.as_str() {
                "black" => Ok(Background::Opaque([0; 3])),
                "white" => Ok(Background::Opaque([255; 3])),
                "none" => Ok(Background::Transparent),
                _ if t.len() == 7 && t.starts_with('#') => match (hex(1), hex(3), hex(5)) {
                    (Some(r), Some(g), Some(b)) => Ok(Background::Opaque([r, g, b])),
                    _ => Err(PyValueError::new_err(format!("background {s:?}: {HELP}"))),
                },
                _ => Err(PyValueError::new_err(format!("background {s:?}: {HELP}"))),
            };
        }
        let rgb: (u8, u8, u8) = obj
            .extract()
            .map_err(|_| PyValueError::new_err(format!("background: {HELP}")))?;
        Ok(Background::Opaque([rgb.0, rgb.1, rgb.2]))
    }

    fn colour(self) -> [u8; 3] {
        match self {
            Background::Opaque(c) => c,
            Background::Transparent => [0; 3],
        }
    }

    /// The image as a `(height, width, 3)` RGB array over an opaque
    /// background, `(height, width, 4)` straight-alpha RGBA over none.
    fn array<'py>(self, py: Python<'py>, img: &Image) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let (channels, data) = match self {
            Background::Opaque(_) => (3, img.to_rgb_bytes()),
            Background::Transparent => (4, img.to_straight_rgba_bytes()),
        };
        let shape = (img.height as usize, img.width as usize, channels);
        Ok(Array3::from_shape_vec(shape, data)
            .map_err(err)?
            .into_pyarray(py))
    }
}

/// The camera of a request, as the CLI's view options give it.
struct Camera {
    width: u32,
    height: u32,
    view: String,
    azimuth: f64,
    elevation: f64,
    distance: Option<f64>,
    fov: f64,
    ortho: Option<f64>,
    step: f64,
}

impl Camera {
    /// Checks each value as the CLI's options do, then frames `extent`
    /// (along the index axes) turned by `orientation`.
    fn view(&self, extent: [f64; 3], orientation: &Orientation) -> PyResult<View> {
        let side = crypt3d_render::MAX_IMAGE_SIDE;
        for (name, v) in [("width", self.width), ("height", self.height)] {
            if v == 0 || v > side {
                return Err(PyValueError::new_err(format!(
                    "{name} {v}: give 1 to {side} pixels"
                )));
            }
        }
        crypt3d_render::RenderLimits::DEFAULT
            .check_pixels(u64::from(self.width) * u64::from(self.height))
            .map_err(|e| PyValueError::new_err(format!("width × height: {e}")))?;
        let within = |name: &str, v: f64, lo: f64, hi: f64, lo_in: bool, hi_in: bool| {
            let ok = v.is_finite()
                && (if lo_in { v >= lo } else { v > lo })
                && (if hi_in { v <= hi } else { v < hi });
            if ok {
                Ok(())
            } else {
                Err(PyValueError::new_err(format!(
                    "{name} {v}: must be within {}{lo}, {hi}{}",
                    if lo_in { "[" } else { "(" },
                    if hi_in { "]" } else { ")" }
                )))
            }
        };
        within("azimuth", self.azimuth, -360.0, 360.0, true, true)?;
        within("elevation", self.elevation, -90.0, 90.0, false, false)?;
        if let Some(d) = self.distance {
            within("distance", d, 0.0, 1000.0, false, true)?;
        }
        within("fov", self.fov, 0.1, 179.0, false, false)?;
        if let Some(h) = self.ortho {
            within("ortho", h, 0.0, 1e9, false, false)?;
        }
        within("step", self.step, 0.01, 1000.0, true, true)?;
        let named = NamedView::from_name(&self.view).ok_or_else(|| {
            PyValueError::new_err(format!(
                "view {:?}: use one of {}",
                self.view,
                NamedView::ALL.map(|v| v.name()).join(", ")
            ))
        })?;
        let view = ViewSpec {
            named,
            azimuth: self.azimuth,
            elevation: self.elevation,
            distance: self.distance,
            fov: self.fov,
            ortho: self.ortho,
            step: self.step,
            width: self.width,
            height: self.height,
        }
        .view(extent, orientation);
        view.validate().map_err(err)?;
        Ok(view)
    }
}

/// The values of a numpy array (any strides), x fastest: the array's
/// first index is x, as in nibabel's `img.dataobj`.
fn scalar_data(arr: &Bound<'_, PyAny>) -> PyResult<([usize; 3], ScalarData)> {
    fn values<T: numpy::Element + Copy>(a: &Bound<'_, PyAny>) -> Option<([usize; 3], Vec<T>)> {
        let a: PyReadonlyArray3<'_, T> = a.extract().ok()?;
        let v = a.as_array();
        let s = v.shape();
        Some(([s[0], s[1], s[2]], v.t().iter().copied().collect()))
    }
    let ndim = arr
        .cast::<numpy::PyUntypedArray>()
        .map_err(|_| PyTypeError::new_err("the volume must be a numpy array"))?
        .ndim();
    if ndim != 3 {
        return Err(Error::new_err(format!(
            "volume array: {ndim} dimensions; a volume has 3 (x, y, z)"
        )));
    }
    if let Some((d, v)) = values::<u8>(arr) {
        return Ok((d, ScalarData::U8(v)));
    }
    if let Some((d, v)) = values::<u16>(arr) {
        return Ok((d, ScalarData::U16(v)));
    }
    if let Some((d, v)) = values::<i16>(arr) {
        return Ok((d, ScalarData::I16(v)));
    }
    if let Some((d, v)) = values::<i8>(arr) {
        return Ok((d, ScalarData::I16(v.into_iter().map(i16::from).collect())));
    }
    if let Some((d, v)) = values::<f32>(arr) {
        return Ok((d, ScalarData::F32(v)));
    }
    if let Some((d, v)) = values::<f64>(arr) {
        // What the pipeline computes in; a value beyond f32 becomes
        // infinite and is refused by `from_array`.
        return Ok((
            d,
            ScalarData::F32(v.into_iter().map(|x| x as f32).collect()),
        ));
    }
    let dtype = arr
        .getattr("dtype")
        .and_then(|d| d.str())
        .map(|s| s.to_string())
        .unwrap_or_default();
    Err(Error::new_err(format!(
        "volume array: dtype {dtype} is not read; give uint8, uint16, int8, int16, float32 or \
         float64 values (arr.astype(...) converts)"
    )))
}

/// The volume a Python value names: a path (any format the CLI reads), a
/// nibabel image (its `dataobj` and `affine`), or an array with `affine`.
fn source(
    py: Python<'_>,
    volume: &Bound<'_, PyAny>,
    affine: Option<&Bound<'_, PyAny>>,
) -> PyResult<outsourcer::Source> {
    if let Ok(path) = volume.extract::<PathBuf>() {
        if affine.is_some() {
            return Err(PyValueError::new_err(
                "affine is given with an array, not with a path (the file holds its own)",
            ));
        }
        return Ok(outsourcer::Source::File(path));
    }
    let np = py.import("numpy")?;
    let (values, affine) = if volume.hasattr("dataobj")? && volume.hasattr("affine")? {
        if affine.is_some() {
            return Err(PyValueError::new_err(
                "affine is given with an array, not with a nibabel image (it holds its own)",
            ));
        }
        let a = volume.getattr("affine")?;
        let a = if a.is_none() { None } else { Some(a) };
        (
            np.call_method1("asanyarray", (volume.getattr("dataobj")?,))?,
            a,
        )
    } else {
        (np.call_method1("asanyarray", (volume,))?, affine.cloned())
    };
    let affine: Option<[[f64; 4]; 4]> = match affine {
        None => None,
        Some(a) => {
            let a = np.call_method1("asarray", (a, "float64"))?;
            let shape: Vec<usize> = a.getattr("shape")?.extract()?;
            if shape != [4, 4] {
                return Err(Error::new_err(format!(
                    "volume array: the affine has shape {shape:?}, not (4, 4)"
                )));
            }
            Some(a.call_method0("tolist")?.extract()?)
        }
    };
    // Other byte orders (a big-endian NIfTI file's voxels, as nibabel
    // gives them) are brought to this machine's, value for value.
    let dtype = values.getattr("dtype")?;
    let values = if dtype.getattr("isnative")?.extract::<bool>()? {
        values
    } else {
        values.call_method1("astype", (dtype.call_method1("newbyteorder", ("=",))?,))?
    };
    let (dims, data) = scalar_data(&values)?;
    let v = py
        .detach(|| crypt3d_readers::from_array(dims, data, affine.as_ref()))
        .map_err(err)?;
    Ok(outsourcer::Source::Loaded(v))
}

/// The Key Management Authority: params, users, revocation (the `kma`
/// directory of `3dcrypt kma`).
#[pyclass(module = "crypt3d", frozen)]
struct Kma {
    kma: KmaDir,
}

#[pymethods]
impl Kma {
    /// Opens the KMA initialised in `dir`.
    #[new]
    fn open(dir: PathBuf) -> PyResult<Self> {
        Ok(Self {
            kma: KmaDir::open(&dir).map_err(err)?,
        })
    }

    /// Initialises a KMA in the new directory `dir`: params and master
    /// secrets of `modulus_bits` (1024, 2048 or 3072), `profile`
    /// (`"full"`, `"half"` or `"short"`) and safe primes (or plain ones).
    #[staticmethod]
    #[pyo3(signature = (dir, *, modulus_bits = 2048, profile = "full", safe_primes = true))]
    fn init(
        py: Python<'_>,
        dir: PathBuf,
        modulus_bits: u32,
        profile: &str,
        safe_primes: bool,
    ) -> PyResult<Self> {
        let size = key_size(modulus_bits).map_err(err)?;
        let profile = crypt3d_core::Profile::from_name(profile).ok_or_else(|| {
            PyValueError::new_err(format!(
                "profile {profile:?}: use \"full\", \"half\" or \"short\""
            ))
        })?;
        let kind = if safe_primes {
            crypt3d_core::PrimeKind::Safe
        } else {
            crypt3d_core::PrimeKind::Plain
        };
        let kma = py
            .detach(|| KmaDir::init(&dir, size, kind, profile, &mut os_rng()?))
            .map_err(err)?;
        Ok(Self { kma })
    }

    /// The KMA's directory.
    #[getter]
    fn dir(&self) -> PathBuf {
        self.kma.dir().to_path_buf()
    }

    /// Enrols `user`: its keys into `user_dir`, its server shares to the
    /// public cloud and, when given, the private cloud: directories, or
    /// both servers' `https://` URLs. `reenrol` enrols a revoked id again
    /// (fresh keys, no grants).
    #[pyo3(signature = (user, user_dir, public, private = None, *, reenrol = false))]
    fn add_user(
        &self,
        py: Python<'_>,
        user: &str,
        user_dir: PathBuf,
        public: &str,
        private: Option<&str>,
        reenrol: bool,
    ) -> PyResult<()> {
        let how = if reenrol { Enrol::Again } else { Enrol::New };
        let dir = UserDir::new(&user_dir);
        py.detach(|| -> Result<(), String> {
            let mut rng = os_rng().map_err(|e| e.to_string())?;
            match endpoints(public, private)? {
                Endpoints::Urls(public, private) => block_on(client::add_user(
                    &self.kma, user, how, &dir, public, private, &mut rng,
                ))
                .map_err(|e| e.to_string())?
                .map_err(|e| e.to_string()),
                Endpoints::Dirs(public, private) => self
                    .kma
                    .add_user(
                        user,
                        how,
                        &dir,
                        &PublicCloudDir::new(public),
                        private.map(PrivateCloudDir::new).as_ref(),
                        &mut rng,
                    )
                    .map_err(|e| e.to_string()),
            }
        })
        .map_err(Error::new_err)
    }

    /// Revokes `user` at both clouds (directories or URLs): its requests
    /// are refused from now on, nothing is re-encrypted.
    fn revoke(&self, py: Python<'_>, user: &str, public: &str, private: &str) -> PyResult<()> {
        py.detach(|| -> Result<(), String> {
            match endpoints(public, Some(private))? {
                Endpoints::Urls(public, private) => {
                    block_on(client::revoke(self.kma.dir(), user, public, private))
                        .map_err(|e| e.to_string())?
                        .map_err(|e| e.to_string())
                }
                Endpoints::Dirs(public, private) => self
                    .kma
                    .revoke(
                        user,
                        &PublicCloudDir::new(public),
                        private.map(PrivateCloudDir::new).as_ref(),
                    )
                    .map_err(|e| e.to_string()),
            }
        })
        .map_err(Error::new_err)
    }

    fn __repr__(&self) -> String {
        format!("crypt3d.Kma({:?})", self.kma.dir())
    }
}

/// Where the clouds are: both directories, or both URLs.
enum Endpoints<'a> {
    Dirs(&'a Path, Option<&'a Path>),
    Urls(&'a str, Option<&'a str>),
}

fn endpoints<'a>(public: &'a str, private: Option<&'a str>) -> Result<Endpoints<'a>, String> {
    let url = |s: &str| s.starts_with("https://") || s.starts_with("http://");
    match (url(public), private.map(url)) {
        (true, None | Some(true)) => Ok(Endpoints::Urls(public, private)),
        (false, None | Some(false)) => {
            Ok(Endpoints::Dirs(Path::new(public), private.map(Path::new)))
        }
        _ => Err("give both clouds as directories or both as URLs".into()),
    }
}

/// Reads, classifies, shades and encrypts a volume for owner `user`
/// (whose key directory is `keys`) into the volume file `out`.
///
/// `volume` is a path (NIfTI, NRRD, DICOM, raw with a JSON sidecar), a
/// nibabel image, or a 3-D numpy array indexed `[x, y, z]` with its 4×4
/// `affine` (voxel to RAS millimetres, as nibabel's). Returns the notes
/// the CLI prints (what was assumed or cropped); its warnings (the shared
/// layout, a transfer function that hides everything) are `UserWarning`s.
#[pyfunction]
#[pyo3(signature = (volume, *, keys, user, out, affine = None, layout = "per-voxel",
                    transfer_function = None, shading = true, crop = false, direct = false,
                    force = false, progress = None))]
#[allow(clippy::too_many_arguments)]
fn pack(
    py: Python<'_>,
    volume: &Bound<'_, PyAny>,
    keys: PathBuf,
    user: &str,
    out: PathBuf,
    affine: Option<&Bound<'_, PyAny>>,
    layout: &str,
    transfer_function: Option<String>,
    shading: bool,
    crop: bool,
    direct: bool,
    force: bool,
    progress: Option<Py<PyAny>>,
) -> PyResult<Vec<String>> {
    let layout = self::layout(layout)?;
    if layout == Layout::SharedE1 {
        warn(
            py,
            "the shared-e1 layout lets anyone holding the file learn every plaintext difference \
             (and so the whole volume, given one known voxel); use layout=\"per-voxel\" for \
             confidential data",
        )?;
    }
    let dir = UserDir::new(&keys);
    let ingest = if direct {
        outsourcer::Ingest::Direct
    } else {
        outsourcer::Ingest::TwoStage
    };
    // The keys and the looks are checked before the volume is read.
    dir.check_keys(user, direct).map_err(err)?;
    let looks = outsourcer::Looks {
        transfer_function,
        no_shading: !shading,
        shading: None,
        crop,
    };
    let src = source(py, volume, affine)?;
    outsourcer::check_looks(&src, &looks).map_err(err)?;
    crypt3d_protocol::fsio::check_output(&out, force, &[]).map_err(err)?;
    let mut bar = Progress::new(progress);
    let r = py.detach(|| -> crypt3d_protocol::Result<(Vec<String>, Vec<String>)> {
        let prepared = outsourcer::prepare(&src, &looks)?;
        let mut rng = os_rng()?;
        outsourcer::pack(
            &prepared.volume,
            &dir,
            (user, ingest),
            layout,
            &prepared.metadata,
            &out,
            &mut rng,
            |d, t| bar.update(d, t),
        )?;
        Ok((prepared.notes, prepared.warnings))
    });
    let (notes, warnings) = bar.finish(r.map_err(err))?;
    for w in warnings {
        warn(py, &w)?;
    }
    Ok(notes)
}

/// A `UserWarning` at the caller's line.
fn warn(py: Python<'_>, message: &str) -> PyResult<()> {
    let category = py.get_type::<pyo3::exceptions::PyUserWarning>();
    let message = std::ffi::CString::new(message).map_err(err)?;
    PyErr::warn(py, &category, &message, 1)
}

/// The public cloud: its Volume Store, Key Store and ray casting (a
/// `public` directory).
#[pyclass(module = "crypt3d", frozen)]
struct PublicCloud {
    cloud: PublicCloudDir,
}

#[pymethods]
impl PublicCloud {
    /// The public cloud in `dir`.
    #[new]
    fn new(dir: PathBuf) -> Self {
        Self {
            cloud: PublicCloudDir::new(&dir),
        }
    }

    /// Stores the packed volume `file` as `name` (re-encrypting it under
    /// the server's shares), to be rendered by the users in `allow`;
    /// returns who may render it.
    #[pyo3(signature = (name, file, allow = Vec::new(), *, replace = false, progress = None))]
    fn store(
        &self,
        py: Python<'_>,
        name: &str,
        file: PathBuf,
        allow: Vec<String>,
        replace: bool,
        progress: Option<Py<PyAny>>,
    ) -> PyResult<Vec<String>> {
        let mut bar = Progress::new(progress);
        let r = py.detach(|| {
            self.cloud
                .store(name, &file, &allow, replace, |d, t| bar.update(d, t))
        });
        let stored = bar.finish(r.map_err(err))?;
        Ok(stored.policy.users().map(str::to_string).collect())
    }

    /// Renders the request (bytes, or its file) on the stored volume
    /// `name` into the partial render `out`, for the private cloud;
    /// returns its bytes.
    #[pyo3(signature = (name, request, out, *, progress = None))]
    fn render(
        &self,
        py: Python<'_>,
        name: &str,
        request: &Bound<'_, PyAny>,
        out: PathBuf,
        progress: Option<Py<PyAny>>,
    ) -> PyResult<u64> {
        let request = bytes_or_file(
            request,
            "request",
            crypt3d_render::messages::MAX_REQUEST_BYTES as u64,
        )?;
        let mut bar = Progress::new(progress);
        let r = py.detach(|| {
            self.cloud
                .render(name, &request, &out, |d, t| bar.update(d, t))
        });
        bar.finish(r.map_err(err))
    }

    /// Pre-decrypts the private cloud's pixels (bytes, or their file) for
    /// a per-pixel render into `out`.
    fn predecrypt(&self, py: Python<'_>, pixels: &Bound<'_, PyAny>, out: PathBuf) -> PyResult<u64> {
        let pixels = bytes_or_file(pixels, "pixels", crypt3d_protocol::user::MAX_MESSAGE)?;
        py.detach(|| self.cloud.predecrypt(&pixels, &out))
            .map_err(err)
    }

    fn __repr__(&self) -> String {
        format!("crypt3d.PublicCloud({:?})", self.cloud.dir())
    }
}

/// The private cloud: the opacity trapdoors and the compositing (a
/// `private` directory).
#[pyclass(module = "crypt3d", frozen)]
struct PrivateCloud {
    cloud: PrivateCloudDir,
}

#[pymethods]
impl PrivateCloud {
    /// The private cloud in `dir`.
    #[new]
    fn new(dir: PathBuf) -> Self {
        Self {
            cloud: PrivateCloudDir::new(&dir),
        }
    }

    /// Composites the partial render `partial` into the encrypted image
    /// `out`; with `pixels_out`, a per-pixel render's pixels for the
    /// public cloud's pre-decryption go there.
    #[pyo3(signature = (partial, out, pixels_out = None, *, progress = None))]
    fn finish(
        &self,
        py: Python<'_>,
        partial: PathBuf,
        out: PathBuf,
        pixels_out: Option<PathBuf>,
        progress: Option<Py<PyAny>>,
    ) -> PyResult<()> {
        let mut bar = Progress::new(progress);
        let r = py.detach(|| -> crypt3d_protocol::Result<()> {
            let done =
                self.cloud
                    .finish(&partial, pixels_out.is_some(), &mut os_rng()?, |d, t| {
                        bar.update(d, t)
                    })?;
            crypt3d_protocol::fsio::write_atomic(&out, &done.image)?;
            if let (Some(p), Some(path)) = (done.pixels, &pixels_out) {
                crypt3d_protocol::fsio::write_atomic(path, &p)?;
            }
            Ok(())
        });
        bar.finish(r.map_err(err))
    }

    fn __repr__(&self) -> String {
        format!("crypt3d.PrivateCloud({:?})", self.cloud.dir())
    }
}

/// What a user keeps between a request and its image: the permutation
/// seed among it (secret; its `repr` shows none of it).
#[pyclass(module = "crypt3d", frozen)]
struct Pending {
    pending: PendingFile,
    bits: u32,
}

#[pymethods]
impl Pending {
    /// Saves it (owner-only), as `3dcrypt request --pending` does.
    fn save(&self, path: PathBuf) -> PyResult<()> {
        self.pending.save(&path, self.bits).map_err(err)
    }

    /// Loads a pending file made for the user whose key directory is
    /// `keys`.
    #[staticmethod]
    fn load(path: PathBuf, keys: PathBuf) -> PyResult<Self> {
        let bits = UserDir::new(&keys).bits().map_err(err)?;
        Ok(Self {
            pending: PendingFile::load(&path, bits).map_err(err)?,
            bits,
        })
    }

    /// The user who made the request.
    #[getter]
    fn user(&self) -> &str {
        self.pending.user()
    }

    /// The image's `(width, height)`.
    #[getter]
    fn size(&self) -> (u32, u32) {
        (self.pending.view().width, self.pending.view().height)
    }

    fn __repr__(&self) -> String {
        let (w, h) = self.size();
        format!(
            "crypt3d.Pending(user={:?}, size={w}x{h}, seed=<redacted>)",
            self.pending.user()
        )
    }
}

/// An image user: its key directory and id (`3dcrypt request`, `decrypt`).
#[pyclass(module = "crypt3d", frozen)]
struct User {
    dir: UserDir,
    user: String,
}

#[pymethods]
impl User {
    /// The user `user` whose key directory is `keys` (checked now).
    #[new]
    fn new(keys: PathBuf, user: String) -> PyResult<Self> {
        let dir = UserDir::new(&keys);
        dir.check_keys(&user, false).map_err(err)?;
        Ok(Self { dir, user })
    }

    /// A render request (bytes, for the public cloud) and what to keep
    /// until its image comes back. The view is framed on the volume file
    /// `volume` (only its header is read) or on a physical `extent`.
    #[pyo3(signature = (*, volume = None, extent = None, width = 256, height = 256,
                        view = "anterior".to_string(), azimuth = 0.0, elevation = 0.0,
                        distance = None, fov = crypt3d_render::DEFAULT_FOV_DEGREES,
                        ortho = None, step = 1.0, colour_predecryption = "per-sample"))]
    #[allow(clippy::too_many_arguments)]
    fn request<'py>(
        &self,
        py: Python<'py>,
        volume: Option<PathBuf>,
        extent: Option<(f64, f64, f64)>,
        width: u32,
        height: u32,
        view: String,
        azimuth: f64,
        elevation: f64,
        distance: Option<f64>,
        fov: f64,
        ortho: Option<f64>,
        step: f64,
        colour_predecryption: &str,
    ) -> PyResult<(Bound<'py, PyBytes>, Pending)> {
        let (extent, orientation) = match (volume, extent) {
            (Some(p), None) => crypt3d_protocol::user::framing_of(&p).map_err(err)?,
            (None, Some((x, y, z))) => ([x, y, z], Orientation::IDENTITY),
            _ => {
                return Err(PyValueError::new_err(
                    "give volume= (a copy of the volume file: only its header is read) or \
                     extent=(x, y, z) to frame the view, not both",
                ));
            }
        };
        let camera = Camera {
            width,
            height,
            view,
            azimuth,
            elevation,
            distance,
            fov,
            ortho,
            step,
        };
        let view = camera.view(extent, &orientation)?;
        let mode = self::colour_predecryption(Some(colour_predecryption))?
            .unwrap_or(ColourPredecryption::PerSample);
        let bits = self.dir.bits().map_err(err)?;
        let (req, pending) = py
            .detach(|| self.dir.request(&self.user, view, mode, &mut os_rng()?))
            .map_err(err)?;
        Ok((PyBytes::new(py, &req), Pending { pending, bits }))
    }

    /// Decrypts the encrypted image (bytes, or its file) of the request
    /// `pending` into a numpy array: `(height, width, 3)` RGB over
    /// `background` (`"black"`, `"white"`, `"#rrggbb"` or `(r, g, b)`), or
    /// `(height, width, 4)` straight-alpha RGBA with `background="none"`,
    /// as `3dcrypt decrypt` writes its PNG. A per-pixel
    /// render also needs the public cloud's pre-decrypted `pixels`.
    #[pyo3(signature = (pending, image, pixels = None, *, background = None))]
    fn decrypt<'py>(
        &self,
        py: Python<'py>,
        pending: &Pending,
        image: &Bound<'py, PyAny>,
        pixels: Option<&Bound<'py, PyAny>>,
        background: Option<Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let limit = crypt3d_protocol::user::MAX_MESSAGE;
        let background = Background::from_py(background.as_ref())?;
        let image = bytes_or_file(image, "encrypted image", limit)?;
        let pixels = pixels
            .map(|p| bytes_or_file(p, "pre-decrypted pixels", limit))
            .transpose()?;
        let img = py
            .detach(|| {
                self.dir.decrypt(
                    &pending.pending,
                    &image,
                    pixels.as_deref(),
                    background.colour(),
                )
            })
            .map_err(err)?;
        background.array(py, &img)
    }

    /// The user's id.
    #[getter]
    fn user(&self) -> &str {
        &self.user
    }

    fn __repr__(&self) -> String {
        format!("crypt3d.User({:?}, {:?})", self.dir.dir(), self.user)
    }
}

/// A user's client of the two servers (mTLS with the identity in its key
/// directory, as `3dcrypt upload`, `volumes` and `view` use it).
#[pyclass(module = "crypt3d", frozen)]
struct Client {
    client: UserClient,
}

#[pymethods]
impl Client {
    /// The client of the user whose key directory is `keys`, of the public
    /// cloud at `public` and, for views, the private cloud at `private`.
    #[new]
    #[pyo3(signature = (keys, public, private = None))]
    fn new(keys: PathBuf, public: &str, private: Option<&str>) -> PyResult<Self> {
        Ok(Self {
            client: UserClient::new(&keys, public, private).map_err(err)?,
        })
    }

    /// The user's id (from its certificate).
    #[getter]
    fn user(&self) -> &str {
        self.client.user()
    }

    /// The volumes this user may render: one dict each (name, owner,
    /// dims, spacing, orientation, layout, modulus_bits).
    fn volumes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let list = py
            .detach(|| block_on(self.client.volumes()))
            .map_err(err)?
            .map_err(err)?;
        let out = PyList::empty(py);
        for v in list {
            let d = PyDict::new(py);
            d.set_item("name", &v.name)?;
            d.set_item("owner", &v.owner)?;
            d.set_item("dims", v.dims)?;
            d.set_item("spacing", v.spacing)?;
            d.set_item("orientation", v.orientation().code())?;
            d.set_item("layout", &v.layout)?;
            d.set_item("modulus_bits", v.modulus_bits)?;
            out.append(d)?;
        }
        Ok(out)
    }

    /// Uploads the packed volume `file` as `name` (the public cloud
    /// re-encrypts it as it arrives), to be rendered by `allow`; returns
    /// who may render it.
    #[pyo3(signature = (name, file, allow = Vec::new(), *, replace = false, progress = None))]
    fn upload(
        &self,
        py: Python<'_>,
        name: &str,
        file: PathBuf,
        allow: Vec<String>,
        replace: bool,
        progress: Option<Py<PyAny>>,
    ) -> PyResult<Vec<String>> {
        // The upload's progress is called from the runtime's threads,
        // which the closure must be able to move to.
        let bar = std::sync::Arc::new(std::sync::Mutex::new(Progress::new(progress)));
        let b = bar.clone();
        let r = py.detach(|| {
            block_on(
                self.client
                    .upload_with_progress(name, &file, &allow, replace, move |d, t| {
                        if let Ok(mut b) = b.lock() {
                            b.update(d, t);
                        }
                    }),
            )
        });
        let bar = std::mem::replace(
            &mut *bar.lock().unwrap_or_else(|p| p.into_inner()),
            Progress::new(None),
        );
        let uploaded = bar.finish(r.map_err(err).and_then(|r| r.map_err(err)))?;
        Ok(uploaded.allowed)
    }

    /// Renders a view of the stored volume `name` through both clouds and
    /// decrypts it here: the array as [`User::decrypt`] gives it. The view
    /// is framed on the volume's catalogue entry; `colour_predecryption`
    /// defaults to the layout's (per-pixel for per-voxel volumes).
    #[pyo3(signature = (name, *, width = 256, height = 256, view = "anterior".to_string(),
                        azimuth = 0.0, elevation = 0.0, distance = None,
                        fov = crypt3d_render::DEFAULT_FOV_DEGREES, ortho = None, step = 1.0,
                        colour_predecryption = None, background = None,
                        progress = None))]
    #[allow(clippy::too_many_arguments)]
    fn view<'py>(
        &self,
        py: Python<'py>,
        name: &str,
        width: u32,
        height: u32,
        view: String,
        azimuth: f64,
        elevation: f64,
        distance: Option<f64>,
        fov: f64,
        ortho: Option<f64>,
        step: f64,
        colour_predecryption: Option<&str>,
        background: Option<Bound<'py, PyAny>>,
        progress: Option<Py<PyAny>>,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let background = Background::from_py(background.as_ref())?;
        let mode = self::colour_predecryption(colour_predecryption)?;
        let camera = Camera {
            width,
            height,
            view,
            azimuth,
            elevation,
            distance,
            fov,
            ortho,
            step,
        };
        let list = py
            .detach(|| block_on(self.client.volumes()))
            .map_err(err)?
            .map_err(err)?;
        let Some(entry) = list.iter().find(|v| v.name == name) else {
            return Err(Error::new_err(format!(
                "{} may not render a volume {name:?} (Client.volumes() lists those it may)",
                self.client.user()
            )));
        };
        let view = camera.view(entry.extent(), &entry.orientation())?;
        let mode = mode.unwrap_or_else(|| {
            ColourPredecryption::default_for(if entry.layout == "per-voxel" {
                MessageLayout::PerVoxelE1
            } else {
                MessageLayout::SharedE1
            })
        });
        let mut bar = Progress::new(progress);
        let r = py.detach(|| {
            block_on(
                self.client
                    .render(name, view, mode, background.colour(), |_, d, t| {
                        bar.update(d, t)
                    }),
            )
        });
        let img = bar.finish(r.map_err(err).and_then(|r| r.map_err(err)))?;
        background.array(py, &img)
    }

    fn __repr__(&self) -> String {
        format!("crypt3d.Client(user={:?})", self.client.user())
    }
}

/// Privacy-preserving volume rendering (3DCrypt): the parties over their
/// directories, numpy arrays in and out.
#[pymodule]
fn crypt3d(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("Error", m.py().get_type::<Error>())?;
    m.add_class::<Kma>()?;
    m.add_class::<PublicCloud>()?;
    m.add_class::<PrivateCloud>()?;
    m.add_class::<User>()?;
    m.add_class::<Pending>()?;
    m.add_class::<Client>()?;
    m.add_function(wrap_pyfunction!(pack, m)?)?;
    Ok(())
}
