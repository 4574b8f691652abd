//! Checking a planned Cartesian trajectory before an arm executes it.
//!
//! [`check_cartesian_rollout`] replays the trajectory through exactly the code an arm runs
//! (the same [`SimArm`], checks and IK, from the given start configuration), so a trajectory
//! that passes here is accepted by the simulated arm from that configuration, and the first
//! violation reported here is the error the arm would latch. What it checks, in order, per
//! sample: a valid frame, the first pose at the start pose, the Cartesian velocity,
//! acceleration and jerk limits (finite differences at 1 kHz), then, through the IK, the joint
//! velocity, acceleration and position limits. Optionally (`hold_final_samples`) the final pose
//! is then held, which fails unless the trajectory ends at rest, as a stream that stops on its
//! last pose would.

use crate::checks::Violation;
use crate::error::ArmError;
use crate::panda::{CONTROL_PERIOD, DOF};
use crate::sim::{ArmConfig, SimArm};
use dqdmp_dq::Udq;

/// Options of a rollout check.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RolloutOptions {
    /// After the last sample, repeat it this many times (a stream that holds its final pose).
    pub hold_final_samples: usize,
}

impl Default for RolloutOptions {
    fn default() -> Self {
        Self {
            hold_final_samples: 3,
        }
    }
}

/// Outcome of a rollout check.
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutReport {
    /// Samples checked (including held ones).
    pub samples: usize,
    /// The first violation: sample index and the error the arm would latch.
    pub first_violation: Option<(usize, Violation)>,
    /// Largest translational tracking error of the IK over the accepted samples [m].
    pub max_tracking_error: f64,
    /// Largest rotational tracking error [rad].
    pub max_tracking_error_rotation: f64,
    /// Joint configuration after the last accepted sample.
    pub final_q: [f64; DOF],
}

impl RolloutReport {
    /// Whether the whole trajectory passed.
    pub fn ok(&self) -> bool {
        self.first_violation.is_none()
    }
}

/// Check `poses` (end-effector poses at 1 kHz, in the frame given by `world_t_base`: pass the
/// arm's base pose for world-frame poses, identity for base-frame poses) from the joint
/// configuration `start_q`, with the arm described by `cfg`.
pub fn check_cartesian_rollout(
    cfg: &ArmConfig,
    start_q: &[f64; DOF],
    world_t_base: &Udq,
    poses: &[Udq],
    opts: RolloutOptions,
) -> Result<RolloutReport, ArmError> {
    if poses.is_empty() {
        return Err(ArmError::InvalidTrajectory("no poses".into()));
    }
    let mut cfg = cfg.clone();
    cfg.initial_q = *start_q;
    let mut arm = SimArm::new(cfg)?.for_plan_check();
    let base_inv = world_t_base.conj();
    let (mut max_t, mut max_r) = (0.0_f64, 0.0_f64);
    let last = poses.len() - 1;
    let total = poses.len() + opts.hold_final_samples;
    for k in 0..total {
        let pose = base_inv * poses[k.min(last)];
        if let Err(e) = arm.command_pose(&pose.to_array(), CONTROL_PERIOD) {
            let v = match e {
                ArmError::Violation(v) | ArmError::Latched(v) => v,
                other => return Err(other),
            };
            return Ok(RolloutReport {
                samples: k + 1,
                first_violation: Some((k, v)),
                max_tracking_error: max_t,
                max_tracking_error_rotation: max_r,
                final_q: (*arm.q()).into(),
            });
        }
        arm.step();
        if let Some(v) = arm.error() {
            return Ok(RolloutReport {
                samples: k + 1,
                first_violation: Some((k, v.clone())),
                max_tracking_error: max_t,
                max_tracking_error_rotation: max_r,
                final_q: (*arm.q()).into(),
            });
        }
        let s = arm.snapshot();
        max_t = max_t.max(s.tracking_error_translation);
        max_r = max_r.max(s.tracking_error_rotation);
    }
    Ok(RolloutReport {
        samples: total,
        first_violation: None,
        max_tracking_error: max_t,
        max_tracking_error_rotation: max_r,
        final_q: (*arm.q()).into(),
    })
}

/// The check of [`check_cartesian_rollout`] one sample at a time, for a stream that is
/// computed while it runs (a closed loop's corrected commands): the same plan-check arm, from
/// the same start configuration, given each sample as it is computed, so a stream passes here
/// sample by sample exactly when [`check_cartesian_rollout`] would pass it whole.
#[derive(Clone, Debug)]
pub struct RolloutChecker {
    arm: SimArm,
    base_inv: Udq,
}

impl RolloutChecker {
    /// At rest at `start_q`; samples come in the frame given by `world_t_base` (as for
    /// [`check_cartesian_rollout`]). Errors: `start_q` outside the joint limits, or an invalid
    /// configuration.
    pub fn new(
        cfg: &ArmConfig,
        start_q: &[f64; DOF],
        world_t_base: &Udq,
    ) -> Result<Self, ArmError> {
        let mut cfg = cfg.clone();
        cfg.initial_q = *start_q;
        Ok(Self {
            arm: SimArm::new(cfg)?.for_plan_check(),
            base_inv: world_t_base.conj(),
        })
    }

    /// Checks the next sample; the violation is the error the arm would latch. After a
    /// violation every later sample is refused with it, as by a latched arm.
    pub fn check(&mut self, pose: &Udq) -> Result<(), Violation> {
        let pose = self.base_inv * *pose;
        if let Err(e) = self.arm.command_pose(&pose.to_array(), CONTROL_PERIOD) {
            return Err(match e {
                ArmError::Violation(v) | ArmError::Latched(v) => v,
                other => Violation::new(
                    crate::checks::FrankaError::CartesianPositionMotionGeneratorInvalidFrame,
                    other.to_string(),
                ),
            });
        }
        self.arm.step();
        match self.arm.error() {
            Some(v) => Err(v.clone()),
            None => Ok(()),
        }
    }
}
