//! The wire codec shared by every payload: one version byte, then the postcard body.
//!
//! Decoding is total: any byte string gives either a valid value or a [`DecodeError`], never a
//! panic (fuzzed with proptest). Values are validated after parsing: floats finite, poses unit
//! dual quaternions, names well formed, no trailing bytes.

use crate::keys::MAX_NAME_LEN;
use dqdmp_dq::{DqError, Udq};
use serde::{Serialize, de::DeserializeOwned};
use std::cell::Cell;
use thiserror::Error;
use zenoh::bytes::Encoding;

/// No payload may exceed this many bytes unless its type says otherwise ([`Payload::MAX_LEN`]).
pub const MAX_PAYLOAD_LEN: usize = 256 * 1024;

/// Largest encoded demonstration upload or plot: the gateway's default HTTP body limit, so
/// every upload the HTTP API accepts also fits a Zenoh query (Zenoh fragments it).
pub const MAX_UPLOAD_LEN: usize = 16 * 1024 * 1024;

/// Longest accepted free-text field (messages, owner ids, JSON reports), in bytes.
pub const MAX_TEXT_LEN: usize = 64 * 1024;

/// Encoding prefix (MIME-like) of every dqdmp payload.
pub const ENCODING_PREFIX: &str = "application/postcard";

/// A message type on the wire.
pub trait Payload: Serialize + DeserializeOwned {
    /// Schema name, e.g. `Pose`; the full schema is `dqdmp/<NAME>/<VERSION>`.
    const NAME: &'static str;
    /// Format version, written as the first byte of every encoding.
    const VERSION: u8;
    /// Largest accepted encoding, bytes. Streamed types keep the small default, so a corrupt
    /// or hostile sample cannot make a subscriber buffer megabytes; file uploads raise it.
    const MAX_LEN: usize = MAX_PAYLOAD_LEN;
    /// Checks what serde cannot: finiteness, ranges, name syntax.
    fn validate(&self) -> Result<(), ValidationError>;
}

/// A decoded value that breaks a rule.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum ValidationError {
    /// A float field is NaN or infinite.
    #[error("field {field} is not finite")]
    NonFinite {
        /// Field path.
        field: &'static str,
    },
    /// A field is out of its documented range or malformed.
    #[error("field {field}: {reason}")]
    Invalid {
        /// Field path.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// Why bytes could not be decoded as a payload.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// Zero bytes (not even a version byte).
    #[error("empty payload")]
    Empty,
    /// More bytes than any valid payload has.
    #[error("payload of {len} bytes exceeds the limit of {max}")]
    TooLarge {
        /// Received length.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// The version byte is not the one this build reads.
    #[error("unsupported {schema} format version {found} (this build reads {expected})")]
    Version {
        /// Schema name of the expected type.
        schema: &'static str,
        /// Version byte found.
        found: u8,
        /// Version this build reads.
        expected: u8,
    },
    /// The body is not a postcard encoding of the type (truncated, bad varint, bad UTF-8, bad
    /// enum tag, ...).
    #[error("malformed {schema} body: {reason}")]
    Malformed {
        /// Schema name of the expected type.
        schema: &'static str,
        /// Postcard's diagnosis.
        reason: String,
    },
    /// Bytes left over after a complete value.
    #[error("{count} trailing bytes after a complete {schema}")]
    TrailingBytes {
        /// Schema name of the expected type.
        schema: &'static str,
        /// Number of extra bytes.
        count: usize,
    },
    /// A pose is not a unit dual quaternion (or not finite).
    #[error("invalid pose: {0}")]
    Pose(#[from] DqError),
    /// A value breaks a field rule.
    #[error(transparent)]
    Invalid(#[from] ValidationError),
    /// The sample's encoding names another schema.
    #[error("encoding {found:?} is not {expected:?}")]
    WrongEncoding {
        /// The encoding on the sample.
        found: String,
        /// The encoding this type is published with.
        expected: String,
    },
}

/// Why a value could not be encoded (it would not decode).
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum EncodeError {
    /// The value breaks a field rule.
    #[error(transparent)]
    Invalid(#[from] ValidationError),
    /// The encoding exceeds the type's [`Payload::MAX_LEN`].
    #[error("encoded payload of {len} bytes exceeds the limit of {max}")]
    TooLarge {
        /// Encoded length.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// Postcard failed (does not happen for our types; kept typed rather than panicking).
    #[error("postcard: {0}")]
    Postcard(String),
}

/// A query reply's payload: `Ok` bytes decoded as `T`, `Err` bytes as the queryable's
/// [`crate::ErrorReply`], given back as `code: message`.
pub fn decode_reply<T: Payload>(reply: Result<&[u8], &[u8]>) -> Result<T, String> {
    match reply {
        Ok(b) => decode::<T>(b).map_err(|e| format!("undecodable reply: {e}")),
        Err(b) => match decode::<crate::ErrorReply>(b) {
            Ok(er) => Err(format!("{}: {}", er.code, er.message)),
            Err(e) => Err(format!("undecodable error reply: {e}")),
        },
    }
}

/// `dqdmp/<NAME>/<VERSION>`, e.g. `dqdmp/Pose/1`.
pub fn schema<T: Payload>() -> String {
    format!("dqdmp/{}/{}", T::NAME, T::VERSION)
}

/// The Zenoh encoding every sample of `T` carries: `application/postcard;dqdmp/<NAME>/<VERSION>`.
pub fn encoding<T: Payload>() -> Encoding {
    Encoding::from(format!("{ENCODING_PREFIX};{}", schema::<T>()))
}

/// Validates and encodes `value`.
pub fn encode<T: Payload>(value: &T) -> Result<Vec<u8>, EncodeError> {
    value.validate()?;
    let out = postcard::to_extend(value, vec![T::VERSION])
        .map_err(|e| EncodeError::Postcard(e.to_string()))?;
    if out.len() > T::MAX_LEN {
        return Err(EncodeError::TooLarge {
            len: out.len(),
            max: T::MAX_LEN,
        });
    }
    Ok(out)
}

/// Decodes and validates a `T` from exactly `bytes`.
pub fn decode<T: Payload>(bytes: &[u8]) -> Result<T, DecodeError> {
    let (&version, body) = bytes.split_first().ok_or(DecodeError::Empty)?;
    if bytes.len() > T::MAX_LEN {
        return Err(DecodeError::TooLarge {
            len: bytes.len(),
            max: T::MAX_LEN,
        });
    }
    if version != T::VERSION {
        return Err(DecodeError::Version {
            schema: T::NAME,
            found: version,
            expected: T::VERSION,
        });
    }
    POSE_ERROR.set(None);
    let (value, rest) =
        postcard::take_from_bytes::<T>(body).map_err(|e| match POSE_ERROR.take() {
            Some(dq) => DecodeError::Pose(dq),
            None => DecodeError::Malformed {
                schema: T::NAME,
                reason: e.to_string(),
            },
        })?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes {
            schema: T::NAME,
            count: rest.len(),
        });
    }
    value.validate()?;
    Ok(value)
}

/// Whether an encoding may carry a `T`: exactly `T`'s encoding, or no encoding at all (the
/// default `zenoh/bytes`, as sent by a bare client), in which case the version byte decides.
pub fn encoding_matches<T: Payload>(found: &Encoding) -> bool {
    *found == Encoding::default() || *found == encoding::<T>()
}

/// Decodes a Zenoh sample's payload as a `T`, checking its encoding first.
pub fn decode_sample<T: Payload>(sample: &zenoh::sample::Sample) -> Result<T, DecodeError> {
    if !encoding_matches::<T>(sample.encoding()) {
        return Err(DecodeError::WrongEncoding {
            found: sample.encoding().to_string(),
            expected: encoding::<T>().to_string(),
        });
    }
    decode(&sample.payload().to_bytes())
}

thread_local! {
    /// The typed reason of the last pose rejected during deserialisation on this thread.
    /// Postcard keeps only "custom error" from serde; this keeps the [`DqError`], so a caller
    /// learns *why* a pose was refused (non-finite vs. non-unit). Decoding is synchronous, so
    /// the cell is set and read within one [`decode`] call.
    static POSE_ERROR: Cell<Option<DqError>> = const { Cell::new(None) };
}

fn pose_from_wire<E: serde::de::Error>(a: [f64; 8]) -> Result<Udq, E> {
    // The wire carries f64 exactly, so the default 1e-6 tolerance only absorbs the sender's
    // own rounding; anything further off is a bug or corruption, not noise.
    Udq::try_from_array(a).map_err(|e| {
        let msg = e.to_string();
        POSE_ERROR.set(Some(e));
        E::custom(msg)
    })
}

/// serde adapter: a [`Udq`] as `[f64; 8]`, keeping the typed rejection reason.
pub(crate) mod udq_wire {
    use super::*;
    use serde::{Deserialize, Deserializer, Serializer};

    pub(crate) fn serialize<S: Serializer>(x: &Udq, s: S) -> Result<S::Ok, S::Error> {
        x.to_array().serialize(s)
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Udq, D::Error> {
        pose_from_wire(<[f64; 8]>::deserialize(d)?)
    }
}

/// serde adapter: an `Option<Udq>` as `Option<[f64; 8]>`.
pub(crate) mod udq_wire_opt {
    use super::*;
    use serde::{Deserialize, Deserializer, Serializer};

    pub(crate) fn serialize<S: Serializer>(x: &Option<Udq>, s: S) -> Result<S::Ok, S::Error> {
        x.map(|u| u.to_array()).serialize(s)
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Udq>, D::Error> {
        <Option<[f64; 8]>>::deserialize(d)?
            .map(pose_from_wire)
            .transpose()
    }
}

pub(crate) fn finite(field: &'static str, x: f64) -> Result<(), ValidationError> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(ValidationError::NonFinite { field })
    }
}

pub(crate) fn finite_all(field: &'static str, xs: &[f64]) -> Result<(), ValidationError> {
    xs.iter().try_for_each(|&x| finite(field, x))
}

pub(crate) fn non_negative(field: &'static str, x: f64) -> Result<(), ValidationError> {
    finite(field, x)?;
    if x >= 0.0 {
        Ok(())
    } else {
        Err(ValidationError::Invalid {
            field,
            reason: format!("{x} is negative"),
        })
    }
}

pub(crate) fn positive(field: &'static str, x: f64) -> Result<(), ValidationError> {
    finite(field, x)?;
    if x > 0.0 {
        Ok(())
    } else {
        Err(ValidationError::Invalid {
            field,
            reason: format!("{x} is not positive"),
        })
    }
}

/// A name that also appears in keys (arm, body, skill, frame): see [`crate::keys::validate_name`].
pub(crate) fn name(field: &'static str, s: &str) -> Result<(), ValidationError> {
    crate::keys::validate_name(s).map_err(|_| ValidationError::Invalid {
        field,
        reason: format!("{s:?} is not a name (1..={MAX_NAME_LEN} chars of [A-Za-z0-9_.-])"),
    })
}

/// Whether `s` is an identifier ([`ident`]): what an id field of a payload may hold.
pub fn is_ident(s: &str) -> bool {
    !s.is_empty() && s.len() <= 128 && s.bytes().all(|b| b.is_ascii_graphic())
}

/// An identifier such as a command owner (`teleop/filter.host1`) or a libfranka error name:
/// 1 to 128 bytes of printable ASCII without spaces.
pub(crate) fn ident(field: &'static str, s: &str) -> Result<(), ValidationError> {
    if is_ident(s) {
        Ok(())
    } else {
        Err(ValidationError::Invalid {
            field,
            reason: format!("{s:?} is not 1..=128 printable ASCII characters"),
        })
    }
}

/// Free text (messages, JSON): bounded length, no control characters except newline and tab.
pub(crate) fn text(field: &'static str, s: &str) -> Result<(), ValidationError> {
    if s.len() > MAX_TEXT_LEN {
        return Err(ValidationError::Invalid {
            field,
            reason: format!("{} bytes exceed {MAX_TEXT_LEN}", s.len()),
        });
    }
    if s.chars().any(|c| c.is_control() && c != '\n' && c != '\t') {
        return Err(ValidationError::Invalid {
            field,
            reason: "contains control characters".into(),
        });
    }
    Ok(())
}

/// User-given free text (a demonstration's name): bounded length only. The service decides
/// what it accepts; the wire must not refuse what the service stored.
pub(crate) fn bounded(field: &'static str, s: &str) -> Result<(), ValidationError> {
    if s.len() > MAX_TEXT_LEN {
        return Err(ValidationError::Invalid {
            field,
            reason: format!("{} bytes exceed {MAX_TEXT_LEN}", s.len()),
        });
    }
    Ok(())
}
