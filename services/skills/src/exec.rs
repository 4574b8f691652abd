//! Running a checked [`Plan`]: streaming the commands at 1 kHz, following the arms, and the
//! report.
//!
//! The stream runs on its own thread with absolute deadlines (a late tick does not delay the
//! ones after it). Every tick sends one command per arm, then reads the arms' latest states:
//! a latched arm error or a lost lease fails the execution at once and stops streaming, so the
//! arm's watchdog brings it to rest; a cancel does the same. The report compares what the
//! arms did with what was planned and with the demonstration.

use crate::arms::ArmLink;
use crate::plan::{DT, Plan};
use dqdmp_dmp::io::Sample;
use dqdmp_dmp::skill::pose_error;
use dqdmp_dq::Udq;
use dqdmp_msgs::{ArmCommand, ExecutionState, ExecutionStatus};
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
    /// Latest a tick started after its deadline, ms (real-time links only).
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

/// Runs `job` to its end on the calling thread; `on_progress` is called about 10 times a
/// second and at the end.
pub fn run(
    job: Job,
    link: Arc<dyn ArmLink>,
    handle: Arc<ExecHandle>,
    on_progress: &dyn Fn(&ExecutionStatus),
) -> Report {
    let owner = format!("skill/{}", job.id);
    let n = job.plan.streams.first().map_or(0, Vec::len);
    let n_arms = job.arms.len();
    let realtime = link.realtime();
    let paced = link.paced_by_states();
    let mut last_seq = link.latest(&job.arms[0]).map(|(s, _)| s.sequence);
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
        ..Report::default()
    };
    let mut sums = vec![(0.0f64, 0.0f64, 0usize); n_arms];
    let mut arm_reports: Vec<ArmReport> = vec![ArmReport::default(); n_arms];
    let two = n_arms == 2 && job.demo.len() == 2;
    let mut rel = RelativeReport {
        frame: if two {
            format!("{} in {}", job.arms[1], job.arms[0])
        } else {
            String::new()
        },
        ..RelativeReport::default()
    };
    let mut rel_sum = 0.0;
    let mut rel_n = 0usize;
    let t0 = Instant::now();
    let mut outcome: Result<(), (ExecutionState, String)> = Ok(());
    let mut sent = 0usize;
    let mut last_progress = Instant::now();
    'ticks: for k in 0..n {
        if handle.cancel.load(Ordering::SeqCst) {
            outcome = Err((ExecutionState::Cancelled, "cancelled".into()));
            break;
        }
        if paced {
            // Lock step with the arm's control ticks: the next command goes out when the arm
            // has finished a tick, so two commands never land in one tick and a late wake-up
            // of this thread stretches the motion instead of making it jump. Without a new
            // state within a few periods, the clock paces (the arm extrapolates meanwhile).
            let wait = Instant::now();
            loop {
                let seq = link.latest(&job.arms[0]).map(|(s, _)| s.sequence);
                if seq != last_seq {
                    last_seq = seq;
                    break;
                }
                if wait.elapsed() > Duration::from_millis(3) {
                    report.max_tick_lateness_ms = report.max_tick_lateness_ms.max(3.0);
                    break;
                }
                std::thread::sleep(Duration::from_micros(50));
            }
        } else if realtime {
            let deadline = t0 + Duration::from_secs_f64(k as f64 * DT);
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
            let cmd = ArmCommand {
                owner: owner.clone(),
                sequence: k as u64,
                time_ns: dqdmp_msgs::unix_ns(),
                pose: job.plan.streams[a][k],
                velocity: None,
            };
            if let Err(e) = link.command(arm, &cmd) {
                arm_reports[a].refused_commands += 1;
                outcome = Err((
                    ExecutionState::Failed,
                    format!("arm {arm} refused a command: {e}"),
                ));
                break 'ticks;
            }
        }
        link.tick();
        sent = k + 1;
        let mut measured = Vec::with_capacity(n_arms);
        for (a, arm) in job.arms.iter().enumerate() {
            let Some((st, _)) = link.latest(arm) else {
                measured.push(None);
                continue;
            };
            if let Some(e) = &st.error {
                arm_reports[a].error = Some(e.clone());
                outcome = Err((
                    ExecutionState::Failed,
                    format!("arm {arm} stopped with {e}"),
                ));
                break 'ticks;
            }
            // A state from before our first command may still show the previous owner.
            if k > 50
                && let Some(o) = &st.owner
                && o != &owner
            {
                outcome = Err((
                    ExecutionState::Failed,
                    format!("arm {arm} was taken over by {o}"),
                ));
                break 'ticks;
            }
            let s = &mut sums[a];
            s.0 += st.tracking_error_m * st.tracking_error_m;
            s.1 += st.tracking_error_rad * st.tracking_error_rad;
            s.2 += 1;
            let r = &mut arm_reports[a];
            r.tracking_error_max_m = r.tracking_error_max_m.max(st.tracking_error_m);
            r.tracking_error_max_rad = r.tracking_error_max_rad.max(st.tracking_error_rad);
            measured.push(Some(st.pose));
        }
        let ap = job.plan.approach_len;
        if two && k >= ap {
            let td = (k - ap) as f64 * DT / job.plan.tau;
            if let (Some(d0), Some(d1)) =
                (interpolate(&job.demo[0], td), interpolate(&job.demo[1], td))
            {
                let want = relative(&d0, &d1);
                let planned = relative(&job.plan.streams[0][k], &job.plan.streams[1][k]);
                let (pp, pr) = pose_error(&planned, &want);
                rel.planned_max_position_error_m = rel.planned_max_position_error_m.max(pp);
                rel.planned_max_rotation_error_rad = rel.planned_max_rotation_error_rad.max(pr);
                if let [Some(m0), Some(m1)] = measured.as_slice() {
                    let (mp, mr) = pose_error(&relative(m0, m1), &want);
                    rel.max_position_error_m = rel.max_position_error_m.max(mp);
                    rel.max_rotation_error_rad = rel.max_rotation_error_rad.max(mr);
                    rel_sum += mp * mp;
                    rel_n += 1;
                }
            }
        }
        if last_progress.elapsed() >= Duration::from_millis(100) {
            last_progress = Instant::now();
            let p = sent as f64 / n.max(1) as f64;
            handle.update(|s| s.progress = p.clamp(0.0, 1.0));
            on_progress(&handle.snapshot());
        }
    }
    for (a, arm) in job.arms.iter().enumerate() {
        if let Some((st, _)) = link.latest(arm)
            && let Some(last) = job.plan.streams[a].get(sent.saturating_sub(1))
        {
            arm_reports[a].final_error_m = pose_error(&st.pose, last).0;
            arm_reports[a].refused_commands =
                arm_reports[a].refused_commands.max(st.refused_commands);
        }
        link.release(arm);
    }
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
    report.state = crate::service::state_name(state).to_owned();
    let json = serde_json::to_string(&report).ok();
    handle.update(|s| {
        s.state = state;
        s.message = message.clone();
        if state == ExecutionState::Succeeded {
            s.progress = 1.0;
        }
        s.report_json = json;
    });
    match state {
        ExecutionState::Succeeded => {
            tracing::info!(id = %job.id, duration_s = report.duration_s, "execution succeeded")
        }
        _ => tracing::warn!(id = %job.id, %message, "execution ended"),
    }
    on_progress(&handle.snapshot());
    report
}
