//! User ids and volume names become file names: keep them plain.

use crate::{Error, Result};

/// Checks a user id or volume name: 1 to 64 characters of ASCII letters,
/// digits, `-`, `_` or `.`, not starting with `.`.
pub fn check_name(s: &str, what: &'static str) -> Result<()> {
    let ok = !s.is_empty()
        && s.len() <= 64
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.')
        && !s.starts_with('.');
    if ok {
        Ok(())
    } else {
        Err(Error::InvalidName {
            what,
            name: s.chars().take(80).collect(),
        })
    }
}
