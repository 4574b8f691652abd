//! Two arms on one bench, stepped together at 1 kHz, with base poses in a world frame.

use crate::error::ArmError;
use crate::sim::{ArmBackend, ArmConfig, SimArm};
use dqdmp_dq::Udq;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Which arm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmSide {
    /// The right arm (default base at (0, −0.5, 1)).
    Right,
    /// The left arm (default base at (0, 0.5, 1)).
    Left,
}

impl ArmSide {
    /// Both sides, right first.
    pub const BOTH: [ArmSide; 2] = [ArmSide::Right, ArmSide::Left];

    /// `"right"` or `"left"`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Right => "right",
            Self::Left => "left",
        }
    }

    /// The side named `name` (`right`, `left`): the only arm names the bench has.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::BOTH.into_iter().find(|s| s.name() == name)
    }

    /// `0` for right, `1` for left: the slot of this arm in per-arm arrays.
    pub fn index(self) -> usize {
        match self {
            Self::Right => 0,
            Self::Left => 1,
        }
    }
}

/// One arm's mounting and configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmMount {
    /// Base position in the world frame [m].
    pub base_position: [f64; 3],
    /// Base orientation in the world frame, quaternion `[w x y z]`.
    pub base_orientation: [f64; 4],
    /// The arm itself.
    pub arm: ArmConfig,
}

impl Default for ArmMount {
    fn default() -> Self {
        Self {
            base_position: [0.0, 0.0, 0.0],
            base_orientation: [1.0, 0.0, 0.0, 0.0],
            arm: ArmConfig::default(),
        }
    }
}

impl ArmMount {
    /// `world_T_base`.
    pub fn base_pose(&self) -> Result<Udq, ArmError> {
        Udq::try_from_pose(self.base_orientation, self.base_position, 1e-6)
            .map_err(|e| ArmError::InvalidRequest(format!("base pose: {e}")))
    }

    fn at(position: [f64; 3]) -> Self {
        Self {
            base_position: position,
            ..Self::default()
        }
    }
}

/// The dual-arm bench (franka_ros `dual_panda` layout by default). In a file, an arm's table
/// may set only some fields; the others keep that arm's defaults (its own base position).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "DualArmFile")]
pub struct DualArmConfig {
    /// The right arm.
    pub right: ArmMount,
    /// The left arm.
    pub left: ArmMount,
}

impl Default for DualArmConfig {
    fn default() -> Self {
        Self {
            right: ArmMount::at([0.0, -0.5, 1.0]),
            left: ArmMount::at([0.0, 0.5, 1.0]),
        }
    }
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct MountFile {
    base_position: Option<[f64; 3]>,
    base_orientation: Option<[f64; 4]>,
    #[serde(default)]
    arm: ArmConfig,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct DualArmFile {
    right: Option<MountFile>,
    left: Option<MountFile>,
}

impl From<DualArmFile> for DualArmConfig {
    fn from(f: DualArmFile) -> Self {
        let d = Self::default();
        let merge = |m: Option<MountFile>, def: ArmMount| match m {
            None => def,
            Some(m) => ArmMount {
                base_position: m.base_position.unwrap_or(def.base_position),
                base_orientation: m.base_orientation.unwrap_or(def.base_orientation),
                arm: m.arm,
            },
        };
        Self {
            right: merge(f.right, d.right),
            left: merge(f.left, d.left),
        }
    }
}

impl DualArmConfig {
    /// The mount of one side.
    pub fn mount(&self, side: ArmSide) -> &ArmMount {
        match side {
            ArmSide::Right => &self.right,
            ArmSide::Left => &self.left,
        }
    }
}

/// Two arms with their base poses. Commands and poses of the `*_world` methods are in the
/// world frame; the backends work in their base frames (libfranka's `O` frame).
#[derive(Debug)]
pub struct DualArm<B = SimArm> {
    arms: [B; 2],
    bases: [Udq; 2],
}

impl DualArm<SimArm> {
    /// Two simulated arms, each at its initial configuration.
    pub fn simulated(cfg: &DualArmConfig) -> Result<Self, ArmError> {
        Ok(Self {
            arms: [
                SimArm::new(cfg.right.arm.clone())?,
                SimArm::new(cfg.left.arm.clone())?,
            ],
            bases: [cfg.right.base_pose()?, cfg.left.base_pose()?],
        })
    }
}

impl<B: ArmBackend> DualArm<B> {
    /// From two backends and their `world_T_base`, right first.
    pub fn new(right: B, left: B, bases: [Udq; 2]) -> Self {
        Self {
            arms: [right, left],
            bases,
        }
    }

    /// One arm.
    pub fn arm(&self, side: ArmSide) -> &B {
        &self.arms[side.index()]
    }

    /// One arm, mutably.
    pub fn arm_mut(&mut self, side: ArmSide) -> &mut B {
        &mut self.arms[side.index()]
    }

    /// `world_T_base` of one arm.
    pub fn base(&self, side: ArmSide) -> &Udq {
        &self.bases[side.index()]
    }

    /// A world-frame pose in one arm's base frame.
    pub fn to_base(&self, side: ArmSide, world: &Udq) -> Udq {
        self.bases[side.index()].conj() * *world
    }

    /// A base-frame pose of one arm in the world frame.
    pub fn to_world(&self, side: ArmSide, base: &Udq) -> Udq {
        self.bases[side.index()] * *base
    }

    /// Stream a world-frame end-effector pose to one arm.
    pub fn command_pose_world(
        &mut self,
        side: ArmSide,
        world: &[f64; 8],
        dt: f64,
    ) -> Result<(), ArmError> {
        // Validate before moving frames, so an invalid frame is refused as such.
        let pose = match crate::checks::CartesianChecker::validate_frame(world) {
            Ok(p) => self.to_base(side, &p).to_array(),
            // Let the backend see the raw command: it latches the invalid frame.
            Err(_) => *world,
        };
        self.arms[side.index()].command_pose(&pose, dt)
    }

    /// Bring one arm to rest within its limits and hold (the backend's stop: no error).
    pub fn stop(&mut self, side: ArmSide) {
        self.arms[side.index()].stop();
    }

    /// World-frame end-effector pose of one arm.
    pub fn pose_world(&self, side: ArmSide) -> Udq {
        self.to_world(side, &self.arms[side.index()].snapshot().pose)
    }

    /// Step both arms by one control period.
    pub fn step(&mut self) {
        for a in &mut self.arms {
            a.step();
        }
    }
}

/// `world_T_base` from a position and a `[w x y z]` quaternion, for callers that have them
/// apart.
pub fn base_pose(position: [f64; 3], orientation_wxyz: [f64; 4]) -> Result<Udq, ArmError> {
    let q = Quaternion::new(
        orientation_wxyz[0],
        orientation_wxyz[1],
        orientation_wxyz[2],
        orientation_wxyz[3],
    );
    if !(q.norm() > 0.5 && position.iter().all(|v| v.is_finite())) {
        return Err(ArmError::InvalidRequest(
            "base pose is not finite or not a rotation".into(),
        ));
    }
    Ok(Udq::from_rt(
        &UnitQuaternion::from_quaternion(q),
        &Vector3::from(position),
    ))
}
