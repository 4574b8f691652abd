//! Dynamic movement primitives (DMPs) over unit dual quaternions, after Chandra et al. (2022),
//! and the online twist-limited filter.
//!
//! It *is*: the canonical system and Gaussian basis ([`basis`]), Pastor-form transformation
//! systems with allocation-free integrators ([`transform`]), the coupled DQ-DMP on the screw
//! displacement and the decoupled position + quaternion baseline learned from demonstrations
//! ([`skill`]), multi-arm skills driven by one canonical system, closed-loop execution on the
//! measured arm poses ([`feedback`]), the scissors experiment
//! ([`scissors`]), trajectory file parsing ([`io`]), the online filter ([`filter`]) and the
//! noise and blends of synthetic demonstrations ([`synth`]).
//! It *is not*: a robot controller, a planner with obstacles, or a storage layer (skills are
//! serde values; services decide where they live).
//!
//! # Layout
//! - [`basis`]: canonical system `τ ṡ = −α_s s` and the N Gaussian kernels (eq. 7-9).
//! - [`transform`]: eq. 5-6 as allocation-free steps: [`TransformationSystem`] (N-D,
//!   trapezoidal), [`QuaternionSystem`] (Ude 2014), [`ScrewAttractor`] (forcing-free DQ-DMP
//!   towards a moving goal, for the filter).
//! - [`demo`]: validated demonstrations and the derivative scheme for irregular samples.
//! - [`skill`]: learning ([`Skill::learn`]), the serde [`Skill`], open-loop rollout and the
//!   online [`Runner`].
//! - [`feedback`]: [`ClosedLoop`], an execution that steps on the measured arm poses with
//!   phase stopping and the relative-pose coupling of two arms ([`Feedback`]).
//! - [`scissors`]: the paper's synthetic experiment (Sec. VII-B.1).
//!
//! # Closing the loop
//! An open-loop [`Runner`] runs on when an arm lags, is held or is pushed, and an object held
//! by two arms is stretched. [`ClosedLoop::step`] takes the latest measured pose of every arm
//! and returns the next commands, allocation-free, for a 1 kHz loop:
//! - *phase stopping* (`Feedback::phase_stop`, α_e): the plan's clock (phase and
//!   transformation systems alike) runs at `1/(1 + α_e ē²)` of real time, `ē` the weighted
//!   tracking error of all arms beyond a dead band, so the plan waits for a lagging arm;
//! - *relative-pose coupling* (`Feedback::relative`, k_c; two arms): a coupling term on both
//!   arms' transformation systems proportional to the error twist between the demonstrated
//!   relative pose `x_l* x_r` at the current phase and the measured one, split between the
//!   arms (`weights`, ½ each), saturated; on the screw displacement for coupled skills, on
//!   position and quaternion separately for decoupled ones (movement_primitives' way).
//!
//! Both are off by default (`"feedback": {"phase_stop": α_e, "relative": k_c}` in JSON
//! turns them on). The stability argument (a strictly positive real correction filter, a
//! Routh–Hurwitz bound with lagging arms, a hard bound on each correction) and the measured
//! figures are in [`feedback`]'s docs.
//!
//! # Units
//! Time in seconds, lengths in metres, angles in radians. τ = 1 replays at the demonstrated
//! speed (τ = 2: twice as long); K (1/s²) and D (1/s) are the gains at τ = 1.
//!
//! ```
//! use dqdmp_dmp::{Demonstration, LearnConfig, RolloutOptions, Skill};
//! use dqdmp_dq::{Udq, nalgebra::{UnitQuaternion, Vector3}};
//! // A 2 s screw motion sampled at 100 Hz, smooth start and stop.
//! let demo = Demonstration::new((0..=200).map(|i| {
//!     let t = i as f64 / 100.0;
//!     let u = t / 2.0;
//!     let s = u * u * (3.0 - 2.0 * u);
//!     let pose = Udq::from_rt(
//!         &UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 1.2 * s)),
//!         &Vector3::new(0.3 * s, 0.1, 0.05 * s),
//!     );
//!     (t, pose)
//! }))?;
//! let skill = Skill::learn(&[demo], &LearnConfig { basis: 30, ..LearnConfig::default() })?;
//! assert!(skill.arms[0].training_error.max_pos_err_m < 1e-3);
//! let slow = skill.rollout(&RolloutOptions { tau: 2.0, ..RolloutOptions::default() })?;
//! assert!((slow.t.last().copied().unwrap_or(0.0) - 4.0).abs() < 1e-9);
//! # Ok::<(), dqdmp_dmp::DmpError>(())
//! ```

mod error;

pub mod basis;
pub mod demo;
pub mod feedback;
pub mod filter;
pub mod io;
pub mod scissors;
pub mod skill;
pub mod synth;
pub mod transform;

pub use basis::{Basis, CanonicalSystem};
pub use demo::Demonstration;
pub use error::DmpError;
pub use feedback::{ClosedLoop, Feedback};
pub use skill::{Fit, LearnConfig, Method, RolloutOptions, Runner, Skill, Trajectory};
pub use transform::{Gains, QuaternionSystem, ScrewAttractor, TransformationSystem};
