//! One simulated Panda arm: the controller's state machine, stepped at 1 kHz.
//!
//! The model is kinematic (the joints do what the controller asks, within the joint limits),
//! which is what a client of the FCI observes from a well-tuned Panda. Behaviour:
//! - **Cartesian streaming** ([`SimArm::command_pose`]): every command is checked as the FCI
//!   does ([`crate::checks`]); each [`SimArm::step`] runs the differential IK ([`crate::ik`])
//!   towards the latest command with its finite-difference twist as feed-forward. Following
//!   the command must stay within the joint limits: a required joint velocity over `dq_max`
//!   raises `cartesian_motion_generator_joint_velocity_limits_violation`, a required joint
//!   acceleration over `ddq_max` `cartesian_motion_generator_joint_velocity_discontinuity`,
//!   and a joint moving towards its range end faster than it could still stop there
//!   (`|q̇| > √(2 q̈_max d)`) `cartesian_motion_generator_joint_position_limits_violation`.
//! - **Joint streaming** ([`SimArm::command_joints`]): the joints follow the checked commands
//!   exactly (an ideal joint position controller).
//! - **Gaps in a stream**: the FCI bridges lost packets by extrapolation; so does the
//!   simulation, at the last commanded velocity. When no command came for
//!   [`ArmConfig::watchdog_timeout`] the arm stops (below) and holds; a new motion must then
//!   start from the current pose again.
//! - **Stopping** (an error, the watchdog, [`SimArm::stop`]): every joint decelerates to rest
//!   with a jerk-limited profile within its acceleration and jerk limits (scaled by
//!   [`ArmConfig::stop_limit_fraction`]); positions and velocities stay continuous.
//! - **Joint motion** ([`SimArm::move_to_joints`]): a synchronised quintic (minimum-jerk)
//!   profile from rest to rest whose duration keeps every joint within
//!   `speed_factor` × its velocity, acceleration and jerk limits.
//! - **Errors** latch until [`SimArm::reset_error`]; while latched, motion commands are refused.

use crate::checks::{CartesianChecker, FrankaError, JointChecker, StartTolerance, Violation};
use crate::error::ArmError;
use crate::ik::{self, IkParams};
use crate::panda::{
    self, CONTROL_PERIOD, CartesianLimits, DOF, JointLimits, PANDA_CARTESIAN_LIMITS,
    PANDA_JOINT_LIMITS, Q_READY, Vec7,
};
use dqdmp_dq::Udq;
use nalgebra::{UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// Configuration of one simulated arm.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmConfig {
    /// Joint limits.
    pub joint_limits: JointLimits,
    /// Cartesian limits of the command stream.
    pub cartesian_limits: CartesianLimits,
    /// Differential IK gains.
    pub ik: IkParams,
    /// Start-pose tolerances.
    pub start_tolerance: StartTolerance,
    /// End effector on the flange (`F_T_EE`); default the Franka Hand TCP.
    pub flange_t_ee: Udq,
    /// Initial configuration; default "ready".
    pub initial_q: [f64; DOF],
    /// A stream with no command for this long stops the arm [s].
    pub watchdog_timeout: f64,
    /// Fraction of the joint acceleration and jerk limits used when stopping.
    pub stop_limit_fraction: f64,
    /// Default speed factor of joint motions (fraction of the joint limits).
    pub joint_motion_speed: f64,
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            joint_limits: PANDA_JOINT_LIMITS,
            cartesian_limits: PANDA_CARTESIAN_LIMITS,
            ik: IkParams::default(),
            start_tolerance: StartTolerance::default(),
            flange_t_ee: panda::hand_tcp(),
            initial_q: Q_READY,
            watchdog_timeout: 0.020,
            stop_limit_fraction: 0.5,
            joint_motion_speed: 0.3,
        }
    }
}

/// What the arm is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmStatus {
    /// At rest, holding its configuration; ready for a new motion.
    Idle,
    /// Following a Cartesian pose stream.
    CartesianStreaming,
    /// Following a joint position stream.
    JointStreaming,
    /// Executing a joint motion to a configuration.
    JointMotion,
    /// Decelerating to rest.
    Stopping,
}

/// Why the arm last stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopCause {
    /// A command broke a rule (the error is latched).
    Error,
    /// The stream went silent for longer than the watchdog timeout.
    Watchdog,
    /// Asked to stop.
    Requested,
}

/// Everything observable about an arm at one instant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArmSnapshot {
    /// Simulated time since start [s].
    pub time: f64,
    /// Control ticks since start.
    pub tick: u64,
    /// Joint positions [rad].
    pub q: [f64; DOF],
    /// Joint velocities [rad/s].
    pub dq: [f64; DOF],
    /// End-effector pose `O_T_EE` in the arm's base frame.
    pub pose: Udq,
    /// The pose reference the controller tracks (latest command, extrapolated over gaps), if
    /// streaming.
    pub commanded_pose: Option<Udq>,
    /// Tracking error: translation [m] between reference and pose.
    pub tracking_error_translation: f64,
    /// Tracking error: rotation angle [rad] between reference and pose.
    pub tracking_error_rotation: f64,
    /// What the arm is doing.
    pub status: ArmStatus,
    /// The latched error, if any.
    pub error: Option<Violation>,
    /// Why the arm last stopped.
    pub last_stop: Option<StopCause>,
}

/// A robot arm as the services see it: a simulated one here, a real one later (a libfranka
/// bridge would implement the same calls on top of `franka::Robot::control`).
pub trait ArmBackend: Send + std::fmt::Debug {
    /// The current state.
    fn snapshot(&self) -> ArmSnapshot;
    /// Stream one end-effector pose `[rw rx ry rz dw dx dy dz]` (base frame); `dt` is the
    /// sample interval since the previous command of the stream (1 ms at 1 kHz).
    fn command_pose(&mut self, pose: &[f64; 8], dt: f64) -> Result<(), ArmError>;
    /// Stream one joint configuration; `dt` as in [`ArmBackend::command_pose`].
    fn command_joints(&mut self, q: &[f64; DOF], dt: f64) -> Result<(), ArmError>;
    /// Start a limited joint-space motion to `goal`; returns its duration [s].
    fn move_to_joints(
        &mut self,
        goal: &[f64; DOF],
        speed_factor: Option<f64>,
    ) -> Result<f64, ArmError>;
    /// Decelerate to rest and hold.
    fn stop(&mut self);
    /// Clear a latched error; returns the error that was cleared.
    fn reset_error(&mut self) -> Option<Violation>;
    /// Advance one control period.
    fn step(&mut self);
}

#[derive(Clone, Copy, Debug)]
enum Mode {
    Idle,
    Cartesian {
        target: Udq,
        v: Vector3<f64>,
        w: Vector3<f64>,
        silent: f64,
        prev_task: Vec7,
        prev_acc: Vec7,
        /// Stream time covered by the commands since the last step [s]: the joint rules
        /// difference over the command timeline, as the Cartesian checks do, so commands that
        /// arrive bunched (or a simulation running late) are not mistaken for a jerk.
        span: f64,
    },
    Joint {
        target: Vec7,
        v: Vec7,
        silent: f64,
    },
    JointMotion {
        start: Vec7,
        goal: Vec7,
        duration: f64,
        t: f64,
    },
    Stopping,
}

/// The quintic minimum-jerk blend `s(τ) = 10τ³ − 15τ⁴ + 6τ⁵` and its first derivative.
fn quintic(tau: f64) -> (f64, f64) {
    let t = tau.clamp(0.0, 1.0);
    let t2 = t * t;
    let t3 = t2 * t;
    (
        t3 * (10.0 - 15.0 * t + 6.0 * t2),
        30.0 * t2 * (1.0 - 2.0 * t + t2),
    )
}

/// Peak |s'|, |s''|, |s'''| of the quintic blend on τ ∈ [0, 1].
const QUINTIC_PEAKS: (f64, f64, f64) = (1.875, 5.773_502_691_896_258, 60.0);

/// Duration of a quintic joint motion over `delta` within `factor` × the limits.
pub fn joint_motion_duration(delta: &Vec7, limits: &JointLimits, factor: f64) -> f64 {
    let (pv, pa, pj) = QUINTIC_PEAKS;
    let mut t = 0.0_f64;
    for i in 0..DOF {
        let d = delta[i].abs();
        if d == 0.0 {
            continue;
        }
        t = t
            .max(pv * d / (factor * limits.dq_max[i]))
            .max((pa * d / (factor * limits.ddq_max[i])).sqrt())
            .max((pj * d / (factor * limits.dddq_max[i])).cbrt());
    }
    // Whole control periods, so the motion ends exactly on a tick.
    (t / CONTROL_PERIOD).ceil() * CONTROL_PERIOD
}

/// What an external disturbance does to a simulated arm over an interval of its ticks (tests
/// and experiments only: a Rust API, never read from a configuration nor the wire). The
/// controller and its checks run as ever; the disturbance acts on the arm's motion, as a
/// person or an obstacle would.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Disturbance {
    /// The arm does not move (as if held): its joints stand still, the commands pile up as
    /// tracking error, and the arm catches up at its correction rate when let go.
    Hold,
    /// The arm is pushed off its command by up to `offset` (base frame, m) along a smooth
    /// `sin²` bump over the interval (as if bumped), then pulled back by its controller.
    Push {
        /// Largest displacement, base frame (m).
        offset: Vector3<f64>,
    },
    /// The arm moves at `factor` (0..1) of the speed its controller asks for (as if a limit
    /// slowed it).
    Slow {
        /// Share of the speed kept.
        factor: f64,
    },
}

/// A [`Disturbance`] over the ticks `[from, to)` of the arm's tick counter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Disturbed {
    /// What.
    pub what: Disturbance,
    /// First tick.
    pub from: u64,
    /// First tick after.
    pub to: u64,
}

impl Disturbed {
    /// The speed share and displacement at `tick`.
    fn at(&self, tick: u64) -> (f64, Vector3<f64>) {
        if tick < self.from || tick >= self.to {
            return (1.0, Vector3::zeros());
        }
        match self.what {
            Disturbance::Hold => (0.0, Vector3::zeros()),
            Disturbance::Slow { factor } => (factor.clamp(0.0, 1.0), Vector3::zeros()),
            Disturbance::Push { offset } => {
                let u = (tick - self.from) as f64 / (self.to - self.from) as f64;
                (1.0, offset * (std::f64::consts::PI * u).sin().powi(2))
            }
        }
    }
}

/// One simulated Panda.
#[derive(Clone, Debug)]
pub struct SimArm {
    cfg: ArmConfig,
    q: Vec7,
    dq: Vec7,
    ddq: Vec7,
    null_vel: Vec7,
    mode: Mode,
    error: Option<Violation>,
    last_stop: Option<StopCause>,
    cart: CartesianChecker,
    joint: JointChecker,
    fresh: bool,
    track: (f64, f64),
    tick: u64,
    /// A plan check's replay ([`crate::rollout`]), not an arm: its violations are findings
    /// about a plan, logged under their own target at debug level, never as a latched error.
    plan_check: bool,
    disturbed: Option<Disturbed>,
}

impl SimArm {
    /// An arm at its configured initial configuration, at rest.
    pub fn new(cfg: ArmConfig) -> Result<Self, ArmError> {
        let q = Vec7::from(cfg.initial_q);
        if !cfg.joint_limits.contains(&q) {
            return Err(ArmError::InvalidRequest(format!(
                "initial configuration {:?} is outside the joint limits",
                cfg.initial_q
            )));
        }
        if !(cfg.watchdog_timeout > 0.0
            && cfg.stop_limit_fraction > 0.0
            && cfg.stop_limit_fraction <= 1.0
            && cfg.joint_motion_speed > 0.0
            && cfg.joint_motion_speed <= 1.0)
        {
            return Err(ArmError::InvalidRequest(
                "watchdog_timeout must be > 0; stop_limit_fraction and joint_motion_speed in (0, 1]".into(),
            ));
        }
        Ok(Self {
            cart: CartesianChecker::new(cfg.cartesian_limits),
            joint: JointChecker::new(cfg.joint_limits),
            cfg,
            q,
            dq: Vec7::zeros(),
            ddq: Vec7::zeros(),
            null_vel: Vec7::zeros(),
            mode: Mode::Idle,
            error: None,
            last_stop: None,
            fresh: false,
            track: (0.0, 0.0),
            tick: 0,
            plan_check: false,
            disturbed: None,
        })
    }

    /// Injects `d` (tests and experiments; `None` removes it). Ticks are the arm's own
    /// ([`SimArm::tick`]).
    pub fn disturb(&mut self, d: Option<Disturbed>) {
        self.disturbed = d;
    }

    /// This arm replays a plan for a check ([`crate::rollout`]) instead of being an arm.
    pub(crate) fn for_plan_check(mut self) -> Self {
        self.plan_check = true;
        self
    }

    /// The configuration.
    pub fn config(&self) -> &ArmConfig {
        &self.cfg
    }

    /// Joint positions.
    pub fn q(&self) -> &Vec7 {
        &self.q
    }

    /// Joint velocities.
    pub fn dq(&self) -> &Vec7 {
        &self.dq
    }

    /// End-effector pose in the base frame.
    pub fn pose(&self) -> Udq {
        panda::fk_ee(&self.q, &self.cfg.flange_t_ee)
    }

    /// What the arm is doing.
    pub fn status(&self) -> ArmStatus {
        match self.mode {
            Mode::Idle => ArmStatus::Idle,
            Mode::Cartesian { .. } => ArmStatus::CartesianStreaming,
            Mode::Joint { .. } => ArmStatus::JointStreaming,
            Mode::JointMotion { .. } => ArmStatus::JointMotion,
            Mode::Stopping => ArmStatus::Stopping,
        }
    }

    /// The latched error.
    pub fn error(&self) -> Option<&Violation> {
        self.error.as_ref()
    }

    /// Control ticks since start.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    fn latch(&mut self, v: Violation) -> ArmError {
        if self.plan_check {
            tracing::debug!(
                target: "dqdmp_panda::plan_check",
                error = %v.error,
                detail = %v.detail,
                "the planned motion would stop the arm with this error"
            );
        } else {
            tracing::warn!(error = %v.error, detail = %v.detail, "arm error latched; stopping");
        }
        self.error = Some(v.clone());
        self.begin_stop(StopCause::Error);
        ArmError::Violation(v)
    }

    /// Latch a fault found outside the command checks (the command transport, see
    /// [`crate::stream`]) and stop, as the controller does on any error.
    pub fn raise(&mut self, v: Violation) {
        self.latch(v);
    }

    fn begin_stop(&mut self, cause: StopCause) {
        self.last_stop = Some(cause);
        self.mode = Mode::Stopping;
        self.cart.reset();
        self.joint.reset();
    }

    fn check_latched(&self) -> Result<(), ArmError> {
        match &self.error {
            Some(v) => Err(ArmError::Latched(v.clone())),
            None => Ok(()),
        }
    }

    /// One Cartesian stream command (see [`ArmBackend::command_pose`]).
    pub fn command_pose(&mut self, raw: &[f64; 8], dt: f64) -> Result<(), ArmError> {
        self.check_latched()?;
        let (prev_task, prev_acc, span) = match self.mode {
            Mode::Idle => (self.dq, Vec7::zeros(), 0.0),
            Mode::Cartesian {
                prev_task,
                prev_acc,
                span,
                ..
            } => (prev_task, prev_acc, if self.fresh { span } else { 0.0 }),
            _ => {
                return Err(ArmError::Busy {
                    status: self.status(),
                    what: "Cartesian command",
                });
            }
        };
        let pose = match CartesianChecker::validate_frame(raw) {
            Ok(p) => p,
            Err(v) => return Err(self.latch(v)),
        };
        let current = self.pose();
        let start = self.cfg.start_tolerance;
        match self.cart.check(&pose, &current, dt, &start) {
            Ok(rates) => {
                self.mode = Mode::Cartesian {
                    target: pose,
                    v: rates.v,
                    w: rates.w,
                    silent: 0.0,
                    prev_task,
                    prev_acc,
                    span: span + dt.clamp(CONTROL_PERIOD, 1.0),
                };
                self.fresh = true;
                Ok(())
            }
            Err(v) => Err(self.latch(v)),
        }
    }

    /// One joint stream command (see [`ArmBackend::command_joints`]).
    pub fn command_joints(&mut self, raw: &[f64; DOF], dt: f64) -> Result<(), ArmError> {
        self.check_latched()?;
        if !matches!(self.mode, Mode::Idle | Mode::Joint { .. }) {
            return Err(ArmError::Busy {
                status: self.status(),
                what: "joint command",
            });
        }
        let q = Vec7::from(*raw);
        let current = self.q;
        let start = self.cfg.start_tolerance;
        match self.joint.check(&q, &current, dt, &start) {
            Ok(()) => {
                self.mode = Mode::Joint {
                    target: q,
                    v: *self.joint.velocity(),
                    silent: 0.0,
                };
                self.fresh = true;
                Ok(())
            }
            Err(v) => Err(self.latch(v)),
        }
    }

    /// Start a joint motion (see [`ArmBackend::move_to_joints`]). Only from rest.
    pub fn move_to_joints(
        &mut self,
        goal: &[f64; DOF],
        speed_factor: Option<f64>,
    ) -> Result<f64, ArmError> {
        self.check_latched()?;
        if !matches!(self.mode, Mode::Idle) {
            return Err(ArmError::Busy {
                status: self.status(),
                what: "joint motion",
            });
        }
        let factor = speed_factor.unwrap_or(self.cfg.joint_motion_speed);
        if !(factor > 0.0 && factor <= 1.0) {
            return Err(ArmError::InvalidRequest(format!(
                "speed factor {factor} must be in (0, 1]"
            )));
        }
        let g = Vec7::from(*goal);
        if g.iter().any(|v| !v.is_finite()) || !self.cfg.joint_limits.contains(&g) {
            return Err(ArmError::InvalidRequest(format!(
                "goal {goal:?} is not finite or outside the joint limits"
            )));
        }
        let duration = joint_motion_duration(&(g - self.q), &self.cfg.joint_limits, factor);
        if duration > 0.0 {
            self.mode = Mode::JointMotion {
                start: self.q,
                goal: g,
                duration,
                t: 0.0,
            };
        }
        Ok(duration)
    }

    /// Decelerate to rest and hold.
    pub fn stop(&mut self) {
        if !matches!(self.mode, Mode::Idle | Mode::Stopping) {
            self.begin_stop(StopCause::Requested);
        }
    }

    /// Stop because the command stream went silent (a watchdog outside the arm, such as the
    /// service's command buffer, decided it): the same jerk-limited stop, recorded as
    /// [`StopCause::Watchdog`].
    pub fn watchdog_stop(&mut self) {
        if !matches!(self.mode, Mode::Idle | Mode::Stopping) {
            tracing::info!("command stream silent: stopping");
            self.begin_stop(StopCause::Watchdog);
        }
    }

    /// Clear the latched error. The arm keeps decelerating if it still is.
    pub fn reset_error(&mut self) -> Option<Violation> {
        let e = self.error.take();
        if let Some(v) = &e {
            tracing::info!(error = %v.error, "arm error reset");
        }
        e
    }

    /// The state as a snapshot.
    pub fn snapshot(&self) -> ArmSnapshot {
        let commanded_pose = match self.mode {
            Mode::Cartesian { target, .. } => Some(target),
            _ => None,
        };
        ArmSnapshot {
            time: self.tick as f64 * CONTROL_PERIOD,
            tick: self.tick,
            q: self.q.into(),
            dq: self.dq.into(),
            pose: self.pose(),
            commanded_pose,
            tracking_error_translation: self.track.0,
            tracking_error_rotation: self.track.1,
            status: self.status(),
            error: self.error.clone(),
            last_stop: self.last_stop,
        }
    }

    /// Advance one control period.
    pub fn step(&mut self) {
        let dt = CONTROL_PERIOD;
        let fresh = std::mem::replace(&mut self.fresh, false);
        match self.mode {
            Mode::Idle => {
                self.dq = Vec7::zeros();
                self.ddq = Vec7::zeros();
                self.null_vel = Vec7::zeros();
                self.track = (0.0, 0.0);
            }
            Mode::Cartesian { .. } => self.step_cartesian(fresh, dt),
            Mode::Joint { .. } => self.step_joint(fresh, dt),
            Mode::JointMotion { .. } => self.step_joint_motion(dt),
            Mode::Stopping => self.step_stop(dt),
        }
        self.tick += 1;
    }

    fn step_cartesian(&mut self, fresh: bool, dt: f64) {
        let Mode::Cartesian {
            mut target,
            v,
            w,
            mut silent,
            prev_task,
            prev_acc,
            span,
        } = self.mode
        else {
            return;
        };
        if !fresh {
            silent += dt;
            if self.watchdog_stopped(silent, dt, "command") {
                return;
            }
            // Bridge the gap at the last commanded velocity.
            let rot = UnitQuaternion::from_scaled_axis(w * dt) * target.rotation();
            target = Udq::from_rt(&rot, &(target.translation() + v * dt));
        }
        let (speed, push) = self
            .disturbed
            .map_or((1.0, Vector3::zeros()), |d| d.at(self.tick));
        let f = panda::frames(&self.q);
        let x = f.flange * self.cfg.flange_t_ee;
        let p = x.translation();
        let j = panda::geometric_jacobian_at(&f, &p);
        // A push moves the pose the controller can reach, not the command.
        let reached = Udq::from_rt(&target.rotation(), &(target.translation() + push));
        let (ep, eo) = crate::checks::pose_difference(&x, &reached);
        let ikp = self.cfg.ik;
        // The feed-forward moves by v·dt this period; correct what remains of the error.
        let corr_p = clamp_norm(
            (ep - v * dt) * ikp.gain_translation,
            ikp.max_correction_speed,
        );
        let corr_o = clamp_norm((eo - w * dt) * ikp.gain_rotation, ikp.max_correction_rate);
        let u = Vector6::new(
            v.x + corr_p.x,
            v.y + corr_p.y,
            v.z + corr_p.z,
            w.x + corr_o.x,
            w.y + corr_o.y,
            w.z + corr_o.z,
        );
        let lim = self.cfg.joint_limits;
        // The null-space velocity is rate-limited on its own, so that switching it on never
        // eats the acceleration budget of the task.
        let q0 = ik::mid_range_velocity(&self.q, &lim, ikp.null_space_gain);
        for i in 0..DOF {
            let step = 0.05 * lim.ddq_max[i] * dt;
            self.null_vel[i] += (q0[i] - self.null_vel[i]).clamp(-step, step);
        }
        let u_ff = Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z);
        let sol = ik::solve(&j, &u, &u_ff, &self.null_vel, &ikp);
        // The joint rules judge what the command itself demands: the feed-forward alone,
        // differenced over the command timeline. A bridged tick executes no command, so it is
        // not judged; the next command's interval (`span`, Δsequence) covers it, exactly as
        // the Cartesian checks difference that command against the last one. Judging the
        // frozen extrapolation instead would read every lost packet in an accelerating motion
        // as a joint jerk (the acceleration drops to zero for a tick and comes back).
        let ff = sol.feedforward;
        let (prev_task, prev_acc) = if fresh {
            match self.check_task(&ff, &prev_task, &prev_acc, span.max(dt)) {
                Ok(a) => (ff, a),
                Err(v) => {
                    self.latch(v);
                    self.step_stop(dt);
                    return;
                }
            }
        } else {
            (prev_task, prev_acc)
        };
        let mut dq = sol.total;
        let (lo, hi) = self.velocity_bounds(1.0);
        ik::scale_into(&mut dq, &lo, &hi);
        dq *= speed;
        let mut delta = dq - self.dq;
        let amax: [f64; DOF] = std::array::from_fn(|i| lim.ddq_max[i] * dt);
        let amin: [f64; DOF] = std::array::from_fn(|i| -lim.ddq_max[i] * dt);
        ik::scale_into(&mut delta, &amin, &amax);
        self.integrate(self.dq + delta, dt);
        let (tp, tr) = crate::checks::pose_difference(&self.pose(), &target);
        self.track = (tp.norm(), tr.norm());
        self.mode = Mode::Cartesian {
            target,
            v,
            w,
            silent,
            prev_task,
            prev_acc,
            span: 0.0,
        };
    }

    /// The joint-level rules of following a Cartesian command; returns the joint acceleration
    /// the command demands.
    fn check_task(
        &self,
        task: &Vec7,
        prev: &Vec7,
        prev_acc: &Vec7,
        dt: f64,
    ) -> Result<Vec7, Violation> {
        let lim = &self.cfg.joint_limits;
        let slack = 1.0 + crate::checks::LIMIT_SLACK;
        for i in 0..DOF {
            if !(task[i].abs() <= lim.dq_max[i] * slack) {
                return Err(Violation::new(
                    FrankaError::CartesianMotionGeneratorJointVelocityLimitsViolation,
                    format!(
                        "following the command needs dq{} = {:.4} rad/s (limit {})",
                        i + 1,
                        task[i],
                        lim.dq_max[i]
                    ),
                ));
            }
        }
        let (lo, hi) = self.velocity_bounds(slack);
        for i in 0..DOF {
            if task[i] > hi[i] || task[i] < lo[i] {
                return Err(Violation::new(
                    FrankaError::CartesianMotionGeneratorJointPositionLimitsViolation,
                    format!(
                        "q{} = {:.4} moving at {:.4} rad/s cannot stop inside [{}, {}]",
                        i + 1,
                        self.q[i],
                        task[i],
                        lim.q_min[i],
                        lim.q_max[i]
                    ),
                ));
            }
        }
        for i in 0..DOF {
            let acc = (task[i] - prev[i]) / dt;
            if !(acc.abs() <= lim.ddq_max[i] * slack) {
                return Err(Violation::new(
                    FrankaError::CartesianMotionGeneratorJointVelocityDiscontinuity,
                    format!(
                        "following the command needs ddq{} = {:.2} rad/s² (limit {})",
                        i + 1,
                        acc,
                        lim.ddq_max[i]
                    ),
                ));
            }
        }
        let acc = (task - prev) / dt;
        for i in 0..DOF {
            let jerk = (acc[i] - prev_acc[i]) / dt;
            if !(jerk.abs() <= lim.dddq_max[i] * slack) {
                return Err(Violation::new(
                    FrankaError::CartesianMotionGeneratorJointAccelerationDiscontinuity,
                    format!(
                        "following the command needs dddq{} = {:.0} rad/s³ (limit {})",
                        i + 1,
                        jerk,
                        lim.dddq_max[i]
                    ),
                ));
            }
        }
        Ok(acc)
    }

    /// Per-joint velocity bounds: the velocity limit, and the speed from which the joint can
    /// still brake to rest at its range end with its acceleration limit.
    fn velocity_bounds(&self, slack: f64) -> ([f64; DOF], [f64; DOF]) {
        let lim = &self.cfg.joint_limits;
        let mut lo = [0.0; DOF];
        let mut hi = [0.0; DOF];
        for i in 0..DOF {
            let up = (2.0 * lim.ddq_max[i] * (lim.q_max[i] - self.q[i]).max(0.0)).sqrt();
            let down = (2.0 * lim.ddq_max[i] * (self.q[i] - lim.q_min[i]).max(0.0)).sqrt();
            hi[i] = up.min(lim.dq_max[i]) * slack;
            lo[i] = -down.min(lim.dq_max[i]) * slack;
        }
        (lo, hi)
    }

    fn integrate(&mut self, dq_new: Vec7, dt: f64) {
        let lim = &self.cfg.joint_limits;
        self.ddq = (dq_new - self.dq) / dt;
        self.dq = dq_new;
        self.q += self.dq * dt;
        for i in 0..DOF {
            // The braking envelope keeps joints inside; this only removes the last rounding.
            self.q[i] = self.q[i].clamp(lim.q_min[i], lim.q_max[i]);
        }
    }

    /// After `silent` s without a command (half a step of slack for clock rounding), the
    /// watchdog begins the stop and runs its first tick: `true` when it did.
    fn watchdog_stopped(&mut self, silent: f64, dt: f64, what: &str) -> bool {
        if silent <= self.cfg.watchdog_timeout + 0.5 * dt {
            return false;
        }
        tracing::info!("no {what} for {:.1} ms: stopping", silent * 1e3);
        self.begin_stop(StopCause::Watchdog);
        self.step_stop(dt);
        true
    }

    fn step_joint(&mut self, fresh: bool, dt: f64) {
        let Mode::Joint {
            mut target,
            v,
            mut silent,
        } = self.mode
        else {
            return;
        };
        if !fresh {
            silent += dt;
            if self.watchdog_stopped(silent, dt, "joint command") {
                return;
            }
            target += v * dt;
        }
        let dq = (target - self.q) / dt;
        self.integrate(dq, dt);
        self.track = (0.0, 0.0);
        self.mode = Mode::Joint { target, v, silent };
    }

    fn step_joint_motion(&mut self, dt: f64) {
        let Mode::JointMotion {
            start,
            goal,
            duration,
            t,
        } = self.mode
        else {
            return;
        };
        let t = t + dt;
        let (s, _) = quintic(t / duration);
        let q = start + (goal - start) * s;
        let dq = (q - self.q) / dt;
        self.integrate(dq, dt);
        self.track = (0.0, 0.0);
        if t >= duration - 0.5 * dt {
            self.q = goal;
            self.mode = Mode::Idle;
            self.cart.reset();
            self.joint.reset();
        } else {
            self.mode = Mode::JointMotion {
                start,
                goal,
                duration,
                t,
            };
        }
    }

    /// One period of the per-joint jerk-limited stop.
    fn step_stop(&mut self, dt: f64) {
        let lim = self.cfg.joint_limits;
        let frac = self.cfg.stop_limit_fraction;
        let mut dq = self.dq;
        let mut ddq = self.ddq;
        for i in 0..DOF {
            let (a_max, j_max) = (lim.ddq_max[i] * frac, lim.dddq_max[i] * frac);
            let (v, a) = stop_joint(dq[i], ddq[i], a_max, j_max, dt);
            dq[i] = v;
            ddq[i] = a;
        }
        self.dq = dq;
        self.ddq = ddq;
        self.q += dq * dt;
        for i in 0..DOF {
            self.q[i] = self.q[i].clamp(lim.q_min[i], lim.q_max[i]);
        }
        self.track = (0.0, 0.0);
        if dq.iter().all(|v| *v == 0.0) && ddq.iter().all(|a| *a == 0.0) {
            self.mode = Mode::Idle;
            self.null_vel = Vec7::zeros();
        }
    }
}

impl ArmBackend for SimArm {
    fn snapshot(&self) -> ArmSnapshot {
        SimArm::snapshot(self)
    }
    fn command_pose(&mut self, pose: &[f64; 8], dt: f64) -> Result<(), ArmError> {
        SimArm::command_pose(self, pose, dt)
    }
    fn command_joints(&mut self, q: &[f64; DOF], dt: f64) -> Result<(), ArmError> {
        SimArm::command_joints(self, q, dt)
    }
    fn move_to_joints(
        &mut self,
        goal: &[f64; DOF],
        speed_factor: Option<f64>,
    ) -> Result<f64, ArmError> {
        SimArm::move_to_joints(self, goal, speed_factor)
    }
    fn stop(&mut self) {
        SimArm::stop(self)
    }
    fn reset_error(&mut self) -> Option<Violation> {
        SimArm::reset_error(self)
    }
    fn step(&mut self) {
        SimArm::step(self)
    }
}

fn clamp_norm(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = v.norm();
    if n > max { v * (max / n) } else { v }
}

/// Speed lost while ramping a braking acceleration `a ≤ 0` back to zero in steps of `jd`.
fn ramp_loss(a: f64, jd: f64, dt: f64) -> f64 {
    if a >= 0.0 {
        return 0.0;
    }
    let m = (-a / jd).floor();
    dt * (m * (-a) - jd * m * (m + 1.0) / 2.0)
}

/// One period of a jerk-limited deceleration of one joint from `(v, a)` to rest. Each period
/// takes the strongest braking acceleration within one jerk step of the last that still lets
/// the acceleration ramp back to zero before the velocity does (time-optimal in discrete
/// time); the final period lands on `v = 0` with `|a| ≤ j_max Δt`. Returns the new `(v, a)`.
/// Only a state that is already infeasible (almost at rest with a large acceleration) ends
/// with a larger jerk step.
pub fn stop_joint(v: f64, a: f64, a_max: f64, j_max: f64, dt: f64) -> (f64, f64) {
    // Mirror so that the joint moves in +v (or is at rest with a braking acceleration).
    let sign = if v > 0.0 || (v == 0.0 && a < 0.0) {
        1.0
    } else {
        -1.0
    };
    let (v, a) = (v * sign, a * sign);
    let jd = j_max * dt;
    let a_fin = -v / dt;
    if (a_fin - a).abs() <= jd && a_fin.abs() <= jd {
        return (0.0, a_fin * sign);
    }
    let lo = (a - jd).max(-a_max);
    let hi = (a + jd).min(a_max);
    let feasible = |x: f64| v + x * dt - ramp_loss(x, jd, dt) >= 0.0;
    let mut a_next = if feasible(lo) {
        lo
    } else if !feasible(hi.min(0.0)) {
        hi.min(0.0)
    } else {
        let (mut l, mut h) = (lo, hi.min(0.0));
        for _ in 0..40 {
            let m = 0.5 * (l + h);
            if feasible(m) { h = m } else { l = m }
        }
        h
    };
    let mut v_next = v + a_next * dt;
    if v_next < 0.0 {
        a_next = -v / dt;
        v_next = 0.0;
    }
    (v_next * sign, a_next * sign)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stop_profile_respects_limits_from_any_feasible_state() {
        let (a_max, j_max, dt) = (7.5, 3750.0, 1e-3);
        for v0 in [-2.0, -0.5, -0.01, 0.01, 0.1, 0.3, 1.0, 2.17] {
            for a0 in [-7.0, -2.0, 0.0, 2.0, 7.0] {
                let (mut v, mut a) = (v0, a0);
                let mut steps = 0;
                while !(v == 0.0 && a == 0.0) {
                    let (v2, a2) = stop_joint(v, a, a_max, j_max, dt);
                    // Velocity changes by exactly the new acceleration (explicit integration).
                    assert!((v2 - v - a2 * dt).abs() < 1e-12 || v2 == 0.0);
                    assert!(a2.abs() <= a_max + 1e-9, "a {a2}");
                    assert!(
                        (a2 - a).abs() <= j_max * dt * (1.0 + 1e-9),
                        "jerk from ({v0}, {a0})"
                    );
                    (v, a) = (v2, a2);
                    steps += 1;
                    assert!(steps < 2000, "no rest from ({v0}, {a0})");
                }
                // Time-optimal order of magnitude: v/a_max + a_max/j_max + initial ramp.
                let bound = (v0.abs() / a_max + a_max / j_max + 2.0 * a0.abs() / j_max) / dt + 5.0;
                assert!(
                    (steps as f64) < bound,
                    "({v0}, {a0}): {steps} steps > {bound}"
                );
            }
        }
    }

    #[test]
    fn quintic_duration_meets_the_binding_limit() {
        let l = PANDA_JOINT_LIMITS;
        let mut d = Vec7::zeros();
        d[0] = 1.0;
        let t = joint_motion_duration(&d, &l, 1.0);
        // Velocity binds for 1 rad on joint 1: 1.875 / 2.175 s, rounded up to a tick.
        assert!(
            (t - (1.875_f64 / 2.175 / 1e-3).ceil() * 1e-3).abs() < 1e-12,
            "{t}"
        );
        assert_eq!(joint_motion_duration(&Vec7::zeros(), &l, 1.0), 0.0);
    }
}
