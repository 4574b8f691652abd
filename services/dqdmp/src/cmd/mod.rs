//! One module per command group.

pub mod arm;
pub mod bench;
pub mod dq;
pub mod experiment;
pub mod filter_exp;
pub mod filter_svc;
pub mod mocap;
pub mod router;
pub mod scissors;
pub mod skill;
