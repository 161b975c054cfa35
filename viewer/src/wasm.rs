//! The WebAssembly face of [`ViewerKey`], as the page's script calls it.
//! Errors come back as JavaScript `Error`s whose message is the
//! [`Error`](crate::Error)'s sentence.

use crypt3d_render::{NamedView, ViewSpec, messages::MessageLayout};
use wasm_bindgen::prelude::*;

use crate::{Pending, ViewerKey};

fn js(e: crate::Error) -> JsError {
    JsError::new(&e.to_string())
}

/// Pixels as opaque RGBA bytes, row after row, for `ImageData`.
fn opaque_rgba(pixels: &[[u8; 4]]) -> Vec<u8> {
    pixels
        .iter()
        .flat_map(|p| [p[0], p[1], p[2], 255])
        .collect()
}

/// A user's key in the page, with at most one request pending. Call
/// `free()` when done: the key is zeroized then.
#[wasm_bindgen]
#[derive(Debug)]
pub struct Viewer {
    key: ViewerKey,
    pending: Option<Pending>,
}

#[wasm_bindgen]
impl Viewer {
    /// Reads the key file's bytes and zeroizes them (the caller's copy
    /// included: wasm-bindgen copies a `&mut [u8]` back).
    #[wasm_bindgen(constructor)]
    pub fn new(key_file: &mut [u8]) -> Result<Viewer, JsError> {
        let key = ViewerKey::from_bytes(key_file);
        zeroize::Zeroize::zeroize(key_file);
        Ok(Viewer {
            key: key.map_err(js)?,
            pending: None,
        })
    }

    /// The user's id.
    pub fn user(&self) -> String {
        self.key.user().to_string()
    }

    /// The user's certificate, hex of its DER (the request header).
    pub fn cert_hex(&self) -> String {
        crate::signing::hex(self.key.cert_der())
    }

    /// A request's signature, hex of its DER.
    pub fn sign(&self, audience: &str, method: &str, path: &str, time: f64, body: &[u8]) -> String {
        // Unix seconds from Date.now(): whole and far below 2^53.
        let time = if time.is_finite() && time > 0.0 {
            time as u64
        } else {
            0
        };
        self.key.sign(audience, method, path, time, body)
    }

    /// A render request's bytes for the named view turned by `azimuth`
    /// and raised by `elevation` degrees, `size`² pixels, of a volume of
    /// `dims` voxels spaced `spacing` oriented `orientation`, in the
    /// per-voxel layout or the shared one (which says where its colour is
    /// pre-decrypted); the request is kept pending. `seed`: 32 random bytes
    /// (zeroized).
    #[allow(clippy::too_many_arguments)]
    pub fn request(
        &mut self,
        named: &str,
        azimuth: f64,
        elevation: f64,
        size: u32,
        dims: Vec<u32>,
        spacing: Vec<f32>,
        orientation: Option<String>,
        per_voxel: bool,
        seed: &mut [u8],
    ) -> Result<Vec<u8>, JsError> {
        let named = NamedView::from_name(named)
            .ok_or_else(|| JsError::new(&format!("there is no view named {named:?}")))?;
        let dims: [u32; 3] = dims
            .try_into()
            .map_err(|_| JsError::new("a volume has three dimensions"))?;
        let spacing: [f32; 3] = spacing
            .try_into()
            .map_err(|_| JsError::new("a volume has three spacings"))?;
        let mut s = [0u8; 32];
        if seed.len() != 32 {
            return Err(JsError::new("the seed is 32 bytes"));
        }
        s.copy_from_slice(seed);
        zeroize::Zeroize::zeroize(seed);
        let spec = ViewSpec {
            named,
            azimuth,
            elevation,
            width: size,
            height: size,
            ..ViewSpec::default()
        };
        let (bytes, pending) = self
            .key
            .request(
                &spec,
                dims,
                spacing,
                orientation.as_deref(),
                if per_voxel {
                    MessageLayout::PerVoxelE1
                } else {
                    MessageLayout::SharedE1
                },
                &mut s,
            )
            .map_err(js)?;
        self.pending = Some(pending);
        Ok(bytes)
    }

    /// Whether the pending request needs the public cloud's pixels.
    pub fn needs_pixels(&self) -> bool {
        self.pending.as_ref().is_some_and(Pending::per_pixel)
    }

    /// Checks that the image (and pixels) answer the pending request, before
    /// any decryption: its number of pixels. The request stays pending,
    /// for [`Viewer::assemble`].
    pub fn check(&self, image: &[u8], pixels: Option<Vec<u8>>) -> Result<u32, JsError> {
        let pending = self
            .pending
            .as_ref()
            .ok_or_else(|| js(crate::Error::NoPendingRequest))?;
        let n = self
            .key
            .check(pending, image, pixels.as_deref())
            .map_err(js)?;
        u32::try_from(n).map_err(|_| JsError::new("the image has too many pixels"))
    }

    /// The pixels `start..end` of the image, in its own (permuted) order,
    /// decrypted over a black background: opaque RGBA bytes. Needs no
    /// pending request: each Web Worker of the page, holding the key,
    /// decrypts one part; [`Viewer::assemble`] of the parts, in order, on
    /// the viewer that made the request makes the image.
    pub fn decrypt_part(
        &self,
        image: &[u8],
        pixels: Option<Vec<u8>>,
        start: u32,
        end: u32,
    ) -> Result<Vec<u8>, JsError> {
        let part = self
            .key
            .decrypt_part(
                image,
                pixels.as_deref(),
                start as usize,
                end as usize,
                [0, 0, 0],
            )
            .map_err(js)?;
        Ok(opaque_rgba(&part))
    }

    /// The image from every pixel's RGBA bytes in the image's order (the
    /// parts of [`Viewer::decrypt_part`] concatenated): the permutation
    /// undone, row-major RGBA for `ImageData`. The pending request is
    /// used up, whatever the outcome.
    pub fn assemble(&mut self, rgba: &[u8]) -> Result<Vec<u8>, JsError> {
        let pending = self
            .pending
            .take()
            .ok_or_else(|| js(crate::Error::NoPendingRequest))?;
        if !rgba.len().is_multiple_of(4) {
            return Err(JsError::new("the decrypted pixels are not RGBA"));
        }
        let pixels = rgba
            .chunks_exact(4)
            .map(|p| [p[0], p[1], p[2], p[3]])
            .collect();
        Ok(opaque_rgba(&pending.assemble(pixels).map_err(js)?.pixels))
    }

    /// Decrypts the pending request's image (and pixels) over a black
    /// background: opaque RGBA bytes, row-major, for `ImageData` (the
    /// colours the CLI's `decrypt` writes to its RGB PNG). The pending
    /// request is used up, whatever the outcome.
    pub fn decrypt(&mut self, image: &[u8], pixels: Option<Vec<u8>>) -> Result<Vec<u8>, JsError> {
        let pending = self
            .pending
            .take()
            .ok_or_else(|| js(crate::Error::NoPendingRequest))?;
        let img = self
            .key
            .decrypt(pending, image, pixels.as_deref(), [0, 0, 0])
            .map_err(js)?;
        Ok(opaque_rgba(&img.pixels))
    }
}
