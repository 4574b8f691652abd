use crate::checks::Violation;
use crate::sim::ArmStatus;

/// Why an arm refused a request.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ArmError {
    /// The command broke a controller rule; the arm stops and the error is latched.
    #[error("command refused: {0}")]
    Violation(Violation),
    /// An earlier error is latched; nothing moves until it is reset.
    #[error("error latched until reset: {0}")]
    Latched(Violation),
    /// The arm is doing something that this request cannot interrupt.
    #[error("arm is busy ({status:?}): {what}")]
    Busy {
        /// What the arm is doing.
        status: ArmStatus,
        /// What was refused.
        what: &'static str,
    },
    /// A requested target is unusable (not finite, outside the joint range, bad factor).
    #[error("invalid request: {0}")]
    InvalidRequest(String),
    /// A trajectory to check has no poses or a non-positive sample interval.
    #[error("invalid trajectory: {0}")]
    InvalidTrajectory(String),
}
