//! Closed-loop execution of a skill on the measured arm poses: phase stopping and the
//! relative-pose coupling of two arms.
//!
//! [`ClosedLoop::step`] takes the latest measured pose of every arm and the time step and
//! returns the next commanded poses. It allocates nothing, so a 1 kHz executor can call it
//! in its loop. With [`Feedback::default`] (both terms off) the commands are bit for bit the
//! open-loop [`Runner`]'s, and so they are with the terms on while the errors stay inside
//! their dead bands (for decoupled skills with coupling on: to rounding, 1e-13 m).
//!
//! # Phase stopping (Ijspeert et al. 2013)
//! ```text
//! τ ṡ = −α_s s / (1 + α_e ē²),      ē = max(0, ‖e‖ − b_s),
//! ‖e‖² = Σ_arms ‖e_v‖² + (ρ ‖e_ω‖)²,  e = 2 ln(x_c* x_m)   (each arm's body frame),
//! ```
//! `e` is the tracking error twist from the commanded pose `x_c` to the measured pose `x_m`
//! of each arm: its linear part is the position error to first order, its angular part the
//! rotation error. `ρ` ([`Tuning::rot_scale_m`], 0.1 m/rad: 0.1 rad counts as 1 cm) weighs
//! rotation against translation, and the sum runs over all arms, so one lagging arm slows
//! the one phase all arms share. `x_c` is the command issued [`Tuning::lag_s`] before the
//! last one (the last one by default): an arm that trails its command by its usual lag (its
//! own tracking lag plus any lead the executor streams with) then shows almost no error
//! however fast it moves. The same factor slows the transformation systems' time: the
//! open-loop plan is advanced by `dt / (1 + α_e ē²)` instead of `dt`, so the whole plan
//! (phase, forcing term and spring-damper) is exactly the open-loop plan in a slowed clock,
//! and it waits for a lagging arm on its own path instead of running away. `α_e` is in
//! 1/m². The dead band `b_s` ([`Tuning::phase_stop_band_m`]) keeps the normal tracking error
//! from slowing the plan: 1 cm by default, which covers an arm with a 20 ms lag at 0.5 m/s
//! when `lag_s` is 0; with `lag_s` set to the arm's lag, 1 mm is enough (the tests).

//! # Relative-pose coupling (two arms)
//! The demonstrated relative pose at the current phase is `R_d = x_l* x_r` of the plan, the
//! measured one `R_m = x_l* x_r` of the measured poses, and the error twist
//! `E = 2 ln(R_m* R_d)` (in the right arm's frame). The right arm restores `R_d` when it
//! moves by `E` in its own frame, the left arm when it moves by `E_l = 2 ln(R_m R_d*)` in
//! its own frame; each is given its share `w` ([`Feedback::weights`], ½ each by default) of
//! that move, `x_i → x_i exp(w_i E_i / 2)`, as a coupling term on its transformation system.
//! An arm that does not follow its commands (tracking error `e` beyond the phase-stop band
//! `b_s`) keeps only `κ = 1/(1 + ((e − b_s)/b_s)²)` of its share and the other arm takes the
//! rest, so the sum of the shares (the loop gain) is unchanged: a held or pushed arm cannot
//! take its share, and a command that ran away from it would make it jump when let go.
//! The share falls with `κ` at once but comes back only as a first-order lag of time
//! constant [`Tuning::share_recovery_s`]: an arm that has just been let go lags its commands
//! by its catching up and by its acceleration limits whenever its command changes quickly,
//! and if it took back its share the moment it is inside the band, the correction it is
//! given would make its command accelerate, it would fall behind again, lose the share, and
//! so on (on the simulated Panda a held arm did this with a period of some 0.15 s, the plan
//! held back for 8 s after the release).
//!
//! *Coupled (DQ) skills, on the screw displacement:* the share is read in the arm's
//! goal-frame screw coordinates `ϑ = 2 ln(x_g* x)` (the state of its transformation system)
//! as `Δϑ = ϑ(x_m exp(w E / 2)) − ϑ(x_m)`, and enters at the velocity level, as in Gams et
//! al. (2014) and movement_primitives' coupling terms:
//!
//! ```text
//! τ ϑ̇ = y + c,   τ ẏ = K (r − ϑ) − D y,   c = sat(k_c Δϑ).
//! ```
//!
//! The system is linear in ϑ, so its state is the open-loop plan's plus the response `δ` of
//! the same spring-damper to `c` alone; that response is integrated on the execution's own
//! clock (not the slowed one, so a stopped phase does not freeze the correction) and the
//! command is `x_g exp((ϑ_plan + δ)/2)`.
//!
//! *Decoupled skills, the baseline (as movement_primitives' `CouplingTermDualCartesianPose`):*
//! the relative position `R_l*(p_r − p_l)` (left frame) and the relative orientation
//! `q_l* q_r` are coupled separately: the position error `Δp = R_l (p_rel,d − p_rel,m)` and the
//! world-frame rotation error `e_r = 2 ln(q_l q_rel,d q_r*)` drive the right arm by
//! `+w_r k_c (e_r, Δp)` and the left by `−w_l k_c (e_r, Δp)`; the correction is added to the
//! position and multiplied onto the orientation (`exp(δ_r/2) q`). This ignores that a
//! rotation of the left arm moves the right arm's relative position: the screw coupling
//! does not.
//!
//! # Why it is stable
//! - *Bounded term.* A soft dead band ([`Tuning::relative_band_m`], 0.5 mm: the error is
//!   shortened by the band, so noise and the tracking lag do not move the plan) and a
//!   saturation of the rotation and translation parts of `c` at
//!   `c_max = (K/D) · max_offset`. From `c` to `δ` each dimension is the filter
//!   `H(s) = (τ s + D)/(τ² s² + D τ s + K)`, whose impulse response at critical damping
//!   (the default `D = 2√K`) is `(1/τ) e^{−ωt}(1 + ωt) ≥ 0` with integral `H(0) = D/K`:
//!   so `|δ| ≤ (D/K) sup|c| ≤ max_offset` ([`Tuning::max_offset_m`] 5 cm,
//!   [`Tuning::max_offset_rad`] 0.3 rad) at all times, whatever the measurements do.
//! - *Passive correction.* `Re H(jω) = D K / |K − τ²ω² + jDτω|² > 0`: `H` is strictly
//!   positive real. To first order the relative error is the disturbance minus the sum of
//!   the arms' corrections, `E = d − Σ w_i δ_i`, so with arms that track their commands the
//!   loop is an SPR system in negative feedback with a sector `[0, k_c]` nonlinearity (dead
//!   band and saturation), which is absolutely stable (circle criterion) for every gain
//!   `k_c ≥ 0`: `V = ½ zᵀ P z` from the Kalman–Yakubovich–Popov lemma decreases along the
//!   loop.
//! - *Lagging arms.* With an arm that follows its command as a first-order lag
//!   `λ/(s + λ)`, the linearised loop has the characteristic polynomial
//!   `τ² s³ + τ(D + τλ) s² + (K + τλ(D + k)) s + λ(K + kD)` (k = k_c Σw); Routh–Hurwitz
//!   needs `a₂a₁ > a₀`, and `a₂a₁ − a₀ = DK/τ + D²λ + Dτλ² + kτλ² > 0` for all `k ≥ 0`,
//!   `λ > 0`. An arm that is held (λ = 0) drops out and the other arm's loop remains.
//! - *Moving shares.* While both arms track, the shares do not enter the loop at all: the
//!   arms' filters are the same linear `H`, so `Σ_i H(k_c w_i(t) E) = H(k_c Σw E)` with the
//!   sum `Σw` constant. With a lagging arm each frozen split `w` is stable (above), and the
//!   split varies slowly: it moves fast only towards the arm that follows (the other one
//!   dropping out, the case above), and back at the rate `1/T_r` of
//!   [`Tuning::share_recovery_s`] (the executor's 1 s), slow against the loop's decay
//!   (`k_c D/K`, tens per second), so the frozen-time argument carries over (Desoer's
//!   slowly varying systems). With `T_r` = 0 a lagging arm's share may switch as fast as its
//!   tracking error changes: that, with an arm whose lag comes from acceleration limits,
//!   can keep up a relaxation oscillation (see the coupling above).
//! - *Phase stopping* only slows the plan's clock: `dt / (1 + α_e ē²) ∈ (0, dt]`, the phase
//!   still decreases monotonically, and the plan's integrator is A-stable for any step; the
//!   plan finishes as long as the tracking error stays bounded.
//! - *Sampled loop.* `tests/feedback.rs` sweeps k_c ∈ {10, 100, 400, 800} 1/s (twice the
//!   experiment's), arm lags of 5, 20 and 67 ms, hold, push and slow disturbances, with and
//!   without phase stopping, shares coming back at once and over 1 s, at 1 kHz with the
//!   measurement one step behind the command: the relative error stays below the open-loop
//!   one, is back inside the dead band 0.5 s after the end, and every run ends within 1 mm
//!   of its goals.
//!
//! # Figures (`cargo test -p dqdmp-dmp --test feedback -- --nocapture`)
//! A bar carried by two arms (4 s, 0.3 m and 0.8 rad), arms that trail their commands by a
//! 20 ms lag, the left arm held for 0.6 s, pushed by up to 3.6 cm, or slowed to 15 % for
//! 1.6 s; α_e = 1e7 /m², k_c = 400 /s, `lag_s` 20 ms, phase-stop band 1 mm. With both terms
//! the largest relative position error falls 42× (hold), 34× (push) and 21× (slow) against
//! the open loop, every run ends within 8 µm of its goals, and undisturbed the commands are
//! those of the open loop (coupled: bit for bit; decoupled: within 5e-14 m). The decoupled
//! baseline with its coupling gives the same figures to within 10 % on this task. See
//! docs/BENCHMARKS.md for the table and the cost of a step (about 7200 instructions, some
//! 1 µs, for two coupled arms with both terms acting).

use crate::DmpError;
use crate::skill::{Method, Runner, Skill, continuous, screw_exp, twist_raw};
use crate::transform::{Gains, StepCoefficients, TransformationSystem, quat_exp2, quat_log2};
use dqdmp_dq::nalgebra::{Vector3, Vector6};
use dqdmp_dq::{Twist, Udq};
use serde::{Deserialize, Serialize};

/// Most steps of command history kept for [`Tuning::lag_s`].
pub const MAX_LAG_STEPS: usize = 2000;

/// The step the history is sized for: at shorter steps a long lag reaches back less far.
const MIN_LAG_DT: f64 = 1e-3;

/// Closed-loop options of an execution; both terms off by default.
///
/// JSON: `{"phase_stop": α_e, "relative": k_c}`; `weights` and `tuning` may be left out.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Feedback {
    /// Phase stopping gain α_e (1/m², on the weighted tracking error beyond the dead band);
    /// `None`: off.
    pub phase_stop: Option<f64>,
    /// Relative-pose coupling gain k_c (1/s); `None`: off. Two-arm skills only.
    pub relative: Option<f64>,
    /// Shares of the relative correction taken by the left and the right arm.
    pub weights: Weights,
    /// Dead bands, saturation and the rotation weight.
    pub tuning: Tuning,
}

/// Shares `[left, right]` of the relative correction; ½ each by default.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "[f64; 2]", into = "[f64; 2]")]
pub struct Weights {
    /// Left arm's share.
    pub left: f64,
    /// Right arm's share.
    pub right: f64,
}

impl Default for Weights {
    fn default() -> Self {
        Self {
            left: 0.5,
            right: 0.5,
        }
    }
}

impl From<[f64; 2]> for Weights {
    fn from([left, right]: [f64; 2]) -> Self {
        Self { left, right }
    }
}

impl From<Weights> for [f64; 2] {
    fn from(w: Weights) -> Self {
        [w.left, w.right]
    }
}

/// The constants of the feedback terms (see the module docs for what each bounds).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Tuning {
    /// ρ: metres that one radian of error counts as in the weighted norms.
    pub rot_scale_m: f64,
    /// How long the measured pose is expected to trail its command (s): the arm's tracking
    /// lag plus any lead the executor streams with. The tracking error is taken against the
    /// command issued this long before the last one (counted in steps of the current
    /// `dt`, at most [`MAX_LAG_STEPS`]), so an arm that follows as expected shows no error
    /// however fast it moves; 0: against the last command.
    pub lag_s: f64,
    /// Dead band of the tracking error before the phase slows (weighted, m).
    pub phase_stop_band_m: f64,
    /// Soft dead band of the relative error before the coupling acts (weighted, m).
    pub relative_band_m: f64,
    /// Largest translation correction of one arm (m).
    pub max_offset_m: f64,
    /// Largest rotation correction of one arm (rad).
    pub max_offset_rad: f64,
    /// Natural frequency (rad/s) of a critically damped filter on the plan clock's rate
    /// `1 / (1 + α_e ē²)`, so that the plan slows and resumes with a bounded acceleration and
    /// jerk of the commands (at `ω`, a stop asks at most `0.37 ω` and `ω²` times the plan's
    /// speed of them); 0: the rate follows the tracking error at once.
    pub clock_filter_rad_s: f64,
    /// Time constant (s) with which an arm that follows its commands again takes back its
    /// share of the relative correction; it loses the share at once when it stops following
    /// (see the module docs); 0: back at once.
    pub share_recovery_s: f64,
}

impl Default for Tuning {
    fn default() -> Self {
        Self {
            rot_scale_m: 0.1,
            lag_s: 0.0,
            phase_stop_band_m: 0.01,
            relative_band_m: 5e-4,
            max_offset_m: 0.05,
            max_offset_rad: 0.3,
            clock_filter_rad_s: 0.0,
            share_recovery_s: 0.0,
        }
    }
}

fn check(name: &'static str, v: f64, positive: bool) -> Result<(), DmpError> {
    let ok = v.is_finite() && if positive { v > 0.0 } else { v >= 0.0 };
    if ok {
        Ok(())
    } else {
        Err(DmpError::InvalidParameter {
            name,
            value: v,
            reason: if positive {
                "must be finite and > 0"
            } else {
                "must be finite and >= 0"
            },
        })
    }
}

impl Feedback {
    /// Both terms on with the given gains, default weights and tuning.
    pub fn both(alpha_e: f64, k_c: f64) -> Self {
        Self {
            phase_stop: Some(alpha_e),
            relative: Some(k_c),
            ..Self::default()
        }
    }

    /// Whether any term is on.
    pub fn is_on(&self) -> bool {
        self.phase_stop.is_some() || self.relative.is_some()
    }

    /// Gains, weights and tuning in range (finite, non-negative; ρ and the offsets > 0).
    pub fn validate(&self) -> Result<(), DmpError> {
        if let Some(a) = self.phase_stop {
            check("phase_stop", a, false)?;
        }
        if let Some(k) = self.relative {
            check("relative", k, false)?;
        }
        check("weights.left", self.weights.left, false)?;
        check("weights.right", self.weights.right, false)?;
        let t = &self.tuning;
        check("rot_scale_m", t.rot_scale_m, true)?;
        check("lag_s", t.lag_s, false)?;
        check("phase_stop_band_m", t.phase_stop_band_m, false)?;
        check("relative_band_m", t.relative_band_m, false)?;
        check("max_offset_m", t.max_offset_m, true)?;
        check("max_offset_rad", t.max_offset_rad, true)?;
        check("clock_filter_rad_s", t.clock_filter_rad_s, false)?;
        check("share_recovery_s", t.share_recovery_s, false)
    }
}

/// What the last [`ClosedLoop::step`] measured and did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepInfo {
    /// Weighted tracking error `‖e‖` over all arms (m).
    pub tracking_err_m: f64,
    /// The factor `1 + α_e ē²` the plan's clock was slowed by (1: not slowed).
    pub slowdown: f64,
    /// Relative error twist `E` (right arm's frame; zero for one arm or without coupling).
    pub relative_err: Twist,
    /// Whether the coupling term of an arm was saturated.
    pub saturated: bool,
}

/// Per arm: the response `δ` of the spring-damper to the coupling term alone.
///
/// State `(δ, y')` with `y' = η + c`: for a `c` held over the step, `τ δ̇ = y'`,
/// `τ ẏ' = K(Dc/K − δ) − D y'`, the plain transformation system with drive `D c / K`, so the
/// same trapezoidal step serves; `y'` jumps by the change of `c` between steps.
#[derive(Clone, Copy, Debug)]
struct Correction {
    ts: TransformationSystem<6>,
    c: Vector6<f64>,
}

impl Correction {
    fn advance(&mut self, c: &Vector6<f64>, coefficients: &StepCoefficients<6>) {
        self.ts.y += c - self.c;
        self.c = *c;
        let r = self
            .ts
            .gains
            .d
            .component_mul(c)
            .component_div(&self.ts.gains.k);
        self.ts.step_with(coefficients, &r, &r);
    }
}

/// An execution that closes the loop on the measured arm poses (see the module docs).
#[derive(Clone, Debug)]
pub struct ClosedLoop {
    plan: Runner,
    feedback: Feedback,
    method: Method,
    corrections: Vec<Correction>,
    commands: Vec<Udq>,
    /// Each arm's weighted tracking error at the last step (m).
    tracking: Vec<f64>,
    /// Each arm's kept part of its share (1: all of it), see [`ClosedLoop::shares`].
    keep: Vec<f64>,
    /// The last `depth` commands of every arm, a ring: slot `k` holds `arms` poses.
    history: Vec<Udq>,
    depth: usize,
    /// Slot of the newest commands.
    head: usize,
    /// Saturation of the rotation and translation parts of `c`.
    c_max: [f64; 2],
    coefficients: StepCoefficients<6>,
    coefficients_dt: f64,
    t: f64,
    /// τ T: the plan's length in its own clock (s).
    length: f64,
    /// The plan clock's rate at the last step (1: not slowed), and its change per second.
    rate: f64,
    rate_dot: f64,
    info: StepInfo,
}

/// `‖e_v‖² + (ρ ‖e_ω‖)²`.
#[inline]
fn weighted_norm2(e: &Twist, rho: f64) -> f64 {
    e.v.norm_squared() + rho * rho * e.w.norm_squared()
}

/// Scales the rotation and translation parts of `c` to at most `max` each; true if it did.
#[inline]
fn saturate(c: &mut Vector6<f64>, max: &[f64; 2]) -> bool {
    let mut hit = false;
    for (part, &m) in max.iter().enumerate() {
        let mut p = c.fixed_rows_mut::<3>(3 * part);
        let n = p.norm();
        if n > m {
            p *= m / n;
            hit = true;
        }
    }
    hit
}

/// The pose of a twist `ξ` scaled by `u`, applied in `x`'s frame: `x exp(u ξ / 2)`.
#[inline]
fn moved(x: &Udq, xi: &Twist, u: f64) -> Udq {
    *x * Udq::from_twist(&(*xi * u))
}

impl ClosedLoop {
    /// At rest at the starts (demonstrated or given), heading for the goals.
    ///
    /// Errors: an invalid skill or option, or relative coupling on a skill that does not
    /// have exactly two arms.
    pub fn new(
        skill: &Skill,
        tau: f64,
        starts: Option<&[Udq]>,
        goals: Option<&[Udq]>,
        feedback: Feedback,
    ) -> Result<Self, DmpError> {
        feedback.validate()?;
        let plan = Runner::new(skill, tau, starts, goals)?;
        let n = skill.arms.len();
        if feedback.relative.is_some() && n != 2 {
            return Err(DmpError::ArmCount {
                what: "arms for relative coupling",
                expected: 2,
                got: n,
            });
        }
        let gains: Gains<6> = *plan.gains();
        let ratio = |o: usize| {
            (o..o + 3)
                .map(|j| gains.k[j] / gains.d[j].max(f64::MIN_POSITIVE))
                .fold(f64::INFINITY, f64::min)
        };
        let t = &feedback.tuning;
        let dt = 1e-3;
        // Before the start the arm was at rest at it: the history starts full of starts.
        let depth = (t.lag_s / MIN_LAG_DT).ceil().min(MAX_LAG_STEPS as f64) as usize + 1;
        let history = (0..depth)
            .flat_map(|_| plan.poses().iter().copied())
            .collect();
        Ok(Self {
            history,
            depth,
            head: 0,
            commands: plan.poses().to_vec(),
            tracking: vec![0.0; n],
            keep: vec![1.0; n],
            corrections: vec![
                Correction {
                    ts: TransformationSystem::at_rest(gains, Vector6::zeros()),
                    c: Vector6::zeros(),
                };
                n
            ],
            c_max: [t.max_offset_rad * ratio(0), t.max_offset_m * ratio(3)],
            coefficients: gains.step_coefficients(tau, dt),
            coefficients_dt: dt,
            method: skill.method,
            feedback,
            plan,
            t: 0.0,
            length: skill.duration * tau,
            rate: 1.0,
            rate_dot: 0.0,
            info: StepInfo {
                slowdown: 1.0,
                ..StepInfo::default()
            },
        })
    }

    /// Advances by `dt` seconds on the latest `measured` pose of every arm and returns the
    /// next commanded poses. Allocation-free.
    ///
    /// Errors (nothing is advanced): a measured list of the wrong length, a non-finite
    /// measured pose, or a `dt` that is not finite and > 0.
    pub fn step(&mut self, measured: &[Udq], dt: f64) -> Result<&[Udq], DmpError> {
        if measured.len() != self.commands.len() {
            return Err(DmpError::ArmCount {
                what: "measured poses",
                expected: self.commands.len(),
                got: measured.len(),
            });
        }
        if let Some(index) = measured.iter().position(|p| !p.is_finite()) {
            return Err(DmpError::NonFinite {
                index,
                what: "measured pose",
            });
        }
        check("dt", dt, true)?;
        let tuning = self.feedback.tuning;
        let rho = tuning.rot_scale_m;
        let back = ((tuning.lag_s / dt).round() as usize).min(self.depth - 1);
        let slot = (self.head + self.depth - back) % self.depth;
        let n = self.commands.len();
        let reference = &self.history[slot * n..(slot + 1) * n];
        let mut e2 = 0.0;
        for ((c, m), e) in reference.iter().zip(measured).zip(&mut self.tracking) {
            let n2 = weighted_norm2(&c.error_twist(m), rho);
            *e = n2.sqrt();
            e2 += n2;
        }
        let e = e2.sqrt();
        self.update_keep(dt);
        let mut slowdown = match self.feedback.phase_stop {
            Some(alpha_e) => {
                let over = (e - tuning.phase_stop_band_m).max(0.0);
                1.0 + alpha_e * over * over
            }
            None => 1.0,
        };
        let w = tuning.clock_filter_rad_s;
        if w > 0.0 {
            let target = 1.0 / slowdown;
            let acc = w * w * (target - self.rate) - 2.0 * w * self.rate_dot;
            self.rate_dot += acc * dt;
            // Positive, so the phase never stops or reverses; never faster than real time.
            self.rate = (self.rate + self.rate_dot * dt).clamp(1e-6, 1.0);
            slowdown = 1.0 / self.rate;
        } else {
            self.rate = 1.0 / slowdown;
        }
        self.info = StepInfo {
            tracking_err_m: e,
            slowdown,
            ..StepInfo::default()
        };
        self.plan.step(dt / slowdown);
        if let Some(k_c) = self.feedback.relative {
            if (dt - self.coefficients_dt).abs() > 1e-9 * dt {
                self.coefficients = self.plan.gains().step_coefficients(self.plan.tau(), dt);
                self.coefficients_dt = dt;
            }
            self.couple(k_c, measured);
            self.compose();
        } else {
            self.commands.copy_from_slice(self.plan.poses());
        }
        self.head = (self.head + 1) % self.depth;
        self.history[self.head * n..(self.head + 1) * n].copy_from_slice(&self.commands);
        self.t += dt;
        Ok(&self.commands)
    }

    /// Coupling terms from the relative error, one step of each arm's correction.
    fn couple(&mut self, k_c: f64, measured: &[Udq]) {
        let plan = self.plan.poses();
        let (xl, xr) = (measured[0], measured[1]);
        let (rd, rm) = (plan[0].conj() * plan[1], xl.conj() * xr);
        let err = rm.error_twist(&rd);
        self.info.relative_err = err;
        let t = &self.feedback.tuning;
        let norm = weighted_norm2(&err, t.rot_scale_m).sqrt();
        // Soft dead band: the error shortened by the band, never reversed.
        let scale = if norm > t.relative_band_m {
            1.0 - t.relative_band_m / norm
        } else {
            0.0
        };
        let w = self.shares();
        let mut c = [Vector6::zeros(); 2];
        if scale > 0.0 {
            match self.method {
                Method::Coupled => {
                    let err_l = rm.conj().error_twist(&rd.conj());
                    let shares = [(xl, err_l, w.left), (xr, err, w.right)];
                    for (i, (x, e, share)) in shares.into_iter().enumerate() {
                        if let Some((goal, theta)) = self.plan.screw_state(i) {
                            let reference = *screw_exp(&theta).real();
                            let gc = goal.conj();
                            let chart = |p: &Udq| twist_raw(&continuous(gc * *p, &reference));
                            c[i] = (chart(&moved(&x, &e, share * scale)) - chart(&x)) * k_c;
                        }
                    }
                }
                Method::Decoupled => {
                    let (pl, pr) = (xl.translation(), xr.translation());
                    let (ql, qr) = (xl.rotation(), xr.rotation());
                    let (nl, nr) = (plan[0].rotation(), plan[1].rotation());
                    let rel_d = nl
                        .inverse_transform_vector(&(plan[1].translation() - plan[0].translation()));
                    let rel_m = ql.inverse_transform_vector(&(pr - pl));
                    let dp = ql.transform_vector(&(rel_d - rel_m));
                    let mut q = ql.quaternion()
                        * (nl.inverse() * nr).quaternion()
                        * qr.quaternion().conjugate();
                    if q.w < 0.0 {
                        q = -q;
                    }
                    let er = quat_log2(&q);
                    let v = Vector6::new(er.x, er.y, er.z, dp.x, dp.y, dp.z) * (k_c * scale);
                    c = [-v * w.left, v * w.right];
                }
            }
        }
        for (ci, corr) in c.iter_mut().zip(&mut self.corrections) {
            self.info.saturated |= saturate(ci, &self.c_max);
            corr.advance(ci, &self.coefficients);
        }
    }

    /// Each arm's kept part of its share: `κ = 1/(1 + ((e − b)/b)²)` of its tracking error
    /// `e` beyond the phase-stop band `b`, taken at once when it is lower than the kept part
    /// and approached with the time constant [`Tuning::share_recovery_s`] when higher (the
    /// exact step of the first-order lag, so any `dt` gives the same recovery in time).
    fn update_keep(&mut self, dt: f64) {
        let b = self.feedback.tuning.phase_stop_band_m;
        let recovery = self.feedback.tuning.share_recovery_s;
        let follow = if recovery > 0.0 {
            1.0 - (-dt / recovery).exp()
        } else {
            1.0
        };
        for (k, &e) in self.keep.iter_mut().zip(&self.tracking) {
            let over = (e - b).max(0.0);
            let target = if over == 0.0 {
                1.0
            } else if b > 0.0 {
                1.0 / (1.0 + (over / b) * (over / b))
            } else {
                0.0
            };
            if target < *k {
                *k = target;
            } else {
                *k += (target - *k) * follow;
            }
        }
    }

    /// The arms' shares of the correction, moved away from an arm that does not follow its
    /// commands: an arm keeps its kept part ([`ClosedLoop::update_keep`]) of its weight and
    /// the other arm takes the rest, so the total `Σw` (the loop gain) is kept. Why: a held
    /// or pushed arm cannot take its share, and a command that runs away from it only makes
    /// it jump when it is let go.
    fn shares(&self) -> Weights {
        let w = self.feedback.weights;
        let (l, r) = (w.left * self.keep[0], w.right * self.keep[1]);
        let total = w.left + w.right;
        if l + r > 0.0 {
            Weights {
                left: l * total / (l + r),
                right: r * total / (l + r),
            }
        } else {
            w
        }
    }

    /// Commands: the plan plus each arm's correction.
    fn compose(&mut self) {
        let plan = self.plan.poses();
        for (i, ((cmd, corr), p)) in self
            .commands
            .iter_mut()
            .zip(&self.corrections)
            .zip(plan)
            .enumerate()
        {
            let d = &corr.ts.x;
            *cmd = match (self.method, self.plan.screw_state(i)) {
                (Method::Coupled, Some((goal, theta))) => goal * screw_exp(&(theta + d)),
                _ => {
                    let dr = Vector3::new(d[0], d[1], d[2]);
                    let dp = Vector3::new(d[3], d[4], d[5]);
                    Udq::from_rt(&(quat_exp2(&dr) * p.rotation()), &(p.translation() + dp))
                }
            };
        }
    }

    /// The commanded poses of the last step (the starts before the first).
    pub fn commands(&self) -> &[Udq] {
        &self.commands
    }

    /// The plan's poses at the current phase (the open-loop poses in the slowed clock).
    pub fn plan(&self) -> &[Udq] {
        self.plan.poses()
    }

    /// The current phase s.
    pub fn phase(&self) -> f64 {
        self.plan.phase()
    }

    /// Time since the start on the execution's clock (s).
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Time of the plan, i.e. the slowed clock (s); equals [`ClosedLoop::time`] unless the
    /// phase was stopped.
    pub fn plan_time(&self) -> f64 {
        self.plan.time()
    }

    /// Whether the plan has run its course: plan time at least τ T (the phase at its end).
    pub fn plan_done(&self) -> bool {
        self.plan.time() >= self.length
    }

    /// What the last step measured and did.
    pub fn info(&self) -> &StepInfo {
        &self.info
    }

    /// The options in force.
    pub fn feedback(&self) -> &Feedback {
        &self.feedback
    }
}

/// Position (m) and rotation (rad) error of the measured relative pose `x_l* x_r` of two
/// arms against the plan's relative pose (the demonstrated one at the current phase).
pub fn relative_pose_error(plan: &[Udq], measured: &[Udq]) -> Option<(f64, f64)> {
    let ([pl, pr], [ml, mr]) = (plan, measured) else {
        return None;
    };
    Some(crate::skill::pose_error(
        &(ml.conj() * *mr),
        &(pl.conj() * *pr),
    ))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// The bound of the module docs: under a constant coupling term the correction rises
    /// monotonically (the impulse response is non-negative) to exactly `(D/K) c`, never
    /// beyond, at τ = 1 and τ = 2.
    #[test]
    fn a_constant_term_moves_the_correction_monotonically_to_d_over_k() {
        let gains = Gains::<6>::critically_damped(100.0).unwrap();
        for tau in [1.0, 2.0] {
            let mut corr = Correction {
                ts: TransformationSystem::at_rest(gains, Vector6::zeros()),
                c: Vector6::zeros(),
            };
            let coefficients = gains.step_coefficients(tau, 1e-3);
            let c = Vector6::new(0.3, -0.2, 0.1, 0.5, 0.0, -1.0);
            let limit = c * (gains.d[0] / gains.k[0]);
            let mut last = Vector6::zeros();
            for _ in 0..(4000.0 * tau) as usize {
                corr.advance(&c, &coefficients);
                for j in 0..6 {
                    let (x, l, p) = (corr.ts.x[j], limit[j], last[j]);
                    assert!(x.abs() <= l.abs() * (1.0 + 1e-12), "{x} beyond {l}");
                    assert!(
                        (x - p) * l.signum() >= -1e-15,
                        "{x} after {p}: not monotone"
                    );
                }
                last = corr.ts.x;
            }
            assert!(
                (corr.ts.x - limit).norm() < 1e-6 * limit.norm(),
                "{}",
                corr.ts.x
            );
        }
    }

    #[test]
    fn saturation_bounds_each_part_and_keeps_its_direction() {
        let mut c = Vector6::new(3.0, 4.0, 0.0, 0.01, 0.0, 0.0);
        assert!(saturate(&mut c, &[1.0, 1.0]));
        assert!((c.fixed_rows::<3>(0).norm() - 1.0).abs() < 1e-15);
        assert!((c[0] / c[1] - 0.75).abs() < 1e-15);
        assert_eq!(c.fixed_rows::<3>(3).norm(), 0.01);
        assert!(!saturate(&mut c, &[2.0, 2.0]));
    }
}
