//! dqdmp-skills (placeholder header, replaced by the crate's work).
