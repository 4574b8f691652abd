//! The `[ros2]` section of the configuration file.

use crate::Ros2Error;
use serde::Deserialize;

/// Which ROS 2 distribution the subscribers run: it decides the type-hash field of the keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Distro {
    /// Jazzy (and later): RIHS01 type hashes.
    #[default]
    Jazzy,
    /// Humble: no type hashes (`TypeHashNotSupported`).
    Humble,
}

/// `[ros2]`: the ROS 2 mirror of a service's topics (off by default).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    /// Publish the ROS 2 topics (also turned on by `--ros2`).
    pub enabled: bool,
    /// `ROS_DOMAIN_ID` of the ROS 2 side.
    pub domain_id: u32,
    /// Namespace of the topics and of the mirror's node.
    pub namespace: String,
    /// Distribution of the subscribers.
    pub distro: Distro,
    /// Rate of `joint_states`, Hz.
    pub joint_state_rate_hz: f64,
    /// `frame_id` of the arms' `tcp_pose` (the robot world frame the arm states are in).
    pub world_frame: String,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Self {
            enabled: false,
            domain_id: 0,
            namespace: "/dqdmp".to_owned(),
            distro: Distro::Jazzy,
            joint_state_rate_hz: 100.0,
            world_frame: "world".to_owned(),
        }
    }
}

impl Ros2Config {
    /// Checks the namespace, the rate and the frame name.
    pub fn validate(&self) -> Result<(), Ros2Error> {
        crate::graph::validate_namespace(&self.namespace)?;
        if !(self.joint_state_rate_hz > 0.0 && self.joint_state_rate_hz <= 1000.0) {
            return Err(Ros2Error::Config(format!(
                "joint_state_rate_hz = {}: must be in (0, 1000]",
                self.joint_state_rate_hz
            )));
        }
        dqdmp_msgs::validate_name(&self.world_frame)
            .map_err(|e| Ros2Error::Config(format!("world_frame: {e}")))?;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_parsing() {
        let d = Ros2Config::default();
        assert!(!d.enabled);
        assert_eq!(d.domain_id, 0);
        assert_eq!(d.namespace, "/dqdmp");
        assert_eq!(d.distro, Distro::Jazzy);
        assert_eq!(d.joint_state_rate_hz, 100.0);
        d.validate().unwrap();
        let c: Ros2Config =
            toml::from_str("enabled = true\ndomain_id = 7\ndistro = \"humble\"\n").unwrap();
        assert!(c.enabled);
        assert_eq!(c.domain_id, 7);
        assert_eq!(c.distro, Distro::Humble);
        assert_eq!(c.namespace, "/dqdmp");
        assert!(toml::from_str::<Ros2Config>("enable = true\n").is_err());
        assert!(toml::from_str::<Ros2Config>("distro = \"iron\"\n").is_err());
        let slow = Ros2Config {
            joint_state_rate_hz: 0.0,
            ..Ros2Config::default()
        };
        assert!(slow.validate().is_err());
        let bad_ns = Ros2Config {
            namespace: "dqdmp".into(),
            ..Ros2Config::default()
        };
        assert!(bad_ns.validate().is_err());
    }
}
