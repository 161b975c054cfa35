//! What long work will cost, said before it starts.

use crypt3d_protocol::{human_bytes, public::RenderEstimate};

/// `3 min 20 s`, `12.4 s`, `0.35 s`.
pub fn duration(s: f64) -> String {
    if s >= 3600.0 {
        format!(
            "{} h {} min",
            (s / 3600.0) as u64,
            ((s % 3600.0) / 60.0) as u64
        )
    } else if s >= 60.0 {
        format!("{} min {} s", (s / 60.0) as u64, (s % 60.0) as u64)
    } else if s >= 10.0 {
        format!("{s:.0} s")
    } else {
        format!("{s:.2} s")
    }
}

/// `1,234,567`.
pub fn count(n: u64) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// One line on a render's work, estimated time and outputs.
pub fn render(e: &RenderEstimate) -> String {
    format!(
        "render: {} rays, {} samples; about {} on this machine (timed on {} samples); \
         partial render {}, encrypted image {}",
        count(e.plan.rays),
        count(e.plan.samples),
        duration(e.seconds()),
        count(e.calibration.0),
        human_bytes(e.plan.partial_bytes),
        human_bytes(e.plan.image_bytes)
    )
}

/// A refusal for too many samples, with the option that raises the limit.
pub fn raise_hint(e: anyhow::Error, option: &str) -> anyhow::Error {
    let s = e.to_string();
    if s.contains("samples exceed") {
        anyhow::anyhow!("{s}; or raise {option}")
    } else {
        e
    }
}

/// One line on what `pack` will encrypt and write.
pub fn pack(v: &crypt3d_render::Classified, layout: crypt3d_format::Layout, bytes: u64) -> String {
    let n = v.voxels.len() as u64;
    let per = match layout {
        crypt3d_format::Layout::SharedE1 => "one multiplication",
        crypt3d_format::Layout::PerVoxelE1 => "two fixed-base exponentiations per instance",
    };
    format!(
        "pack: {} voxels ({}x{}x{}), {per} each; volume file {}",
        count(n),
        v.dims[0],
        v.dims[1],
        v.dims[2],
        human_bytes(bytes)
    )
}

/// One line on a render another machine (the public cloud) will do: the
/// rays and samples, counted here from the volume's public header (the
/// public cloud checks them against its own limit); and the samples.
pub fn remote_render(
    view: &crypt3d_render::View,
    dims: [u32; 3],
    spacing: [f32; 3],
    orientation: crypt3d_render::Orientation,
) -> anyhow::Result<(String, u64)> {
    let grid = crypt3d_render::sampling::Grid::new(dims.map(|d| d as usize), spacing)?
        .with_orientation(orientation);
    let samples = crypt3d_render::sampling::count_samples(view, &grid, u32::MAX);
    let line = format!(
        "render: {} rays, {} samples at the public cloud",
        count(view.pixels() as u64),
        count(samples)
    );
    Ok((line, samples))
}

/// Says once, on stderr, how long long work will take, from its pace over
/// its first second (or its first items, if they take longer): "store:
/// about 3 min 20 s more for 110,592 voxels (timed on the first 1,536)".
/// Fed by the work's progress callback, timed from its first report (a
/// wait in a queue before it does not count); prints nothing for work done
/// within a second, and nothing after the first line. Printed above a bar
/// when one is given.
#[derive(Debug)]
pub struct Pace {
    what: &'static str,
    unit: &'static str,
    first: Option<(std::time::Instant, u64)>,
    said: bool,
    bar: Option<indicatif::ProgressBar>,
}

impl Pace {
    /// Starts timing `what` (a step's name), counted in `unit`s.
    pub fn new(
        what: &'static str,
        unit: &'static str,
        bar: Option<&indicatif::ProgressBar>,
    ) -> Self {
        Self {
            what,
            unit,
            first: None,
            said: false,
            bar: bar.cloned(),
        }
    }

    /// `done` of `total` units are done; returns the line when it is said.
    pub fn update(&mut self, done: u64, total: u64) -> Option<String> {
        let (t0, d0) = *self.first.get_or_insert((std::time::Instant::now(), done));
        let line = self.line(
            done.saturating_sub(d0),
            total.saturating_sub(d0),
            t0.elapsed().as_secs_f64(),
        )?;
        self.said = true;
        match &self.bar {
            Some(b) => b.suspend(|| eprintln!("{line}")),
            None => eprintln!("{line}"),
        }
        Some(line)
    }

    fn line(&self, done: u64, total: u64, elapsed: f64) -> Option<String> {
        if self.said || done == 0 || done >= total || elapsed < 1.0 {
            return None;
        }
        let left = elapsed / done as f64 * (total - done) as f64;
        Some(format!(
            "{}: about {} more for {} {} (timed on the first {})",
            self.what,
            duration(left),
            count(total),
            self.unit,
            count(done)
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pace_says_once_after_a_second_from_the_pace_so_far() {
        let p = Pace::new("store", "voxels", None);
        assert_eq!(p.line(10, 100, 0.5), None, "said within the first second");
        assert_eq!(p.line(0, 100, 5.0), None, "said before any progress");
        assert_eq!(p.line(100, 100, 5.0), None, "said when done");
        assert_eq!(
            p.line(25, 100, 2.0).as_deref(),
            Some("store: about 6.00 s more for 100 voxels (timed on the first 25)")
        );
        let mut p = p;
        p.said = true;
        assert_eq!(p.line(50, 100, 3.0), None, "said twice");
    }
}
