use thiserror::Error;

/// Why a demonstration could not be learned, a skill could not be built or rolled out.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum DmpError {
    /// A demonstration needs at least three samples for second derivatives.
    #[error("demonstration has {got} samples; at least {min} are needed")]
    TooFewSamples {
        /// Samples given.
        got: usize,
        /// Minimum accepted.
        min: usize,
    },
    /// Timestamps must increase strictly.
    #[error("timestamp {t} at sample {index} does not increase (previous {prev})")]
    NonIncreasingTime {
        /// Index of the offending sample.
        index: usize,
        /// The previous timestamp.
        prev: f64,
        /// The offending timestamp.
        t: f64,
    },
    /// A value is NaN or infinite.
    #[error("non-finite {what} at sample {index}")]
    NonFinite {
        /// Index of the offending sample.
        index: usize,
        /// Which quantity (`"time"`, `"position"`, `"quaternion"`, `"pose"`).
        what: &'static str,
    },
    /// A quaternion's norm is further from 1 than the accepted tolerance.
    #[error("quaternion at sample {index} has norm {norm}; more than {tolerance} from 1")]
    NonUnitQuaternion {
        /// Index of the offending sample.
        index: usize,
        /// Its norm.
        norm: f64,
        /// The tolerance applied.
        tolerance: f64,
    },
    /// The number of basis functions must be at least one.
    #[error("the number of basis functions must be at least 1")]
    NoBasisFunctions,
    /// A scalar parameter is out of range.
    #[error("invalid {name} = {value}: {reason}")]
    InvalidParameter {
        /// Parameter name as the user knows it (`"k"`, `"alpha_s"`, `"tau"`, ...).
        name: &'static str,
        /// The value given.
        value: f64,
        /// What is required.
        reason: &'static str,
    },
    /// A per-arm list (demonstrations, starts, goals) has the wrong length.
    #[error("expected {expected} {what}, got {got}")]
    ArmCount {
        /// What was counted.
        what: &'static str,
        /// How many the skill has.
        expected: usize,
        /// How many were given.
        got: usize,
    },
    /// The skill data is inconsistent (e.g. weight rows do not match the basis).
    #[error("inconsistent skill: {0}")]
    InvalidSkill(String),
    /// The regression's normal equations could not be solved.
    #[error("weight regression failed: the normal equations are not positive definite")]
    Regression,
}
