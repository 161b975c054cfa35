//! Entry point of the `messages` fuzz target, shared with the test that
//! replays its committed corpus. Returns normally on every input; a panic is
//! a bug. Not a stable API.

use crate::messages::{
    EncryptedImage, Message, PartialRender, PartialRenderReader, PartialRenderWriter,
    PixelPredecryptionRequest, PredecryptedPixels, RenderRequest,
};

/// Size limit of both decoders below.
const LIMIT: usize = 1 << 20;

fn round_trip<M: Message + PartialEq + core::fmt::Debug>(data: &[u8]) {
    if let Ok(m) = M::decode(data, LIMIT) {
        let again = m.encode().expect("a decoded message re-encodes");
        let m2 = M::decode(&again, LIMIT).expect("a re-encoded message decodes");
        assert_eq!(m, m2);
    }
}

/// The streamed reader accepts exactly what the whole-message decoder
/// accepts, with the same content, whatever the batch size; the streamed
/// writer reproduces the whole encoding byte for byte.
fn streamed_matches_whole(data: &[u8], batch: usize) {
    if data.len() > LIMIT {
        return;
    }
    let whole = PartialRender::decode(data, LIMIT);
    let streamed = (|| -> crate::Result<PartialRender> {
        let mut r = PartialRenderReader::new(data, LIMIT as u64)?;
        let head = r.head().clone();
        let (mut samples, mut buf) = (Vec::new(), Vec::new());
        while r.rays_left() > 0 {
            r.read_rays(batch, &mut buf)?;
            samples.extend_from_slice(&buf);
        }
        r.finish()?;
        PartialRender::new(head, samples)
    })();
    match (&whole, &streamed) {
        (Ok(a), Ok(b)) => assert_eq!(a, b),
        (Err(_), Err(_)) => {}
        (a, b) => panic!("whole decoder: {a:?}; streamed: {b:?}"),
    }
    if let Ok(pr) = whole {
        let mut w = PartialRenderWriter::new(pr.head(), Vec::new()).expect("a valid head writes");
        let per = pr.head().sample_bytes();
        let mut off = 0;
        for l in pr.head().ray_lengths() {
            let n = *l as usize * per;
            w.write_ray(&pr.samples()[off..off + n])
                .expect("a valid ray writes");
            off += n;
        }
        let bytes = w.finish().expect("all rays written");
        assert_eq!(bytes, pr.encode().expect("a decoded message re-encodes"));
    }
}

/// Decodes `data` as each message type; whatever decodes must re-encode
/// and decode to itself.
pub fn messages(data: &[u8]) {
    all_types(data);
    // Also with the magic of each type forced, so the fuzzer reaches the bodies.
    for magic in [*b"3DRQ", *b"3DPR", *b"3DEI", *b"3DPP", *b"3DPX"] {
        let mut d = Vec::with_capacity(data.len() + 6);
        d.extend_from_slice(&magic);
        d.extend_from_slice(&crate::messages::MESSAGE_VERSION.to_le_bytes());
        d.extend_from_slice(data);
        all_types(&d);
        streamed_matches_whole(&d, 1 + data.first().map_or(0, |b| usize::from(*b % 4)));
    }
    streamed_matches_whole(data, 2);
    attach_never_panics(data);
}

fn all_types(data: &[u8]) {
    round_trip::<RenderRequest>(data);
    round_trip::<PartialRender>(data);
    round_trip::<EncryptedImage>(data);
    round_trip::<PixelPredecryptionRequest>(data);
    round_trip::<PredecryptedPixels>(data);
}

/// An image and pixels decoded from the two halves of the input: attaching
/// either succeeds with a valid image or refuses, never panics.
fn attach_never_panics(data: &[u8]) {
    let mid = data.first().map_or(0, |b| usize::from(*b)).min(data.len());
    let (a, b) = data.split_at(mid);
    if let (Ok(mut img), Ok(px)) = (
        EncryptedImage::decode(a, LIMIT),
        PredecryptedPixels::decode(b, LIMIT),
    ) && img.attach_pixels(px).is_ok()
    {
        // Still valid: its encoding decodes to itself.
        let again = img.encode().expect("an attached image encodes");
        let back = EncryptedImage::decode(&again, 2 * LIMIT).expect("an attached image is valid");
        assert_eq!(back, img);
    }
}
