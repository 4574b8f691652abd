//! The scissors experiment (paper Sec. VII-B.1, Fig. 7-8): two end-effectors open like the
//! blades of a pair of scissors about a hinge that does not pass through the origin, and
//! both methods learn it with the same gains.
//!
//! Setup (all public constants): hinge axis `l = (1, 1, 0.5)/|·|` through
//! `p = (0.5, 0.1, 0.4)`; relative angle θ from 0 to π/2 over 5 s with a parabolic blend,
//! `θ(u) = π/2 · 2u²` for `u ≤ ½` and `π/2 · (1 − 2(1 − u)²)` after (`u = t/5`), pitch 0,
//! sampled at 1 kHz. The left arm turns by `+θ/2` about the hinge and the right arm by
//! `−θ/2`, so each carries half of the relative rotation. Start poses: left at
//! `p + 0.3 u₁ + 0.05 l`, right at `p + 0.3 u₂`, with `u₁ = l × z/|·|`, `u₂ = l × u₁`, and
//! fixed arbitrary orientations ([`start_poses`]).
//!
//! Measured per (method, N): the largest position and orientation error of the rollout
//! against the demonstration (over both arms and all samples), the *hinge drift* (how far
//! the hinge point, fixed in each end-effector's frame at the start, moves from `p` during
//! the rollout), and the same drift for a rollout towards a new goal, the relative angle
//! 2π/3 about the same hinge.

use crate::skill::{LearnConfig, Method, RolloutOptions, Skill, Trajectory, pose_error};
use crate::{Demonstration, DmpError};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Direction of the hinge axis before normalisation.
pub const HINGE_AXIS: [f64; 3] = [1.0, 1.0, 0.5];
/// A point on the hinge axis.
pub const HINGE_POINT: [f64; 3] = [0.5, 0.1, 0.4];
/// Length of the demonstration (s).
pub const DURATION: f64 = 5.0;
/// Sampling rate of the demonstration (Hz).
pub const RATE: f64 = 1000.0;
/// Final relative angle of the demonstration (rad).
pub const FINAL_ANGLE: f64 = PI / 2.0;
/// Relative angle of the new goal (rad).
pub const NEW_GOAL_ANGLE: f64 = 2.0 * PI / 3.0;
/// Numbers of basis functions compared.
pub const BASIS_SIZES: [usize; 4] = [5, 10, 20, 50];

/// Gains and phase shared by both methods.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScissorsConfig {
    /// Stiffness K in all six dimensions (D = 2√K).
    pub k: f64,
    /// Phase decay α_s.
    pub alpha_s: f64,
}

impl Default for ScissorsConfig {
    /// K = 100, α_s = 1 (the phase ends at e⁻⁵).
    fn default() -> Self {
        Self {
            k: 100.0,
            alpha_s: 1.0,
        }
    }
}

/// One row of the result table (field names are a public interface).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScissorsRow {
    /// `coupled` or `decoupled`.
    pub method: Method,
    /// Number of basis functions N.
    pub basis: usize,
    /// Largest position error against the demonstration (m).
    pub max_pos_err_m: f64,
    /// Largest orientation error against the demonstration (rad).
    pub max_rot_err_rad: f64,
    /// Largest movement of the hinge point during the reproduction (m).
    pub max_hinge_drift_m: f64,
    /// The same towards the new goal at 2π/3 (m).
    pub new_goal_max_hinge_drift_m: f64,
}

/// The result table: one row per (method, N).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScissorsReport {
    /// Rows in the order coupled, decoupled for each N of [`BASIS_SIZES`].
    pub rows: Vec<ScissorsRow>,
}

fn axis() -> Unit<Vector3<f64>> {
    Unit::new_normalize(Vector3::from(HINGE_AXIS))
}

fn hinge_point() -> Vector3<f64> {
    Vector3::from(HINGE_POINT)
}

/// Rotation by `phi` about the hinge: `T(p) R(l, φ) T(−p)`.
pub fn hinge_rotation(phi: f64) -> Udq {
    let r = UnitQuaternion::from_axis_angle(&axis(), phi);
    let p = hinge_point();
    Udq::from_rt(&r, &(p - r * p))
}

/// The parabolic-blend relative angle at time `t`.
pub fn relative_angle(t: f64) -> f64 {
    let u = (t / DURATION).clamp(0.0, 1.0);
    if u <= 0.5 {
        FINAL_ANGLE * 2.0 * u * u
    } else {
        FINAL_ANGLE * (1.0 - 2.0 * (1.0 - u) * (1.0 - u))
    }
}

/// Start poses of the left and right end-effectors.
pub fn start_poses() -> [Udq; 2] {
    let l = axis().into_inner();
    let u1 = l.cross(&Vector3::z()).normalize();
    let u2 = l.cross(&u1);
    let p = hinge_point();
    [
        Udq::from_rt(
            &UnitQuaternion::from_scaled_axis(Vector3::new(0.1, 0.2, 0.3)),
            &(p + u1 * 0.3 + l * 0.05),
        ),
        Udq::from_rt(
            &UnitQuaternion::from_scaled_axis(Vector3::new(-0.2, 0.1, 0.5)),
            &(p + u2 * 0.3),
        ),
    ]
}

/// The poses of both arms at relative angle `theta`.
pub fn poses_at_angle(theta: f64) -> [Udq; 2] {
    let [l0, r0] = start_poses();
    [
        hinge_rotation(0.5 * theta) * l0,
        hinge_rotation(-0.5 * theta) * r0,
    ]
}

/// The 1 kHz demonstrations of both arms.
pub fn demonstrations() -> Result<[Demonstration; 2], DmpError> {
    let n = (DURATION * RATE).round() as usize;
    let times: Vec<f64> = (0..=n).map(|i| i as f64 / RATE).collect();
    let arm = |a: usize| {
        Demonstration::new(
            times
                .iter()
                .map(|&t| (t, poses_at_angle(relative_angle(t))[a])),
        )
    };
    Ok([arm(0)?, arm(1)?])
}

/// Largest distance of the hinge point (fixed in each end-effector's start frame) from its
/// place, over a trajectory.
pub fn hinge_drift(traj: &Trajectory) -> f64 {
    let p = hinge_point();
    let mut worst = 0.0f64;
    for arm in &traj.arms {
        let Some(start) = arm.first() else { continue };
        let local = start.conj().transform_point(&p);
        for x in arm {
            worst = worst.max((x.transform_point(&local) - p).norm());
        }
    }
    worst
}

/// Learns the scissors motion with `method` and `n` basis functions.
pub fn learn(
    demos: &[Demonstration; 2],
    method: Method,
    n: usize,
    cfg: &ScissorsConfig,
) -> Result<Skill, DmpError> {
    Skill::learn(
        demos,
        &LearnConfig {
            method,
            basis: n,
            alpha_s: Some(cfg.alpha_s),
            ..LearnConfig::default().with_k(cfg.k)
        },
    )
}

/// The reproduction, and the rollout towards the new goal, of a learned skill.
pub fn rollouts(skill: &Skill) -> Result<(Trajectory, Trajectory), DmpError> {
    let reproduction = skill.rollout(&RolloutOptions::default())?;
    let new_goal = skill.rollout(&RolloutOptions {
        goals: Some(poses_at_angle(NEW_GOAL_ANGLE).to_vec()),
        ..RolloutOptions::default()
    })?;
    Ok((reproduction, new_goal))
}

/// One row: learn, roll out, measure.
pub fn row(
    demos: &[Demonstration; 2],
    method: Method,
    n: usize,
    cfg: &ScissorsConfig,
) -> Result<ScissorsRow, DmpError> {
    let skill = learn(demos, method, n, cfg)?;
    let (reproduction, new_goal) = rollouts(&skill)?;
    let (mut pos, mut rot) = (0.0f64, 0.0f64);
    for (traj_arm, demo) in reproduction.arms.iter().zip(demos) {
        // Both are on the same 1 kHz grid from t = 0.
        for (x, d) in traj_arm.iter().zip(demo.poses()) {
            let (p, r) = pose_error(x, d);
            pos = pos.max(p);
            rot = rot.max(r);
        }
    }
    Ok(ScissorsRow {
        method,
        basis: n,
        max_pos_err_m: pos,
        max_rot_err_rad: rot,
        max_hinge_drift_m: hinge_drift(&reproduction),
        new_goal_max_hinge_drift_m: hinge_drift(&new_goal),
    })
}

/// The whole table, for N in [`BASIS_SIZES`] and both methods.
pub fn run(cfg: &ScissorsConfig) -> Result<ScissorsReport, DmpError> {
    let demos = demonstrations()?;
    let mut rows = Vec::new();
    for n in BASIS_SIZES {
        for method in [Method::Coupled, Method::Decoupled] {
            let r = row(&demos, method, n, cfg)?;
            tracing::info!(
                %method,
                n,
                pos_mm = r.max_pos_err_m * 1e3,
                drift_mm = r.max_hinge_drift_m * 1e3,
                "scissors row"
            );
            rows.push(r);
        }
    }
    Ok(ScissorsReport { rows })
}
