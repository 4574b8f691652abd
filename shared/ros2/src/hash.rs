//! RIHS01 type hashes (REP 2016), computed from the type descriptions.
//!
//! The hash is SHA-256 over a JSON text: `{"type_description": T, "referenced_type_descriptions":
//! [R...]}`, with every referenced type once, sorted by name, each `{"type_name", "fields":
//! [{"name", "type": {"type_id", "capacity", "string_capacity", "nested_type_name"}}]}`, keys in
//! that order, separators `", "` and `": "` (Python's `json.dumps` defaults, which rosidl uses),
//! default values and comments left out. rmw_zenoh puts the hash in every data key and
//! liveliness token, and drops samples whose key does not match the subscriber's hash.

use crate::Distro;
use sha2::{Digest, Sha256};
use std::fmt::Write;

/// A field type id of `type_description_interfaces/msg/FieldType`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldType {
    /// `int32`.
    Int32,
    /// `uint32`.
    Uint32,
    /// `float64`.
    Double,
    /// `string`.
    String,
    /// A message type, by its ROS name.
    Nested(&'static str),
    /// An unbounded sequence of `string`.
    StringSeq,
    /// An unbounded sequence of `float64`.
    DoubleSeq,
}

impl FieldType {
    /// The id: the scalar's id, + 144 for an unbounded sequence.
    pub fn type_id(self) -> u8 {
        const UNBOUNDED_SEQUENCE: u8 = 144;
        match self {
            Self::Nested(_) => 1,
            Self::Int32 => 6,
            Self::Uint32 => 7,
            Self::Double => 11,
            Self::String => 17,
            Self::StringSeq => 17 + UNBOUNDED_SEQUENCE,
            Self::DoubleSeq => 11 + UNBOUNDED_SEQUENCE,
        }
    }

    fn nested(self) -> &'static str {
        match self {
            Self::Nested(n) => n,
            _ => "",
        }
    }
}

/// A message type description: its name and fields in IDL order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TypeDescription {
    /// ROS name, e.g. `std_msgs/msg/Header`.
    pub name: &'static str,
    /// `(name, type)` in declaration order.
    pub fields: &'static [(&'static str, FieldType)],
}

const TIME: TypeDescription = TypeDescription {
    name: "builtin_interfaces/msg/Time",
    fields: &[("sec", FieldType::Int32), ("nanosec", FieldType::Uint32)],
};
const HEADER: TypeDescription = TypeDescription {
    name: "std_msgs/msg/Header",
    fields: &[
        ("stamp", FieldType::Nested(TIME.name)),
        ("frame_id", FieldType::String),
    ],
};
const POINT: TypeDescription = TypeDescription {
    name: "geometry_msgs/msg/Point",
    fields: &[
        ("x", FieldType::Double),
        ("y", FieldType::Double),
        ("z", FieldType::Double),
    ],
};
const QUATERNION: TypeDescription = TypeDescription {
    name: "geometry_msgs/msg/Quaternion",
    fields: &[
        ("x", FieldType::Double),
        ("y", FieldType::Double),
        ("z", FieldType::Double),
        ("w", FieldType::Double),
    ],
};
const POSE: TypeDescription = TypeDescription {
    name: "geometry_msgs/msg/Pose",
    fields: &[
        ("position", FieldType::Nested(POINT.name)),
        ("orientation", FieldType::Nested(QUATERNION.name)),
    ],
};
/// `geometry_msgs/msg/PoseStamped`.
pub const POSE_STAMPED: TypeDescription = TypeDescription {
    name: "geometry_msgs/msg/PoseStamped",
    fields: &[
        ("header", FieldType::Nested(HEADER.name)),
        ("pose", FieldType::Nested(POSE.name)),
    ],
};
/// `sensor_msgs/msg/JointState`.
pub const JOINT_STATE: TypeDescription = TypeDescription {
    name: "sensor_msgs/msg/JointState",
    fields: &[
        ("header", FieldType::Nested(HEADER.name)),
        ("name", FieldType::StringSeq),
        ("position", FieldType::DoubleSeq),
        ("velocity", FieldType::DoubleSeq),
        ("effort", FieldType::DoubleSeq),
    ],
};

/// Every description this crate knows, for resolving nested names.
const ALL: &[TypeDescription] = &[
    TIME,
    HEADER,
    POINT,
    QUATERNION,
    POSE,
    POSE_STAMPED,
    JOINT_STATE,
];

fn lookup(name: &str) -> Option<&'static TypeDescription> {
    ALL.iter().find(|d| d.name == name)
}

fn collect(d: &TypeDescription, out: &mut Vec<&'static TypeDescription>) {
    for (_, t) in d.fields {
        if let FieldType::Nested(n) = t
            && let Some(r) = lookup(n)
            && !out.iter().any(|x| x.name == r.name)
        {
            out.push(r);
            collect(r, out);
        }
    }
}

fn write_description(s: &mut String, d: &TypeDescription) {
    // Names here are ASCII identifiers and slashes: nothing needs JSON escaping.
    let _ = write!(s, "{{\"type_name\": \"{}\", \"fields\": [", d.name);
    for (i, (name, t)) in d.fields.iter().enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        let _ = write!(
            s,
            "{{\"name\": \"{name}\", \"type\": {{\"type_id\": {}, \"capacity\": 0, \
             \"string_capacity\": 0, \"nested_type_name\": \"{}\"}}}}",
            t.type_id(),
            t.nested()
        );
    }
    s.push_str("]}");
}

/// The hashed JSON text of `d` and the types it references.
pub fn description_json(d: &TypeDescription) -> String {
    let mut refs = Vec::new();
    collect(d, &mut refs);
    refs.sort_by_key(|r| r.name);
    let mut s = String::from("{\"type_description\": ");
    write_description(&mut s, d);
    s.push_str(", \"referenced_type_descriptions\": [");
    for (i, r) in refs.iter().enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        write_description(&mut s, r);
    }
    s.push_str("]}");
    s
}

/// `RIHS01_<64 lowercase hex>` of `d`.
pub fn rihs01(d: &TypeDescription) -> String {
    let digest = Sha256::digest(description_json(d).as_bytes());
    let mut s = String::with_capacity(7 + 64);
    s.push_str("RIHS01_");
    for b in digest {
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// What rmw_zenoh of `distro` writes in the hash field of keys: the RIHS01 hash from Iron on;
/// Humble has no type hashes and its rmw_zenoh writes the fixed text `TypeHashNotSupported`.
pub fn type_hash_field(distro: Distro, d: &TypeDescription) -> String {
    match distro {
        Distro::Jazzy => rihs01(d),
        Distro::Humble => "TypeHashNotSupported".to_owned(),
    }
}

/// `geometry_msgs/msg/PoseStamped` → `geometry_msgs::msg::dds_::PoseStamped_`, the type name
/// rmw_zenoh puts in keys (the DDS-mangled name of the C++ type support).
pub fn dds_type_name(ros_name: &str) -> String {
    let mut parts: Vec<&str> = ros_name.split('/').collect();
    let last = parts.pop().unwrap_or_default();
    let mut s = parts.join("::");
    s.push_str("::dds_::");
    s.push_str(last);
    s.push('_');
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    // The values rmw_zenoh uses on Jazzy (the same on Humble's type store and in later distros:
    // these definitions have not changed), as seen in rmw_zenoh data keys and as the rosbags
    // type store computes them.
    const POSE_STAMPED_JAZZY: &str =
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8";
    const JOINT_STATE_JAZZY: &str =
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e";

    #[test]
    fn hashes_match_the_published_jazzy_values() {
        assert_eq!(rihs01(&POSE_STAMPED), POSE_STAMPED_JAZZY);
        assert_eq!(rihs01(&JOINT_STATE), JOINT_STATE_JAZZY);
        assert_eq!(
            type_hash_field(Distro::Jazzy, &POSE_STAMPED),
            POSE_STAMPED_JAZZY
        );
        assert_eq!(
            type_hash_field(Distro::Humble, &JOINT_STATE),
            "TypeHashNotSupported"
        );
    }

    #[test]
    fn referenced_types_are_sorted_and_unique() {
        let j = description_json(&POSE_STAMPED);
        let order = [
            "builtin_interfaces/msg/Time",
            "geometry_msgs/msg/Point",
            "geometry_msgs/msg/Pose\"",
            "geometry_msgs/msg/Quaternion",
            "std_msgs/msg/Header",
        ];
        let refs = &j[j.find("referenced_type_descriptions").unwrap_or(0)..];
        let at: Vec<usize> = order
            .iter()
            .map(|n| {
                refs.find(&format!("\"type_name\": \"{n}"))
                    .unwrap_or(usize::MAX)
            })
            .collect();
        assert!(at.windows(2).all(|w| w[0] < w[1]), "{at:?}");
        assert_eq!(j.matches("\"type_name\": ").count(), 6);
    }

    #[test]
    fn dds_names() {
        assert_eq!(
            dds_type_name("geometry_msgs/msg/PoseStamped"),
            "geometry_msgs::msg::dds_::PoseStamped_"
        );
        assert_eq!(
            dds_type_name("sensor_msgs/msg/JointState"),
            "sensor_msgs::msg::dds_::JointState_"
        );
    }
}
