//! dqdmp-dmp (placeholder header, replaced by the crate's work).
