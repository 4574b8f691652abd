//! dqdmp-skills: the skills service.
//!
//! It *is*: persistent storage of demonstrations and versioned skills ([`store`], SQLite in
//! WAL mode, one transaction per write), learning them with the DMP crate (coupled DQ-DMP or
//! the decoupled baseline, one canonical system for both arms), executing them on the arms
//! ([`plan`]: approach, rollout, limit check and the smallest passing τ; [`exec`]: 1 kHz
//! streaming, cancel, report), live recording from the Zenoh streams, and the Zenoh
//! queryables that serve all of this to any client ([`queryable`]). [`api::SkillsApi`] is the
//! interface the gateway calls; [`LocalSkills`] implements it in process.
//!
//! It *is not*: a DMP implementation (that is `dqdmp-dmp`), an arm controller (`dqdmp-arm`:
//! executions reach the arms through [`arms::ArmLink`], over Zenoh or the simulator directly)
//! or an HTTP server (`dqdmp-gateway` is one client among others).

pub mod api;
pub mod arms;
pub mod client;
pub mod exec;
pub mod limits;
pub mod plan;
pub mod plot;
pub mod queryable;
pub mod service;
pub mod store;
pub mod synthetic;

pub use service::{LocalSkills, Skills, SkillsConfig};
pub use store::{DemoSource, Store, StoreError};
