//! dqdmp-mocap (placeholder header, replaced by the crate's work).
