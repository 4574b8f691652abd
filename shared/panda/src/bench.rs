//! Both arms with their leases, as the wire sees them: the one place that decides whether a
//! command may run, which command latched an error, what a `stop` did and what an
//! [`ArmState`] says.
//!
//! The arm service wraps it with its jitter buffer and 1 kHz loop; the in-process simulated
//! arms of the skills service (`SimArms`) step it directly, one command per tick. Both go
//! through the same calls, so an arm rule changes here once:
//! - [`LeasedBench::admit`]: the lease check ([`crate::lease`]), then the arm (an error
//!   latched, busy with something a stream cannot interrupt). Changes nothing.
//! - [`LeasedBench::execute`]: a command (or a bridged one) runs on its tick; a violation
//!   latches with the command's sequence ([`ArmState::error_sequence`]), and so does one the
//!   joint rules find during the following [`LeasedBench::step`].
//! - [`LeasedBench::end`]: `stop` and `release`, with a reply that says what happened.
//! - [`LeasedBench::state`]: the wire state, `sequence` counted per arm.

use crate::checks::{FrankaError, Violation};
use crate::dual::{ArmSide, DualArm, DualArmConfig};
use crate::error::ArmError;
use crate::lease::{ArmLease, End, Ended, LeaseRefusal};
use crate::panda::CONTROL_PERIOD;
use crate::sim::{ArmBackend, ArmSnapshot, ArmStatus as SimStatus, SimArm};
use dqdmp_msgs::{ArmState, ArmStatus, LeaseGrant, LeaseRequest, LeaseToken, StreamStats};

/// The wire status of an arm.
pub fn wire_status(s: &ArmSnapshot) -> ArmStatus {
    if s.error.is_some() {
        return ArmStatus::Error;
    }
    match s.status {
        SimStatus::Idle => ArmStatus::Idle,
        SimStatus::CartesianStreaming | SimStatus::JointStreaming => ArmStatus::Following,
        SimStatus::JointMotion => ArmStatus::MovingJoints,
        SimStatus::Stopping => ArmStatus::Stopping,
    }
}

/// What the caller's command stream of one arm looks like at the moment (a jitter buffer in
/// the arm service; one command per step, nothing buffered, in the in-process arms).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StreamView {
    /// A stream runs (its first command arrived and it has not ended).
    pub running: bool,
    /// The sequence the current tick stands at (executed or bridged), while a stream runs.
    pub position: Option<u64>,
    /// Commands waiting for their tick.
    pub buffered: usize,
    /// Timing of the current (or last) stream.
    pub stats: Option<StreamStats>,
}

/// Why a command was refused before it reached the arm.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CommandRefusal {
    /// The lease refused it (another, dead or no token; stale sequence; released).
    #[error(transparent)]
    Lease(#[from] LeaseRefusal),
    /// An error is latched until reset.
    #[error("error latched until reset: {0}")]
    Latched(Violation),
    /// The arm is doing something a stream cannot interrupt (a joint motion, braking).
    #[error("arm is busy ({0:?})")]
    Busy(SimStatus),
}

/// Two simulated arms, their leases and what the wire shows of them.
#[derive(Debug)]
pub struct LeasedBench {
    arms: DualArm<SimArm>,
    leases: [ArmLease; 2],
    refused: [u64; 2],
    /// States made, per arm: [`ArmState::sequence`].
    states: [u64; 2],
    /// The arm's own commands (not bridged ones) executed since its lease began.
    executed: [u64; 2],
    /// Sequence of the command the arm took last.
    current: [Option<u64>; 2],
    /// Sequence of the command whose tick latched the arm's error.
    latched_by: [Option<u64>; 2],
}

impl LeasedBench {
    /// Two simulated arms at their initial configurations, no lease held; a lease expires
    /// after `lease_timeout_ticks` control ticks (ms) of silence.
    pub fn simulated(cfg: &DualArmConfig, lease_timeout_ticks: u64) -> Result<Self, ArmError> {
        Ok(Self {
            arms: DualArm::simulated(cfg)?,
            leases: [
                ArmLease::new(lease_timeout_ticks),
                ArmLease::new(lease_timeout_ticks),
            ],
            refused: [0; 2],
            states: [0; 2],
            executed: [0; 2],
            current: [None; 2],
            latched_by: [None; 2],
        })
    }

    /// Injects a disturbance into arm `side` over its next ticks `[from, from + ticks)`,
    /// a push's offset given in the world frame (tests and experiments only; `None` removes
    /// it).
    pub fn disturb(&mut self, side: ArmSide, d: Option<(crate::sim::Disturbance, u64, u64)>) {
        let base = *self.arms.base(side);
        let arm = self.arms.arm_mut(side);
        let now = arm.tick();
        arm.disturb(d.map(|(what, from, ticks)| crate::sim::Disturbed {
            what: match what {
                crate::sim::Disturbance::Push { offset } => crate::sim::Disturbance::Push {
                    offset: base.rotation().inverse_transform_vector(&offset),
                },
                other => other,
            },
            from: now + from,
            to: now + from + ticks,
        }));
    }

    /// The arms.
    pub fn arms(&self) -> &DualArm<SimArm> {
        &self.arms
    }

    /// The lease of one arm.
    pub fn lease(&self, side: ArmSide) -> &ArmLease {
        &self.leases[side.index()]
    }

    /// The arm's own commands executed since its lease began.
    pub fn executed(&self, side: ArmSide) -> u64 {
        self.executed[side.index()]
    }

    /// Sequence of the command whose tick latched the arm's error, while it is latched.
    pub fn latched_by(&self, side: ArmSide) -> Option<u64> {
        self.latched_by[side.index()]
    }

    /// Takes or renews the lease at `tick` (see [`ArmLease::grant`]); `true` with a new lease,
    /// whose stream then starts from nothing.
    pub fn grant(
        &mut self,
        side: ArmSide,
        req: &LeaseRequest,
        tick: u64,
    ) -> Result<(LeaseGrant, bool), LeaseRefusal> {
        let i = side.index();
        let (grant, new) = self.leases[i].grant(req, tick)?;
        if new {
            self.executed[i] = 0;
        }
        Ok((grant, new))
    }

    /// Whether a command of `token` with `sequence` may go to the arm (`stream_running`: the
    /// caller's stream of this arm runs, so the arm following it is not busy). Changes nothing.
    pub fn admit(
        &self,
        side: ArmSide,
        token: &LeaseToken,
        sequence: u64,
        stream_running: bool,
    ) -> Result<(), CommandRefusal> {
        self.leases[side.index()].check(token, sequence)?;
        let arm = self.arms.arm(side);
        if let Some(v) = arm.error() {
            return Err(CommandRefusal::Latched(v.clone()));
        }
        let status = arm.status();
        if !stream_running && !matches!(status, SimStatus::Idle | SimStatus::CartesianStreaming) {
            return Err(CommandRefusal::Busy(status));
        }
        Ok(())
    }

    /// The holder of `token` replaces its commands from `from` on ([`ArmLease::rewind`]);
    /// the caller drops them from its buffer.
    pub fn rewind(
        &mut self,
        side: ArmSide,
        token: &LeaseToken,
        from: u64,
    ) -> Result<(), LeaseRefusal> {
        self.leases[side.index()].rewind(token, from)
    }

    /// Counts a refused command in the arm's state.
    pub fn refused(&mut self, side: ArmSide) {
        self.refused[side.index()] += 1;
    }

    /// The lease took command `sequence` at `tick` (it passed [`LeasedBench::admit`]).
    pub fn accepted(&mut self, side: ArmSide, sequence: u64, tick: u64) {
        self.leases[side.index()].accepted(sequence, tick);
    }

    /// Runs command `sequence` (a world-frame pose) on this tick, one control period after
    /// the previous one; `bridged`: the caller synthesised it for a missing command. A
    /// violation latches with this sequence.
    pub fn execute(
        &mut self,
        side: ArmSide,
        sequence: u64,
        world: &[f64; 8],
        bridged: bool,
    ) -> Result<(), ArmError> {
        let i = side.index();
        self.current[i] = Some(sequence);
        let r = self.arms.command_pose_world(side, world, CONTROL_PERIOD);
        if r.is_ok() && !bridged {
            self.executed[i] += 1;
        }
        self.note_latch(side);
        r
    }

    /// The command `sequence` of the lease holder is not a valid pose: on its tick the arm
    /// latches `cartesian_position_motion_generator_invalid_frame`, as the controller does for
    /// an invalid frame from the controlling client.
    /// It counts as refused: the arm never ran it.
    pub fn invalid_frame(&mut self, side: ArmSide, sequence: u64, why: &str) {
        let i = side.index();
        self.refused[i] += 1;
        self.current[i] = Some(sequence);
        self.arms.arm_mut(side).raise(Violation::new(
            FrankaError::CartesianPositionMotionGeneratorInvalidFrame,
            format!("command {sequence}: {why}"),
        ));
        self.note_latch(side);
    }

    /// Latches a fault of the command transport found at command `sequence` (see
    /// [`SimArm::raise`]).
    pub fn raise(&mut self, side: ArmSide, sequence: Option<u64>, v: Violation) {
        let i = side.index();
        self.current[i] = sequence;
        self.arms.arm_mut(side).raise(v);
        self.note_latch(side);
    }

    fn note_latch(&mut self, side: ArmSide) {
        let i = side.index();
        if self.arms.arm(side).error().is_some() && self.latched_by[i].is_none() {
            self.latched_by[i] = self.current[i];
        }
    }

    /// Steps both arms by one control period. The joint rules of a Cartesian command are
    /// judged here, on the command's tick: an error they latch carries that command's sequence.
    pub fn step(&mut self) {
        self.arms.step();
        for side in ArmSide::BOTH {
            self.note_latch(side);
            self.current[side.index()] = None;
        }
    }

    /// The stream went silent for the watchdog time: brake within the limits, no error.
    pub fn watchdog_stop(&mut self, side: ArmSide) {
        self.arms.arm_mut(side).watchdog_stop();
    }

    /// Starts a limited joint motion (refused with the holder's label while a lease is held).
    pub fn move_to_joints(
        &mut self,
        side: ArmSide,
        goal: &[f64; 7],
        speed_factor: Option<f64>,
    ) -> Result<f64, MoveRefusal> {
        if let Some(o) = self.leases[side.index()].owner() {
            return Err(MoveRefusal::Leased(o.to_owned()));
        }
        self.arms
            .arm_mut(side)
            .move_to_joints(goal, speed_factor)
            .map_err(MoveRefusal::Arm)
    }

    /// Clears the latched error; the reply's text.
    pub fn reset(&mut self, side: ArmSide) -> String {
        let i = side.index();
        let at = self.latched_by[i].take();
        match (self.arms.arm_mut(side).reset_error(), at) {
            (Some(v), Some(s)) => format!("cleared {} (latched by command {s})", v.error),
            (Some(v), None) => format!("cleared {}", v.error),
            (None, _) => "no error latched".into(),
        }
    }

    /// The holder of `token` stops (brake now) or releases (run out the stream) its lease at
    /// `tick`; `stream` is the caller's stream before it ends. For a stop the arm brakes
    /// within its limits (no error); the caller drops its buffer. `Ok((ended, message))`: the
    /// reply says what actually happened to the stream.
    pub fn end(
        &mut self,
        side: ArmSide,
        token: &LeaseToken,
        how: End,
        tick: u64,
        stream: &StreamView,
    ) -> Result<(Ended, String), LeaseRefusal> {
        let i = side.index();
        let ended = self.leases[i].end(token, how, tick)?;
        if ended == Ended::NotHeld {
            let what = match how {
                End::Stop => "stop",
                End::Release => "release",
            };
            return Ok((ended, format!("no lease held: nothing to {what}")));
        }
        let n = self.executed[i];
        let error = self.arms.arm(side).error().map(|v| v.error);
        let dropped = stream.buffered;
        let message = match (how, error) {
            (End::Release, _) => format!(
                "released after {n} executed commands; {dropped} buffered commands still run, then the lease is free"
            ),
            (End::Stop, Some(e)) => {
                let at =
                    self.latched_by[i].map_or_else(String::new, |s| format!(" at command {s}"));
                format!(
                    "the stream had already failed{at} with {e} after {n} executed commands; {dropped} buffered commands dropped, lease freed (reset before the next motion)"
                )
            }
            (End::Stop, None) if n == 0 => {
                format!("stopped before the stream started; {dropped} buffered commands dropped")
            }
            (End::Stop, None) => match (stream.running, stream.position) {
                (true, Some(at)) => format!(
                    "stopped the running stream at sequence {at} after {n} executed commands; {dropped} buffered commands dropped"
                ),
                _ => format!(
                    "the stream had already ended (no command for the watchdog time) after {n} executed commands; lease freed"
                ),
            },
        };
        if how == End::Stop {
            self.arms.stop(side);
        }
        Ok((ended, message))
    }

    /// Frees a silent or released lease at `tick` (see [`ArmLease::expire`]).
    pub fn expire(
        &mut self,
        side: ArmSide,
        tick: u64,
        stream_active: bool,
    ) -> Option<(String, bool)> {
        self.leases[side.index()].expire(tick, stream_active)
    }

    /// The wire state of one arm now; `sequence` counts per arm, +1 per state made
    /// (published or answered), `time_ns` is the caller's wall clock.
    pub fn state(&mut self, side: ArmSide, stream: &StreamView, time_ns: u64) -> ArmState {
        let i = side.index();
        let s = self.arms.arm(side).snapshot();
        self.states[i] += 1;
        ArmState {
            sequence: self.states[i],
            time_ns,
            pose: self.arms.to_world(side, &s.pose),
            q: s.q,
            dq: s.dq,
            tracking_error_m: s.tracking_error_translation,
            tracking_error_rad: s.tracking_error_rotation,
            status: wire_status(&s),
            error: s.error.as_ref().map(|v| v.error.name().to_owned()),
            error_sequence: s.error.as_ref().and(self.latched_by[i]),
            owner: self.leases[i].owner().map(str::to_owned),
            refused_commands: self.refused[i],
            stream_sequence: stream.position,
            stream: stream.stats,
        }
    }

    /// Brings an arm without a lease to rest now, stepping it alone (the in-process arms'
    /// stand-in for the real arm's watchdog, which has no clock of its own).
    pub fn settle(&mut self, side: ArmSide) {
        if self.leases[side.index()].owner().is_some() {
            return;
        }
        let arm = self.arms.arm_mut(side);
        ArmBackend::stop(arm);
        for _ in 0..2000 {
            if arm.status() == SimStatus::Idle {
                break;
            }
            ArmBackend::step(arm);
        }
    }
}

/// Why a joint motion was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum MoveRefusal {
    /// A lease is held (by this label).
    #[error("the arm is leased by {0}")]
    Leased(String),
    /// The arm refused it.
    #[error(transparent)]
    Arm(ArmError),
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use dqdmp_dq::Udq;
    use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};

    fn req(owner: &str) -> LeaseRequest {
        LeaseRequest {
            owner: owner.into(),
            renew: None,
        }
    }

    fn view(running: bool, position: Option<u64>, buffered: usize) -> StreamView {
        StreamView {
            running,
            position,
            buffered,
            stats: None,
        }
    }

    #[test]
    fn the_stop_reply_says_what_happened() {
        let side = ArmSide::Right;
        let mut b = LeasedBench::simulated(&DualArmConfig::default(), 200).unwrap();
        let none = LeaseToken::from_bytes([1; 16]);
        let (_, m) = b
            .end(side, &none, End::Stop, 0, &view(false, None, 0))
            .unwrap();
        assert_eq!(m, "no lease held: nothing to stop");

        // A lease whose stream never ran a command.
        let (g, _) = b.grant(side, &req("t/a"), 0).unwrap();
        let (_, m) = b
            .end(side, &g.token, End::Stop, 1, &view(true, None, 7))
            .unwrap();
        assert_eq!(
            m,
            "stopped before the stream started; 7 buffered commands dropped"
        );

        // A running stream: three commands at the rest pose.
        let (g, _) = b.grant(side, &req("t/b"), 300).unwrap();
        let rest = b.arms().pose_world(side).to_array();
        for s in 10..13 {
            b.admit(side, &g.token, s, s > 10).unwrap();
            b.accepted(side, s, 300);
            b.execute(side, s, &rest, false).unwrap();
            b.step();
        }
        assert_eq!(b.executed(side), 3);
        let (_, m) = b
            .end(side, &g.token, End::Stop, 301, &view(true, Some(12), 40))
            .unwrap();
        assert_eq!(
            m,
            "stopped the running stream at sequence 12 after 3 executed commands; 40 buffered commands dropped"
        );

        // A stop brakes the arm; the next stream starts once it is at rest.
        let settle = |b: &mut LeasedBench| {
            for _ in 0..2000 {
                if b.arms().arm(side).status() != SimStatus::Stopping {
                    return;
                }
                b.step();
            }
            panic!("the arm is still braking after 2 s");
        };
        settle(&mut b);

        // A stream the watchdog ended before the stop.
        let (g, _) = b.grant(side, &req("t/c"), 600).unwrap();
        b.execute(side, 0, &rest, false).unwrap();
        b.step();
        let (_, m) = b
            .end(side, &g.token, End::Stop, 601, &view(false, None, 0))
            .unwrap();
        assert_eq!(
            m,
            "the stream had already ended (no command for the watchdog time) after 1 executed commands; lease freed"
        );

        settle(&mut b);

        // A stream that failed: the command 5 tick jumps by 1 cm.
        let (g, _) = b.grant(side, &req("t/d"), 900).unwrap();
        let off = (b.arms().pose_world(side)
            * Udq::from_rt(&UnitQuaternion::identity(), &Vector3::new(0.01, 0.0, 0.0)))
        .to_array();
        assert!(b.execute(side, 5, &off, false).is_err());
        assert_eq!(b.latched_by(side), Some(5));
        let st = b.state(side, &view(false, None, 0), 0);
        assert_eq!(st.status, ArmStatus::Error);
        assert_eq!(st.error_sequence, Some(5));
        let (_, m) = b
            .end(side, &g.token, End::Stop, 901, &view(false, None, 3))
            .unwrap();
        assert_eq!(
            m,
            "the stream had already failed at command 5 with cartesian_position_motion_generator_start_pose_invalid after 0 executed commands; 3 buffered commands dropped, lease freed (reset before the next motion)"
        );
        assert_eq!(
            b.reset(side),
            "cleared cartesian_position_motion_generator_start_pose_invalid (latched by command 5)"
        );
        let st = b.state(side, &view(false, None, 0), 0);
        assert_eq!((st.error, st.error_sequence), (None, None));
        // Per-arm counters: the right arm made three states, the left none.
        assert_eq!(st.sequence, 2);
        assert_eq!(b.state(ArmSide::Left, &view(false, None, 0), 0).sequence, 1);

        // Release.
        let (g, _) = b.grant(side, &req("t/e"), 1200).unwrap();
        let (_, m) = b
            .end(side, &g.token, End::Release, 1201, &view(true, Some(3), 9))
            .unwrap();
        assert_eq!(
            m,
            "released after 0 executed commands; 9 buffered commands still run, then the lease is free"
        );
    }

    #[test]
    fn a_transport_fault_and_an_invalid_frame_carry_their_sequences() {
        let side = ArmSide::Left;
        let mut b = LeasedBench::simulated(&DualArmConfig::default(), 200).unwrap();
        let (g, _) = b.grant(side, &req("t/a"), 0).unwrap();
        // A bridged command latching counts its (synthesised) sequence too.
        b.raise(
            side,
            Some(44),
            Violation::new(FrankaError::CommunicationConstraintsViolation, "lost"),
        );
        assert_eq!(b.latched_by(side), Some(44));
        assert!(matches!(
            b.admit(side, &g.token, 45, true),
            Err(CommandRefusal::Latched(_))
        ));
        b.reset(side);
        assert_eq!(b.latched_by(side), None);
        b.invalid_frame(side, 46, "pose is not a unit dual quaternion");
        let st = b.state(side, &StreamView::default(), 0);
        assert_eq!(
            st.error.as_deref(),
            Some("cartesian_position_motion_generator_invalid_frame")
        );
        assert_eq!(st.error_sequence, Some(46));
        assert_eq!(st.refused_commands, 1);
    }
}
