//! dqdmp-skills-api: the interface of the skills service, for whoever calls it.
//!
//! It *is*: the [`SkillsApi`] trait (every operation the service offers), its error type
//! [`ApiError`] with the stable [`ErrorCode`]s, the request limits every caller and the service
//! agree on ([`limits`]), and [`ZenohSkills`], the client that reaches a skills service over
//! Zenoh queries (in this process or on another machine). The gateway and the CLI depend on this
//! crate, never on the service.
//!
//! It *is not*: the service. Storage, learning, planning and execution live in `dqdmp-skills`,
//! which implements [`SkillsApi`] in process and serves it on the queryables this client asks;
//! the keys and payload types of those queries live in `dqdmp-msgs`.

pub mod api;
pub mod client;
pub mod limits;

pub use api::{ApiError, ArmView, ErrorCode, SkillsApi};
pub use client::ZenohSkills;
