//! Unit dual quaternion (UDQ) math for dqdmp: poses as screw motions.
//!
//! This crate is the exact-arithmetic foundation of the DMPs, the online filter and the arm
//! kinematics. It *is*: a [`Udq`] type that always holds a unit dual quaternion, the principal
//! screw logarithm and its exponential, powers, ScLERP, error twists, screw parameters, the
//! adjoint of twists, and conversions to `nalgebra` types and 4x4 matrices. It *is not*: a
//! general dual-number library, a kinematics library or a trajectory generator.
//!
//! # Conventions
//! - A UDQ is `[w x y z | w x y z]`: the real (rotation) quaternion, then the dual quaternion.
//! - The dual part is `½ (0, t) r` for translation `t` and rotation `r`; Hamilton product.
//! - The classical conjugate `p* + ε q*` is the inverse of a UDQ.
//! - The screw logarithm is `ln x = (θ/2) l + ε((d/2) l + (θ/2) m)` (a pure dual quaternion,
//!   [`DqLog`]); its double `(θ l, d l + θ m) = (ω, v)` is the [`Twist`] (pytransform3d's
//!   exponential coordinates, `T = expm([ω]×, v; 0, 0)`).
//!
//! # Numerics and documented choices
//! - Angles come from `atan2`, never `acos`, so a 1e-9 rad rotation keeps full relative
//!   precision and ScLERP stays exact for tiny relative rotations.
//! - θ → 0 uses series forms; the dual part of the log is `½ J_l⁻¹(θ l) t`, so a tiny rotation
//!   with a translation perpendicular to its axis never builds the (huge) moment `m` alone.
//! - The principal log takes the `w ≥ 0` representative. At exactly `w = 0` (θ = π) both axes are
//!   equally valid and the given one is kept (−x gives −l).
//! - [`Udq::log_raw`] is the log of the representative exactly as given (θ ∈ [0, 2π)); it is
//!   undefined for `−1 + ε(…)` (a 2π turn has no axis) and returns [`DqError::NoLog`].
//! - Pure translation has θ = 0, `ln x = ε t/2` and an infinite pitch (`pitch: None`).

mod error;
mod screw;
mod twist;
mod udq;
pub mod vectors;

pub use error::DqError;
pub use screw::ScrewParams;
pub use twist::{DqLog, Twist};
pub use udq::{UNIT_TOLERANCE, Udq};

/// Re-exported so that users name exactly the nalgebra this crate was built with.
pub use nalgebra;
