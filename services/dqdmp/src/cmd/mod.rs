//! One module per command group.

pub mod dq;
pub mod experiment;
pub mod scissors;
pub mod skill;
