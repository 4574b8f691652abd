//! Transformation systems (paper eq. 5-6, Pastor 2009 form) and their integrators.
//!
//! Eq. 5 written with a *drive* `r`:
//!
//! ```text
//! τ ẏ = K (g − x) − D y − K (g − x0) s + K f(s)  =  K (r − x) − D y,
//! r   = g − (g − x0) s + f(s),                        τ ẋ = y.
//! ```
//!
//! So every system here is a per-dimension linear spring-damper pulled towards a moving
//! point `r(t)` that does not depend on the state. [`TransformationSystem::step`] integrates it
//! with the trapezoidal rule (Crank–Nicolson) from `r` at the start and at the end of the
//! step: second order and A-stable, exact for linear drives, and each step still costs a
//! single forcing evaluation because `r` at the end of one step is `r` at the start of the
//! next. At 1 kHz and K = 100 its relative error is about (√K dt)²/12 ≈ 1e-5 of the
//! dynamic part, far below any basis-function fit error.
//!
//! The quaternion system of the decoupled baseline ([`QuaternionSystem`]) is nonlinear in
//! the orientation and uses Heun's method (also second order).

use crate::DmpError;
use crate::basis::check_positive;
use dqdmp_dq::nalgebra::{Quaternion, SVector, UnitQuaternion, Vector3, Vector6};
use dqdmp_dq::{Twist, Udq};
use serde::{Deserialize, Serialize};

/// Stiffness `K` and damping `D` per dimension.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Gains<const N: usize> {
    /// Stiffness K (1/s² at τ = 1).
    pub k: SVector<f64, N>,
    /// Damping D (1/s at τ = 1).
    pub d: SVector<f64, N>,
}

impl<const N: usize> Gains<N> {
    /// The same `k` in every dimension, critically damped: `D = 2√K`.
    pub fn critically_damped(k: f64) -> Result<Self, DmpError> {
        check_positive("k", k)?;
        Ok(Self {
            k: SVector::repeat(k),
            d: SVector::repeat(2.0 * k.sqrt()),
        })
    }

    /// Per-dimension stiffness and damping; K > 0 and D ≥ 0, finite.
    pub fn new(k: SVector<f64, N>, d: SVector<f64, N>) -> Result<Self, DmpError> {
        for &v in k.iter() {
            check_positive("k", v)?;
        }
        for &v in d.iter() {
            if !(v.is_finite() && v >= 0.0) {
                return Err(DmpError::InvalidParameter {
                    name: "d",
                    value: v,
                    reason: "must be finite and >= 0",
                });
            }
        }
        Ok(Self { k, d })
    }

    /// Per-dimension stiffness with critical damping `D = 2√K` in each.
    pub fn from_stiffness(k: SVector<f64, N>) -> Result<Self, DmpError> {
        Self::new(k, k.map(|v| 2.0 * v.max(0.0).sqrt()))
    }
}

/// The trapezoidal-rule coefficients of [`TransformationSystem::step_with`] for one
/// `(τ, dt)` and one set of gains.
///
/// The step is linear in `(x, y, r0 + r1)`, so it is kept as that map, per dimension:
/// `x1 = mxx x + mxy y + mxr (r0 + r1)`, `y1 = myx x + myy y + myr (r0 + r1)`. Why: six
/// independent multiply-adds per dimension, which vectorise across dimensions, instead of
/// the solve's chain of dependent operations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepCoefficients<const N: usize> {
    mxx: SVector<f64, N>,
    mxy: SVector<f64, N>,
    mxr: SVector<f64, N>,
    myx: SVector<f64, N>,
    myy: SVector<f64, N>,
    myr: SVector<f64, N>,
}

impl<const N: usize> Gains<N> {
    /// Coefficients for steps of `dt` under time scaling `tau`.
    pub fn step_coefficients(&self, tau: f64, dt: f64) -> StepCoefficients<N> {
        // (I − aA) z1 = (I + aA) z0 + a b, with A = [[0, 1], [−K, −D]], b = [0, K(r0+r1)],
        // a = dt/(2τ): det(I − aA) = 1 + aD + a²K, solved in closed form.
        let a = 0.5 * dt / tau;
        let (k, d) = (&self.k, &self.d);
        let inv = SVector::<f64, N>::from_fn(|j, _| 1.0 / (1.0 + a * d[j] + a * a * k[j]));
        let each = |f: &dyn Fn(usize) -> f64| SVector::<f64, N>::from_fn(|j, _| f(j) * inv[j]);
        StepCoefficients {
            mxx: each(&|j| 1.0 + a * d[j] - a * a * k[j]),
            mxy: each(&|_| 2.0 * a),
            mxr: each(&|j| a * a * k[j]),
            myx: each(&|j| -2.0 * a * k[j]),
            myy: each(&|j| 1.0 - a * d[j] - a * a * k[j]),
            myr: each(&|j| a * k[j]),
        }
    }
}

/// `r = g − (g − x0) s + f`: the point a transformation system is pulled towards.
pub fn drive<const N: usize>(
    g: &SVector<f64, N>,
    x0: &SVector<f64, N>,
    s: f64,
    f: &SVector<f64, N>,
) -> SVector<f64, N> {
    g - (g - x0) * s + f
}

/// The state `(x, y)` of an N-dimensional transformation system (`y = τ ẋ`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransformationSystem<const N: usize> {
    /// Gains.
    pub gains: Gains<N>,
    /// Position `x`.
    pub x: SVector<f64, N>,
    /// Scaled velocity `y = τ ẋ`.
    pub y: SVector<f64, N>,
}

/// The 6-D system of the coupled DQ-DMP (state: the screw displacement ϑ, see [`crate::skill`]).
pub type TransformationSystem6 = TransformationSystem<6>;
/// The 3-D system of a position DMP.
pub type TransformationSystem3 = TransformationSystem<3>;

impl<const N: usize> TransformationSystem<N> {
    /// At `x`, at rest.
    pub fn at_rest(gains: Gains<N>, x: SVector<f64, N>) -> Self {
        Self {
            gains,
            x,
            y: SVector::zeros(),
        }
    }

    /// The velocity `ẋ = y / τ`.
    pub fn velocity(&self, tau: f64) -> SVector<f64, N> {
        self.y / tau
    }

    /// One trapezoidal step of `dt` seconds with drive `r0` at the start and `r1` at the end
    /// (see the module docs). Allocation-free; any `dt > 0` (also variable from step to step).
    pub fn step(&mut self, r0: &SVector<f64, N>, r1: &SVector<f64, N>, tau: f64, dt: f64) {
        let c = self.gains.step_coefficients(tau, dt);
        self.step_with(&c, r0, r1);
    }

    /// As [`TransformationSystem::step`] with coefficients computed once for a fixed
    /// `(τ, dt)` by [`Gains::step_coefficients`] (saves the divisions in a fixed-rate loop).
    pub fn step_with(
        &mut self,
        c: &StepCoefficients<N>,
        r0: &SVector<f64, N>,
        r1: &SVector<f64, N>,
    ) {
        let r = r0 + r1;
        let x =
            c.mxx.component_mul(&self.x) + c.mxy.component_mul(&self.y) + c.mxr.component_mul(&r);
        let y =
            c.myx.component_mul(&self.x) + c.myy.component_mul(&self.y) + c.myr.component_mul(&r);
        self.x = x;
        self.y = y;
    }

    /// One step with `f = 0` and no start term (`r = goal` throughout): a plain critically
    /// damped (or as configured) attractor towards `goal`. This is what an online filter
    /// with a goal that moves every step needs.
    pub fn step_unforced(&mut self, goal: &SVector<f64, N>, tau: f64, dt: f64) {
        self.step(goal, goal, tau, dt);
    }
}

/// A forcing-free coupled DQ-DMP that follows a (possibly moving) goal pose: eq. 10 with
/// `f = 0` on the screw displacement `ϑ = 2 ln(x_g* x)`, pose `x = x_g exp(ϑ/2)`.
///
/// At every step the displacement is recomputed from the current pose and the *new* goal
/// (eq. 12), integrated one trapezoidal step towards 0, and mapped back to a pose. The
/// velocity state `y = τ ϑ̇` is carried over unchanged when the goal moves: between two 1 ms
/// steps the goal frame turns by a tiny angle, and re-expressing `y` in it would change it by
/// that angle times |y| only.
///
/// ```
/// use dqdmp_dmp::transform::{Gains, ScrewAttractor};
/// use dqdmp_dq::{Udq, nalgebra::Vector3};
/// let mut a = ScrewAttractor::new(Gains::critically_damped(50.0).unwrap(), Udq::identity());
/// let goal = Udq::from_translation(&Vector3::new(0.1, 0.0, 0.0));
/// for _ in 0..5000 {
///     a.step(&goal, 1.0, 1e-3);
/// }
/// assert!((a.pose().translation() - goal.translation()).norm() < 1e-6);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScrewAttractor {
    ts: TransformationSystem<6>,
    pose: Udq,
}

impl ScrewAttractor {
    /// Starts at rest at `pose`.
    pub fn new(gains: Gains<6>, pose: Udq) -> Self {
        Self {
            ts: TransformationSystem::at_rest(gains, Vector6::zeros()),
            pose,
        }
    }

    /// One step of `dt` towards `goal` under time scaling `tau`; returns the new pose.
    /// Allocation-free.
    pub fn step(&mut self, goal: &Udq, tau: f64, dt: f64) -> Udq {
        self.ts.x = goal.error_twist(&self.pose).to_vector6();
        self.ts.step_unforced(&Vector6::zeros(), tau, dt);
        self.pose = *goal * Udq::from_twist(&Twist::from_vector6(&self.ts.x));
        self.pose
    }

    /// The current pose.
    pub fn pose(&self) -> Udq {
        self.pose
    }

    /// `ϑ̇ = y / τ`, the rate of the screw displacement in the goal frame (rad/s, m/s).
    pub fn velocity(&self, tau: f64) -> Twist {
        Twist::from_vector6(&self.ts.velocity(tau))
    }

    /// Replaces the velocity state (e.g. to start moving), as `ϑ̇` in the goal frame.
    pub fn set_velocity(&mut self, v: &Twist, tau: f64) {
        self.ts.y = v.to_vector6() * tau;
    }

    /// The underlying 6-D transformation system (state relative to the last goal).
    pub fn system(&self) -> &TransformationSystem<6> {
        &self.ts
    }
}

/// `2 log q` of a unit quaternion, for the representative given (angle in [0, 2π)).
pub fn quat_log2(q: &Quaternion<f64>) -> Vector3<f64> {
    let v = q.imag();
    let s = v.norm();
    if s < 1e-300 {
        return Vector3::zeros();
    }
    // atan2, never acos; for small s the ratio tends to 1/w smoothly.
    v * (2.0 * s.atan2(q.w) / s)
}

/// `exp(v / 2)` as a unit quaternion: the inverse of [`quat_log2`].
pub fn quat_exp2(v: &Vector3<f64>) -> UnitQuaternion<f64> {
    let half = 0.5 * v.norm();
    let sinc = if half < 1e-4 {
        0.5 * (1.0 - half * half / 6.0)
    } else {
        0.5 * half.sin() / half
    };
    UnitQuaternion::new_unchecked(Quaternion::from_parts(half.cos(), v * sinc))
}

/// The orientation DMP of Ude et al. (2014) in Pastor form:
///
/// ```text
/// τ η̇ = K (e − e0 s + f) − D η,   e = 2 log(g ∘ q̄),   τ q̇ = ½ η ∘ q,
/// ```
///
/// with `η` the scaled angular velocity in the reference frame. Integrated by Heun's method
/// (second order, as the trapezoidal rule of the linear systems, so comparisons are fair).
/// The sign of `g ∘ q̄` is kept continuous from step to step, so a rotation of more than π
/// from the goal is followed the way it was demonstrated rather than flipped.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QuaternionSystem {
    /// Gains (the same for the three rotation axes in the paper, per axis allowed).
    pub gains: Gains<3>,
    /// Orientation `q`.
    pub q: UnitQuaternion<f64>,
    /// Scaled angular velocity `η = τ ω`.
    pub eta: Vector3<f64>,
    /// Sign reference for `g ∘ q̄` (the previous error quaternion).
    last_err: Quaternion<f64>,
}

impl QuaternionSystem {
    /// At rest at `q`, heading for `goal` (which fixes the sign reference).
    pub fn at_rest(gains: Gains<3>, q: UnitQuaternion<f64>, goal: &UnitQuaternion<f64>) -> Self {
        let mut err = goal.quaternion() * q.quaternion().conjugate();
        if err.w < 0.0 {
            err = -err;
        }
        Self {
            gains,
            q,
            eta: Vector3::zeros(),
            last_err: err,
        }
    }

    /// At rest at `q`, with `reference` fixing the sign of `g ∘ q̄` (which way round the
    /// rotation to the goal goes): the representative nearer to it is taken.
    pub fn with_reference(
        gains: Gains<3>,
        q: UnitQuaternion<f64>,
        reference: Quaternion<f64>,
    ) -> Self {
        Self {
            gains,
            q,
            eta: Vector3::zeros(),
            last_err: reference,
        }
    }

    /// `e = 2 log(g ∘ q̄)` with the sign continuous to `reference`.
    fn error(
        goal: &UnitQuaternion<f64>,
        q: &UnitQuaternion<f64>,
        reference: &Quaternion<f64>,
    ) -> (Vector3<f64>, Quaternion<f64>) {
        let mut p = goal.quaternion() * q.quaternion().conjugate();
        if p.dot(reference) < 0.0 {
            p = -p;
        }
        (quat_log2(&p), p)
    }

    /// The current orientation error `e = 2 log(g ∘ q̄)`.
    pub fn error_to(&self, goal: &UnitQuaternion<f64>) -> Vector3<f64> {
        Self::error(goal, &self.q, &self.last_err).0
    }

    /// One Heun step towards `goal`, with `c0`, `c1` = `−e0 s + f` at the start and end of the
    /// step (zero for a plain attractor). Allocation-free.
    pub fn step(
        &mut self,
        goal: &UnitQuaternion<f64>,
        c0: &Vector3<f64>,
        c1: &Vector3<f64>,
        tau: f64,
        dt: f64,
    ) {
        let (k, d) = (&self.gains.k, &self.gains.d);
        let (e0, p0) = Self::error(goal, &self.q, &self.last_err);
        let a0 = (k.component_mul(&(e0 + c0)) - d.component_mul(&self.eta)) / tau;
        let q_pred = quat_exp2(&(self.eta * (dt / tau))) * self.q;
        let eta_pred = self.eta + a0 * dt;
        let (e1, _) = Self::error(goal, &q_pred, &p0);
        let a1 = (k.component_mul(&(e1 + c1)) - d.component_mul(&eta_pred)) / tau;
        let eta_mid = 0.5 * (self.eta + eta_pred);
        self.q = quat_exp2(&(eta_mid * (dt / tau))) * self.q;
        self.eta += (a0 + a1) * (0.5 * dt);
        self.last_err = p0;
    }

    /// One step towards `goal` with `f = 0` and no start term.
    pub fn step_unforced(&mut self, goal: &UnitQuaternion<f64>, tau: f64, dt: f64) {
        let z = Vector3::zeros();
        self.step(goal, &z, &z, tau, dt);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use dqdmp_dq::nalgebra::Vector1;

    /// Max error against the closed form of the critically damped attractor from rest,
    /// x(t) = g + (x0 − g)(1 + ωt)e^{−ωt}, over 3 s.
    fn closed_form_error(dt: f64) -> f64 {
        let k: f64 = 64.0;
        let w = k.sqrt();
        let mut ts = TransformationSystem::at_rest(
            Gains::<1>::critically_damped(k).unwrap(),
            Vector1::new(1.0),
        );
        let g = Vector1::new(0.25);
        let mut max_err: f64 = 0.0;
        let steps = (3.0 / dt).round() as usize;
        for n in 1..=steps {
            ts.step_unforced(&g, 1.0, dt);
            let t = n as f64 * dt;
            let exact = 0.25 + 0.75 * (1.0 + w * t) * (-w * t).exp();
            max_err = max_err.max((ts.x[0] - exact).abs());
        }
        max_err
    }

    #[test]
    fn unforced_step_matches_the_closed_form_to_second_order() {
        let e1 = closed_form_error(1e-3);
        let e2 = closed_form_error(5e-4);
        // (ω dt)²/12 relative to the 0.75 amplitude bounds the trapezoidal error.
        assert!(e1 < 0.75 * (8e-3f64).powi(2) / 12.0 * 2.0, "error {e1}");
        let order = (e1 / e2).log2();
        assert!((order - 2.0).abs() < 0.1, "observed order {order}");
    }

    /// τ = 2 with dt = 2 ms is step-for-step the same as τ = 1 with dt = 1 ms.
    #[test]
    fn tau_scales_time_exactly() {
        let gains = Gains::<3>::critically_damped(100.0).unwrap();
        let x0 = SVector::<f64, 3>::new(1.0, -2.0, 0.5);
        let g = SVector::<f64, 3>::zeros();
        let mut a = TransformationSystem::at_rest(gains, x0);
        let mut b = a;
        for _ in 0..500 {
            a.step_unforced(&g, 1.0, 1e-3);
            b.step_unforced(&g, 2.0, 2e-3);
        }
        assert!((a.x - b.x).norm() < 1e-14);
    }

    #[test]
    fn screw_attractor_reaches_a_moving_goal_and_stays_unit() {
        let gains = Gains::critically_damped(50.0).unwrap();
        let mut a = ScrewAttractor::new(gains, Udq::identity());
        let axis = Vector3::new(0.0, 0.0, 1.0);
        let goal_at = |t: f64| {
            Udq::from_rt(
                &UnitQuaternion::from_scaled_axis(axis * (0.3 * t)),
                &Vector3::new(0.1 * t, 0.0, 0.0),
            )
        };
        for n in 1..=20_000 {
            a.step(&goal_at(n as f64 * 1e-3), 1.0, 1e-3);
        }
        // A ramp goal is followed with the type-1 lag of a critically damped system: 2v/ω.
        let lag = (goal_at(20.0).translation() - a.pose().translation()).norm();
        let expected = 2.0 * 0.1 / 50f64.sqrt();
        assert!(
            (lag - expected).abs() < 0.1 * expected,
            "lag {lag} expected {expected}"
        );
        assert!((a.pose().real().norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn quaternion_attractor_converges() {
        let gains = Gains::critically_damped(25.0).unwrap();
        let g = UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -1.0, 2.0));
        let mut qs = QuaternionSystem::at_rest(gains, UnitQuaternion::identity(), &g);
        for _ in 0..5000 {
            qs.step_unforced(&g, 1.0, 1e-3);
        }
        assert!(qs.q.angle_to(&g) < 1e-6);
        assert!(qs.error_to(&g).norm() < 1e-6);
    }

    #[test]
    fn quat_log_exp_round_trip() {
        for v in [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1e-9, 0.0, 2e-9),
            Vector3::new(0.5, -0.2, 0.1),
            Vector3::new(2.0, 1.0, -1.5),
        ] {
            let q = quat_exp2(&v);
            assert!((quat_log2(q.quaternion()) - v).norm() < 1e-12);
            // Independent check against nalgebra's axis-angle.
            let r = UnitQuaternion::from_scaled_axis(v);
            assert!(q.angle_to(&r) < 1e-12);
        }
    }
}
