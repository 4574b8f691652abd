//! dqdmp-filter (placeholder header, replaced by the crate's work).
