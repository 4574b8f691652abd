//! Dynamic movement primitives (DMPs) over unit dual quaternions, after Chandra et al. (2022),
//! and the online twist-limited filter.
//!
//! It *is*: the canonical system and Gaussian basis ([`basis`]), Pastor-form transformation
//! systems with allocation-free integrators ([`transform`]), the coupled DQ-DMP on the screw
//! displacement and the decoupled position + quaternion baseline learned from demonstrations
//! ([`skill`]), multi-arm skills driven by one canonical system, the scissors experiment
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
//! - [`scissors`]: the paper's synthetic experiment (Sec. VII-B.1).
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
