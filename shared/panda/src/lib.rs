//! dqdmp-panda: the Franka Panda model and the arm rules, as one library that the arm service,
//! the skills planner and the in-process simulated arms share, so that a rule changes in one
//! place.
//!
//! It *is*: Panda kinematics from the modified DH table (flange and Franka Hand TCP, geometric
//! and dual-quaternion pose Jacobians, checked against `tests/data/panda_fk_vectors.json`);
//! a 1 kHz differential IK (damped least squares, null-space motion to mid-range joints,
//! joint limits); the command checks of libfranka/FCI with its error names, latched until
//! reset; a watchdog and jerk-limited stop; limited joint-space motions; two arms on a bench
//! with base poses; a pre-flight check of planned Cartesian trajectories ([`rollout`]); the
//! command lease of an arm ([`lease`]); and the leased bench ([`bench`]): lease, refusal
//! counters, the latched command's sequence, the `stop` reply and the wire [`dqdmp_msgs::ArmState`]
//! of each arm. An [`ArmBackend`] trait lets a real-robot backend replace the simulation.
//!
//! It *is not*: a dynamics simulator (no torques, contacts, gravity or collision checks), a
//! libfranka binding, or a service: no Zenoh, no clock, no threads. The arm service
//! (`dqdmp-arm`) puts it on the network with a jitter buffer and a 1 kHz loop.
//!
//! # Layout
//! - [`panda`]: kinematics and limits. [`ik`]: the differential IK.
//! - [`checks`]: finite-difference command checks and [`FrankaError`].
//! - [`sim`]: one arm's controller state machine ([`SimArm`], [`ArmBackend`]).
//! - [`dual`]: two arms and their base poses. [`rollout`]: trajectory pre-flight check.
//! - [`lease`]: the command lease of one arm (secret token, expiry, stop and release).
//! - [`brake`]: the path-keeping stop's common time scaling and its duration.
//! - [`bench`]: both arms with their leases, as the wire sees them ([`LeasedBench`]).
//! - [`vectors`]: `dqdmp arm check-fk`.

// `!(x <= limit)` is deliberate throughout: it is true for NaN, so a NaN value fails a check
// instead of slipping through as `x > limit` would let it.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod bench;
pub mod brake;
pub mod checks;
pub mod dual;
mod error;
pub mod ik;
pub mod lease;
pub mod panda;
pub mod rollout;
pub mod sim;
pub mod vectors;

pub use bench::{LeasedBench, StreamView, wire_status};
pub use checks::{FrankaError, Violation};
pub use dual::{ArmMount, ArmSide, DualArm, DualArmConfig};
pub use error::ArmError;
pub use rollout::{RolloutChecker, RolloutOptions, RolloutReport, check_cartesian_rollout};
pub use sim::{
    ArmBackend, ArmConfig, ArmSnapshot, ArmStatus, Disturbance, Disturbed, SimArm, StopCause,
};
