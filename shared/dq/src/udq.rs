use crate::{DqError, DqLog, ScrewParams, Twist};
use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point3, Quaternion, Rotation3, Translation3, UnitDualQuaternion,
    UnitQuaternion, Vector3,
};
use serde::{Deserialize, Serialize};
use std::ops::{Mul, MulAssign};

/// Default tolerance on `| |r| − 1 |` and `|r · d|` when a UDQ is built from outside data.
/// Values inside it are renormalised; values outside it are rejected.
pub const UNIT_TOLERANCE: f64 = 1e-6;

/// Below this |sin(θ/2)| the log uses series forms (see the crate docs).
const LOG_SERIES_S: f64 = 1e-2;
/// At or below this |v| with w < 0 the raw log is undefined (see [`Udq::log_raw`]).
const RAW_LOG_MIN_S: f64 = 8.0 * f64::EPSILON;
/// Below this |θ/2| the exponential uses series forms.
const EXP_SERIES_PHI: f64 = 1e-2;

/// A unit dual quaternion `r + ε d` with `|r| = 1` and `r · d = 0`: a rigid transform.
///
/// Every constructor keeps that invariant, so [`Udq::log`] is total. `x` and `−x` are the same
/// pose; operations that care (log, ScLERP, error twists) pick the `w ≥ 0` representative.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(into = "[f64; 8]", try_from = "[f64; 8]")]
pub struct Udq {
    real: Quaternion<f64>,
    dual: Quaternion<f64>,
}

#[inline]
fn quat_from_vec(v: &Vector3<f64>) -> Quaternion<f64> {
    Quaternion::new(0.0, v.x, v.y, v.z)
}

#[inline]
fn quat_dot(a: &Quaternion<f64>, b: &Quaternion<f64>) -> f64 {
    a.w * b.w + a.i * b.i + a.j * b.j + a.k * b.k
}

/// Hamilton product on plain components: nalgebra's generic one costs about twice the
/// instructions here, and the product dominates ScLERP and the DMP loops.
#[inline(always)]
fn qmul(a: &Quaternion<f64>, b: &Quaternion<f64>) -> Quaternion<f64> {
    let (aw, ax, ay, az) = (a.w, a.i, a.j, a.k);
    let (bw, bx, by, bz) = (b.w, b.i, b.j, b.k);
    Quaternion::new(
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )
}

#[inline(always)]
fn qadd(a: &Quaternion<f64>, b: &Quaternion<f64>) -> Quaternion<f64> {
    Quaternion::new(a.w + b.w, a.i + b.i, a.j + b.j, a.k + b.k)
}

/// `v + 2 w (u × v) + 2 u × (u × v)`: rotation of v by the unit quaternion (w, u).
#[inline]
fn rotate(q: &Quaternion<f64>, v: &Vector3<f64>) -> Vector3<f64> {
    let u = q.imag();
    let uv = u.cross(v);
    v + uv * (2.0 * q.w) + u.cross(&uv) * 2.0
}

impl Udq {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            real: Quaternion::identity(),
            dual: Quaternion::new(0.0, 0.0, 0.0, 0.0),
        }
    }

    /// From a rotation and a translation (rotation first, then translation: `p' = R p + t`).
    #[inline]
    pub fn from_rt(r: &UnitQuaternion<f64>, t: &Vector3<f64>) -> Self {
        let real = *r.quaternion();
        Self {
            real,
            dual: quat_from_vec(t) * real * 0.5,
        }
    }

    /// A pure translation.
    pub fn from_translation(t: &Vector3<f64>) -> Self {
        Self::from_rt(&UnitQuaternion::identity(), t)
    }

    /// A pure rotation.
    pub fn from_rotation(r: &UnitQuaternion<f64>) -> Self {
        Self::from_rt(r, &Vector3::zeros())
    }

    /// From the parts, trusting the caller that they already form a UDQ. Internal helper for
    /// values produced by our own exact formulas.
    #[inline]
    fn from_parts_raw(real: Quaternion<f64>, dual: Quaternion<f64>) -> Self {
        Self { real, dual }
    }

    /// From `[rw rx ry rz dw dx dy dz]`, checked against [`UNIT_TOLERANCE`] and renormalised.
    pub fn try_from_array(a: [f64; 8]) -> Result<Self, DqError> {
        Self::try_from_array_tol(a, UNIT_TOLERANCE)
    }

    /// As [`Udq::try_from_array`] with a caller-chosen tolerance (mocap data uses 1e-3).
    pub fn try_from_array_tol(a: [f64; 8], tolerance: f64) -> Result<Self, DqError> {
        if a.iter().any(|c| !c.is_finite()) {
            return Err(DqError::NonFinite);
        }
        let real = Quaternion::new(a[0], a[1], a[2], a[3]);
        let dual = Quaternion::new(a[4], a[5], a[6], a[7]);
        let norm = real.norm();
        if !((norm - 1.0).abs() <= tolerance) {
            return Err(DqError::NonUnitReal { norm, tolerance });
        }
        let dot = quat_dot(&real, &dual);
        // The dual part scales with translation; compare the dot relative to its size.
        let scale = dual.norm().max(1.0);
        if !(dot.abs() <= tolerance * scale) {
            return Err(DqError::NonOrthogonalDual { dot, tolerance });
        }
        Ok(Self { real, dual }.renormalize())
    }

    /// From a rotation quaternion `[w x y z]` and translation `[x y z]`, rejecting a rotation
    /// whose norm is off by more than `tolerance` and renormalising otherwise.
    pub fn try_from_pose(q_wxyz: [f64; 4], t: [f64; 3], tolerance: f64) -> Result<Self, DqError> {
        if q_wxyz.iter().chain(t.iter()).any(|c| !c.is_finite()) {
            return Err(DqError::NonFinite);
        }
        let q = Quaternion::new(q_wxyz[0], q_wxyz[1], q_wxyz[2], q_wxyz[3]);
        let norm = q.norm();
        if !((norm - 1.0).abs() <= tolerance) {
            return Err(DqError::NonUnitReal { norm, tolerance });
        }
        Ok(Self::from_rt(
            &UnitQuaternion::new_unchecked(q / norm),
            &Vector3::from(t),
        ))
    }

    /// `[rw rx ry rz dw dx dy dz]`.
    #[inline]
    pub fn to_array(&self) -> [f64; 8] {
        let (r, d) = (&self.real, &self.dual);
        [r.w, r.i, r.j, r.k, d.w, d.i, d.j, d.k]
    }

    /// The real (rotation) quaternion.
    #[inline]
    pub fn real(&self) -> &Quaternion<f64> {
        &self.real
    }

    /// The dual quaternion `½ t r`.
    #[inline]
    pub fn dual(&self) -> &Quaternion<f64> {
        &self.dual
    }

    /// The rotation as a unit quaternion (this representative's sign).
    #[inline]
    pub fn rotation(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::new_unchecked(self.real)
    }

    /// The rotation matrix.
    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        self.rotation().to_rotation_matrix().into_inner()
    }

    /// The translation `t = 2 vec(d r*)`.
    #[inline]
    pub fn translation(&self) -> Vector3<f64> {
        (self.dual * self.real.conjugate()).imag() * 2.0
    }

    /// Makes the real part unit and removes the dual part's component along it. Both parts are
    /// divided by |r| so the translation is unchanged.
    pub fn renormalize(&self) -> Self {
        let n = self.real.norm();
        let real = self.real / n;
        let dual = self.dual / n;
        let dual = dual - real * quat_dot(&real, &dual);
        Self { real, dual }
    }

    /// The other representative `−x` of the same pose.
    #[inline]
    pub fn negated(&self) -> Self {
        Self {
            real: -self.real,
            dual: -self.dual,
        }
    }

    /// The `w ≥ 0` representative (at `w = 0` exactly, `self`).
    #[inline]
    pub fn canonical(&self) -> Self {
        if self.real.w < 0.0 {
            self.negated()
        } else {
            *self
        }
    }

    /// The classical conjugate `r* + ε d*`, which is the inverse.
    #[inline]
    pub fn conj(&self) -> Self {
        Self {
            real: self.real.conjugate(),
            dual: self.dual.conjugate(),
        }
    }

    /// The inverse transform (the conjugate).
    pub fn inverse(&self) -> Self {
        self.conj()
    }

    /// `R p + t`.
    #[inline]
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        rotate(&self.real, p) + self.translation()
    }

    /// `R v` (free vectors are not translated).
    #[inline]
    pub fn transform_vector(&self, v: &Vector3<f64>) -> Vector3<f64> {
        rotate(&self.real, v)
    }

    /// Adjoint: a twist in this frame's (body) coordinates to the reference (spatial) frame,
    /// `(R ω, R v + t × R ω)`, which equals `x ξ x*` on pure dual quaternions.
    #[inline]
    pub fn adjoint(&self, body: &Twist) -> Twist {
        let w = rotate(&self.real, &body.w);
        let v = rotate(&self.real, &body.v) + self.translation().cross(&w);
        Twist::new(w, v)
    }

    /// Inverse adjoint: a spatial twist to this frame's body coordinates.
    #[inline]
    pub fn adjoint_inv(&self, spatial: &Twist) -> Twist {
        let rc = self.real.conjugate();
        let t = self.translation();
        let w = rotate(&rc, &spatial.w);
        let v = rotate(&rc, &(spatial.v - t.cross(&spatial.w)));
        Twist::new(w, v)
    }

    /// Principal screw logarithm of the `w ≥ 0` representative. Total: every UDQ has one.
    #[inline]
    pub fn log(&self) -> DqLog {
        let c = self.canonical();
        // Only w = −1 has no log, and the canonical representative has w ≥ 0.
        log_unit(&c.real, &c.dual).unwrap_or_default()
    }

    /// Logarithm of this representative exactly as given (θ ∈ [0, 2π)), so that
    /// `exp(log_raw(x)) == x` including the sign. Undefined for `−1 + ε(…)`, and for real
    /// parts within a few ulps of −1 (|v| ≤ 8 ε), whose axis is rounding noise.
    #[inline]
    pub fn log_raw(&self) -> Result<DqLog, DqError> {
        log_unit(&self.real, &self.dual)
    }

    /// The twist `2 ln x = (θ l, d l + θ m)` (exponential coordinates).
    #[inline]
    pub fn to_twist(&self) -> Twist {
        self.log().to_twist()
    }

    /// Exponential of a pure dual quaternion (paper eq. 3); inverse of [`Udq::log`] for θ < π.
    #[inline]
    pub fn exp(log: &DqLog) -> Self {
        let (a, b) = (&log.a, &log.b);
        let phi2 = a.norm_squared();
        let phi = phi2.sqrt();
        let (sin, cos) = phi.sin_cos();
        // sin φ/φ and c = (cos φ − sin φ/φ)/φ², by Taylor series near 0: no division by φ.
        let (sinc, c) = if phi < EXP_SERIES_PHI {
            (
                1.0 - phi2 / 6.0 * (1.0 - phi2 / 20.0 * (1.0 - phi2 / 42.0)),
                -1.0 / 3.0 + phi2 * (1.0 / 30.0 - phi2 * (1.0 / 840.0 - phi2 / 45_360.0)),
            )
        } else {
            let sinc = sin / phi;
            (sinc, (cos - sinc) / phi2)
        };
        // The dual part is the derivative of the quaternion exponential at a along b (see
        // `log_unit`): d = (−sinc (a·b), sinc b + c (a·b) a).
        let ab = a.dot(b);
        let real = Quaternion::from_parts(cos, a * sinc);
        let dual = Quaternion::from_parts(-sinc * ab, b * sinc + a * (c * ab));
        Self::from_parts_raw(real, dual)
    }

    /// Exponential of a twist: `exp(ξ / 2)`.
    #[inline]
    pub fn from_twist(xi: &Twist) -> Self {
        Self::exp(&xi.to_log())
    }

    /// `x^u = exp(u ln x)` with the principal log (the short way).
    ///
    /// Fused: the exponential takes ψ = u θ/2 from the log's own angle instead of recomputing
    /// it as |u ln x| (no norm, no square root) and divides once by s = |v| and once by ψ.
    /// ScLERP is one long dependency chain (product → atan → divisions → sin_cos → product),
    /// so each division and root taken out of it shortens the latency. Near θ = 0 (where both
    /// halves need their series) it is `exp(u log x)` as written.
    #[inline]
    pub fn powf(&self, u: f64) -> Self {
        let c = self.canonical();
        let (w, v) = (c.real.w, c.real.imag());
        let s2 = v.norm_squared();
        let s = s2.sqrt();
        let phi = if s >= LOG_SERIES_S {
            half_angle(s, w)
        } else {
            0.0
        };
        let psi = u * phi;
        if s < LOG_SERIES_S || !(psi.abs() >= EXP_SERIES_PHI) {
            return Self::exp(&self.log().scale(u));
        }
        // The log (see `log_unit`): a = f v, b = f d_v + v (k (d_v·v) − d_0), both scaled by u.
        let inv_s = 1.0 / s;
        let f = phi * inv_s;
        let k = (w - f) * inv_s * inv_s;
        let (d0, dv) = (c.dual.w, c.dual.imag());
        let a = v * (f * u);
        let b = (dv * f + v * (k * dv.dot(&v) - d0)) * u;
        // The exponential (see `exp`) at |a| = |ψ|; sinc and c are even in ψ.
        let (sin, cos) = psi.sin_cos();
        let inv_psi = 1.0 / psi;
        let sinc = sin * inv_psi;
        let cc = (cos - sinc) * inv_psi * inv_psi;
        let ab = a.dot(&b);
        Self::from_parts_raw(
            Quaternion::from_parts(cos, a * sinc),
            Quaternion::from_parts(-sinc * ab, b * sinc + a * (cc * ab)),
        )
    }

    /// `exp(u log_raw x)`: the power of this representative as given.
    pub fn powf_raw(&self, u: f64) -> Result<Self, DqError> {
        Ok(Self::exp(&self.log_raw()?.scale(u)))
    }

    /// ScLERP `x_a (x_a* x_b)^u` along the shortest path; `u = 0` gives `self`, `u = 1` gives
    /// `other` (up to sign).
    #[inline]
    pub fn sclerp(&self, other: &Self, u: f64) -> Self {
        *self * (self.conj() * *other).powf(u)
    }

    /// The paper's ScLERP with no sign fix: the long way round when `x_a · x_b < 0`.
    pub fn sclerp_raw(&self, other: &Self, u: f64) -> Result<Self, DqError> {
        Ok(*self * (self.conj() * *other).powf_raw(u)?)
    }

    /// The error twist `2 ln(x* y)` from `self` to `target`, in `self`'s (body) frame, with the
    /// q/−q sign made canonical so that it always describes the short way.
    #[inline]
    pub fn error_twist(&self, target: &Self) -> Twist {
        (self.conj() * *target).to_twist()
    }

    /// Screw parameters (θ, d, l, m, point, pitch) of the `w ≥ 0` representative.
    pub fn screw(&self) -> ScrewParams {
        let c = self.canonical();
        let (w, v) = (c.real.w, c.real.imag());
        let t = c.translation();
        let s = v.norm();
        if s == 0.0 {
            let tn = t.norm();
            return ScrewParams {
                theta: 0.0,
                d: tn,
                l: (tn > 0.0).then(|| t / tn),
                m: Vector3::zeros(),
                point: Vector3::zeros(),
                pitch: None,
            };
        }
        let theta = 2.0 * s.atan2(w);
        let l = v / s;
        let d = t.dot(&l);
        // Chasles: the axis point closest to the origin is ½ (t⊥ + cot(θ/2) l × t).
        let t_perp = t - l * d;
        let point = (t_perp + l.cross(&t) * (w / s)) * 0.5;
        let m = point.cross(&l);
        ScrewParams {
            theta,
            d,
            l: Some(l),
            m,
            point: l.cross(&m),
            pitch: Some(d / theta),
        }
    }

    /// The UDQ of screw parameters (paper eq. 3). A missing axis is the identity.
    pub fn from_screw(sp: &ScrewParams) -> Self {
        let Some(l) = sp.l else {
            return Self::identity();
        };
        let (s, c) = (0.5 * sp.theta).sin_cos();
        let hd = 0.5 * sp.d;
        let real = Quaternion::from_parts(c, l * s);
        let dual = Quaternion::from_parts(-hd * s, l * (hd * c) + sp.m * s);
        Self::from_parts_raw(real, dual)
    }

    /// The 4x4 homogeneous matrix.
    pub fn to_matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.rotation_matrix());
        m.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&self.translation());
        m
    }

    /// From a 4x4 homogeneous matrix, checking that it is rigid (tolerance 1e-6); the result has
    /// `w ≥ 0`.
    pub fn try_from_matrix(m: &Matrix4<f64>) -> Result<Self, DqError> {
        if m.iter().any(|c| !c.is_finite()) {
            return Err(DqError::NonFinite);
        }
        let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let ortho = (r.transpose() * r - Matrix3::identity()).abs().max();
        let row = (m[(3, 0)].abs())
            .max(m[(3, 1)].abs())
            .max(m[(3, 2)].abs())
            .max((m[(3, 3)] - 1.0).abs());
        let error = ortho.max(row);
        if !(error <= 1e-6) || r.determinant() <= 0.0 {
            return Err(DqError::NotRigid { error });
        }
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
        Ok(Self::from_rt(&q, &t).canonical())
    }

    /// As an nalgebra isometry.
    pub fn to_isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.translation()), self.rotation())
    }

    /// Largest componentwise distance to `other`, treating `x` and `−x` as equal.
    pub fn dist_up_to_sign(&self, other: &Self) -> f64 {
        let a = self.to_array();
        let b = other.to_array();
        let plus = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        let minus = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x + y).abs())
            .fold(0.0, f64::max);
        plus.min(minus)
    }

    /// Every component finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|c| c.is_finite())
    }

    /// Applies `self` to a point given as nalgebra `Point3`.
    pub fn transform_point3(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.transform_point(&p.coords))
    }
}

/// `atan2(s, w)` for `s > 0`, evaluated as `atan(s/w)` on each half-plane: the same angle to
/// within an ulp, and about 2.4× fewer instructions than glibc's `atan2`. Never `acos`, which loses half the digits near w = ±1.
#[inline]
fn half_angle(s: f64, w: f64) -> f64 {
    if w > 0.0 {
        (s / w).atan()
    } else if w < 0.0 {
        std::f64::consts::PI - (s / -w).atan()
    } else {
        std::f64::consts::FRAC_PI_2
    }
}

/// The log of a unit dual quaternion `r + ε d` (either sign of `r`), read off the dual part
/// directly, without forming the translation or the moment.
///
/// With `r = (cos φ, sin φ l)` and `ln = a + ε b`, the dual part is the derivative of the
/// quaternion exponential at `a` along `b`: `d = (−sin φ (l·b), cos φ (l·b) l + (sin φ/φ) b⊥)`.
/// Inverting it: `l·b = cos φ (l·d_v) − sin φ d_0` and `b⊥ = (φ/sin φ) d_v⊥`, i.e.
/// `b = f d_v + k (d_v·v) v − d_0 v` with `v = sin φ l`, `f = φ/sin φ`, `k = (cos φ − f)/sin²φ`.
/// Both coefficients stay bounded as φ → 0 (series there), so nothing huge is ever formed;
/// this equals `½ J_l⁻¹(θ l) t` (checked by the property tests).
#[inline]
fn log_unit(r: &Quaternion<f64>, d: &Quaternion<f64>) -> Result<DqLog, DqError> {
    let w = r.w;
    let v = r.imag();
    let s2 = v.norm_squared();
    let s = s2.sqrt();
    let (f, k) = if s < LOG_SERIES_S && w > 0.0 {
        // atan(x)/x with x = s/w, and k by its Taylor series in s = sin φ (truncation below
        // 1e-13 relative, on a term that is itself O(s²)).
        let x2 = s2 / (w * w);
        let f = (1.0 - x2 / 3.0 + x2 * x2 / 5.0 - x2 * x2 * x2 / 7.0) / w;
        (f, -2.0 / 3.0 - s2 * (1.0 / 5.0 + s2 * (3.0 / 28.0)))
    } else if s <= RAW_LOG_MIN_S {
        // w ≈ −1: a 2π turn. Its axis is undefined, and below a few ulps |v| is only the
        // rounding noise of the product that made it, so no axis can be trusted either.
        return Err(DqError::NoLog);
    } else {
        let f = half_angle(s, w) / s;
        (f, (w - f) / s2)
    };
    let dv = d.imag();
    let b = dv * f + v * (k * dv.dot(&v) - d.w);
    Ok(DqLog { a: v * f, b })
}

impl Mul for Udq {
    type Output = Self;
    /// Hamilton product: `self` then `rhs` as transforms, `T(self) · T(rhs)`.
    #[inline]
    fn mul(self, rhs: Self) -> Self {
        Self {
            real: qmul(&self.real, &rhs.real),
            dual: qadd(&qmul(&self.real, &rhs.dual), &qmul(&self.dual, &rhs.real)),
        }
    }
}

impl MulAssign for Udq {
    fn mul_assign(&mut self, rhs: Self) {
        *self = *self * rhs;
    }
}

impl Default for Udq {
    fn default() -> Self {
        Self::identity()
    }
}

impl From<Udq> for [f64; 8] {
    fn from(x: Udq) -> Self {
        x.to_array()
    }
}

impl TryFrom<[f64; 8]> for Udq {
    type Error = DqError;
    fn try_from(a: [f64; 8]) -> Result<Self, DqError> {
        Self::try_from_array(a)
    }
}

impl From<&Isometry3<f64>> for Udq {
    fn from(iso: &Isometry3<f64>) -> Self {
        Self::from_rt(&iso.rotation, &iso.translation.vector)
    }
}

impl From<Udq> for Isometry3<f64> {
    fn from(x: Udq) -> Self {
        x.to_isometry()
    }
}

impl From<&UnitDualQuaternion<f64>> for Udq {
    fn from(x: &UnitDualQuaternion<f64>) -> Self {
        let dq = x.dual_quaternion();
        Self {
            real: dq.real,
            dual: dq.dual,
        }
        .renormalize()
    }
}

impl From<Udq> for UnitDualQuaternion<f64> {
    fn from(x: Udq) -> Self {
        UnitDualQuaternion::new_unchecked(nalgebra::DualQuaternion::from_real_and_dual(
            x.real, x.dual,
        ))
    }
}
