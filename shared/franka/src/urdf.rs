//! The robot's URDF (`GetRobotModel`) as a kinematic chain: the seven revolute joints from the
//! base to the flange with their origins, axes and limits, and which arm it describes.

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

/// Why a URDF is not a Franka arm this client can use.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum UrdfError {
    /// Not a URDF.
    #[error("the robot model does not parse as URDF: {0}")]
    Parse(String),
    /// A URDF, but not a seven-joint serial arm.
    #[error("the robot model is not a seven-joint arm: {0}")]
    Chain(String),
}

/// Which arm the model describes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ArmKind {
    /// Franka Emika Panda.
    Panda,
    /// Franka Research 3.
    Fr3,
}

impl ArmKind {
    /// `"panda"` or `"fr3"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Panda => "panda",
            Self::Fr3 => "fr3",
        }
    }
}

/// One revolute joint of the chain.
#[derive(Clone, Debug, PartialEq)]
pub struct ChainJoint {
    /// Its name in the URDF.
    pub name: String,
    /// Fixed transforms from the previous joint's frame up to this joint's frame.
    pub origin: Isometry3<f64>,
    /// Rotation axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Lower position limit [rad].
    pub lower: f64,
    /// Upper position limit [rad].
    pub upper: f64,
    /// Velocity limit [rad/s].
    pub velocity: f64,
}

/// The arm as the URDF describes it.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmModel {
    /// The URDF's robot name.
    pub robot: String,
    /// Which arm.
    pub kind: ArmKind,
    /// The seven joints, base first.
    pub joints: Vec<ChainJoint>,
    /// From the last joint's frame to the flange.
    pub flange: Isometry3<f64>,
}

/// Largest URDF this parser reads: a robot model is tens of kB.
pub const MAX_URDF_LEN: usize = 4 << 20;

fn pose(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = p.xyz.0;
    let [r, pi, ya] = p.rpy.0;
    // URDF's rpy is fixed-axis roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll).
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, pi, ya),
    )
}

impl ArmModel {
    /// Reads the chain from the base to the flange (the link after the seventh joint that a
    /// fixed joint named `*joint8` leads to, else the seventh joint's own frame).
    pub fn parse(urdf: &str) -> Result<Self, UrdfError> {
        if urdf.len() > MAX_URDF_LEN {
            return Err(UrdfError::Parse(format!(
                "{} bytes, more than {MAX_URDF_LEN}",
                urdf.len()
            )));
        }
        let robot = urdf_rs::read_from_string(urdf).map_err(|e| UrdfError::Parse(e.to_string()))?;
        let moving = |j: &urdf_rs::Joint| {
            matches!(
                j.joint_type,
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous
            )
        };
        let by_child = |link: &str| robot.joints.iter().find(|j| j.child.link == link);
        // The tip: a revolute joint below which no revolute joint hangs. Walking up from it
        // collects the arm's joints and skips side branches (sensors, accelerometers).
        let below = |link: &str| -> bool {
            robot.joints.iter().filter(|j| moving(j)).any(|j| {
                let mut l = j.parent.link.as_str();
                for _ in 0..robot.joints.len() {
                    if l == link {
                        return true;
                    }
                    match by_child(l) {
                        Some(p) => l = p.parent.link.as_str(),
                        None => break,
                    }
                }
                false
            })
        };
        let tips: Vec<&urdf_rs::Joint> = robot
            .joints
            .iter()
            .filter(|j| moving(j) && !below(&j.child.link))
            .collect();
        let [tip] = tips.as_slice() else {
            return Err(UrdfError::Chain(format!(
                "{} chain ends, expected one",
                tips.len()
            )));
        };
        let mut path = vec![*tip];
        let mut link = tip.parent.link.as_str();
        while let Some(j) = by_child(link) {
            if path.len() > robot.joints.len() {
                return Err(UrdfError::Chain("the joints form a loop".into()));
            }
            path.push(j);
            link = j.parent.link.as_str();
        }
        path.reverse();
        let mut joints = Vec::new();
        let mut fixed = Isometry3::identity();
        for j in path {
            let o = pose(&j.origin);
            if moving(j) {
                let axis = Unit::try_new(Vector3::from(j.axis.xyz.0), 1e-9)
                    .ok_or_else(|| UrdfError::Chain(format!("joint {} has a zero axis", j.name)))?;
                joints.push(ChainJoint {
                    name: j.name.clone(),
                    origin: fixed * o,
                    axis,
                    lower: j.limit.lower,
                    upper: j.limit.upper,
                    velocity: j.limit.velocity,
                });
                fixed = Isometry3::identity();
            } else {
                fixed *= o;
            }
        }
        if joints.len() != 7 {
            return Err(UrdfError::Chain(format!(
                "{} revolute joints from the base to the tip",
                joints.len()
            )));
        }
        let flange = robot
            .joints
            .iter()
            .find(|j| {
                j.parent.link == tip.child.link
                    && matches!(j.joint_type, urdf_rs::JointType::Fixed)
                    && j.name.ends_with("joint8")
            })
            .map_or_else(Isometry3::identity, |j| pose(&j.origin));
        let name = robot.name.to_ascii_lowercase();
        let names_fr3 = name.contains("fr3") || joints.iter().any(|j| j.name.contains("fr3"));
        let names_panda = name.contains("panda") || joints.iter().any(|j| j.name.contains("panda"));
        // By name first; an unnamed model by its sixth joint's range (the FR3's starts above
        // 0.5 rad, the Panda's just below zero).
        let kind = if names_fr3 {
            ArmKind::Fr3
        } else if names_panda || joints[5].lower < 0.25 {
            ArmKind::Panda
        } else {
            ArmKind::Fr3
        };
        Ok(Self {
            robot: robot.name,
            kind,
            joints,
            flange,
        })
    }

    /// The flange pose in the base frame at `q`.
    pub fn fk_flange(&self, q: &[f64; 7]) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for (j, qi) in self.joints.iter().zip(q) {
            t = t * j.origin * UnitQuaternion::from_axis_angle(&j.axis, *qi);
        }
        t * self.flange
    }

    /// Lower and upper joint limits [rad].
    pub fn position_limits(&self) -> ([f64; 7], [f64; 7]) {
        let mut lo = [0.0; 7];
        let mut hi = [0.0; 7];
        for (i, j) in self.joints.iter().enumerate() {
            lo[i] = j.lower;
            hi[i] = j.upper;
        }
        (lo, hi)
    }

    /// Joint velocity limits [rad/s].
    pub fn velocity_limits(&self) -> [f64; 7] {
        let mut v = [0.0; 7];
        for (i, j) in self.joints.iter().enumerate() {
            v[i] = j.velocity;
        }
        v
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// A seven-joint arm written out joint by joint (a side branch and a flange included).
    fn urdf(name: &str, j6_lower: f64) -> String {
        let rows = [
            ("0 0 0", "0 0 0.333"),
            ("-1.5707963267948966 0 0", "0 0 0"),
            ("1.5707963267948966 0 0", "0 -0.316 0"),
            ("1.5707963267948966 0 0", "0.0825 0 0"),
            ("-1.5707963267948966 0 0", "-0.0825 0.384 0"),
            ("1.5707963267948966 0 0", "0 0 0"),
            ("1.5707963267948966 0 0", "0.088 0 0"),
        ];
        let mut s = format!("<robot name=\"{name}\"><link name=\"link0\"/><link name=\"sensor\"/>");
        s.push_str("<joint name=\"sensor_joint\" type=\"fixed\"><parent link=\"link1\"/><child link=\"sensor\"/><origin xyz=\"0 0.1 0\" rpy=\"0 0 0\"/></joint>");
        for (i, (rpy, xyz)) in rows.iter().enumerate() {
            let lower = if i == 5 { j6_lower } else { -2.8 };
            s.push_str(&format!(
                "<link name=\"link{}\"/><joint name=\"joint{}\" type=\"revolute\"><parent link=\"link{i}\"/><child link=\"link{}\"/><origin rpy=\"{rpy}\" xyz=\"{xyz}\"/><axis xyz=\"0 0 1\"/><limit lower=\"{lower}\" upper=\"2.8\" velocity=\"2.6\" effort=\"87\"/></joint>",
                i + 1,
                i + 1,
                i + 1
            ));
        }
        s.push_str("<link name=\"link8\"/><joint name=\"joint8\" type=\"fixed\"><parent link=\"link7\"/><child link=\"link8\"/><origin xyz=\"0 0 0.107\" rpy=\"0 0 0\"/></joint></robot>");
        s
    }

    #[test]
    fn chain_limits_and_kind() {
        let m = ArmModel::parse(&urdf("fr3", 0.5445)).unwrap();
        assert_eq!(m.kind, ArmKind::Fr3);
        assert_eq!(m.joints.len(), 7);
        assert_eq!(m.joints[0].name, "joint1");
        assert_eq!(m.position_limits().0[5], 0.5445);
        assert_eq!(m.velocity_limits(), [2.6; 7]);
        // At q = 0 the flange of this chain stands at x = 0.088, z = 0.333 + 0.316 + 0.384 - 0.107.
        let t = m.fk_flange(&[0.0; 7]).translation.vector;
        assert!((t - Vector3::new(0.088, 0.0, 0.926)).norm() < 1e-12, "{t}");
        assert_eq!(
            ArmModel::parse(&urdf("arm", -0.0175)).unwrap().kind,
            ArmKind::Panda
        );
        assert_eq!(
            ArmModel::parse(&urdf("arm", 0.5445)).unwrap().kind,
            ArmKind::Fr3
        );
        assert_eq!(
            ArmModel::parse(&urdf("panda", 0.5445)).unwrap().kind,
            ArmKind::Panda
        );
    }

    #[test]
    fn not_an_arm_is_an_error() {
        assert!(ArmModel::parse("no xml").is_err());
        assert!(ArmModel::parse("<robot name=\"x\"><link name=\"a\"/></robot>").is_err());
        let short = urdf("fr3", 0.5).replace(
            " type=\"revolute\"><parent link=\"link6\"",
            " type=\"fixed\"><parent link=\"link6\"",
        );
        assert!(matches!(ArmModel::parse(&short), Err(UrdfError::Chain(_))));
    }
}
