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
//! renews it every [`LEASE_CHECK`], so a lease that expired (the arm latched an error and
//! refused the stream, say) is taken again, and relative teleoperation then re-engages from
//! the arm's pose. While another client holds the arm the filter sends no commands.

use dqdmp_dmp::filter::{Filter, FilterConfig, Method};
use dqdmp_dq::Udq;
use dqdmp_msgs::{
    ArmCommand, ArmControlOp, ArmControlReply, ArmState, LeaseRequest, LeaseToken, PoseSample,
    SetPoint, SetPointStatus, SourceRef, decode_reply, decode_sample, encode, encoding, unix_ns,
    validate_name,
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
}

impl Default for TeleopConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            mode: TeleopMode::Relative,
            owner: None,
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

struct ArmLoop {
    name: String,
    filter: Filter,
    setpoints: zenoh::pubsub::Publisher<'static>,
    commands: Option<zenoh::pubsub::Publisher<'static>>,
    /// Latest arm pose from its state stream (relative teleoperation).
    arm_pose: Arc<Mutex<Option<Udq>>>,
    /// `arm pose ← set-point` offset, fixed at the first command (relative teleoperation).
    offset: Option<Udq>,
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
        let arm_pose = Arc::new(Mutex::new(None));
        if cfg.teleop.enabled && cfg.teleop.mode == TeleopMode::Relative {
            let slot = arm_pose.clone();
            let log = refusals.clone();
            let arm_name = arm.clone();
            let sub = ctx
                .session
                .declare_subscriber(ctx.keys.arm_state(arm)?)
                .callback(move |s| match decode_sample::<ArmState>(&s) {
                    Ok(st) => {
                        if let Ok(mut g) = slot.lock() {
                            *g = Some(st.pose);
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
            arm_pose,
            offset: None,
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
        owner,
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
        let owner = lock_loop(&shared)
            .map(|g| g.owner.clone())
            .unwrap_or_default();
        tokio::select! {
            () = keep_leases(&ctx, &shared, &owner) => {}
            () = ctx.shutdown.cancelled() => {}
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
            let held = lock_loop(shared).and_then(|g| g.arms.get(i).and_then(|a| a.token));
            let got = lease(ctx, arm, owner, held).await;
            let Some(mut g) = lock_loop(shared) else {
                return;
            };
            let Some(a) = g.arms.get_mut(i) else { continue };
            match got {
                Ok(t) if Some(t) == held => {}
                Ok(t) => {
                    tracing::info!(arm, owner, "teleoperation lease taken");
                    a.token = Some(t);
                    // A new lease may start where another stream left the arm.
                    a.offset = None;
                }
                Err(e) => {
                    if held.is_some() {
                        tracing::warn!(arm, error = %e, "teleoperation lease lost; commands paused");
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
                if n <= 10 || n % 1000 == 0 {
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
            step_arm(arm, publish, &self.frame, self.mode, &self.counters);
        }
    }
}

fn step_arm(arm: &mut ArmLoop, publish_it: bool, frame: &str, mode: TeleopMode, c: &Counters) {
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
    if let (Some(cmd_pub), Some(token)) = (&arm.commands, arm.token) {
        let target = match mode {
            TeleopMode::Absolute => Some(out.pose),
            TeleopMode::Relative => {
                if arm.offset.is_none() {
                    let current = arm.arm_pose.lock().ok().and_then(|g| *g);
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
