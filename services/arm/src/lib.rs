//! dqdmp-arm (placeholder header, replaced by the crate's work).
