//! dqdmp-ros2: dqdmp's poses and joint states as ordinary ROS 2 topics, wire-compatible with
//! `rmw_zenoh_cpp`, so `ros2 topic echo`, RViz and rosbag2 use them with no bridge.
//!
//! It *is*: the CDR encoding of the few messages dqdmp publishes ([`cdr`]), their RIHS01 type
//! hashes computed from the type descriptions ([`hash`]), the rmw_zenoh key, liveliness-token,
//! GID and attachment formats ([`graph`]), the `[ros2]` config section ([`config`]) and the
//! [`Mirror`] that republishes a service's own dqdmp samples as ROS topics on the service's
//! session. It *is not* a ROS client library: it publishes only, declares no subscriptions,
//! services or parameters, and needs no ROS installation.

pub mod cdr;
pub mod config;
pub mod graph;
pub mod hash;
pub mod mirror;

pub use config::{Distro, Ros2Config};
pub use mirror::{Mirror, Source, Topics, joint_state, panda_joint_names};

use thiserror::Error;

/// Why the mirror could not start or publish.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum Ros2Error {
    /// The `[ros2]` section is invalid.
    #[error("[ros2]: {0}")]
    Config(String),
    /// A key expression could not be built.
    #[error("key {key:?}: {reason}")]
    Key {
        /// The key.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// An attachment is not rmw_zenoh's.
    #[error("attachment: {0}")]
    Attachment(String),
    /// Zenoh refused an operation.
    #[error("zenoh: {0}")]
    Zenoh(String),
}

impl Ros2Error {
    pub(crate) fn zenoh(e: impl std::fmt::Display) -> Self {
        Self::Zenoh(e.to_string())
    }
}
