//! The key-expression scheme: every key that a dqdmp service publishes, subscribes to, queries
//! or declares a liveliness token on is built (and parsed) here, under a configurable root.
//!
//! ```text
//! <root>/mocap/<body>/pose                 PoseSample        pub/sub  (mocap → filter, skills, any client)
//! <root>/teleop/<arm>/setpoint             SetPoint          pub/sub  (filter → skills recorder, plots)
//! <root>/teleop/<arm>/resume               query, TeleopResume → TeleopResumed (operator → filter)
//! <root>/arm/<arm>/command                 ArmCommand        pub/sub  (filter or skill execution → arm)
//! <root>/arm/<arm>/state                   ArmState          pub/sub  (arm → everyone)
//! <root>/arm/<arm>/control/<op>            query             op = state | reset | move_to_joints | lease | stop | release | info
//! <root>/skills/<name>                     query → SkillSummary (latest version)
//! <root>/skills/<name>/version/<n>         query → SkillSummary (version n)
//! <root>/skills/<name>/learn               query, LearnRequest → SkillSummary
//! <root>/skills/<name>/execute             query, ExecuteRequest → ExecutionStatus
//! <root>/skills/<name>/delete              query → SkillDeleted (every version)
//! <root>/skills/<name>[/version/<n>]/plot  query → SkillPlot (SVG)
//! <root>/skills/@arms                      query → ArmViews (the arms as the skills service sees them)
//! <root>/executions/<id>                   query → ExecutionStatus; also pub/sub progress
//! <root>/executions/<id>/cancel            query → ExecutionStatus
//! <root>/demonstrations                    query, CreateDemonstration → DemonstrationInfo
//! <root>/demonstrations/<id>               query → DemonstrationInfo (`get …/demonstrations/*` lists)
//! <root>/recordings                        query, StartRecording → RecordingInfo
//! <root>/recordings/<id>/stop              query → DemonstrationInfo (the stored recording)
//! <root>/@health/<service>/<instance>      liveliness token + query → HealthSummary
//! ```
//!
//! Names (`<body>`, `<arm>`, `<name>`, `<service>`, ...) are single key chunks: 1 to 64 bytes of
//! ASCII letters, digits, `_`, `-` and `.`. That excludes `/`, the wildcards `*` `**` `$*`, the
//! selector characters `?` `#` and the `@` prefix that Zenoh reserves for verbatim chunks, so a
//! name can never widen or escape a key. Resources are nouns, operations on them a last verb
//! chunk (`learn`, `execute`, `delete`, `plot`, `cancel`, `stop`); an operation that creates
//! a resource whose id the service assigns is a query with a payload on the collection key.
//! The health chunk starts with `@` on purpose: a `**`
//! subscriber on the root never sees liveliness keys by accident.

use std::fmt;
use thiserror::Error;
use zenoh::key_expr::KeyExpr;

/// The root used when none is configured.
pub const DEFAULT_ROOT: &str = "dqdmp";

/// Longest accepted name chunk, in bytes (a name is ASCII: bytes are characters).
pub const MAX_NAME_LEN: usize = 64;

/// The characters of a name as a regular expression: the `pattern` the OpenAPI document gives
/// every name (with `maxLength` [`MAX_NAME_LEN`]), and the set [`validate_name`] admits (a test
/// of the gateway checks the two agree on every ASCII character).
pub const NAME_PATTERN: &str = "^[A-Za-z0-9_.-]+$";

/// Whether `b` may appear in a name ([`NAME_PATTERN`]).
pub fn is_name_byte(b: u8) -> bool {
    b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.')
}

/// A key or name that does not fit the scheme.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[non_exhaustive]
pub enum KeyError {
    /// A name is empty, too long or holds a character outside `[A-Za-z0-9_.-]`.
    #[error("invalid name {name:?}: want 1..={MAX_NAME_LEN} chars of [A-Za-z0-9_.-]")]
    InvalidName {
        /// The offending name.
        name: String,
    },
    /// The root is empty or one of its `/`-separated chunks is not a valid name.
    #[error("invalid key root {root:?}: want one or more '/'-separated names")]
    InvalidRoot {
        /// The offending root.
        root: String,
    },
    /// Zenoh refused the key expression (should not happen for validated chunks).
    #[error("zenoh rejected key expression {key:?}: {reason}")]
    Zenoh {
        /// The key that was built.
        key: String,
        /// Zenoh's message.
        reason: String,
    },
}

/// Checks that `name` is a valid single key chunk (see the module docs).
pub fn validate_name(name: &str) -> Result<(), KeyError> {
    let ok = !name.is_empty() && name.len() <= MAX_NAME_LEN && name.bytes().all(is_name_byte);
    if ok {
        Ok(())
    } else {
        Err(KeyError::InvalidName {
            name: name.to_owned(),
        })
    }
}

/// An operation of the arm control queryable (`<root>/arm/<arm>/control/<op>`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ArmControlOp {
    /// Reply with the arm's current [`crate::ArmState`]; no request payload.
    State,
    /// Clear a latched error; no request payload. Reply: [`crate::ArmControlReply`].
    Reset,
    /// Move to a joint configuration; request payload [`crate::MoveToJoints`].
    MoveToJoints,
    /// Take (or renew) the command lease; request payload [`crate::LeaseRequest`], reply
    /// [`crate::ArmControlReply::Leased`] with the lease's secret token.
    Lease,
    /// The lease holder ends its stream now: the arm drops the commands it buffered, brakes to
    /// rest within its limits and frees the lease; request payload [`crate::StopRequest`].
    Stop,
    /// The lease holder is done: the arm refuses further commands of the lease, runs out the
    /// ones it buffered and then frees the lease; request payload [`crate::StopRequest`].
    Release,
    /// Reply [`crate::ArmControlReply::Info`]: the arm's base pose, end effector, start
    /// configuration and stream timing; no request payload.
    Info,
    /// The lease holder replaces its stream from a sequence on (request payload
    /// [`crate::BrakeRequest`]): the arm drops the commands it buffered from there and takes
    /// the holder's new ones for those sequences, so a sender that streams ahead can still
    /// change the commands not yet run (a stop along the path).
    Brake,
}

impl ArmControlOp {
    /// All operations, in key order.
    pub const ALL: [ArmControlOp; 8] = [
        Self::State,
        Self::Reset,
        Self::MoveToJoints,
        Self::Lease,
        Self::Stop,
        Self::Release,
        Self::Info,
        Self::Brake,
    ];

    /// The key chunk of this operation.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::State => "state",
            Self::Reset => "reset",
            Self::MoveToJoints => "move_to_joints",
            Self::Lease => "lease",
            Self::Stop => "stop",
            Self::Release => "release",
            Self::Info => "info",
            Self::Brake => "brake",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|op| op.as_str() == s)
    }
}

impl fmt::Display for ArmControlOp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What a concrete (wildcard-free) key under the root addresses.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum Key {
    /// `<root>/mocap/<body>/pose`
    MocapPose {
        /// Tracked body name.
        body: String,
    },
    /// `<root>/teleop/<arm>/setpoint`
    TeleopSetPoint {
        /// Arm name.
        arm: String,
    },
    /// `<root>/teleop/<arm>/resume`
    TeleopResume {
        /// Arm name.
        arm: String,
    },
    /// `<root>/arm/<arm>/command`
    ArmCommand {
        /// Arm name.
        arm: String,
    },
    /// `<root>/arm/<arm>/state`
    ArmState {
        /// Arm name.
        arm: String,
    },
    /// `<root>/arm/<arm>/control/<op>`
    ArmControl {
        /// Arm name.
        arm: String,
        /// Requested operation.
        op: ArmControlOp,
    },
    /// `<root>/skills/<name>` (version `None` = latest) or `<root>/skills/<name>/version/<n>`
    Skill {
        /// Skill name.
        name: String,
        /// Requested version.
        version: Option<u32>,
    },
    /// `<root>/skills/<name>/learn`
    SkillLearn {
        /// Name to store the learned skill under.
        name: String,
    },
    /// `<root>/skills/<name>/execute`
    SkillExecute {
        /// Skill to execute.
        name: String,
    },
    /// `<root>/skills/<name>/delete`
    SkillDelete {
        /// Skill whose versions are deleted.
        name: String,
    },
    /// `<root>/skills/<name>/plot` (version `None` = latest) or
    /// `<root>/skills/<name>/version/<n>/plot`
    SkillPlot {
        /// Skill name.
        name: String,
        /// Requested version.
        version: Option<u32>,
    },
    /// `<root>/demonstrations`: create (with a payload).
    Demonstrations,
    /// `<root>/demonstrations/<id>`
    Demonstration {
        /// Demonstration id.
        id: String,
    },
    /// `<root>/recordings`: start (with a payload).
    Recordings,
    /// `<root>/recordings/<id>/stop`
    RecordingStop {
        /// Recording id.
        id: String,
    },
    /// `<root>/skills/@arms`
    SkillsArms,
    /// `<root>/executions/<id>`
    Execution {
        /// Execution id.
        id: String,
    },
    /// `<root>/executions/<id>/cancel`
    ExecutionCancel {
        /// Execution id.
        id: String,
    },
    /// `<root>/@health/<service>/<instance>`
    Health {
        /// Service kind (`mocap`, `filter`, ...).
        service: String,
        /// Instance name, unique per running service.
        instance: String,
    },
}

/// The key scheme under one root. Cheap to clone; build it once from the configured namespace.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Keys {
    root: String,
}

impl Default for Keys {
    fn default() -> Self {
        Self {
            root: DEFAULT_ROOT.to_owned(),
        }
    }
}

fn ke(s: String) -> Result<KeyExpr<'static>, KeyError> {
    KeyExpr::try_from(s.clone()).map_err(|e| KeyError::Zenoh {
        key: s,
        reason: e.to_string(),
    })
}

impl Keys {
    /// A scheme under `root` (for example `dqdmp` or `lab2/dqdmp`).
    pub fn new(root: &str) -> Result<Self, KeyError> {
        let bad = || KeyError::InvalidRoot {
            root: root.to_owned(),
        };
        if root.is_empty() {
            return Err(bad());
        }
        for chunk in root.split('/') {
            validate_name(chunk).map_err(|_| bad())?;
        }
        Ok(Self {
            root: root.to_owned(),
        })
    }

    /// The root, without a trailing `/`.
    pub fn root(&self) -> &str {
        &self.root
    }

    fn named(&self, a: &str, name: &str, b: &str) -> Result<KeyExpr<'static>, KeyError> {
        validate_name(name)?;
        ke(format!("{}/{a}/{name}/{b}", self.root))
    }

    /// `<root>/mocap/<body>/pose`
    pub fn mocap_pose(&self, body: &str) -> Result<KeyExpr<'static>, KeyError> {
        self.named("mocap", body, "pose")
    }

    /// `<root>/mocap/*/pose`: every body's pose.
    pub fn mocap_pose_any(&self) -> Result<KeyExpr<'static>, KeyError> {
        ke(format!("{}/mocap/*/pose", self.root))
    }

    /// `<root>/teleop/<arm>/setpoint`
    pub fn teleop_setpoint(&self, arm: &str) -> Result<KeyExpr<'static>, KeyError> {
        self.named("teleop", arm, "setpoint")
    }

    /// `<root>/teleop/*/setpoint`
    pub fn teleop_setpoint_any(&self) -> Result<KeyExpr<'static>, KeyError> {
        ke(format!("{}/teleop/*/setpoint", self.root))
    }

    /// `<root>/teleop/<arm>/resume`: the operator's resume of an arm's teleoperation, a query
    /// the filter serves for each arm it drives.
    pub fn teleop_resume(&self, arm: &str) -> Result<KeyExpr<'static>, KeyError> {
        self.named("teleop", arm, "resume")
    }

    /// `<root>/arm/<arm>/command`
    pub fn arm_command(&self, arm: &str) -> Result<KeyExpr<'static>, KeyError> {
        self.named("arm", arm, "command")
    }

    /// `<root>/arm/*/command`
    pub fn arm_command_any(&self) -> Result<KeyExpr<'static>, KeyError> {
        ke(format!("{}/arm/*/command", self.root))
    }

    /// `<root>/arm/<arm>/state`
    pub fn arm_state(&self, arm: &str) -> Result<KeyExpr<'static>, KeyError> {
        self.named("arm", arm, "state")
    }

    /// `<root>/arm/*/state`
    pub fn arm_state_any(&self) -> Result<KeyExpr<'static>, KeyError> {
        ke(format!("{}/arm/*/state", self.root))
    }

    /// `<root>/arm/<arm>/control/<op>`: the key a client queries.
    pub fn arm_control(&self, arm: &str, op: ArmControlOp) -> Result<KeyExpr<'static>, KeyError> {
        validate_name(arm)?;
        ke(format!("{}/arm/{arm}/control/{op}", self.root))
    }

    /// `<root>/arm/<arm>/control/*`: the key the arm service declares its queryable on.
    pub fn arm_control_queryable(&self, arm: &str) -> Result<KeyExpr<'static>, KeyError> {
        validate_name(arm)?;
        ke(format!("{}/arm/{arm}/control/*", self.root))
    }

    /// `<root>/skills/**`: the skills service's queryable (also matches `<root>/skills`).
    pub fn skills_queryable(&self) -> Result<KeyExpr<'static>, KeyError> {
        ke(format!("{}/skills/**", self.root))
    }

    /// `<root>/skills/<name>`: the latest version of a skill; also the key a reply to a
    /// wildcard query (`<root>/skills/**`) carries for each skill.
    pub fn skill(&self, name: &str) -> Result<KeyExpr<'static>, KeyError> {
        validate_name(name)?;
        ke(format!("{}/skills/{name}", self.root))
    }

    /// `<root>/skills/<name>/version/<n>`
    pub fn skill_version(&self, name: &str, version: u32) -> Result<KeyExpr<'static>, KeyError> {
        validate_name(name)?;
        ke(format!("{}/skills/{name}/version/{version}", self.root))
    }

    /// `<root>/skills/<name>/learn`
    pub fn skill_learn(&self, name: &str) -> Result<KeyExpr<'static>, KeyError> {
        self.named("skills", name, "learn")
    }

    /// `<root>/skills/<name>/execute`
    pub fn skill_execute(&self, name: &str) -> Result<KeyExpr<'static>, KeyError> {
        self.named("skills", name, "execute")
    }

    /// `<root>/skills/<name>/delete`
    pub fn skill_delete(&self, name: &str) -> Result<KeyExpr<'static>, KeyError> {
        self.named("skills", name, "delete")
    }

    /// `<root>/skills/<name>/plot` (`None`: latest) or `<root>/skills/<name>/version/<n>/plot`
    pub fn skill_plot(
        &self,
        name: &str,
        version: Option<u32>,
    ) -> Result<KeyExpr<'static>, KeyError> {
        validate_name(name)?;
        match version {
            Some(v) => ke(format!("{}/skills/{name}/version/{v}/plot", self.root)),
            None => ke(format!("{}/skills/{name}/plot", self.root)),
        }
    }

    /// `<root>/demonstrations`: a query with a `CreateDemonstration` payload creates one.
    pub fn demonstrations(&self) -> Result<KeyExpr<'static>, KeyError> {
        ke(format!("{}/demonstrations", self.root))
    }

    /// `<root>/demonstrations/*`: every demonstration, one reply each on its own key.
    pub fn demonstrations_any(&self) -> Result<KeyExpr<'static>, KeyError> {
        ke(format!("{}/demonstrations/*", self.root))
    }

    /// `<root>/demonstrations/<id>`
    pub fn demonstration(&self, id: &str) -> Result<KeyExpr<'static>, KeyError> {
        validate_name(id)?;
        ke(format!("{}/demonstrations/{id}", self.root))
    }

    /// `<root>/demonstrations/**`: the skills service's queryable for demonstrations (also
    /// matches `<root>/demonstrations`).
    pub fn demonstrations_queryable(&self) -> Result<KeyExpr<'static>, KeyError> {
        ke(format!("{}/demonstrations/**", self.root))
    }

    /// `<root>/recordings`: a query with a `StartRecording` payload starts one.
    pub fn recordings(&self) -> Result<KeyExpr<'static>, KeyError> {
        ke(format!("{}/recordings", self.root))
    }

    /// `<root>/recordings/<id>/stop`
    pub fn recording_stop(&self, id: &str) -> Result<KeyExpr<'static>, KeyError> {
        self.named("recordings", id, "stop")
    }

    /// `<root>/recordings/**`: the skills service's queryable for recordings.
    pub fn recordings_queryable(&self) -> Result<KeyExpr<'static>, KeyError> {
        ke(format!("{}/recordings/**", self.root))
    }

    /// `<root>/executions/<id>`
    pub fn execution(&self, id: &str) -> Result<KeyExpr<'static>, KeyError> {
        validate_name(id)?;
        ke(format!("{}/executions/{id}", self.root))
    }

    /// `<root>/executions/**`: the queryable for every execution (status and cancel).
    pub fn executions_queryable(&self) -> Result<KeyExpr<'static>, KeyError> {
        ke(format!("{}/executions/**", self.root))
    }

    /// `<root>/executions/<id>/cancel`
    pub fn execution_cancel(&self, id: &str) -> Result<KeyExpr<'static>, KeyError> {
        self.named("executions", id, "cancel")
    }

    /// `<root>/skills/@arms`: the arms as the skills service sees them. A verbatim chunk, so
    /// the `<root>/skills/**` queryable and its wildcard listings never see it.
    pub fn skills_arms(&self) -> Result<KeyExpr<'static>, KeyError> {
        ke(format!("{}/skills/@arms", self.root))
    }

    /// `<root>/@health/<service>/<instance>`: liveliness token and health queryable.
    pub fn health(&self, service: &str, instance: &str) -> Result<KeyExpr<'static>, KeyError> {
        validate_name(service)?;
        validate_name(instance)?;
        ke(format!("{}/@health/{service}/{instance}", self.root))
    }

    /// `<root>/@health/**`: every service's liveliness token (for a liveliness subscriber or get).
    pub fn health_any(&self) -> Result<KeyExpr<'static>, KeyError> {
        ke(format!("{}/@health/**", self.root))
    }

    /// `<root>/@bench/ping` and `<root>/@bench/pong`: the transport baseline of
    /// `dqdmp bench pipeline` (raw bytes, no payload type).
    pub fn bench_ping_pong(&self) -> Result<(KeyExpr<'static>, KeyExpr<'static>), KeyError> {
        Ok((
            ke(format!("{}/@bench/ping", self.root))?,
            ke(format!("{}/@bench/pong", self.root))?,
        ))
    }

    /// Parses a concrete key under this root. `None` for keys outside the root, outside the
    /// scheme, or with invalid names (so a wildcard in a name chunk is never reported as a name).
    pub fn parse(&self, key: &str) -> Option<Key> {
        let rest = key.strip_prefix(self.root.as_str())?.strip_prefix('/')?;
        let parts: Vec<&str> = rest.split('/').collect();
        let name = |s: &str| validate_name(s).ok().map(|()| s.to_owned());
        let parsed = match parts.as_slice() {
            ["mocap", body, "pose"] => Key::MocapPose { body: name(body)? },
            ["teleop", arm, "setpoint"] => Key::TeleopSetPoint { arm: name(arm)? },
            ["teleop", arm, "resume"] => Key::TeleopResume { arm: name(arm)? },
            ["arm", arm, "command"] => Key::ArmCommand { arm: name(arm)? },
            ["arm", arm, "state"] => Key::ArmState { arm: name(arm)? },
            ["arm", arm, "control", op] => Key::ArmControl {
                arm: name(arm)?,
                op: ArmControlOp::parse(op)?,
            },
            ["skills", "@arms"] => Key::SkillsArms,
            ["skills", n] => Key::Skill {
                name: name(n)?,
                version: None,
            },
            ["skills", n, "version", v] => Key::Skill {
                name: name(n)?,
                version: Some(parse_u32(v)?),
            },
            ["skills", n, "learn"] => Key::SkillLearn { name: name(n)? },
            ["skills", n, "execute"] => Key::SkillExecute { name: name(n)? },
            ["skills", n, "delete"] => Key::SkillDelete { name: name(n)? },
            ["skills", n, "plot"] => Key::SkillPlot {
                name: name(n)?,
                version: None,
            },
            ["skills", n, "version", v, "plot"] => Key::SkillPlot {
                name: name(n)?,
                version: Some(parse_u32(v)?),
            },
            ["demonstrations"] => Key::Demonstrations,
            ["demonstrations", id] => Key::Demonstration { id: name(id)? },
            ["recordings"] => Key::Recordings,
            ["recordings", id, "stop"] => Key::RecordingStop { id: name(id)? },
            ["executions", id] => Key::Execution { id: name(id)? },
            ["executions", id, "cancel"] => Key::ExecutionCancel { id: name(id)? },
            ["@health", service, instance] => Key::Health {
                service: name(service)?,
                instance: name(instance)?,
            },
            _ => return None,
        };
        Some(parsed)
    }
}

/// Decimal digits only (no sign, no leading `+`), so `version/+1` is not a version.
fn parse_u32(s: &str) -> Option<u32> {
    if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    s.parse().ok()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn keys() -> Keys {
        Keys::new("lab/dqdmp").expect("valid root")
    }

    #[test]
    fn builders_and_parser_agree() {
        let k = keys();
        let cases: Vec<(KeyExpr<'static>, Key)> = vec![
            (
                k.mocap_pose("wrist_r").unwrap(),
                Key::MocapPose {
                    body: "wrist_r".into(),
                },
            ),
            (
                k.teleop_setpoint("left").unwrap(),
                Key::TeleopSetPoint { arm: "left".into() },
            ),
            (
                k.teleop_resume("left").unwrap(),
                Key::TeleopResume { arm: "left".into() },
            ),
            (
                k.arm_command("left").unwrap(),
                Key::ArmCommand { arm: "left".into() },
            ),
            (
                k.arm_state("right").unwrap(),
                Key::ArmState {
                    arm: "right".into(),
                },
            ),
            (
                k.arm_control("right", ArmControlOp::MoveToJoints).unwrap(),
                Key::ArmControl {
                    arm: "right".into(),
                    op: ArmControlOp::MoveToJoints,
                },
            ),
            (
                k.arm_control("left", ArmControlOp::Stop).unwrap(),
                Key::ArmControl {
                    arm: "left".into(),
                    op: ArmControlOp::Stop,
                },
            ),
            (
                k.arm_control("left", ArmControlOp::Lease).unwrap(),
                Key::ArmControl {
                    arm: "left".into(),
                    op: ArmControlOp::Lease,
                },
            ),
            (
                k.arm_control("right", ArmControlOp::Release).unwrap(),
                Key::ArmControl {
                    arm: "right".into(),
                    op: ArmControlOp::Release,
                },
            ),
            (
                k.skill("foam").unwrap(),
                Key::Skill {
                    name: "foam".into(),
                    version: None,
                },
            ),
            (
                k.skill_version("foam", 3).unwrap(),
                Key::Skill {
                    name: "foam".into(),
                    version: Some(3),
                },
            ),
            (
                k.skill_learn("foam").unwrap(),
                Key::SkillLearn {
                    name: "foam".into(),
                },
            ),
            (
                k.skill_execute("foam").unwrap(),
                Key::SkillExecute {
                    name: "foam".into(),
                },
            ),
            (
                k.skill_delete("foam").unwrap(),
                Key::SkillDelete {
                    name: "foam".into(),
                },
            ),
            (
                k.skill_plot("foam", None).unwrap(),
                Key::SkillPlot {
                    name: "foam".into(),
                    version: None,
                },
            ),
            (
                k.skill_plot("foam", Some(2)).unwrap(),
                Key::SkillPlot {
                    name: "foam".into(),
                    version: Some(2),
                },
            ),
            (k.demonstrations().unwrap(), Key::Demonstrations),
            (
                k.demonstration("demo-4").unwrap(),
                Key::Demonstration {
                    id: "demo-4".into(),
                },
            ),
            (k.recordings().unwrap(), Key::Recordings),
            (k.skills_arms().unwrap(), Key::SkillsArms),
            (
                k.recording_stop("rec-1").unwrap(),
                Key::RecordingStop { id: "rec-1".into() },
            ),
            (
                k.execution("e-1").unwrap(),
                Key::Execution { id: "e-1".into() },
            ),
            (
                k.execution_cancel("e-1").unwrap(),
                Key::ExecutionCancel { id: "e-1".into() },
            ),
            (
                k.health("filter", "host1.42").unwrap(),
                Key::Health {
                    service: "filter".into(),
                    instance: "host1.42".into(),
                },
            ),
        ];
        for (ke, want) in cases {
            assert_eq!(k.parse(ke.as_str()), Some(want), "{ke}");
        }
        assert_eq!(
            k.mocap_pose("wrist_r").unwrap().as_str(),
            "lab/dqdmp/mocap/wrist_r/pose"
        );
        assert_eq!(
            k.health("arm", "a").unwrap().as_str(),
            "lab/dqdmp/@health/arm/a"
        );
    }

    #[test]
    fn wildcards_match_the_concrete_keys() {
        let k = Keys::default();
        assert!(
            k.mocap_pose_any()
                .unwrap()
                .intersects(&k.mocap_pose("b").unwrap())
        );
        assert!(
            k.arm_control_queryable("left")
                .unwrap()
                .intersects(&k.arm_control("left", ArmControlOp::Reset).unwrap())
        );
        let skills = k.skills_queryable().unwrap();
        for key in [
            k.skill("s").unwrap(),
            k.skill_version("s", 2).unwrap(),
            k.skill_learn("s").unwrap(),
            k.skill_execute("s").unwrap(),
            k.skill_delete("s").unwrap(),
            k.skill_plot("s", None).unwrap(),
            k.skill_plot("s", Some(1)).unwrap(),
        ] {
            assert!(skills.intersects(&key), "{key}");
        }
        let demos = k.demonstrations_queryable().unwrap();
        for key in [
            k.demonstrations().unwrap(),
            k.demonstration("demo-1").unwrap(),
            k.demonstrations_any().unwrap(),
        ] {
            assert!(demos.intersects(&key), "{key}");
            assert!(!skills.intersects(&key), "{key}");
        }
        assert!(
            k.demonstrations_any()
                .unwrap()
                .intersects(&k.demonstration("demo-1").unwrap())
        );
        // The list wildcard is not the create key: a list never uploads by accident.
        assert!(
            !k.demonstrations_any()
                .unwrap()
                .intersects(&k.demonstrations().unwrap())
        );
        let recs = k.recordings_queryable().unwrap();
        for key in [k.recordings().unwrap(), k.recording_stop("r").unwrap()] {
            assert!(recs.intersects(&key), "{key}");
        }
        // A set-point subscriber never matches the resume key.
        assert!(
            !k.teleop_setpoint_any()
                .unwrap()
                .intersects(&k.teleop_resume("left").unwrap())
        );
        // `**` never reaches into the verbatim `@health` chunk.
        let all = KeyExpr::try_from("dqdmp/**").unwrap();
        assert!(!all.intersects(&k.health("filter", "x").unwrap()));
        assert!(
            k.health_any()
                .unwrap()
                .intersects(&k.health("filter", "x").unwrap())
        );
        // Nor do the skills listings reach the arms view.
        assert!(
            !k.skills_queryable()
                .unwrap()
                .intersects(&k.skills_arms().unwrap())
        );
        assert!(!all.intersects(&k.skills_arms().unwrap()));
    }

    #[test]
    fn names_cannot_escape_their_chunk() {
        let k = Keys::default();
        for bad in [
            "",
            "a/b",
            "*",
            "**",
            "$*",
            "@x",
            "a?b",
            "a#b",
            "ü",
            &"x".repeat(65),
        ] {
            assert!(k.mocap_pose(bad).is_err(), "{bad:?}");
            assert!(k.arm_state(bad).is_err(), "{bad:?}");
        }
        for bad in ["", "/", "a/", "/a", "a//b", "a/*", "@a"] {
            assert!(Keys::new(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn parser_rejects_foreign_and_malformed_keys() {
        let k = Keys::default();
        for key in [
            "other/mocap/b/pose",
            "dqdmpx/mocap/b/pose",
            "dqdmp/mocap/*/pose",
            "dqdmp/mocap/b",
            "dqdmp/mocap/b/pose/extra",
            "dqdmp/arm/left/control/explode",
            "dqdmp/arm/left/control/stop/now",
            "dqdmp/arm/left/control/Stop",
            "dqdmp/arm/left/control/lease/x",
            "dqdmp/skills/s/version/-1",
            "dqdmp/skills/s/version/+1",
            "dqdmp/skills/s/version/99999999999",
            "dqdmp/skills/s/version/x/plot",
            "dqdmp/skills/s/plot/extra",
            "dqdmp/demonstrations/*",
            "dqdmp/demonstrations/a/b",
            "dqdmp/recordings/r",
            "dqdmp/recordings/*/stop",
            "dqdmp/teleop/*/resume",
            "dqdmp/teleop/left/resume/now",
            "dqdmp",
        ] {
            assert_eq!(k.parse(key), None, "{key}");
        }
    }
}
