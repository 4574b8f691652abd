//! Running a checked [`Plan`]: streaming the commands at 1 kHz, following the arms, and the
//! report.
//!
//! The stream runs on its own thread with absolute deadlines (a late tick does not delay the
//! ones after it): sample `k` of the plan goes out as command sequence `k` at
//! `t0 + (k − lead) ms`, where `lead` is how far ahead the link lets it stream
//! ([`ArmLink::lead_samples`]; the arm service buffers early commands and executes each on
//! the tick its sequence names). Streaming ahead is what makes a precomputed plan immune to a
//! late wake-up of this thread on a loaded machine: the arm still has the next samples. It
//! must not make a cancel late, so an execution that ends early (cancelled, or failed while
//! arms still hold buffered plan) stops its arms explicitly ([`crate::stop`]): two arms that
//! can both follow replace their buffered plan from a sequence just ahead ([`ArmLink::brake`])
//! and brake along their paths under one time scaling, so the object they hold keeps its
//! relative pose; otherwise (an arm latched an error, lost its lease) every arm drops its
//! buffer and brakes from the current tick on its own ([`ArmLink::stop`]), the healthy arm
//! too, instead of one running out its buffer.
//!
//! Before the first command the execution takes every arm's lease ([`ArmLink::lease`]); its
//! commands carry the lease's secret token, and the end of the execution stops or releases
//! each lease by that token.
//!
//! The execution follows every state the arms publish, each naming the command sequence its
//! tick executed (`stream_sequence`), so tracking and the relative pose between the arms are
//! judged against the plan sample that was actually executed, whatever the buffering delay. A
//! latched arm error, a lost lease or a watchdog stop fails the execution at once and stops
//! streaming; a cancel does the same. The execution ends when every arm has executed the last
//! sample. A state that would end the execution is confirmed with the arm first
//! ([`ArmLink::confirm`]): one the arm contradicts, or one claiming a command not sent yet, is
//! not the arm's and is dropped, so a forged state cannot fail an execution. The report compares what the arms did with what was planned and with the
//! demonstration, and shows the command stream's timing as the arm saw it.
//!
//! *Closed loop* ([`Job::closed`], the request's `feedback`): the rollout is not streamed
//! from the plan but computed tick by tick by a [`ClosedLoop`] on the arms' latest measured
//! poses (phase stopping, relative-pose coupling), so it lasts as long as the slowed phase
//! needs. The lead stays, shortened to at most [`FEEDBACK_LEAD_SAMPLES`]: the newest state
//! names the sequence `j` it executed, older than the command being computed by the lead,
//! so the loop is given the pose predicted from it, `x_m = c_last c_j* m_j` (the arm's
//! deviation from what it was told, carried to the latest command: a Smith predictor). The
//! loop then sees its own corrections at once and only the arms' deviations late, by the
//! lead, so a disturbance is corrected only a lead after it set in (measured here on the
//! in-process arms, which have no lead; over Zenoh undisturbed, the loop stays in its dead
//! bands and streams the open loop's commands). Every
//! command passes the planner's checks first, per command: the Cartesian check, then the
//! planner's full check (the arm's controller, IK and joint limits, [`RolloutChecker`],
//! replayed from the arm's configuration at the start), both from the arm's own model; a
//! refusal is counted and fails the execution with the stop along the paths.

use crate::arms::ArmLink;
use crate::plan::{DT, Plan};
use crate::stop::{StopInput, StopMode, StopReport};
use dqdmp_dmp::feedback::{ClosedLoop, Feedback, Tuning};
use dqdmp_dmp::io::Sample;
use dqdmp_dmp::skill::pose_error;
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::Vector3;
use dqdmp_msgs::{ArmCommand, ArmState, ExecutionState, ExecutionStatus, LeaseToken, StreamStats};
use dqdmp_panda::RolloutChecker;
use dqdmp_panda::checks::{CartesianChecker, StartTolerance};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Tracking statistics of one arm over the execution.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ArmReport {
    /// Largest position tracking error reported by the arm, m.
    pub tracking_error_max_m: f64,
    /// RMS position tracking error, m.
    pub tracking_error_rms_m: f64,
    /// Largest rotation tracking error, rad.
    pub tracking_error_max_rad: f64,
    /// RMS rotation tracking error, rad.
    pub tracking_error_rms_rad: f64,
    /// Final position error against the planned final pose, m.
    pub final_error_m: f64,
    /// The arm's latched error, if it raised one.
    pub error: Option<String>,
    /// Commands the link refused.
    pub refused_commands: u64,
    /// How the command stream reached the arm (arrival gaps, bridged and late commands,
    /// success rate), from the arm's last state of the execution; `None` for links without a
    /// transport.
    pub stream: Option<StreamStats>,
}

/// Relative pose between the two arms against the demonstration's, over the rollout.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RelativeReport {
    /// Which arm's frame the relative pose is in, and which arm it locates.
    pub frame: String,
    /// Largest position error of the measured relative pose, m.
    pub max_position_error_m: f64,
    /// Largest rotation error of the measured relative pose, rad.
    pub max_rotation_error_rad: f64,
    /// RMS position error, m.
    pub rms_position_error_m: f64,
    /// Same for the commanded (planned) relative pose, m.
    pub planned_max_position_error_m: f64,
    /// Same for the commanded relative pose, rad.
    pub planned_max_rotation_error_rad: f64,
    /// Largest position error of the measured relative pose against the skill's own (the
    /// plan's relative pose at the phase of the executed sample), m.
    pub skill_max_position_error_m: f64,
    /// Same, rad.
    pub skill_max_rotation_error_rad: f64,
}

/// What the closed loop did (executions with `feedback`).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FeedbackReport {
    /// Phase stopping gain α_e, 1/m² (`None`: off).
    pub phase_stop: Option<f64>,
    /// Relative coupling gain k_c, 1/s (`None`: off).
    pub relative: Option<f64>,
    /// Largest factor the plan's clock was slowed by (1: never).
    pub max_slowdown: f64,
    /// Time the plan advanced (its own, slowed clock) over the rollout, s.
    pub plan_time_s: f64,
    /// Corrected commands refused by the limit pre-check (the first one ends the execution).
    pub limit_refusals: u64,
    /// Largest relative error the loop saw (weighted, m: 1 rad counts as 0.1 m).
    pub max_relative_error_m: f64,
    /// Steps whose coupling term was saturated.
    pub saturated_steps: u64,
}

/// One point of the relative pose error over an execution ([`Job::trace`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RelativePoint {
    /// Command sequence executed (ms from the start of the stream).
    pub sequence: u64,
    /// Position error of the measured relative pose against the skill's, m.
    pub position_m: f64,
    /// Rotation error, rad.
    pub rotation_rad: f64,
}

/// The report of a finished execution.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Report {
    /// Skill name.
    pub skill: String,
    /// Skill version.
    pub version: u32,
    /// Time scaling used.
    pub tau: f64,
    /// `current` or `transform`.
    pub start: String,
    /// Final state name.
    pub state: String,
    /// Wall-clock duration of the streaming, s.
    pub duration_s: f64,
    /// Planned duration (approach + rollout + settling), s.
    pub planned_duration_s: f64,
    /// Duration of the approach to the start, s.
    pub approach_s: f64,
    /// Commands sent per arm.
    pub commands: usize,
    /// How far ahead of its execution tick each command was sent, ms.
    pub lead_ms: f64,
    /// Latest a command went out after its send time, ms (real-time links only): the
    /// sender's own jitter, which the lead and the arm's buffer absorb.
    pub max_tick_lateness_ms: f64,
    /// Per-arm tracking.
    pub arms: BTreeMap<String, ArmReport>,
    /// Two-arm skills: relative pose against the demonstration.
    pub relative_pose: Option<RelativeReport>,
    /// Arm errors, as `arm: error`.
    pub arm_errors: Vec<String>,
    /// The closed loop, when the execution ran with feedback.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub feedback: Option<FeedbackReport>,
    /// How the arms stopped, when the execution ended early.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stop: Option<StopReport>,
    /// The relative pose error per executed sample of the rollout, when [`Job::trace`] asked
    /// for it (experiments; not stored).
    #[serde(skip)]
    pub relative_trace: Vec<RelativePoint>,
}

/// Lead of a closed-loop execution at most, samples (100 ms): a disturbance is seen only a
/// lead after it set in (see the module docs and the README), so the lead is shorter than
/// [`crate::arms::DEFAULT_LEAD_SAMPLES`]; still with the arm's 5 ms buffer and 20 ms of
/// bridging a sender stall of 125 ms, most of what a loaded 2-core machine shows, is absorbed.
pub const FEEDBACK_LEAD_SAMPLES: usize = 100;

/// Dead bands and bounds of the executor's closed loop: [`Tuning::default`] with a 2 mm
/// phase-stop band, since the loop is given the tracking error against the very command the
/// arm executed (the lead and transport are taken out, [`Tuning::lag_s`] is 0) and the
/// simulated and real arms follow within a millimetre at the skills' speeds; a 1 mm relative
/// band, over which the two arms' tracking differs at fast skills (a 2 s foam: 0.5 mm), so an
/// undisturbed execution is the open loop's; the plan's clock rate filtered at 40 rad/s; and
/// a share of the relative correction that comes back over 1 s to an arm that was let go.
///
/// The clock filter: a plan that stops or resumes at once asks the arms for a step of
/// velocity; at 40 rad/s a stop takes about 0.05 s and asks at most 14.7 and 1600 times the
/// plan's speed of acceleration and jerk (8.8 rad/s² and 960 rad/s³ at 0.6 rad/s, a third and
/// a thirteenth of the Panda's Cartesian limits). Slower is worse for a held arm: the plan,
/// and the held arm's command with it, runs on while the rate comes down, and all of that
/// the other arm must follow with its bounded correction, and undo again when the held arm
/// is let go and catches up at its own rate. With α_e = 1e7 the foam's held arm
/// (`dqdmp experiment disturbance`) has its relative error cut 9.7× at 20 rad/s, 12.9× at 30
/// and 13.7× at 40 (coupled; decoupled 9.7×, 11.1×, 12.5×).
///
/// The share's recovery ([`Tuning::share_recovery_s`]): an arm just let go catches up at its
/// controller's rate and lags any command that accelerates hard; taking back its share the
/// moment it is inside the band made its command accelerate under [`DEVIATION_LIMITS`], it
/// fell behind, lost the share, and so on every 0.15 s, which kept the plan slowed for 8 s
/// after a 0.6 s hold. 1 s is many such periods and the time the plan needs to get back to
/// speed, and short against a skill; the share still falls at once.
pub const FEEDBACK_TUNING: Tuning = Tuning {
    rot_scale_m: 0.1,
    lag_s: 0.0,
    phase_stop_band_m: 2e-3,
    relative_band_m: 1e-3,
    max_offset_m: 0.05,
    max_offset_rad: 0.3,
    clock_filter_rad_s: 40.0,
    share_recovery_s: 1.0,
};

/// The library's options for the request's gains, with the executor's tuning.
pub fn feedback_of(phase_stop: Option<f64>, relative: Option<f64>) -> Feedback {
    Feedback {
        phase_stop,
        relative,
        tuning: FEEDBACK_TUNING,
        ..Feedback::default()
    }
}

/// A closed-loop rollout, for [`Job::closed`].
#[derive(Debug, Clone)]
pub struct ClosedPlan {
    /// The loop, at rest at the rollout's start (the plan's sample `approach_len`).
    pub closed: ClosedLoop,
    /// Per arm, the loop's frame in the world (its poses are left-multiplied by it).
    pub frames: Vec<Udq>,
}

/// Linear-in-screw interpolation of a sample list at time `t` (clamped to its ends).
pub fn interpolate(samples: &[Sample], t: f64) -> Option<Udq> {
    let first = samples.first()?;
    let last = samples.last()?;
    if t <= first.t {
        return Some(first.pose);
    }
    if t >= last.t {
        return Some(last.pose);
    }
    let i = samples.partition_point(|s| s.t <= t);
    let (a, b) = (&samples[i - 1], &samples[i]);
    let u = (t - a.t) / (b.t - a.t);
    Some(a.pose.sclerp(&b.pose, u))
}

/// The relative pose `a⁻¹ b`.
pub fn relative(a: &Udq, b: &Udq) -> Udq {
    a.conj() * *b
}

/// The shared, observable state of one execution.
#[derive(Debug)]
pub struct ExecHandle {
    /// Current status.
    pub status: Mutex<ExecutionStatus>,
    /// Set to cancel.
    pub cancel: AtomicBool,
}

impl ExecHandle {
    /// A pending execution.
    pub fn new(id: &str, skill: &str, version: u32) -> Arc<Self> {
        Arc::new(Self {
            status: Mutex::new(ExecutionStatus {
                id: id.to_owned(),
                skill: skill.to_owned(),
                version,
                state: ExecutionState::Pending,
                progress: 0.0,
                message: "planned".into(),
                report_json: None,
            }),
            cancel: AtomicBool::new(false),
        })
    }

    /// A copy of the status.
    pub fn snapshot(&self) -> ExecutionStatus {
        self.status
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    pub(crate) fn update(&self, f: impl FnOnce(&mut ExecutionStatus)) {
        f(&mut self.status.lock().unwrap_or_else(|p| p.into_inner()));
    }
}

/// Everything the streaming thread needs.
#[derive(Debug)]
pub struct Job {
    /// Execution id.
    pub id: String,
    /// Skill name and version.
    pub skill: String,
    /// Version.
    pub version: u32,
    /// `current` or `transform`.
    pub start: String,
    /// Arm names in skill order.
    pub arms: Vec<String>,
    /// The checked plan.
    pub plan: Plan,
    /// Demonstration samples per arm (skill order), times from 0, for the relative-pose report.
    pub demo: Vec<Vec<Sample>>,
    /// The rollout computed on the measured arm poses instead of the plan's (`None`: open
    /// loop, the plan's streams as they are).
    pub closed: Option<ClosedPlan>,
    /// Record [`Report::relative_trace`].
    pub trace: bool,
    /// How the arms stop when the execution ends early ([`crate::stop`]).
    pub stop: StopMode,
}

/// Where the commands of each sequence come from: the plan, or the closed loop's record.
#[derive(Clone, Copy)]
enum Streams<'a> {
    Planned(&'a Plan),
    Closed(&'a ClosedRun),
}

impl Streams<'_> {
    /// The command sent (or planned) as sequence `k` of arm `a`.
    fn command(&self, a: usize, k: usize) -> Option<Udq> {
        match self {
            Self::Planned(p) => p.streams.get(a)?.get(k).copied(),
            Self::Closed(c) => c.sent.get(a)?.get(k).copied(),
        }
    }

    /// Time of the demonstration that sequence `k` stands for (`None`: the approach).
    fn demo_time(&self, k: usize, plan: &Plan) -> Option<f64> {
        if k < plan.approach_len {
            return None;
        }
        match self {
            Self::Planned(_) => Some((k - plan.approach_len) as f64 * DT / plan.tau),
            Self::Closed(c) => c.plan_t.get(k).map(|t| t / plan.tau),
        }
    }

    /// The skill's relative pose of two arms at the phase of sequence `k`.
    fn skill_relative(&self, k: usize) -> Option<Udq> {
        match self {
            Self::Planned(p) => Some(relative(
                p.streams.first()?.get(k)?,
                p.streams.get(1)?.get(k)?,
            )),
            Self::Closed(c) => c.skill_rel.get(k).copied(),
        }
    }
}

/// How a closed-loop command's correction (its deviation from the plan at the loop's phase)
/// may change: at most
/// [`DEVIATION_LIMITS`] of acceleration and jerk, translation (m/s², m/s³) and rotation
/// (rad/s², rad/s³), on top of the plan's own motion (which passed the full check).
///
/// The loop's commands can change their velocity within a step (the phase stops; the
/// coupling, at a gain of hundreds per second, passes on every kink of the other arm's
/// motion), and the Panda refuses a joint acceleration above 7.5-20 rad/s² and a jerk above
/// 3750-10 000 rad/s³. The deviation is followed exactly while it stays within these limits
/// (no lag: a smooth correction goes out as computed) and within them otherwise, catching up
/// critically damped at [`DEVIATION_CATCH_UP_RAD_S`]. The loop is closed on its own commands
/// before this stage (the Smith prediction carries the arm's deviation from what it was
/// sent), so a limited deviation does not enter the loop's stability, only how soon a
/// correction arrives.
pub const DEVIATION_LIMITS: [f64; 4] = [2.0, 1000.0, 4.0, 2000.0];

/// Rate at which a limited deviation catches up with the loop's, rad/s.
pub const DEVIATION_CATCH_UP_RAD_S: f64 = 60.0;

/// The deviation `(rotation vector, translation)` in the world of a command from the plan's
/// pose at the loop's phase (the coupling's correction), followed within [`DEVIATION_LIMITS`].
#[derive(Debug, Clone, Copy, Default)]
struct Smoother {
    x: [Vector3<f64>; 2],
    v: [Vector3<f64>; 2],
    a: [Vector3<f64>; 2],
    /// The input's last two values, for its velocity and acceleration.
    last: [[Vector3<f64>; 2]; 2],
    active: bool,
}

impl Smoother {
    fn apply(&mut self, command: &Udq, open: &Udq) -> Udq {
        let (qc, qo) = (command.rotation(), open.rotation());
        let mut dq = (qc * qo.inverse()).into_inner();
        if dq.w < 0.0 {
            dq = -dq;
        }
        let input = [
            dqdmp_dmp::transform::quat_log2(&dq),
            command.translation() - open.translation(),
        ];
        if !self.active && input == [Vector3::zeros(); 2] {
            // The open loop, bit for bit.
            return *open;
        }
        self.active = true;
        let w = DEVIATION_CATCH_UP_RAD_S;
        for part in 0..2 {
            let (i0, i1, i2) = (input[part], self.last[0][part], self.last[1][part]);
            let v_prev = (i1 - i2) / DT;
            let a_in = (i0 - 2.0 * i1 + i2) / (DT * DT);
            // The input's own step (exact while on track), plus a critically damped catch-up
            // of what it is behind.
            let mut a = a_in + w * w * (i1 - self.x[part]) + 2.0 * w * (v_prev - self.v[part]);
            let (a_max, j_max) = (
                DEVIATION_LIMITS[2 * (1 - part)],
                DEVIATION_LIMITS[2 * (1 - part) + 1],
            );
            let da = a - self.a[part];
            let dn = da.norm();
            if dn > j_max * DT {
                a = self.a[part] + da * (j_max * DT / dn);
            }
            let an = a.norm();
            if an > a_max {
                a *= a_max / an;
            }
            self.a[part] = a;
            self.v[part] += a * DT;
            self.x[part] += self.v[part] * DT;
        }
        self.last[1] = self.last[0];
        self.last[0] = input;
        let rot = dqdmp_dmp::transform::quat_exp2(&self.x[0]) * qo;
        Udq::from_rt(&rot, &(open.translation() + self.x[1]))
    }
}

/// Most samples a closed-loop stream of a plan of `n` samples may send.
fn closed_limit(n: usize) -> usize {
    2 * n + 10_000
}

/// A closed-loop rollout while it runs: the loop, the limit checkers, and the record of what
/// was sent.
struct ClosedRun {
    closed: ClosedLoop,
    frames: Vec<Udq>,
    /// Per arm: the planner's Cartesian check, the world-to-base transform, the start
    /// tolerance, and the pose the first command is judged against.
    checks: Vec<(CartesianChecker, Udq, StartTolerance, Udq)>,
    /// Per arm, the planner's full check (the arm's controller, IK and joint limits, from the
    /// arm's configuration at the start) given each command as it goes out: a corrected
    /// stream passes exactly when the planner's check would have passed it whole.
    joints: Vec<RolloutChecker>,
    /// Commands sent, per arm, by sequence (world).
    sent: Vec<Vec<Udq>>,
    /// Plan time (slowed clock) per sequence, s (0 through the approach).
    plan_t: Vec<f64>,
    /// The skill's relative pose per sequence (two arms).
    skill_rel: Vec<Udq>,
    /// Scratch: measured poses in the loop's frames, and this tick's commands.
    measured: Vec<Udq>,
    next: Vec<Udq>,
    /// The loop's own commands (world) by sequence, before the smoothing: what the loop
    /// believes the arms were told.
    /// Per arm `[k − 2, k − 1]` of them (only these are needed).
    raw: Vec<[Udq; 2]>,
    /// Per arm, the smoothing of the deviation from the open-loop plan.
    smooth: Vec<Smoother>,
    report: FeedbackReport,
    /// Plan time at which the rollout may end (the planner's nominal length), and by which
    /// it ends (with the planner's settling tail), s.
    end_from: f64,
    end_by: f64,
}

impl ClosedRun {
    fn new(c: ClosedPlan, job: &Job, link: &dyn ArmLink) -> Result<Self, String> {
        let n_arms = job.arms.len();
        let mut checks = Vec::with_capacity(n_arms);
        let mut joints = Vec::with_capacity(n_arms);
        for (a, arm) in job.arms.iter().enumerate() {
            let m = link
                .model(arm)
                .ok_or_else(|| format!("no model of arm {arm} for the limit check"))?;
            let (state, _) = link
                .latest(arm)
                .ok_or_else(|| format!("no state of arm {arm} for the limit check"))?;
            joints.push(
                RolloutChecker::new(&m.config, &state.q, &m.base)
                    .map_err(|e| format!("limit check of arm {arm}: {e}"))?,
            );
            let first = job.plan.streams[a]
                .first()
                .copied()
                .ok_or_else(|| "empty plan".to_owned())?;
            checks.push((
                CartesianChecker::new(m.config.cartesian_limits),
                m.base.conj(),
                m.config.start_tolerance,
                first,
            ));
        }
        let planned = job.plan.streams.first().map_or(0, Vec::len);
        // No client number sizes this: the plan's own length, already bounded.
        let cap = planned;
        let tau = job.plan.tau;
        let feedback = *c.closed.feedback();
        Ok(Self {
            end_from: job.plan.rollout_len as f64 * DT,
            end_by: job.plan.rollout_len as f64 * DT + 3.0 * tau,
            closed: c.closed,
            frames: c.frames,
            checks,
            joints,
            sent: (0..n_arms).map(|_| Vec::with_capacity(cap)).collect(),
            raw: job
                .plan
                .streams
                .iter()
                .map(|s| {
                    let first = s.first().copied().unwrap_or_else(Udq::identity);
                    [first, first]
                })
                .collect(),
            smooth: vec![Smoother::default(); n_arms],
            plan_t: Vec::with_capacity(cap),
            skill_rel: Vec::with_capacity(if n_arms == 2 { cap } else { 0 }),
            measured: vec![Udq::identity(); n_arms],
            next: vec![Udq::identity(); n_arms],
            report: FeedbackReport {
                phase_stop: feedback.phase_stop,
                relative: feedback.relative,
                max_slowdown: 1.0,
                ..FeedbackReport::default()
            },
        })
    }

    /// Computes the commands of sequence `k` into `self.next` from the latest measured
    /// `(sequence, pose)` of every arm; `Ok(false)` once the rollout has ended (nothing to
    /// send), `Err` with the refusal when a command breaks the limits.
    fn advance(
        &mut self,
        k: usize,
        plan: &Plan,
        latest: &[Option<(u64, Udq)>],
        arms: &[String],
    ) -> Result<bool, String> {
        let ap = plan.approach_len;
        if k < ap {
            for (a, next) in self.next.iter_mut().enumerate() {
                *next = plan.streams[a][k];
            }
        } else {
            if k > ap {
                if self.closed.plan_time() >= self.end_by - 0.5 * DT
                    || (self.closed.plan_time() >= self.end_from - 0.5 * DT && self.settled(k))
                {
                    return Ok(false);
                }
                for (a, m) in self.measured.iter_mut().enumerate() {
                    // The loop compares the plan's next step with this pose: the last command
                    // carried one step on at its last velocity (second order: a plan at
                    // 1 m/s² moves 1 µm off it), so an arm that follows shows no error.
                    let [before, last] = self.raw[a];
                    let last = if k >= 2 {
                        last * (before.conj() * last)
                    } else {
                        last
                    };
                    let x = match latest[a] {
                        // The arm's deviation from the command it executed, carried on.
                        Some((j, pose)) if (j as usize) < k => {
                            last * (self.sent[a][j as usize].conj() * pose)
                        }
                        _ => last,
                    };
                    *m = self.frames[a].conj() * x;
                }
                self.closed
                    .step(&self.measured, DT)
                    .map_err(|e| format!("closed loop: {e}"))?;
                let info = self.closed.info();
                self.report.max_slowdown = self.report.max_slowdown.max(info.slowdown);
                let e = &info.relative_err;
                let rho = FEEDBACK_TUNING.rot_scale_m;
                self.report.max_relative_error_m = self
                    .report
                    .max_relative_error_m
                    .max((e.v.norm_squared() + rho * rho * e.w.norm_squared()).sqrt());
                self.report.saturated_steps += u64::from(info.saturated);
            }
            for ((next, c), f) in self
                .next
                .iter_mut()
                .zip(self.closed.commands())
                .zip(&self.frames)
            {
                *next = *f * *c;
            }
        }
        for (a, (next, raw)) in self.next.iter_mut().zip(&mut self.raw).enumerate() {
            *raw = [raw[1], *next];
            if k >= ap {
                let base = self.frames[a] * self.closed.plan()[a];
                *next = self.smooth[a].apply(next, &base);
            }
        }
        for (a, (((checker, base_inv, tol, first), joints), next)) in self
            .checks
            .iter_mut()
            .zip(&mut self.joints)
            .zip(&self.next)
            .enumerate()
        {
            // The cheap Cartesian check first, then the replay through the IK.
            let checked = checker
                .check(&(*base_inv * *next), &(*base_inv * *first), DT, tol)
                .and_then(|_| joints.check(next));
            if let Err(v) = checked {
                self.report.limit_refusals += 1;
                tracing::warn!(arm = %arms[a], sequence = k, error = %v, "corrected command refused by the limit check");
                return Err(format!(
                    "the corrected command {k} of arm {} breaks the arm limits ({}): {}; stopped",
                    arms[a],
                    v.error.name(),
                    v.detail
                ));
            }
        }
        let plan_t = if k < ap { 0.0 } else { self.closed.plan_time() };
        self.report.plan_time_s = plan_t;
        self.plan_t.push(plan_t);
        for (s, next) in self.sent.iter_mut().zip(&self.next) {
            s.push(*next);
        }
        if self.next.len() == 2 {
            let reference = if k < ap {
                relative(&self.next[0], &self.next[1])
            } else {
                let p = self.closed.plan();
                relative(&(self.frames[0] * p[0]), &(self.frames[1] * p[1]))
            };
            self.skill_rel.push(reference);
        }
        Ok(true)
    }

    /// The planner's end of the settling tail (every arm below 2 mm/s and 5 mrad/s), and every
    /// correction (and its smoothing) back within 0.1 mm and 1 mrad of the plan.
    fn settled(&self, k: usize) -> bool {
        k >= 2
            && self.sent.iter().enumerate().all(|(a, s)| {
                let (dp, dr) = pose_error(&s[k - 1], &s[k - 2]);
                let (cp, cr) = pose_error(&self.closed.commands()[a], &self.closed.plan()[a]);
                let (fp, fr) = pose_error(&s[k - 1], &self.raw[a][1]);
                dp / DT < 2e-3 && dr / DT < 5e-3 && cp.max(fp) < 1e-4 && cr.max(fr) < 1e-3
            })
    }
}

/// What the execution learns from the arms' states.
struct Monitor<'a> {
    job: &'a Job,
    owner: &'a str,
    two: bool,
    sums: Vec<(f64, f64, usize)>,
    reports: Vec<ArmReport>,
    /// Per arm: the last executed sequence seen, and whether a state of ours was seen.
    position: Vec<Option<u64>>,
    seen: Vec<bool>,
    last: Vec<Option<ArmState>>,
    /// Measured poses by sequence, waiting for the other arm's state of the same tick.
    pending: Vec<BTreeMap<u64, Udq>>,
    rel: RelativeReport,
    rel_sum: f64,
    rel_n: usize,
    /// States that would have ended the execution but that the arm itself contradicted, or
    /// that claim a command not sent yet: not the arm's (forged or misrouted), dropped.
    forged: u64,
    /// Length of the stream: the plan's, or (closed loop) unknown until it has ended.
    n: u64,
    /// Per arm: the newest executed sequence of ours and the pose measured on its tick.
    latest: Vec<Option<(u64, Udq)>>,
    trace: Vec<RelativePoint>,
}

impl<'a> Monitor<'a> {
    fn new(job: &'a Job, owner: &'a str) -> Self {
        let n_arms = job.arms.len();
        let two = n_arms == 2 && job.demo.len() == 2;
        Self {
            job,
            owner,
            two,
            sums: vec![(0.0, 0.0, 0); n_arms],
            reports: vec![ArmReport::default(); n_arms],
            position: vec![None; n_arms],
            seen: vec![false; n_arms],
            last: vec![None; n_arms],
            pending: vec![BTreeMap::new(); n_arms],
            rel: RelativeReport {
                frame: if two {
                    format!("{} in {}", job.arms[1], job.arms[0])
                } else {
                    String::new()
                },
                ..RelativeReport::default()
            },
            rel_sum: 0.0,
            rel_n: 0,
            forged: 0,
            n: if job.closed.is_some() {
                u64::MAX
            } else {
                job.plan.streams.first().map_or(0, Vec::len) as u64
            },
            latest: vec![None; n_arms],
            trace: Vec::new(),
        }
    }

    /// Why an arm could not follow a stop along the path: it latched an error, its stream
    /// ended, or another owner holds it (`None`: every arm follows its stream).
    fn cannot_follow(&self, link: &dyn ArmLink) -> Option<String> {
        for (a, arm) in self.job.arms.iter().enumerate() {
            if let Some(e) = &self.reports[a].error {
                return Some(format!("arm {arm} latched {e}"));
            }
            // The newest state too: a refused command may have latched an error that no
            // state followed yet.
            if let Some(e) = link.latest(arm).and_then(|(s, _)| s.error) {
                return Some(format!("arm {arm} latched {e}"));
            }
            match &self.last[a] {
                Some(st) if st.error.is_some() => {
                    return Some(format!("arm {arm} is in error"));
                }
                Some(st) if st.owner.as_deref() != Some(self.owner) => {
                    return Some(format!("arm {arm} is not leased by this execution"));
                }
                Some(st) if st.stream_sequence.is_none() => {
                    return Some(format!("arm {arm} has ended its command stream"));
                }
                _ => {}
            }
        }
        None
    }

    /// The lowest sequence every arm has executed.
    fn executed(&self) -> Option<u64> {
        self.position.iter().copied().min().flatten()
    }

    /// Takes the arms' new states (`sent`: commands sent so far); `Err` ends the execution.
    fn absorb(
        &mut self,
        link: &dyn ArmLink,
        sent: u64,
        streams: Streams<'_>,
    ) -> Result<(), (ExecutionState, String)> {
        let n = self.n;
        for a in 0..self.job.arms.len() {
            for st in link.take_states(&self.job.arms[a]) {
                // No arm executes a command before it was sent.
                if st.owner.as_deref() == Some(self.owner)
                    && st.stream_sequence.is_some_and(|q| q >= sent)
                {
                    self.forged += 1;
                    continue;
                }
                // A fault is believed only when the arm itself confirms it; a recent answer may
                // dismiss one, but only a fresh one confirms it.
                if self.ends(a, &st, n) {
                    let arm = &self.job.arms[a];
                    let dismissed = |c: Option<ArmState>| c.is_some_and(|c| !self.ends(a, &c, n));
                    if dismissed(link.confirm(arm, false)) || dismissed(link.confirm(arm, true)) {
                        self.forged += 1;
                        continue;
                    }
                }
                self.state(a, st, n)?;
            }
        }
        if self.two {
            self.pair(streams);
        }
        Ok(())
    }

    /// Whether `st` would end the execution (an error, another owner, a stream that stopped
    /// short): such a state is confirmed with the arm before it does.
    fn ends(&self, a: usize, st: &ArmState, n: u64) -> bool {
        let ours = st.owner.as_deref() == Some(self.owner);
        st.error.is_some()
            || (!ours && self.seen[a])
            || (ours && st.stream_sequence.is_none() && self.position[a].is_some_and(|p| p + 1 < n))
    }

    fn state(&mut self, a: usize, st: ArmState, n: u64) -> Result<(), (ExecutionState, String)> {
        let arm = &self.job.arms[a];
        if let Some(e) = &st.error {
            self.reports[a].error = Some(e.clone());
            self.last[a] = Some(st.clone());
            return Err((
                ExecutionState::Failed,
                format!("arm {arm} stopped with {e}"),
            ));
        }
        let ours = st.owner.as_deref() == Some(self.owner);
        if !ours {
            if self.seen[a] {
                return Err((
                    ExecutionState::Failed,
                    format!(
                        "arm {arm} was taken over by {}",
                        st.owner.as_deref().unwrap_or("nobody (lease expired)")
                    ),
                ));
            }
            // A state from before our first command arrived.
            return Ok(());
        }
        self.seen[a] = true;
        match st.stream_sequence {
            Some(q) if q < n => {
                let s = &mut self.sums[a];
                s.0 += st.tracking_error_m * st.tracking_error_m;
                s.1 += st.tracking_error_rad * st.tracking_error_rad;
                s.2 += 1;
                let r = &mut self.reports[a];
                r.tracking_error_max_m = r.tracking_error_max_m.max(st.tracking_error_m);
                r.tracking_error_max_rad = r.tracking_error_max_rad.max(st.tracking_error_rad);
                self.position[a] = Some(self.position[a].map_or(q, |p| p.max(q)));
                if self.latest[a].is_none_or(|(l, _)| q >= l) {
                    self.latest[a] = Some((q, st.pose));
                }
                if self.two {
                    self.pending[a].insert(q, st.pose);
                }
            }
            // Holding the last sample after the plan (extrapolated at rest).
            Some(_) => {}
            None => {
                if self.position[a].is_some_and(|p| p + 1 < n) {
                    self.last[a] = Some(st.clone());
                    return Err((
                        ExecutionState::Failed,
                        format!(
                            "arm {arm} stopped the stream at sequence {} of {n}: its commands came too late (watchdog)",
                            self.position[a].unwrap_or(0)
                        ),
                    ));
                }
            }
        }
        self.reports[a].stream = st.stream;
        self.last[a] = Some(st);
        Ok(())
    }

    /// Relative pose of states of one tick (same sequence) against the demonstration.
    fn pair(&mut self, streams: Streams<'_>) {
        let job = self.job;
        let common: Vec<u64> = self.pending[0]
            .keys()
            .filter(|q| self.pending[1].contains_key(q))
            .copied()
            .collect();
        for q in common {
            let (Some(m0), Some(m1)) = (self.pending[0].remove(&q), self.pending[1].remove(&q))
            else {
                continue;
            };
            let k = q as usize;
            let Some(td) = streams.demo_time(k, &job.plan) else {
                continue;
            };
            let measured = relative(&m0, &m1);
            if let Some(skill) = streams.skill_relative(k) {
                let (sp, sr) = pose_error(&measured, &skill);
                let rel = &mut self.rel;
                rel.skill_max_position_error_m = rel.skill_max_position_error_m.max(sp);
                rel.skill_max_rotation_error_rad = rel.skill_max_rotation_error_rad.max(sr);
                if job.trace {
                    self.trace.push(RelativePoint {
                        sequence: q,
                        position_m: sp,
                        rotation_rad: sr,
                    });
                }
            }
            if let (Some(d0), Some(d1), Some(c0), Some(c1)) = (
                interpolate(&job.demo[0], td),
                interpolate(&job.demo[1], td),
                streams.command(0, k),
                streams.command(1, k),
            ) {
                let want = relative(&d0, &d1);
                let planned = relative(&c0, &c1);
                let (pp, pr) = pose_error(&planned, &want);
                let rel = &mut self.rel;
                rel.planned_max_position_error_m = rel.planned_max_position_error_m.max(pp);
                rel.planned_max_rotation_error_rad = rel.planned_max_rotation_error_rad.max(pr);
                let (mp, mr) = pose_error(&measured, &want);
                rel.max_position_error_m = rel.max_position_error_m.max(mp);
                rel.max_rotation_error_rad = rel.max_rotation_error_rad.max(mr);
                self.rel_sum += mp * mp;
                self.rel_n += 1;
            }
        }
        // A state whose partner was dropped in transit never pairs: forget it after a while.
        let horizon = self.executed().unwrap_or(0).saturating_sub(1000);
        for p in &mut self.pending {
            p.retain(|q, _| *q >= horizon);
        }
    }
}

/// Arm `a`'s commanded path by sequence: the commands sent (`0..sent`), then the plan's
/// continuation (open loop: the plan; closed loop: the plan from the loop's phase, carried by
/// the last command's offset from it), held at its last sample.
fn commanded_path<'a>(
    job: &'a Job,
    closed: Option<&'a ClosedRun>,
    a: usize,
    sent: usize,
) -> Box<dyn Fn(u64) -> Option<Udq> + 'a> {
    let plan = &job.plan.streams[a];
    match closed {
        None => Box::new(move |k| {
            let last = plan.len().checked_sub(1)?;
            plan.get((k as usize).min(last)).copied()
        }),
        Some(c) => {
            let record = &c.sent[a];
            let n = record.len().min(sent);
            // The plan sample at the loop's phase of the last command, and the command's
            // offset from it (the loop's correction, held).
            let anchor = n.checked_sub(1).and_then(|j| {
                let t = c.plan_t.get(j).copied().unwrap_or(0.0);
                let i = (job.plan.approach_len + (t / DT).round() as usize)
                    .min(plan.len().checked_sub(1)?);
                Some((j, i, record[j] * plan[i].conj()))
            });
            Box::new(move |k| {
                let k = k as usize;
                if k < n {
                    return record.get(k).copied();
                }
                let (j, i, offset) = anchor?;
                let last = plan.len().checked_sub(1)?;
                Some(offset * plan[(i + (k - j)).min(last)])
            })
        }
    }
}

/// Takes the lease of every arm of `job` for `owner`; on a refusal the ones taken are
/// released again.
fn lease_arms(
    job: &Job,
    link: &dyn ArmLink,
    owner: &str,
) -> Result<Vec<Option<LeaseToken>>, String> {
    let mut tokens = Vec::with_capacity(job.arms.len());
    for arm in &job.arms {
        match link.lease(arm, owner) {
            Ok(t) => tokens.push(Some(t)),
            Err(e) => {
                for (a, t) in job.arms.iter().zip(&tokens) {
                    if let Some(t) = t {
                        link.release(a, t);
                    }
                }
                return Err(format!("arm {arm} refused the lease: {e}"));
            }
        }
    }
    Ok(tokens)
}

/// Runs `job` to its end on the calling thread; `on_progress` is called about 10 times a
/// second and once with the final status, before the handle shows it.
pub fn run(
    mut job: Job,
    link: Arc<dyn ArmLink>,
    handle: Arc<ExecHandle>,
    on_progress: &dyn Fn(&ExecutionStatus),
) -> Report {
    let owner = format!("skill/{}", job.id);
    let n = job.plan.streams.first().map_or(0, Vec::len);
    let realtime = link.realtime();
    let closed_plan = job.closed.take();
    let is_closed = closed_plan.is_some();
    let lead = match (realtime, is_closed) {
        (false, _) => 0,
        (true, false) => link.lead_samples(),
        (true, true) => link.lead_samples().min(FEEDBACK_LEAD_SAMPLES),
    };
    // Put back (without the loop) so the monitor knows the stream's length is open.
    let mut closed: Option<ClosedRun> = None;
    let mut closed_err = None;
    if let Some(c) = closed_plan {
        job.closed = Some(ClosedPlan {
            closed: c.closed.clone(),
            frames: c.frames.clone(),
        });
        match ClosedRun::new(c, &job, link.as_ref()) {
            Ok(r) => closed = Some(r),
            Err(e) => closed_err = Some(e),
        }
    }
    for arm in &job.arms {
        // States from before this execution.
        drop(link.take_states(arm));
    }
    handle.update(|s| {
        s.state = ExecutionState::Running;
        s.message = format!("running at tau = {}", job.plan.tau);
    });
    on_progress(&handle.snapshot());
    let mut report = Report {
        skill: job.skill.clone(),
        version: job.version,
        tau: job.plan.tau,
        start: job.start.clone(),
        planned_duration_s: n as f64 * DT,
        approach_s: job.plan.approach_len as f64 * DT,
        lead_ms: lead as f64 * DT * 1e3,
        ..Report::default()
    };
    let mut mon = Monitor::new(&job, &owner);
    let t0 = Instant::now();
    let mut outcome: Result<(), (ExecutionState, String)> = Ok(());
    let tokens = match closed_err {
        Some(e) => {
            outcome = Err((ExecutionState::Failed, e));
            vec![None; job.arms.len()]
        }
        None => match lease_arms(&job, link.as_ref(), &owner) {
            Ok(t) => t,
            Err(e) => {
                outcome = Err((ExecutionState::Failed, e));
                vec![None; job.arms.len()]
            }
        },
    };
    let mut sent = 0usize;
    // Per arm, the commands it took (`0..accepted`): one arm may have taken the tick's command
    // that the other refused.
    let mut accepted = vec![0u64; job.arms.len()];
    let mut last_progress = Instant::now();
    let mut progress = |mon: &Monitor<'_>, force: bool| {
        if force || last_progress.elapsed() >= Duration::from_millis(100) {
            last_progress = Instant::now();
            let p = mon
                .executed()
                .map_or(0.0, |q| (q + 1) as f64 / n.max(1) as f64);
            handle.update(|s| s.progress = p.clamp(0.0, 1.0));
            on_progress(&handle.snapshot());
        }
    };
    let streaming = match (&outcome, is_closed) {
        (Err(_), _) => 0,
        (Ok(()), false) => n,
        // Open ended, the loop stops it: the plan's clock may be slowed, for at most as long
        // again as planned and 10 s (the record of what was sent grows with it).
        (Ok(()), true) => closed_limit(n),
    };
    let mut closed_done = false;
    'ticks: for k in 0..streaming {
        if handle.cancel.load(Ordering::SeqCst) {
            outcome = Err((ExecutionState::Cancelled, "cancelled".into()));
            break;
        }
        if realtime {
            let deadline = t0 + Duration::from_secs_f64(k.saturating_sub(lead) as f64 * DT);
            let now = Instant::now();
            if deadline > now {
                std::thread::sleep(deadline - now);
            } else {
                report.max_tick_lateness_ms = report
                    .max_tick_lateness_ms
                    .max((now - deadline).as_secs_f64() * 1e3);
            }
        }
        if let Some(c) = closed.as_mut() {
            match c.advance(k, &job.plan, &mon.latest, &job.arms) {
                Ok(true) => {}
                Ok(false) => {
                    closed_done = true;
                    break;
                }
                Err(e) => {
                    outcome = Err((ExecutionState::Failed, e));
                    break;
                }
            }
        }
        for (a, arm) in job.arms.iter().enumerate() {
            let Some(token) = tokens[a] else { break 'ticks };
            let pose = match &closed {
                Some(c) => c.next[a],
                None => job.plan.streams[a][k],
            };
            let cmd = ArmCommand {
                token,
                sequence: k as u64,
                time_ns: dqdmp_msgs::unix_ns(),
                pose,
                velocity: None,
            };
            if let Err(e) = link.command(arm, &cmd) {
                mon.reports[a].refused_commands += 1;
                outcome = Err((
                    ExecutionState::Failed,
                    format!("arm {arm} refused a command: {e}"),
                ));
                break 'ticks;
            }
            accepted[a] = k as u64 + 1;
        }
        link.tick();
        sent = k + 1;
        let streams = closed
            .as_ref()
            .map_or(Streams::Planned(&job.plan), Streams::Closed);
        if let Err(e) = mon.absorb(link.as_ref(), sent as u64, streams) {
            outcome = Err(e);
            break;
        }
        // Commands of another owner's lease are refused without a reply: notice by the
        // absence of our stream in the states.
        if sent > lead + 300
            && let Some(a) = mon.seen.iter().position(|s| !s)
        {
            let holder = mon.last[a]
                .as_ref()
                .and_then(|s| s.owner.clone())
                .or_else(|| link.latest(&job.arms[a]).and_then(|(s, _)| s.owner));
            outcome = Err((
                ExecutionState::Failed,
                format!(
                    "arm {} did not take the command stream (lease held by {})",
                    job.arms[a],
                    holder.as_deref().unwrap_or("nobody")
                ),
            ));
            break;
        }
        progress(&mon, false);
    }
    if is_closed && outcome.is_ok() {
        if closed_done {
            mon.n = sent as u64;
        } else {
            outcome = Err((
                ExecutionState::Failed,
                format!(
                    "the closed-loop rollout did not end within {:.1} s, twice the plan and 10 s \
                     (the phase was held back: the arms did not follow)",
                    closed_limit(n) as f64 * DT
                ),
            ));
        }
    }
    let n = if is_closed { sent } else { n };
    let streams = closed
        .as_ref()
        .map_or(Streams::Planned(&job.plan), Streams::Closed);
    // The arms still have the buffered samples to run: follow them to the last one.
    if outcome.is_ok() && n > 0 {
        let sent_at = Instant::now();
        let limit = Duration::from_secs_f64(lead as f64 * DT) + Duration::from_secs(2);
        while mon.executed().is_none_or(|q| q + 1 < n as u64) {
            if handle.cancel.load(Ordering::SeqCst) {
                outcome = Err((ExecutionState::Cancelled, "cancelled".into()));
                break;
            }
            if sent_at.elapsed() > limit {
                outcome = Err((
                    ExecutionState::Failed,
                    format!(
                        "the arms did not confirm the end of the stream within {limit:?} (executed up to {:?} of {n})",
                        mon.executed()
                    ),
                ));
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
            if let Err(e) = mon.absorb(link.as_ref(), sent as u64, streams) {
                outcome = Err(e);
                break;
            }
            progress(&mon, false);
        }
    }
    // Even a refusal of the very first command may follow one the other arm took.
    if outcome.is_err() && tokens.iter().any(Option::is_some) {
        let input = StopInput {
            id: &job.id,
            arms: &job.arms,
            tokens: &tokens,
            paths: (0..job.arms.len())
                .map(|a| commanded_path(&job, closed.as_ref(), a, sent))
                .collect(),
            accepted: accepted.clone(),
            last: mon.last.clone(),
            position: mon.position.clone(),
            cannot_follow: mon.cannot_follow(link.as_ref()),
            mode: job.stop,
            t0,
            lead,
        };
        report.stop = Some(crate::stop::stop(input, link.as_ref()));
    }
    let mut arm_reports = std::mem::take(&mut mon.reports);
    for (a, arm) in job.arms.iter().enumerate() {
        let last = mon.last[a]
            .clone()
            .or_else(|| link.latest(arm).map(|(s, _)| s));
        let executed = mon.position[a].map_or(sent, |q| q as usize + 1);
        if let Some(st) = last
            && let Some(planned) = streams.command(a, executed.saturating_sub(1))
        {
            arm_reports[a].final_error_m = pose_error(&st.pose, &planned).0;
            arm_reports[a].refused_commands =
                arm_reports[a].refused_commands.max(st.refused_commands);
        }
        if let Some(t) = &tokens[a] {
            link.release(arm, t);
        }
    }
    if mon.forged > 0 {
        tracing::warn!(
            id = %job.id,
            dropped = mon.forged,
            "arm states the arms contradicted were dropped (forged or misrouted)"
        );
    }
    let sums = mon.sums.clone();
    let (rel_sum, rel_n) = (mon.rel_sum, mon.rel_n);
    let mut rel = mon.rel.clone();
    let two = mon.two;
    for (a, r) in arm_reports.iter_mut().enumerate() {
        let (sm, sr, c) = sums[a];
        if c > 0 {
            r.tracking_error_rms_m = (sm / c as f64).sqrt();
            r.tracking_error_rms_rad = (sr / c as f64).sqrt();
        }
        if let Some(e) = &r.error {
            report.arm_errors.push(format!("{}: {e}", job.arms[a]));
        }
    }
    if rel_n > 0 {
        rel.rms_position_error_m = (rel_sum / rel_n as f64).sqrt();
    }
    report.relative_pose = two.then_some(rel);
    report.relative_trace = std::mem::take(&mut mon.trace);
    report.feedback = closed.as_ref().map(|c| c.report.clone());
    report.commands = sent;
    report.duration_s = t0.elapsed().as_secs_f64();
    report.arms = job.arms.iter().cloned().zip(arm_reports).collect();
    let (state, message) = match outcome {
        Ok(()) => (ExecutionState::Succeeded, "succeeded".to_owned()),
        Err(e) => e,
    };
    report.state = state.as_str().to_owned();
    let mut last = handle.snapshot();
    last.state = state;
    last.message = message.clone();
    if state == ExecutionState::Succeeded {
        last.progress = 1.0;
    }
    last.report_json = serde_json::to_string(&report).ok();
    match state {
        ExecutionState::Succeeded => {
            tracing::info!(id = %job.id, duration_s = report.duration_s, "execution succeeded")
        }
        _ => tracing::warn!(id = %job.id, %message, "execution ended"),
    }
    // The final status is stored (and the arms released) before anyone polling this handle can
    // see it: a client that reads `succeeded` and at once starts the next execution, or a
    // crash right after, never finds a state the store does not have.
    on_progress(&last);
    handle.update(|s| *s = last);
    report
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::arms::SimArms;

    fn job(arms: &[&str]) -> Job {
        Job {
            id: "exec-1".into(),
            skill: "foam".into(),
            version: 1,
            start: "current".into(),
            arms: arms.iter().map(|a| (*a).to_owned()).collect(),
            plan: Plan {
                tau: 1.0,
                streams: vec![Vec::new(); arms.len()],
                approach_len: 0,
                rollout_len: 0,
                transforms: vec![Udq::identity(); arms.len()],
            },
            demo: Vec::new(),
            closed: None,
            trace: false,
            stop: StopMode::Path,
        }
    }

    #[test]
    fn a_refused_lease_gives_back_the_ones_taken() {
        let link = SimArms::new(Default::default(), false).unwrap();
        let held = link.lease("right", "teleop/filter").unwrap();
        let e = lease_arms(&job(&["left", "right"]), &link, "skill/exec-1").unwrap_err();
        assert!(e.starts_with("arm right refused the lease: "), "{e}");
        // The left arm was given back: another owner gets it at once.
        assert!(link.lease("left", "teleop/other").is_ok());
        link.release("right", &held);
        let tokens = lease_arms(&job(&["right"]), &link, "skill/exec-2").unwrap();
        assert_eq!(tokens.len(), 1);
        assert_eq!(
            link.latest("right").unwrap().0.owner.as_deref(),
            Some("skill/exec-2")
        );
    }
}
