//! Versioned on-disk format for encrypted volumes.
//!
//! **Not implemented yet** (issue: volume-format). This crate is a placeholder
//! so that the workspace has its final shape; it exports nothing.
