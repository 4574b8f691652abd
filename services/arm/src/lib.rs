//! dqdmp-arm: a simulated dual-arm Franka Panda that behaves like the real controller, and
//! the Zenoh service that exposes it.
//!
//! It *is*: Panda kinematics from the modified DH table (flange and Franka Hand TCP, geometric
//! and dual-quaternion pose Jacobians, checked against `tests/data/panda_fk_vectors.json`);
//! a 1 kHz differential IK (damped least squares, null-space motion to mid-range joints,
//! joint limits); the command checks of libfranka/FCI with its error names, latched until
//! reset; a watchdog and jerk-limited stop; limited joint-space motions; two arms on a bench
//! with base poses; a pre-flight check of planned Cartesian trajectories ([`rollout`]); and an
//! [`ArmBackend`] trait so that a real-robot backend can replace the simulation. It *is not*:
//! a dynamics simulator (no torques, contacts, gravity or collision checks) or a libfranka
//! binding.
//!
//! # Layout
//! - [`panda`]: kinematics and limits. [`ik`]: the differential IK.
//! - [`checks`]: finite-difference command checks and [`FrankaError`].
//! - [`sim`]: one arm's controller state machine ([`SimArm`], [`ArmBackend`]).
//! - [`dual`]: two arms and their base poses. [`rollout`]: trajectory pre-flight check.
//! - [`vectors`]: `dqdmp arm check-fk`.
//! - [`lease`]: the command lease of one arm (secret token, expiry, stop and release).
//! - [`stream`]: the per-arm jitter buffer that puts a command stream on the control ticks.
//! - [`service`]: the Zenoh service ([`run`]): command and state keys, control lease,
//!   control queryable.

// `!(x <= limit)` is deliberate throughout: it is true for NaN, so a NaN value fails a check
// instead of slipping through as `x > limit` would let it.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod checks;
pub mod dual;
mod error;
pub mod ik;
pub mod lease;
pub mod panda;
pub mod rollout;
pub mod service;
pub mod sim;
pub mod stream;
pub mod vectors;

pub use checks::{FrankaError, Violation};
pub use dual::{ArmSide, DualArm, DualArmConfig};
pub use error::ArmError;
pub use rollout::{RolloutOptions, RolloutReport, check_cartesian_rollout};
pub use service::{ArmServiceConfig, ServiceError, run};
pub use sim::{ArmBackend, ArmConfig, ArmSnapshot, ArmStatus, SimArm, StopCause};
