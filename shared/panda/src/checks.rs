//! libfranka-like checks of a 1 kHz command stream.
//!
//! The Panda's controller (FCI) differentiates the stream of commanded values by finite
//! differences over the control period and aborts the motion with a named error when a
//! derivative breaks a limit. libfranka's `rate_limiting.cpp` shows the derivatives it
//! uses, and these checks compute the same ones:
//! - translational velocity `v_k = (p_k − p_{k−1}) / Δt`, rotational velocity
//!   `ω_k = angle-axis(R_k R_{k−1}ᵀ) / Δt` (base frame);
//! - acceleration `a_k = (v_k − v_{k−1}) / Δt`, jerk `j_k = (a_k − a_{k−1}) / Δt`;
//! - the first command of a motion is differenced against the current pose at rest
//!   (`p_{−1}` = the current pose, `v_{−1} = a_{−1} = 0`) and judged by the same velocity,
//!   acceleration and jerk rules as every later command, as libfranka's motion generator
//!   starts from the robot's pose at rest: a first command 50 µm from rest is 50 m/s² in one
//!   tick and refused. One further than the start tolerance ([`StartTolerance`]) is refused
//!   as a start-pose error before the rates are looked at.
//!
//! Error naming follows libfranka (`franka::Errors`): a velocity over its limit is a
//! `*_velocity_limits_violation`, an acceleration over its limit a `*_velocity_discontinuity`,
//! a jerk over its limit an `*_acceleration_discontinuity`. Limits are compared on the norms
//! of the translational and rotational vectors, with a relative numerical slack of
//! [`LIMIT_SLACK`] so that a stream generated exactly at a limit is not refused for a rounding
//! error. Δt is the sender's sample interval (1 ms for a true 1 kHz stream); see
//! [`CartesianChecker::check`].

use crate::panda::{CartesianLimits, DOF, JointLimits, Vec7};
use dqdmp_dq::Udq;
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Relative slack on every limit comparison (rounding, not a tolerance of the rules).
pub const LIMIT_SLACK: f64 = 1e-9;

/// Tolerance on `| |r| − 1 |` and `r·d` of a commanded UDQ before it is an invalid frame
/// (libfranka's `isHomogeneousTransformation` uses 1e-5 on the rotation's rows and columns).
pub const FRAME_TOLERANCE: f64 = 1e-5;

/// The controller errors this simulation raises, named exactly as libfranka's
/// `franka::Errors` fields (serialised as those snake_case names).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum FrankaError {
    /// Commanded Cartesian velocity (‖v‖ or ‖ω‖) over its limit.
    CartesianMotionGeneratorVelocityLimitsViolation,
    /// Commanded Cartesian acceleration over its limit.
    CartesianMotionGeneratorVelocityDiscontinuity,
    /// Commanded Cartesian jerk over its limit.
    CartesianMotionGeneratorAccelerationDiscontinuity,
    /// The commanded pose is not finite or not a rigid transform.
    CartesianPositionMotionGeneratorInvalidFrame,
    /// The first command of a Cartesian motion is away from the current pose. libfranka's name
    /// is `cartesian_position_motion_generator_start_pose_invalid`; the shorter
    /// `cartesian_motion_generator_start_pose_invalid` is accepted when parsing.
    #[serde(alias = "cartesian_motion_generator_start_pose_invalid")]
    CartesianPositionMotionGeneratorStartPoseInvalid,
    /// Following the Cartesian command would leave (or cannot stop inside) a joint's range.
    CartesianMotionGeneratorJointPositionLimitsViolation,
    /// Following the Cartesian command needs a joint velocity over its limit.
    CartesianMotionGeneratorJointVelocityLimitsViolation,
    /// Following the Cartesian command needs a joint acceleration over its limit.
    CartesianMotionGeneratorJointVelocityDiscontinuity,
    /// Following the Cartesian command needs a joint jerk over its limit.
    CartesianMotionGeneratorJointAccelerationDiscontinuity,
    /// A commanded joint position is outside its range (or not finite).
    JointMotionGeneratorPositionLimitsViolation,
    /// Commanded joint velocity over its limit.
    JointMotionGeneratorVelocityLimitsViolation,
    /// Commanded joint acceleration over its limit.
    JointMotionGeneratorVelocityDiscontinuity,
    /// Commanded joint jerk over its limit.
    JointMotionGeneratorAccelerationDiscontinuity,
    /// The first command of a joint motion is away from the current configuration.
    JointPositionMotionGeneratorStartPoseInvalid,
    /// The command stream lost too many of its commands (success rate over the last 100 ticks
    /// under the configured minimum; see [`crate::stream`]).
    CommunicationConstraintsViolation,
}

impl FrankaError {
    /// Every variant, for documentation and tests.
    pub const ALL: [FrankaError; 15] = [
        Self::CartesianMotionGeneratorVelocityLimitsViolation,
        Self::CartesianMotionGeneratorVelocityDiscontinuity,
        Self::CartesianMotionGeneratorAccelerationDiscontinuity,
        Self::CartesianPositionMotionGeneratorInvalidFrame,
        Self::CartesianPositionMotionGeneratorStartPoseInvalid,
        Self::CartesianMotionGeneratorJointPositionLimitsViolation,
        Self::CartesianMotionGeneratorJointVelocityLimitsViolation,
        Self::CartesianMotionGeneratorJointVelocityDiscontinuity,
        Self::CartesianMotionGeneratorJointAccelerationDiscontinuity,
        Self::JointMotionGeneratorPositionLimitsViolation,
        Self::JointMotionGeneratorVelocityLimitsViolation,
        Self::JointMotionGeneratorVelocityDiscontinuity,
        Self::JointMotionGeneratorAccelerationDiscontinuity,
        Self::JointPositionMotionGeneratorStartPoseInvalid,
        Self::CommunicationConstraintsViolation,
    ];

    /// libfranka's name of the error.
    pub fn name(&self) -> &'static str {
        match self {
            Self::CartesianMotionGeneratorVelocityLimitsViolation => {
                "cartesian_motion_generator_velocity_limits_violation"
            }
            Self::CartesianMotionGeneratorVelocityDiscontinuity => {
                "cartesian_motion_generator_velocity_discontinuity"
            }
            Self::CartesianMotionGeneratorAccelerationDiscontinuity => {
                "cartesian_motion_generator_acceleration_discontinuity"
            }
            Self::CartesianPositionMotionGeneratorInvalidFrame => {
                "cartesian_position_motion_generator_invalid_frame"
            }
            Self::CartesianPositionMotionGeneratorStartPoseInvalid => {
                "cartesian_position_motion_generator_start_pose_invalid"
            }
            Self::CartesianMotionGeneratorJointPositionLimitsViolation => {
                "cartesian_motion_generator_joint_position_limits_violation"
            }
            Self::CartesianMotionGeneratorJointVelocityLimitsViolation => {
                "cartesian_motion_generator_joint_velocity_limits_violation"
            }
            Self::CartesianMotionGeneratorJointVelocityDiscontinuity => {
                "cartesian_motion_generator_joint_velocity_discontinuity"
            }
            Self::CartesianMotionGeneratorJointAccelerationDiscontinuity => {
                "cartesian_motion_generator_joint_acceleration_discontinuity"
            }
            Self::JointMotionGeneratorPositionLimitsViolation => {
                "joint_motion_generator_position_limits_violation"
            }
            Self::JointMotionGeneratorVelocityLimitsViolation => {
                "joint_motion_generator_velocity_limits_violation"
            }
            Self::JointMotionGeneratorVelocityDiscontinuity => {
                "joint_motion_generator_velocity_discontinuity"
            }
            Self::JointMotionGeneratorAccelerationDiscontinuity => {
                "joint_motion_generator_acceleration_discontinuity"
            }
            Self::JointPositionMotionGeneratorStartPoseInvalid => {
                "joint_position_motion_generator_start_pose_invalid"
            }
            Self::CommunicationConstraintsViolation => "communication_constraints_violation",
        }
    }

    /// The error with this libfranka name (either start-pose spelling, and the robot's own
    /// flag name of the invalid frame, `..._invalid_frame_flag`).
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "cartesian_motion_generator_start_pose_invalid" => {
                return Some(Self::CartesianPositionMotionGeneratorStartPoseInvalid);
            }
            "cartesian_position_motion_generator_invalid_frame_flag" => {
                return Some(Self::CartesianPositionMotionGeneratorInvalidFrame);
            }
            _ => {}
        }
        Self::ALL.into_iter().find(|e| e.name() == name)
    }
}

impl std::fmt::Display for FrankaError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A refused command: the libfranka error and what broke it, in numbers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, thiserror::Error)]
#[error("{error}: {detail}")]
pub struct Violation {
    /// The libfranka error.
    pub error: FrankaError,
    /// Human-readable detail, e.g. `‖v‖ = 2.1 m/s > 1.7 m/s`.
    pub detail: String,
}

impl Violation {
    pub fn new(error: FrankaError, detail: impl Into<String>) -> Self {
        Self {
            error,
            detail: detail.into(),
        }
    }
}

fn over(value: f64, limit: f64) -> bool {
    // Written so that NaN counts as over.
    !(value <= limit * (1.0 + LIMIT_SLACK))
}

/// Tolerances of the start-pose check: how far the first command of a motion may be from the
/// current pose before it is refused as a start-pose error. Within them the first command
/// still has to pass the rate rules against the pose at rest (a few micrometres at the
/// Panda's limits), so in practice it must equal the current pose up to rounding, as the FCI
/// demands; a client that read the pose from the published state gets it exactly.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartTolerance {
    /// Translation [m].
    pub translation: f64,
    /// Rotation [rad].
    pub rotation: f64,
    /// Joint position [rad] for joint motions.
    pub joint: f64,
}

impl Default for StartTolerance {
    fn default() -> Self {
        Self {
            translation: 1e-4,
            rotation: 1e-3,
            joint: 1e-3,
        }
    }
}

/// The translation and rotation of `b` relative to `a`, as base-frame vectors: `(p_b − p_a,
/// angle-axis(R_b R_aᵀ))`.
pub fn pose_difference(a: &Udq, b: &Udq) -> (Vector3<f64>, Vector3<f64>) {
    let dp = b.translation() - a.translation();
    let dr: UnitQuaternion<f64> = b.rotation() * a.rotation().inverse();
    (dp, dr.scaled_axis())
}

/// The finite-difference state of a Cartesian stream, and its checks.
#[derive(Clone, Copy, Debug)]
pub struct CartesianChecker {
    limits: CartesianLimits,
    last: Option<Udq>,
    v: Vector3<f64>,
    w: Vector3<f64>,
    a: Vector3<f64>,
    alpha: Vector3<f64>,
}

/// What a Cartesian check found out about a command that passed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CartesianRates {
    /// Translational velocity [m/s], base frame.
    pub v: Vector3<f64>,
    /// Rotational velocity [rad/s], base frame.
    pub w: Vector3<f64>,
    /// Translational acceleration [m/s²].
    pub a: Vector3<f64>,
    /// Rotational acceleration [rad/s²].
    pub alpha: Vector3<f64>,
}

impl CartesianChecker {
    /// A checker with no motion in progress.
    pub fn new(limits: CartesianLimits) -> Self {
        Self {
            limits,
            last: None,
            v: Vector3::zeros(),
            w: Vector3::zeros(),
            a: Vector3::zeros(),
            alpha: Vector3::zeros(),
        }
    }

    /// Forget the motion: the next command is a first command again.
    pub fn reset(&mut self) {
        *self = Self::new(self.limits);
    }

    /// Whether a motion is in progress (a first command was accepted).
    pub fn in_motion(&self) -> bool {
        self.last.is_some()
    }

    /// The last accepted command.
    pub fn last(&self) -> Option<&Udq> {
        self.last.as_ref()
    }

    /// The rates of the last accepted command.
    pub fn rates(&self) -> CartesianRates {
        CartesianRates {
            v: self.v,
            w: self.w,
            a: self.a,
            alpha: self.alpha,
        }
    }

    /// Validate a raw `[rw rx ry rz dw dx dy dz]` command into a pose.
    pub fn validate_frame(raw: &[f64; 8]) -> Result<Udq, Violation> {
        if raw.iter().any(|c| !c.is_finite()) {
            return Err(Violation::new(
                FrankaError::CartesianPositionMotionGeneratorInvalidFrame,
                "pose is not finite",
            ));
        }
        Udq::try_from_array_tol(*raw, FRAME_TOLERANCE).map_err(|e| {
            Violation::new(
                FrankaError::CartesianPositionMotionGeneratorInvalidFrame,
                format!("pose is not a rigid transform: {e}"),
            )
        })
    }

    /// Check the next command of the stream. `current` is the robot's pose, used for the first
    /// command; `dt` the sample interval of the stream (1 ms at 1 kHz). The checker state
    /// advances only when the command passes.
    pub fn check(
        &mut self,
        cmd: &Udq,
        current: &Udq,
        dt: f64,
        start: &StartTolerance,
    ) -> Result<CartesianRates, Violation> {
        let last = match self.last {
            Some(last) => last,
            None => {
                let (dp, dr) = pose_difference(current, cmd);
                if over(dp.norm(), start.translation) || over(dr.norm(), start.rotation) {
                    return Err(Violation::new(
                        FrankaError::CartesianPositionMotionGeneratorStartPoseInvalid,
                        format!(
                            "first command is {:.3e} m / {:.3e} rad from the current pose (tolerance {:.0e} m / {:.0e} rad)",
                            dp.norm(),
                            dr.norm(),
                            start.translation,
                            start.rotation
                        ),
                    ));
                }
                // Like libfranka's motion generator, the first command is differenced against
                // the pose at rest (v = a = 0), with the same rules as every later tick.
                *current
            }
        };
        if !(dt.is_finite() && dt > 0.0) {
            return Err(Violation::new(
                FrankaError::CartesianPositionMotionGeneratorInvalidFrame,
                format!("sample interval {dt} s is not positive"),
            ));
        }
        let (dp, dr) = pose_difference(&last, cmd);
        let (v, w) = (dp / dt, dr / dt);
        let l = &self.limits;
        if over(v.norm(), l.v_trans) || over(w.norm(), l.v_rot) {
            return Err(Violation::new(
                FrankaError::CartesianMotionGeneratorVelocityLimitsViolation,
                format!(
                    "‖v‖ = {:.4} m/s (limit {}), ‖ω‖ = {:.4} rad/s (limit {})",
                    v.norm(),
                    l.v_trans,
                    w.norm(),
                    l.v_rot
                ),
            ));
        }
        let (a, alpha) = ((v - self.v) / dt, (w - self.w) / dt);
        if over(a.norm(), l.a_trans) || over(alpha.norm(), l.a_rot) {
            return Err(Violation::new(
                FrankaError::CartesianMotionGeneratorVelocityDiscontinuity,
                format!(
                    "‖a‖ = {:.4} m/s² (limit {}), ‖α‖ = {:.4} rad/s² (limit {})",
                    a.norm(),
                    l.a_trans,
                    alpha.norm(),
                    l.a_rot
                ),
            ));
        }
        let (j, jr) = ((a - self.a) / dt, (alpha - self.alpha) / dt);
        if over(j.norm(), l.j_trans) || over(jr.norm(), l.j_rot) {
            return Err(Violation::new(
                FrankaError::CartesianMotionGeneratorAccelerationDiscontinuity,
                format!(
                    "‖jerk‖ = {:.1} m/s³ (limit {}), rotational {:.1} rad/s³ (limit {})",
                    j.norm(),
                    l.j_trans,
                    jr.norm(),
                    l.j_rot
                ),
            ));
        }
        self.last = Some(*cmd);
        self.v = v;
        self.w = w;
        self.a = a;
        self.alpha = alpha;
        Ok(self.rates())
    }
}

/// The finite-difference state of a joint-position stream, and its checks.
#[derive(Clone, Copy, Debug)]
pub struct JointChecker {
    limits: JointLimits,
    last: Option<Vec7>,
    v: Vec7,
    a: Vec7,
}

impl JointChecker {
    /// A checker with no motion in progress.
    pub fn new(limits: JointLimits) -> Self {
        Self {
            limits,
            last: None,
            v: Vec7::zeros(),
            a: Vec7::zeros(),
        }
    }

    /// Forget the motion: the next command is a first command again.
    pub fn reset(&mut self) {
        *self = Self::new(self.limits);
    }

    /// The velocity of the last accepted command.
    pub fn velocity(&self) -> &Vec7 {
        &self.v
    }

    /// Check the next commanded configuration (see [`CartesianChecker::check`]).
    pub fn check(
        &mut self,
        cmd: &Vec7,
        current: &Vec7,
        dt: f64,
        start: &StartTolerance,
    ) -> Result<(), Violation> {
        let l = &self.limits;
        for i in 0..DOF {
            if !(cmd[i] >= l.q_min[i] && cmd[i] <= l.q_max[i]) {
                return Err(Violation::new(
                    FrankaError::JointMotionGeneratorPositionLimitsViolation,
                    format!(
                        "q{} = {} outside [{}, {}]",
                        i + 1,
                        cmd[i],
                        l.q_min[i],
                        l.q_max[i]
                    ),
                ));
            }
        }
        let last = match self.last {
            Some(last) => last,
            None => {
                let d = (cmd - current).amax();
                if over(d, start.joint) {
                    return Err(Violation::new(
                        FrankaError::JointPositionMotionGeneratorStartPoseInvalid,
                        format!(
                            "first command is {d:.3e} rad from the current configuration (tolerance {:.0e})",
                            start.joint
                        ),
                    ));
                }
                // Differenced against the configuration at rest, as every later command is
                // against its predecessor.
                *current
            }
        };
        if !(dt.is_finite() && dt > 0.0) {
            return Err(Violation::new(
                FrankaError::JointMotionGeneratorPositionLimitsViolation,
                format!("sample interval {dt} s is not positive"),
            ));
        }
        let v = (cmd - last) / dt;
        let a = (v - self.v) / dt;
        let j = (a - self.a) / dt;
        for i in 0..DOF {
            if over(v[i].abs(), l.dq_max[i]) {
                return Err(Violation::new(
                    FrankaError::JointMotionGeneratorVelocityLimitsViolation,
                    format!("dq{} = {:.4} rad/s (limit {})", i + 1, v[i], l.dq_max[i]),
                ));
            }
        }
        for i in 0..DOF {
            if over(a[i].abs(), l.ddq_max[i]) {
                return Err(Violation::new(
                    FrankaError::JointMotionGeneratorVelocityDiscontinuity,
                    format!("ddq{} = {:.4} rad/s² (limit {})", i + 1, a[i], l.ddq_max[i]),
                ));
            }
        }
        for i in 0..DOF {
            if over(j[i].abs(), l.dddq_max[i]) {
                return Err(Violation::new(
                    FrankaError::JointMotionGeneratorAccelerationDiscontinuity,
                    format!(
                        "dddq{} = {:.1} rad/s³ (limit {})",
                        i + 1,
                        j[i],
                        l.dddq_max[i]
                    ),
                ));
            }
        }
        self.last = Some(*cmd);
        self.v = v;
        self.a = a;
        Ok(())
    }
}
