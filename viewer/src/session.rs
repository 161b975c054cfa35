//! A loaded viewer key: requests and decryption, over every modulus size.

use crypt3d_core::{EnrolmentId, Fingerprint, KeySize, UserKey};
use crypt3d_render::{
    Image, Orientation, SealPublicKey, ViewSpec,
    messages::{
        ColourPredecryption, EncryptedImage, Message, MessageError, MessageLayout,
        PredecryptedPixels,
    },
    parties::{ImageUser, PendingRequest},
    sampling::physical_extent,
};
use p384::{ecdsa::SigningKey, pkcs8::DecodePrivateKey};
use rand_chacha::{ChaCha20Rng, rand_core::SeedableRng};
use zeroize::Zeroize;

use crate::{Error, Result, keyfile, signing};

/// Largest encrypted image or pixel message the page decodes (a 4096²
/// image at 3072 bits is far below).
pub const MAX_MESSAGE: usize = 1 << 30;

/// The colour key, at its size (a key of each supported
/// [`KeySize`] has its own type).
enum Colour {
    B1024(Box<UserKey<34>>),
    B2048(Box<UserKey<66>>),
    B3072(Box<UserKey<98>>),
}

/// A user's viewer key, loaded: its secrets (colour key, signing key) are
/// zeroized when it is dropped.
pub struct ViewerKey {
    user: String,
    colour: Colour,
    opacity_params: Fingerprint,
    enrolment: EnrolmentId,
    seal: SealPublicKey,
    cert_der: Vec<u8>,
    signing: SigningKey,
}

impl core::fmt::Debug for ViewerKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ViewerKey")
            .field("user", &self.user)
            .finish_non_exhaustive()
    }
}

/// A request sent, kept until its image comes back (its permutation seed
/// is zeroized when dropped).
#[derive(Debug)]
pub struct Pending {
    request: PendingRequest,
    per_pixel: bool,
}

impl Pending {
    /// Whether the image's colour is pre-decrypted per pixel (the public
    /// cloud's pixels are then needed too).
    pub fn per_pixel(&self) -> bool {
        self.per_pixel
    }

    /// The request's permutation seed: the page keeps it, and it never
    /// leaves it (the request carries it sealed to the public cloud).
    pub fn seed(&self) -> &[u8; 32] {
        &self.request.seed.0
    }
}

impl Drop for Pending {
    fn drop(&mut self) {
        self.request.seed.0.zeroize();
    }
}

fn open<const W: usize>(bytes: &[u8]) -> Result<(keyfile::ViewerKeyFile<W>, SigningKey)> {
    let f = keyfile::decode::<W>(bytes)?;
    let signing =
        SigningKey::from_pkcs8_der(&f.signing_key_pkcs8).map_err(|_| Error::BadSigningKey)?;
    Ok((f, signing))
}

impl ViewerKey {
    /// Reads a viewer key file's bytes.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        macro_rules! load {
            ($w:literal, $variant:ident) => {{
                let (f, signing) = open::<$w>(bytes)?;
                let keyfile::ViewerKeyFile {
                    user,
                    colour,
                    opacity_params,
                    enrolment,
                    seal,
                    cert_der,
                    ..
                } = f;
                (
                    user,
                    Colour::$variant(Box::new(colour)),
                    (opacity_params, enrolment),
                    seal,
                    cert_der,
                    signing,
                )
            }};
        }
        let bits = keyfile::check(bytes)?;
        let size = KeySize::from_modulus_bits(bits).ok_or(Error::UnsupportedModulus(bits))?;
        let (user, colour, (opacity_params, enrolment), seal, cert_der, signing) = match size {
            KeySize::N1024 => load!(34, B1024),
            KeySize::N2048 => load!(66, B2048),
            KeySize::N3072 => load!(98, B3072),
            // A size a later crypt3d-core adds, that this viewer predates.
            _ => return Err(Error::UnsupportedModulus(bits)),
        };
        if cert_der.is_empty() {
            return Err(Error::BadSigningKey);
        }
        // Re-checked: the file is untrusted bytes.
        let seal = SealPublicKey::from_bytes(seal.to_bytes()).map_err(|_| Error::Corrupted)?;
        Ok(Self {
            user,
            colour,
            opacity_params,
            enrolment,
            seal,
            cert_der,
            signing,
        })
    }

    /// The user's id.
    pub fn user(&self) -> &str {
        &self.user
    }

    /// The size of the keys.
    pub fn key_size(&self) -> KeySize {
        match self.colour {
            Colour::B1024(_) => KeySize::N1024,
            Colour::B2048(_) => KeySize::N2048,
            Colour::B3072(_) => KeySize::N3072,
        }
    }

    /// The modulus size of the keys, in bits.
    pub fn modulus_bits(&self) -> u32 {
        self.key_size().modulus_bits()
    }

    /// The user's certificate (DER).
    pub fn cert_der(&self) -> &[u8] {
        &self.cert_der
    }

    /// A request's signature ([`signing::sign`]).
    pub fn sign(&self, audience: &str, method: &str, path: &str, time: u64, body: &[u8]) -> String {
        signing::sign(&self.signing, audience, method, path, time, body)
    }

    /// A render request for the view `spec` of a volume of `dims` voxels
    /// spaced `spacing` and oriented `orientation` (its text form; `None`:
    /// the identity), with the colour pre-decrypted per pixel (a per-voxel
    /// volume) or per sample; `seed` seeds the permutation and the request
    /// id (32 bytes from the browser's `crypto.getRandomValues`, zeroized
    /// here).
    pub fn request(
        &self,
        spec: &ViewSpec,
        dims: [u32; 3],
        spacing: [f32; 3],
        orientation: Option<&str>,
        layout: MessageLayout,
        seed: &mut [u8; 32],
    ) -> Result<(Vec<u8>, Pending)> {
        let orientation = match orientation {
            None => Orientation::default(),
            Some(t) => Orientation::from_text(t).map_err(|e| Error::View(e.to_string()))?,
        };
        let view = spec.view(physical_extent(dims, spacing), &orientation);
        view.validate().map_err(|e| Error::View(e.to_string()))?;
        let mut rng = ChaCha20Rng::from_seed(*seed);
        seed.zeroize();
        let mode = ColourPredecryption::default_for(layout);
        let per_pixel = mode == ColourPredecryption::PerPixel;
        let made = match &self.colour {
            Colour::B1024(k) => ImageUser::new(&self.user, k, self.opacity_params, self.enrolment)
                .with_seal_key(self.seal)
                .request_with(view, mode, &mut rng),
            Colour::B2048(k) => ImageUser::new(&self.user, k, self.opacity_params, self.enrolment)
                .with_seal_key(self.seal)
                .request_with(view, mode, &mut rng),
            Colour::B3072(k) => ImageUser::new(&self.user, k, self.opacity_params, self.enrolment)
                .with_seal_key(self.seal)
                .request_with(view, mode, &mut rng),
        };
        let (req, pending) = made.map_err(|e| Error::View(e.to_string()))?;
        let bytes = req.encode().map_err(|e| Error::View(e.to_string()))?;
        Ok((
            bytes,
            Pending {
                request: pending,
                per_pixel,
            },
        ))
    }

    /// Decrypts the image answering `pending` (and, per pixel, the public
    /// cloud's pre-decrypted pixels) over `background`: the same pixels
    /// as the CLI's `decrypt`. The image must answer exactly the request
    /// `pending` was made with (its id and digest), or it is refused
    /// before any decryption. The same as [`ViewerKey::check`], then
    /// [`ViewerKey::decrypt_part`] of every pixel, then
    /// [`Pending::assemble`].
    pub fn decrypt(
        &self,
        pending: Pending,
        image: &[u8],
        pixels: Option<&[u8]>,
        background: [u8; 3],
    ) -> Result<Image> {
        let img = open_image(image, pixels)?;
        let n = self.check_image(&pending, &img)?;
        let part = self.decrypt_range(&img, 0..n, background)?;
        pending.assemble(part)
    }

    /// Checks that the image (and pixels) answer exactly the request
    /// `pending` was made with, before any decryption: its number of
    /// pixels.
    pub fn check(&self, pending: &Pending, image: &[u8], pixels: Option<&[u8]>) -> Result<usize> {
        self.check_image(pending, &open_image(image, pixels)?)
    }

    fn check_image(&self, pending: &Pending, img: &EncryptedImage) -> Result<usize> {
        let r = match &self.colour {
            Colour::B1024(k) => self
                .user_for(k)
                .check_answer::<16, 32>(img, &pending.request),
            Colour::B2048(k) => self
                .user_for(k)
                .check_answer::<32, 64>(img, &pending.request),
            Colour::B3072(k) => self
                .user_for(k)
                .check_answer::<48, 96>(img, &pending.request),
        };
        r.map_err(image_error)?;
        Ok(img.transmittance().len())
    }

    /// The pixels `start..end` of the image, in its (permuted) order,
    /// decrypted over `background`: a part of [`ViewerKey::decrypt`] that
    /// needs no pending request, so that each Web Worker of the page,
    /// holding the key, decrypts one part. Only
    /// [`Pending::assemble`] of every part, after [`ViewerKey::check`],
    /// makes the image.
    pub fn decrypt_part(
        &self,
        image: &[u8],
        pixels: Option<&[u8]>,
        start: usize,
        end: usize,
        background: [u8; 3],
    ) -> Result<Vec<[u8; 4]>> {
        self.decrypt_range(&open_image(image, pixels)?, start..end, background)
    }

    fn decrypt_range(
        &self,
        img: &EncryptedImage,
        range: core::ops::Range<usize>,
        background: [u8; 3],
    ) -> Result<Vec<[u8; 4]>> {
        let r = match &self.colour {
            Colour::B1024(k) => self
                .user_for(k)
                .decrypt_pixels::<16, 32>(img, range, background),
            Colour::B2048(k) => self
                .user_for(k)
                .decrypt_pixels::<32, 64>(img, range, background),
            Colour::B3072(k) => self
                .user_for(k)
                .decrypt_pixels::<48, 96>(img, range, background),
        };
        r.map_err(image_error)
    }

    fn user_for<'k, const W: usize>(&'k self, key: &'k UserKey<W>) -> ImageUser<'k, W> {
        ImageUser::new(&self.user, key, self.opacity_params, self.enrolment)
    }
}

impl Pending {
    /// The image from every pixel in the image's order
    /// ([`ViewerKey::decrypt_part`]s concatenated in order): the
    /// permutation undone. The request is used up.
    pub fn assemble(self, pixels: Vec<[u8; 4]>) -> Result<Image> {
        self.request.assemble(pixels).map_err(image_error)
    }
}

/// The encrypted image, with the public cloud's pixels attached when it
/// needs them.
fn open_image(image: &[u8], pixels: Option<&[u8]>) -> Result<EncryptedImage> {
    let bad = |e: MessageError| Error::Image(e.to_string());
    let mut img = EncryptedImage::decode(image, MAX_MESSAGE).map_err(|e| match e {
        crypt3d_render::Error::Message(m) => bad(m),
        other => Error::Image(other.to_string()),
    })?;
    match (pixels, img.pixels_detached()) {
        (Some(p), true) => {
            let p = PredecryptedPixels::decode(p, MAX_MESSAGE)
                .map_err(|e| Error::Image(e.to_string()))?;
            img.attach_pixels(p)
                .map_err(|e| Error::Image(e.to_string()))?;
        }
        (None, true) => {
            return Err(Error::Image(
                "it needs the public cloud's pre-decrypted pixels".into(),
            ));
        }
        (Some(_), false) => {
            return Err(Error::Image(
                "pixels were sent for an image that has its own".into(),
            ));
        }
        (None, false) => {}
    }
    Ok(img)
}

/// A decryption failure is the wrong key; anything else is the image's.
fn image_error(e: crypt3d_render::Error) -> Error {
    match e {
        crypt3d_render::Error::Crypto(crypt3d_core::Error::Decryption) => Error::WrongKey,
        other => Error::Image(other.to_string()),
    }
}
