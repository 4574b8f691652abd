//! dqdmp-gateway (placeholder header, replaced by the crate's work).
