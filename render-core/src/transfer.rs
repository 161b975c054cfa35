//! Piecewise-linear transfer functions (scalar → RGBA) with presets, and
//! their text format.

use crate::{Error, Result, ScalarVolume};

/// One control point: at normalised position `x ∈ [0, 1]` of the window,
/// colour and opacity `rgba ∈ [0, 1]⁴`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlPoint {
    /// Position within the window, 0 at `lo`, 1 at `hi`.
    pub x: f32,
    /// Red, green, blue, opacity.
    pub rgba: [f32; 4],
}

/// A piecewise-linear map from scalar values to RGBA.
///
/// A scalar `v` is normalised to `(v − lo) / (hi − lo)`, clamped to `[0, 1]`,
/// and interpolated between the two control points around it (constant
/// beyond the first and last point).
#[derive(Debug, Clone, PartialEq)]
pub struct TransferFunction {
    /// Scalar value at position 0.
    pub lo: f32,
    /// Scalar value at position 1.
    pub hi: f32,
    /// Control points by increasing `x`.
    pub points: Vec<ControlPoint>,
    /// When set, the window is relative: `lo` and `hi` are replaced, when
    /// the volume is classified, by these percentiles (0 to 100) of its
    /// values above its minimum (the background) — for MRI, whose
    /// intensities have no fixed unit.
    pub percentile: Option<[f32; 2]>,
}

fn pt(x: f32, r: f32, g: f32, b: f32, a: f32) -> ControlPoint {
    ControlPoint {
        x,
        rgba: [r, g, b, a],
    }
}

impl TransferFunction {
    /// A transfer function from a window and control points, validated.
    pub fn new(lo: f32, hi: f32, points: Vec<ControlPoint>) -> Result<Self> {
        let bad = |s: &str| Err(Error::InvalidTransferFunction(s.into()));
        if !(lo.is_finite() && hi.is_finite() && hi > lo) {
            return bad("window must be finite with hi > lo");
        }
        if points.is_empty() || points.len() > 256 {
            return bad("needs between 1 and 256 control points");
        }
        for w in points.windows(2) {
            if w[1].x < w[0].x {
                return bad("control points must be in increasing x order");
            }
        }
        for p in &points {
            if !(0.0..=1.0).contains(&p.x) || p.rgba.iter().any(|c| !(0.0..=1.0).contains(c)) {
                return bad("control point values must be in [0, 1]");
            }
        }
        Ok(Self {
            lo,
            hi,
            points,
            percentile: None,
        })
    }

    /// A transfer function whose window runs from the `lo`-th to the
    /// `hi`-th percentile of each volume's values above its minimum
    /// (`0 ≤ lo < hi ≤ 100`), resolved by [`TransferFunction::resolve`].
    pub fn with_percentiles(lo: f32, hi: f32, points: Vec<ControlPoint>) -> Result<Self> {
        if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo < hi && hi <= 100.0) {
            return Err(Error::InvalidTransferFunction(
                "percentile window must have 0 <= lo < hi <= 100".into(),
            ));
        }
        let mut tf = Self::new(0.0, 1.0, points)?;
        tf.percentile = Some([lo, hi]);
        Ok(tf)
    }

    /// The transfer function with an absolute window for `v`: itself when
    /// its window is absolute; else its percentiles of `v`'s values above
    /// the minimum (every value if all are equal), from a sample of at most
    /// about a million voxels.
    pub fn resolve(&self, v: &ScalarVolume) -> Self {
        let Some([plo, phi]) = self.percentile else {
            return self.clone();
        };
        let (min, max) = v.value_range();
        let stride = (v.len() / (1 << 20)).max(1);
        let mut vals: Vec<f32> = (0..v.len())
            .step_by(stride)
            .map(|i| v.data().get(i))
            .filter(|x| *x > min)
            .collect();
        if vals.is_empty() {
            vals = vec![min, max];
        }
        vals.sort_by(f32::total_cmp);
        let at = |p: f32| {
            let k = ((p / 100.0) * (vals.len() - 1) as f32).round() as usize;
            vals[k.min(vals.len() - 1)]
        };
        let (mut lo, mut hi) = (at(plo), at(phi));
        if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
            // A (nearly) constant volume: any window that contains it.
            lo = min;
            hi = if max > min { max } else { min + 1.0 };
        }
        Self {
            lo,
            hi,
            points: self.points.clone(),
            percentile: None,
        }
    }

    /// RGBA in `[0, 1]⁴` for scalar `v`.
    pub fn eval(&self, v: f32) -> [f32; 4] {
        let x = ((v - self.lo) / (self.hi - self.lo)).clamp(0.0, 1.0);
        let pts = &self.points;
        let Some(first) = pts.first() else {
            return [0.0; 4];
        };
        if x <= first.x {
            return first.rgba;
        }
        for w in pts.windows(2) {
            if x <= w[1].x {
                let span = w[1].x - w[0].x;
                let t = if span > 0.0 { (x - w[0].x) / span } else { 1.0 };
                let mut out = [0.0; 4];
                for (i, o) in out.iter_mut().enumerate() {
                    *o = w[0].rgba[i] + t * (w[1].rgba[i] - w[0].rgba[i]);
                }
                return out;
            }
        }
        pts[pts.len() - 1].rgba
    }

    /// The default for the built-in phantom (u8 densities): transparent air
    /// and ventricles, a faint pink brain, orange features, a white skull.
    pub fn phantom() -> Self {
        Self {
            lo: 0.0,
            hi: 255.0,
            points: vec![
                pt(0.0, 0.0, 0.0, 0.0, 0.0),
                pt(0.12, 0.0, 0.0, 0.0, 0.0),
                pt(0.2, 0.9, 0.45, 0.4, 0.02),
                pt(0.25, 0.9, 0.5, 0.45, 0.02),
                pt(0.3, 1.0, 0.6, 0.1, 0.5),
                pt(0.4, 1.0, 0.7, 0.2, 0.6),
                pt(0.6, 0.95, 0.95, 0.9, 0.1),
                pt(1.0, 1.0, 1.0, 1.0, 0.12),
            ],
            percentile: None,
        }
    }

    /// CT skin: soft tissue around −500…100 HU, skin-coloured.
    pub fn ct_skin() -> Self {
        Self {
            lo: -1000.0,
            hi: 1000.0,
            points: vec![
                pt(0.0, 0.0, 0.0, 0.0, 0.0),
                pt(0.3, 0.0, 0.0, 0.0, 0.0),
                pt(0.4, 0.9, 0.6, 0.45, 0.15),
                pt(0.55, 0.95, 0.75, 0.6, 0.3),
                pt(1.0, 1.0, 0.9, 0.8, 0.3),
            ],
            percentile: None,
        }
    }

    /// CT bone: opaque white above about 300 HU.
    pub fn ct_bone() -> Self {
        Self {
            lo: -1000.0,
            hi: 2000.0,
            points: vec![
                pt(0.0, 0.0, 0.0, 0.0, 0.0),
                pt(0.42, 0.0, 0.0, 0.0, 0.0),
                pt(0.45, 0.9, 0.8, 0.6, 0.3),
                pt(0.6, 1.0, 1.0, 0.95, 0.8),
                pt(1.0, 1.0, 1.0, 1.0, 0.95),
            ],
            percentile: None,
        }
    }

    /// MRI head (T1, any intensity scale: the window is the 0–99.5th
    /// percentile of the values above the background): noise transparent,
    /// skin and scalp a skin-coloured surface, bright tissue opaque.
    pub fn mri_head() -> Self {
        Self {
            lo: 0.0,
            hi: 1.0,
            points: vec![
                pt(0.0, 0.0, 0.0, 0.0, 0.0),
                pt(0.12, 0.0, 0.0, 0.0, 0.0),
                pt(0.25, 0.85, 0.6, 0.5, 0.12),
                pt(0.45, 0.95, 0.78, 0.68, 0.35),
                pt(0.7, 1.0, 0.92, 0.85, 0.6),
                pt(1.0, 1.0, 1.0, 1.0, 0.8),
            ],
            percentile: Some([0.0, 99.5]),
        }
    }

    /// MRI brain (T1 of a skull-stripped brain such as `ch2bet`, any
    /// intensity scale: the 0–99.5th percentile window): CSF transparent,
    /// grey matter a translucent pink, white matter opaque cream.
    pub fn mri_brain() -> Self {
        Self {
            lo: 0.0,
            hi: 1.0,
            points: vec![
                pt(0.0, 0.0, 0.0, 0.0, 0.0),
                pt(0.3, 0.0, 0.0, 0.0, 0.0),
                pt(0.45, 0.9, 0.55, 0.55, 0.15),
                pt(0.65, 0.95, 0.7, 0.65, 0.35),
                pt(0.8, 1.0, 0.93, 0.82, 0.8),
                pt(1.0, 1.0, 0.97, 0.9, 0.9),
            ],
            percentile: Some([0.0, 99.5]),
        }
    }

    /// CT soft tissue (HU): air and lung transparent, fat a faint yellow,
    /// muscle and organs (0–100 HU) translucent red, bone a light shell.
    pub fn ct_soft() -> Self {
        Self {
            lo: -1000.0,
            hi: 1500.0,
            points: vec![
                pt(0.0, 0.0, 0.0, 0.0, 0.0),
                pt(0.3, 0.0, 0.0, 0.0, 0.0),
                pt(0.34, 0.95, 0.85, 0.5, 0.02),
                pt(0.38, 0.95, 0.85, 0.5, 0.02),
                pt(0.4, 0.8, 0.25, 0.2, 0.12),
                pt(0.44, 0.85, 0.35, 0.3, 0.18),
                pt(0.5, 0.9, 0.8, 0.7, 0.25),
                pt(0.6, 1.0, 0.98, 0.92, 0.6),
                pt(1.0, 1.0, 1.0, 1.0, 0.7),
            ],
            percentile: None,
        }
    }

    /// The presets' names, for help and errors.
    pub const PRESETS: [&'static str; 6] = [
        "phantom",
        "ct-skin",
        "ct-bone",
        "ct-soft",
        "mri-head",
        "mri-brain",
    ];

    /// A preset by name: one of [`TransferFunction::PRESETS`].
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "phantom" => Some(Self::phantom()),
            "ct-skin" => Some(Self::ct_skin()),
            "ct-bone" => Some(Self::ct_bone()),
            "ct-soft" => Some(Self::ct_soft()),
            "mri-head" => Some(Self::mri_head()),
            "mri-brain" => Some(Self::mri_brain()),
            _ => None,
        }
    }

    /// The text form:
    ///
    /// ```text
    /// 3dcrypt-tf 1
    /// window <lo> <hi>
    /// point <x> <r> <g> <b> <a>
    /// ...
    /// ```
    ///
    /// Blank lines and lines starting with `#` are ignored.
    pub fn to_text(&self) -> String {
        let mut s = match self.percentile {
            Some([lo, hi]) => format!("3dcrypt-tf 1\nwindow-percentile {lo} {hi}\n"),
            None => format!("3dcrypt-tf 1\nwindow {} {}\n", self.lo, self.hi),
        };
        for p in &self.points {
            s.push_str(&format!(
                "point {} {} {} {} {}\n",
                p.x, p.rgba[0], p.rgba[1], p.rgba[2], p.rgba[3]
            ));
        }
        s
    }

    /// Parses the text form (see [`TransferFunction::to_text`]).
    pub fn from_text(text: &str) -> Result<Self> {
        let bad =
            |line: usize, s: &str| Error::InvalidTransferFunction(format!("line {line}: {s}"));
        if text.len() > 1 << 16 {
            return Err(Error::InvalidTransferFunction(
                "file larger than 64 KiB".into(),
            ));
        }
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
        match lines.next() {
            Some((_, "3dcrypt-tf 1")) => {}
            Some((i, _)) => return Err(bad(i, "expected the header `3dcrypt-tf 1`")),
            None => return Err(Error::InvalidTransferFunction("empty".into())),
        }
        let mut window = None;
        let mut percentile = None;
        let mut points = Vec::new();
        for (i, line) in lines {
            let mut it = line.split_whitespace();
            let kw = it.next().unwrap_or_default();
            let nums: std::result::Result<Vec<f32>, _> = it.map(str::parse::<f32>).collect();
            let nums = nums.map_err(|_| bad(i, "not a number"))?;
            match (kw, nums.as_slice()) {
                ("window", [lo, hi]) => window = Some((*lo, *hi)),
                ("window-percentile", [lo, hi]) => percentile = Some((*lo, *hi)),
                ("window-percentile", _) => {
                    return Err(bad(i, "window-percentile needs two numbers"));
                }
                ("point", [x, r, g, b, a]) => points.push(pt(*x, *r, *g, *b, *a)),
                ("window", _) => return Err(bad(i, "window needs two numbers")),
                ("point", _) => return Err(bad(i, "point needs five numbers")),
                _ => return Err(bad(i, "unknown keyword")),
            }
        }
        match (window, percentile) {
            (Some((lo, hi)), None) => Self::new(lo, hi, points),
            (None, Some((lo, hi))) => Self::with_percentiles(lo, hi, points),
            (Some(_), Some(_)) => Err(Error::InvalidTransferFunction(
                "give either window or window-percentile, not both".into(),
            )),
            (None, None) => Err(Error::InvalidTransferFunction(
                "no window (or window-percentile) line".into(),
            )),
        }
    }
}
