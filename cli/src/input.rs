//! The outsourcer's input: a volume read and classified, its notes and
//! warnings printed.

use anyhow::Result;
use crypt3d_protocol::outsourcer;

use crate::{args::InputArgs, progress::Progress};

/// The warning before a volume is packed in the shared-e1 layout.
pub fn warn_if_shared(layout: crypt3d_format::Layout) {
    if layout == crypt3d_format::Layout::SharedE1 {
        eprintln!(
            "warning: the shared-e1 layout lets anyone holding the file learn every plaintext \
             difference (and so the whole volume, given one known voxel); use --layout per-voxel \
             for confidential data"
        );
    }
}

/// Checks the chosen input's looks (transfer function, shading) before any
/// expensive step, as reading it would check them first.
pub fn check_looks(a: &InputArgs) -> Result<()> {
    outsourcer::check_looks(&a.source()?, &a.looks.looks()?)?;
    Ok(())
}

/// Reads and classifies the chosen input (with a spinner).
pub fn load_classified(
    a: &InputArgs,
    progress: &Progress,
) -> Result<(crypt3d_render::Classified, Vec<(String, String)>)> {
    let source = a.source()?;
    let looks = a.looks.looks()?;
    let sp = progress.spinner("reading and classifying");
    let out = outsourcer::prepare(&source, &looks)?;
    sp.finish_and_clear();
    for note in &out.notes {
        eprintln!("note: {note}");
    }
    for w in &out.warnings {
        eprintln!("warning: {w}");
    }
    Ok((out.volume, out.metadata))
}
