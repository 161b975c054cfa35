//! Pre-classification ray casting and the three-party encrypted pipeline.
//!
//! **Not implemented yet** (issue: render-core). This crate is a placeholder
//! so that the workspace has its final shape; it exports nothing.
