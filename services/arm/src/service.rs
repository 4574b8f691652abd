//! The arm service: the dual-arm bench on Zenoh.
//!
//! - Subscribes to `<root>/arm/<arm>/command` ([`ArmCommand`], world-frame TCP poses) for the
//!   arms `right` and `left`, and publishes `<root>/arm/<arm>/state` ([`ArmState`]) at
//!   [`ArmServiceConfig::state_rate_hz`] (default 1 kHz).
//! - **Control lease** ([`crate::lease`]): a client takes an arm's lease with the query
//!   `<root>/arm/<arm>/control/lease` ([`LeaseRequest`], a non-secret label) and gets a secret
//!   128-bit token ([`ArmControlReply::Leased`]); only commands and stops carrying that token
//!   act on the arm. States show the holder's label, never the token. The lease expires when
//!   its holder sends nothing for [`ArmServiceConfig::lease_timeout_ms`]; the next holder then
//!   starts from the current pose.
//! - The arms, their leases, the state assembly and the `stop` reply are
//!   [`dqdmp_panda::LeasedBench`], shared with the in-process arms of the skills service.
//! - **Refused input changes nothing**: a command with another or no token, a stale sequence,
//!   an undecodable packet or one for an arm in error is dropped and counted (`refused_commands`
//!   in the state, `commands_refused` and one counter per reason in the health summary, a
//!   rate-limited WARN line); it updates no sequence, refreshes no lease and latches no error.
//!   Only the holder's own command (its token readable) whose pose is not a unit dual
//!   quaternion stops the arm with `cartesian_position_motion_generator_invalid_frame`, as the
//!   FCI does for an invalid frame from the controlling client: it takes its place in the
//!   stream and latches on its own tick, with its sequence in `ArmState::error_sequence`.
//! - **Command timing**: the stream is sampled at 1 kHz: a command's `sequence` is its sample
//!   index, and the arm executes it on the control tick that index names, through a jitter
//!   buffer ([`crate::stream`], [`ArmServiceConfig::jitter_buffer_ms`]). A late or bursty
//!   sender therefore never puts two commands into one tick or leaves a jump; a sender may also
//!   stream ahead of time (up to [`ArmServiceConfig::max_lead_ms`]). A command whose sequence is
//!   not newer than the last is stale and refused. Each state carries the sequence its tick
//!   executed (`stream_sequence`) and the stream's timing statistics (`stream`).
//! - **Watchdog**: per arm ([`crate::ArmConfig::watchdog_timeout`], default 20 ms) in the
//!   simulation: the arm bridges missing commands, then stops within the joint limits and
//!   holds. A sender that streamed ahead and went silent (nothing for 20 ms) while the path
//!   it buffered still moves is stopped *along that path* once the buffer is about to become
//!   shorter than the stop needs: every arm of the same lease owner brakes from one sequence
//!   under one time scaling ([`dqdmp_panda::brake`]), so two arms holding one object keep
//!   their relative pose, then the stream ends at rest. A stall shorter than that costs
//!   nothing.
//! - **`brake`** ([`BrakeRequest`]): the holder replaces its commands from a sequence on (the
//!   arm drops the ones it buffered from there; refused with `too_late` once the stream ran
//!   it): how a skill execution stops along the path when it is cancelled. A stream that keeps losing commands aborts with
//!   `communication_constraints_violation` ([`ArmServiceConfig::min_command_success_rate`]).
//! - **Control queryable** `<root>/arm/<arm>/control/<op>`: `state` (an [`ArmState`]
//!   snapshot), `info` ([`ArmInfo`]: base pose, end effector, start configuration, stream
//!   timing), `reset` (clear a latched error), `move_to_joints` ([`MoveToJoints`], refused
//!   with `arm_leased` while a lease is held), `lease` (above), `stop` ([`StopRequest`]): the
//!   lease holder ends its stream at once. The buffered commands are dropped and the arm brakes
//!   to rest from the current tick with the watchdog's jerk-limited stop (no error latched),
//!   and the lease is free; the reply says what happened to the stream (never started,
//!   stopped at a sequence after n commands, already ended or already failed). Without it a cancelled sender that streamed ahead would leave the
//!   arm running up to `max_lead_ms` of buffered plan, then the watchdog. A stop with another
//!   token is refused with `arm_leased`; with no lease held it is a no-op. The stopped lease's
//!   commands still in flight are refused (its token is dead), and renewing it is refused with
//!   `arm_stopped` for [`ArmServiceConfig::lease_timeout_ms`]. `release` ([`StopRequest`]):
//!   the holder is done; the arm refuses further commands of the lease, runs out the buffered
//!   ones and then frees the lease.
//!
//! The simulation steps in a dedicated thread on a monotonic clock (1 ms ticks, catching up
//! after a late wake-up, up to [`ArmServiceConfig::max_catch_up_ticks`]), so the simulated
//! time follows the wall clock. Catching up pauses where a running stream's next command has
//! not arrived yet (the stall that made the arm late most likely froze the sender on the same
//! machine) for up to 20 ms of wall time (`catch_up_deferred` in the health counters), then
//! drops the late ticks (the simulated clock slips), rather than extrapolate ahead of the
//! sender; only a current tick bridges a missing command.

use crate::error::ServiceError;
use crate::stream::{CommandStream, StreamConfig, StreamRefusal, TickCommand};
use dqdmp_dq::Udq;
use dqdmp_msgs::{
    ArmCommand, ArmControlOp, ArmControlReply, ArmInfo, ArmState, BrakeRequest, DecodeError,
    ErrorReply, Key, LeaseRequest, LeaseToken, MoveToJoints, StopRequest, decode, decode_sample,
    encode, encoding,
};
use dqdmp_panda::bench::{CommandRefusal, MoveRefusal};
use dqdmp_panda::brake::PathBrake;
use dqdmp_panda::lease::{End, Ended, LeaseRefusal};
use dqdmp_panda::panda::CONTROL_PERIOD;
use dqdmp_panda::sim::ArmStatus as SimStatus;
use dqdmp_panda::{ArmError, ArmSide, DualArmConfig, LeasedBench, StreamView};
use dqdmp_runtime::{Counter, Refusals, ServiceContext};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// The `[arm]` section of the configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmServiceConfig {
    /// The two arms, their base poses and controller settings.
    pub arms: DualArmConfig,
    /// State publication rate per arm [Hz], at most the 1 kHz control rate.
    pub state_rate_hz: f64,
    /// A lease whose owner sent nothing for this long expires [ms].
    pub lease_timeout_ms: u64,
    /// Most control ticks run back to back after a late wake-up (a loaded machine stalls
    /// a process for 100 ms at times); older ones are dropped (the simulated clock then
    /// slips, logged).
    pub max_catch_up_ticks: u32,
    /// Delay between the arrival of a stream's first command and its execution [ms]: how
    /// late a sender that does not stream ahead may be before a command is missed. It adds
    /// this latency to teleoperation.
    pub jitter_buffer_ms: u64,
    /// How far ahead of its tick a command may arrive [ms] (bounds the buffer).
    pub max_lead_ms: u64,
    /// A stream that resumes after missing commands with less than this fraction of the last
    /// 100 ticks served aborts with `communication_constraints_violation`.
    pub min_command_success_rate: f64,
}

impl Default for ArmServiceConfig {
    fn default() -> Self {
        Self {
            arms: DualArmConfig::default(),
            state_rate_hz: 1000.0,
            lease_timeout_ms: 200,
            max_catch_up_ticks: 250,
            jitter_buffer_ms: 5,
            max_lead_ms: 500,
            min_command_success_rate: 0.8,
        }
    }
}

fn zerr(e: impl std::fmt::Display) -> ServiceError {
    ServiceError::Zenoh(e.to_string())
}

/// A refused command: the health counter it counts in and why.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Refused {
    kind: &'static str,
    why: String,
}

impl Refused {
    fn new(kind: &'static str, why: impl Into<String>) -> Self {
        Self {
            kind,
            why: why.into(),
        }
    }
}

#[derive(Debug)]
struct Core {
    /// The arms, their leases and states: the rules shared with the in-process arms.
    bench: LeasedBench,
    streams: [CommandStream; 2],
    /// The `info` reply of each arm.
    info: [ArmInfo; 2],
    /// Control ticks run.
    tick: u64,
    /// Tick 0 of the control clock.
    start: Instant,
    /// Ticks dropped after stalls: the control clock is `start` + (tick + slip) ms.
    slip: u64,
}

impl Core {
    /// The control clock now, in (fractional) ticks: tick `k` runs once this reaches `k`.
    fn clock(&self) -> f64 {
        self.start.elapsed().as_secs_f64() / CONTROL_PERIOD - self.slip as f64
    }

    /// The arm's command stream as the bench sees it.
    fn view(&self, side: ArmSide) -> StreamView {
        let s = &self.streams[side.index()];
        StreamView {
            running: s.is_active(),
            position: s.position(),
            buffered: s.buffered(),
            stats: s.stats(),
        }
    }

    fn state(&mut self, side: ArmSide) -> ArmState {
        let view = self.view(side);
        self.bench.state(side, &view, dqdmp_msgs::unix_ns())
    }

    /// One command from the wire (`pose` `None`: the holder's command with an invalid pose),
    /// into the arm's jitter buffer. A refused command changes no state but the counters
    /// (merely late ones count in the stream statistics instead).
    fn command(
        &mut self,
        side: ArmSide,
        token: &LeaseToken,
        sequence: u64,
        pose: Option<Udq>,
    ) -> Result<(), Refused> {
        let now = self.clock();
        let r = self.admit(side, token, sequence, pose, now);
        match &r {
            Ok(()) => self.bench.accepted(side, sequence, self.tick),
            Err(e) if e.kind == KIND_LATE => {}
            Err(_) => self.bench.refused(side),
        }
        r
    }

    fn admit(
        &mut self,
        side: ArmSide,
        token: &LeaseToken,
        sequence: u64,
        pose: Option<Udq>,
        now: f64,
    ) -> Result<(), Refused> {
        let i = side.index();
        self.bench
            .admit(side, token, sequence, self.streams[i].is_active())
            .map_err(|e| match e {
                CommandRefusal::Lease(LeaseRefusal::Stale { .. }) => {
                    Refused::new("commands_refused_stale", e.to_string())
                }
                CommandRefusal::Lease(_) => Refused::new("commands_refused_lease", e.to_string()),
                _ => Refused::new("commands_refused_arm", e.to_string()),
            })?;
        let pushed = match pose {
            Some(p) => self.streams[i].push(sequence, p, now),
            None => self.streams[i].push_invalid(sequence, now),
        };
        match pushed {
            Ok(()) => Ok(()),
            Err(e @ StreamRefusal::Late { .. }) => Err(Refused::new(KIND_LATE, e.to_string())),
            Err(e) => Err(Refused::new("commands_refused_stream", e.to_string())),
        }
    }

    /// Takes or renews the lease (the `lease` control op).
    fn lease(
        &mut self,
        side: ArmSide,
        req: &LeaseRequest,
    ) -> Result<dqdmp_msgs::LeaseGrant, LeaseRefusal> {
        let i = side.index();
        let (grant, new) = self.bench.grant(side, req, self.tick)?;
        if new {
            // Whatever the previous holder left is over; this lease's first command starts
            // a new stream from the pose the arm stands at.
            self.streams[i].end();
            tracing::info!(arm = side.name(), owner = %grant.owner, "lease granted");
        }
        Ok(grant)
    }

    /// One control tick: each arm executes the command due now (or bridges), then steps.
    /// Whether a running stream lacks the command of the next tick.
    fn starved(&self) -> bool {
        self.streams.iter().any(CommandStream::is_starved)
    }

    /// The stop along the path for a sender gone silent (see the module docs): once an arm's
    /// owner has sent nothing for [`SILENT_TICKS`] and the moving path it buffered is about
    /// to become too short to brake on, every arm of that owner brakes along its buffered
    /// path from one sequence under one time scaling, so two arms that hold one object keep
    /// their relative pose. A stall that ends before then costs nothing.
    fn path_watchdog(&mut self) {
        let now = self.clock();
        for side in ArmSide::BOTH {
            let i = side.index();
            let s = &self.streams[i];
            if !s.has_started()
                || s.braking().is_some()
                || s.silent_ticks(now) < SILENT_TICKS
                || s.ahead() == 0
            {
                continue;
            }
            let Some(owner) = self.bench.lease(side).owner().map(str::to_owned) else {
                continue;
            };
            let group: Vec<ArmSide> = ArmSide::BOTH
                .into_iter()
                .filter(|o| {
                    let st = &self.streams[o.index()];
                    self.bench.lease(*o).owner() == Some(owner.as_str())
                        && st.has_started()
                        && st.braking().is_none()
                })
                .collect();
            if !group.iter().any(|o| self.streams[o.index()].path_moves()) {
                // At rest on the path's end: the ordinary watchdog stop is a stop at rest.
                continue;
            }
            let Some(from) = group
                .iter()
                .filter_map(|o| self.streams[o.index()].position())
                .max()
                .map(|p| p + 1)
            else {
                continue;
            };
            let mut ticks = Some(0);
            for o in &group {
                let st = &self.streams[o.index()];
                let arm = self.bench.arms().arm(*o);
                let c = arm.config();
                let dq: [f64; 7] = (*arm.dq()).into();
                match dqdmp_panda::brake::brake_ticks(
                    &[&|k| st.path_pose(k)],
                    &[dq],
                    from,
                    &c.cartesian_limits,
                    &c.joint_limits,
                    c.stop_limit_fraction,
                ) {
                    Ok(t) => ticks = ticks.map(|m| m.max(t)),
                    // Not enough path buffered for a stop on it (a sender without lead): the
                    // ordinary watchdog stops the arm once it runs out.
                    Err(_) => ticks = None,
                }
            }
            let Some(ticks) = ticks else { continue };
            let b = PathBrake::new(from, ticks);
            // Wait while every arm still holds more path than the stop needs (and a margin
            // for the ticks until the next check): the sender may only be stalled.
            let need = b.last_sample() + 2;
            let short = group.iter().any(|o| {
                let st = &self.streams[o.index()];
                st.position().unwrap_or(0) + st.ahead() <= need
            });
            if !short {
                continue;
            }
            for o in &group {
                if self.streams[o.index()].brake_along(b) {
                    tracing::warn!(
                        arm = o.name(),
                        %owner,
                        from,
                        ticks,
                        "command stream silent: braking along the buffered path"
                    );
                }
            }
        }
    }

    fn step(&mut self) {
        let tick = self.tick + 1;
        self.path_watchdog();
        for side in ArmSide::BOTH {
            let i = side.index();
            match self.streams[i].next(tick) {
                Ok(TickCommand::Execute { pose, bridged }) => {
                    let seq = self.streams[i].position().unwrap_or_default();
                    let r = self.bench.execute(side, seq, &pose.to_array(), bridged);
                    if let Err(e) = r {
                        self.bench.refused(side);
                        self.streams[i].end();
                        tracing::debug!(arm = side.name(), bridged, error = %e, "streamed command refused");
                    }
                }
                Ok(TickCommand::InvalidFrame { sequence }) => {
                    self.bench.invalid_frame(
                        side,
                        sequence,
                        "the pose is not a unit dual quaternion",
                    );
                }
                Ok(TickCommand::Stop) => self.bench.watchdog_stop(side),
                Ok(TickCommand::Idle) => {}
                Err(a) => {
                    tracing::warn!(arm = side.name(), error = %a, "command stream aborted");
                    self.bench.raise(side, Some(a.sequence), a.violation);
                }
            }
        }
        self.bench.step();
        self.tick = tick;
        for side in ArmSide::BOTH {
            let i = side.index();
            // The watchdog or an error stopped the arm: the stream is over, and the owner's
            // next command starts a new one from the pose the arm came to rest at.
            if self.streams[i].has_started()
                && self.bench.arms().arm(side).status() != SimStatus::CartesianStreaming
            {
                self.streams[i].end();
            }
        }
        self.expire_leases();
    }

    /// The holder's explicit stop or release: see the module docs. Returns what it did.
    fn end(&mut self, side: ArmSide, token: &LeaseToken, how: End) -> Result<String, LeaseRefusal> {
        let i = side.index();
        let view = self.view(side);
        let (ended, message) = self.bench.end(side, token, how, self.tick, &view)?;
        let Ended::Ended { owner } = ended else {
            return Ok(message);
        };
        let at = view.position;
        if how == End::Release {
            tracing::info!(arm = side.name(), %owner, at_sequence = ?at, buffered = view.buffered, "lease released by its holder");
            self.expire_leases();
            return Ok(message);
        }
        // Ending the stream drops the buffer, so no later tick executes or bridges a command;
        // the arm brakes from the state the last executed tick left it in, exactly as a
        // watchdog stop would (continuous within the joint limits, nothing latched).
        self.streams[i].end();
        tracing::info!(
            arm = side.name(),
            %owner,
            at_sequence = ?at,
            dropped = view.buffered,
            tick = self.tick,
            "stream stopped by its holder; lease freed"
        );
        Ok(message)
    }

    /// The holder's `brake` (see [`ArmControlOp::Brake`]): its commands from `from` on are
    /// dropped and may be sent again. Returns what it did.
    fn brake(
        &mut self,
        side: ArmSide,
        token: &LeaseToken,
        from: u64,
    ) -> Result<String, ControlRefusal> {
        let i = side.index();
        // The token first: a stranger learns nothing about the stream.
        self.bench
            .lease(side)
            .check(token, u64::MAX)
            .map_err(|e| refuse(e.code(), format!("arm {}: {e}", side.name())))?;
        let dropped = self.streams[i].truncate(from).map_err(|at| {
            refuse(
                "too_late",
                format!(
                    "arm {}: the stream already stands at sequence {at}, not before {from}",
                    side.name()
                ),
            )
        })?;
        self.bench
            .rewind(side, token, from)
            .map_err(|e| refuse(e.code(), format!("arm {}: {e}", side.name())))?;
        tracing::info!(
            arm = side.name(),
            from,
            dropped,
            at_sequence = ?self.streams[i].position(),
            "commands from a sequence on replaced by their holder"
        );
        Ok(format!(
            "{dropped} buffered commands from sequence {from} on dropped; send their replacements"
        ))
    }

    fn expire_leases(&mut self) {
        for side in ArmSide::BOTH {
            let i = side.index();
            // An owner whose buffered commands still run is not silent.
            let active = self.streams[i].is_active();
            if let Some((owner, released)) = self.bench.expire(side, self.tick, active) {
                if released {
                    tracing::info!(arm = side.name(), %owner, "released lease freed");
                } else {
                    tracing::info!(arm = side.name(), %owner, "lease expired");
                }
                self.streams[i].end();
            }
        }
    }
}

/// Ticks without a command after which a sender that streamed ahead counts as gone silent
/// (the arm's watchdog time): from then on the stop along the path waits only as long as the
/// buffered path is longer than the stop needs.
const SILENT_TICKS: f64 = 20.0;

/// A command that came after its tick: counted in the stream statistics, not a refusal.
const KIND_LATE: &str = "late";

fn lock(core: &Mutex<Core>) -> MutexGuard<'_, Core> {
    // A panic while holding the lock leaves the arms in a consistent state (every mutation is
    // a whole step or command), so continuing with the data is safe.
    core.lock().unwrap_or_else(|p| p.into_inner())
}

fn error_reply(code: &str, message: impl Into<String>) -> Vec<u8> {
    let e = ErrorReply {
        code: code.to_owned(),
        message: message.into(),
    };
    encode(&e).unwrap_or_default()
}

/// A refused control query: the error reply's code and message.
#[derive(Debug)]
struct ControlRefusal {
    code: &'static str,
    message: String,
}

fn refuse(code: &'static str, message: impl Into<String>) -> ControlRefusal {
    ControlRefusal {
        code,
        message: message.into(),
    }
}

fn payload<T: dqdmp_msgs::Payload>(
    op: ArmControlOp,
    bytes: Option<Vec<u8>>,
) -> Result<T, ControlRefusal> {
    let bytes = bytes.ok_or_else(|| {
        refuse(
            "invalid_request",
            format!("{op} needs a {} payload", T::NAME),
        )
    })?;
    decode(&bytes).map_err(|e| refuse("invalid_request", e.to_string()))
}

fn control(
    core: &Mutex<Core>,
    side: ArmSide,
    op: ArmControlOp,
    bytes: Option<Vec<u8>>,
) -> Result<ArmControlReply, ControlRefusal> {
    let mut c = lock(core);
    let lease_refusal = |e: LeaseRefusal| refuse(e.code(), format!("arm {}: {e}", side.name()));
    match op {
        ArmControlOp::State => Ok(ArmControlReply::State(Box::new(c.state(side)))),
        ArmControlOp::Info => Ok(ArmControlReply::Info(c.info[side.index()].clone())),
        ArmControlOp::Reset => Ok(ArmControlReply::Accepted {
            message: c.bench.reset(side),
        }),
        ArmControlOp::MoveToJoints => {
            let req: MoveToJoints = payload(op, bytes)?;
            match c.bench.move_to_joints(side, &req.q, Some(req.speed_scale)) {
                Ok(d) => Ok(ArmControlReply::Accepted {
                    message: format!("moving to {:?} in {d:.3} s", req.q),
                }),
                Err(MoveRefusal::Leased(o)) => Err(refuse(
                    "arm_leased",
                    format!("arm {} is leased by {o}", side.name()),
                )),
                Err(MoveRefusal::Arm(e @ ArmError::Latched(_))) => {
                    Err(refuse("error_latched", e.to_string()))
                }
                Err(MoveRefusal::Arm(e @ ArmError::Busy { .. })) => {
                    Err(refuse("busy", e.to_string()))
                }
                Err(e) => Err(refuse("invalid_request", e.to_string())),
            }
        }
        ArmControlOp::Lease => {
            let req: LeaseRequest = payload(op, bytes)?;
            c.lease(side, &req)
                .map(ArmControlReply::Leased)
                .map_err(lease_refusal)
        }
        ArmControlOp::Brake => {
            let req: BrakeRequest = payload(op, bytes)?;
            c.brake(side, &req.token, req.from_sequence)
                .map(|message| ArmControlReply::Accepted { message })
        }
        ArmControlOp::Stop | ArmControlOp::Release => {
            let req: StopRequest = payload(op, bytes)?;
            let how = if op == ArmControlOp::Stop {
                End::Stop
            } else {
                End::Release
            };
            c.end(side, &req.token, how)
                .map(|message| ArmControlReply::Accepted { message })
                .map_err(lease_refusal)
        }
    }
}

/// Run the arm service until `ctx.shutdown` is cancelled.
pub async fn run(cfg: ArmServiceConfig, ctx: ServiceContext) -> Result<(), ServiceError> {
    if !(cfg.state_rate_hz > 0.0 && cfg.state_rate_hz <= 1000.0) {
        return Err(ServiceError::Config(format!(
            "state_rate_hz {} must be in (0, 1000]",
            cfg.state_rate_hz
        )));
    }
    if !(cfg.min_command_success_rate >= 0.0 && cfg.min_command_success_rate <= 1.0) {
        return Err(ServiceError::Config(format!(
            "min_command_success_rate {} must be in [0, 1]",
            cfg.min_command_success_rate
        )));
    }
    let publish_every = (1000.0 / cfg.state_rate_hz).round().max(1.0) as u64;
    let stream = |side: ArmSide| {
        let watchdog = cfg.arms.mount(side).arm.watchdog_timeout;
        CommandStream::new(StreamConfig {
            delay_ticks: cfg.jitter_buffer_ms,
            max_lead_ticks: cfg.max_lead_ms,
            min_success_rate: cfg.min_command_success_rate,
            watchdog_ticks: (watchdog / CONTROL_PERIOD).round().max(1.0) as u64,
        })
    };
    let bench = LeasedBench::simulated(&cfg.arms, cfg.lease_timeout_ms)?;
    let info = |side: ArmSide| {
        let arm = &cfg.arms.mount(side).arm;
        ArmInfo {
            base_pose: *bench.arms().base(side),
            flange_t_ee: arm.flange_t_ee,
            initial_q: arm.initial_q,
            lease_timeout_ms: cfg.lease_timeout_ms,
            jitter_buffer_ms: cfg.jitter_buffer_ms,
            max_lead_ms: cfg.max_lead_ms,
            state_rate_hz: 1000.0 / publish_every as f64,
        }
    };
    let info = [info(ArmSide::Right), info(ArmSide::Left)];
    let core = Arc::new(Mutex::new(Core {
        bench,
        streams: [stream(ArmSide::Right), stream(ArmSide::Left)],
        info,
        tick: 0,
        start: Instant::now(),
        slip: 0,
    }));
    let accepted = ctx.health.counter("commands_accepted");
    let refused = ctx.health.counter("commands_refused");
    let published = ctx.health.counter("states_published");
    let refusals = Refusals::new(&ctx.health);
    let session = &ctx.session;
    let keys = &ctx.keys;

    let mut subscribers = Vec::new();
    let mut queryables = Vec::new();
    let mut publishers = Vec::new();
    for side in ArmSide::BOTH {
        let name = side.name();
        let (core_c, acc, rej, log) = (
            core.clone(),
            accepted.clone(),
            refused.clone(),
            refusals.clone(),
        );
        let sub = session
            .declare_subscriber(keys.arm_command(name)?)
            .callback(move |sample| {
                let cmd = match decode_sample::<ArmCommand>(&sample) {
                    Ok(c) => c,
                    Err(e) => {
                        rej.inc();
                        let bytes = sample.payload().to_bytes();
                        on_undecodable(&core_c, side, &bytes, &e, &log);
                        return;
                    }
                };
                let r = lock(&core_c).command(side, &cmd.token, cmd.sequence, Some(cmd.pose));
                match r {
                    Ok(()) => acc.inc(),
                    Err(r) if r.kind == KIND_LATE => {
                        tracing::debug!(arm = side.name(), why = %r.why, "late command dropped");
                    }
                    Err(r) => {
                        rej.inc();
                        log.refuse(
                            r.kind,
                            format_args!(
                                "arm {}: command {} refused: {}",
                                side.name(),
                                cmd.sequence,
                                r.why
                            ),
                        );
                    }
                }
            })
            .await
            .map_err(zerr)?;
        subscribers.push(sub);
        let core_q = core.clone();
        let keys_q = keys.clone();
        let log_q = refusals.clone();
        let q = session
            .declare_queryable(keys.arm_control_queryable(name)?)
            .callback(move |query| {
                let reply = match keys_q.parse(query.key_expr().as_str()) {
                    Some(Key::ArmControl { op, .. }) => {
                        let payload = query.payload().map(|p| p.to_bytes().to_vec());
                        control(&core_q, side, op, payload).map_err(|r| (Some(op), r))
                    }
                    _ => Err((
                        None,
                        refuse(
                            "invalid_request",
                            format!("unknown control key {}", query.key_expr()),
                        ),
                    )),
                };
                let r = match reply.map(|ok| encode(&ok)) {
                    Ok(Ok(bytes)) => query
                        .reply(query.key_expr().clone(), bytes)
                        .encoding(encoding::<ArmControlReply>())
                        .wait(),
                    Ok(Err(e)) => query
                        .reply_err(error_reply("internal", e.to_string()))
                        .encoding(encoding::<ErrorReply>())
                        .wait(),
                    Err((op, r)) => {
                        log_q.refuse(
                            "control_refused",
                            format_args!(
                                "arm {} control {}: {}: {}",
                                side.name(),
                                op.map_or("?", ArmControlOp::as_str),
                                r.code,
                                r.message
                            ),
                        );
                        query
                            .reply_err(error_reply(r.code, r.message))
                            .encoding(encoding::<ErrorReply>())
                            .wait()
                    }
                };
                if let Err(e) = r {
                    tracing::debug!(error = %e, "reply failed");
                }
            })
            .await
            .map_err(zerr)?;
        queryables.push(q);
        let p = session
            .declare_publisher(keys.arm_state(name)?)
            .encoding(encoding::<ArmState>())
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .express(true)
            .await
            .map_err(zerr)?;
        publishers.push(p);
    }
    tracing::info!(
        rate_hz = cfg.state_rate_hz,
        lease_timeout_ms = cfg.lease_timeout_ms,
        jitter_buffer_ms = cfg.jitter_buffer_ms,
        "arm service running: right and left"
    );

    let stop = Arc::new(AtomicBool::new(false));
    // The control loop hands states to a publisher thread through a bounded queue and never
    // waits for it: a slow subscriber (an in-process FIFO handler blocks its publisher) must not
    // stall the 1 kHz loop. States that do not fit are dropped and counted.
    let (tx, rx) = std::sync::mpsc::sync_channel::<[ArmState; 2]>(256);
    let dropped = ctx.health.counter("states_dropped");
    let deferred = ctx.health.counter("catch_up_deferred");
    let publisher_thread = std::thread::Builder::new()
        .name("arm-publish".into())
        .spawn(move || publish_loop(&rx, &publishers, &published))
        .map_err(|e| ServiceError::Config(format!("cannot start the publisher thread: {e}")))?;
    let stop_t = stop.clone();
    let core_t = core.clone();
    let max_catch_up = u64::from(cfg.max_catch_up_ticks.max(1));
    let thread = std::thread::Builder::new()
        .name("arm-control".into())
        .spawn(move || {
            control_loop(
                &core_t,
                &tx,
                publish_every,
                max_catch_up,
                &stop_t,
                &dropped,
                &deferred,
            )
        })
        .map_err(|e| ServiceError::Config(format!("cannot start the control thread: {e}")))?;

    ctx.shutdown.cancelled().await;
    stop.store(true, Ordering::Relaxed);
    // The control thread drops the queue's sender when it ends, which ends the publisher.
    let joined =
        tokio::task::spawn_blocking(move || (thread.join(), publisher_thread.join())).await;
    for s in subscribers {
        s.undeclare().await.map_err(zerr)?;
    }
    for q in queryables {
        q.undeclare().await.map_err(zerr)?;
    }
    match joined {
        Ok((Ok(()), Ok(()))) => {
            tracing::info!("arm service stopped");
            Ok(())
        }
        _ => Err(ServiceError::ControlThread),
    }
}

/// A command that does not decode: dropped and counted, nothing else, unless it is the lease
/// holder's own (its token readable and right) with a broken pose: the holder's stream itself
/// is then broken, so the arm stops on `invalid_frame` as the FCI does for an invalid frame
/// from the controlling client. A stranger's packet, whatever it holds, never
/// touches the holder's stream.
fn on_undecodable(
    core: &Mutex<Core>,
    side: ArmSide,
    bytes: &[u8],
    e: &DecodeError,
    log: &Refusals,
) {
    let mut c = lock(core);
    let holders = match (
        e,
        ArmCommand::token_of(bytes),
        ArmCommand::sequence_of(bytes),
    ) {
        (DecodeError::Pose(_), Some(t), Some(seq)) if c.bench.lease(side).holds(&t) => {
            Some((t, seq))
        }
        _ => None,
    };
    if let Some((token, seq)) = holders {
        // The holder's own stream is broken: the command takes its tick, which latches the
        // error, as the controller judges a command when it runs.
        let r = c.command(side, &token, seq, None);
        drop(c);
        let why = match &r {
            Ok(()) => format!("latches invalid_frame on its tick: {e}"),
            Err(r) => format!("dropped ({}): {e}", r.why),
        };
        log.refuse(
            "commands_invalid_frame",
            format_args!(
                "arm {}: the lease holder sent an invalid pose as command {seq}; {why}",
                side.name()
            ),
        );
        return;
    }
    c.bench.refused(side);
    drop(c);
    log.refuse(
        "commands_undecodable",
        format_args!("arm {}: undecodable command dropped: {e}", side.name()),
    );
}

fn publish_loop(
    rx: &std::sync::mpsc::Receiver<[ArmState; 2]>,
    publishers: &[zenoh::pubsub::Publisher<'static>],
    published: &Counter,
) {
    while let Ok(states) = rx.recv() {
        for (p, s) in publishers.iter().zip(states.iter()) {
            match encode(s) {
                Ok(bytes) => match p.put(bytes).wait() {
                    Ok(()) => published.inc(),
                    Err(e) => tracing::debug!(error = %e, "state publish failed"),
                },
                Err(e) => tracing::error!(error = %e, "state does not encode"),
            }
        }
    }
}

/// Longest wall time late ticks wait for a starved stream's commands before they bridge.
const STARVED_WAIT: Duration = Duration::from_millis(20);

/// One stall starves the stream on tick after tick: one warning per this interval, the
/// others at debug (the slip is counted all the same).
const STARVED_WARN_EVERY: Duration = Duration::from_secs(10);

fn control_loop(
    core: &Mutex<Core>,
    tx: &std::sync::mpsc::SyncSender<[ArmState; 2]>,
    publish_every: u64,
    max_catch_up: u64,
    stop: &AtomicBool,
    dropped: &Counter,
    deferred: &Counter,
) {
    let start = lock(core).start;
    // Tick slots passed: ticks run plus ticks dropped (the slip).
    let mut done: u64 = 0;
    let mut starved_since: Option<Instant> = None;
    let mut starved_warned: Option<Instant> = None;
    while !stop.load(Ordering::Relaxed) {
        let due = u64::try_from(start.elapsed().as_millis()).unwrap_or(u64::MAX);
        if due <= done {
            let next = start + Duration::from_millis(done + 1);
            std::thread::sleep(next.saturating_duration_since(Instant::now()));
            continue;
        }
        if due - done > max_catch_up {
            tracing::warn!(
                skipped = due - done - max_catch_up,
                "control loop late; dropping ticks"
            );
            lock(core).slip += due - done - max_catch_up;
            done = due - max_catch_up;
        }
        while done < due {
            let states = {
                let mut c = lock(core);
                // Catching up after a stall, and a stream's next command is not here: the
                // stall most likely froze its sender too (one machine), whose burst is on its
                // way. A simulated arm cannot have moved while it was not scheduled, so the
                // late ticks wait for the commands (up to STARVED_WAIT of wall time) instead
                // of extrapolating ahead of the sender into a watchdog stop; if they still do
                // not come, the late ticks are dropped (the clock slips). Only the tick that is
                // due now ever bridges a missing command.
                if due - done > 1 && c.starved() {
                    let since = *starved_since.get_or_insert_with(Instant::now);
                    if since.elapsed() < STARVED_WAIT {
                        drop(c);
                        deferred.inc();
                        std::thread::sleep(Duration::from_micros(200));
                        break;
                    }
                    let lost = due - done - 1;
                    if starved_warned.is_some_and(|t| t.elapsed() < STARVED_WARN_EVERY) {
                        tracing::debug!(ticks = lost, "command stream starved; clock slips");
                    } else {
                        starved_warned = Some(Instant::now());
                        tracing::warn!(
                            ticks = lost,
                            "command stream starved while catching up; clock slips: the machine \
                             is too loaded for its 1 kHz sender. Stop other load (a build) or run \
                             the sender on another core or host; raise [arm] jitter_buffer_ms to \
                             ride out longer stalls"
                        );
                    }
                    c.slip += lost;
                    done += lost;
                }
                starved_since = None;
                c.step();
                if c.tick.is_multiple_of(publish_every) {
                    Some([c.state(ArmSide::Right), c.state(ArmSide::Left)])
                } else {
                    None
                }
            };
            done += 1;
            if let Some(states) = states
                && tx.try_send(states).is_err()
            {
                dropped.inc();
            }
        }
    }
}
