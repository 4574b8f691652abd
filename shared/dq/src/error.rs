use thiserror::Error;

/// Why a value could not be turned into, or computed from, a unit dual quaternion.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum DqError {
    /// A component is NaN or infinite.
    #[error("dual quaternion has a non-finite component")]
    NonFinite,
    /// The real part's norm is too far from 1 to be a rotation (or is zero).
    #[error("real part norm {norm} is not 1 (tolerance {tolerance})")]
    NonUnitReal {
        /// |r| as given.
        norm: f64,
        /// The tolerance that was applied.
        tolerance: f64,
    },
    /// The dual part is not orthogonal to the real part (`r · d ≠ 0`).
    #[error("dual part is not orthogonal to the real part (r.d = {dot}, tolerance {tolerance})")]
    NonOrthogonalDual {
        /// The 4-D dot product r · d.
        dot: f64,
        /// The tolerance that was applied.
        tolerance: f64,
    },
    /// A 3x3 block that should be a rotation is not orthonormal with determinant +1.
    #[error("matrix is not a rigid transform (orthonormality error {error})")]
    NotRigid {
        /// Largest deviation of RᵀR from I, or of the last row from (0, 0, 0, 1).
        error: f64,
    },
    /// The raw logarithm of `−1 + ε(…)` is undefined: a 2π turn has no axis.
    #[error("logarithm undefined: rotation by 2π (real part -1) has no axis")]
    NoLog,
}
