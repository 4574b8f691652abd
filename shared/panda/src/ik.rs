//! Differential inverse kinematics at the control rate.
//!
//! Each period maps a desired end-effector twist `u = [v; ω]` (base frame) to joint velocities
//! by damped least squares with a null-space term:
//!
//! `q̇ = q̇₀ + J#(u − J q̇₀)`, `J# = Jᵀ (J Jᵀ + λ² I)⁻¹`, `q̇₀ = −k₀ (q − q_mid) ⊘ range²`
//!
//! which equals `J# u + (I − J# J) q̇₀` with a single 6x6 Cholesky solve.
//!
//! - **Damping** grows as the arm nears a singularity (Nakamura–Hanafusa): with the
//!   manipulability `w = √det(J Jᵀ)`, `λ² = λ²_max (1 − w/w₀)²` below `w₀` and 0 above. Away
//!   from singularities the solution is the exact pseudo-inverse (no tracking bias); at a
//!   singularity it is bounded by `‖u‖ / (2 λ_max)`, trading tracking accuracy for bounded
//!   joint speed.
//! - **Null space**: `q̇₀` descends `½ Σ ((q_i − mid_i)/range_i)²`, pulling the redundant
//!   seventh degree of freedom towards mid-range joints without disturbing the end effector
//!   (exactly when λ = 0).
//! - **Tracking** (see [`crate::sim`]): the task twist is the command's finite-difference
//!   velocity plus a proportional correction `K e` of the pose error remaining after it. The
//!   closed loop on the error is `e_{k+1} = (1 − K Δt) e_k + O(Δt²)` (first order, stable for
//!   `0 < K Δt < 2`); with the default `K = 300 /s` an initial error decays by 26 % per
//!   millisecond and the steady error of a smooth trajectory is the linearisation residual,
//!   micrometres at the Panda's speeds.

use crate::panda::{DOF, Jacobian6, JointLimits, Vec7};
use nalgebra::{Matrix6, Vector6};
use serde::{Deserialize, Serialize};

/// Gains and damping of the differential IK.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IkParams {
    /// Proportional gain on the translation error [1/s].
    pub gain_translation: f64,
    /// Proportional gain on the rotation error [1/s].
    pub gain_rotation: f64,
    /// Largest corrective translational speed [m/s], so a large error never asks for a jump.
    pub max_correction_speed: f64,
    /// Largest corrective rotational speed [rad/s].
    pub max_correction_rate: f64,
    /// Damping at a singularity, λ_max.
    pub damping_max: f64,
    /// Manipulability below which damping starts, w₀.
    pub manipulability_threshold: f64,
    /// Null-space gain k₀ [rad²/s].
    pub null_space_gain: f64,
}

impl Default for IkParams {
    fn default() -> Self {
        Self {
            gain_translation: 300.0,
            gain_rotation: 300.0,
            max_correction_speed: 0.2,
            max_correction_rate: 0.5,
            damping_max: 0.05,
            manipulability_threshold: 0.02,
            null_space_gain: 1.0,
        }
    }
}

/// One DLS solution.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkSolution {
    /// Joint velocities of the task alone, `J# u`.
    pub task: Vec7,
    /// Joint velocities of the feed-forward twist alone, `J# u_ff`.
    pub feedforward: Vec7,
    /// Joint velocities of task plus null-space motion.
    pub total: Vec7,
    /// The damping λ used.
    pub damping: f64,
    /// Manipulability `√det(J Jᵀ)`.
    pub manipulability: f64,
}

/// The null-space velocity towards mid-range joints.
pub fn mid_range_velocity(q: &Vec7, limits: &JointLimits, gain: f64) -> Vec7 {
    Vec7::from_fn(|i, _| {
        let range = limits.q_max[i] - limits.q_min[i];
        let mid = 0.5 * (limits.q_max[i] + limits.q_min[i]);
        -gain * (q[i] - mid) / (range * range)
    })
}

/// Solve `J# M` for the 6-row matrix or vector `m`, with `A = J Jᵀ + λ² I`.
fn damped_solve(jjt: &Matrix6<f64>, lambda2: f64) -> Option<nalgebra::Cholesky<f64, nalgebra::U6>> {
    let a = jjt + Matrix6::identity() * lambda2;
    a.cholesky()
}

/// Damped least squares with null-space motion (see the module docs).
/// `u` is the task twist, `u_ff` its feed-forward part (judged by the joint rules on its
/// own), `q0` the desired null-space velocity (see [`mid_range_velocity`]).
pub fn solve(
    j: &Jacobian6,
    u: &Vector6<f64>,
    u_ff: &Vector6<f64>,
    q0: &Vec7,
    p: &IkParams,
) -> IkSolution {
    let jjt = j * j.transpose();
    let mut lambda2 = 0.0;
    let mut manip = 0.0;
    let mut chol = damped_solve(&jjt, 0.0);
    if let Some(c) = &chol {
        // √det(JJᵀ) is the product of the Cholesky factor's diagonal.
        let l = c.l_dirty();
        manip = (0..6).map(|i| l[(i, i)]).product::<f64>();
    }
    if chol.is_none() || manip < p.manipulability_threshold {
        let s = 1.0 - manip / p.manipulability_threshold;
        lambda2 = p.damping_max * p.damping_max * s * s;
        // λ² > 0 makes A positive definite; a tiny floor keeps an exactly singular J solvable.
        chol = damped_solve(&jjt, lambda2.max(1e-12));
    }
    let Some(chol) = chol else {
        return IkSolution {
            task: Vec7::zeros(),
            feedforward: Vec7::zeros(),
            total: Vec7::zeros(),
            damping: p.damping_max,
            manipulability: 0.0,
        };
    };
    let task = j.transpose() * chol.solve(u);
    let total = task + q0 - j.transpose() * chol.solve(&(j * q0));
    IkSolution {
        task,
        feedforward: j.transpose() * chol.solve(u_ff),
        total,
        damping: lambda2.sqrt(),
        manipulability: manip,
    }
}

/// Scale `v` uniformly (keeping its direction) so that `lo_i ≤ v_i ≤ hi_i` (with
/// `lo_i ≤ 0 ≤ hi_i`); returns the factor applied (1 when nothing was scaled).
pub fn scale_into(v: &mut Vec7, lo: &[f64; DOF], hi: &[f64; DOF]) -> f64 {
    let mut s = 1.0_f64;
    for i in 0..DOF {
        if v[i] > hi[i] {
            s = s.min(hi[i].max(0.0) / v[i]);
        } else if v[i] < lo[i] {
            s = s.min(lo[i].min(0.0) / v[i]);
        }
    }
    if s < 1.0 {
        *v *= s;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::panda::{self, PANDA_JOINT_LIMITS, Q_READY};

    #[test]
    fn away_from_singularities_the_task_is_met_exactly() {
        let q = Vec7::from(Q_READY);
        let j = panda::geometric_jacobian(&q);
        let u = Vector6::new(0.1, -0.2, 0.05, 0.3, 0.0, -0.1);
        let q0 = mid_range_velocity(&q, &PANDA_JOINT_LIMITS, 1.0);
        let s = solve(&j, &u, &u, &q0, &IkParams::default());
        assert_eq!(s.damping, 0.0);
        assert!(s.manipulability > IkParams::default().manipulability_threshold);
        // Both the task part and task + null space reproduce u (null space is invisible).
        assert!((j * s.task - u).amax() < 1e-12);
        assert!((j * s.total - u).amax() < 1e-12);
        // The null-space part is non-zero: q4 and q6 are off mid-range at "ready".
        assert!((s.total - s.task).norm() > 1e-3);
    }

    #[test]
    fn at_a_singularity_damping_bounds_the_joint_speed() {
        // The DH zero: the arm stretched straight up, axes 1, 3, 5 aligned.
        let q = Vec7::zeros();
        let j = panda::geometric_jacobian(&q);
        let p = IkParams::default();
        let u = Vector6::new(0.0, 0.0, 0.1, 0.0, 0.0, 0.0); // along the stretched arm
        let s = solve(&j, &u, &u, &Vec7::zeros(), &p);
        assert!(s.manipulability < p.manipulability_threshold);
        assert!(
            (s.damping - p.damping_max).abs() < 0.2 * p.damping_max,
            "{}",
            s.damping
        );
        assert!(s.task.iter().all(|v| v.is_finite()));
        // ‖J# u‖ ≤ ‖u‖ / (2 λ) for any J (σ/(σ² + λ²) ≤ 1/(2λ)).
        assert!(s.task.norm() <= u.norm() / (2.0 * s.damping) + 1e-12);
    }

    #[test]
    fn scaling_keeps_direction_and_bounds() {
        let mut v = Vec7::from([2.0, -1.0, 0.5, 0.0, 0.0, 0.0, 4.0]);
        let before = v;
        let s = scale_into(&mut v, &[-1.0; DOF], &[1.0; DOF]);
        assert!((s - 0.25).abs() < 1e-15);
        assert!((v - before * 0.25).amax() < 1e-15);
    }
}
