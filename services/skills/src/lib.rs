//! dqdmp-skills: the skills service.
//!
//! It *is*: persistent storage of demonstrations and versioned skills ([`store`], SQLite in
//! WAL mode, one transaction per write), learning them with the DMP crate (coupled DQ-DMP or
//! the decoupled baseline, one canonical system for both arms), executing them on the arms
//! ([`execution`]: claim the arms, [`plan`] (approach, rollout, limit check and the smallest
//! passing τ), [`exec`] (1 kHz streaming, cancel, report), store the outcome), live recording
//! from the Zenoh streams, and the Zenoh queryables that serve all of this to any client
//! ([`queryable`]). [`run`] is the service, as `dqdmp skills`, `dqdmp up` and `dqdmp demo`
//! start it; [`LocalSkills`] implements `dqdmp_skills_api::SkillsApi` in process.
//!
//! It *is not*: the interface its clients compile against (`dqdmp-skills-api`: the
//! `SkillsApi` trait, its errors and limits, the Zenoh client), a DMP implementation
//! (`dqdmp-dmp`), an arm controller (`dqdmp-arm`: executions reach the arms through
//! [`arms::ArmLink`], over Zenoh or the simulator directly) or an HTTP server
//! (`dqdmp-gateway` is one client among others).

pub mod arms;
pub mod exec;
pub mod execution;
pub mod experiment;
pub mod limits;
pub mod plan;
pub mod plot;
pub mod queryable;
mod run;
pub mod service;
pub mod stop;
pub mod stop_experiment;
pub mod store;
pub mod synthetic;

pub use run::{ArmsLink, ServiceConfig, ServiceError, run};
pub use service::{LocalSkills, Skills, SkillsConfig};
pub use store::{DemoSource, Store, StoreError};
