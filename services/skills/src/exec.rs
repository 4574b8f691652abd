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
//! arms still hold buffered plan) stops every arm explicitly ([`ArmLink::stop`]): each drops
//! its buffer and brakes from the current tick, the healthy arm too when the other one failed,
//! so two arms that hold one object stop together instead of one running out its buffer.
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

use crate::arms::ArmLink;
use crate::plan::{DT, Plan};
use dqdmp_dmp::io::Sample;
use dqdmp_dmp::skill::pose_error;
use dqdmp_dq::Udq;
use dqdmp_msgs::{ArmCommand, ArmState, ExecutionState, ExecutionStatus, LeaseToken, StreamStats};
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

    fn update(&self, f: impl FnOnce(&mut ExecutionStatus)) {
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
        }
    }

    /// The lowest sequence every arm has executed.
    fn executed(&self) -> Option<u64> {
        self.position.iter().copied().min().flatten()
    }

    /// Takes the arms' new states (`sent`: commands sent so far); `Err` ends the execution.
    fn absorb(&mut self, link: &dyn ArmLink, sent: u64) -> Result<(), (ExecutionState, String)> {
        let n = self.job.plan.streams.first().map_or(0, Vec::len) as u64;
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
            self.pair();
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
    fn pair(&mut self) {
        let job = self.job;
        let ap = job.plan.approach_len as u64;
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
            if q < ap {
                continue;
            }
            let k = q as usize;
            let td = (q - ap) as f64 * DT / job.plan.tau;
            if let (Some(d0), Some(d1)) =
                (interpolate(&job.demo[0], td), interpolate(&job.demo[1], td))
            {
                let want = relative(&d0, &d1);
                let planned = relative(&job.plan.streams[0][k], &job.plan.streams[1][k]);
                let (pp, pr) = pose_error(&planned, &want);
                let rel = &mut self.rel;
                rel.planned_max_position_error_m = rel.planned_max_position_error_m.max(pp);
                rel.planned_max_rotation_error_rad = rel.planned_max_rotation_error_rad.max(pr);
                let (mp, mr) = pose_error(&relative(&m0, &m1), &want);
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

/// Stops every arm of `job` that this execution still leases, right after each other (a
/// failed arm included: the stop also frees its lease). A refusal (the lease went to someone
/// else) is logged, not an error: that arm is no longer ours to stop.
fn stop_arms(job: &Job, link: &dyn ArmLink, tokens: &[Option<LeaseToken>]) {
    for (arm, token) in job.arms.iter().zip(tokens) {
        let Some(token) = token else { continue };
        match link.stop(arm, token) {
            Ok(what) => tracing::info!(id = %job.id, arm = %arm, %what, "arm stopped"),
            Err(e) => tracing::warn!(id = %job.id, arm = %arm, error = %e, "arm stop refused"),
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
    job: Job,
    link: Arc<dyn ArmLink>,
    handle: Arc<ExecHandle>,
    on_progress: &dyn Fn(&ExecutionStatus),
) -> Report {
    let owner = format!("skill/{}", job.id);
    let n = job.plan.streams.first().map_or(0, Vec::len);
    let realtime = link.realtime();
    let lead = if realtime { link.lead_samples() } else { 0 };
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
    let tokens = match lease_arms(&job, link.as_ref(), &owner) {
        Ok(t) => t,
        Err(e) => {
            outcome = Err((ExecutionState::Failed, e));
            vec![None; job.arms.len()]
        }
    };
    let mut sent = 0usize;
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
    let streaming = if outcome.is_ok() { n } else { 0 };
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
        for (a, arm) in job.arms.iter().enumerate() {
            let Some(token) = tokens[a] else { break 'ticks };
            let cmd = ArmCommand {
                token,
                sequence: k as u64,
                time_ns: dqdmp_msgs::unix_ns(),
                pose: job.plan.streams[a][k],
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
        }
        link.tick();
        sent = k + 1;
        if let Err(e) = mon.absorb(link.as_ref(), sent as u64) {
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
            if let Err(e) = mon.absorb(link.as_ref(), sent as u64) {
                outcome = Err(e);
                break;
            }
            progress(&mon, false);
        }
    }
    // Even a refusal of the very first command may follow one the other arm took.
    if outcome.is_err() {
        stop_arms(&job, link.as_ref(), &tokens);
    }
    let mut arm_reports = std::mem::take(&mut mon.reports);
    for (a, arm) in job.arms.iter().enumerate() {
        let last = mon.last[a]
            .clone()
            .or_else(|| link.latest(arm).map(|(s, _)| s));
        let executed = mon.position[a].map_or(sent, |q| q as usize + 1);
        if let Some(st) = last
            && let Some(planned) = job.plan.streams[a].get(executed.saturating_sub(1))
        {
            arm_reports[a].final_error_m = pose_error(&st.pose, planned).0;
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
