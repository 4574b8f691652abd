//! How an execution reaches the arms: [`ArmLink`].
//!
//! [`ZenohArms`] is the real path: it publishes [`ArmCommand`]s on `<root>/arm/<arm>/command`
//! and follows `<root>/arm/<arm>/state`, so the arm service may run in this process or on
//! another machine. Executions stream [`ZenohArms::lead_samples`] ahead of time; the arm
//! service's jitter buffer runs each command on its own tick. [`SimArms`] drives the
//! simulated dual arm of `dqdmp-arm` directly, one control step per command: paced at 1 kHz
//! wall clock (`realtime`), or as fast as it steps, so tests can execute skills
//! deterministically and faster than real time.
//!
//! An execution takes each arm's lease first ([`ArmLink::lease`]: a secret token every
//! command carries). A cancelled or failed execution ends its streams with [`ArmLink::stop`]:
//! the arm drops what it buffered and brakes at once, instead of running out the lead and its
//! watchdog; a finished one releases the lease ([`ArmLink::release`]).
//!
//! Only the bench's arm names (`left`, `right`) are followed: a state for any other name is
//! dropped and counted, so made-up names cannot grow memory. [`SimArms`] keeps its lease with
//! the arm service's own rules ([`dqdmp_arm::lease`]).

use dqdmp_arm::lease::{ArmLease, End, Ended};
use dqdmp_arm::{ArmSide, DualArm, DualArmConfig, sim::ArmConfig};
use dqdmp_dq::Udq;
use dqdmp_msgs::{
    ArmCommand, ArmControlOp, ArmControlReply, ArmState, ArmStatus, Keys, LeaseRequest, LeaseToken,
    Payload, StopRequest, decode_reply, encode, encoding,
};
use dqdmp_runtime::{Health, Refusals};
use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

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
    fn command(&self, arm: &str, cmd: &ArmCommand) -> Result<(), String>;
    /// Called once per control period after every arm got its command.
    fn tick(&self) {}
    /// The lease `token` is done: the arm runs out what it buffered and frees the lease.
    fn release(&self, arm: &str, token: &LeaseToken);
    /// The holder of `token` ends its stream now: the arm drops the commands it has not
    /// executed yet, brakes to rest within its limits and frees the lease. `Ok` with what the
    /// arm did (a no-op when nobody holds the lease); `Err` when another lease is held or the
    /// arm did not answer. Blocks until the arm answers (bounded).
    fn stop(&self, arm: &str, token: &LeaseToken) -> Result<String, String>;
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

fn status_of(s: dqdmp_arm::ArmStatus, error: bool) -> ArmStatus {
    use dqdmp_arm::ArmStatus as S;
    if error {
        return ArmStatus::Error;
    }
    match s {
        S::Idle => ArmStatus::Idle,
        S::CartesianStreaming | S::JointStreaming => ArmStatus::Following,
        S::JointMotion => ArmStatus::MovingJoints,
        S::Stopping => ArmStatus::Stopping,
    }
}

/// The arm service's default lease timeout: the simulation ticks only while commanded, so
/// its leases expire after this many silent steps.
const SIM_LEASE_TICKS: u64 = 200;

#[derive(Debug)]
struct SimInner {
    dual: DualArm,
    leases: [ArmLease; 2],
    sequence: u64,
    refused: [u64; 2],
    /// Sequence of the command given this tick, per arm.
    commanded: [Option<u64>; 2],
    /// Commands executed since the owner took the arm.
    executed: [u64; 2],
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
    pub fn new(cfg: DualArmConfig, realtime: bool) -> Result<Self, String> {
        let dual = DualArm::simulated(&cfg).map_err(|e| e.to_string())?;
        Ok(Self {
            inner: Mutex::new(SimInner {
                dual,
                leases: [
                    ArmLease::new(SIM_LEASE_TICKS),
                    ArmLease::new(SIM_LEASE_TICKS),
                ],
                sequence: 0,
                refused: [0, 0],
                commanded: [None, None],
                executed: [0, 0],
                backlog: Default::default(),
            }),
            cfg,
            realtime,
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, SimInner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn idx(s: ArmSide) -> usize {
        match s {
            ArmSide::Right => 0,
            ArmSide::Left => 1,
        }
    }
}

impl SimInner {
    fn state(&self, s: ArmSide, stream_sequence: Option<u64>) -> ArmState {
        let i = SimArms::idx(s);
        let snap = dqdmp_arm::ArmBackend::snapshot(self.dual.arm(s));
        let pose = self.dual.to_world(s, &snap.pose);
        // One command per step, no transport: every command runs on its tick.
        let stream = (self.executed[i] > 0).then(|| dqdmp_msgs::StreamStats {
            received: self.executed[i],
            executed: self.executed[i],
            max_arrival_gap_ms: 1.0,
            success_rate: 1.0,
            min_success_rate: 1.0,
            ..dqdmp_msgs::StreamStats::default()
        });
        ArmState {
            sequence: self.sequence,
            time_ns: dqdmp_msgs::unix_ns(),
            pose,
            q: snap.q,
            dq: snap.dq,
            tracking_error_m: snap.tracking_error_translation,
            tracking_error_rad: snap.tracking_error_rotation,
            status: status_of(snap.status, snap.error.is_some()),
            error: snap.error.map(|v| v.error.name().to_owned()),
            owner: self.leases[i].owner().map(str::to_owned),
            refused_commands: self.refused[i],
            stream_sequence,
            stream,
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
        self.lock().backlog[Self::idx(s)].drain(..).collect()
    }

    fn latest(&self, arm: &str) -> Option<(ArmState, Instant)> {
        let s = side(arm)?;
        let g = self.lock();
        Some((g.state(s, None), Instant::now()))
    }

    fn model(&self, arm: &str) -> Option<ArmModel> {
        ArmModel::of(&self.cfg, arm)
    }

    fn lease(&self, arm: &str, owner: &str) -> Result<LeaseToken, String> {
        let s = side(arm).ok_or_else(|| format!("no arm {arm:?}"))?;
        let mut g = self.lock();
        let i = Self::idx(s);
        let tick = g.sequence;
        let req = LeaseRequest {
            owner: owner.to_owned(),
            renew: None,
        };
        let (grant, new) = g.leases[i]
            .grant(&req, tick)
            .map_err(|e| format!("{}: arm {arm}: {e}", e.code()))?;
        if new {
            g.executed[i] = 0;
        }
        Ok(grant.token)
    }

    fn command(&self, arm: &str, cmd: &ArmCommand) -> Result<(), String> {
        let s = side(arm).ok_or_else(|| format!("no arm {arm:?}"))?;
        let mut g = self.lock();
        let i = Self::idx(s);
        if let Err(e) = g.leases[i].check(&cmd.token, cmd.sequence) {
            g.refused[i] += 1;
            return Err(format!("arm {arm}: {e}"));
        }
        let r =
            g.dual
                .command_pose_world(s, &cmd.pose.to_array(), dqdmp_arm::panda::CONTROL_PERIOD);
        match r {
            Ok(()) => {
                let tick = g.sequence;
                g.leases[i].accepted(cmd.sequence, tick);
                g.executed[i] += 1;
                g.commanded[i] = Some(cmd.sequence);
                Ok(())
            }
            Err(e) => {
                g.refused[i] += 1;
                Err(e.to_string())
            }
        }
    }

    fn tick(&self) {
        let mut g = self.lock();
        g.dual.step();
        g.sequence += 1;
        for s in ArmSide::BOTH {
            let i = Self::idx(s);
            let seq = g.commanded[i].take();
            let st = g.state(s, seq);
            push_bounded(&mut g.backlog[i], st);
            let tick = g.sequence;
            // Each command runs on its own step: nothing is ever buffered.
            g.leases[i].expire(tick, false);
        }
    }

    fn stop(&self, arm: &str, token: &LeaseToken) -> Result<String, String> {
        let s = side(arm).ok_or_else(|| format!("no arm {arm:?}"))?;
        let mut g = self.lock();
        let i = Self::idx(s);
        let tick = g.sequence;
        match g.leases[i].end(token, End::Stop, tick) {
            Ok(Ended::NotHeld) => Ok("no lease held: nothing to stop".into()),
            Err(e) => Err(format!("{}: arm {arm}: {e}", e.code())),
            Ok(Ended::Ended { .. }) => {
                // Nothing is buffered here (each command runs on its own step), so the stop
                // starts braking on the next step, as the arm service's does.
                g.dual.stop(s);
                Ok("stopping".into())
            }
        }
    }

    fn release(&self, arm: &str, token: &LeaseToken) {
        let Some(s) = side(arm) else { return };
        let mut g = self.lock();
        let i = Self::idx(s);
        let tick = g.sequence;
        // Refused when another lease holds the arm, a no-op when ours was stopped already.
        let _ = g.leases[i].end(token, End::Release, tick);
        g.leases[i].expire(tick, false);
        if g.leases[i].owner().is_some() {
            return;
        }
        // The real arm's watchdog brings it to rest; do the same here, synchronously.
        dqdmp_arm::ArmBackend::stop(g.dual.arm_mut(s));
        for _ in 0..2000 {
            let st = dqdmp_arm::ArmBackend::snapshot(g.dual.arm(s)).status;
            if st == dqdmp_arm::ArmStatus::Idle {
                break;
            }
            dqdmp_arm::ArmBackend::step(g.dual.arm_mut(s));
        }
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
    ) -> Result<Self, String> {
        let states: StateMap = Arc::default();
        let st = states.clone();
        let k = keys.clone();
        let drops = Arc::new(DropLog {
            service: OnceLock::new(),
            fallback: Refusals::new(&Health::new("skills", "arms").map_err(|e| e.to_string())?),
        });
        let dl = drops.clone();
        let sub = session
            .declare_subscriber(keys.arm_state_any().map_err(|e| e.to_string())?)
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
            .map_err(|e| e.to_string())?;
        let mut publishers = BTreeMap::new();
        for arm in ["left", "right"] {
            let p = session
                .declare_publisher(keys.arm_command(arm).map_err(|e| e.to_string())?)
                .encoding(encoding::<ArmCommand>())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .priority(zenoh::qos::Priority::RealTime)
                .express(true)
                .await
                .map_err(|e| e.to_string())?;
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
    ) -> Result<ArmControlReply, String> {
        use zenoh::Wait;
        let key = self.keys.arm_control(arm, op).map_err(|e| e.to_string())?;
        let mut get = self.session.get(key).timeout(timeout);
        if let Some((b, enc)) = body {
            get = get.payload(b).encoding(enc);
        }
        let replies = get.wait().map_err(|e| e.to_string())?;
        let reply = replies
            .recv()
            .map_err(|_| format!("arm {arm} did not answer {op} within {timeout:?}"))?;
        let r = match reply.result() {
            Ok(sample) => decode_reply(Ok(&sample.payload().to_bytes())),
            Err(e) => decode_reply(Err(&e.payload().to_bytes())),
        };
        r.map_err(|e| format!("arm {arm} {op}: {e}"))
    }
}

fn body<T: Payload>(v: &T) -> Result<Option<(Vec<u8>, zenoh::bytes::Encoding)>, String> {
    Ok(Some((
        encode(v).map_err(|e| e.to_string())?,
        encoding::<T>(),
    )))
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

    fn command(&self, arm: &str, cmd: &ArmCommand) -> Result<(), String> {
        use zenoh::Wait;
        let p = self
            .publishers
            .get(arm)
            .ok_or_else(|| format!("no arm {arm:?}"))?;
        let bytes = encode(cmd).map_err(|e| e.to_string())?;
        p.put(bytes).wait().map_err(|e| e.to_string())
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
        match self.control(arm, ArmControlOp::Lease, body(&req)?, STOP_TIMEOUT)? {
            ArmControlReply::Leased(g) => Ok(g.token),
            other => Err(format!("unexpected reply to lease: {other:?}")),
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

    fn stop(&self, arm: &str, token: &LeaseToken) -> Result<String, String> {
        match self.control(
            arm,
            ArmControlOp::Stop,
            body(&StopRequest { token: *token })?,
            STOP_TIMEOUT,
        )? {
            ArmControlReply::Accepted { message } => Ok(message),
            other => Err(format!("unexpected reply to stop: {other:?}")),
        }
    }

    fn realtime(&self) -> bool {
        true
    }

    fn lead_samples(&self) -> usize {
        self.lead
    }
}
