//! The velocity-twist limit: segment durations (eq. 14) and the projection that makes the limit
//! a hard invariant of the filter output.

use crate::DmpError;
use dqdmp_dq::Twist;
use dqdmp_dq::nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// A limit on a velocity twist `(ω, v)`.
///
/// Which twist it applies to is fixed per method (see the [module docs](super)): for the
/// coupled filter, the body twist `(ω_b, v_b)` with `v_b = Rᵀ ṫ` (the velocity of the frame
/// origin in body coordinates); for the decoupled filter, `(ω_b, ṫ)` (angular in body, linear
/// in world coordinates, the frame each of its interpolators is linear in). In
/// [`TwistLimit::Norm`] mode the frame does not matter: `|ω_b| = |ω|` and `|v_b| = |ṫ|`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case", deny_unknown_fields)]
pub enum TwistLimit {
    /// `|ω| ≤ w_max` (rad/s) and `|v| ≤ v_max` (m/s): angular speed and the linear speed of
    /// the frame origin. Frame-independent; the default.
    Norm {
        /// Angular speed limit, rad/s.
        w_max: f64,
        /// Linear speed limit of the frame origin, m/s.
        v_max: f64,
    },
    /// `|ω_i| ≤ max[i]`, `|v_i| ≤ max[3 + i]` (the paper's eq. 14: element-wise division of the
    /// twist by `ω̂_max`).
    PerComponent {
        /// `[ωx, ωy, ωz, vx, vy, vz]` limits, rad/s and m/s.
        max: [f64; 6],
    },
}

impl Default for TwistLimit {
    /// The paper's experiment: 0.5 rad/s and 0.5 m/s.
    fn default() -> Self {
        Self::Norm {
            w_max: 0.5,
            v_max: 0.5,
        }
    }
}

fn check(name: &'static str, v: f64) -> Result<(), DmpError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(DmpError::InvalidParameter {
            name,
            value: v,
            reason: "velocity limits must be finite and > 0",
        })
    }
}

/// Scales `v` onto the ball of radius `r` if it is outside.
fn ball(v: &Vector3<f64>, r: f64) -> Vector3<f64> {
    let n = v.norm();
    if n > r { v * (r / n) } else { *v }
}

fn boxed(v: &Vector3<f64>, m: &[f64]) -> Vector3<f64> {
    Vector3::new(
        v.x.clamp(-m[0], m[0]),
        v.y.clamp(-m[1], m[1]),
        v.z.clamp(-m[2], m[2]),
    )
}

fn box_ratio(v: &Vector3<f64>, m: &[f64]) -> f64 {
    (v.x.abs() / m[0])
        .max(v.y.abs() / m[1])
        .max(v.z.abs() / m[2])
}

impl TwistLimit {
    /// Norm limits with angular `w_max` and linear `v_max`.
    pub fn norm(w_max: f64, v_max: f64) -> Self {
        Self::Norm { w_max, v_max }
    }

    /// Every limit finite and positive.
    pub fn validate(&self) -> Result<(), DmpError> {
        match self {
            Self::Norm { w_max, v_max } => {
                check("w_max", *w_max)?;
                check("v_max", *v_max)
            }
            Self::PerComponent { max } => max.iter().try_for_each(|m| check("max", *m)),
        }
    }

    /// `max(|ω| / ω_max, |v| / v_max)` (or per component): at most 1 under the limit. It is
    /// positively homogeneous, so it is also the smallest duration in seconds that keeps a
    /// constant-twist motion over the displacement `xi` under the limit (eq. 14).
    pub fn ratio(&self, xi: &Twist) -> f64 {
        self.angular_ratio(&xi.w).max(self.linear_ratio(&xi.v))
    }

    /// The angular part of [`TwistLimit::ratio`].
    pub fn angular_ratio(&self, w: &Vector3<f64>) -> f64 {
        match self {
            Self::Norm { w_max, .. } => w.norm() / w_max,
            Self::PerComponent { max } => box_ratio(w, &max[..3]),
        }
    }

    /// The linear part of [`TwistLimit::ratio`].
    pub fn linear_ratio(&self, v: &Vector3<f64>) -> f64 {
        match self {
            Self::Norm { v_max, .. } => v.norm() / v_max,
            Self::PerComponent { max } => box_ratio(v, &max[3..]),
        }
    }

    /// The Euclidean projection onto the set of twists under the limit (a ball or a box per
    /// part). The set is convex, so the projection is non-expansive: it never increases the
    /// change of velocity from one step to the next, it only removes excess speed.
    pub fn project(&self, xi: &Twist) -> Twist {
        match self {
            Self::Norm { w_max, v_max } => Twist::new(ball(&xi.w, *w_max), ball(&xi.v, *v_max)),
            Self::PerComponent { max } => {
                Twist::new(boxed(&xi.w, &max[..3]), boxed(&xi.v, &max[3..]))
            }
        }
    }

    /// The linear speed limit in norm mode, the per-component linear limits' smallest value
    /// otherwise (the radius of the largest ball inside the box).
    pub fn linear_speed_bound(&self) -> f64 {
        match self {
            Self::Norm { v_max, .. } => *v_max,
            Self::PerComponent { max } => max[3].min(max[4]).min(max[5]),
        }
    }

    /// As [`TwistLimit::linear_speed_bound`] for the angular part.
    pub fn angular_speed_bound(&self) -> f64 {
        match self {
            Self::Norm { w_max, .. } => *w_max,
            Self::PerComponent { max } => max[0].min(max[1]).min(max[2]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ratio_is_the_minimum_duration_and_projection_lands_on_the_boundary() {
        let lim = TwistLimit::norm(0.5, 0.25);
        let xi = Twist::from_array([0.3, 0.0, 0.4, 0.0, 1.0, 0.0]);
        // |ω| = 0.5 → 1 s; |v| = 1 → 4 s.
        assert!((lim.ratio(&xi) - 4.0).abs() < 1e-15);
        let p = lim.project(&(xi * 10.0));
        assert!((p.w.norm() - 0.5).abs() < 1e-15 && (p.v.norm() - 0.25).abs() < 1e-15);
        let pc = TwistLimit::PerComponent {
            max: [1.0, 1.0, 0.1, 1.0, 2.0, 1.0],
        };
        assert!((pc.ratio(&xi) - 4.0).abs() < 1e-15);
        let p = pc.project(&(xi * 10.0));
        assert_eq!(p.to_array(), [1.0, 0.0, 0.1, 0.0, 2.0, 0.0]);
        assert!(TwistLimit::norm(0.0, 1.0).validate().is_err());
        assert!(TwistLimit::norm(f64::NAN, 1.0).validate().is_err());
    }
}
