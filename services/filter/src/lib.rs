//! dqdmp-filter: the teleoperation filter service. It subscribes to the mocap poses of the
//! bodies mapped to arms, runs one `dqdmp_dmp::filter` per arm at the controller rate (1 kHz
//! default) and publishes a [`SetPoint`] per arm per tick on `<root>/teleop/<arm>/setpoint`,
//! plus, with teleoperation enabled, an [`ArmCommand`] on `<root>/arm/<arm>/command`.
//!
//! It *is not* the filter algorithm (that is `dqdmp_dmp::filter`, used as is) nor an arm
//! controller: it is the clock, the plumbing and the bookkeeping around them.
//!
//! # Timing
//! Set-points lie on a fixed grid: slot `k` is due at `start + k / f_c` (absolute deadlines,
//! so the grid never drifts), and a set-point's `time` is its slot. Each arm's output stands at
//! a slot and advances one slot per step:
//! - a dedicated thread wakes at every deadline and steps every arm to the slot due (after a
//!   late wake-up, the missed slots in order, so no sequence number is skipped);
//! - a sample is fed to its filter the moment it arrives (stamped with its arrival on the same
//!   clock), and the arm's next slot is stepped and published right away, ahead of its
//!   deadline. That set-point is exactly the one the tick would have produced (the new ScLERP
//!   segment starts at the arm's current slot either way); publishing it early takes the wait
//!   for the next tick (0-1 ms, 0.5 ms on average) out of the mocap-to-set-point latency. An
//!   arm is never more than one slot ahead of the clock; the tick thread skips slots already
//!   published.
//!
//! After a stall of more than [`MAX_CATCH_UP`] slots the older steps are computed but not
//! published (consumers see the sequence gap); after [`MAX_STALL_S`] the filter restarts.
//!
//! # Stale input
//! A body that is lost (`pose: None`) or silent for longer than the filter's `timeout_s` makes
//! the filter stop its reference; the set-point then decelerates smoothly to rest and holds
//! ([`SetPointStatus::Holding`]). Rejected and malformed samples are counted (health counters
//! `malformed`, `rejected`, `gaps_in`, ...) and logged, never fatal.
//!
//! # Teleoperation
//! `absolute`: the arm is commanded the set-point pose itself (the mocap-to-robot transform
//! of the mocap service makes it a robot pose). `relative` (default): the first command is the
//! arm's current pose (from its state stream) and later ones move it by the same world-frame
//! displacement as the set-point, so the arm never starts with a jump.
//!
//! The commands carry the arm's lease token: the filter takes each arm's lease with
//! `<root>/arm/<arm>/control/lease` (label `teleop.owner`, default `teleop/<instance>`) and
//! renews it every [`LEASE_CHECK`]. While another client holds the arm the filter sends no
//! commands; the first lease it gets engages teleoperation from the arm's pose.
//!
//! # Pause and resume
//! Once teleoperation of an arm is engaged, the filter watches the stream it feeds: a gap
//! between two of its commands longer than `teleop.max_gap_ms` (the arm's watchdog has stopped
//! the arm, or is about to), no arm state for `teleop.state_timeout_ms`, a latched error, the
//! arm no longer following its lease, or the lease lost. Any of these **pauses** the arm's
//! teleoperation: the filter sends it no further command (it stops the lease it may still
//! hold, so the arm brakes and is free) and keeps publishing set-points. Restarting the old
//! stream would start away from where the arm came to rest, and the arm would latch
//! `cartesian_position_motion_generator_start_pose_invalid`; so only the operator resumes, with
//! the query `<root>/teleop/<arm>/resume` ([`TeleopResume`] → [`TeleopResumed`], or
//! `POST /v1/teleop/{arm}/resume` on the gateway). The filter then waits for the arm to rest
//! with no error (refusing with `arm_error` while one is latched: reset the arm first), takes a
//! new lease and re-anchors teleoperation at the arm's measured pose: the arm's filter starts
//! again at rest at the next mocap sample (a moving set-point would be a velocity step from
//! rest), and the first command is that pose. No command stream ever restarts away from the
//! arm. A filter that starts (or restarts after a crash) engages each arm once, at the arm's
//! pose, with its first lease; only a stream that broke under it waits for the resume.

use dqdmp_dmp::filter::{Filter, FilterConfig, Method};
use dqdmp_dq::Udq;
use dqdmp_msgs::{
    ArmCommand, ArmControlOp, ArmControlReply, ArmState, ArmStatus, ErrorReply, LeaseRequest,
    LeaseToken, PoseSample, SetPoint, SetPointStatus, SourceRef, StopRequest, TeleopResume,
    TeleopResumed, decode, decode_reply, decode_sample, encode, encoding, unix_ns, validate_name,
};
use dqdmp_runtime::{Counter, Health, Refusals, ServiceContext};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use thiserror::Error;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

/// Most missed slots published after a stall; older ones are stepped but not published.
pub const MAX_CATCH_UP: u64 = 200;

/// A stall longer than this (seconds) restarts the filters instead of stepping through it.
pub const MAX_STALL_S: f64 = 10.0;

/// How often the teleoperation lease of each arm is renewed (or taken, when it is not held).
pub const LEASE_CHECK: Duration = Duration::from_millis(500);

/// Longest a resume waits for the arm to come to rest before it refuses (`arm_not_ready`).
pub const RESUME_WAIT: Duration = Duration::from_secs(3);

/// Every joint slower than this [rad/s]: the arm rests.
const REST_DQ: f64 = 1e-3;

/// Why the service cannot start.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum FilterServiceError {
    /// Invalid configuration.
    #[error("invalid filter config: {0}")]
    Config(String),
    /// A key could not be built.
    #[error(transparent)]
    Key(#[from] dqdmp_msgs::KeyError),
    /// Zenoh refused a declaration.
    #[error("zenoh: {0}")]
    Zenoh(String),
}

fn zerr(e: impl std::fmt::Display) -> FilterServiceError {
    FilterServiceError::Zenoh(e.to_string())
}

/// How teleoperation commands relate to the set-points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TeleopMode {
    /// Command the set-point pose itself.
    Absolute,
    /// Start at the arm's current pose and apply the set-point's displacement since then.
    #[default]
    Relative,
}

/// `[filter.teleop]`: arm commands from the set-points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeleopConfig {
    /// Publish arm commands.
    #[serde(default)]
    pub enabled: bool,
    /// Absolute or relative.
    #[serde(default)]
    pub mode: TeleopMode,
    /// Lease owner id in the commands (default `teleop/<instance>`).
    pub owner: Option<String>,
    /// A longer gap between two commands pauses the arm's teleoperation [ms]: the arm has
    /// stopped on its watchdog (20 ms of silence after its 5 ms jitter buffer ran out).
    #[serde(default = "default_max_gap_ms")]
    pub max_gap_ms: u64,
    /// No arm state for this long pauses the arm's teleoperation [ms]: the filter cannot see
    /// whether the arm still follows (a cut link).
    #[serde(default = "default_state_timeout_ms")]
    pub state_timeout_ms: u64,
}

fn default_max_gap_ms() -> u64 {
    25
}
fn default_state_timeout_ms() -> u64 {
    100
}

impl Default for TeleopConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            mode: TeleopMode::Relative,
            owner: None,
            max_gap_ms: default_max_gap_ms(),
            state_timeout_ms: default_state_timeout_ms(),
        }
    }
}

/// One arm's input.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmInput {
    /// Mocap body (wire name) that drives the arm.
    pub body: String,
}

/// The `[filter]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterServiceConfig {
    /// Coupled (ScLERP + DQ-DMP, default) or decoupled.
    #[serde(default = "coupled")]
    pub method: Method,
    /// The filter's parameters (limit, K, τ, rate, timeout, ...).
    #[serde(default = "default_params")]
    pub params: FilterConfig,
    /// Arm → body. Default: the mocap section's body-to-arm map.
    #[serde(default)]
    pub arms: BTreeMap<String, ArmInput>,
    /// Frame name written into set-points.
    #[serde(default = "world")]
    pub frame: String,
    /// Teleoperation.
    #[serde(default)]
    pub teleop: TeleopConfig,
}

fn coupled() -> Method {
    Method::Coupled
}
fn world() -> String {
    "world".into()
}

/// The filter's defaults, with a teleoperation-sized stale timeout (0.25 s: 25 missed samples
/// at 100 Hz) instead of the library's 1 s.
pub fn default_params() -> FilterConfig {
    FilterConfig {
        timeout_s: 0.25,
        ..FilterConfig::default()
    }
}

impl Default for FilterServiceConfig {
    fn default() -> Self {
        Self {
            method: Method::Coupled,
            params: default_params(),
            arms: BTreeMap::new(),
            frame: world(),
            teleop: TeleopConfig::default(),
        }
    }
}

impl FilterServiceConfig {
    /// Fills `arms` from a body-to-arm map (`arm → body`) when none is configured.
    pub fn with_arm_map(mut self, map: &BTreeMap<String, String>) -> Self {
        if self.arms.is_empty() {
            self.arms = map
                .iter()
                .map(|(a, b)| (a.clone(), ArmInput { body: b.clone() }))
                .collect();
        }
        self
    }

    /// Checks names and parameters.
    pub fn validate(&self) -> Result<(), FilterServiceError> {
        self.params
            .validate()
            .map_err(|e| FilterServiceError::Config(e.to_string()))?;
        if self.arms.is_empty() {
            return Err(FilterServiceError::Config(
                "no arms: set [filter.arms.<arm>] body = .. or map bodies to arms in [mocap.bodies]"
                    .into(),
            ));
        }
        for (a, i) in &self.arms {
            validate_name(a).map_err(|e| FilterServiceError::Config(format!("arm: {e}")))?;
            validate_name(&i.body)
                .map_err(|e| FilterServiceError::Config(format!("arm {a} body: {e}")))?;
        }
        validate_name(&self.frame)
            .map_err(|e| FilterServiceError::Config(format!("frame: {e}")))?;
        Ok(())
    }
}

#[derive(Clone)]
struct Counters {
    samples_in: Counter,
    gaps_in: Counter,
    accepted: Counter,
    rejected: Counter,
    holds: Counter,
    projections: Counter,
    setpoints: Counter,
    on_arrival: Counter,
    commands: Counter,
    publish_errors: Counter,
    late_ticks: Counter,
    max_lateness_us: Counter,
    unpublished_steps: Counter,
    restarts: Counter,
    teleop_pauses: Counter,
    teleop_resumes: Counter,
}

impl Counters {
    fn new(h: &Health) -> Self {
        // Bumped by the refusal log (`Refusals`); listed from the start, at zero.
        h.counter("malformed");
        Self {
            samples_in: h.counter("samples_in"),
            gaps_in: h.counter("gaps_in"),
            accepted: h.counter("accepted"),
            rejected: h.counter("rejected"),
            holds: h.counter("holds"),
            projections: h.counter("projections"),
            setpoints: h.counter("setpoints"),
            on_arrival: h.counter("setpoints_on_arrival"),
            commands: h.counter("commands"),
            publish_errors: h.counter("publish_errors"),
            late_ticks: h.counter("late_ticks"),
            max_lateness_us: h.counter("max_lateness_us"),
            unpublished_steps: h.counter("unpublished_steps"),
            restarts: h.counter("restarts"),
            teleop_pauses: h.counter("teleop_pauses"),
            teleop_resumes: h.counter("teleop_resumes"),
        }
    }
}

/// The controller grid: slot `k` is due at `start + k / f_c`. `start` never moves, so the
/// grid cannot drift.
#[derive(Clone, Copy)]
struct Clock {
    start: Instant,
    rate_hz: f64,
}

impl Clock {
    /// The last slot due at `at`.
    fn slot(&self, at: Instant) -> u64 {
        (at.saturating_duration_since(self.start).as_secs_f64() * self.rate_hz) as u64
    }
    fn due(&self, slot: u64) -> Instant {
        self.start + Duration::from_secs_f64(slot as f64 / self.rate_hz)
    }
    fn seconds(&self, at: Instant) -> f64 {
        at.saturating_duration_since(self.start).as_secs_f64()
    }
}

/// The arm as its state stream last showed it.
#[derive(Debug, Clone, Copy, Default)]
struct Seen {
    pose: Option<Udq>,
    /// When the last state arrived.
    at: Option<Instant>,
    status: Option<ArmStatus>,
    error: bool,
    /// The lease holder is this filter.
    ours: bool,
}

/// Where an arm's teleoperation stands (see the module docs, "Pause and resume").
#[derive(Debug, Clone, PartialEq)]
enum Teleop {
    /// Not engaged yet: the first lease engages it at the arm's pose.
    Idle,
    /// Streaming under the lease since `since`; `following` once the arm showed it follows.
    Engaged { since: Instant, following: bool },
    /// The stream broke: no command until the operator resumes.
    Paused { reason: String },
}

impl Teleop {
    /// Whether `other` is the same state (engaged since the same instant), whatever the tick
    /// learnt about the arm meanwhile.
    fn same_phase(&self, other: &Teleop) -> bool {
        match (self, other) {
            (Teleop::Engaged { since: a, .. }, Teleop::Engaged { since: b, .. }) => a == b,
            _ => std::mem::discriminant(self) == std::mem::discriminant(other),
        }
    }
}

/// The pause rules of [`TeleopConfig`].
#[derive(Debug, Clone, Copy)]
struct Rules {
    max_gap: Duration,
    state_timeout: Duration,
}

struct ArmLoop {
    name: String,
    filter: Filter,
    setpoints: zenoh::pubsub::Publisher<'static>,
    commands: Option<zenoh::pubsub::Publisher<'static>>,
    /// The arm's state stream, as last seen (teleoperation).
    seen: Arc<Mutex<Seen>>,
    /// The session and the arm's `control/stop` key, to end the lease the moment it pauses.
    stop: Option<(zenoh::Session, zenoh::key_expr::KeyExpr<'static>)>,
    teleop: Teleop,
    /// When the last command went out.
    last_command_at: Option<Instant>,
    /// The last set-point stepped (published or not): sequence and pose, the resume's anchor.
    last_setpoint: Option<(u64, Udq)>,
    /// `arm pose ← set-point` offset, fixed at the first command (relative teleoperation).
    offset: Option<Udq>,
    /// The measured pose a resume anchors the first command at (else the state stream's).
    anchor: Option<Udq>,
    /// The arm's lease, when the filter holds it: commands go out only then.
    token: Option<LeaseToken>,
    /// Set-point sequence: one per filter step, so unpublished steps show as a gap.
    sequence: u64,
    /// The slot the arm's output stands at (at most one ahead of the clock).
    stepped: u64,
    /// A sample arrived while the arm was already one slot ahead: step it ahead again at the
    /// next slot instead of waiting for the one after.
    fresh: bool,
    last_source: Option<SourceRef>,
    last_stats: dqdmp_dmp::filter::FilterStats,
}

/// Everything the tick thread and the subscriber callbacks share, behind one mutex: a step
/// costs a few hundred nanoseconds, so neither side ever waits long for the other.
struct Loop {
    clock: Clock,
    arms: Vec<ArmLoop>,
    method: Method,
    params: FilterConfig,
    frame: String,
    mode: TeleopMode,
    owner: String,
    rules: Rules,
    counters: Counters,
    rejections: u64,
}

/// Runs until `ctx.shutdown` is cancelled.
pub async fn run(cfg: FilterServiceConfig, ctx: ServiceContext) -> Result<(), FilterServiceError> {
    cfg.validate()?;
    let counters = Counters::new(&ctx.health);
    let refusals = Refusals::new(&ctx.health);
    let owner = cfg
        .teleop
        .owner
        .clone()
        .unwrap_or_else(|| format!("teleop/{}", ctx.health.instance()));
    let mut arms = Vec::new();
    let mut subscribers = Vec::new();
    let mut inputs = Vec::new();
    for (arm, input) in &cfg.arms {
        let filter = Filter::new(cfg.method, cfg.params)
            .map_err(|e| FilterServiceError::Config(e.to_string()))?;
        let setpoints = ctx
            .session
            .declare_publisher(ctx.keys.teleop_setpoint(arm)?)
            .encoding(encoding::<SetPoint>())
            .congestion_control(CongestionControl::Block)
            .priority(Priority::RealTime)
            .express(true)
            .await
            .map_err(zerr)?;
        let commands = if cfg.teleop.enabled {
            Some(
                ctx.session
                    .declare_publisher(ctx.keys.arm_command(arm)?)
                    .encoding(encoding::<ArmCommand>())
                    .congestion_control(CongestionControl::Block)
                    .priority(Priority::RealTime)
                    .express(true)
                    .await
                    .map_err(zerr)?,
            )
        } else {
            None
        };
        let seen = Arc::new(Mutex::new(Seen::default()));
        if cfg.teleop.enabled {
            let slot = seen.clone();
            let log = refusals.clone();
            let arm_name = arm.clone();
            let label = owner.clone();
            let sub = ctx
                .session
                .declare_subscriber(ctx.keys.arm_state(arm)?)
                .callback(move |s| match decode_sample::<ArmState>(&s) {
                    Ok(st) => {
                        if let Ok(mut g) = slot.lock() {
                            *g = Seen {
                                pose: Some(st.pose),
                                at: Some(Instant::now()),
                                status: Some(st.status),
                                error: st.error.is_some(),
                                ours: st.owner.as_deref() == Some(label.as_str()),
                            };
                        }
                    }
                    Err(e) => log.refuse(
                        "arm_states_undecodable",
                        format_args!("undecodable state of arm {arm_name} dropped: {e}"),
                    ),
                })
                .await
                .map_err(zerr)?;
            subscribers.push(sub);
        }
        inputs.push((arm.clone(), ctx.keys.mocap_pose(&input.body)?));
        arms.push(ArmLoop {
            name: arm.clone(),
            filter,
            setpoints,
            commands,
            seen,
            stop: if cfg.teleop.enabled {
                Some((
                    ctx.session.clone(),
                    ctx.keys.arm_control(arm, ArmControlOp::Stop)?,
                ))
            } else {
                None
            },
            teleop: Teleop::Idle,
            last_command_at: None,
            last_setpoint: None,
            offset: None,
            anchor: None,
            token: None,
            sequence: 0,
            stepped: 0,
            fresh: false,
            last_source: None,
            last_stats: Default::default(),
        });
    }
    let shared = Arc::new(Mutex::new(Loop {
        clock: Clock {
            start: Instant::now(),
            rate_hz: cfg.params.control_rate_hz,
        },
        arms,
        method: cfg.method,
        params: cfg.params,
        frame: cfg.frame.clone(),
        mode: cfg.teleop.mode,
        owner: owner.clone(),
        rules: Rules {
            max_gap: Duration::from_millis(cfg.teleop.max_gap_ms.max(1)),
            state_timeout: Duration::from_millis(cfg.teleop.state_timeout_ms.max(1)),
        },
        counters: counters.clone(),
        rejections: 0,
    }));
    for (i, (arm, key)) in inputs.into_iter().enumerate() {
        let c = counters.clone();
        let shared = shared.clone();
        let arm_name = arm.clone();
        let log = refusals.clone();
        let sub = ctx
            .session
            .declare_subscriber(key.clone())
            .callback(move |s| {
                let received = Instant::now();
                let received_ns = unix_ns();
                c.samples_in.inc();
                match decode_sample::<PoseSample>(&s) {
                    Ok(sample) => {
                        if let Ok(mut g) = shared.lock() {
                            g.on_sample(i, &sample, received, received_ns);
                        }
                    }
                    // Counted in `malformed`.
                    Err(e) => log.refuse(
                        "malformed",
                        format_args!("malformed pose sample for arm {arm_name} dropped: {e}"),
                    ),
                }
            })
            .await
            .map_err(zerr)?;
        tracing::info!(arm, key = %key, method = cfg.method.as_str(), "filtering");
        subscribers.push(sub);
    }
    let stop = Arc::new(AtomicBool::new(false));
    let ticker = {
        let stop = stop.clone();
        let shared = shared.clone();
        std::thread::Builder::new()
            .name("dqdmp-filter-tick".into())
            .spawn(move || tick_loop(&shared, &stop))
            .map_err(|e| FilterServiceError::Config(format!("cannot spawn the tick thread: {e}")))?
    };
    if cfg.teleop.enabled {
        // Resumes are rare operator actions: a few may wait, more are refused at once.
        let (tx, rx) = tokio::sync::mpsc::channel(8);
        let mut queryables = Vec::new();
        for (i, arm) in cfg.arms.keys().enumerate() {
            let tx = tx.clone();
            let log = refusals.clone();
            let q = ctx
                .session
                .declare_queryable(ctx.keys.teleop_resume(arm)?)
                .callback(move |q| {
                    if tx.try_send((i, q)).is_err() {
                        log.refuse(
                            "resumes_dropped",
                            format_args!("resume query dropped: too many in progress"),
                        );
                    }
                })
                .await
                .map_err(zerr)?;
            queryables.push(q);
        }
        drop(tx);
        let names: Vec<String> = cfg.arms.keys().cloned().collect();
        tokio::select! {
            () = keep_leases(&ctx, &shared, &owner) => {}
            () = serve_resumes(&ctx, &shared, &names, rx) => {}
            () = ctx.shutdown.cancelled() => {}
        }
        for q in queryables {
            let _ = q.undeclare().await;
        }
    } else {
        ctx.shutdown.cancelled().await;
    }
    stop.store(true, Ordering::Relaxed);
    let _ = tokio::task::spawn_blocking(move || ticker.join()).await;
    for s in subscribers {
        let _ = s.undeclare().await;
    }
    let summary = ctx.health.summary();
    tracing::info!(counters = ?summary.counters, "filter stopped");
    Ok(())
}

fn lock_loop(shared: &Mutex<Loop>) -> Option<std::sync::MutexGuard<'_, Loop>> {
    shared.lock().ok()
}

/// Takes and renews the lease of every arm, forever (see the module docs).
async fn keep_leases(ctx: &ServiceContext, shared: &Mutex<Loop>, owner: &str) {
    let names: Vec<String> = lock_loop(shared)
        .map(|g| g.arms.iter().map(|a| a.name.clone()).collect())
        .unwrap_or_default();
    loop {
        for (i, arm) in names.iter().enumerate() {
            let Some((held, teleop)) =
                lock_loop(shared).and_then(|g| g.arms.get(i).map(|a| (a.token, a.teleop.clone())))
            else {
                return;
            };
            if matches!(teleop, Teleop::Paused { .. }) {
                // A paused arm gets no command: end the lease it may still hold, so it
                // brakes (if it still runs) and is free for others until the resume.
                if let Some(token) = held {
                    let r = stop_lease(ctx, arm, token).await;
                    tracing::info!(arm, result = ?r, "teleoperation paused: lease stopped");
                    if let Some(mut g) = lock_loop(shared)
                        && let Some(a) = g.arms.get_mut(i)
                        && a.token == Some(token)
                    {
                        a.token = None;
                    }
                }
                continue;
            }
            let got = lease(ctx, arm, owner, held).await;
            let Some(mut g) = lock_loop(shared) else {
                return;
            };
            let counters = g.counters.clone();
            let Some(a) = g.arms.get_mut(i) else { continue };
            if !a.teleop.same_phase(&teleop) {
                // A pause or a resume came in meanwhile; it decides.
                continue;
            }
            match got {
                Ok(t) if Some(t) == held => {}
                Ok(t) => {
                    a.token = Some(t);
                    if matches!(a.teleop, Teleop::Engaged { .. }) {
                        // The old lease ended under the stream: a new one would restart it
                        // from wherever the arm stopped.
                        a.pause("the lease ended under the stream".into(), &counters);
                    } else {
                        tracing::info!(arm, owner, "teleoperation lease taken");
                        a.offset = None;
                    }
                }
                Err(e) => {
                    if matches!(a.teleop, Teleop::Engaged { .. }) {
                        a.pause(format!("lease lost: {e}"), &counters);
                    } else {
                        tracing::debug!(arm, error = %e, "teleoperation lease not granted");
                    }
                    a.token = None;
                }
            }
        }
        tokio::time::sleep(LEASE_CHECK).await;
    }
}

/// Ends the lease of `token` on `arm` (the arm brakes and frees it); the arm's reply text.
async fn stop_lease(ctx: &ServiceContext, arm: &str, token: LeaseToken) -> Result<String, String> {
    let key = ctx
        .keys
        .arm_control(arm, ArmControlOp::Stop)
        .map_err(|e| e.to_string())?;
    let bytes = encode(&StopRequest { token }).map_err(|e| e.to_string())?;
    match control_query(ctx, key, Some((bytes, encoding::<StopRequest>()))).await? {
        ArmControlReply::Accepted { message } => Ok(message),
        other => Err(format!("unexpected reply to stop: {other:?}")),
    }
}

/// One query of the arm control queryable: its reply, or the refusal as text.
async fn control_query(
    ctx: &ServiceContext,
    key: zenoh::key_expr::KeyExpr<'static>,
    body: Option<(Vec<u8>, zenoh::bytes::Encoding)>,
) -> Result<ArmControlReply, String> {
    let mut get = ctx.session.get(key.clone()).timeout(LEASE_CHECK);
    if let Some((b, e)) = body {
        get = get.payload(b).encoding(e);
    }
    let replies = get.await.map_err(|e| e.to_string())?;
    let reply = replies
        .recv_async()
        .await
        .map_err(|_| format!("no answer on {key}"))?;
    let r = match reply.result() {
        Ok(s) => decode_reply::<ArmControlReply>(Ok(&s.payload().to_bytes())),
        Err(e) => decode_reply::<ArmControlReply>(Err(&e.payload().to_bytes())),
    };
    r.map_err(|e| e.to_string())
}

/// A refused resume: the `ErrorReply` code and message.
type Refusal = (&'static str, String);

/// Answers the resume queries (`(arm index, query)`), one at a time, until the queryables
/// close.
async fn serve_resumes(
    ctx: &ServiceContext,
    shared: &Mutex<Loop>,
    names: &[String],
    mut rx: tokio::sync::mpsc::Receiver<(usize, zenoh::query::Query)>,
) {
    while let Some((i, query)) = rx.recv().await {
        let Some(arm) = names.get(i).map(String::as_str) else {
            continue;
        };
        let req = match query
            .payload()
            .map(|p| decode::<TeleopResume>(&p.to_bytes()))
        {
            Some(Ok(r)) => Ok(r),
            Some(Err(e)) => Err(("invalid_request", format!("undecodable TeleopResume: {e}"))),
            None => Err((
                "invalid_request",
                "a resume carries a TeleopResume".to_owned(),
            )),
        };
        let answer = match req {
            Ok(r) => resume(ctx, shared, i, arm, &r).await,
            Err(e) => Err(e),
        };
        let sent = match answer.map(|ok| encode(&ok)) {
            Ok(Ok(bytes)) => {
                query
                    .reply(query.key_expr().clone(), bytes)
                    .encoding(encoding::<TeleopResumed>())
                    .await
            }
            Ok(Err(e)) => reply_error(&query, "internal", e.to_string()).await,
            Err((code, message)) => {
                tracing::warn!(arm, code, %message, "resume refused");
                reply_error(&query, code, message).await
            }
        };
        if let Err(e) = sent {
            tracing::debug!(arm, error = %e, "resume reply failed");
        }
    }
}

async fn reply_error(
    query: &zenoh::query::Query,
    code: &str,
    message: String,
) -> zenoh::Result<()> {
    let e = ErrorReply {
        code: code.to_owned(),
        message,
    };
    query
        .reply_err(encode(&e).unwrap_or_default())
        .encoding(encoding::<ErrorReply>())
        .await
}

/// The operator's resume of arm `i` (see the module docs).
async fn resume(
    ctx: &ServiceContext,
    shared: &Mutex<Loop>,
    i: usize,
    arm: &str,
    req: &TeleopResume,
) -> Result<TeleopResumed, Refusal> {
    let gone = || ("unavailable", "the filter is shutting down".to_owned());
    let (teleop, owner, mode) = lock_loop(shared)
        .and_then(|g| {
            let a = g.arms.get(i)?;
            Some((a.teleop.clone(), g.owner.clone(), g.mode))
        })
        .ok_or_else(gone)?;
    let state_key = ctx
        .keys
        .arm_control(arm, ArmControlOp::State)
        .map_err(|e| ("internal", e.to_string()))?;
    let state = || async {
        match control_query(ctx, state_key.clone(), None).await {
            Ok(ArmControlReply::State(s)) => Ok(*s),
            Ok(other) => Err(("internal", format!("unexpected reply to state: {other:?}"))),
            Err(e) => Err(("unavailable", format!("arm {arm}: {e}"))),
        }
    };
    if !matches!(teleop, Teleop::Paused { .. }) {
        let st = state().await?;
        let setpoint_sequence = lock_loop(shared)
            .and_then(|g| g.arms.get(i).and_then(|a| a.last_setpoint.map(|x| x.0)));
        return Ok(TeleopResumed {
            arm: arm.to_owned(),
            owner,
            was_paused: false,
            pose: st.pose,
            state_sequence: st.sequence,
            setpoint_sequence,
        });
    }
    // The anchor must be where the arm stays: wait until it rests, free of errors.
    let t0 = Instant::now();
    let st = loop {
        let st = state().await?;
        if let Some(e) = &st.error {
            return Err((
                "arm_error",
                format!("arm {arm} has latched {e}: reset it (control/reset) before resuming"),
            ));
        }
        if let Some(o) = st.owner.as_deref()
            && o != owner
        {
            return Err(("arm_leased", format!("arm {arm} is leased by {o}")));
        }
        if st.status == ArmStatus::Idle && st.dq.iter().all(|v| v.abs() < REST_DQ) {
            break st;
        }
        if t0.elapsed() > RESUME_WAIT {
            return Err((
                "arm_not_ready",
                format!(
                    "arm {arm} did not come to rest within {RESUME_WAIT:?} (status {:?})",
                    st.status
                ),
            ));
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    if mode == TeleopMode::Absolute {
        // Absolute commands are the set-point itself: only where it meets the arm.
        let sp = lock_loop(shared).and_then(|g| g.arms.get(i).and_then(|a| a.last_setpoint));
        if let Some((_, p)) = sp {
            let d = st.pose.conj() * p;
            let (m, rad) = (d.translation().norm(), d.rotation().angle());
            if m > 1e-3 || rad > 1e-2 {
                return Err((
                    "arm_not_ready",
                    format!(
                        "absolute teleoperation: the set-point is {:.1} mm / {rad:.3} rad from arm {arm}; bring the hand to the arm first",
                        m * 1e3
                    ),
                ));
            }
        }
    }
    let held = lock_loop(shared).and_then(|g| g.arms.get(i).and_then(|a| a.token));
    let token = lease(ctx, arm, &owner, held).await.map_err(|e| {
        if e.contains("leased") {
            ("arm_leased", e)
        } else {
            ("unavailable", e)
        }
    })?;
    let mut g = lock_loop(shared).ok_or_else(gone)?;
    let (counters, method, params) = (g.counters.clone(), g.method, g.params);
    let a = g.arms.get_mut(i).ok_or_else(gone)?;
    a.token = Some(token);
    // The arm rests; a set-point that moves would be a velocity step from rest (a jerk the
    // arm refuses). So the filter starts again at rest at the next sample and accelerates
    // from there within its limits, and the first command is the measured pose itself.
    let setpoint_sequence = a.last_setpoint.map(|x| x.0);
    if let Ok(f) = Filter::new(method, params) {
        a.filter = f;
        a.last_stats = Default::default();
    }
    a.offset = None;
    a.anchor = Some(st.pose);
    a.teleop = Teleop::Engaged {
        since: Instant::now(),
        following: false,
    };
    a.last_command_at = None;
    counters.teleop_resumes.inc();
    tracing::info!(
        arm,
        operator = req.operator,
        owner,
        state_sequence = st.sequence,
        "teleoperation resumed at the arm's pose"
    );
    Ok(TeleopResumed {
        arm: arm.to_owned(),
        owner,
        was_paused: true,
        pose: st.pose,
        state_sequence: st.sequence,
        setpoint_sequence,
    })
}

/// One lease query: `renew` the held lease, or take a new one.
async fn lease(
    ctx: &ServiceContext,
    arm: &str,
    owner: &str,
    renew: Option<LeaseToken>,
) -> Result<LeaseToken, String> {
    let key = ctx
        .keys
        .arm_control(arm, ArmControlOp::Lease)
        .map_err(|e| e.to_string())?;
    let req = LeaseRequest {
        owner: owner.to_owned(),
        renew,
    };
    let bytes = encode(&req).map_err(|e| e.to_string())?;
    let replies = ctx
        .session
        .get(key)
        .payload(bytes)
        .encoding(encoding::<LeaseRequest>())
        .timeout(LEASE_CHECK)
        .await
        .map_err(|e| e.to_string())?;
    let reply = replies
        .recv_async()
        .await
        .map_err(|_| format!("arm {arm} did not answer the lease query"))?;
    let r = match reply.result() {
        Ok(s) => decode_reply::<ArmControlReply>(Ok(&s.payload().to_bytes())),
        Err(e) => decode_reply::<ArmControlReply>(Err(&e.payload().to_bytes())),
    };
    match r? {
        ArmControlReply::Leased(g) => Ok(g.token),
        other => Err(format!("unexpected reply to lease: {other:?}")),
    }
}

/// Steps every arm at its slot. The thread sleeps to the absolute deadline of the next slot;
/// after a late wake-up, [`Loop::advance`] steps the missed slots in order.
fn tick_loop(shared: &Mutex<Loop>, stop: &AtomicBool) {
    let Ok(clock) = shared.lock().map(|g| g.clock) else {
        return;
    };
    let period = Duration::from_secs_f64(1.0 / clock.rate_hz);
    let mut next: u64 = 1;
    while !stop.load(Ordering::Relaxed) {
        let deadline = clock.due(next);
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
        let woke = Instant::now();
        let Ok(mut g) = shared.lock() else {
            return;
        };
        let late = woke.saturating_duration_since(deadline);
        g.counters.max_lateness_us.max(late.as_micros() as u64);
        if late > period / 2 {
            g.counters.late_ticks.inc();
        }
        let slot = clock.slot(woke).max(next);
        for i in 0..g.arms.len() {
            g.advance(i, slot);
            if std::mem::take(&mut g.arms[i].fresh) {
                g.advance(i, slot + 1);
            }
        }
        drop(g);
        next = slot + 1;
    }
}

impl Loop {
    /// A sample for arm `i`: the slots already due are stepped first (they could not know
    /// it), then the sample starts its segment and the next slot is stepped and published at
    /// once, ahead of its deadline. The set-point is the same one the tick would have produced
    /// (the segment starts at the arm's current slot either way); only its publication moves
    /// earlier, so the latency is transport plus one step instead of up to a whole period.
    fn on_sample(&mut self, i: usize, sample: &PoseSample, received: Instant, received_ns: u64) {
        let slot = self.clock.slot(received);
        let rate = self.clock.rate_hz;
        let at = self.clock.seconds(received);
        self.advance(i, slot);
        let Some(arm) = self.arms.get_mut(i) else {
            return;
        };
        let Some(pose) = sample.pose else {
            self.counters.gaps_in.inc();
            return;
        };
        let t = match arm.filter.now() {
            Some(_) => at,
            // The first sample places the filter on the slot it stands at.
            None => arm.stepped as f64 / rate,
        };
        match arm.filter.push_sample(t, &pose) {
            Ok(_) => {
                arm.last_source = Some(SourceRef {
                    sequence: sample.sequence,
                    publish_time_ns: sample.publish_time_ns,
                    receive_time_ns: received_ns,
                });
                if arm.stepped <= slot {
                    self.counters.on_arrival.inc();
                    self.advance(i, slot + 1);
                } else {
                    arm.fresh = true;
                }
            }
            Err(e) => {
                // Logged at warn for the first ones and then every 1000th, so a broken source
                // is visible without flooding the log at 100 Hz.
                self.rejections += 1;
                let n = self.rejections;
                if n <= 10 || n.is_multiple_of(1000) {
                    tracing::warn!(arm = arm.name, error = %e, rejections = n, "sample rejected");
                } else {
                    tracing::debug!(arm = arm.name, error = %e, "sample rejected");
                }
            }
        }
    }

    /// Steps arm `i` up to `slot`. Beyond [`MAX_CATCH_UP`] missed slots (the process was
    /// stopped) the older steps are still computed, so the filter's motion and clock stay
    /// continuous, but not published: their sequence numbers are skipped, which consumers
    /// see as a gap. A stall longer than [`MAX_STALL_S`] restarts the filter: it waits for the
    /// next sample and starts at rest there.
    fn advance(&mut self, i: usize, slot: u64) {
        let rate = self.clock.rate_hz;
        let Some(arm) = self.arms.get_mut(i) else {
            return;
        };
        if arm.stepped >= slot {
            return;
        }
        let missed = slot - arm.stepped;
        if missed as f64 > MAX_STALL_S * rate {
            if let Ok(f) = Filter::new(self.method, self.params) {
                tracing::warn!(
                    arm = arm.name,
                    stalled_s = missed as f64 / rate,
                    "stalled; filter restarted, the next sample places it at rest"
                );
                arm.filter = f;
                arm.last_stats = Default::default();
                self.counters.restarts.inc();
            }
            arm.stepped = slot;
            return;
        }
        let published_from = slot.saturating_sub(MAX_CATCH_UP);
        while arm.stepped < slot {
            arm.stepped += 1;
            let publish = arm.stepped > published_from;
            step_arm(
                arm,
                publish,
                &self.frame,
                self.mode,
                self.rules,
                &self.counters,
            );
        }
    }
}

impl ArmLoop {
    fn pause(&mut self, reason: String, c: &Counters) {
        tracing::warn!(arm = self.name, %reason, "teleoperation paused: no command until resumed (<root>/teleop/<arm>/resume)");
        c.teleop_pauses.inc();
        self.teleop = Teleop::Paused { reason };
        self.offset = None;
        // A command caught by the stall between its check and its delivery may still reach
        // the arm, as the first of a new stream away from it; the arm holds a first command
        // for its jitter buffer (5 ms), and a stop sent now drops it there. Sent without
        // waiting for the reply (this is the tick thread).
        if let (Some((session, key)), Some(token)) = (&self.stop, self.token.take())
            && let Ok(bytes) = encode(&StopRequest { token })
        {
            let sent = session
                .get(key.clone())
                .payload(bytes)
                .encoding(encoding::<StopRequest>())
                .priority(Priority::RealTime)
                .timeout(LEASE_CHECK)
                .callback(|_| {})
                .wait();
            if let Err(e) = sent {
                tracing::warn!(arm = self.name, error = %e, "stop on pause not sent");
            }
        }
    }

    /// Why the engaged stream must stop now, if it must (see the module docs).
    fn broken(&mut self, now: Instant, rules: Rules) -> Option<String> {
        let Teleop::Engaged { since, following } = &mut self.teleop else {
            return None;
        };
        if let Some(t) = self.last_command_at {
            let gap = now.saturating_duration_since(t);
            if gap > rules.max_gap {
                return Some(format!(
                    "{} ms without a command (max_gap_ms {}): the arm's watchdog stops it",
                    gap.as_millis(),
                    rules.max_gap.as_millis()
                ));
            }
        }
        let seen = self.seen.lock().map(|g| *g).unwrap_or_default();
        let last = seen.at.map_or(*since, |t| t.max(*since));
        let silent = now.saturating_duration_since(last);
        if silent > rules.state_timeout {
            return Some(format!("no arm state for {} ms", silent.as_millis()));
        }
        if seen.error {
            return Some("the arm latched an error".into());
        }
        let follows = seen.ours && seen.status == Some(ArmStatus::Following);
        if *following && !follows {
            return Some(format!(
                "the arm stopped following the stream (status {:?})",
                seen.status
            ));
        }
        *following |= follows;
        None
    }
}

fn step_arm(
    arm: &mut ArmLoop,
    publish_it: bool,
    frame: &str,
    mode: TeleopMode,
    rules: Rules,
    c: &Counters,
) {
    let Some(out) = arm.filter.step() else {
        return;
    };
    let stats = arm.filter.stats();
    let prev = arm.last_stats;
    c.accepted.add(stats.accepted - prev.accepted);
    c.rejected.add(stats.rejected() - prev.rejected());
    c.holds.add(stats.holds - prev.holds);
    c.projections.add(stats.projections - prev.projections);
    arm.last_stats = stats;
    let sequence = arm.sequence;
    arm.sequence += 1;
    arm.last_setpoint = Some((sequence, out.pose));
    if !publish_it {
        c.unpublished_steps.inc();
        return;
    }
    let sp = SetPoint {
        sequence,
        time: out.t.max(0.0),
        publish_time_ns: unix_ns(),
        frame: frame.to_owned(),
        pose: out.pose,
        velocity: out.vel.to_array(),
        acceleration: out.acc.to_array(),
        status: if out.holding {
            SetPointStatus::Holding
        } else {
            SetPointStatus::Tracking
        },
        source: arm.last_source,
    };
    publish(&arm.setpoints, &sp, &c.setpoints, &c.publish_errors);
    if arm.commands.is_none() {
        return;
    }
    let Some(token) = arm.token else {
        return;
    };
    let now = Instant::now();
    if let Some(reason) = arm.broken(now, rules) {
        arm.pause(reason, c);
        return;
    }
    if matches!(arm.teleop, Teleop::Paused { .. }) {
        return;
    }
    if let Some(cmd_pub) = &arm.commands {
        let target = match mode {
            TeleopMode::Absolute => Some(out.pose),
            TeleopMode::Relative => {
                if arm.offset.is_none() {
                    let current = arm
                        .anchor
                        .take()
                        .or_else(|| arm.seen.lock().ok().and_then(|g| g.pose));
                    arm.offset = current.map(|a| a * out.pose.conj());
                    if let Some(o) = arm.offset {
                        tracing::info!(arm = arm.name, offset = ?o.to_array(), "teleoperation engaged");
                    }
                }
                arm.offset.map(|o| (o * out.pose).renormalize())
            }
        };
        if let Some(pose) = target {
            let cmd = ArmCommand {
                token,
                sequence: sp.sequence,
                time_ns: sp.publish_time_ns,
                pose,
                velocity: Some(sp.velocity),
            };
            publish(cmd_pub, &cmd, &c.commands, &c.publish_errors);
            arm.last_command_at = Some(now);
            if arm.teleop == Teleop::Idle {
                arm.teleop = Teleop::Engaged {
                    since: now,
                    following: false,
                };
            }
        }
    }
}

fn publish<T: dqdmp_msgs::Payload>(
    p: &zenoh::pubsub::Publisher<'static>,
    v: &T,
    ok: &Counter,
    err: &Counter,
) {
    match encode(v).map(|b| p.put(b).wait()) {
        Ok(Ok(())) => ok.inc(),
        Ok(Err(e)) => {
            err.inc();
            tracing::warn!(error = %e, "publish failed");
        }
        Err(e) => {
            err.inc();
            tracing::error!(error = %e, "value does not encode");
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn config_defaults_and_arm_map() {
        let map: BTreeMap<String, String> =
            [("left".to_owned(), "wl".to_owned())].into_iter().collect();
        let cfg: FilterServiceConfig =
            toml::from_str("method = \"decoupled\"\n[params]\nstiffness = 80.0\n").unwrap();
        assert_eq!(cfg.method, Method::Decoupled);
        assert_eq!(cfg.params.stiffness, 80.0);
        let cfg = cfg.with_arm_map(&map);
        assert_eq!(cfg.arms["left"].body, "wl");
        cfg.validate().unwrap();
        assert!(FilterServiceConfig::default().validate().is_err());
        assert!(toml::from_str::<FilterServiceConfig>("methdo = \"coupled\"\n").is_err());
        let bad = FilterServiceConfig {
            params: FilterConfig {
                control_rate_hz: 5.0,
                ..default_params()
            },
            ..cfg
        };
        assert!(bad.validate().is_err());
    }
}
