//! The online twist-limited filter (paper Sec. VI, Fig. 3, eq. 13-16): tracker poses at f_h in,
//! set-points at f_c (1 kHz) out, with a continuous velocity twist that never exceeds a limit.
//!
//! # Algorithm (coupled, [`CoupledFilter`])
//! 1. A new sample `x_d` starts a ScLERP segment from the current *reference* pose `r` (the
//!    interpolator's own pose, so the reference is continuous): displacement
//!    `ξ = 2 ln(r* x_d)` (eq. 13, canonical sign: never the long way round), duration
//!    `T_m = ratio(ξ)`, the smallest time that keeps `ξ / T_m` under the limit (eq. 14), and
//!    `T_q = max(T_m, 1/f_h)` (eq. 15). `u` restarts at 0; `r(t) = r_i exp(u ξ / 2)` (eq. 16).
//! 2. The DQ-DMP without forcing term follows `r` at f_c: the goal of the step from `t_k` to
//!    `t_{k+1}` is the ScLERP pose at `t_{k+1}`. Its state is the pose `x` and the **body
//!    velocity twist** `η`; the spring acts on the screw displacement `2 ln(x* g)` (eq. 12),
//!    integrated by the crate's [`TransformationSystem`] (trapezoidal rule), and the pose
//!    moves by `x ← x exp(dt η̄ / 2)` with `η̄` the step's mean twist. Gains: `K` (50), critical
//!    damping `D = 2√K`, `τ` (1), as in the paper. (The crate's `ScrewAttractor` keeps its
//!    velocity as the rate of the log-coordinates displacement in the goal frame; the limit is
//!    on the true body twist of the motion, so the filter keeps that as its state instead.)
//!
//! # The twist under the limit
//! The output velocity twist `(ω, v)` is in **body coordinates**, and `v` is the velocity of
//! the frame origin (the tracked point): `v = Rᵀ ṫ`. So `|ω|` is the angular speed and `|v| =
//! |ṫ|` the speed the robot's flange sees, in any frame; the norm limit is frame-independent.
//! For a ScLERP segment the body twist is *constant* (`ξ / T_q`): the frame origin moves on a
//! helix about the fixed screw axis at a fixed radius, so `|ṫ|` is constant along the segment
//! and `T_m` bounds it exactly (no maximum over the segment needed). The *spatial* twist's
//! linear part (the velocity of the point at the world origin) is not constant, and is not what
//! the limit is on.
//!
//! Why the filtered output stays under the limit: on a vector space the critically damped
//! follower is a linear filter whose impulse response is non-negative with unit gain (also in
//! the discrete trapezoidal form at these step sizes), so its velocity is a convex combination
//! of the reference's past velocities and cannot exceed their bound. That is exact for pure
//! translation, motion along one fixed screw, and the decoupled filter's position part (a
//! property test checks that the projection below never acts there). In general the body
//! frame turns while it lags, so the follower is nonlinear: in norm mode we have not seen it
//! exceed the limit (random inputs, the real recording: zero projections), but nothing proves
//! it; in per-component mode the box is frame-dependent and it does, by up to ~0.3 % on random
//! inputs. To make the limit an invariant rather than a likelihood, the new velocity state is
//! projected onto the (convex) set under the limit; the projection is non-expansive, so it
//! cannot add jerk. How often it acted, and by how much, is in [`FilterStats`].
//!
//! # Decoupled ([`DecoupledFilter`])
//! Position interpolated linearly and orientation by SLERP, each with its own duration under
//! its own part of the limit; then a position DMP (world frame, linear) and a rotation DMP (body
//! frame, `2 log(q* g)`), same integrator and gains. Same interface and output.
//!
//! # Robustness
//! A sample not later than the previous one is dropped ([`Rejected::OutOfOrder`]); one older
//! than the timeout behind the filter clock is [`Rejected::Stale`], one more than the timeout
//! ahead of it [`Rejected::Future`] (samples and steps share one clock: a service whose tracker
//! runs on another machine stamps samples on arrival or synchronises clocks); non-finite values and
//! rotations off unit by more than 1e-3 are rejected with a reason. When no sample has arrived
//! for longer than the timeout the reference stops where it is and the DMP brings the output to
//! rest smoothly (no jump, no overshoot). All times are seconds on one clock.
//!
//! [`step`](CoupledFilter::step) and the pushes allocate nothing (`tests/filter_alloc.rs` counts
//! with a global allocator); a filter is a plain struct, one per arm.
//!
//! ```
//! use dqdmp_dmp::filter::{CoupledFilter, FilterConfig};
//! use dqdmp_dq::{Udq, nalgebra::Vector3};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // 0.5 m/s, 0.5 rad/s, 1 kHz; without samples for `timeout_s` (default 1 s) it would stop.
//! let cfg = FilterConfig { timeout_s: 10.0, ..FilterConfig::default() };
//! let mut f = CoupledFilter::new(cfg)?;
//! f.push_sample(0.0, &Udq::identity())?; // the first sample places the filter at rest
//! // A 1 m jump from the tracker: ScLERP takes 2 s at 0.5 m/s, the DMP smooths the ends.
//! f.push_sample(0.001, &Udq::from_translation(&Vector3::new(1.0, 0.0, 0.0)))?;
//! let mut peak: f64 = 0.0;
//! for _ in 0..5000 {
//!     let out = f.step().expect("initialised");
//!     peak = peak.max(out.vel.v.norm());
//! }
//! assert!(peak <= 0.5 * (1.0 + 1e-9) && peak > 0.49);
//! assert!((f.pose().translation().x - 1.0).abs() < 1e-3);
//! # Ok(())
//! # }
//! ```

mod core;
mod coupled;
mod decoupled;
pub mod experiment;
mod limit;

pub use coupled::CoupledFilter;
pub use decoupled::DecoupledFilter;
pub use limit::TwistLimit;

use crate::DmpError;
use crate::basis::check_positive;
use dqdmp_dq::nalgebra::Vector3;
use dqdmp_dq::{DqError, Twist, Udq};
use serde::{Deserialize, Serialize};
use std::str::FromStr;

#[cfg(doc)]
use crate::TransformationSystem;

/// Filter parameters. The defaults are the paper's (K = 50, τ = 1, 0.5 m/s, 0.5 rad/s, 1 kHz).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FilterConfig {
    /// The velocity-twist limit.
    pub limit: TwistLimit,
    /// DMP stiffness K (critical damping D = 2√K is derived).
    pub stiffness: f64,
    /// DMP time constant τ.
    pub tau: f64,
    /// Controller rate f_c in Hz: one [`CoupledFilter::step`] advances 1/f_c seconds.
    pub control_rate_hz: f64,
    /// Tracker rate f_h for `T_q ≥ 1/f_h` (eq. 15). `None`: the measured interval between
    /// the last two samples (irregular trackers).
    pub sample_rate_hz: Option<f64>,
    /// Without a sample for this long, the reference stops and the output comes to rest.
    pub timeout_s: f64,
    /// Largest accepted `| |q| − 1 |` of raw input (renormalised within it).
    pub unit_tolerance: f64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            limit: TwistLimit::default(),
            stiffness: 50.0,
            tau: 1.0,
            control_rate_hz: 1000.0,
            sample_rate_hz: None,
            timeout_s: 1.0,
            unit_tolerance: 1e-3,
        }
    }
}

impl FilterConfig {
    /// Checks every parameter, including `dt √K / τ < 1`: the discrete follower's double
    /// eigenvalue `(1 − a/2) / (1 + a/2)`, `a = dt √K / τ`, stays well positive (it needs
    /// `a < 2`), which keeps its impulse response non-negative and the response close to the
    /// continuous one.
    pub fn validate(&self) -> Result<(), DmpError> {
        self.limit.validate()?;
        check_positive("stiffness", self.stiffness)?;
        check_positive("tau", self.tau)?;
        check_positive("control_rate_hz", self.control_rate_hz)?;
        check_positive("timeout_s", self.timeout_s)?;
        check_positive("unit_tolerance", self.unit_tolerance)?;
        if let Some(r) = self.sample_rate_hz {
            check_positive("sample_rate_hz", r)?;
        }
        let a = self.stiffness.sqrt() / (self.tau * self.control_rate_hz);
        if a >= 1.0 {
            return Err(DmpError::InvalidParameter {
                name: "control_rate_hz",
                value: self.control_rate_hz,
                reason: "too low for the stiffness: need sqrt(K) / (tau f_c) < 1",
            });
        }
        Ok(())
    }

    /// The control period 1/f_c.
    pub fn dt(&self) -> f64 {
        1.0 / self.control_rate_hz
    }
}

/// Coupled (screw) or decoupled (position + orientation) filtering.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// ScLERP + DQ-DMP (the paper's method).
    Coupled,
    /// Linear position + SLERP interpolation, position DMP + rotation DMP.
    Decoupled,
}

impl Method {
    /// `"coupled"` or `"decoupled"`.
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Coupled => "coupled",
            Self::Decoupled => "decoupled",
        }
    }

    /// The twist the limit applies to for this method, from a body twist and the pose it
    /// belongs to (see [`TwistLimit`]): the body twist itself for the coupled filter;
    /// `(ω_b, ṫ)` for the decoupled one.
    pub fn limited_twist(&self, pose: &Udq, body: &Twist) -> Twist {
        match self {
            Self::Coupled => *body,
            Self::Decoupled => Twist::new(body.w, pose.transform_vector(&body.v)),
        }
    }
}

/// A method name other than `coupled` or `decoupled`.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown filter method {0:?} (expected coupled or decoupled)")]
pub struct UnknownMethod(pub String);

impl FromStr for Method {
    type Err = UnknownMethod;
    fn from_str(s: &str) -> Result<Self, UnknownMethod> {
        match s {
            "coupled" => Ok(Self::Coupled),
            "decoupled" => Ok(Self::Decoupled),
            _ => Err(UnknownMethod(s.to_owned())),
        }
    }
}

/// Why a sample was not used. The filter state is unchanged by a rejected sample.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Rejected {
    /// Not later than the previous accepted sample (duplicate or out of order).
    #[error("sample at t = {t} s is not after the previous one (t = {last} s)")]
    OutOfOrder {
        /// The sample's time.
        t: f64,
        /// The previous accepted sample's time.
        last: f64,
    },
    /// Older than the timeout behind the filter clock.
    #[error("sample at t = {t} s is {age:.3} s old (timeout {timeout} s)")]
    Stale {
        /// The sample's time.
        t: f64,
        /// Filter clock minus sample time.
        age: f64,
        /// The configured timeout.
        timeout: f64,
    },
    /// More than the timeout ahead of the filter clock (a tracker clock jump; accepting it
    /// would make every later, correctly stamped sample look out of order).
    #[error("sample at t = {t} s is {ahead:.3} s ahead of the filter clock (timeout {timeout} s)")]
    Future {
        /// The sample's time.
        t: f64,
        /// Sample time minus filter clock.
        ahead: f64,
        /// The configured timeout.
        timeout: f64,
    },
    /// A NaN or infinite timestamp or pose component.
    #[error("sample has a non-finite timestamp or pose component")]
    NonFinite,
    /// The rotation is not unit within the tolerance (or the dual part not orthogonal).
    #[error("sample is not a unit dual quaternion: {0}")]
    NotUnit(DqError),
}

/// What an accepted sample did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Accepted {
    /// It was the first sample: the filter now rests at it.
    pub initialised: bool,
    /// Duration `T_q` of the segment it started (the longest of the two for the decoupled
    /// filter), seconds; 0 for the first sample.
    pub segment_s: f64,
    /// The speed limit, not the sample interval, set the duration (`T_m > 1/f_h`).
    pub speed_limited: bool,
}

/// One control step of output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterOutput {
    /// Time of this set-point, seconds.
    pub t: f64,
    /// The filtered pose.
    pub pose: Udq,
    /// Velocity twist `(ω, v)` at `t`, body coordinates, `v` the frame origin's velocity.
    pub vel: Twist,
    /// Acceleration twist: the change of `vel` over the step divided by the step, body
    /// coordinates.
    pub acc: Twist,
    /// The interpolator's (ScLERP, or LERP + SLERP) pose at `t`: the DMP's goal.
    pub reference: Udq,
    /// The interpolator's velocity twist over the step ending at `t`, body coordinates.
    pub reference_vel: Twist,
    /// The reference is stopped because no sample arrived within the timeout.
    pub holding: bool,
}

impl FilterOutput {
    /// `ṫ`, the origin's velocity in world coordinates.
    pub fn world_linear_velocity(&self) -> Vector3<f64> {
        self.pose.transform_vector(&self.vel.v)
    }

    /// `ω` in world coordinates.
    pub fn world_angular_velocity(&self) -> Vector3<f64> {
        self.pose.transform_vector(&self.vel.w)
    }
}

/// Counters of a filter's life.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FilterStats {
    /// Samples accepted.
    pub accepted: u64,
    /// Samples dropped because they were not newer than the previous one.
    pub out_of_order: u64,
    /// Samples dropped because they were older than the timeout.
    pub stale: u64,
    /// Samples dropped because they were more than the timeout ahead of the filter clock.
    pub future: u64,
    /// Samples rejected as non-finite or non-unit.
    pub invalid: u64,
    /// Times the filter stopped the reference after a timeout.
    pub holds: u64,
    /// Steps where the DMP's new velocity was above the limit and was projected onto it.
    pub projections: u64,
    /// Largest `ratio − 1` removed by a projection (0 if none).
    pub max_excess: f64,
}

impl FilterStats {
    /// All samples not used: out of order, stale, from the future or invalid.
    pub fn rejected(&self) -> u64 {
        self.out_of_order + self.stale + self.future + self.invalid
    }
}

/// A coupled or decoupled filter behind one type, for services that choose at run time.
#[derive(Clone, Debug)]
pub enum Filter {
    /// See [`CoupledFilter`].
    Coupled(CoupledFilter),
    /// See [`DecoupledFilter`].
    Decoupled(DecoupledFilter),
}

macro_rules! both {
    ($self:ident, $f:ident => $e:expr) => {
        match $self {
            Filter::Coupled($f) => $e,
            Filter::Decoupled($f) => $e,
        }
    };
}

impl Filter {
    /// A filter of `method`, not yet initialised (the first sample places it).
    pub fn new(method: Method, config: FilterConfig) -> Result<Self, DmpError> {
        Ok(match method {
            Method::Coupled => Self::Coupled(CoupledFilter::new(config)?),
            Method::Decoupled => Self::Decoupled(DecoupledFilter::new(config)?),
        })
    }

    /// Which method.
    pub fn method(&self) -> Method {
        match self {
            Self::Coupled(_) => Method::Coupled,
            Self::Decoupled(_) => Method::Decoupled,
        }
    }

    /// See [`CoupledFilter::push_sample`].
    pub fn push_sample(&mut self, t: f64, pose: &Udq) -> Result<Accepted, Rejected> {
        both!(self, f => f.push_sample(t, pose))
    }

    /// See [`CoupledFilter::push_array`].
    pub fn push_array(&mut self, t: f64, a: [f64; 8]) -> Result<Accepted, Rejected> {
        both!(self, f => f.push_array(t, a))
    }

    /// See [`CoupledFilter::push_pose`].
    pub fn push_pose(
        &mut self,
        t: f64,
        q_wxyz: [f64; 4],
        p: [f64; 3],
    ) -> Result<Accepted, Rejected> {
        both!(self, f => f.push_pose(t, q_wxyz, p))
    }

    /// See [`CoupledFilter::step`].
    pub fn step(&mut self) -> Option<FilterOutput> {
        both!(self, f => f.step())
    }

    /// See [`CoupledFilter::now`].
    pub fn now(&self) -> Option<f64> {
        both!(self, f => f.now())
    }

    /// See [`CoupledFilter::stats`].
    pub fn stats(&self) -> FilterStats {
        both!(self, f => f.stats())
    }

    /// See [`CoupledFilter::config`].
    pub fn config(&self) -> &FilterConfig {
        both!(self, f => f.config())
    }
}
