//! The skills service itself: [`Skills`], the in-process implementation of [`SkillsApi`].

use crate::arms::ArmLink;
use crate::exec::{self, ExecHandle, Job};
use crate::execution::{Claim, Claims, StatusWriter, plan_input, plan_refusal, tau_of};
use crate::limits::{self, Slots};
use crate::plan::ApproachLimits;
use crate::stop::StopMode;
use crate::store::{
    DemoArm, DemoSource, Demonstration, DemonstrationInfo, NewDemonstration, Store, StoreError,
};
use dqdmp_dmp::demo::Demonstration as DmpDemo;
use dqdmp_dmp::io::{self, Format, Sample};
use dqdmp_dmp::skill::{LearnConfig, Method, RolloutOptions, Skill};
use dqdmp_msgs::{
    ExecuteRequest, ExecutionState, ExecutionStatus, Keys, LearnMethod, LearnRequest, SkillSummary,
    Start, TrainingError, validate_name,
};
use dqdmp_skills_api::api::{
    ApiError, ArmView, CreateDemonstration, ErrorCode, RecordingInfo, RecordingSource, SkillsApi,
    StartRecording,
};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Skills service settings (the `[skills]` section of the config file).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SkillsConfig {
    /// Where the SQLite database lives.
    pub data_dir: PathBuf,
    /// Default number of basis functions.
    pub basis: u32,
    /// Default stiffness K.
    pub k: f64,
    /// Limits of the approach to the start of an execution.
    pub approach: ApproachLimits,
    /// An arm state older than this is stale (the arm service is gone), s.
    pub state_timeout_s: f64,
    /// How the arms of a two-arm execution stop when it ends early: `path` (both brake along
    /// their paths under one time scaling, keeping the held object's relative pose) or
    /// `independent` (each arm brakes on its own at once).
    pub bimanual_stop: StopMode,
}

impl Default for SkillsConfig {
    fn default() -> Self {
        Self {
            data_dir: PathBuf::from("dqdmp-data"),
            basis: 50,
            k: 100.0,
            approach: ApproachLimits::default(),
            state_timeout_s: 1.0,
            bimanual_stop: StopMode::Path,
        }
    }
}

/// Points of the learned curve in a skill plot.
const PLOT_POINTS: f64 = 5000.0;

pub use crate::execution::PERSIST_PERIOD;

/// A storage failure is the service's (500); the detail is logged here.
impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        tracing::error!(error = %e, "storage failure");
        Self::internal(format!("storage failure: {e}"))
    }
}

#[derive(Debug)]
struct Recording {
    info: RecordingInfo,
    samples: Arc<Mutex<BTreeMap<String, Vec<Sample>>>>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

/// The skills service: storage, learning, execution.
pub struct Skills {
    store: Arc<Store>,
    link: Arc<dyn ArmLink>,
    cfg: SkillsConfig,
    zenoh: Option<(zenoh::Session, Keys)>,
    executions: Mutex<BTreeMap<String, Arc<ExecHandle>>>,
    claims: Claims,
    recordings: Mutex<BTreeMap<String, Recording>>,
    learns: Arc<Slots>,
    execution_slots: Arc<Slots>,
    counter: AtomicU64,
    /// Number of the last execution, continued from the store so ids never repeat.
    exec_counter: AtomicU64,
    epoch: String,
}

impl std::fmt::Debug for Skills {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Skills")
            .field("db", &self.store.path())
            .field("link", &self.link)
            .finish_non_exhaustive()
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn invalid_demo(msg: impl Into<String>) -> ApiError {
    ApiError::new(ErrorCode::InvalidDemonstration, msg)
}

/// A demonstration's name and arms ([`dqdmp_msgs::validate_demo_name`],
/// [`dqdmp_msgs::validate_demo_arms`]: the rules the OpenAPI document states).
fn check_demo<'a>(
    name: &str,
    arms: impl ExactSizeIterator<Item = &'a str>,
) -> Result<(), ApiError> {
    dqdmp_msgs::validate_demo_name(name)
        .and_then(|()| dqdmp_msgs::validate_demo_arms(arms))
        .map_err(|e| ApiError::invalid(e.to_string()))
}

fn check_name(what: &str, name: &str) -> Result<(), ApiError> {
    validate_name(name).map_err(|_| {
        ApiError::invalid(format!(
            "{what} {name:?}: want 1 to 64 characters of letters, digits, '_', '-', '.'"
        ))
    })
}

/// Samples with times measured from the first.
fn from_zero(samples: &[Sample]) -> Vec<Sample> {
    let t0 = samples.first().map_or(0.0, |s| s.t);
    samples
        .iter()
        .map(|s| Sample {
            t: s.t - t0,
            pose: s.pose,
        })
        .collect()
}

/// Per-arm training errors (RMS and max) of a τ = 1 rollout against the demonstration, at
/// the demonstration's sample times. The rollout is stepped, not stored, so the cost follows
/// the samples and the span, never a preallocated 1 kHz trajectory of the whole span.
pub fn training_errors(
    skill: &Skill,
    names: &[String],
    demos: &[DmpDemo],
) -> Result<Vec<TrainingError>, ApiError> {
    let errs = skill
        .reproduction_errors(demos)
        .map_err(|e| ApiError::internal(format!("rollout: {e}")))?;
    Ok(errs
        .into_iter()
        .zip(names)
        .map(|(e, arm)| TrainingError {
            arm: arm.clone(),
            position_rms_m: e.position_rms_m,
            position_max_m: e.position_max_m,
            rotation_rms_rad: e.rotation_rms_rad,
            rotation_max_rad: e.rotation_max_rad,
        })
        .collect())
}

impl Skills {
    /// Opens the store under `cfg.data_dir`. `zenoh` (session and keys) enables recordings and
    /// progress publication; without it the service still stores, learns and executes.
    pub fn open(
        cfg: SkillsConfig,
        link: Arc<dyn ArmLink>,
        zenoh: Option<(zenoh::Session, Keys)>,
    ) -> Result<Arc<Self>, ApiError> {
        let store = Store::open(&cfg.data_dir)?;
        // Nothing executes before `open` returns, so an unfinished row is one a crash cut off;
        // leaving it `running` would make a client wait for an end that never comes.
        let interrupted = store.fail_unfinished_executions()?;
        if !interrupted.is_empty() {
            tracing::warn!(
                ids = ?interrupted,
                "executions left unfinished by the previous run are marked failed"
            );
        }
        let last_exec = store.max_execution_seq()?;
        Ok(Arc::new(Self {
            store: Arc::new(store),
            link,
            cfg,
            zenoh,
            executions: Mutex::default(),
            claims: Claims::default(),
            recordings: Mutex::default(),
            learns: Arc::new(Slots::new(
                limits::MAX_CONCURRENT_LEARNS,
                "max_concurrent_learns",
            )),
            execution_slots: Arc::new(Slots::new(
                limits::MAX_CONCURRENT_EXECUTIONS,
                "max_concurrent_executions",
            )),
            counter: AtomicU64::new(0),
            exec_counter: AtomicU64::new(last_exec),
            // Recording ids (not stored) stay distinct across restarts on the same data
            // directory, so a stale id from before a restart is not mistaken for a new one.
            epoch: format!("{:x}", dqdmp_msgs::unix_ms() % 0x1_0000_0000),
        }))
    }

    /// The store.
    pub fn store(&self) -> &Store {
        &self.store
    }

    fn next_id(&self, prefix: &str) -> String {
        let n = self.counter.fetch_add(1, Ordering::SeqCst) + 1;
        format!("{prefix}-{}-{n}", self.epoch)
    }

    fn load_skill(
        &self,
        name: &str,
        version: Option<u32>,
    ) -> Result<(SkillSummary, Skill), ApiError> {
        let stored = self
            .store
            .skill(name, version)?
            .ok_or_else(|| match version {
                Some(v) => ApiError::not_found(format!("skill {name:?} has no version {v}")),
                None => ApiError::not_found(format!("no skill {name:?}")),
            })?;
        let skill: Skill = serde_json::from_str(&stored.skill_json).map_err(|e| {
            ApiError::internal(format!("stored skill {name:?} does not decode: {e}"))
        })?;
        Ok((stored.summary, skill))
    }

    fn stored_execution(&self, id: &str) -> Result<ExecutionStatus, ApiError> {
        self.store
            .execution(id)?
            .ok_or_else(|| ApiError::not_found(format!("no execution {id:?}")))
    }

    fn load_demo(&self, id: &str) -> Result<Demonstration, ApiError> {
        self.store
            .demonstration(id)?
            .ok_or_else(|| ApiError::not_found(format!("no demonstration {id:?}")))
    }

    /// Validates and stores a demonstration given as samples (recordings, the demo command).
    pub fn store_demonstration(
        &self,
        demo: NewDemonstration,
    ) -> Result<DemonstrationInfo, ApiError> {
        check_demo(&demo.name, demo.arms.iter().map(|a| a.arm.as_str()))?;
        for a in &demo.arms {
            limits::check_samples(&a.arm, &a.samples)?;
            DmpDemo::new(a.samples.iter().map(|s| (s.t, s.pose)))
                .map_err(|e| invalid_demo(format!("arm {}: {e}", a.arm)))?;
        }
        let info = self.store.put_demonstration(&demo)?;
        tracing::info!(id = %info.id, name = %info.name, "demonstration stored");
        Ok(info)
    }

    fn learn_blocking(&self, name: &str, req: &LearnRequest) -> Result<SkillSummary, ApiError> {
        check_name("skill name", name)?;
        let basis = req.basis.unwrap_or(self.cfg.basis);
        limits::check_basis(basis.into())?;
        let k = req.k.unwrap_or(self.cfg.k);
        limits::check_k(k)?;
        if let Some(a) = req.alpha_s {
            limits::check_alpha_s(a)?;
        }
        let _slot = self.learns.take("learns or plots")?;
        let demo = self.load_demo(&req.demonstration)?;
        for (arm, s) in &demo.arms {
            // Stored before these limits existed, perhaps.
            limits::check_samples(arm, s)?;
        }
        let names: Vec<String> = demo.arms.iter().map(|(a, _)| a.clone()).collect();
        let demos = demo
            .arms
            .iter()
            .map(|(arm, s)| {
                DmpDemo::new(s.iter().map(|x| (x.t, x.pose)))
                    .map_err(|e| invalid_demo(format!("arm {arm}: {e}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let config = LearnConfig {
            method: match req.method {
                LearnMethod::Coupled => Method::Coupled,
                LearnMethod::Decoupled => Method::Decoupled,
            },
            basis: basis as usize,
            alpha_s: req.alpha_s,
            ..LearnConfig::default()
        }
        .with_k(k);
        let mut skill = Skill::learn(&demos, &config)
            .map_err(|e| invalid_demo(format!("learning failed: {e}")))?;
        for (arm, n) in skill.arms.iter_mut().zip(&names) {
            arm.name = n.clone();
        }
        let training = training_errors(&skill, &names, &demos)?;
        let summary = SkillSummary {
            name: name.to_owned(),
            version: 0,
            method: req.method,
            arms: names,
            basis,
            k: skill.k[3],
            alpha_s: skill.alpha_s,
            duration_s: skill.duration,
            demonstration: req.demonstration.clone(),
            created_unix_ms: dqdmp_msgs::unix_ms(),
            training_errors: training,
        };
        let stored = self
            .store
            .put_skill(summary, |_| serde_json::to_string(&skill))?;
        tracing::info!(name, version = stored.summary.version, "skill learned");
        Ok(stored.summary)
    }

    /// SVG of the demonstration against the learned rollout.
    fn plot_blocking(&self, name: &str, version: Option<u32>) -> Result<String, ApiError> {
        let _slot = self.learns.take("learns or plots")?;
        let (summary, skill) = self.load_skill(name, version)?;
        let demo = self.load_demo(&summary.demonstration)?;
        // A plot needs a few thousand points, not one per millisecond of a long skill.
        let traj = skill
            .rollout(&RolloutOptions {
                dt: (skill.duration / PLOT_POINTS).max(1e-3),
                ..RolloutOptions::default()
            })
            .map_err(|e| ApiError::internal(format!("rollout: {e}")))?;
        let series: Vec<crate::plot::ArmSeries> = summary
            .arms
            .iter()
            .enumerate()
            .map(|(a, arm)| {
                let d = demo
                    .arms
                    .iter()
                    .find(|(n, _)| n == arm)
                    .map(|(_, s)| from_zero(s))
                    .unwrap_or_default();
                crate::plot::ArmSeries {
                    arm: arm.clone(),
                    demo: d.iter().map(|s| (s.t, s.pose)).collect(),
                    learned: traj
                        .t
                        .iter()
                        .copied()
                        .zip(traj.arms[a].iter().copied())
                        .collect(),
                }
            })
            .collect();
        crate::plot::demo_vs_learned(
            &format!(
                "{} v{} ({:?}, N = {}, K = {})",
                summary.name, summary.version, skill.method, summary.basis, summary.k
            ),
            &series,
        )
        .map_err(|e| ApiError::internal(e.to_string()))
    }

    fn arm_ready(&self, arm: &str) -> Result<dqdmp_msgs::ArmState, ApiError> {
        let (st, at) = self.link.latest(arm).ok_or_else(|| {
            ApiError::new(
                ErrorCode::Unavailable,
                format!("no state from arm {arm} yet (is the arm service running?)"),
            )
        })?;
        if at.elapsed() > Duration::from_secs_f64(self.cfg.state_timeout_s) {
            return Err(ApiError::new(
                ErrorCode::Unavailable,
                format!(
                    "the last state of arm {arm} is {:.1} s old",
                    at.elapsed().as_secs_f64()
                ),
            ));
        }
        if let Some(e) = &st.error {
            return Err(ApiError::new(
                ErrorCode::ArmLeased,
                format!("arm {arm} has a latched error ({e}); reset it first"),
            ));
        }
        if let Some(o) = &st.owner
            && st.status == dqdmp_msgs::ArmStatus::Following
        {
            return Err(ApiError::new(
                ErrorCode::ArmLeased,
                format!("arm {arm} is commanded by {o}"),
            ));
        }
        Ok(st)
    }

    /// Starts an execution: claim the arms, plan, record, then stream on a thread of its own
    /// ([`Skills::launch`]). Returns the pending status once the execution is recorded.
    fn execute_blocking(
        self: &Arc<Self>,
        name: &str,
        req: &ExecuteRequest,
    ) -> Result<ExecutionStatus, ApiError> {
        let slot = self.execution_slots.take("executions")?;
        let (summary, skill) = self.load_skill(name, req.version)?;
        self.check_request(&summary, req)?;
        let seq = self.exec_counter.fetch_add(1, Ordering::SeqCst) + 1;
        let id = format!("exec-{seq}");
        // Claimed first, so a concurrent request for the same arm is refused; every early
        // return below frees the arms with the claim.
        let claim = Claim::take(&self.claims, &summary.arms, &id)?;
        let (plan, closed) = self.plan(&summary, skill, req)?;
        let job = Job {
            id: id.clone(),
            skill: summary.name.clone(),
            version: summary.version,
            start: match req.start {
                Start::Current => "current".into(),
                Start::Transform(_) => "transform".into(),
            },
            demo: self.demo_samples(&summary),
            arms: summary.arms.clone(),
            plan,
            closed,
            trace: false,
            stop: self.cfg.bimanual_stop,
        };
        let handle = self.record(seq, &job)?;
        tracing::info!(%id, skill = %summary.name, tau = job.plan.tau, "execution starting");
        self.launch(job, handle.clone(), claim, slot)?;
        Ok(handle.snapshot())
    }

    /// The request's arms and goals against the skill and the bench, before anything is taken.
    fn check_request(&self, summary: &SkillSummary, req: &ExecuteRequest) -> Result<(), ApiError> {
        let available = self.link.arm_names();
        for arm in &summary.arms {
            if !available.contains(arm) {
                return Err(ApiError::invalid(format!(
                    "skill {:?} moves arm {arm:?}, which is not one of the arms {available:?}; \
                     name the arms of a demonstration after the arms that should move",
                    summary.name
                )));
            }
        }
        for g in &req.goals {
            if !summary.arms.contains(&g.arm) {
                return Err(ApiError::invalid(format!(
                    "goal for unknown arm {:?}",
                    g.arm
                )));
            }
        }
        for g in &req.goals {
            limits::check_translation(&format!("the goal of arm {}", g.arm), &g.pose)?;
        }
        let fb = &req.feedback;
        exec::feedback_of(fb.phase_stop, fb.relative)
            .validate()
            .map_err(|e| ApiError::invalid(format!("feedback: {e}")))?;
        if fb.relative.is_some() && summary.arms.len() != 2 {
            return Err(ApiError::invalid(format!(
                "feedback.relative couples the relative pose of two arms; skill {:?} moves {}",
                summary.name,
                summary.arms.len()
            )));
        }
        if let Start::Transform(t) = &req.start {
            limits::check_translation("the start transform", t)?;
        }
        Ok(())
    }

    /// The checked plan from the arms' current states.
    fn plan(
        &self,
        summary: &SkillSummary,
        skill: Skill,
        req: &ExecuteRequest,
    ) -> Result<(crate::plan::Plan, Option<exec::ClosedPlan>), ApiError> {
        let states = summary
            .arms
            .iter()
            .map(|a| self.arm_ready(a))
            .collect::<Result<Vec<_>, _>>()?;
        let models = summary
            .arms
            .iter()
            .map(|a| {
                self.link
                    .model(a)
                    .ok_or_else(|| ApiError::internal(format!("no model of arm {a}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let input = plan_input(
            skill,
            &summary.arms,
            req,
            &states,
            models,
            self.cfg.approach,
        );
        let plan = input.plan(tau_of(req)).map_err(plan_refusal)?;
        let fb = &req.feedback;
        let closed = if fb.is_on() {
            let (closed, frames) = input
                .closed_loop(plan.tau, exec::feedback_of(fb.phase_stop, fb.relative))
                .map_err(plan_refusal)?;
            Some(exec::ClosedPlan { closed, frames })
        } else {
            None
        };
        Ok((plan, closed))
    }

    /// The demonstration per arm of the skill (times from 0), for the relative-pose report;
    /// empty when it is gone.
    fn demo_samples(&self, summary: &SkillSummary) -> Vec<Vec<Sample>> {
        match self.store.demonstration(&summary.demonstration) {
            Ok(Some(d)) => summary
                .arms
                .iter()
                .map(|a| {
                    d.arms
                        .iter()
                        .find(|(n, _)| n == a)
                        .map(|(_, s)| from_zero(s))
                        .unwrap_or_default()
                })
                .collect(),
            _ => Vec::new(),
        }
    }

    /// Stores the pending execution and makes it live. An execution that cannot be recorded
    /// does not run.
    fn record(&self, seq: u64, job: &Job) -> Result<Arc<ExecHandle>, ApiError> {
        let handle = ExecHandle::new(&job.id, &job.skill, job.version);
        self.store.insert_execution(seq, &handle.snapshot())?;
        // A final status is stored before its handle shows it, so finished executions are
        // served from the store and need not stay in memory for the life of the process.
        let mut live = lock(&self.executions);
        live.retain(|_, h| !h.snapshot().state.is_final());
        live.insert(job.id.clone(), handle.clone());
        Ok(handle)
    }

    /// Streams `job` on its own thread; its final status is stored (and the arms freed)
    /// before the handle shows it.
    fn launch(
        &self,
        job: Job,
        handle: Arc<ExecHandle>,
        claim: Claim,
        slot: limits::Slot,
    ) -> Result<(), ApiError> {
        let id = job.id.clone();
        let link = self.link.clone();
        let store = self.store.clone();
        let publisher = self.zenoh.clone();
        let h = handle.clone();
        let spawned = std::thread::Builder::new()
            .name(format!("run-{id}"))
            .spawn(move || {
                let _slot = slot;
                let writer = StatusWriter::start(&job.id, store, publisher);
                let on_status = |st: &ExecutionStatus| {
                    if st.state.is_final() {
                        writer.finish(st);
                        claim.release();
                    } else {
                        writer.progress(st);
                    }
                };
                exec::run(job, link, h, &on_status);
            });
        if let Err(e) = spawned {
            // The thread never ran; its claim went with it.
            let msg = format!("cannot start the execution thread: {e}");
            handle.update(|st| {
                st.state = ExecutionState::Failed;
                st.message = msg.clone();
            });
            if let Err(e) = self.store.update_execution(&handle.snapshot()) {
                tracing::error!(%id, error = %e, "cannot store the execution status");
            }
            return Err(ApiError::internal(msg));
        }
        Ok(())
    }
}

async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError::internal(format!("worker failed: {e}")))?
}

/// The in-process API is implemented on `Arc<Skills>`, so long work can move to a blocking
/// thread with its own reference.
#[derive(Debug, Clone)]
pub struct LocalSkills(pub Arc<Skills>);

#[async_trait::async_trait]
impl SkillsApi for LocalSkills {
    async fn create_demonstration(
        &self,
        req: CreateDemonstration,
    ) -> Result<DemonstrationInfo, ApiError> {
        let s = self.0.clone();
        blocking(move || {
            check_demo(&req.name, req.arms.keys().map(String::as_str))?;
            let mut arms = Vec::new();
            for (arm, file) in &req.arms {
                let format: Format = file.format.parse().map_err(|_| {
                    ApiError::invalid(format!(
                        "arm {arm}: format {:?}: expected tum, csv or qtm",
                        file.format
                    ))
                })?;
                let rec = io::parse(&file.data, format)
                    .map_err(|e| invalid_demo(format!("arm {arm}: {e}")))?;
                let track = match &file.body {
                    Some(b) => rec.track(b).ok_or_else(|| {
                        invalid_demo(format!("arm {arm}: no body {b:?} in the file"))
                    })?,
                    None => rec
                        .first_track()
                        .ok_or_else(|| invalid_demo(format!("arm {arm}: no track in the file")))?,
                };
                let samples = track
                    .contiguous()
                    .map_err(|e| invalid_demo(format!("arm {arm}: {e}")))?;
                arms.push(DemoArm {
                    arm: arm.clone(),
                    format: format.to_string(),
                    samples,
                });
            }
            s.store_demonstration(NewDemonstration {
                name: req.name,
                source: DemoSource::Upload,
                arms,
            })
        })
        .await
    }

    // SQLite calls wait for the disk (a commit for fsync), so every one runs on a blocking
    // thread, never on the async workers that serve HTTP and Zenoh.
    async fn list_demonstrations(&self) -> Result<Vec<DemonstrationInfo>, ApiError> {
        let s = self.0.clone();
        blocking(move || Ok(s.store.list_demonstrations()?)).await
    }

    async fn demonstration(&self, id: &str) -> Result<DemonstrationInfo, ApiError> {
        let (s, id) = (self.0.clone(), id.to_owned());
        blocking(move || {
            s.store
                .demonstration_info(&id)?
                .ok_or_else(|| ApiError::not_found(format!("no demonstration {id:?}")))
        })
        .await
    }

    async fn start_recording(&self, req: StartRecording) -> Result<RecordingInfo, ApiError> {
        let s = &self.0;
        let Some((session, keys)) = &s.zenoh else {
            return Err(ApiError::new(
                ErrorCode::Unavailable,
                "recording needs a Zenoh session",
            ));
        };
        dqdmp_msgs::validate_demo_name(&req.name).map_err(|e| ApiError::invalid(e.to_string()))?;
        let decimate = req.decimate.unwrap_or(1).max(1) as u64;
        let arms = req
            .arms
            .clone()
            .unwrap_or_else(|| vec!["left".into(), "right".into()]);
        dqdmp_msgs::validate_demo_arms(arms.iter().map(String::as_str))
            .map_err(|e| ApiError::invalid(e.to_string()))?;
        if let Some(bodies) = &req.bodies {
            dqdmp_msgs::validate_demo_arms(bodies.keys().map(String::as_str))
                .map_err(|e| ApiError::invalid(e.to_string()))?;
            for body in bodies.values() {
                check_name("body", body)?;
            }
        }
        if lock(&s.recordings).len() >= limits::MAX_RECORDINGS {
            return Err(limits::exceeded(format!(
                "max_recordings = {} recordings are already running; stop one first",
                limits::MAX_RECORDINGS
            )));
        }
        // Which key chunk (arm or body) records as which arms (one body may stand for both).
        let pairs: Vec<(String, String)> = match (req.source, &req.bodies) {
            (RecordingSource::Setpoint, _) | (RecordingSource::Mocap, None) => {
                arms.into_iter().map(|a| (a.clone(), a)).collect()
            }
            (RecordingSource::Mocap, Some(bodies)) => {
                bodies.iter().map(|(a, b)| (b.clone(), a.clone())).collect()
            }
        };
        let mut map: BTreeMap<String, Vec<String>> = BTreeMap::new();
        for (chunk, arm) in &pairs {
            map.entry(chunk.clone()).or_default().push(arm.clone());
        }
        let samples: Arc<Mutex<BTreeMap<String, Vec<Sample>>>> = Arc::new(Mutex::new(
            pairs.iter().map(|(_, a)| (a.clone(), Vec::new())).collect(),
        ));
        let sink = samples.clone();
        let k = keys.clone();
        let source = req.source;
        let counts = Arc::new(Mutex::new(BTreeMap::<String, u64>::new()));
        let full_warned = std::sync::atomic::AtomicBool::new(false);
        let key = match source {
            RecordingSource::Setpoint => keys.teleop_setpoint_any(),
            RecordingSource::Mocap => keys.mocap_pose_any(),
        }
        .map_err(|e| ApiError::internal(e.to_string()))?;
        let sub = session
            .declare_subscriber(key)
            .callback(move |sample| {
                let (chunk, t, pose) = match (source, k.parse(sample.key_expr().as_str())) {
                    (RecordingSource::Setpoint, Some(dqdmp_msgs::Key::TeleopSetPoint { arm })) => {
                        match dqdmp_msgs::decode_sample::<dqdmp_msgs::SetPoint>(&sample) {
                            // Before its first input the filter holds a configured pose:
                            // not part of the demonstration.
                            Ok(sp) if sp.status == dqdmp_msgs::SetPointStatus::Waiting => return,
                            Ok(sp) => (arm, sp.time, Some(sp.pose)),
                            Err(_) => return,
                        }
                    }
                    (RecordingSource::Mocap, Some(dqdmp_msgs::Key::MocapPose { body })) => {
                        match dqdmp_msgs::decode_sample::<dqdmp_msgs::PoseSample>(&sample) {
                            Ok(ps) => (body, ps.source_time, ps.pose),
                            Err(_) => return,
                        }
                    }
                    _ => return,
                };
                let Some(arms) = map.get(&chunk) else { return };
                let Some(pose) = pose else { return };
                for arm in arms {
                    let mut c = lock(&counts);
                    let n = c.entry(arm.clone()).or_insert(0);
                    *n += 1;
                    if !(*n - 1).is_multiple_of(decimate) {
                        continue;
                    }
                    let mut g = lock(&sink);
                    let list = g.entry(arm.clone()).or_default();
                    if list.last().is_none_or(|l| t > l.t) {
                        let full = list.len() >= limits::MAX_DEMO_SAMPLES
                            || list
                                .first()
                                .is_some_and(|f| t - f.t > limits::MAX_RECORDING_S);
                        if full {
                            if !full_warned.swap(true, Ordering::Relaxed) {
                                tracing::warn!(
                                    %arm,
                                    "recording reached max_recording_s = {} s or max_demo_samples = {}; \
                                     later samples are not kept",
                                    limits::MAX_RECORDING_S,
                                    limits::MAX_DEMO_SAMPLES
                                );
                            }
                            continue;
                        }
                        list.push(Sample { t, pose });
                    }
                }
            })
            .await
            .map_err(|e| ApiError::internal(format!("subscribe: {e}")))?;
        let id = s.next_id("rec");
        let info = RecordingInfo {
            id: id.clone(),
            name: req.name.clone(),
            state: "recording".into(),
            source: req.source,
            samples: BTreeMap::new(),
        };
        lock(&s.recordings).insert(
            id.clone(),
            Recording {
                info: info.clone(),
                samples,
                _sub: sub,
            },
        );
        tracing::info!(%id, "recording started");
        Ok(info)
    }

    async fn stop_recording(&self, id: &str) -> Result<DemonstrationInfo, ApiError> {
        // The recording stays in the map (and keeps recording) until its demonstration is
        // stored: a stop that fails validation (too few samples, too short) loses nothing,
        // and a later stop stores everything recorded.
        let (info, samples) = {
            let recs = lock(&self.0.recordings);
            let rec = recs
                .get(id)
                .ok_or_else(|| ApiError::not_found(format!("no active recording {id:?}")))?;
            (rec.info.clone(), lock(&rec.samples).clone())
        };
        let format = match info.source {
            RecordingSource::Setpoint => "setpoint",
            RecordingSource::Mocap => "mocap",
        };
        let s = self.0.clone();
        let name = info.name.clone();
        let stored = blocking(move || {
            s.store_demonstration(NewDemonstration {
                name,
                source: DemoSource::Recording,
                arms: samples
                    .into_iter()
                    .map(|(arm, samples)| DemoArm {
                        arm,
                        format: format.into(),
                        samples,
                    })
                    .collect(),
            })
        })
        .await;
        match stored {
            Ok(d) => {
                // Dropping it drops the subscriber.
                lock(&self.0.recordings).remove(id);
                tracing::info!(%id, demonstration = %d.id, "recording stored");
                Ok(d)
            }
            Err(mut e) => {
                tracing::warn!(%id, error = %e.message, "recording not stored; it keeps recording");
                e.message = format!(
                    "{}; recording {id} is kept and still recording: stop it again once it holds a \
                     valid demonstration",
                    e.message
                );
                Err(e)
            }
        }
    }

    async fn learn(&self, name: &str, req: LearnRequest) -> Result<SkillSummary, ApiError> {
        let s = self.0.clone();
        let name = name.to_owned();
        blocking(move || s.learn_blocking(&name, &req)).await
    }

    async fn list_skills(&self) -> Result<Vec<SkillSummary>, ApiError> {
        let s = self.0.clone();
        blocking(move || Ok(s.store.list_skills()?)).await
    }

    async fn skill(&self, name: &str, version: Option<u32>) -> Result<SkillSummary, ApiError> {
        let (s, name) = (self.0.clone(), name.to_owned());
        blocking(move || Ok(s.load_skill(&name, version)?.0)).await
    }

    async fn delete_skill(&self, name: &str) -> Result<usize, ApiError> {
        if lock(&self.0.executions).values().any(|h| {
            let st = h.snapshot();
            st.skill == name && !st.state.is_final()
        }) {
            return Err(ApiError::new(
                ErrorCode::ArmLeased,
                format!("skill {name:?} is executing; cancel it first"),
            ));
        }
        let (s, name) = (self.0.clone(), name.to_owned());
        blocking(move || match s.store.delete_skill(&name)? {
            0 => Err(ApiError::not_found(format!("no skill {name:?}"))),
            n => Ok(n),
        })
        .await
    }

    async fn skill_plot(&self, name: &str, version: Option<u32>) -> Result<String, ApiError> {
        let s = self.0.clone();
        let name = name.to_owned();
        blocking(move || s.plot_blocking(&name, version)).await
    }

    async fn execute(&self, name: &str, req: ExecuteRequest) -> Result<ExecutionStatus, ApiError> {
        let s = self.0.clone();
        let name = name.to_owned();
        blocking(move || s.execute_blocking(&name, &req)).await
    }

    async fn execution(&self, id: &str) -> Result<ExecutionStatus, ApiError> {
        let live = lock(&self.0.executions).get(id).map(|h| h.snapshot());
        match live {
            Some(st) => Ok(st),
            // One from before a restart: its last stored status.
            None => {
                let (s, id) = (self.0.clone(), id.to_owned());
                blocking(move || s.stored_execution(&id)).await
            }
        }
    }

    async fn cancel_execution(&self, id: &str) -> Result<ExecutionStatus, ApiError> {
        let live = lock(&self.0.executions).get(id).cloned();
        match live {
            Some(h) => {
                h.cancel.store(true, Ordering::SeqCst);
                Ok(h.snapshot())
            }
            // Not running in this process, so finished (or interrupted): nothing to cancel,
            // as for a live one that already ended.
            None => {
                let (s, id) = (self.0.clone(), id.to_owned());
                blocking(move || s.stored_execution(&id)).await
            }
        }
    }

    async fn arms(&self) -> Result<Vec<ArmView>, ApiError> {
        Ok(self
            .0
            .link
            .arm_names()
            .into_iter()
            .map(|arm| {
                let l = self.0.link.latest(&arm);
                ArmView {
                    age_s: l.as_ref().map(|(_, at)| at.elapsed().as_secs_f64()),
                    state: l.map(|(s, _)| s),
                    arm,
                }
            })
            .collect())
    }
}
