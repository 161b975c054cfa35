//! Entry point of the `messages` fuzz target, shared with the test that
//! replays its committed corpus. Returns normally on every input; a panic is
//! a bug. Not a stable API.

use crate::messages::{EncryptedImage, Message, PartialRender, RenderRequest};

fn round_trip<M: Message + PartialEq + core::fmt::Debug>(data: &[u8]) {
    if let Ok(m) = M::decode(data, 1 << 20) {
        let again = m.encode().expect("a decoded message re-encodes");
        let m2 = M::decode(&again, 1 << 20).expect("a re-encoded message decodes");
        assert_eq!(m, m2);
    }
}

/// Decodes `data` as each message type; whatever decodes must re-encode
/// and decode to itself.
pub fn messages(data: &[u8]) {
    round_trip::<RenderRequest>(data);
    round_trip::<PartialRender>(data);
    round_trip::<EncryptedImage>(data);
    // Also with the magic of each type forced, so the fuzzer reaches the bodies.
    for magic in [*b"3DRQ", *b"3DPR", *b"3DEI"] {
        let mut d = Vec::with_capacity(data.len() + 6);
        d.extend_from_slice(&magic);
        d.extend_from_slice(&crate::messages::MESSAGE_VERSION.to_le_bytes());
        d.extend_from_slice(data);
        round_trip::<RenderRequest>(&d);
        round_trip::<PartialRender>(&d);
        round_trip::<EncryptedImage>(&d);
    }
}
