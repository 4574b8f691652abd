//! The mirror: dqdmp samples a service publishes, republished as ROS 2 topics on the same Zenoh
//! session, with the node and publisher liveliness tokens rmw_zenoh's graph discovery reads.
//!
//! Only samples published by this process's own Zenoh connection are mirrored (`Locality::SessionLocal`), so two
//! mirrors on one network never republish each other's data. Publishers are declared when the
//! first sample of a body or arm arrives; `joint_states` is declared at start.

use crate::cdr::{Header, JointState, Pose, PoseStamped, RosMessage, Time};
use crate::graph::{
    self, Attachment, NodeIdentity, QOS_RELIABLE_VOLATILE_DEPTH_10, data_key, ros_token,
};
use crate::hash::{self, TypeDescription};
use crate::{Ros2Config, Ros2Error};
use dqdmp_msgs::{ArmState, Key, Keys, Payload, PoseSample, SetPoint, decode_sample};
use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::handlers::FifoChannelHandler;
use zenoh::key_expr::KeyExpr;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::{Locality, Sample};

/// What a mirror republishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// `<root>/mocap/<body>/pose` → `<ns>/mocap/<body>/pose` (PoseStamped; gaps publish nothing).
    MocapPoses,
    /// `<root>/teleop/<arm>/setpoint` → `<ns>/teleop/<arm>/setpoint` (PoseStamped).
    SetPoints,
    /// `<root>/arm/<arm>/state` → `<ns>/arm/<arm>/tcp_pose` (PoseStamped) and
    /// `<ns>/joint_states` (JointState of every arm, at the configured rate).
    ArmStates,
}

/// Entity ids, unique in the process (rmw_zenoh needs them unique per session).
static NEXT_ENTITY_ID: AtomicU64 = AtomicU64::new(0);

fn next_id() -> u64 {
    NEXT_ENTITY_ID.fetch_add(1, Ordering::Relaxed)
}

/// The ROS topic names the mirror uses, from the namespace and dqdmp names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    namespace: String,
}

impl Topics {
    /// Topics under `namespace` (e.g. `/dqdmp`).
    pub fn new(namespace: &str) -> Self {
        Self {
            namespace: namespace.trim_end_matches('/').to_owned(),
        }
    }
    /// `<ns>/mocap/<body>/pose`
    pub fn mocap_pose(&self, body: &str) -> String {
        format!("{}/mocap/{}/pose", self.namespace, ros_token(body))
    }
    /// `<ns>/teleop/<arm>/setpoint`
    pub fn setpoint(&self, arm: &str) -> String {
        format!("{}/teleop/{}/setpoint", self.namespace, ros_token(arm))
    }
    /// `<ns>/arm/<arm>/tcp_pose`
    pub fn tcp_pose(&self, arm: &str) -> String {
        format!("{}/arm/{}/tcp_pose", self.namespace, ros_token(arm))
    }
    /// `<ns>/joint_states`
    pub fn joint_states(&self) -> String {
        format!("{}/joint_states", self.namespace)
    }
}

/// The Panda joint names of `arm`: `<arm>_panda_joint1` … `<arm>_panda_joint7`.
pub fn panda_joint_names(arm: &str) -> [String; dqdmp_msgs::JOINTS] {
    core::array::from_fn(|i| format!("{}_panda_joint{}", ros_token(arm), i + 1))
}

/// One ROS publisher: the Zenoh publisher on the data key and its liveliness token.
#[derive(Debug)]
struct RosPublisher {
    publisher: Publisher<'static>,
    _token: LivelinessToken,
    gid: [u8; 16],
    sequence: i64,
}

impl RosPublisher {
    async fn declare(
        session: &Session,
        node: &NodeIdentity,
        cfg: &Ros2Config,
        topic: &str,
        desc: &TypeDescription,
    ) -> Result<Self, Ros2Error> {
        let dds = hash::dds_type_name(desc.name);
        let type_hash = hash::type_hash_field(cfg.distro, desc);
        let key = data_key(cfg.domain_id, topic, &dds, &type_hash);
        let token_key = node.publisher_token(
            next_id(),
            topic,
            &dds,
            &type_hash,
            QOS_RELIABLE_VOLATILE_DEPTH_10,
        );
        let publisher = session
            .declare_publisher(keyexpr(key)?)
            // As rmw_zenoh does for a keep-last publisher: a slow subscriber loses old samples
            // instead of stalling the service.
            .congestion_control(CongestionControl::Drop)
            .await
            .map_err(Ros2Error::zenoh)?;
        let token = session
            .liveliness()
            .declare_token(keyexpr(token_key.clone())?)
            .await
            .map_err(Ros2Error::zenoh)?;
        tracing::info!(topic, r#type = desc.name, "ROS 2 publisher declared");
        Ok(Self {
            publisher,
            _token: token,
            gid: graph::gid(&token_key),
            sequence: 0,
        })
    }

    async fn publish(&mut self, msg: &impl RosMessage) -> Result<(), Ros2Error> {
        self.sequence += 1;
        let attachment = Attachment {
            sequence_number: self.sequence,
            source_timestamp: i64::try_from(dqdmp_msgs::unix_ns()).unwrap_or(i64::MAX),
            source_gid: self.gid,
        };
        self.publisher
            .put(msg.to_cdr())
            .attachment(attachment.encode().to_vec())
            .await
            .map_err(Ros2Error::zenoh)
    }
}

fn keyexpr(s: String) -> Result<KeyExpr<'static>, Ros2Error> {
    KeyExpr::try_from(s.clone()).map_err(|e| Ros2Error::Key {
        key: s,
        reason: e.to_string(),
    })
}

/// A running mirror. Dropping it stops the tasks at their next await; [`Mirror::stop`] waits
/// for them, so every liveliness token is gone when it returns.
#[derive(Debug)]
pub struct Mirror {
    shutdown: CancellationToken,
    tasks: Vec<JoinHandle<()>>,
    node_token: Option<LivelinessToken>,
    node: NodeIdentity,
}

#[derive(Debug, Clone)]
struct Ctx {
    session: Session,
    node: NodeIdentity,
    cfg: Ros2Config,
    topics: Topics,
    shutdown: CancellationToken,
}

type Sub = Subscriber<FifoChannelHandler<Sample>>;

impl Mirror {
    /// Declares the node `<namespace>/<node_name>` and starts mirroring `sources`.
    pub async fn start(
        session: &Session,
        keys: &Keys,
        cfg: &Ros2Config,
        node_name: &str,
        sources: &[Source],
    ) -> Result<Self, Ros2Error> {
        cfg.validate()?;
        let node = NodeIdentity {
            domain_id: cfg.domain_id,
            zid: session.zid().to_string(),
            nid: next_id(),
            namespace: cfg.namespace.clone(),
            name: ros_token(node_name),
        };
        let node_token = session
            .liveliness()
            .declare_token(keyexpr(node.node_token())?)
            .await
            .map_err(Ros2Error::zenoh)?;
        let ctx = Ctx {
            session: session.clone(),
            node: node.clone(),
            cfg: cfg.clone(),
            topics: Topics::new(&cfg.namespace),
            shutdown: CancellationToken::new(),
        };
        let subscribe = async |k: Result<KeyExpr<'static>, dqdmp_msgs::KeyError>| {
            let k = k.map_err(|e| Ros2Error::Key {
                key: "dqdmp key".into(),
                reason: e.to_string(),
            })?;
            session
                .declare_subscriber(k)
                .allowed_origin(Locality::SessionLocal)
                .await
                .map_err(Ros2Error::zenoh)
        };
        let mut tasks = Vec::new();
        for source in sources {
            let c = ctx.clone();
            let task = match source {
                Source::MocapPoses => {
                    let sub = subscribe(keys.mocap_pose_any()).await?;
                    tokio::spawn(poses(c, keys.clone(), sub, mocap_pose))
                }
                Source::SetPoints => {
                    let sub = subscribe(keys.teleop_setpoint_any()).await?;
                    tokio::spawn(poses(c, keys.clone(), sub, setpoint_pose))
                }
                Source::ArmStates => {
                    let sub = subscribe(keys.arm_state_any()).await?;
                    let joints = RosPublisher::declare(
                        session,
                        &node,
                        cfg,
                        &ctx.topics.joint_states(),
                        &hash::JOINT_STATE,
                    )
                    .await?;
                    tokio::spawn(arm_states(c, keys.clone(), sub, joints))
                }
            };
            tasks.push(task);
        }
        tracing::info!(
            node = %format!("{}/{}", node.namespace, node.name),
            domain_id = cfg.domain_id,
            distro = ?cfg.distro,
            "ROS 2 mirror started"
        );
        Ok(Self {
            shutdown: ctx.shutdown,
            tasks,
            node_token: Some(node_token),
            node,
        })
    }

    /// The node this mirror declared.
    pub fn node(&self) -> &NodeIdentity {
        &self.node
    }

    /// Stops the tasks and undeclares every token.
    pub async fn stop(mut self) {
        self.shutdown.cancel();
        for t in self.tasks.drain(..) {
            let _ = t.await;
        }
        if let Some(t) = self.node_token.take()
            && let Err(e) = t.undeclare().await
        {
            tracing::warn!(error = %e, "undeclaring the ROS 2 node token");
        }
    }
}

impl Drop for Mirror {
    fn drop(&mut self) {
        self.shutdown.cancel();
    }
}

/// A dqdmp sample's ROS name (`body` or `arm`) and PoseStamped, or `None` for a gap.
type Convert<T> = fn(&Topics, &Ros2Config, &str, &T) -> Option<(String, PoseStamped)>;

fn stamped(ns: u64, frame: &str, pose: &dqdmp_dq::Udq) -> PoseStamped {
    PoseStamped {
        header: Header {
            stamp: Time::from_unix_ns(ns),
            frame_id: frame.to_owned(),
        },
        pose: Pose::from_udq(pose),
    }
}

fn mocap_pose(
    t: &Topics,
    _: &Ros2Config,
    body: &str,
    s: &PoseSample,
) -> Option<(String, PoseStamped)> {
    let pose = s.pose.as_ref()?;
    Some((
        t.mocap_pose(body),
        stamped(s.publish_time_ns, &s.frame, pose),
    ))
}

fn setpoint_pose(
    t: &Topics,
    _: &Ros2Config,
    arm: &str,
    s: &SetPoint,
) -> Option<(String, PoseStamped)> {
    Some((
        t.setpoint(arm),
        stamped(s.publish_time_ns, &s.frame, &s.pose),
    ))
}

/// The body or arm a dqdmp key names.
fn name_of(keys: &Keys, sample: &Sample) -> Option<String> {
    match keys.parse(sample.key_expr().as_str())? {
        Key::MocapPose { body } => Some(body),
        Key::TeleopSetPoint { arm } | Key::ArmState { arm } => Some(arm),
        _ => None,
    }
}

fn decoded<T: Payload>(keys: &Keys, sample: &Sample) -> Option<(String, T)> {
    let name = name_of(keys, sample)?;
    match decode_sample::<T>(sample) {
        Ok(v) => Some((name, v)),
        Err(e) => {
            tracing::debug!(key = %sample.key_expr(), error = %e, "not mirrored: undecodable");
            None
        }
    }
}

async fn publish_pose(
    ctx: &Ctx,
    pubs: &mut HashMap<String, RosPublisher>,
    topic: String,
    msg: &PoseStamped,
) {
    if !pubs.contains_key(&topic) {
        match RosPublisher::declare(
            &ctx.session,
            &ctx.node,
            &ctx.cfg,
            &topic,
            &hash::POSE_STAMPED,
        )
        .await
        {
            Ok(p) => {
                pubs.insert(topic.clone(), p);
            }
            Err(e) => {
                tracing::warn!(topic, error = %e, "declaring a ROS 2 publisher");
                return;
            }
        }
    }
    if let Some(p) = pubs.get_mut(&topic)
        && let Err(e) = p.publish(msg).await
    {
        tracing::warn!(topic, error = %e, "publishing on ROS 2");
    }
}

async fn poses<T: Payload>(ctx: Ctx, keys: Keys, sub: Sub, convert: Convert<T>) {
    let mut pubs = HashMap::new();
    loop {
        let sample = tokio::select! {
            () = ctx.shutdown.cancelled() => break,
            s = sub.recv_async() => match s { Ok(s) => s, Err(_) => break },
        };
        let Some((name, value)) = decoded::<T>(&keys, &sample) else {
            continue;
        };
        if let Some((topic, msg)) = convert(&ctx.topics, &ctx.cfg, &name, &value) {
            publish_pose(&ctx, &mut pubs, topic, &msg).await;
        }
    }
}

/// The JointState of every arm seen so far, in arm-name order.
pub fn joint_state(latest: &BTreeMap<String, ArmState>, stamp_ns: u64) -> JointState {
    let mut m = JointState {
        header: Header {
            stamp: Time::from_unix_ns(stamp_ns),
            frame_id: String::new(),
        },
        ..JointState::default()
    };
    for (arm, s) in latest {
        m.name.extend(panda_joint_names(arm));
        m.position.extend_from_slice(&s.q);
        m.velocity.extend_from_slice(&s.dq);
    }
    m
}

async fn arm_states(ctx: Ctx, keys: Keys, sub: Sub, mut joints: RosPublisher) {
    let mut pubs = HashMap::new();
    let mut latest: BTreeMap<String, ArmState> = BTreeMap::new();
    let period = Duration::from_secs_f64(1.0 / ctx.cfg.joint_state_rate_hz);
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            () = ctx.shutdown.cancelled() => break,
            _ = tick.tick() => {
                if latest.is_empty() {
                    continue;
                }
                let msg = joint_state(&latest, dqdmp_msgs::unix_ns());
                if let Err(e) = joints.publish(&msg).await {
                    tracing::warn!(error = %e, "publishing joint_states");
                }
            }
            s = sub.recv_async() => {
                let Ok(sample) = s else { break };
                let Some((arm, state)) = decoded::<ArmState>(&keys, &sample) else {
                    continue;
                };
                let msg = stamped(state.time_ns, &ctx.cfg.world_frame, &state.pose);
                publish_pose(&ctx, &mut pubs, ctx.topics.tcp_pose(&arm), &msg).await;
                latest.insert(arm, state);
            }
        }
    }
}
