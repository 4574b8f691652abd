//! dqdmp-arm: the arm service, the simulated dual-arm Franka Panda of [`dqdmp_panda`] on Zenoh.
//!
//! It *is*: the wiring of the bench ([`dqdmp_panda::LeasedBench`]: the arms, their leases and
//! their states) to the command, state and control keys of `dqdmp-msgs`; a per-arm jitter
//! buffer ([`stream`]) that puts a command stream on the 1 kHz control ticks; the control loop
//! on a monotonic clock and a publisher thread. It *is not*: the arm model or its rules (the
//! kinematics, IK, libfranka checks, leases and state assembly live in `dqdmp-panda`, shared
//! with the skills planner and the in-process simulated arms).
//!
//! # Layout
//! - [`service`]: the Zenoh service ([`run`]): command and state keys, control lease,
//!   control queryable.
//! - [`stream`]: the per-arm jitter buffer that puts a command stream on the control ticks.
//! - [`ServiceError`]: why the service could not run.
//!
//! The model's types are re-exported for the CLI and for tests that start the service.

mod error;
pub mod service;
pub mod stream;

pub use dqdmp_panda::{
    ArmBackend, ArmConfig, ArmError, ArmSide, ArmSnapshot, ArmStatus, DualArm, DualArmConfig,
    FrankaError, RolloutOptions, RolloutReport, SimArm, StopCause, Violation,
    check_cartesian_rollout, checks, dual, ik, lease, panda, rollout, sim, vectors,
};
pub use error::ServiceError;
pub use service::{ArmServiceConfig, run};
