//! The payload types. Field order is part of the protocol (postcard has no field names): add
//! fields only with a new [`Payload::VERSION`].
//!
//! Units: metres, radians, seconds. Twists are `[ωx ωy ωz vx vy vz]` (rad/s, m/s) in **body
//! coordinates** of the pose they accompany, `v` being the velocity of the frame origin (the
//! tracked point / TCP) expressed in the body axes: exactly what `dqdmp_dmp::filter` produces,
//! and frame-independent in norm (`|v|` is the TCP speed).
//! Wall-clock stamps (`*_ns`) are UNIX nanoseconds (`CLOCK_REALTIME`), so two processes on one
//! host can subtract them; `0` means unknown.

use crate::codec::{
    MAX_UPLOAD_LEN, Payload, ValidationError, bounded, finite, finite_all, ident, name,
    non_negative, positive, text, udq_wire, udq_wire_opt,
};
use dqdmp_dq::{Twist, Udq};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Number of joints of a Franka Panda arm.
pub const JOINTS: usize = 7;

/// One mocap observation of one body (key `<root>/mocap/<body>/pose`).
///
/// A frame where the body was not tracked is still published, with `pose: None`: gaps are
/// reported, not invented, and a consumer can tell "lost" from "silent".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseSample {
    /// Per-body counter, +1 per published sample (gaps included), so losses are visible.
    pub sequence: u64,
    /// Time of the observation in the source's clock (QTM timestamp, file time), seconds.
    pub source_time: f64,
    /// Wall clock when the sample was published, UNIX ns.
    pub publish_time_ns: u64,
    /// Frame the pose is expressed in (`mocap` before, `world` after the configured transform).
    pub frame: String,
    /// The body's pose, or `None` when the source lost it in this frame.
    #[serde(with = "udq_wire_opt")]
    pub pose: Option<Udq>,
    /// Tracking quality: the mocap fit residual in metres, when the source reports one.
    pub residual: Option<f64>,
}

impl Payload for PoseSample {
    const NAME: &'static str = "Pose";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        finite("source_time", self.source_time)?;
        name("frame", &self.frame)?;
        if let Some(r) = self.residual {
            non_negative("residual", r)?;
        }
        Ok(())
    }
}

/// What the filter's output currently does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SetPointStatus {
    /// No input has arrived yet; the set-point is the configured initial pose, at rest.
    Waiting,
    /// Following fresh input.
    Tracking,
    /// Input is stale (no sample within the timeout, or the body is lost): converging to and
    /// holding the last target, velocity decaying smoothly to zero.
    Holding,
}

/// Which input sample a set-point reflects, for latency tracing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SourceRef {
    /// The newest mocap sample's `sequence`.
    pub sequence: u64,
    /// Its `publish_time_ns`.
    pub publish_time_ns: u64,
    /// When the filter received it, UNIX ns.
    pub receive_time_ns: u64,
}

/// One 1 kHz output of the online filter for one arm (key `<root>/teleop/<arm>/setpoint`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetPoint {
    /// Per-arm counter, +1 per tick.
    pub sequence: u64,
    /// Controller time of this tick, seconds since the filter started (`sequence / rate`).
    pub time: f64,
    /// Wall clock when the set-point was published, UNIX ns.
    pub publish_time_ns: u64,
    /// Frame of `pose` and the twists.
    pub frame: String,
    /// Filtered pose.
    #[serde(with = "udq_wire")]
    pub pose: Udq,
    /// Velocity twist `[ω v]`.
    pub velocity: [f64; 6],
    /// Acceleration twist `[ω̇ v̇]`.
    pub acceleration: [f64; 6],
    /// Tracking, holding or waiting.
    pub status: SetPointStatus,
    /// The newest input absorbed, if any.
    pub source: Option<SourceRef>,
}

impl SetPoint {
    /// [`SetPoint::velocity`] as a [`Twist`].
    pub fn velocity_twist(&self) -> Twist {
        Twist::from_array(self.velocity)
    }

    /// [`SetPoint::acceleration`] as a [`Twist`].
    pub fn acceleration_twist(&self) -> Twist {
        Twist::from_array(self.acceleration)
    }
}

impl Payload for SetPoint {
    const NAME: &'static str = "SetPoint";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        non_negative("time", self.time)?;
        name("frame", &self.frame)?;
        finite_all("velocity", &self.velocity)?;
        finite_all("acceleration", &self.acceleration)
    }
}

/// The secret of one arm lease: 128 random bits the arm draws from the operating system's
/// generator when it grants the lease ([`ArmControlReply::Leased`]). Every [`ArmCommand`] and
/// [`StopRequest`] of the lease carries it; the arm never publishes it (its state shows only
/// the holder's non-secret label, [`ArmState::owner`]).
///
/// `Debug` prints no bytes, so a token cannot end up in a log, and `==` compares in constant
/// time, so a timing probe learns nothing about how much of a guess matched.
#[derive(Clone, Copy, Serialize, Deserialize)]
pub struct LeaseToken([u8; LeaseToken::LEN]);

impl LeaseToken {
    /// Token length in bytes (128 bits).
    pub const LEN: usize = 16;

    /// A token from its bytes (the arm draws them at random; clients only echo them).
    pub const fn from_bytes(bytes: [u8; Self::LEN]) -> Self {
        Self(bytes)
    }

    /// Constant-time comparison: every byte is looked at whatever the first difference.
    pub fn ct_eq(&self, other: &Self) -> bool {
        let mut diff = 0u8;
        for (a, b) in self.0.iter().zip(other.0.iter()) {
            diff |= std::hint::black_box(a ^ b);
        }
        std::hint::black_box(diff) == 0
    }
}

impl PartialEq for LeaseToken {
    fn eq(&self, other: &Self) -> bool {
        self.ct_eq(other)
    }
}

impl Eq for LeaseToken {}

impl std::fmt::Debug for LeaseToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LeaseToken(<secret>)")
    }
}

/// Request payload of `<root>/arm/<arm>/control/lease`: take the arm's command lease.
///
/// Granted (reply [`ArmControlReply::Leased`]) when nobody holds the lease, or when `renew` is
/// the token of the lease still held, which then stays the same (a client that keeps a long
/// stream, such as teleoperation, renews to learn whether its lease is still alive). Refused
/// with `arm_leased` while another lease is held, and with `arm_stopped` for a lease its holder
/// stopped less than the lease timeout ago (its commands may still be in flight).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LeaseRequest {
    /// Non-secret label of the holder, shown in [`ArmState::owner`] (e.g. `teleop/filter.host1`,
    /// `skill/exec-17`): 1..=128 printable ASCII characters.
    pub owner: String,
    /// The token of a lease this client holds, to renew it instead of taking a new one.
    pub renew: Option<LeaseToken>,
}

impl Payload for LeaseRequest {
    const NAME: &'static str = "LeaseRequest";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        ident("owner", &self.owner)
    }
}

/// A granted lease (in [`ArmControlReply::Leased`]).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LeaseGrant {
    /// The holder's label, as the arm's states will show it.
    pub owner: String,
    /// The secret the lease's commands and stop carry.
    pub token: LeaseToken,
    /// The lease ends after this much silence of its holder [ms].
    pub timeout_ms: u64,
}

/// A Cartesian pose command for one arm, streamed at the controller rate
/// (key `<root>/arm/<arm>/command`).
///
/// The arm accepts commands of one lease at a time: `token` is the secret of a lease taken
/// with `<root>/arm/<arm>/control/lease` ([`LeaseRequest`]). A command with another token is
/// refused and changes nothing but the arm's refusal counters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmCommand {
    /// The lease's secret ([`LeaseGrant::token`]).
    pub token: LeaseToken,
    /// Per-lease counter, +1 per command: the control tick the command is for.
    pub sequence: u64,
    /// Sender's wall clock, UNIX ns.
    pub time_ns: u64,
    /// Target TCP pose, in the frame of [`ArmState::pose`] (the robot world frame).
    #[serde(with = "udq_wire")]
    pub pose: Udq,
    /// Optional feed-forward velocity twist `[ω v]` of the target.
    pub velocity: Option<[f64; 6]>,
}

impl ArmCommand {
    /// The token of an encoded command whose body did not decode or validate (its token is the
    /// first field, so it is readable whenever the version and the first 16 bytes are there):
    /// lets the arm tell the lease holder's own broken command from a stranger's packet.
    pub fn token_of(bytes: &[u8]) -> Option<LeaseToken> {
        let (&version, body) = bytes.split_first()?;
        let token: [u8; LeaseToken::LEN] = body.get(..LeaseToken::LEN)?.try_into().ok()?;
        (version == <Self as Payload>::VERSION).then_some(LeaseToken::from_bytes(token))
    }

    /// The sequence of an encoded command whose body did not decode or validate (the varint
    /// after the token), like [`ArmCommand::token_of`]: lets the arm put the lease holder's
    /// broken command on the tick it was meant for.
    pub fn sequence_of(bytes: &[u8]) -> Option<u64> {
        Self::token_of(bytes)?;
        let mut value: u64 = 0;
        for (i, b) in bytes
            .get(1 + LeaseToken::LEN..)?
            .iter()
            .take(10)
            .enumerate()
        {
            value |= u64::from(b & 0x7f).checked_shl(7 * i as u32)?;
            if b & 0x80 == 0 {
                return Some(value);
            }
        }
        None
    }
}

impl Payload for ArmCommand {
    const NAME: &'static str = "ArmCommand";
    // 2: the lease token replaces the owner string.
    const VERSION: u8 = 2;
    fn validate(&self) -> Result<(), ValidationError> {
        if let Some(v) = &self.velocity {
            finite_all("velocity", v)?;
        }
        Ok(())
    }
}

/// What an arm is doing. Postcard encodes the variant index; self-describing formats (the
/// HTTP JSON, the CLI's JSON) the snake_case name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum ArmStatus {
    /// Holding still, no owner.
    Idle,
    /// Following an owner's command stream.
    Following,
    /// The owner went silent: decelerating within the limits, then holding.
    Stopping,
    /// Executing a joint-space move requested through the control queryable.
    MovingJoints,
    /// Stopped on a latched error (see [`ArmState::error`]) until reset.
    Error,
}

/// The state of one arm (key `<root>/arm/<arm>/state`; also the reply of
/// `<root>/arm/<arm>/control/state`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmState {
    /// Per-arm counter, +1 per published state.
    pub sequence: u64,
    /// Wall clock of the state, UNIX ns.
    pub time_ns: u64,
    /// Measured TCP pose in the robot world frame.
    #[serde(with = "udq_wire")]
    pub pose: Udq,
    /// Joint positions, rad.
    pub q: [f64; JOINTS],
    /// Joint velocities, rad/s.
    pub dq: [f64; JOINTS],
    /// Distance between the commanded and the measured TCP position, m.
    pub tracking_error_m: f64,
    /// Angle between the commanded and the measured TCP orientation, rad.
    pub tracking_error_rad: f64,
    /// Current activity.
    pub status: ArmStatus,
    /// The latched error, named as libfranka names it
    /// (e.g. `cartesian_motion_generator_velocity_limits_violation`); `None` when clear.
    pub error: Option<String>,
    /// The [`ArmCommand::sequence`] of the command whose tick latched [`ArmState::error`]
    /// (executed or, for a missing command, bridged at that sequence); `None` when clear or
    /// when no command latched it.
    pub error_sequence: Option<u64>,
    /// The label of the current lease holder ([`LeaseRequest::owner`]), if any; never its
    /// token.
    pub owner: Option<String>,
    /// Commands refused since start (wrong or no lease, stale, invalid, while in error).
    pub refused_commands: u64,
    /// The owner's command sequence this control tick stands at (executed, or bridged when
    /// its command was missing); `None` when no command stream runs. Lets a sender align what
    /// the arm did with what it sent, whatever the transport and buffering delay.
    pub stream_sequence: Option<u64>,
    /// Timing of the current (or last) command stream as the arm saw it.
    pub stream: Option<StreamStats>,
}

/// How a command stream reached the arm (`ArmState::stream`), counted from the stream's first
/// command: the arm executes each command on the control tick its sequence names, after a
/// short jitter buffer, so these show how much of the sender's jitter the buffer absorbed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StreamStats {
    /// Commands accepted into the buffer.
    pub received: u64,
    /// Commands executed on their own tick.
    pub executed: u64,
    /// Ticks whose command was missing while later ones came (lost or late), bridged by
    /// extrapolation. The silence after the last command is not counted.
    pub bridged_ticks: u64,
    /// Longest run of consecutive bridged ticks.
    pub max_bridged_run: u64,
    /// Commands that arrived after their tick had passed (dropped).
    pub late: u64,
    /// Largest interval between two consecutive arrivals, ms (1 for an even 1 kHz stream).
    pub max_arrival_gap_ms: f64,
    /// Smallest time by which a command arrived before its tick, ms (negative: late); after the
    /// first second of the stream once it is that long (a sender streaming ahead starts with a
    /// burst whose margins are small by construction).
    pub min_margin_ms: f64,
    /// Fraction of the last 100 ticks that executed their own command (libfranka's
    /// `control_command_success_rate`; ticks before the stream count as served).
    pub success_rate: f64,
    /// Lowest `success_rate` of the stream.
    pub min_success_rate: f64,
}

impl Payload for ArmState {
    const NAME: &'static str = "ArmState";
    // 2: `stream_sequence` and `stream`. 3: `error_sequence`.
    const VERSION: u8 = 3;
    fn validate(&self) -> Result<(), ValidationError> {
        if let Some(st) = &self.stream {
            finite("stream.max_arrival_gap_ms", st.max_arrival_gap_ms)?;
            finite("stream.min_margin_ms", st.min_margin_ms)?;
            finite("stream.success_rate", st.success_rate)?;
            finite("stream.min_success_rate", st.min_success_rate)?;
        }
        finite_all("q", &self.q)?;
        finite_all("dq", &self.dq)?;
        non_negative("tracking_error_m", self.tracking_error_m)?;
        non_negative("tracking_error_rad", self.tracking_error_rad)?;
        if let Some(e) = &self.error {
            ident("error", e)?;
        }
        if let Some(o) = &self.owner {
            ident("owner", o)?;
        }
        Ok(())
    }
}

/// Request payload of `<root>/arm/<arm>/control/move_to_joints`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MoveToJoints {
    /// Target joint positions, rad.
    pub q: [f64; JOINTS],
    /// Fraction of the joint velocity limits to use, in (0, 1].
    pub speed_scale: f64,
}

impl Payload for MoveToJoints {
    const NAME: &'static str = "MoveToJoints";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        finite_all("q", &self.q)?;
        positive("speed_scale", self.speed_scale)?;
        if self.speed_scale > 1.0 {
            return Err(ValidationError::Invalid {
                field: "speed_scale",
                reason: format!("{} > 1", self.speed_scale),
            });
        }
        Ok(())
    }
}

/// Request payload of `<root>/arm/<arm>/control/stop` and `.../control/release`: the lease
/// whose stream ends. Only the lease holder may stop or release it (any other token is refused
/// with `arm_leased`), so a stale or foreign client cannot cut a running stream short.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StopRequest {
    /// The lease's secret ([`LeaseGrant::token`]).
    pub token: LeaseToken,
}

impl Payload for StopRequest {
    const NAME: &'static str = "StopRequest";
    // 2: the lease token replaces the owner string.
    const VERSION: u8 = 2;
    fn validate(&self) -> Result<(), ValidationError> {
        Ok(())
    }
}

/// Request payload of `<root>/arm/<arm>/control/brake`: the lease holder's commands from
/// `from_sequence` on are replaced by the ones it sends next. Refused with `too_late` when the
/// arm's stream has already run that sequence (the reply names the position), so a sender
/// never believes a command replaced that the arm executed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BrakeRequest {
    /// The lease's secret ([`LeaseGrant::token`]).
    pub token: LeaseToken,
    /// First sequence whose command is replaced.
    pub from_sequence: u64,
}

impl Payload for BrakeRequest {
    const NAME: &'static str = "BrakeRequest";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        Ok(())
    }
}

/// Successful reply of the arm control queryable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ArmControlReply {
    /// Reply to `state`.
    State(Box<ArmState>),
    /// Reply to `reset`, `move_to_joints`, `stop`, `release` and `brake`: accepted (a move or a stop is
    /// then in progress).
    Accepted {
        /// Human-readable detail.
        message: String,
    },
    /// Reply to `lease`: the lease is the caller's.
    Leased(LeaseGrant),
    /// Reply to `info`: how the arm is mounted and configured.
    Info(ArmInfo),
}

/// What a client needs to know about an arm before it streams to it (reply of
/// `<root>/arm/<arm>/control/info`, [`ArmControlReply::Info`]): its mounting, its start
/// configuration and the timing rules of its command stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmInfo {
    /// `world_T_base`: the arm's base in the robot world frame (the frame of
    /// [`ArmState::pose`] and [`ArmCommand::pose`]).
    #[serde(with = "udq_wire")]
    pub base_pose: Udq,
    /// `F_T_EE`: the end effector (TCP) on the flange, whose pose the states report.
    #[serde(with = "udq_wire")]
    pub flange_t_ee: Udq,
    /// The joint configuration the arm starts in, rad.
    pub initial_q: [f64; JOINTS],
    /// A lease ends after this much silence of its holder, ms.
    pub lease_timeout_ms: u64,
    /// Delay between the arrival of a stream's first command and its execution, ms.
    pub jitter_buffer_ms: u64,
    /// How far ahead of its tick a command may arrive, ms.
    pub max_lead_ms: u64,
    /// The rate of the published states, Hz.
    pub state_rate_hz: f64,
}

impl Payload for ArmControlReply {
    const NAME: &'static str = "ArmControlReply";
    // 2: embeds ArmState 2. 3: `Leased`. 4: embeds ArmState 3; `Info`.
    const VERSION: u8 = 4;
    fn validate(&self) -> Result<(), ValidationError> {
        match self {
            Self::State(s) => s.validate(),
            Self::Accepted { message } => text("message", message),
            Self::Leased(g) => ident("owner", &g.owner),
            Self::Info(i) => {
                finite_all("initial_q", &i.initial_q)?;
                positive("state_rate_hz", i.state_rate_hz)
            }
        }
    }
}

/// Error reply (`query.reply_err`) of any dqdmp queryable.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorReply {
    /// Stable machine-readable code, e.g. `not_found`, `invalid_request`, `arm_leased`.
    pub code: String,
    /// Human-readable explanation.
    pub message: String,
}

impl Payload for ErrorReply {
    const NAME: &'static str = "Error";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        ident("code", &self.code)?;
        text("message", &self.message)
    }
}

/// How a skill is learned. Postcard encodes the variant index; JSON the lowercase name (the
/// capitalised names of skills stored before are still read).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum LearnMethod {
    /// Coupled DQ-DMP: one 6-DoF screw-twist system per arm.
    #[serde(alias = "Coupled")]
    Coupled,
    /// Conventional decoupled DMP: position DMP + quaternion log-map DMP.
    #[serde(alias = "Decoupled")]
    Decoupled,
}

/// Training error of one arm of a learned skill.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TrainingError {
    /// Arm name.
    pub arm: String,
    /// RMS position error of the reproduction against the demonstration, m.
    pub position_rms_m: f64,
    /// Largest position error, m.
    pub position_max_m: f64,
    /// RMS orientation error, rad.
    pub rotation_rms_rad: f64,
    /// Largest orientation error, rad.
    pub rotation_max_rad: f64,
}

/// A stored skill, without its weights (reply of `<root>/skills/<name>[/version/<n>]` and of
/// `<root>/skills/<name>/learn`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[cfg_attr(feature = "openapi", schema(as = Skill))]
pub struct SkillSummary {
    /// Skill name.
    pub name: String,
    /// Version, starting at 1.
    pub version: u32,
    /// Learning method.
    pub method: LearnMethod,
    /// Arms the skill moves, e.g. `["left", "right"]`.
    pub arms: Vec<String>,
    /// Number of Gaussian basis functions.
    pub basis: u32,
    /// Stiffness K of the transformation system.
    pub k: f64,
    /// Canonical system decay α_s.
    pub alpha_s: f64,
    /// Duration of the demonstration (τ = 1), s.
    pub duration_s: f64,
    /// Id of the demonstration it was learned from.
    pub demonstration: String,
    /// Creation time, UNIX ms.
    pub created_unix_ms: u64,
    /// Per-arm training errors.
    pub training_errors: Vec<TrainingError>,
}

impl Payload for SkillSummary {
    const NAME: &'static str = "SkillSummary";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        name("name", &self.name)?;
        for a in &self.arms {
            name("arms", a)?;
        }
        positive("k", self.k)?;
        positive("alpha_s", self.alpha_s)?;
        non_negative("duration_s", self.duration_s)?;
        ident("demonstration", &self.demonstration)?;
        for e in &self.training_errors {
            name("training_errors.arm", &e.arm)?;
            non_negative("training_errors.position_rms_m", e.position_rms_m)?;
            non_negative("training_errors.position_max_m", e.position_max_m)?;
            non_negative("training_errors.rotation_rms_rad", e.rotation_rms_rad)?;
            non_negative("training_errors.rotation_max_rad", e.rotation_max_rad)?;
        }
        Ok(())
    }
}

/// Request payload of `<root>/skills/<name>/learn`. `None` parameters take the service defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnRequest {
    /// Id of a stored demonstration.
    pub demonstration: String,
    /// Learning method.
    pub method: LearnMethod,
    /// Number of basis functions.
    pub basis: Option<u32>,
    /// Stiffness K.
    pub k: Option<f64>,
    /// Canonical decay α_s.
    pub alpha_s: Option<f64>,
}

impl Payload for LearnRequest {
    const NAME: &'static str = "LearnRequest";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        ident("demonstration", &self.demonstration)?;
        if let Some(k) = self.k {
            positive("k", k)?;
        }
        if let Some(a) = self.alpha_s {
            positive("alpha_s", a)?;
        }
        Ok(())
    }
}

/// Time scaling of an execution.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Tau {
    /// The demonstration's own timing (τ = 1).
    Default,
    /// The smallest τ ≥ 1 whose rollout passes the arm limits.
    Auto,
    /// An explicit τ (> 0; > 1 is slower).
    Value(f64),
}

/// Where an execution starts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Start {
    /// Each arm starts where it currently is.
    Current,
    /// The whole skill is moved by a rigid transform (moveStart: relative arm pose kept).
    Transform(#[serde(with = "udq_wire")] Udq),
}

/// A goal override for one arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmGoal {
    /// Arm name.
    pub arm: String,
    /// New goal pose.
    #[serde(with = "udq_wire")]
    pub pose: Udq,
}

/// Closed-loop options of an execution, on the measured arm states: both terms off (`None`)
/// by default. Gains are finite and ≥ 0.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ExecuteFeedback {
    /// Phase stopping gain α_e (1/m²): the plan slows while the arms trail their commands.
    pub phase_stop: Option<f64>,
    /// Relative-pose coupling gain k_c (1/s), two-arm skills only: both arms correct the
    /// relative pose between them towards the skill's.
    pub relative: Option<f64>,
}

impl ExecuteFeedback {
    /// Whether any term is on.
    pub fn is_on(&self) -> bool {
        self.phase_stop.is_some() || self.relative.is_some()
    }
}

/// Request payload of `<root>/skills/<name>/execute`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExecuteRequest {
    /// Version to execute; `None` = latest.
    pub version: Option<u32>,
    /// Time scaling.
    pub tau: Tau,
    /// Start option.
    pub start: Start,
    /// Goal overrides (empty = the demonstrated goals, moved with the start).
    pub goals: Vec<ArmGoal>,
    /// Closed-loop options (default: open loop).
    pub feedback: ExecuteFeedback,
}

impl Payload for ExecuteRequest {
    const NAME: &'static str = "ExecuteRequest";
    // 2: `feedback` appended.
    const VERSION: u8 = 2;
    fn validate(&self) -> Result<(), ValidationError> {
        if let Tau::Value(t) = self.tau {
            positive("tau", t)?;
        }
        for g in &self.goals {
            name("goals.arm", &g.arm)?;
        }
        if let Some(a) = self.feedback.phase_stop {
            non_negative("feedback.phase_stop", a)?;
        }
        if let Some(k) = self.feedback.relative {
            non_negative("feedback.relative", k)?;
        }
        Ok(())
    }
}

/// Life cycle of an execution. Postcard encodes the variant index; JSON the lowercase name,
/// [`ExecutionState::as_str`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum ExecutionState {
    /// Accepted, not yet moving.
    Pending,
    /// Moving.
    Running,
    /// Finished.
    Succeeded,
    /// Stopped by an error (see the message).
    Failed,
    /// Cancelled by a client.
    Cancelled,
}

impl ExecutionState {
    /// Every state, in life-cycle order.
    pub const ALL: [ExecutionState; 5] = [
        Self::Pending,
        Self::Running,
        Self::Succeeded,
        Self::Failed,
        Self::Cancelled,
    ];

    /// The lowercase name used in JSON and in the store.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Pending => "pending",
            Self::Running => "running",
            Self::Succeeded => "succeeded",
            Self::Failed => "failed",
            Self::Cancelled => "cancelled",
        }
    }

    /// Succeeded, failed or cancelled: nothing will change any more.
    pub fn is_final(self) -> bool {
        !matches!(self, Self::Pending | Self::Running)
    }
}

/// Status of an execution (reply of execute, `<root>/executions/<id>[/cancel]`, and published
/// on `<root>/executions/<id>` as progress).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExecutionStatus {
    /// Execution id.
    pub id: String,
    /// Skill name.
    pub skill: String,
    /// Skill version.
    pub version: u32,
    /// Life-cycle state.
    pub state: ExecutionState,
    /// Progress in [0, 1].
    pub progress: f64,
    /// Human-readable detail (error text when failed).
    pub message: String,
    /// The final report as JSON, once finished.
    pub report_json: Option<String>,
}

impl Payload for ExecutionStatus {
    const NAME: &'static str = "ExecutionStatus";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        name("id", &self.id)?;
        name("skill", &self.skill)?;
        finite("progress", self.progress)?;
        if !(0.0..=1.0).contains(&self.progress) {
            return Err(ValidationError::Invalid {
                field: "progress",
                reason: format!("{} outside [0, 1]", self.progress),
            });
        }
        text("message", &self.message)?;
        if let Some(r) = &self.report_json {
            text("report_json", r)?;
        }
        Ok(())
    }
}

/// A named counter in a health summary.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counter {
    /// Counter name, e.g. `rejected_samples`.
    pub name: String,
    /// Value since start.
    pub value: u64,
}

/// Reply of a `get` on `<root>/@health/<service>/<instance>`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HealthSummary {
    /// Service kind.
    pub service: String,
    /// Instance name.
    pub instance: String,
    /// Version of the binary (`CARGO_PKG_VERSION`).
    pub version: String,
    /// Seconds since the service started.
    pub uptime_s: f64,
    /// Counters (samples in, rejected, published, ...).
    pub counters: Vec<Counter>,
}

impl HealthSummary {
    /// The value of a counter, if present.
    pub fn counter(&self, name: &str) -> Option<u64> {
        self.counters
            .iter()
            .find(|c| c.name == name)
            .map(|c| c.value)
    }
}

impl Payload for HealthSummary {
    const NAME: &'static str = "Health";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        name("service", &self.service)?;
        name("instance", &self.instance)?;
        ident("version", &self.version)?;
        non_negative("uptime_s", self.uptime_s)?;
        for c in &self.counters {
            name("counters.name", &c.name)?;
        }
        Ok(())
    }
}

// The skills service's demonstration, recording and skill-management payloads. They double as
// the HTTP JSON bodies of the gateway (the serde field names are that API), so only bounds are
// checked here (finite numbers, lengths): the skills service makes the semantic checks
// (name syntax, formats, arm counts) itself, and a request then fails with the same error code
// whether it came over HTTP in process or over Zenoh. No `skip_serializing_if`: postcard has
// no field names, so every field is always written.

/// Errors of the skills queryables (`query.reply_err`): the `Error` fields plus the detail an
/// HTTP client gets in process, so a gateway over Zenoh answers exactly the same.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkillsError {
    /// Stable machine-readable code (`not_found`, `invalid_request`, `plan_rejected`, ...).
    pub code: String,
    /// Human-readable explanation.
    pub message: String,
    /// For `plan_rejected`: the smallest τ that passes, when one was found.
    pub min_tau: Option<f64>,
}

impl Payload for SkillsError {
    const NAME: &'static str = "SkillsError";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        ident("code", &self.code)?;
        text("message", &self.message)?;
        if let Some(t) = self.min_tau {
            positive("min_tau", t)?;
        }
        Ok(())
    }
}

/// One arm's file in a demonstration upload.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct ArmFile {
    /// `tum`, `csv` or `qtm` ([`ArmFile::FORMATS`]).
    #[cfg_attr(feature = "openapi", schema(schema_with = crate::openapi::format))]
    pub format: String,
    /// The file's text.
    pub data: String,
    /// QTM only: which body of the file to use (default: the first).
    #[serde(default)]
    pub body: Option<String>,
}

impl ArmFile {
    /// The formats a file may be in, as `format` names them (the skills service's parsers).
    pub const FORMATS: [&'static str; 3] = ["tum", "csv", "qtm"];
}

/// Most arms of one demonstration (or recording): a dual arm.
pub const MAX_DEMO_ARMS: usize = 2;

/// Longest demonstration name, in characters.
pub const MAX_DEMO_NAME_CHARS: usize = 128;

/// The characters that alone make a demonstration name blank. ASCII only, so that the
/// OpenAPI `pattern` ([`DEMO_NAME_PATTERN`]) and [`validate_demo_name`] mean the same in
/// every regular-expression dialect (their `\s` classes differ beyond ASCII).
pub const BLANK: [char; 6] = [' ', '\t', '\n', '\u{b}', '\u{c}', '\r'];

/// A demonstration name holds one character that is not [`BLANK`] (a search, unanchored).
pub const DEMO_NAME_PATTERN: &str = "[^ \\t\\n\\x0B\\f\\r]";

/// A demonstration (or recording) name: 1 to [`MAX_DEMO_NAME_CHARS`] characters, not all
/// [`BLANK`]. Unlike a [`crate::keys::validate_name`] name it is free text: it never
/// appears in a key.
pub fn validate_demo_name(name: &str) -> Result<(), ValidationError> {
    let chars = name.chars().count();
    if chars == 0 || chars > MAX_DEMO_NAME_CHARS || name.chars().all(|c| BLANK.contains(&c)) {
        return Err(ValidationError::Invalid {
            field: "name",
            reason: format!(
                "a name is 1 to {MAX_DEMO_NAME_CHARS} characters, not all blank; got {chars}"
            ),
        });
    }
    Ok(())
}

/// A demonstration's arms: 1 to [`MAX_DEMO_ARMS`] names, each once.
pub fn validate_demo_arms<'a>(
    arms: impl ExactSizeIterator<Item = &'a str>,
) -> Result<(), ValidationError> {
    let n = arms.len();
    if n == 0 || n > MAX_DEMO_ARMS {
        return Err(ValidationError::Invalid {
            field: "arms",
            reason: format!("a demonstration has 1 to {MAX_DEMO_ARMS} arms, not {n}"),
        });
    }
    let mut seen = Vec::with_capacity(n);
    for a in arms {
        name("arms", a)?;
        if seen.contains(&a) {
            return Err(ValidationError::Invalid {
                field: "arms",
                reason: format!("arm {a:?} is named twice"),
            });
        }
        seen.push(a);
    }
    Ok(())
}

/// Request payload of `<root>/demonstrations` (and the body of `POST /v1/demonstrations`):
/// one file per arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct CreateDemonstration {
    /// Name of the demonstration ([`validate_demo_name`]).
    #[cfg_attr(feature = "openapi", schema(schema_with = crate::openapi::demo_name))]
    pub name: String,
    /// One file per arm, keyed by arm name (`left`, `right`; [`validate_demo_arms`]).
    #[cfg_attr(feature = "openapi", schema(schema_with = crate::openapi::arm_files))]
    pub arms: BTreeMap<String, ArmFile>,
}

impl Payload for CreateDemonstration {
    const NAME: &'static str = "CreateDemonstration";
    const VERSION: u8 = 1;
    const MAX_LEN: usize = MAX_UPLOAD_LEN;
    fn validate(&self) -> Result<(), ValidationError> {
        // The whole encoding is bounded by MAX_LEN; the file text is the user's, checked by
        // the parsers of the service.
        Ok(())
    }
}

/// What a live recording records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum RecordingSource {
    /// The filter's 1 kHz set-points (`<root>/teleop/<arm>/setpoint`): clean, bounded velocity.
    #[default]
    Setpoint,
    /// The raw mocap poses (`<root>/mocap/<body>/pose`).
    Mocap,
}

/// An optional `u32` that JSON may also spell as a whole float (`10.0`): JSON Schema's
/// `integer`, which the OpenAPI document promises. Postcard, not human-readable, reads the
/// plain `u32` it always wrote.
pub fn whole_u32<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<u32>, D::Error> {
    use serde::de::Error;
    if !d.is_human_readable() {
        return Option::<u32>::deserialize(d);
    }
    match Option::<f64>::deserialize(d)? {
        None => Ok(None),
        Some(x) if x.fract() == 0.0 && (0.0..=f64::from(u32::MAX)).contains(&x) => {
            // Whole and in range: exact.
            Ok(Some(x as u32))
        }
        Some(x) => Err(D::Error::custom(format!(
            "{x} is not a whole number from 0 to {}",
            u32::MAX
        ))),
    }
}

/// Request payload of `<root>/recordings` (and the body of `POST /v1/recordings`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct StartRecording {
    /// Name of the demonstration it becomes ([`validate_demo_name`]).
    #[cfg_attr(feature = "openapi", schema(schema_with = crate::openapi::demo_name))]
    pub name: String,
    /// Arms to record, default `["left", "right"]` ([`validate_demo_arms`]).
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(schema_with = crate::openapi::arm_list))]
    pub arms: Option<Vec<String>>,
    /// For `mocap`: the body recorded as each arm, e.g. `{"left": "wrist_l"}`; default: each
    /// arm of `arms` records the body of its own name.
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(schema_with = crate::openapi::bodies))]
    pub bodies: Option<BTreeMap<String, String>>,
    /// What to record.
    #[serde(default)]
    pub source: RecordingSource,
    /// Keep every n-th sample (default 1); 1 kHz set-points are usually decimated to 10.
    #[serde(default, deserialize_with = "whole_u32")]
    #[cfg_attr(feature = "openapi", schema(maximum = 4294967295_u32))]
    pub decimate: Option<u32>,
}

impl Payload for StartRecording {
    const NAME: &'static str = "StartRecording";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        Ok(())
    }
}

/// A live recording (reply of `<root>/recordings`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[cfg_attr(feature = "openapi", schema(as = Recording))]
pub struct RecordingInfo {
    /// Id (`rec-<n>`).
    pub id: String,
    /// Name of the demonstration it becomes.
    pub name: String,
    /// `recording` or `stopped`.
    pub state: String,
    /// What it records.
    pub source: RecordingSource,
    /// Samples so far, per arm.
    pub samples: BTreeMap<String, usize>,
}

impl Payload for RecordingInfo {
    const NAME: &'static str = "RecordingInfo";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        name("id", &self.id)?;
        bounded("name", &self.name)?;
        ident("state", &self.state)
    }
}

/// Where a demonstration came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum DemoSource {
    /// Uploaded as a file (TUM, CSV, QTM).
    Upload,
    /// Recorded live from the Zenoh streams.
    Recording,
    /// Generated (the demo's synthetic foam-in-the-box motion).
    Synthetic,
}

/// What is known about one arm of a stored demonstration, without its samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct DemoArmInfo {
    /// Arm name.
    pub arm: String,
    /// Origin format.
    pub format: String,
    /// Number of samples.
    pub samples: usize,
    /// Last minus first sample time, s.
    pub duration_s: f64,
    /// Median sample rate, Hz (0 for fewer than 2 samples).
    pub rate_hz: f64,
}

/// A stored demonstration's metadata (reply of `<root>/demonstrations[/<id>]` and of
/// `<root>/recordings/<id>/stop`; the JSON of `GET /v1/demonstrations/{id}`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[cfg_attr(feature = "openapi", schema(as = Demonstration))]
pub struct DemonstrationInfo {
    /// Id (`demo-<n>`).
    pub id: String,
    /// Name given at creation.
    pub name: String,
    /// Creation time, UNIX ms.
    pub created_unix_ms: u64,
    /// Where it came from.
    pub source: DemoSource,
    /// Per-arm metadata, in arm-name order.
    pub arms: Vec<DemoArmInfo>,
}

impl Payload for DemonstrationInfo {
    const NAME: &'static str = "DemonstrationInfo";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        name("id", &self.id)?;
        bounded("name", &self.name)?;
        for a in &self.arms {
            bounded("arms.arm", &a.arm)?;
            bounded("arms.format", &a.format)?;
            finite("arms.duration_s", a.duration_s)?;
            finite("arms.rate_hz", a.rate_hz)?;
        }
        Ok(())
    }
}

/// Reply of `<root>/skills/<name>/delete`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[cfg_attr(feature = "openapi", schema(as = Deleted))]
pub struct SkillDeleted {
    /// The skill name (`deleted` in JSON: the HTTP answer reads `{"deleted": name, ..}`).
    #[serde(rename = "deleted")]
    pub name: String,
    /// How many versions were deleted.
    pub versions: u64,
}

impl Payload for SkillDeleted {
    const NAME: &'static str = "SkillDeleted";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        name("name", &self.name)
    }
}

/// One arm as the skills service sees it: its latest state and how old that is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmView {
    /// Arm name.
    pub arm: String,
    /// Seconds since the last state arrived (`None`: never).
    pub age_s: Option<f64>,
    /// The state.
    pub state: Option<ArmState>,
}

/// The operator's resume of one arm's teleoperation (query `<root>/teleop/<arm>/resume`,
/// served by the filter). After the arm stopped (its watchdog after a stall, a latched error,
/// a lost lease) the filter sends that arm no command until this arrives; it then waits for
/// the arm to rest, takes its lease and re-anchors teleoperation at the arm's measured pose.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TeleopResume {
    /// Non-secret label of who resumed (logged by the filter), e.g. `gateway`, `operator/ana`:
    /// 1..=128 printable ASCII characters.
    pub operator: String,
}

impl Payload for TeleopResume {
    const NAME: &'static str = "TeleopResume";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        ident("operator", &self.operator)
    }
}

/// Reply of `<root>/teleop/<arm>/resume`: teleoperation of the arm runs (again) from `pose`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TeleopResumed {
    /// Arm name.
    pub arm: String,
    /// The lease label the filter's commands carry (as [`ArmState::owner`] shows it).
    pub owner: String,
    /// False when teleoperation was not paused: nothing changed (a running stream is never
    /// re-anchored, that would jump by the arm's tracking error).
    pub was_paused: bool,
    /// The arm's measured TCP pose (robot world frame) teleoperation is anchored at: the
    /// filter starts again at rest at the next mocap sample, and its first command is this
    /// pose.
    #[serde(with = "udq_wire")]
    pub pose: Udq,
    /// The [`ArmState::sequence`] of the state `pose` was measured in.
    pub state_sequence: u64,
    /// The last set-point published before the resume (the first command carries a later
    /// sequence); `None` when the filter had none yet.
    pub setpoint_sequence: Option<u64>,
}

impl Payload for TeleopResumed {
    const NAME: &'static str = "TeleopResumed";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        name("arm", &self.arm)?;
        ident("owner", &self.owner)
    }
}

/// Reply of `<root>/skills/@arms`: every arm the skills service drives, as it sees them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmViews {
    /// One entry per arm.
    pub arms: Vec<ArmView>,
}

impl Payload for ArmViews {
    const NAME: &'static str = "ArmViews";
    const VERSION: u8 = 1;
    fn validate(&self) -> Result<(), ValidationError> {
        for a in &self.arms {
            name("arms.arm", &a.arm)?;
            if let Some(age) = a.age_s {
                finite("arms.age_s", age)?;
            }
            if let Some(st) = &a.state {
                st.validate()?;
            }
        }
        Ok(())
    }
}

/// Reply of `<root>/skills/<name>[/version/<n>]/plot`: demonstration against learned
/// rollout, per arm, as an SVG document.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SkillPlot {
    /// The SVG text.
    pub svg: String,
}

impl Payload for SkillPlot {
    const NAME: &'static str = "SkillPlot";
    const VERSION: u8 = 1;
    // A plot of a long two-arm demonstration is a few hundred kilobytes.
    const MAX_LEN: usize = MAX_UPLOAD_LEN;
    fn validate(&self) -> Result<(), ValidationError> {
        Ok(())
    }
}

/// A rigid transform as people write it (HTTP JSON bodies, TOML config): translation in
/// metres and a unit quaternion `[w, x, y, z]`, both defaulting to the identity. Not a wire
/// payload: poses on the wire are `[f64; 8]` UDQs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[cfg_attr(feature = "openapi", schema(as = Pose))]
#[serde(deny_unknown_fields)]
pub struct RigidTransform {
    /// Metres.
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(min_items = 3, max_items = 3))]
    pub translation: [f64; 3],
    /// `[w, x, y, z]`, unit within [`RigidTransform::UNIT_TOLERANCE`] (renormalised).
    #[serde(default = "identity_wxyz")]
    #[cfg_attr(feature = "openapi", schema(min_items = 4, max_items = 4))]
    pub rotation: [f64; 4],
}

fn identity_wxyz() -> [f64; 4] {
    [1.0, 0.0, 0.0, 0.0]
}

impl Default for RigidTransform {
    fn default() -> Self {
        Self {
            translation: [0.0; 3],
            rotation: identity_wxyz(),
        }
    }
}

impl RigidTransform {
    /// How far from unit a hand-written rotation may be (a few printed digits).
    pub const UNIT_TOLERANCE: f64 = 1e-3;

    /// From a UDQ.
    pub fn from_udq(x: &Udq) -> Self {
        let t = x.translation();
        let q = x.real();
        Self {
            translation: [t.x, t.y, t.z],
            rotation: [q.w, q.i, q.j, q.k],
        }
    }

    /// As a UDQ: every number finite, the rotation unit within the tolerance.
    pub fn to_udq(&self) -> Result<Udq, dqdmp_dq::DqError> {
        Udq::try_from_pose(self.rotation, self.translation, Self::UNIT_TOLERANCE)
    }
}
