//! dqdmp-msgs (placeholder header, replaced by the crate's work).
