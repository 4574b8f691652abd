use nalgebra::{Vector3, Vector6};
use serde::{Deserialize, Serialize};
use std::ops::{Add, AddAssign, Mul, Neg, Sub};

/// A twist or screw 6-vector `(ω, v)`: angular part first, then linear.
///
/// As a displacement it is `2 ln x = (θ l, d l + θ m)` (pytransform3d's exponential
/// coordinates); as a velocity it is `(ω, v)` in rad/s and m/s. Which frame it lives in is
/// the caller's business: [`crate::Udq::adjoint`] moves it between frames.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// Angular part ω.
    pub w: Vector3<f64>,
    /// Linear part v.
    pub v: Vector3<f64>,
}

impl Twist {
    /// The zero twist.
    pub const ZERO: Self = Self {
        w: Vector3::new(0.0, 0.0, 0.0),
        v: Vector3::new(0.0, 0.0, 0.0),
    };

    /// From angular and linear parts.
    pub const fn new(w: Vector3<f64>, v: Vector3<f64>) -> Self {
        Self { w, v }
    }

    /// From `[ωx, ωy, ωz, vx, vy, vz]`.
    pub fn from_array(a: [f64; 6]) -> Self {
        Self {
            w: Vector3::new(a[0], a[1], a[2]),
            v: Vector3::new(a[3], a[4], a[5]),
        }
    }

    /// As `[ωx, ωy, ωz, vx, vy, vz]`.
    pub fn to_array(&self) -> [f64; 6] {
        [self.w.x, self.w.y, self.w.z, self.v.x, self.v.y, self.v.z]
    }

    /// As an nalgebra 6-vector `(ω; v)`.
    pub fn to_vector6(&self) -> Vector6<f64> {
        Vector6::from(self.to_array())
    }

    /// From an nalgebra 6-vector `(ω; v)`.
    pub fn from_vector6(x: &Vector6<f64>) -> Self {
        Self::from_array([x[0], x[1], x[2], x[3], x[4], x[5]])
    }

    /// The half-twist, i.e. the screw logarithm whose exponential is this displacement.
    pub fn to_log(&self) -> DqLog {
        DqLog {
            a: self.w * 0.5,
            b: self.v * 0.5,
        }
    }

    /// Every component finite.
    pub fn is_finite(&self) -> bool {
        self.w.iter().chain(self.v.iter()).all(|c| c.is_finite())
    }
}

impl Add for Twist {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self::new(self.w + o.w, self.v + o.v)
    }
}

impl AddAssign for Twist {
    fn add_assign(&mut self, o: Self) {
        self.w += o.w;
        self.v += o.v;
    }
}

impl Sub for Twist {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self::new(self.w - o.w, self.v - o.v)
    }
}

impl Neg for Twist {
    type Output = Self;
    fn neg(self) -> Self {
        Self::new(-self.w, -self.v)
    }
}

impl Mul<f64> for Twist {
    type Output = Self;
    fn mul(self, s: f64) -> Self {
        Self::new(self.w * s, self.v * s)
    }
}

/// The screw logarithm of a UDQ: the pure dual quaternion `a + ε b` with
/// `a = (θ/2) l` and `b = (d/2) l + (θ/2) m`. Stored as `[0, a, 0, b]` in 8-vector form.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DqLog {
    /// Vector part of the real quaternion: `(θ/2) l`.
    pub a: Vector3<f64>,
    /// Vector part of the dual quaternion: `(d/2) l + (θ/2) m`.
    pub b: Vector3<f64>,
}

impl DqLog {
    /// The twist `2 (a, b)`.
    pub fn to_twist(&self) -> Twist {
        Twist::new(self.a * 2.0, self.b * 2.0)
    }

    /// As the 8-vector pure dual quaternion `[0, ax, ay, az, 0, bx, by, bz]`.
    pub fn to_array(&self) -> [f64; 8] {
        [
            0.0, self.a.x, self.a.y, self.a.z, 0.0, self.b.x, self.b.y, self.b.z,
        ]
    }

    /// Scales the log (a power of the UDQ in the exponential).
    pub fn scale(&self, u: f64) -> Self {
        Self {
            a: self.a * u,
            b: self.b * u,
        }
    }
}
