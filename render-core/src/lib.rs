#![doc = include_str!("../README.md")]
#![forbid(unsafe_code)]
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod attack;
mod camera;
mod classify;
mod composite;
mod error;
#[doc(hidden)]
#[allow(clippy::expect_used, clippy::panic, missing_docs)]
pub mod fuzzing;
mod image;
mod limits;
pub mod messages;
mod orientation;
mod par;
pub mod parties;
mod permutation;
mod phantom;
mod render;
pub mod sampling;
mod seal;
mod transfer;
pub mod views;
mod volume;

pub use camera::{Camera, MAX_IMAGE_SIDE, Projection, View};
pub use classify::{Classified, OpacityCounts, Shading, associate, classify, gradient};
pub use composite::{Compositor, finish_pixel};
pub use error::{Error, Result, Work};
pub use image::{Image, difference, psnr};
pub use limits::RenderLimits;
pub use orientation::{DEFAULT_DISTANCE, DEFAULT_FOV_DEGREES, NamedView, Orientation, ViewSpec};
pub use par::{set_threads, threads};
pub use permutation::{PermutationSeed, permutation};
pub use phantom::{density, head_hu, head_phantom, shepp_logan};
pub use render::{RenderOptions, render_float, render_integer};
pub use seal::{SEALED_SEED_BYTES, SealError, SealPublicKey, SealSecretKey};
pub use transfer::{ControlPoint, TransferFunction};
pub use volume::{ScalarData, ScalarVolume};
