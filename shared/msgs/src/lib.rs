//! dqdmp-msgs: the wire contract of dqdmp — key expressions and payload types.
//!
//! This crate *is* the only place that knows key strings ([`keys`]) and payload layouts
//! ([`types`], encoded by [`codec`]): services build every key with [`Keys`] and every payload
//! with [`encode`] / [`decode`]. It *is not* a transport: it opens no session and spawns nothing
//! (that is `dqdmp-runtime`), and it holds no behaviour beyond validation.
//!
//! # Wire format
//! Every payload is `[version: u8] ++ postcard(value)`, published with the Zenoh encoding
//! `application/postcard;dqdmp/<Name>/<version>` (see [`encoding`]). Postcard writes integers as
//! LEB128 varints (zig-zag for signed), `f64` as 8 little-endian bytes, strings and sequences
//! as a varint length then the items, `Option` as a `0`/`1` byte then the value, enums as a
//! varint variant index then the fields, and fixed arrays (`[f64; 8]`) as their items with no
//! length. Field order is the declaration order. The README's "Wire protocol" section spells out
//! each type byte by byte.
//!
//! Decoding never panics: sizes, the version byte, trailing bytes, finiteness, unit norm of
//! every pose and name syntax are checked, each failure a typed [`DecodeError`].

pub mod codec;
pub mod keys;
#[cfg(feature = "openapi")]
pub mod openapi;
pub mod types;

pub use codec::{
    DecodeError, ENCODING_PREFIX, EncodeError, MAX_PAYLOAD_LEN, MAX_UPLOAD_LEN, Payload,
    ValidationError, decode, decode_reply, decode_sample, encode, encoding, encoding_matches,
    is_ident, schema,
};
pub use keys::{
    ArmControlOp, DEFAULT_ROOT, Key, KeyError, Keys, MAX_NAME_LEN, NAME_PATTERN, is_name_byte,
    validate_name,
};
pub use types::*;

/// The wall clock as UNIX nanoseconds (0 if the clock is before 1970), for the `*_ns` fields.
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// The wall clock as UNIX milliseconds (0 if the clock is before 1970), for the `*_unix_ms`
/// fields.
pub fn unix_ms() -> u64 {
    unix_ns() / 1_000_000
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests;
