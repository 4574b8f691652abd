//! One module per command group.

pub mod arm;
pub mod dq;
pub mod experiment;
pub mod filter_exp;
pub mod scissors;
pub mod skill;
