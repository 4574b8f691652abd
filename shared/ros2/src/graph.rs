//! The Zenoh side of a ROS 2 entity as rmw_zenoh writes it: data keys, liveliness tokens, the
//! QoS field, the publisher GID and the per-sample attachment.
//!
//! These are ROS key strings, not dqdmp keys, so they live here rather than in `dqdmp-msgs`.
//!
//! - Data key: `<domain>/<topic without leading or trailing slash>/<dds type>/<type hash>`.
//! - Node token: `@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>`.
//! - Publisher token: `@ros2_lv/<domain>/<zid>/<nid>/<id>/MP/<enclave>/<namespace>/<node>/
//!   <topic>/<dds type>/<type hash>/<qos>`, where each name has its `/` replaced by `%`.
//! - GID: XXH3-128 of the token's key, low 64 bits then high 64 bits, each little-endian.
//! - Attachment: zenoh-ext serialization of `(i64 sequence, i64 source timestamp ns,
//!   [u8; 16] gid)`: 8 + 8 bytes little-endian, then the array as a sequence (LEB128 length
//!   `0x10`, 16 bytes): 33 bytes.

use crate::Ros2Error;

/// The liveliness admin space of rmw_zenoh.
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// The QoS field of a publisher token for reliable, volatile, keep-last 10 (rclcpp's default
/// profile): rmw_zenoh writes only the values that differ from its own defaults (reliable,
/// volatile, keep-last 42, infinite deadline, lifespan and lease, automatic liveliness), as
/// `reliability:durability:history,depth:deadline_s,ns:lifespan_s,ns:liveliness,lease_s,ns`.
pub const QOS_RELIABLE_VOLATILE_DEPTH_10: &str = "::,10:,:,:,,";

/// rmw_zenoh's name mangling inside a token: `/` becomes `%` so that a name is one key chunk.
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// The data key of `topic`.
pub fn data_key(domain_id: u32, topic: &str, dds_type: &str, type_hash: &str) -> String {
    format!(
        "{domain_id}/{}/{dds_type}/{type_hash}",
        topic.trim_matches('/')
    )
}

/// A ROS 2 node as seen in the graph.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeIdentity {
    /// Domain id.
    pub domain_id: u32,
    /// The Zenoh session id, as Zenoh prints it (lowercase hex).
    pub zid: String,
    /// Node id, unique within the session.
    pub nid: u64,
    /// Namespace, e.g. `/dqdmp`.
    pub namespace: String,
    /// Node name, e.g. `mocap`.
    pub name: String,
}

impl NodeIdentity {
    fn prefix(&self, id: u64, kind: &str) -> String {
        // The enclave is `/` unless security enclaves are in use.
        format!(
            "{ADMIN_SPACE}/{}/{}/{}/{id}/{kind}/%/{}/{}",
            self.domain_id,
            self.zid,
            self.nid,
            mangle(&self.namespace),
            mangle(&self.name)
        )
    }

    /// The node's liveliness key (`ros2 node list`).
    pub fn node_token(&self) -> String {
        self.prefix(self.nid, "NN")
    }

    /// The liveliness key of publisher `id` of this node on `topic` (`ros2 topic list`).
    pub fn publisher_token(
        &self,
        id: u64,
        topic: &str,
        dds_type: &str,
        type_hash: &str,
        qos: &str,
    ) -> String {
        format!(
            "{}/{}/{}/{}/{qos}",
            self.prefix(id, "MP"),
            mangle(topic),
            mangle(dds_type),
            mangle(type_hash)
        )
    }
}

/// The 16-byte GID rmw_zenoh derives from an entity's liveliness key.
pub fn gid(liveliness_key: &str) -> [u8; 16] {
    // rmw_zenoh copies low64 then high64 in the memory order of a little-endian machine: the
    // little-endian bytes of the 128-bit value.
    xxhash_rust::xxh3::xxh3_128(liveliness_key.as_bytes()).to_le_bytes()
}

/// The per-sample attachment rmw_zenoh requires on every publication.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// Per-publisher counter from 1.
    pub sequence_number: i64,
    /// When the sample was published, UNIX ns.
    pub source_timestamp: i64,
    /// The publisher's GID.
    pub source_gid: [u8; 16],
}

/// Size of an encoded [`Attachment`].
pub const ATTACHMENT_LEN: usize = 8 + 8 + 1 + 16;

impl Attachment {
    /// The zenoh-ext serialization.
    pub fn encode(&self) -> [u8; ATTACHMENT_LEN] {
        let mut b = [0u8; ATTACHMENT_LEN];
        b[..8].copy_from_slice(&self.sequence_number.to_le_bytes());
        b[8..16].copy_from_slice(&self.source_timestamp.to_le_bytes());
        b[16] = 16; // LEB128 sequence length of the GID array
        b[17..].copy_from_slice(&self.source_gid);
        b
    }

    /// Parses an attachment (for tests and tools that listen to ROS publishers).
    pub fn decode(b: &[u8]) -> Result<Self, Ros2Error> {
        let bad = |why: &str| Ros2Error::Attachment(why.to_owned());
        if b.len() != ATTACHMENT_LEN {
            return Err(bad("length is not 33"));
        }
        if b[16] != 16 {
            return Err(bad("GID is not a 16-byte sequence"));
        }
        let i64_at = |i: usize| -> Result<i64, Ros2Error> {
            Ok(i64::from_le_bytes(
                b[i..i + 8].try_into().map_err(|_| bad("short"))?,
            ))
        };
        Ok(Self {
            sequence_number: i64_at(0)?,
            source_timestamp: i64_at(8)?,
            source_gid: b[17..].try_into().map_err(|_| bad("short"))?,
        })
    }
}

/// A dqdmp name (`[A-Za-z0-9_.-]{1,64}`) as a ROS topic-name token (`[A-Za-z_][A-Za-z0-9_]*`):
/// `.` and `-` become `_`, and a leading digit gets a `_` in front. `wrist_r` stays `wrist_r`.
pub fn ros_token(name: &str) -> String {
    let mut s: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    if s.chars().next().is_none_or(|c| c.is_ascii_digit()) {
        s.insert(0, '_');
    }
    s
}

/// Checks a ROS namespace: absolute, tokens of `[A-Za-z_][A-Za-z0-9_]*`, no trailing `/`.
pub fn validate_namespace(ns: &str) -> Result<(), Ros2Error> {
    let bad = |why: &str| Ros2Error::Config(format!("namespace {ns:?}: {why}"));
    let rest = ns
        .strip_prefix('/')
        .ok_or_else(|| bad("must start with /"))?;
    if rest.is_empty() {
        return Err(bad(
            "the root namespace / is not supported; use e.g. /dqdmp",
        ));
    }
    for token in rest.split('/') {
        let mut chars = token.chars();
        match chars.next() {
            None => return Err(bad("empty token")),
            Some(c) if !(c.is_ascii_alphabetic() || c == '_') => {
                return Err(bad("a token must start with a letter or _"));
            }
            _ => {}
        }
        if !chars.all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return Err(bad("only letters, digits and _ are allowed"));
        }
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn node() -> NodeIdentity {
        NodeIdentity {
            domain_id: 0,
            zid: "a1b2c3".into(),
            nid: 4,
            namespace: "/dqdmp".into(),
            name: "mocap".into(),
        }
    }

    #[test]
    fn data_key_strips_slashes() {
        assert_eq!(
            data_key(
                0,
                "/dqdmp/mocap/tool0/pose",
                "geometry_msgs::msg::dds_::PoseStamped_",
                "RIHS01_10f3"
            ),
            "0/dqdmp/mocap/tool0/pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_10f3"
        );
    }

    #[test]
    fn tokens_have_rmw_zenoh_layout() {
        let n = node();
        assert_eq!(n.node_token(), "@ros2_lv/0/a1b2c3/4/4/NN/%/%dqdmp/mocap");
        assert_eq!(
            n.publisher_token(
                7,
                "/dqdmp/joint_states",
                "sensor_msgs::msg::dds_::JointState_",
                "RIHS01_a13e",
                QOS_RELIABLE_VOLATILE_DEPTH_10
            ),
            "@ros2_lv/0/a1b2c3/4/7/MP/%/%dqdmp/mocap/%dqdmp%joint_states/\
             sensor_msgs::msg::dds_::JointState_/RIHS01_a13e/::,10:,:,:,,"
        );
    }

    #[test]
    fn attachment_layout_round_trips() {
        let a = Attachment {
            sequence_number: 1,
            source_timestamp: 0x0102_0304_0506_0708,
            source_gid: core::array::from_fn(|i| i as u8),
        };
        let b = a.encode();
        assert_eq!(&b[..8], &[1, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(&b[8..16], &[8, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(b[16], 0x10);
        assert_eq!(b[17], 0);
        assert_eq!(b[32], 15);
        assert_eq!(Attachment::decode(&b).unwrap(), a);
        assert!(Attachment::decode(&b[..32]).is_err());
    }

    #[test]
    fn gid_is_xxh3_128_low_then_high() {
        // Reference values of the final XXH3-128 (the Python xxhash binding of libxxhash 0.8),
        // at the lengths of the short and long input paths.
        let token = "@ros2_lv/0/a1b2c3/4/7/MP/%/%dqdmp/mocap/%dqdmp%mocap%left%pose/\
                     geometry_msgs::msg::dds_::PoseStamped_/\
                     RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8/\
                     ::,10:,:,:,,";
        assert_eq!(token.len(), 186);
        let long = "x".repeat(300);
        for (input, want) in [
            ("", 0x99aa_06d3_0147_98d8_6001_c324_468d_497f_u128),
            (
                "@ros2_lv/0/a1b2c3/4/4/NN/%/%dqdmp/mocap",
                0x33c3_860a_9fd0_d8e1_4e1a_39a5_a1e3_f338,
            ),
            (token, 0xb78f_a5ee_9054_4131_1165_2ddc_6e2b_5a0b),
            (long.as_str(), 0x1252_37ea_2ad7_bc7a_a5d1_b460_7dc8_3554),
        ] {
            assert_eq!(gid(input), want.to_le_bytes(), "{} bytes", input.len());
        }
    }

    #[test]
    fn names_become_ros_tokens() {
        assert_eq!(ros_token("wrist_r"), "wrist_r");
        assert_eq!(ros_token("tool-0.a"), "tool_0_a");
        assert_eq!(ros_token("0tool"), "_0tool");
    }

    #[test]
    fn namespaces_are_checked() {
        validate_namespace("/dqdmp").unwrap();
        validate_namespace("/lab_2/dqdmp").unwrap();
        for bad in ["dqdmp", "/", "/dqdmp/", "/2x", "/a-b", "/a//b"] {
            assert!(validate_namespace(bad).is_err(), "{bad}");
        }
    }
}
