//! How an execution reaches the arms: [`ArmLink`].
//!
//! [`ZenohArms`] is the real path: it publishes [`ArmCommand`]s on `<root>/arm/<arm>/command`
//! and follows `<root>/arm/<arm>/state`, so the arm service may run in this process or on
//! another machine. [`SimArms`] drives the simulated dual arm of `dqdmp-arm` directly, one
//! control step per command, so tests (and a machine without the arm service) can execute
//! skills deterministically and faster than real time.

use dqdmp_arm::{ArmSide, DualArm, DualArmConfig, sim::ArmConfig};
use dqdmp_dq::Udq;
use dqdmp_msgs::{ArmCommand, ArmState, ArmStatus, Keys, encode, encoding};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// One arm's kinematic description, for checking plans before they run.
#[derive(Debug, Clone)]
pub struct ArmModel {
    /// The arm's configuration (limits, IK, end effector).
    pub config: ArmConfig,
    /// `world_T_base`.
    pub base: Udq,
}

/// The arms as an execution sees them.
pub trait ArmLink: Send + Sync + std::fmt::Debug + 'static {
    /// Names of the arms (`left`, `right`).
    fn arm_names(&self) -> Vec<String>;
    /// The latest state of an arm and when it arrived.
    fn latest(&self, arm: &str) -> Option<(ArmState, Instant)>;
    /// The arm's model, for plan checks.
    fn model(&self, arm: &str) -> Option<ArmModel>;
    /// Sends one command.
    fn command(&self, arm: &str, cmd: &ArmCommand) -> Result<(), String>;
    /// Called once per control period after every arm got its command.
    fn tick(&self) {}
    /// The execution no longer commands this arm (it stops or holds on its own).
    fn release(&self, _arm: &str) {}
    /// Whether executions must pace themselves at the control rate (false: as fast as the
    /// link steps, for simulation in tests).
    fn realtime(&self) -> bool;
    /// Whether the arms publish a state per control tick that executions should lock step
    /// to (send the next command when the arm finished a tick, as a libfranka control
    /// callback does), rather than to the local clock.
    fn paced_by_states(&self) -> bool {
        false
    }
}

fn side(arm: &str) -> Option<ArmSide> {
    match arm {
        "left" => Some(ArmSide::Left),
        "right" => Some(ArmSide::Right),
        _ => None,
    }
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

#[derive(Debug)]
struct SimInner {
    dual: DualArm,
    owners: [Option<String>; 2],
    sequence: u64,
    refused: [u64; 2],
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
                owners: [None, None],
                sequence: 0,
                refused: [0, 0],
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

impl ArmLink for SimArms {
    fn arm_names(&self) -> Vec<String> {
        vec!["left".into(), "right".into()]
    }

    fn latest(&self, arm: &str) -> Option<(ArmState, Instant)> {
        let s = side(arm)?;
        let g = self.lock();
        let b = g.dual.arm(s);
        let snap = dqdmp_arm::ArmBackend::snapshot(b);
        let pose = g.dual.to_world(s, &snap.pose);
        Some((
            ArmState {
                sequence: g.sequence,
                time_ns: dqdmp_msgs::unix_ns(),
                pose,
                q: snap.q,
                dq: snap.dq,
                tracking_error_m: snap.tracking_error_translation,
                tracking_error_rad: snap.tracking_error_rotation,
                status: status_of(snap.status, snap.error.is_some()),
                error: snap.error.map(|v| v.error.name().to_owned()),
                owner: g.owners[Self::idx(s)].clone(),
                refused_commands: g.refused[Self::idx(s)],
                stream_sequence: None,
                stream: None,
            },
            Instant::now(),
        ))
    }

    fn model(&self, arm: &str) -> Option<ArmModel> {
        let s = side(arm)?;
        let m = self.cfg.mount(s);
        Some(ArmModel {
            config: m.arm.clone(),
            base: m.base_pose().ok()?,
        })
    }

    fn command(&self, arm: &str, cmd: &ArmCommand) -> Result<(), String> {
        let s = side(arm).ok_or_else(|| format!("no arm {arm:?}"))?;
        let mut g = self.lock();
        let i = Self::idx(s);
        if let Some(o) = g.owners[i].clone()
            && o != cmd.owner
        {
            g.refused[i] += 1;
            return Err(format!("arm {arm} is leased by {o}"));
        }
        g.owners[i] = Some(cmd.owner.clone());
        let r =
            g.dual
                .command_pose_world(s, &cmd.pose.to_array(), dqdmp_arm::panda::CONTROL_PERIOD);
        if r.is_err() {
            g.refused[i] += 1;
        }
        r.map_err(|e| e.to_string())
    }

    fn tick(&self) {
        let mut g = self.lock();
        g.dual.step();
        g.sequence += 1;
    }

    fn release(&self, arm: &str) {
        let Some(s) = side(arm) else { return };
        let mut g = self.lock();
        let i = Self::idx(s);
        g.owners[i] = None;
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

type StateMap = Arc<Mutex<BTreeMap<String, (ArmState, Instant)>>>;

/// The arms over Zenoh: commands published, states followed.
pub struct ZenohArms {
    states: StateMap,
    publishers: BTreeMap<String, zenoh::pubsub::Publisher<'static>>,
    _sub: zenoh::pubsub::Subscriber<()>,
    cfg: DualArmConfig,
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
        let sub = session
            .declare_subscriber(keys.arm_state_any().map_err(|e| e.to_string())?)
            .callback(move |sample| {
                let Some(dqdmp_msgs::Key::ArmState { arm }) = k.parse(sample.key_expr().as_str())
                else {
                    return;
                };
                match dqdmp_msgs::decode_sample::<ArmState>(&sample) {
                    Ok(s) => {
                        st.lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .insert(arm, (s, Instant::now()));
                    }
                    Err(e) => tracing::debug!(error = %e, "dropping undecodable arm state"),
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
            states,
            publishers,
            _sub: sub,
            cfg,
        })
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
            .get(arm)
            .cloned()
    }

    fn model(&self, arm: &str) -> Option<ArmModel> {
        let s = side(arm)?;
        let m = self.cfg.mount(s);
        Some(ArmModel {
            config: m.arm.clone(),
            base: m.base_pose().ok()?,
        })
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

    fn realtime(&self) -> bool {
        true
    }

    fn paced_by_states(&self) -> bool {
        true
    }
}
