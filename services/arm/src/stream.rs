//! The command stream of one arm: a jitter buffer between the transport and the 1 kHz tick.
//!
//! A pose stream reaches the arm over a network (or through a loaded machine's scheduler), so
//! commands arrive late, early or in bursts, while the controller's finite-difference checks
//! ([`dqdmp_panda::checks`]) must see one command per control period. Executing each command on
//! arrival turns transport jitter into apparent jumps (two commands in one tick, then none).
//! This buffer decouples the two clocks the way a robot bridge does:
//!
//! - **Timeline.** A command's `sequence` is its sample index in the sender's 1 kHz stream.
//!   The first command of a stream is executed [`StreamConfig::delay_ticks`] control ticks
//!   after it arrives; that anchors the stream, and command `s` then runs on tick
//!   `s + offset`, exactly one sequence step per tick. Early commands (a sender that streams
//!   ahead, or a burst after a stall) wait in the buffer; the arm executes them on their tick.
//! - **Missing commands.** A tick whose command is not in the buffer is *bridged*: the buffer
//!   synthesises the command as the cubic through the last four *received* commands at their
//!   sequence times (translation, and the rotation vectors relative to the newest: a
//!   constant-jerk model, one order above the FCI's constant acceleration), and that command
//!   goes through the arm's checks like any other, so the finite differences stay on a uniform
//!   1 ms grid. Only received commands are fitted, so errors of synthesised ones never feed
//!   back into the next gap. Differencing the next command over
//!   a 2 ms gap instead would misplace its velocity by half a period, and a lower-order model
//!   leaves an error that the third difference at the resumption multiplies (jerk ∝ g³ for a
//!   gap of g ticks with constant acceleration; the cubic leaves only the snap). A command that
//!   arrives after its tick has passed is dropped and counted as late.
//! - **Watchdog.** After [`StreamConfig::watchdog_ticks`] bridged ticks in a row (the arm's
//!   `watchdog_timeout`, 20 ms) the stream ends and the arm stops within its limits and holds.
//! - **Communication rule.** libfranka reports `control_command_success_rate`, the fraction
//!   of the last 100 ticks that received their command, and the controller aborts with
//!   `communication_constraints_violation` when commands keep failing to arrive (20 in a row
//!   on a real Panda) — one late packet is never an error. Here a tick counts as failed when
//!   its command is missing although the stream goes on (a later command is executed); when a
//!   command resumes the stream with the success rate below
//!   [`StreamConfig::min_success_rate`], the stream is aborted with that error. A stream that
//!   simply stops (its owner went silent) is not a communication failure: the watchdog stops
//!   it and holds.
//!
//! The buffer only decides *when* a command is executed; every executed command still goes
//! through the arm's full libfranka checks.

use dqdmp_dq::Udq;
use dqdmp_msgs::StreamStats;
use dqdmp_panda::brake::PathBrake;
use dqdmp_panda::checks::{FrankaError, Violation};
use dqdmp_panda::panda::CONTROL_PERIOD;
use nalgebra::UnitQuaternion;
use std::collections::{BTreeMap, VecDeque};

/// Ticks in libfranka's success-rate window.
pub const SUCCESS_WINDOW: usize = 100;

/// Sequence steps after a stream's first command before arrival margins count as steady:
/// a sender that streams ahead sends its first samples in one burst, whose margins grow from
/// the buffer delay by construction and say nothing about its jitter.
pub const STARTUP_STEPS: u64 = 1000;

/// Settings of a [`CommandStream`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StreamConfig {
    /// Control ticks between the arrival of a stream's first command and its execution: the
    /// jitter a sender without lead may have before its commands come late.
    pub delay_ticks: u64,
    /// A command due more than this many ticks after the next one is refused (bounds the
    /// buffer and the motion that outlives a cancelled sender).
    pub max_lead_ticks: u64,
    /// A stream resuming with a success rate below this aborts with
    /// `communication_constraints_violation`.
    pub min_success_rate: f64,
    /// Bridged ticks in a row after which the stream ends and the arm stops.
    pub watchdog_ticks: u64,
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            delay_ticks: 5,
            max_lead_ticks: 500,
            min_success_rate: 0.8,
            watchdog_ticks: 20,
        }
    }
}

/// Why a command did not enter the buffer.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum StreamRefusal {
    /// The command's tick has already run (the arm bridged it).
    #[error("late: sequence {sequence} was due before the current position {position}")]
    Late {
        /// The command's sequence.
        sequence: u64,
        /// The stream position when it arrived.
        position: u64,
    },
    /// A command with this sequence is already buffered.
    #[error("duplicate sequence {0}")]
    Duplicate(u64),
    /// The command is due too far in the future.
    #[error("sequence {sequence} is {ahead} ticks ahead (at most {max})")]
    TooFarAhead {
        /// The command's sequence.
        sequence: u64,
        /// Ticks ahead of the next tick.
        ahead: i128,
        /// The limit.
        max: u64,
    },
}

/// A stream aborted by the communication rule at the command that resumed it.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("stream aborted at sequence {sequence}: {violation}")]
pub struct StreamAbort {
    /// The sequence of the tick that found it (the resuming command's).
    pub sequence: u64,
    /// `communication_constraints_violation` and the success rate.
    pub violation: Violation,
}

/// What the arm does with the stream on one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TickCommand {
    /// No stream, or its first command is not due yet.
    Idle,
    /// Execute this world-frame pose, one control period after the previous one.
    Execute {
        /// The command's pose.
        pose: Udq,
        /// Whether the pose was extrapolated because the tick's command was missing.
        bridged: bool,
    },
    /// The stream went silent for the watchdog time: stop the arm (the stream has ended).
    Stop,
    /// The lease holder's command for this tick was not a valid pose
    /// ([`CommandStream::push_invalid`]): latch `invalid_frame` (the stream has ended).
    InvalidFrame {
        /// The command's sequence.
        sequence: u64,
    },
}

/// One arm's jitter buffer and its statistics (see the module docs).
#[derive(Clone, Debug)]
pub struct CommandStream {
    cfg: StreamConfig,
    /// `tick = sequence + offset` while a stream runs.
    offset: Option<i128>,
    /// Commands waiting for their tick; `None`: the holder's command with an invalid pose.
    buffer: BTreeMap<u64, Option<Udq>>,
    position: Option<u64>,
    last_executed: Option<u64>,
    /// The last four received and executed commands (newest last), for the extrapolation.
    history: VecDeque<(u64, Udq)>,
    /// Bridged ticks since the last received command.
    run: u64,
    /// Sequence of the stream's first command.
    first: u64,
    /// Whether `min_margin_ms` covers steady-state arrivals only.
    steady: bool,
    last_arrival: Option<f64>,
    window: VecDeque<bool>,
    window_hits: usize,
    stats: Option<StreamStats>,
    /// A stop along the buffered path in progress ([`CommandStream::brake_along`]).
    brake: Option<PathBrake>,
    /// Poses run by the last ticks of a braking stream, by sequence (the path behind it).
    ran: BTreeMap<u64, Udq>,
}

impl CommandStream {
    /// An idle stream.
    pub fn new(cfg: StreamConfig) -> Self {
        Self {
            cfg,
            offset: None,
            buffer: BTreeMap::new(),
            position: None,
            last_executed: None,
            history: VecDeque::with_capacity(4),
            run: 0,
            first: 0,
            steady: false,
            last_arrival: None,
            window: VecDeque::with_capacity(SUCCESS_WINDOW),
            window_hits: 0,
            stats: None,
            brake: None,
            ran: BTreeMap::new(),
        }
    }

    /// The stop along the path this stream is braking by, if any.
    pub fn braking(&self) -> Option<PathBrake> {
        self.brake
    }

    /// Sequences buffered ahead of the current position (0 when none).
    pub fn ahead(&self) -> u64 {
        match (self.buffer.last_key_value(), self.position) {
            (Some((&newest, _)), Some(p)) => newest.saturating_sub(p),
            _ => 0,
        }
    }

    /// Ticks since the last command arrived, on the arm's clock `now`.
    pub fn silent_ticks(&self, now: f64) -> f64 {
        self.last_arrival.map_or(0.0, |t| now - t)
    }

    /// The path the stream holds at `seq`: a buffered command, or one of the last executed.
    pub fn path_pose(&self, seq: u64) -> Option<Udq> {
        if let Some(p) = self.buffer.get(&seq) {
            return *p;
        }
        if let Some(p) = self.ran.get(&seq) {
            return Some(*p);
        }
        self.history
            .iter()
            .find(|(q, _)| *q == seq)
            .map(|(_, p)| *p)
    }

    /// Whether the buffered path moves (more than 1 µm or 10 µrad between two samples).
    pub fn path_moves(&self) -> bool {
        let mut prev: Option<Udq> = None;
        for p in self.buffer.values().flatten() {
            if let Some(q) = prev {
                let (dp, dr) = dqdmp_panda::checks::pose_difference(&q, p);
                if dp.norm() > 1e-6 || dr.norm() > 1e-5 {
                    return true;
                }
            }
            prev = Some(*p);
        }
        false
    }

    /// From `b.from` on, each tick runs the buffered path at the brake's position instead of
    /// its own command, and the stream ends at rest ([`TickCommand::Stop`]); commands still
    /// arriving are buffered but no longer change the stop. `false` (nothing changes) when
    /// the stream has run `b.from` already.
    pub fn brake_along(&mut self, b: PathBrake) -> bool {
        if self.position.is_some_and(|p| p >= b.from) || self.offset.is_none() {
            return false;
        }
        self.brake = Some(b);
        true
    }

    /// Whether a stream runs (anchored, not ended).
    pub fn is_active(&self) -> bool {
        self.offset.is_some()
    }

    /// Whether the running stream has executed a command yet.
    pub fn has_started(&self) -> bool {
        self.offset.is_some() && self.last_executed.is_some()
    }

    /// Whether the stream has started and the next tick's command is not buffered.
    pub fn is_starved(&self) -> bool {
        self.has_started()
            && self
                .position
                .is_some_and(|p| !self.buffer.contains_key(&(p + 1)))
    }

    /// The sequence the last tick stood at, while a stream runs.
    pub fn position(&self) -> Option<u64> {
        self.position
    }

    /// Statistics of the running or last stream.
    pub fn stats(&self) -> Option<StreamStats> {
        self.stats
    }

    /// Commands waiting for their tick.
    pub fn buffered(&self) -> usize {
        self.buffer.len()
    }

    /// Drops the buffered commands from `from` on, so the sender can replace them. Refused
    /// (returns the position) when the stream has already run `from`.
    pub fn truncate(&mut self, from: u64) -> Result<usize, u64> {
        if let Some(p) = self.position
            && p >= from
        {
            return Err(p);
        }
        let dropped = self.buffer.split_off(&from).len();
        Ok(dropped)
    }

    /// A command arrives. `now` is the arm's clock in ticks (fractional: tick `k` runs once
    /// `now ≥ k`); the first command of a stream anchors it.
    pub fn push(&mut self, sequence: u64, pose: Udq, now: f64) -> Result<(), StreamRefusal> {
        self.insert(sequence, Some(pose), now)
    }

    /// The lease holder's command `sequence` arrives with a pose that is not a valid frame: it
    /// takes its place in the stream like any command, and its tick latches the error (as the
    /// controller judges a command when it runs, not when the network delivered it).
    pub fn push_invalid(&mut self, sequence: u64, now: f64) -> Result<(), StreamRefusal> {
        self.insert(sequence, None, now)
    }

    fn insert(&mut self, sequence: u64, pose: Option<Udq>, now: f64) -> Result<(), StreamRefusal> {
        let next_tick = now.floor() as i128 + 1;
        let offset = match self.offset {
            Some(o) => o,
            None => {
                let o = next_tick + i128::from(self.cfg.delay_ticks) - i128::from(sequence);
                self.begin(o);
                self.first = sequence;
                o
            }
        };
        let due = i128::from(sequence) + offset;
        let margin_ms = (due as f64 - now) * CONTROL_PERIOD * 1e3;
        if let Some(position) = self.position
            && sequence <= position
        {
            self.note_margin(sequence, margin_ms, true);
            if let Some(st) = &mut self.stats {
                st.late += 1;
            }
            return Err(StreamRefusal::Late { sequence, position });
        }
        let ahead = due - next_tick;
        if ahead > i128::from(self.cfg.max_lead_ticks) {
            return Err(StreamRefusal::TooFarAhead {
                sequence,
                ahead,
                max: self.cfg.max_lead_ticks,
            });
        }
        if self.buffer.contains_key(&sequence) {
            return Err(StreamRefusal::Duplicate(sequence));
        }
        self.buffer.insert(sequence, pose);
        let first_arrival = self.last_arrival.is_none();
        self.note_margin(sequence, margin_ms, !first_arrival);
        let stats = self.stats.get_or_insert_with(StreamStats::default);
        stats.received += 1;
        if let Some(prev) = self.last_arrival {
            stats.max_arrival_gap_ms = stats
                .max_arrival_gap_ms
                .max((now - prev) * CONTROL_PERIOD * 1e3);
        }
        self.last_arrival = Some(now);
        Ok(())
    }

    /// Folds an arrival margin into `min_margin_ms`: over the whole stream until the first
    /// steady-state arrival (after [`STARTUP_STEPS`]), over steady-state arrivals from then.
    fn note_margin(&mut self, sequence: u64, margin_ms: f64, fold: bool) {
        let Some(st) = &mut self.stats else { return };
        let steady = sequence.saturating_sub(self.first) >= STARTUP_STEPS;
        if steady && !self.steady {
            self.steady = true;
            st.min_margin_ms = margin_ms;
        } else if (steady || !self.steady) && fold {
            st.min_margin_ms = st.min_margin_ms.min(margin_ms);
        } else if !fold {
            st.min_margin_ms = margin_ms;
        }
    }

    fn begin(&mut self, offset: i128) {
        self.steady = false;
        self.brake = None;
        self.ran.clear();
        self.offset = Some(offset);
        self.buffer.clear();
        self.position = None;
        self.last_executed = None;
        self.history.clear();
        self.run = 0;
        self.last_arrival = None;
        self.window.clear();
        self.window_hits = 0;
        self.stats = Some(StreamStats {
            success_rate: 1.0,
            min_success_rate: 1.0,
            ..StreamStats::default()
        });
    }

    fn record(&mut self, hit: bool) {
        if self.window.len() == SUCCESS_WINDOW && self.window.pop_front() == Some(true) {
            self.window_hits -= 1;
        }
        self.window.push_back(hit);
        if hit {
            self.window_hits += 1;
        }
    }

    /// What tick `tick` (the tick about to run) does. `Err` aborts the stream with
    /// `communication_constraints_violation` (the stream is then ended).
    pub fn next(&mut self, tick: u64) -> Result<TickCommand, StreamAbort> {
        let Some(offset) = self.offset else {
            return Ok(TickCommand::Idle);
        };
        let Ok(seq) = u64::try_from(i128::from(tick) - offset) else {
            return Ok(TickCommand::Idle);
        };
        if self.position.is_none() && self.buffer.first_key_value().is_none_or(|(s, _)| *s > seq) {
            // The first command is not due yet.
            return Ok(TickCommand::Idle);
        }
        self.position = Some(seq);
        if let Some(b) = self.brake
            && seq >= b.from
        {
            return Ok(self.braked(b, seq));
        }
        // Anything older than this tick can no longer run.
        while let Some((&s, _)) = self.buffer.first_key_value()
            && s < seq
        {
            self.buffer.pop_first();
        }
        let Some(entry) = self.buffer.remove(&seq) else {
            self.run += 1;
            if self.run > self.cfg.watchdog_ticks {
                self.end();
                return Ok(TickCommand::Stop);
            }
            let pose = self.extrapolate(seq);
            return Ok(TickCommand::Execute {
                pose,
                bridged: true,
            });
        };
        let Some(pose) = entry else {
            self.end();
            return Ok(TickCommand::InvalidFrame { sequence: seq });
        };
        let missed = std::mem::take(&mut self.run);
        for _ in 0..missed.min(SUCCESS_WINDOW as u64) {
            self.record(false);
        }
        self.record(true);
        self.last_executed = Some(seq);
        self.executed(seq, pose);
        // The window is 100 ticks from the start: ticks before the stream count as served, so
        // a new stream is judged on its losses, not on its short history.
        let rate =
            (self.window_hits + SUCCESS_WINDOW - self.window.len()) as f64 / SUCCESS_WINDOW as f64;
        if let Some(st) = &mut self.stats {
            st.executed += 1;
            st.bridged_ticks += missed;
            st.max_bridged_run = st.max_bridged_run.max(missed);
            st.success_rate = rate;
            st.min_success_rate = st.min_success_rate.min(rate);
        }
        if missed > 0 && rate < self.cfg.min_success_rate {
            self.end();
            return Err(StreamAbort {
                sequence: seq,
                violation: Violation::new(
                    FrankaError::CommunicationConstraintsViolation,
                    format!(
                        "{missed} commands missing before sequence {seq}: success rate {rate:.2} over the last {} ticks (minimum {})",
                        SUCCESS_WINDOW, self.cfg.min_success_rate
                    ),
                ),
            });
        }
        Ok(TickCommand::Execute {
            pose,
            bridged: false,
        })
    }

    /// Tick `seq` of a stop along the path: the path at the brake's position, held at rest
    /// for a few ticks, then the end of the stream.
    fn braked(&mut self, b: PathBrake, seq: u64) -> TickCommand {
        const HOLD: u64 = 5;
        if seq > b.rest_sequence() + HOLD {
            self.end();
            return TickCommand::Stop;
        }
        let s = b.position(seq);
        let Some(pose) = dqdmp_panda::brake::pose_at(|k| self.path_pose(k), s) else {
            // The path ran out (the buffer was shorter than the stop): the arm's own stop.
            self.end();
            return TickCommand::Stop;
        };
        // What the brake still reads lies at or after its position: keep that, drop the rest.
        let keep = s.floor() as u64;
        while let Some((&k, _)) = self.buffer.first_key_value()
            && k < keep
        {
            if let Some((k, Some(p))) = self.buffer.pop_first() {
                self.ran.insert(k, p);
            }
        }
        while let Some((&k, _)) = self.ran.first_key_value()
            && k < keep
        {
            self.ran.pop_first();
        }
        self.last_executed = Some(seq);
        TickCommand::Execute {
            pose,
            bridged: false,
        }
    }

    fn executed(&mut self, seq: u64, pose: Udq) {
        if self.history.len() == 4 {
            self.history.pop_front();
        }
        self.history.push_back((seq, pose));
    }

    /// The pose at `seq` of the Lagrange polynomial through the received history (cubic with
    /// four commands, lower with fewer), in sequence time.
    fn extrapolate(&self, seq: u64) -> Udq {
        let Some(&(newest, last)) = self.history.back() else {
            return Udq::identity();
        };
        // Sequence times relative to the newest command: small exact integers.
        let x: Vec<f64> = self
            .history
            .iter()
            .map(|(q, _)| -((newest - q) as f64))
            .collect();
        let at = seq.saturating_sub(newest) as f64;
        let r_last = last.rotation();
        let mut t = nalgebra::Vector3::zeros();
        let mut w = nalgebra::Vector3::zeros();
        for (i, (_, p)) in self.history.iter().enumerate() {
            let l: f64 = x
                .iter()
                .enumerate()
                .filter(|(k, _)| *k != i)
                .map(|(_, xk)| (at - xk) / (x[i] - xk))
                .product();
            t += l * p.translation();
            w += l * (p.rotation() * r_last.inverse()).scaled_axis();
        }
        Udq::from_rt(&(UnitQuaternion::from_scaled_axis(w) * r_last), &t)
    }

    /// The stream is over (the arm stopped, the lease expired, an error): the next command
    /// starts a new one. Statistics stay readable until then.
    pub fn end(&mut self) {
        self.offset = None;
        self.brake = None;
        self.ran.clear();
        self.buffer.clear();
        self.position = None;
        self.last_executed = None;
        self.history.clear();
        self.run = 0;
        self.last_arrival = None;
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// A constant-jerk screw: x = 1e-7 q³ m and a turn of 1e-7 q³ rad about z, so the
    /// extrapolation is exact.
    fn pose(seq: u64) -> Udq {
        let q = seq as f64;
        Udq::from_rt(
            &UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1e-7 * q * q * q),
            &Vector3::new(1e-7 * q * q * q, 0.2, 0.3),
        )
    }

    fn seq_of(p: &Udq) -> u64 {
        (p.translation().x / 1e-7).cbrt().round() as u64
    }

    #[derive(Debug, PartialEq)]
    enum Out {
        Idle,
        Run(u64),
        Bridged(u64),
        Stop,
        Invalid(u64),
    }

    fn run(s: &mut CommandStream, ticks: std::ops::RangeInclusive<u64>) -> Vec<Out> {
        ticks
            .map(|t| match s.next(t).unwrap() {
                TickCommand::Execute { pose, bridged } => {
                    let q = seq_of(&pose);
                    // Real or extrapolated, the pose is the stream's pose for its tick.
                    assert!(pose.dist_up_to_sign(&self::pose(q)) < 1e-12, "{q}");
                    if bridged {
                        Out::Bridged(q)
                    } else {
                        Out::Run(q)
                    }
                }
                TickCommand::Idle => Out::Idle,
                TickCommand::Stop => Out::Stop,
                TickCommand::InvalidFrame { sequence } => Out::Invalid(sequence),
            })
            .collect()
    }

    #[test]
    fn a_burst_is_spread_over_its_own_ticks() {
        let mut s = CommandStream::new(StreamConfig::default());
        // Ten commands arrive at once at t = 100.3 (a sender that stalled).
        for q in 10..20 {
            s.push(q, pose(q), 100.3).unwrap();
        }
        // Anchored: sequence 10 runs on tick 101 + 5 = 106.
        assert!(run(&mut s, 101..=105).iter().all(|o| *o == Out::Idle));
        assert_eq!(s.position(), None);
        let out = run(&mut s, 106..=115);
        assert_eq!(out, (10..20).map(Out::Run).collect::<Vec<_>>());
        assert_eq!(s.position(), Some(19));
        assert!(s.is_starved(), "20 has not arrived");
        s.push(20, pose(20), 100.3).unwrap();
        assert!(!s.is_starved());
        let st = s.stats().unwrap();
        assert_eq!(
            (st.received, st.executed, st.bridged_ticks, st.late),
            (11, 10, 0, 0)
        );
        assert_eq!(st.success_rate, 1.0);
        // The tightest command arrived 5.7 ticks before its tick.
        assert!((st.min_margin_ms - 5.7).abs() < 1e-9, "{st:?}");
        assert_eq!(st.max_arrival_gap_ms, 0.0);
    }

    #[test]
    fn missing_commands_are_bridged_with_constant_jerk() {
        let mut s = CommandStream::new(StreamConfig {
            delay_ticks: 2,
            ..StreamConfig::default()
        });
        for q in 1..5 {
            s.push(q, pose(q), q as f64 - 0.5).unwrap(); // 1 due on tick 3
        }
        // 5 and 6 are lost; 7 arrives in time.
        s.push(7, pose(7), 6.5).unwrap();
        let out = run(&mut s, 3..=9);
        assert_eq!(
            out,
            vec![
                Out::Run(1),
                Out::Run(2),
                Out::Run(3),
                Out::Run(4),
                Out::Bridged(5),
                Out::Bridged(6),
                Out::Run(7)
            ]
        );
        // A late command (its tick passed) is dropped and counted.
        assert_eq!(
            s.push(6, pose(6), 9.2),
            Err(StreamRefusal::Late {
                sequence: 6,
                position: 7
            })
        );
        let st = s.stats().unwrap();
        assert_eq!(
            (
                st.received,
                st.executed,
                st.bridged_ticks,
                st.max_bridged_run,
                st.late
            ),
            (5, 5, 2, 2, 1)
        );
        // Two of the (pre-filled) 100 ticks failed.
        assert!((st.success_rate - 0.98).abs() < 1e-12);
        // Arrival gaps 1 and 3 ticks; the late one does not count as an arrival.
        assert!((st.max_arrival_gap_ms - 3.0).abs() < 1e-9);
        assert!((st.min_margin_ms - (8.0 - 9.2)).abs() < 1e-9, "{st:?}");
    }

    #[test]
    fn a_silent_end_stops_without_a_failure_but_sparse_losses_abort() {
        // Silence after the last command: 20 extrapolated ticks, then the watchdog.
        let mut s = CommandStream::new(StreamConfig::default());
        for q in 0..50 {
            s.push(q, pose(q), q as f64).unwrap();
            s.next(q + 6).unwrap();
        }
        let out = run(&mut s, 56..=76);
        assert_eq!(
            out[..20],
            (50..70).map(Out::Bridged).collect::<Vec<_>>()[..]
        );
        assert_eq!(out[20], Out::Stop);
        assert!(!s.is_active());
        let st = s.stats().unwrap();
        assert_eq!(
            (st.executed, st.bridged_ticks, st.success_rate),
            (50, 0, 1.0)
        );
        // Every third command lost: the 21st loss (sequence 62) takes the success rate under
        // 0.8, which shows when sequence 63 resumes the stream.
        let mut s = CommandStream::new(StreamConfig::default());
        let mut err = None;
        for q in 0..300u64 {
            if q % 3 != 2 {
                s.push(q, pose(q), q as f64).unwrap();
            }
            if let Err(v) = s.next(q + 6) {
                err = Some((q, v));
                break;
            }
        }
        let (q, v) = err.expect("aborted");
        assert_eq!(
            v.violation.error,
            FrankaError::CommunicationConstraintsViolation
        );
        assert_eq!((q, v.sequence), (63, 63));
        assert!(!s.is_active());
        // 15 consecutive losses once in 100 ticks leave 0.85: bridged, no error.
        let mut s = CommandStream::new(StreamConfig::default());
        for q in 0..200u64 {
            if !(100..115).contains(&q) {
                s.push(q, pose(q), q as f64).unwrap();
            }
            s.next(q + 6).unwrap();
        }
        let st = s.stats().unwrap();
        assert_eq!((st.bridged_ticks, st.max_bridged_run), (15, 15));
        assert!((st.min_success_rate - 0.85).abs() < 1e-12, "{st:?}");
    }

    #[test]
    fn the_margin_is_judged_after_the_start_up_burst() {
        let mut s = CommandStream::new(StreamConfig::default());
        // A sender 30 samples ahead: its first 30 go out at once at t = 0.
        for q in 0..1200u64 {
            s.push(q, pose(q), q.saturating_sub(30) as f64).unwrap();
        }
        // Sequence q runs on tick q + 6; in steady state it arrives at q − 30.
        let st = s.stats().unwrap();
        assert!((st.min_margin_ms - 36.0).abs() < 1e-9, "{st:?}");
        // A short stream keeps the start-up figure (the anchoring command: 6 ticks).
        let mut s = CommandStream::new(StreamConfig::default());
        for q in 0..100u64 {
            s.push(q, pose(q), q.saturating_sub(30) as f64).unwrap();
        }
        assert!((s.stats().unwrap().min_margin_ms - 6.0).abs() < 1e-9);
    }

    #[test]
    fn an_invalid_command_waits_for_its_tick() {
        let mut s = CommandStream::new(StreamConfig {
            delay_ticks: 2,
            ..StreamConfig::default()
        });
        for q in 0..3 {
            s.push(q, pose(q), 0.5).unwrap(); // 0 due on tick 3
        }
        s.push_invalid(3, 0.5).unwrap();
        s.push(4, pose(4), 0.5).unwrap();
        assert_eq!(
            run(&mut s, 1..=6),
            vec![
                Out::Idle,
                Out::Idle,
                Out::Run(0),
                Out::Run(1),
                Out::Run(2),
                Out::Invalid(3)
            ]
        );
        assert!(!s.is_active(), "the stream ends on the invalid command");
        assert_eq!(s.buffered(), 0);
    }

    #[test]
    fn limits_and_restart() {
        let mut s = CommandStream::new(StreamConfig {
            delay_ticks: 0,
            max_lead_ticks: 10,
            ..StreamConfig::default()
        });
        s.push(100, pose(100), 0.0).unwrap(); // due on tick 1
        assert_eq!(
            s.push(100, pose(100), 0.1),
            Err(StreamRefusal::Duplicate(100))
        );
        assert!(s.push(110, pose(110), 0.1).is_ok());
        assert!(matches!(
            s.push(111, pose(111), 0.1),
            Err(StreamRefusal::TooFarAhead { ahead: 11, .. })
        ));
        assert_eq!(run(&mut s, 1..=1), vec![Out::Run(100)]);
        assert_eq!(s.buffered(), 1);
        s.end();
        assert!(!s.is_active() && s.position().is_none());
        assert_eq!(s.stats().unwrap().executed, 1, "kept after the end");
        // A new stream anchors on its own first command, whatever its sequence.
        s.push(5, pose(5), 40.2).unwrap();
        assert_eq!(run(&mut s, 41..=41), vec![Out::Run(5)]);
        assert_eq!(s.stats().unwrap().executed, 1);
    }
}
