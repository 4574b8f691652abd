//! dqdmp-runtime (placeholder header, replaced by the crate's work).
