//! Dynamic movement primitives (DMPs) over unit dual quaternions, after Chandra et al. (2022),
//! and the online twist-limited filter.
//!
//! It *is*: the canonical system and Gaussian basis ([`basis`]), Pastor-form transformation
//! systems with allocation-free integrators ([`transform`]), the coupled DQ-DMP on the screw
//! displacement and the decoupled position + quaternion baseline learned from demonstrations
//! ([`skill`]), multi-arm skills driven by one canonical system, the scissors experiment
//! ([`scissors`]), trajectory file parsing ([`io`]) and the online filter ([`filter`]).
//! It *is not*: a robot controller, a planner with obstacles, or a storage layer (skills are
//! serde values; services decide where they live).

mod error;

pub mod basis;
pub mod demo;
pub mod filter;
pub mod io;
pub mod scissors;
pub mod skill;
pub mod transform;

pub use basis::{Basis, CanonicalSystem};
pub use demo::Demonstration;
pub use error::DmpError;
pub use skill::{Fit, LearnConfig, Method, RolloutOptions, Runner, Skill, Trajectory};
pub use transform::{Gains, QuaternionSystem, ScrewAttractor, TransformationSystem};
