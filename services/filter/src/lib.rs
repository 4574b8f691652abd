//! dqdmp-filter: the teleoperation filter service. It subscribes to the mocap poses of the
//! bodies mapped to arms, runs one `dqdmp_dmp::filter` per arm at the controller rate (1 kHz
//! default) and publishes a [`SetPoint`] per arm per tick on `<root>/teleop/<arm>/setpoint`,
//! plus, with teleoperation enabled, an [`ArmCommand`] on `<root>/arm/<arm>/command`.
//!
//! It *is not* the filter algorithm (that is `dqdmp_dmp::filter`, used as is) nor an arm
//! controller: it is the clock, the plumbing and the bookkeeping around them.
//!
//! # Timing
//! A dedicated thread ticks at `k / f_c` after start (absolute deadlines, so the period never
//! drifts). At each tick it feeds the samples received since the last tick (stamped with their
//! arrival time on the same clock) and steps every arm once. A tick that comes late (the thread
//! was preempted) is caught up by stepping the missed ticks, so the filter clock stays on the
//! wall clock and no set-point sequence number is skipped; more than [`MAX_CATCH_UP`] missed
//! ticks resynchronise instead (counted in `resyncs`).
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

use dqdmp_dmp::filter::{Filter, FilterConfig, Method};
use dqdmp_dq::Udq;
use dqdmp_msgs::{
    ArmCommand, ArmState, PoseSample, SetPoint, SetPointStatus, SourceRef, decode_sample, encode,
    encoding, unix_ns, validate_name,
};
use dqdmp_runtime::{Counter, Health, ServiceContext};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use thiserror::Error;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

/// Most missed ticks replayed after a stall; beyond this the clock resynchronises.
pub const MAX_CATCH_UP: u64 = 200;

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

/// What the subscriber callbacks hand to the tick thread.
struct Inbound {
    arm: usize,
    sample: PoseSample,
    received_ns: u64,
    received: Instant,
}

#[derive(Clone)]
struct Counters {
    samples_in: Counter,
    malformed: Counter,
    gaps_in: Counter,
    accepted: Counter,
    rejected: Counter,
    holds: Counter,
    projections: Counter,
    setpoints: Counter,
    commands: Counter,
    publish_errors: Counter,
    late_ticks: Counter,
    max_lateness_us: Counter,
    resyncs: Counter,
}

impl Counters {
    fn new(h: &Health) -> Self {
        Self {
            samples_in: h.counter("samples_in"),
            malformed: h.counter("malformed"),
            gaps_in: h.counter("gaps_in"),
            accepted: h.counter("accepted"),
            rejected: h.counter("rejected"),
            holds: h.counter("holds"),
            projections: h.counter("projections"),
            setpoints: h.counter("setpoints"),
            commands: h.counter("commands"),
            publish_errors: h.counter("publish_errors"),
            late_ticks: h.counter("late_ticks"),
            max_lateness_us: h.counter("max_lateness_us"),
            resyncs: h.counter("resyncs"),
        }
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
    sequence: u64,
    last_source: Option<SourceRef>,
    last_stats: dqdmp_dmp::filter::FilterStats,
}

/// Runs until `ctx.shutdown` is cancelled.
pub async fn run(cfg: FilterServiceConfig, ctx: ServiceContext) -> Result<(), FilterServiceError> {
    cfg.validate()?;
    let counters = Counters::new(&ctx.health);
    let owner = cfg
        .teleop
        .owner
        .clone()
        .unwrap_or_else(|| format!("teleop/{}", ctx.health.instance()));
    let (tx, rx) = mpsc::channel::<Inbound>();
    let mut arms = Vec::new();
    let mut subscribers = Vec::new();
    for (i, (arm, input)) in cfg.arms.iter().enumerate() {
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
            let sub = ctx
                .session
                .declare_subscriber(ctx.keys.arm_state(arm)?)
                .callback(move |s| {
                    if let Ok(st) = decode_sample::<ArmState>(&s)
                        && let Ok(mut g) = slot.lock()
                    {
                        *g = Some(st.pose);
                    }
                })
                .await
                .map_err(zerr)?;
            subscribers.push(sub);
        }
        let tx = tx.clone();
        let c = counters.clone();
        let key = ctx.keys.mocap_pose(&input.body)?;
        let arm_name = arm.clone();
        let sub = ctx
            .session
            .declare_subscriber(key.clone())
            .callback(move |s| {
                let received = Instant::now();
                c.samples_in.inc();
                match decode_sample::<PoseSample>(&s) {
                    Ok(sample) => {
                        let _ = tx.send(Inbound {
                            arm: i,
                            sample,
                            received_ns: unix_ns(),
                            received,
                        });
                    }
                    Err(e) => {
                        c.malformed.inc();
                        tracing::warn!(arm = arm_name, error = %e, "malformed pose sample dropped");
                    }
                }
            })
            .await
            .map_err(zerr)?;
        tracing::info!(arm, key = %key, method = cfg.method.as_str(), "filtering");
        subscribers.push(sub);
        arms.push(ArmLoop {
            name: arm.clone(),
            filter,
            setpoints,
            commands,
            arm_pose,
            offset: None,
            sequence: 0,
            last_source: None,
            last_stats: Default::default(),
        });
    }
    drop(tx);
    let stop = Arc::new(AtomicBool::new(false));
    let ticker = {
        let stop = stop.clone();
        let frame = cfg.frame.clone();
        let mode = cfg.teleop.mode;
        let rate = cfg.params.control_rate_hz;
        std::thread::Builder::new()
            .name("dqdmp-filter-tick".into())
            .spawn(move || tick_loop(arms, rx, rate, &frame, mode, &owner, &counters, &stop))
            .map_err(|e| FilterServiceError::Config(format!("cannot spawn the tick thread: {e}")))?
    };
    ctx.shutdown.cancelled().await;
    stop.store(true, Ordering::Relaxed);
    let _ = tokio::task::spawn_blocking(move || ticker.join()).await;
    for s in subscribers {
        let _ = s.undeclare().await;
    }
    let summary = ctx.health.summary();
    tracing::info!(counters = ?summary.counters, "filter stopped");
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn tick_loop(
    mut arms: Vec<ArmLoop>,
    rx: mpsc::Receiver<Inbound>,
    rate_hz: f64,
    frame: &str,
    mode: TeleopMode,
    owner: &str,
    c: &Counters,
    stop: &AtomicBool,
) {
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut start = Instant::now();
    let mut k: u64 = 0;
    let mut rejections: u64 = 0;
    let seconds = |start: Instant, at: Instant| at.saturating_duration_since(start).as_secs_f64();
    while !stop.load(Ordering::Relaxed) {
        k += 1;
        let deadline = start + period.mul_f64(k as f64);
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
        let woke = Instant::now();
        let late = woke.saturating_duration_since(deadline);
        c.max_lateness_us.max(late.as_micros() as u64);
        if late > period / 2 {
            c.late_ticks.inc();
        }
        let missed = (late.as_secs_f64() * rate_hz) as u64;
        let steps = if missed > MAX_CATCH_UP {
            // A long stall (suspended process): restart the grid here rather than replay it.
            c.resyncs.inc();
            tracing::warn!(missed, "tick loop stalled; resynchronising");
            let elapsed = woke.saturating_duration_since(start);
            k = (elapsed.as_secs_f64() * rate_hz) as u64;
            start = woke - period.mul_f64(k as f64).min(elapsed);
            1
        } else {
            // The missed ticks are stepped now; the grid continues after them.
            k += missed;
            1 + missed
        };
        // Samples first: a sample is stamped with its arrival on the filter clock.
        while let Ok(msg) = rx.try_recv() {
            let Some(arm) = arms.get_mut(msg.arm) else {
                continue;
            };
            let Some(pose) = msg.sample.pose else {
                c.gaps_in.inc();
                continue;
            };
            let t = match arm.filter.now() {
                Some(_) => seconds(start, msg.received),
                // The first sample places the filter on the tick grid.
                None => (k - steps) as f64 / rate_hz,
            };
            match arm.filter.push_sample(t, &pose) {
                Ok(_) => {
                    arm.last_source = Some(SourceRef {
                        sequence: msg.sample.sequence,
                        publish_time_ns: msg.sample.publish_time_ns,
                        receive_time_ns: msg.received_ns,
                    });
                }
                Err(e) => {
                    // Logged at warn for the first ones and then every 1000th, so a broken
                    // source is visible without flooding the log at 100 Hz.
                    rejections += 1;
                    if rejections <= 10 || rejections % 1000 == 0 {
                        tracing::warn!(arm = arm.name, error = %e, rejections, "sample rejected");
                    } else {
                        tracing::debug!(arm = arm.name, error = %e, "sample rejected");
                    }
                }
            }
        }
        for _ in 0..steps {
            for arm in arms.iter_mut() {
                step_arm(arm, frame, mode, owner, c);
            }
        }
    }
}

fn step_arm(arm: &mut ArmLoop, frame: &str, mode: TeleopMode, owner: &str, c: &Counters) {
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
    let sp = SetPoint {
        sequence: arm.sequence,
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
    arm.sequence += 1;
    publish(&arm.setpoints, &sp, &c.setpoints, &c.publish_errors);
    if let Some(cmd_pub) = &arm.commands {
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
                owner: owner.to_owned(),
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
