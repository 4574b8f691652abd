//! How an execution reaches the arms: [`ArmLink`].
//!
//! [`ZenohArms`] is the real path: it publishes [`ArmCommand`]s on `<root>/arm/<arm>/command`
//! and follows `<root>/arm/<arm>/state`, so the arm service may run in this process or on
//! another machine. Executions stream [`ZenohArms::lead_samples`] ahead of time; the arm
//! service's jitter buffer runs each command on its own tick. [`SimArms`] drives the
//! simulated dual arm of `dqdmp-panda` directly, one control step per command: paced at 1 kHz
//! wall clock (`realtime`), or as fast as it steps, so tests can execute skills
//! deterministically and faster than real time.
//!
//! An execution takes each arm's lease first ([`ArmLink::lease`]: a secret token every
//! command carries). A cancelled or failed execution replaces what the arms buffered
//! ([`ArmLink::brake`]) with commands that brake along the paths, or ends its streams with
//! [`ArmLink::stop`] (the arm drops what it buffered and brakes at once), instead of running
//! out the lead and its watchdog; a finished one releases the lease ([`ArmLink::release`]).
//!
//! Only the bench's arm names (`left`, `right`) are followed: a state for any other name is
//! dropped and counted, so made-up names cannot grow memory. [`SimArms`] is the arm service's
//! own bench ([`dqdmp_panda::LeasedBench`]: leases, refusals, the latched command, the `stop`
//! reply and the state), stepped one command per tick.

use dqdmp_dq::Udq;
use dqdmp_msgs::{
    ArmCommand, ArmControlOp, ArmControlReply, ArmState, BrakeRequest, KeyError, Keys,
    LeaseRequest, LeaseToken, Payload, StopRequest, StreamStats, decode_reply, encode, encoding,
};
use dqdmp_panda::bench::CommandRefusal;
use dqdmp_panda::lease::{End, LeaseRefusal};
use dqdmp_panda::sim::ArmStatus as SimStatus;
use dqdmp_panda::{ArmConfig, ArmError, ArmSide, DualArmConfig, LeasedBench, StreamView};
use dqdmp_runtime::{Health, Refusals};
use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// Why an arm link could not do what it was asked.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ArmLinkError {
    /// The bench has no arm of this name (only `left` and `right`).
    #[error("no arm {0:?}")]
    UnknownArm(String),
    /// The arm's lease refused (another lease is held, the token is dead, the sequence stale).
    #[error("{}: arm {arm}: {refusal}", refusal.code())]
    Lease {
        /// The arm.
        arm: String,
        /// Why.
        refusal: LeaseRefusal,
    },
    /// The arm took the lease's command but refused to run it (an error latched, busy).
    #[error("arm {arm}: {refusal}")]
    Command {
        /// The arm.
        arm: String,
        /// Why.
        refusal: CommandRefusal,
    },
    /// The arm ran the command and it broke a controller rule (the error is now latched).
    #[error("arm {arm}: {source}")]
    Arm {
        /// The arm.
        arm: String,
        /// The rule it broke.
        source: ArmError,
    },
    /// The arm service did not answer a control query in time.
    #[error("arm {arm} did not answer {op} within {timeout:?}")]
    NoAnswer {
        /// The arm.
        arm: String,
        /// The query.
        op: ArmControlOp,
        /// How long it waited.
        timeout: Duration,
    },
    /// The arm service refused a control query (`code: message` of its error reply) or its
    /// reply did not decode.
    #[error("arm {arm} {op}: {message}")]
    Refused {
        /// The arm.
        arm: String,
        /// The query.
        op: ArmControlOp,
        /// The reply's code and message.
        message: String,
    },
    /// The arm service answered with another reply than the query's.
    #[error("unexpected reply to {op}: {reply}")]
    Unexpected {
        /// The query.
        op: ArmControlOp,
        /// The reply, for the log.
        reply: String,
    },
    /// A key could not be built.
    #[error(transparent)]
    Key(#[from] KeyError),
    /// A payload did not encode.
    #[error("encoding: {0}")]
    Encode(#[from] dqdmp_msgs::EncodeError),
    /// Zenoh refused a declaration, a put or a query.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The arms' health counters could not be made.
    #[error("health: {0}")]
    Health(String),
}

impl ArmLinkError {
    /// A [`ArmLink::brake`] the arm refused because its stream had already run the sequence
    /// (the error reply's code `too_late`): a later sequence may still be braked from.
    pub fn is_too_late(&self) -> bool {
        matches!(self, Self::Refused { op: ArmControlOp::Brake, message, .. } if message.starts_with("too_late"))
    }
}

fn zerr(e: impl std::fmt::Display) -> ArmLinkError {
    ArmLinkError::Zenoh(e.to_string())
}

/// One arm's kinematic description, for checking plans before they run.
#[derive(Debug, Clone)]
pub struct ArmModel {
    /// The arm's configuration (limits, IK, end effector).
    pub config: ArmConfig,
    /// `world_T_base`.
    pub base: Udq,
}

impl ArmModel {
    /// Arm `arm` (`left`, `right`) of a dual-arm configuration; `None` for another name or a
    /// mount whose base pose is invalid.
    pub fn of(cfg: &DualArmConfig, arm: &str) -> Option<Self> {
        let m = cfg.mount(side(arm)?);
        Some(Self {
            config: m.arm.clone(),
            base: m.base_pose().ok()?,
        })
    }
}

/// The arms as an execution sees them.
pub trait ArmLink: Send + Sync + std::fmt::Debug + 'static {
    /// Names of the arms (`left`, `right`).
    fn arm_names(&self) -> Vec<String>;
    /// The latest state of an arm and when it arrived.
    fn latest(&self, arm: &str) -> Option<(ArmState, Instant)>;
    /// Every state of an arm since the last call, oldest first (a bounded backlog: the
    /// oldest go when nobody takes them).
    fn take_states(&self, arm: &str) -> Vec<ArmState>;
    /// The arm's state from the arm itself rather than the stream (which anyone who may
    /// publish there could write into), to confirm a state that would end an execution.
    /// `None`: no better source than the stream. `fresh`: ask the arm now, even if a recent
    /// answer could be reused (a reused answer may predate the state being judged).
    fn confirm(&self, _arm: &str, _fresh: bool) -> Option<ArmState> {
        None
    }
    /// The arm's model, for plan checks.
    fn model(&self, arm: &str) -> Option<ArmModel>;
    /// Takes the arm's command lease for `owner` (a non-secret label, shown in the arm's
    /// states); `Ok` with the lease's secret token, `Err` when the arm refused or did not
    /// answer. Blocks until the arm answers (bounded).
    fn lease(&self, arm: &str, owner: &str) -> Result<LeaseToken, String>;
    /// Sends one command (carrying the lease's token).
    fn command(&self, arm: &str, cmd: &ArmCommand) -> Result<(), ArmLinkError>;
    /// Called once per control period after every arm got its command.
    fn tick(&self) {}
    /// The lease `token` is done: the arm runs out what it buffered and frees the lease.
    fn release(&self, arm: &str, token: &LeaseToken);
    /// The holder of `token` ends its stream now: the arm drops the commands it has not
    /// executed yet, brakes to rest within its limits and frees the lease. `Ok` with what the
    /// arm did (a no-op when nobody holds the lease); `Err` when another lease is held or the
    /// arm did not answer. Blocks until the arm answers (bounded).
    fn stop(&self, arm: &str, token: &LeaseToken) -> Result<String, ArmLinkError>;
    /// The holder of `token` sends its commands from sequence `from` on again (the stop that
    /// keeps the path replaces the ones not yet run): the arm drops what it buffered from
    /// there. `Err` when the arm has run `from` already (`too_late`), another lease is held,
    /// or the arm did not answer. Blocks until the arm answers (bounded).
    fn brake(&self, arm: &str, token: &LeaseToken, from: u64) -> Result<String, ArmLinkError>;
    /// How many sequences past the newest executed one a [`ArmLink::brake`] should start so
    /// that it reaches the arm before the arm runs them (the state's and the query's transit).
    /// 0: the link runs each command as it is sent (nothing is buffered).
    fn brake_margin(&self) -> u64 {
        0
    }
    /// Whether executions must pace themselves at the control rate (false: as fast as the
    /// link steps, for simulation in tests).
    fn realtime(&self) -> bool;
    /// How many samples ahead of its clock a real-time execution may send: the arms buffer
    /// them and execute each on its tick, so a late wake-up of the sender costs nothing.
    fn lead_samples(&self) -> usize {
        0
    }
}

/// States kept per arm for [`ArmLink::take_states`] (4 s at 1 kHz).
const BACKLOG: usize = 4096;

fn push_bounded(q: &mut VecDeque<ArmState>, s: ArmState) {
    if q.len() == BACKLOG {
        q.pop_front();
    }
    q.push_back(s);
}

fn side(arm: &str) -> Option<ArmSide> {
    ArmSide::from_name(arm)
}

fn side_of(arm: &str) -> Result<ArmSide, ArmLinkError> {
    side(arm).ok_or_else(|| ArmLinkError::UnknownArm(arm.to_owned()))
}

/// The arm service's default lease timeout: the simulation ticks only while commanded, so
/// its leases expire after this many silent steps.
const SIM_LEASE_TICKS: u64 = 200;

#[derive(Debug)]
struct SimInner {
    bench: LeasedBench,
    /// Steps taken: the lease clock.
    tick: u64,
    /// Sequence of the command given this tick, per arm.
    commanded: [Option<u64>; 2],
    /// Sequence of the last command executed, per arm.
    last: [Option<u64>; 2],
    backlog: [VecDeque<ArmState>; 2],
}

/// The simulated dual arm, stepped by the commands themselves.
#[derive(Debug)]
pub struct SimArms {
    inner: Mutex<SimInner>,
    cfg: DualArmConfig,
    realtime: bool,
}

impl SimArms {
    /// Two simulated arms at their initial configurations; `realtime` paces executions at
    /// 1 kHz wall clock.
    pub fn new(cfg: DualArmConfig, realtime: bool) -> Result<Self, ArmLinkError> {
        let bench =
            LeasedBench::simulated(&cfg, SIM_LEASE_TICKS).map_err(|e| ArmLinkError::Arm {
                arm: "left/right".into(),
                source: e,
            })?;
        Ok(Self {
            inner: Mutex::new(SimInner {
                bench,
                tick: 0,
                commanded: [None, None],
                last: [None, None],
                backlog: Default::default(),
            }),
            cfg,
            realtime,
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, SimInner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Disturbs arm `arm` over the ticks `[from, from + ticks)` counted from now, i.e. while
    /// it executes the commands `from..from + ticks` of a stream that starts next (each
    /// command is one tick here). A push's offset is in the world frame. Tests and
    /// experiments only: nothing else reaches it.
    pub fn disturb(
        &self,
        arm: &str,
        what: dqdmp_panda::Disturbance,
        from: u64,
        ticks: u64,
    ) -> Result<(), ArmLinkError> {
        let s = side_of(arm)?;
        self.lock().bench.disturb(s, Some((what, from, ticks)));
        Ok(())
    }
}

impl SimInner {
    /// The stream as the bench sees it: one command per step, no transport, nothing buffered.
    fn view(&self, s: ArmSide, position: Option<u64>) -> StreamView {
        let executed = self.bench.executed(s);
        StreamView {
            running: self.bench.arms().arm(s).status() == SimStatus::CartesianStreaming,
            position,
            buffered: 0,
            // Every command runs on its tick.
            stats: (executed > 0).then(|| StreamStats {
                received: executed,
                executed,
                max_arrival_gap_ms: 1.0,
                success_rate: 1.0,
                min_success_rate: 1.0,
                ..StreamStats::default()
            }),
        }
    }
}

impl ArmLink for SimArms {
    fn arm_names(&self) -> Vec<String> {
        vec!["left".into(), "right".into()]
    }

    fn take_states(&self, arm: &str) -> Vec<ArmState> {
        let Some(s) = side(arm) else {
            return Vec::new();
        };
        self.lock().backlog[s.index()].drain(..).collect()
    }

    fn latest(&self, arm: &str) -> Option<(ArmState, Instant)> {
        let s = side(arm)?;
        let mut g = self.lock();
        let view = g.view(s, None);
        Some((
            g.bench.state(s, &view, dqdmp_msgs::unix_ns()),
            Instant::now(),
        ))
    }

    fn model(&self, arm: &str) -> Option<ArmModel> {
        ArmModel::of(&self.cfg, arm)
    }

    fn lease(&self, arm: &str, owner: &str) -> Result<LeaseToken, String> {
        let s = side_of(arm).map_err(|e| e.to_string())?;
        let mut g = self.lock();
        let tick = g.tick;
        let req = LeaseRequest {
            owner: owner.to_owned(),
            renew: None,
        };
        let (grant, new) = g.bench.grant(s, &req, tick).map_err(|refusal| {
            ArmLinkError::Lease {
                arm: arm.to_owned(),
                refusal,
            }
            .to_string()
        })?;
        if new {
            g.last[s.index()] = None;
        }
        Ok(grant.token)
    }

    fn command(&self, arm: &str, cmd: &ArmCommand) -> Result<(), ArmLinkError> {
        let s = side_of(arm)?;
        let mut g = self.lock();
        if let Err(refusal) = g.bench.admit(s, &cmd.token, cmd.sequence, false) {
            g.bench.refused(s);
            return Err(match refusal {
                CommandRefusal::Lease(refusal) => ArmLinkError::Lease {
                    arm: arm.to_owned(),
                    refusal,
                },
                refusal => ArmLinkError::Command {
                    arm: arm.to_owned(),
                    refusal,
                },
            });
        }
        match g
            .bench
            .execute(s, cmd.sequence, &cmd.pose.to_array(), false)
        {
            Ok(()) => {
                let tick = g.tick;
                g.bench.accepted(s, cmd.sequence, tick);
                g.commanded[s.index()] = Some(cmd.sequence);
                g.last[s.index()] = Some(cmd.sequence);
                Ok(())
            }
            Err(source) => {
                g.bench.refused(s);
                Err(ArmLinkError::Arm {
                    arm: arm.to_owned(),
                    source,
                })
            }
        }
    }

    fn tick(&self) {
        let mut g = self.lock();
        g.bench.step();
        g.tick += 1;
        let tick = g.tick;
        for s in ArmSide::BOTH {
            let i = s.index();
            let seq = g.commanded[i].take();
            let view = g.view(s, seq);
            let st = g.bench.state(s, &view, dqdmp_msgs::unix_ns());
            push_bounded(&mut g.backlog[i], st);
            // Each command runs on its own step: nothing is ever buffered.
            g.bench.expire(s, tick, false);
        }
    }

    fn stop(&self, arm: &str, token: &LeaseToken) -> Result<String, ArmLinkError> {
        let s = side_of(arm)?;
        let mut g = self.lock();
        let (tick, at) = (g.tick, g.last[s.index()]);
        let view = g.view(s, at);
        // Nothing is buffered here (each command runs on its own step), so the stop starts
        // braking on the next step, as the arm service's does.
        g.bench
            .end(s, token, End::Stop, tick, &view)
            .map(|(_, message)| message)
            .map_err(|refusal| ArmLinkError::Lease {
                arm: arm.to_owned(),
                refusal,
            })
    }

    fn brake(&self, arm: &str, token: &LeaseToken, from: u64) -> Result<String, ArmLinkError> {
        let s = side_of(arm)?;
        let mut g = self.lock();
        let lease = |refusal| ArmLinkError::Lease {
            arm: arm.to_owned(),
            refusal,
        };
        g.bench.lease(s).check(token, u64::MAX).map_err(lease)?;
        // Each command runs on its own step: only sequences not sent yet can be replaced.
        if let Some(at) = g.last[s.index()]
            && at >= from
        {
            return Err(ArmLinkError::Refused {
                arm: arm.to_owned(),
                op: ArmControlOp::Brake,
                message: format!(
                    "too_late: arm {arm}: the stream already stands at sequence {at}, not before {from}"
                ),
            });
        }
        g.bench.rewind(s, token, from).map_err(lease)?;
        Ok(format!(
            "0 buffered commands from sequence {from} on dropped; send their replacements"
        ))
    }

    fn release(&self, arm: &str, token: &LeaseToken) {
        let Some(s) = side(arm) else { return };
        let mut g = self.lock();
        let (tick, at) = (g.tick, g.last[s.index()]);
        let view = g.view(s, at);
        // Refused when another lease holds the arm, a no-op when ours was stopped already.
        let _ = g.bench.end(s, token, End::Release, tick, &view);
        g.bench.expire(s, tick, false);
        // The real arm's watchdog brings it to rest; do the same here, synchronously.
        g.bench.settle(s);
    }

    fn realtime(&self) -> bool {
        self.realtime
    }
}

#[derive(Debug, Default)]
struct Followed {
    /// Keyed by the bench's arm names only (see [`ZenohArms::new`]): at most two entries.
    latest: BTreeMap<String, (ArmState, Instant)>,
    backlog: BTreeMap<String, VecDeque<ArmState>>,
}

type StateMap = Arc<Mutex<Followed>>;

/// Where [`ZenohArms`] counts the states it drops: the service's health once known
/// ([`ZenohArms::count_in`]), a private one before.
#[derive(Debug)]
struct DropLog {
    service: OnceLock<Refusals>,
    fallback: Refusals,
}

impl DropLog {
    fn get(&self) -> &Refusals {
        self.service.get().unwrap_or(&self.fallback)
    }
}

/// Samples an execution streams ahead over Zenoh by default (250 ms): with the arm service's
/// 5 ms jitter buffer, the sender may stall 255 ms before the arm misses a command, and
/// another 20 ms (bridged) before the watchdog stops it. A loaded 2-core VM stalls single
/// threads for 100-130 ms often and was seen at 207 ms (150 ms, the first choice, left a
/// 33 ms margin in a busy demo run). A cancel does not pay for the lead: the execution sends
/// the arm an explicit stop ([`ArmLink::stop`]), which drops the buffered samples and brakes
/// at once.
pub const DEFAULT_LEAD_SAMPLES: usize = 250;

/// How far past the newest executed sequence a stop along the path starts over Zenoh (30 ms):
/// the state that named it and the `brake` query are both in transit, a few milliseconds on
/// one host and under 10 across a switched network; a `brake` that still comes too late is
/// refused and tried again further on.
pub const BRAKE_MARGIN_SAMPLES: u64 = 30;

/// How long [`ZenohArms::stop`], [`ZenohArms::lease`] and [`ZenohArms::release`] wait for
/// the arm service's answer.
const STOP_TIMEOUT: Duration = Duration::from_secs(1);

/// How long [`ZenohArms::confirm`] waits for the arm's state, and how long one confirmation
/// stands for the states that follow it (so a flood of forged states costs one query each
/// time, not one each).
const CONFIRM_TIMEOUT: Duration = Duration::from_millis(200);
const CONFIRM_REUSE: Duration = Duration::from_millis(20);

/// The arms over Zenoh: commands published, states followed.
pub struct ZenohArms {
    session: zenoh::Session,
    keys: Keys,
    states: StateMap,
    lead: usize,
    publishers: BTreeMap<String, zenoh::pubsub::Publisher<'static>>,
    _sub: zenoh::pubsub::Subscriber<()>,
    cfg: DualArmConfig,
    drops: Arc<DropLog>,
    confirmed: Mutex<BTreeMap<String, (Instant, ArmState)>>,
}

impl std::fmt::Debug for ZenohArms {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohArms")
            .field("arms", &self.publishers.keys().collect::<Vec<_>>())
            .finish_non_exhaustive()
    }
}

impl ZenohArms {
    /// Declares the command publishers of `left` and `right` and the state subscriber.
    /// `cfg` must describe the same arms as the arm service's configuration (plans are
    /// checked against it).
    pub async fn new(
        session: &zenoh::Session,
        keys: &Keys,
        cfg: DualArmConfig,
    ) -> Result<Self, ArmLinkError> {
        let states: StateMap = Arc::default();
        let st = states.clone();
        let k = keys.clone();
        let drops = Arc::new(DropLog {
            service: OnceLock::new(),
            fallback: Refusals::new(
                &Health::new("skills", "arms").map_err(|e| ArmLinkError::Health(e.to_string()))?,
            ),
        });
        let dl = drops.clone();
        let sub = session
            .declare_subscriber(keys.arm_state_any()?)
            .callback(move |sample| {
                let arm = match k.parse(sample.key_expr().as_str()) {
                    Some(dqdmp_msgs::Key::ArmState { arm }) if side(&arm).is_some() => arm,
                    _ => {
                        dl.get().refuse(
                            "arm_states_unknown_arm",
                            format_args!("state for unknown arm key {} dropped", sample.key_expr()),
                        );
                        return;
                    }
                };
                match dqdmp_msgs::decode_sample::<ArmState>(&sample) {
                    Ok(s) => {
                        let mut g = st.lock().unwrap_or_else(|p| p.into_inner());
                        push_bounded(g.backlog.entry(arm.clone()).or_default(), s.clone());
                        g.latest.insert(arm, (s, Instant::now()));
                    }
                    Err(e) => dl.get().refuse(
                        "arm_states_undecodable",
                        format_args!("undecodable state of arm {arm} dropped: {e}"),
                    ),
                }
            })
            .await
            .map_err(zerr)?;
        let mut publishers = BTreeMap::new();
        for arm in ["left", "right"] {
            let p = session
                .declare_publisher(keys.arm_command(arm)?)
                .encoding(encoding::<ArmCommand>())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .priority(zenoh::qos::Priority::RealTime)
                .express(true)
                .await
                .map_err(zerr)?;
            publishers.insert(arm.to_owned(), p);
        }
        Ok(Self {
            session: session.clone(),
            keys: keys.clone(),
            states,
            lead: DEFAULT_LEAD_SAMPLES,
            publishers,
            _sub: sub,
            cfg,
            drops,
            confirmed: Mutex::default(),
        })
    }

    /// Counts the states it drops in `health` (unknown arm names, undecodable) from now on;
    /// call once, when the service's health exists.
    pub fn count_in(&self, health: &Health) {
        let _ = self.drops.service.set(Refusals::new(health));
    }

    /// How many states for made-up arm names were dropped, and how many arms are followed.
    pub fn followed(&self) -> (u64, usize) {
        let g = self.states.lock().unwrap_or_else(|p| p.into_inner());
        (
            self.drops.get().count("arm_states_unknown_arm"),
            g.latest.len().max(g.backlog.len()),
        )
    }

    /// One control query to `arm`, its reply decoded.
    fn control(
        &self,
        arm: &str,
        op: ArmControlOp,
        body: Option<(Vec<u8>, zenoh::bytes::Encoding)>,
        timeout: Duration,
    ) -> Result<ArmControlReply, ArmLinkError> {
        use zenoh::Wait;
        let key = self.keys.arm_control(arm, op)?;
        let mut get = self.session.get(key).timeout(timeout);
        if let Some((b, enc)) = body {
            get = get.payload(b).encoding(enc);
        }
        let replies = get.wait().map_err(zerr)?;
        let reply = replies.recv().map_err(|_| ArmLinkError::NoAnswer {
            arm: arm.to_owned(),
            op,
            timeout,
        })?;
        let r = match reply.result() {
            Ok(sample) => decode_reply(Ok(&sample.payload().to_bytes())),
            Err(e) => decode_reply(Err(&e.payload().to_bytes())),
        };
        r.map_err(|message| ArmLinkError::Refused {
            arm: arm.to_owned(),
            op,
            message,
        })
    }
}

fn body<T: Payload>(v: &T) -> Result<Option<(Vec<u8>, zenoh::bytes::Encoding)>, ArmLinkError> {
    Ok(Some((encode(v)?, encoding::<T>())))
}

impl ZenohArms {
    /// Streams `samples` ahead instead of [`DEFAULT_LEAD_SAMPLES`]; at most the arm service's
    /// `max_lead_ms`.
    pub fn with_lead(mut self, samples: usize) -> Self {
        self.lead = samples;
        self
    }
}

impl ArmLink for ZenohArms {
    fn arm_names(&self) -> Vec<String> {
        self.publishers.keys().cloned().collect()
    }

    fn latest(&self, arm: &str) -> Option<(ArmState, Instant)> {
        self.states
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .latest
            .get(arm)
            .cloned()
    }

    fn take_states(&self, arm: &str) -> Vec<ArmState> {
        self.states
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .backlog
            .get_mut(arm)
            .map(|q| q.drain(..).collect())
            .unwrap_or_default()
    }

    fn model(&self, arm: &str) -> Option<ArmModel> {
        ArmModel::of(&self.cfg, arm)
    }

    fn command(&self, arm: &str, cmd: &ArmCommand) -> Result<(), ArmLinkError> {
        use zenoh::Wait;
        let p = self
            .publishers
            .get(arm)
            .ok_or_else(|| ArmLinkError::UnknownArm(arm.to_owned()))?;
        let bytes = encode(cmd)?;
        p.put(bytes).wait().map_err(zerr)
    }

    fn confirm(&self, arm: &str, fresh: bool) -> Option<ArmState> {
        let mut cache = self.confirmed.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((at, st)) = cache.get(arm)
            && !fresh
            && at.elapsed() < CONFIRM_REUSE
        {
            return Some(st.clone());
        }
        drop(cache);
        match self.control(arm, ArmControlOp::State, None, CONFIRM_TIMEOUT) {
            Ok(ArmControlReply::State(st)) => {
                cache = self.confirmed.lock().unwrap_or_else(|p| p.into_inner());
                if side(arm).is_some() {
                    cache.insert(arm.to_owned(), (Instant::now(), (*st).clone()));
                }
                Some(*st)
            }
            // No answer: the stream is all there is to go by.
            _ => None,
        }
    }

    fn lease(&self, arm: &str, owner: &str) -> Result<LeaseToken, String> {
        let req = LeaseRequest {
            owner: owner.to_owned(),
            renew: None,
        };
        let r = body(&req).and_then(|b| self.control(arm, ArmControlOp::Lease, b, STOP_TIMEOUT));
        match r {
            Ok(ArmControlReply::Leased(g)) => Ok(g.token),
            Ok(other) => Err(ArmLinkError::Unexpected {
                op: ArmControlOp::Lease,
                reply: format!("{other:?}"),
            }
            .to_string()),
            Err(e) => Err(e.to_string()),
        }
    }

    fn release(&self, arm: &str, token: &LeaseToken) {
        let r = body(&StopRequest { token: *token })
            .and_then(|b| self.control(arm, ArmControlOp::Release, b, STOP_TIMEOUT));
        if let Err(e) = r {
            // The lease then expires after its timeout of silence.
            tracing::warn!(arm, error = %e, "lease release not confirmed");
        }
    }

    fn stop(&self, arm: &str, token: &LeaseToken) -> Result<String, ArmLinkError> {
        match self.control(
            arm,
            ArmControlOp::Stop,
            body(&StopRequest { token: *token })?,
            STOP_TIMEOUT,
        )? {
            ArmControlReply::Accepted { message } => Ok(message),
            other => Err(ArmLinkError::Unexpected {
                op: ArmControlOp::Stop,
                reply: format!("{other:?}"),
            }),
        }
    }

    fn brake(&self, arm: &str, token: &LeaseToken, from: u64) -> Result<String, ArmLinkError> {
        let req = BrakeRequest {
            token: *token,
            from_sequence: from,
        };
        match self.control(arm, ArmControlOp::Brake, body(&req)?, STOP_TIMEOUT)? {
            ArmControlReply::Accepted { message } => Ok(message),
            other => Err(ArmLinkError::Unexpected {
                op: ArmControlOp::Brake,
                reply: format!("{other:?}"),
            }),
        }
    }

    fn brake_margin(&self) -> u64 {
        BRAKE_MARGIN_SAMPLES
    }

    fn realtime(&self) -> bool {
        true
    }

    fn lead_samples(&self) -> usize {
        self.lead
    }
}
