//! One module per command group.

pub mod arm;
pub mod bench;
pub mod demo;
pub mod dq;
pub mod experiment;
pub mod filter_exp;
pub mod filter_svc;
pub mod gateway_svc;
pub mod mocap;
pub mod router;
pub mod scissors;
pub mod skill;
pub mod skills_svc;
pub mod up;
