//! The stages of an execution around its stream ([`crate::exec`]), in the order
//! [`crate::Skills`] runs them: the arms are [`Claim`]ed in this service (so a concurrent request
//! for the same arm is refused at once), the motion is planned ([`plan_input`], refusals mapped
//! by [`plan_refusal`]), the commands are streamed ([`crate::exec::run`]), and every status on
//! the way, the final one included, is stored and published by a [`StatusWriter`].

use crate::arms::ArmModel;
use crate::limits;
use crate::plan::{ApproachLimits, Placement, PlanError, PlanInput};
use crate::store::Store;
use dqdmp_dmp::skill::Skill;
use dqdmp_msgs::{ArmState, ExecuteRequest, ExecutionState, ExecutionStatus, Keys, Start, Tau};
use dqdmp_skills_api::{ApiError, ErrorCode};
use std::collections::BTreeMap;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Which execution holds each arm in this service: `arm → execution id`.
pub type Claims = Arc<Mutex<BTreeMap<String, String>>>;

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The arms of one execution, held in [`Claims`] until dropped or [`Claim::release`]d.
#[derive(Debug)]
pub struct Claim {
    claims: Claims,
    arms: Vec<String>,
    id: String,
}

impl Claim {
    /// Claims every arm of `arms` for execution `id`, or none when one is held by another
    /// execution (whose id the refusal names).
    pub fn take(claims: &Claims, arms: &[String], id: &str) -> Result<Self, ApiError> {
        let mut held = lock(claims);
        if let Some((arm, holder)) = arms.iter().find_map(|a| held.get(a).map(|h| (a, h))) {
            return Err(ApiError::new(
                ErrorCode::ArmLeased,
                format!("arm {arm} is leased by execution {holder}"),
            ));
        }
        for a in arms {
            held.insert(a.clone(), id.to_owned());
        }
        Ok(Self {
            claims: claims.clone(),
            arms: arms.to_vec(),
            id: id.to_owned(),
        })
    }

    /// Frees the arms still held by this execution (again: a no-op).
    pub fn release(&self) {
        let mut held = lock(&self.claims);
        for a in &self.arms {
            if held.get(a) == Some(&self.id) {
                held.remove(a);
            }
        }
    }
}

impl Drop for Claim {
    fn drop(&mut self) {
        self.release();
    }
}

/// What the planner is given for `req` on the arms' current `states`, in the skill's arm order.
pub fn plan_input(
    skill: Skill,
    arms: &[String],
    req: &ExecuteRequest,
    states: &[ArmState],
    models: Vec<ArmModel>,
    approach: ApproachLimits,
) -> PlanInput {
    PlanInput {
        skill,
        arms: arms.to_vec(),
        current: states.iter().map(|s| s.pose).collect(),
        q: states.iter().map(|s| s.q).collect(),
        models,
        placement: match req.start {
            Start::Current => Placement::Current,
            Start::Transform(t) => Placement::Transform(t),
        },
        goals: arms
            .iter()
            .map(|a| req.goals.iter().find(|g| &g.arm == a).map(|g| g.pose))
            .collect(),
        approach,
    }
}

/// The τ the planner is asked for (`None`: the smallest that passes, from 1).
pub fn tau_of(req: &ExecuteRequest) -> Option<f64> {
    match req.tau {
        Tau::Default => Some(1.0),
        Tau::Value(t) => Some(t),
        Tau::Auto => None,
    }
}

/// The client's view of a refused plan: a motion that breaks the arm limits is
/// `plan_rejected` naming the smallest τ that passes (`min_tau`), a plan beyond a request
/// limit is `limit_exceeded`, inconsistent inputs are `invalid_request`.
pub fn plan_refusal(e: PlanError) -> ApiError {
    match e {
        PlanError::Invalid(m) => ApiError::invalid(m),
        PlanError::Limit(m) => limits::exceeded(m),
        PlanError::TooFast { .. } | PlanError::Limits { .. } | PlanError::NoTau(_) => ApiError {
            code: ErrorCode::PlanRejected,
            message: e.to_string(),
            min_tau: e.min_tau(),
        },
    }
}

/// Progress reaches the store at most this often; state changes and the final status are
/// written at once. At 1 kHz every tick would be a transaction.
pub const PERSIST_PERIOD: Duration = Duration::from_secs(1);

enum Update {
    Progress(ExecutionStatus),
    /// The final status, and who waits for it to be stored.
    Final(ExecutionStatus, mpsc::SyncSender<()>),
}

/// Stores and publishes one execution's statuses on a thread of its own: an SQLite commit
/// waits for fsync, which takes seconds while the disk is busy, and the streaming thread must
/// never stall on it. Progress is handed over without waiting (only the newest of a backlog is
/// written); [`StatusWriter::finish`] waits until the final status is stored, so nobody can
/// see an end the store does not have.
pub struct StatusWriter {
    tx: Option<mpsc::Sender<Update>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl std::fmt::Debug for StatusWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StatusWriter")
            .field("running", &self.thread.is_some())
            .finish()
    }
}

impl StatusWriter {
    /// Starts the writer of execution `id`; with `publisher`, every status is also put on
    /// `<root>/executions/<id>`. When the thread cannot start, statuses stay in memory.
    pub fn start(id: &str, store: Arc<Store>, publisher: Option<(zenoh::Session, Keys)>) -> Self {
        let (tx, rx) = mpsc::channel();
        let spawned = std::thread::Builder::new()
            .name(format!("status-{id}"))
            .spawn(move || write_all(&rx, &store, publisher.as_ref()));
        match spawned {
            Ok(t) => Self {
                tx: Some(tx),
                thread: Some(t),
            },
            Err(e) => {
                tracing::error!(%id, error = %e, "cannot start the status writer; statuses stay in memory");
                Self {
                    tx: None,
                    thread: None,
                }
            }
        }
    }

    /// Hands a pending or running status over.
    pub fn progress(&self, st: &ExecutionStatus) {
        if let Some(tx) = &self.tx {
            let _ = tx.send(Update::Progress(st.clone()));
        }
    }

    /// Stores and publishes the final status; returns once it is stored.
    pub fn finish(&self, st: &ExecutionStatus) {
        let Some(tx) = &self.tx else { return };
        let (done, wait) = mpsc::sync_channel(1);
        if tx.send(Update::Final(st.clone(), done)).is_ok() {
            let _ = wait.recv();
        }
    }
}

impl Drop for StatusWriter {
    fn drop(&mut self) {
        drop(self.tx.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn write_all(
    rx: &mpsc::Receiver<Update>,
    store: &Store,
    publisher: Option<&(zenoh::Session, Keys)>,
) {
    let mut last = (ExecutionState::Pending, Instant::now());
    while let Ok(mut update) = rx.recv() {
        // Only the newest of a backlog of progress matters.
        while let Update::Progress(_) = update
            && let Ok(newer) = rx.try_recv()
        {
            update = newer;
        }
        let (st, done) = match update {
            Update::Progress(st) => (st, None),
            Update::Final(st, done) => (st, Some(done)),
        };
        if done.is_some() || st.state != last.0 || last.1.elapsed() >= PERSIST_PERIOD {
            last = (st.state, Instant::now());
            if let Err(e) = store.update_execution(&st) {
                tracing::error!(id = %st.id, error = %e, "cannot store the execution status");
            }
        }
        if let Some((session, keys)) = publisher
            && let (Ok(key), Ok(bytes)) = (keys.execution(&st.id), dqdmp_msgs::encode(&st))
        {
            use zenoh::Wait;
            let _ = session
                .put(key, bytes)
                .encoding(dqdmp_msgs::encoding::<ExecutionStatus>())
                .wait();
        }
        if let Some(done) = done {
            let _ = done.send(());
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use dqdmp_dmp::demo::Demonstration;
    use dqdmp_dmp::skill::LearnConfig;
    use dqdmp_dq::Udq;
    use dqdmp_msgs::ArmGoal;

    fn arms(names: &[&str]) -> Vec<String> {
        names.iter().map(|s| (*s).to_owned()).collect()
    }

    #[test]
    fn a_claim_refuses_a_held_arm_and_frees_only_its_own() {
        let claims = Claims::default();
        let first = Claim::take(&claims, &arms(&["left", "right"]), "exec-1").unwrap();
        let e = Claim::take(&claims, &arms(&["right"]), "exec-2").unwrap_err();
        assert_eq!(e.code, ErrorCode::ArmLeased);
        assert_eq!(e.message, "arm right is leased by execution exec-1");
        // A refused claim takes nothing.
        assert_eq!(
            lock(&claims).get("right").map(String::as_str),
            Some("exec-1")
        );
        first.release();
        assert!(lock(&claims).is_empty());
        let second = Claim::take(&claims, &arms(&["right"]), "exec-2").unwrap();
        // The first execution's late release (its drop) leaves the second's arm alone.
        drop(first);
        assert_eq!(
            lock(&claims).get("right").map(String::as_str),
            Some("exec-2")
        );
        drop(second);
        assert!(lock(&claims).is_empty());
    }

    #[test]
    fn refusals_keep_their_code_and_min_tau() {
        let r = plan_refusal(PlanError::TooFast {
            tau: 1e-3,
            floor: 0.01,
            min_tau: Some(1.5),
        });
        assert_eq!(r.code, ErrorCode::PlanRejected);
        assert_eq!(r.min_tau, Some(1.5));
        assert!(
            r.message.contains("the smallest tau that passes is 1.5"),
            "{}",
            r.message
        );
        let r = plan_refusal(PlanError::NoTau(crate::plan::NoTau::Empty {
            from: 60.0,
            max: 50.0,
        }));
        assert_eq!(r.code, ErrorCode::PlanRejected);
        assert_eq!(r.min_tau, None);
        assert_eq!(
            r.message,
            "no tau up to 50 passes: the smallest plannable tau (60) is above the largest (50)"
        );
        let r = plan_refusal(PlanError::Limit("max_plan_s".into()));
        assert_eq!((r.code, r.min_tau), (ErrorCode::LimitExceeded, None));
        let r = plan_refusal(PlanError::Invalid("arm count mismatch".into()));
        assert_eq!(r.code, ErrorCode::InvalidRequest);
        assert_eq!(r.message, "arm count mismatch");
    }

    #[test]
    fn the_plan_input_follows_the_request_in_skill_arm_order() {
        let (l, r) = crate::synthetic::Foam::default().sample(50.0, 0.0, 0.0, 1);
        let demos = [l, r].map(|s| Demonstration::new(s.iter().map(|x| (x.t, x.pose))).unwrap());
        let config = LearnConfig {
            basis: 10,
            ..LearnConfig::default()
        };
        let skill = Skill::learn(&demos, &config).unwrap();
        let goal = Udq::from_translation(&dqdmp_dq::nalgebra::Vector3::new(0.4, 0.1, 0.3));
        let shift = Udq::from_translation(&dqdmp_dq::nalgebra::Vector3::new(0.0, 0.08, 0.0));
        let req = ExecuteRequest {
            version: None,
            tau: Tau::Auto,
            start: Start::Transform(shift),
            goals: vec![ArmGoal {
                arm: "right".into(),
                pose: goal,
            }],
            feedback: Default::default(),
        };
        let mut left = test_state();
        left.q[0] = 0.25;
        let right = test_state();
        let input = plan_input(
            skill,
            &arms(&["left", "right"]),
            &req,
            &[left.clone(), right],
            Vec::new(),
            ApproachLimits::default(),
        );
        assert_eq!(input.goals, vec![None, Some(goal)]);
        assert_eq!(input.placement, Placement::Transform(shift));
        assert_eq!(input.q[0], left.q);
        assert_eq!(input.current[0], left.pose);
        assert_eq!(tau_of(&req), None);
        assert_eq!(
            tau_of(&ExecuteRequest {
                tau: Tau::Value(2.5),
                ..req.clone()
            }),
            Some(2.5)
        );
        assert_eq!(
            tau_of(&ExecuteRequest {
                tau: Tau::Default,
                ..req
            }),
            Some(1.0)
        );
    }

    fn test_state() -> ArmState {
        ArmState {
            sequence: 0,
            time_ns: 0,
            pose: Udq::identity(),
            q: [0.0; 7],
            dq: [0.0; 7],
            tracking_error_m: 0.0,
            tracking_error_rad: 0.0,
            status: dqdmp_msgs::ArmStatus::Idle,
            error: None,
            error_sequence: None,
            owner: None,
            refused_commands: 0,
            stream_sequence: None,
            stream: None,
        }
    }

    fn status(id: &str, state: ExecutionState, progress: f64) -> ExecutionStatus {
        ExecutionStatus {
            id: id.into(),
            skill: "foam".into(),
            version: 1,
            state,
            progress,
            message: state.as_str().into(),
            report_json: None,
        }
    }

    #[test]
    fn the_final_status_is_stored_when_finish_returns() {
        let dir = tempfile::tempdir().unwrap();
        let store = Arc::new(Store::open(dir.path()).unwrap());
        store
            .insert_execution(1, &status("exec-1", ExecutionState::Pending, 0.0))
            .unwrap();
        let writer = StatusWriter::start("exec-1", store.clone(), None);
        // A state change is written at once, whatever the period.
        writer.progress(&status("exec-1", ExecutionState::Running, 0.1));
        for k in 2..50 {
            writer.progress(&status(
                "exec-1",
                ExecutionState::Running,
                f64::from(k) / 100.0,
            ));
        }
        let fin = ExecutionStatus {
            report_json: Some("{}".into()),
            ..status("exec-1", ExecutionState::Succeeded, 1.0)
        };
        writer.finish(&fin);
        assert_eq!(store.execution("exec-1").unwrap(), Some(fin));
        drop(writer);
    }
}
