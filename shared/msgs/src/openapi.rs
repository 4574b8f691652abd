//! The OpenAPI schemas of the request fields whose rules this crate checks (names, the arms of
//! a demonstration, file formats), built from the same constants as the checks, so that the
//! document the gateway serves cannot drift from what a request is refused for. Each is the
//! `schema_with` of its field.

use crate::keys::{MAX_NAME_LEN, NAME_PATTERN};
use crate::types::{ArmFile, DEMO_NAME_PATTERN, MAX_DEMO_ARMS, MAX_DEMO_NAME_CHARS};
use utoipa::openapi::schema::{
    AdditionalProperties, Array, ArrayBuilder, Object, ObjectBuilder, SchemaType, Type,
};
use utoipa::openapi::{Ref, RefOr, Schema};

/// A string of `1..=max_len` characters matching `pattern`.
fn text(max_len: usize, pattern: &str, description: String) -> Object {
    ObjectBuilder::new()
        .schema_type(Type::String)
        .min_length(Some(1))
        .max_length(Some(max_len))
        .pattern(Some(pattern))
        .description(Some(description))
        .build()
}

/// A name that also appears in keys (arm, body, skill): [`crate::keys::validate_name`].
pub fn name() -> Object {
    text(
        MAX_NAME_LEN,
        NAME_PATTERN,
        format!("1 to {MAX_NAME_LEN} characters of letters, digits, '_', '-', '.'"),
    )
}

/// A demonstration or recording name: [`crate::validate_demo_name`].
pub fn demo_name() -> Object {
    text(
        MAX_DEMO_NAME_CHARS,
        DEMO_NAME_PATTERN,
        format!("free text of 1 to {MAX_DEMO_NAME_CHARS} characters, not only blanks"),
    )
}

/// `ArmFile.format`: one of [`ArmFile::FORMATS`].
pub fn format() -> Object {
    ObjectBuilder::new()
        .schema_type(Type::String)
        .enum_values(Some(ArmFile::FORMATS))
        .build()
}

/// `CreateDemonstration.arms`: arm name → file, 1 to [`MAX_DEMO_ARMS`] arms.
pub fn arm_files() -> Object {
    ObjectBuilder::new()
        .schema_type(Type::Object)
        .property_names(Some(name()))
        .additional_properties(Some(AdditionalProperties::RefOr(RefOr::Ref(
            Ref::from_schema_name("ArmFile"),
        ))))
        .min_properties(Some(1))
        .max_properties(Some(MAX_DEMO_ARMS))
        .description(Some(format!(
            "arm name -> file, 1 to {MAX_DEMO_ARMS} arms (left, right)"
        )))
        .build()
}

/// `StartRecording.arms`: 1 to [`MAX_DEMO_ARMS`] distinct names (null: both arms).
pub fn arm_list() -> Array {
    ArrayBuilder::new()
        .schema_type(SchemaType::from_iter([Type::Array, Type::Null]))
        .items(name())
        .min_items(Some(1))
        .max_items(Some(MAX_DEMO_ARMS))
        .unique_items(true)
        .build()
}

/// `StartRecording.bodies`: arm name → body name, 1 to [`MAX_DEMO_ARMS`] arms (null: the
/// arms' own names).
pub fn bodies() -> Object {
    ObjectBuilder::new()
        .schema_type(SchemaType::from_iter([Type::Object, Type::Null]))
        .property_names(Some(name()))
        .additional_properties(Some(AdditionalProperties::RefOr(RefOr::T(Schema::Object(
            name(),
        )))))
        .min_properties(Some(1))
        .max_properties(Some(MAX_DEMO_ARMS))
        .build()
}
