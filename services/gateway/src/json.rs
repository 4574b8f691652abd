//! The HTTP JSON shapes that differ from the wire types of `dqdmp-msgs`, and their conversion.
//!
//! Replies are the msgs types themselves wherever the shape is the same (`SkillSummary`,
//! `DemonstrationInfo`, `RecordingInfo`, ...: serde writes their enums by name, postcard by
//! index). The types here exist only where HTTP really differs, each saying why. Request
//! bodies reject unknown fields.

use dqdmp_dq::Udq;
use dqdmp_msgs::{
    ArmGoal, ArmState, ArmStatus, DemonstrationInfo, ExecuteFeedback, ExecuteRequest,
    ExecutionState, ExecutionStatus, LearnMethod, LearnRequest, SkillSummary, Start, StreamStats,
    Tau,
};
use dqdmp_skills_api::api::{ApiError, ArmView};
use dqdmp_skills_api::limits;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use utoipa::ToSchema;

/// A pose: translation in metres, rotation as a unit quaternion `[w, x, y, z]`.
pub use dqdmp_msgs::RigidTransform as PoseJson;

/// `p` as a UDQ; `what` names the field in the error.
fn pose_udq(p: &PoseJson, what: &str) -> Result<Udq, ApiError> {
    p.to_udq()
        .map_err(|e| ApiError::invalid(format!("{what}: {e}")))
}

/// `POST /v1/skills`: the wire's `LearnRequest` plus the skill name (a key segment on Zenoh),
/// with the basis count as a JSON number so that `1e9` is refused by the limit.
#[derive(Debug, Clone, PartialEq, Deserialize, ToSchema)]
#[schema(as = Learn)]
#[serde(deny_unknown_fields)]
pub struct LearnBody {
    /// Skill name.
    #[schema(schema_with = dqdmp_msgs::openapi::name)]
    pub name: String,
    /// Demonstration id.
    pub demonstration: String,
    /// `coupled` (default) or `decoupled`.
    #[serde(default)]
    #[schema(nullable = false)]
    pub method: Option<LearnMethod>,
    /// Number of basis functions (a JSON number, so `1e9` is refused by the limit, not as a
    /// type error).
    #[serde(default)]
    #[schema(value_type = Option<u32>, nullable = false, minimum = 1, maximum = 1000)]
    pub basis: Option<f64>,
    /// Stiffness K.
    #[serde(default)]
    #[schema(nullable = false)]
    pub k: Option<f64>,
    /// Canonical decay α_s.
    #[serde(default)]
    #[schema(nullable = false)]
    pub alpha_s: Option<f64>,
}

impl LearnBody {
    /// The wire request.
    pub fn to_request(&self) -> Result<LearnRequest, ApiError> {
        let method = self.method.unwrap_or(LearnMethod::Coupled);
        // k and alpha_s are checked by the skills service (as for a Zenoh client); the basis
        // count only has to become an integer first.
        let basis = match self.basis {
            None => None,
            Some(b) if b.fract() != 0.0 || b < 1.0 => {
                return Err(ApiError::invalid(format!(
                    "basis {b} must be a whole number of at least 1"
                )));
            }
            Some(b) => {
                // Saturating: anything beyond u64 is refused by the limit all the same.
                let n = b as u64;
                limits::check_basis(n)?;
                Some(u32::try_from(n).map_err(|_| ApiError::invalid("basis is too large"))?)
            }
        };
        Ok(LearnRequest {
            demonstration: self.demonstration.clone(),
            method,
            basis,
            k: self.k,
            alpha_s: self.alpha_s,
        })
    }
}

/// `"tau"`: a number, `"auto"` or `"default"` (the wire's `Tau` is a tagged enum).
#[derive(Debug, Clone, PartialEq, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum TauJson {
    /// An explicit τ: at least min_tau_floor = basis × 1 ms / duration (one control step per
    /// basis function; below it 422 plan_rejected with min_tau), and the plan (duration + 3 s)
    /// × τ at most max_plan_s (422 limit_exceeded).
    Value(f64),
    /// `"auto"` or `"default"`.
    Word(TauWord),
}

/// The words `"tau"` may be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum TauWord {
    /// The smallest τ the limits allow.
    Auto,
    /// τ = 1.
    Default,
}

/// `{"transform": {"translation": .., "rotation": ..}}`.
#[derive(Debug, Clone, PartialEq, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TransformStart {
    /// The rigid transform applied to the whole skill (world frame, left-multiplied).
    pub transform: PoseJson,
}

/// `"start"`: `"current"` or a transform (the wire's `Start` is a tagged enum of a UDQ).
#[derive(Debug, Clone, PartialEq, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum StartJson {
    /// `"current"`.
    Word(StartWord),
    /// moveStart.
    Transform(TransformStart),
}

/// The word `"start"` may be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum StartWord {
    /// Start where the arms are.
    Current,
}

/// `"goal"`: one pose (single-arm skills) or one per arm (the wire carries a list of UDQs).
#[derive(Debug, Clone, PartialEq, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum GoalJson {
    /// The goal of the only arm.
    Pose(PoseJson),
    /// Goals by arm name.
    PerArm(BTreeMap<String, PoseJson>),
}

/// `"feedback"`: the closed-loop options of an execution (absent: open loop).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Default, ToSchema)]
#[schema(as = Feedback)]
#[serde(deny_unknown_fields)]
pub struct FeedbackJson {
    /// Phase stopping gain α_e (1/m²): the plan slows while the arms trail their commands.
    /// Absent: off.
    #[serde(default)]
    #[schema(nullable = false, minimum = 0)]
    pub phase_stop: Option<f64>,
    /// Relative-pose coupling gain k_c (1/s), two-arm skills only. Absent: off.
    #[serde(default)]
    #[schema(nullable = false, minimum = 0)]
    pub relative: Option<f64>,
}

impl FeedbackJson {
    /// The wire options, each gain a finite number ≥ 0.
    pub fn to_wire(self) -> Result<ExecuteFeedback, ApiError> {
        let gain = |name: &str, v: Option<f64>| match v {
            Some(g) if !(g.is_finite() && g >= 0.0) => Err(ApiError::invalid(format!(
                "feedback.{name} {g} must be a finite number >= 0"
            ))),
            v => Ok(v),
        };
        Ok(ExecuteFeedback {
            phase_stop: gain("phase_stop", self.phase_stop)?,
            relative: gain("relative", self.relative)?,
        })
    }
}

/// `POST /v1/skills/{name}/executions`: the wire's `ExecuteRequest` with poses as people
/// write them.
#[derive(Debug, Clone, PartialEq, Deserialize, Default, ToSchema)]
#[schema(as = Execute)]
#[serde(deny_unknown_fields)]
pub struct ExecuteBody {
    /// Time scaling (default 1).
    #[serde(default)]
    #[schema(nullable = false)]
    pub tau: Option<TauJson>,
    /// Start option (default `"current"`).
    #[serde(default)]
    #[schema(nullable = false)]
    pub start: Option<StartJson>,
    /// Goal override.
    #[serde(default)]
    #[schema(nullable = false)]
    pub goal: Option<GoalJson>,
    /// Skill version (default latest).
    #[serde(default, deserialize_with = "dqdmp_msgs::whole_u32")]
    #[schema(nullable = false, minimum = 1, maximum = 4294967295_u32)]
    pub version: Option<u32>,
    /// Closed-loop options (default: none, open loop).
    #[serde(default)]
    #[schema(nullable = false)]
    pub feedback: Option<FeedbackJson>,
}

impl ExecuteBody {
    /// The wire request; `arms` are the skill's arms (to place a bare goal pose).
    pub fn to_request(&self, arms: &[String]) -> Result<ExecuteRequest, ApiError> {
        let tau = match &self.tau {
            None => Tau::Default,
            Some(TauJson::Value(t)) if t.is_finite() && *t > 0.0 => Tau::Value(*t),
            Some(TauJson::Value(t)) => {
                return Err(ApiError::invalid(format!("tau {t} must be positive")));
            }
            Some(TauJson::Word(TauWord::Auto)) => Tau::Auto,
            Some(TauJson::Word(TauWord::Default)) => Tau::Default,
        };
        let start = match &self.start {
            None => Start::Current,
            Some(StartJson::Word(StartWord::Current)) => Start::Current,
            Some(StartJson::Transform(t)) => {
                Start::Transform(pose_udq(&t.transform, "start.transform")?)
            }
        };
        let goals = match &self.goal {
            None => Vec::new(),
            Some(GoalJson::Pose(p)) => {
                let [arm] = arms else {
                    return Err(ApiError::invalid(format!(
                        "goal: the skill moves {} arms; give one goal per arm, e.g. {{\"left\": {{..}}}}",
                        arms.len()
                    )));
                };
                vec![ArmGoal {
                    arm: arm.clone(),
                    pose: pose_udq(p, "goal")?,
                }]
            }
            Some(GoalJson::PerArm(m)) => m
                .iter()
                .map(|(arm, p)| {
                    if !arms.contains(arm) {
                        return Err(ApiError::invalid(format!(
                            "goal: the skill has no arm {arm:?} (arms: {arms:?})"
                        )));
                    }
                    Ok(ArmGoal {
                        arm: arm.clone(),
                        pose: pose_udq(p, &format!("goal.{arm}"))?,
                    })
                })
                .collect::<Result<_, _>>()?,
        };
        Ok(ExecuteRequest {
            version: self.version,
            tau,
            start,
            goals,
            feedback: self.feedback.unwrap_or_default().to_wire()?,
        })
    }
}

/// `GET /v1/executions/{id}`: the wire's `ExecutionStatus`, with the report as a JSON value
/// (the wire carries it as JSON text, postcard having no self-describing values).
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
#[schema(as = Execution)]
pub struct ExecutionJson {
    /// Id.
    pub id: String,
    /// Skill name.
    pub skill: String,
    /// Skill version.
    pub version: u32,
    /// Life-cycle state.
    pub state: ExecutionState,
    /// 0..1.
    #[schema(minimum = 0, maximum = 1)]
    pub progress: f64,
    /// Detail.
    pub message: String,
    /// The report, once finished.
    #[schema(value_type = Option<Object>)]
    pub report: Option<serde_json::Value>,
}

impl From<&ExecutionStatus> for ExecutionJson {
    fn from(s: &ExecutionStatus) -> Self {
        Self {
            id: s.id.clone(),
            skill: s.skill.clone(),
            version: s.version,
            state: s.state,
            progress: s.progress,
            message: s.message.clone(),
            report: s
                .report_json
                .as_deref()
                .and_then(|r| serde_json::from_str(r).ok()),
        }
    }
}

/// One arm's state: the wire's `ArmState` with the pose as translation + rotation (the wire
/// carries a UDQ of 8 numbers).
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
#[schema(as = ArmState)]
pub struct ArmStateJson {
    /// Per-arm counter, +1 per published state.
    pub sequence: u64,
    /// Measured TCP pose (world frame).
    pub pose: PoseJson,
    /// Joint positions, rad.
    pub q: [f64; 7],
    /// Joint velocities, rad/s.
    pub dq: [f64; 7],
    /// Position tracking error, m.
    pub tracking_error_m: f64,
    /// Rotation tracking error, rad.
    pub tracking_error_rad: f64,
    /// Current activity.
    pub status: ArmStatus,
    /// Latched libfranka error name.
    pub error: Option<String>,
    /// Lease holder.
    pub owner: Option<String>,
    /// Refused commands since start.
    pub refused_commands: u64,
    /// Wall clock of the state, UNIX ns.
    pub time_ns: u64,
    /// The owner's command sequence this tick stands at; null when no stream runs.
    pub stream_sequence: Option<u64>,
    /// Timing of the current (or last) command stream.
    pub stream: Option<StreamStats>,
}

impl From<&ArmState> for ArmStateJson {
    fn from(s: &ArmState) -> Self {
        Self {
            sequence: s.sequence,
            pose: PoseJson::from_udq(&s.pose),
            q: s.q,
            dq: s.dq,
            tracking_error_m: s.tracking_error_m,
            tracking_error_rad: s.tracking_error_rad,
            status: s.status,
            error: s.error.clone(),
            owner: s.owner.clone(),
            refused_commands: s.refused_commands,
            time_ns: s.time_ns,
            stream_sequence: s.stream_sequence,
            stream: s.stream,
        }
    }
}

/// `POST /v1/teleop/{arm}/resume`: the wire's `TeleopResumed` with the pose as translation +
/// rotation.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
#[schema(as = TeleopResumed)]
pub struct TeleopResumedJson {
    /// Arm name.
    pub arm: String,
    /// The lease label the filter's commands carry.
    pub owner: String,
    /// False when teleoperation was not paused (nothing changed).
    pub was_paused: bool,
    /// The arm's measured pose teleoperation is anchored at (robot world frame).
    pub pose: PoseJson,
    /// The arm state `pose` was measured in.
    pub state_sequence: u64,
    /// The last set-point published before the resume; null when there was none.
    pub setpoint_sequence: Option<u64>,
}

impl From<&dqdmp_msgs::TeleopResumed> for TeleopResumedJson {
    fn from(r: &dqdmp_msgs::TeleopResumed) -> Self {
        Self {
            arm: r.arm.clone(),
            owner: r.owner.clone(),
            was_paused: r.was_paused,
            pose: PoseJson::from_udq(&r.pose),
            state_sequence: r.state_sequence,
            setpoint_sequence: r.setpoint_sequence,
        }
    }
}

/// One entry of `GET /v1/arms` (the skills API's `ArmView`, with the HTTP arm state).
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
#[schema(as = Arm)]
pub struct ArmJson {
    /// Arm name.
    pub arm: String,
    /// Seconds since its last state (null: never seen).
    pub age_s: Option<f64>,
    /// Latest state (null: never seen).
    pub state: Option<ArmStateJson>,
}

impl From<&ArmView> for ArmJson {
    fn from(a: &ArmView) -> Self {
        Self {
            arm: a.arm.clone(),
            age_s: a.age_s,
            state: a.state.as_ref().map(Into::into),
        }
    }
}

/// `GET /v1/demonstrations`: the list in an object, so that fields can be added.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Demonstrations {
    /// Every stored demonstration.
    pub demonstrations: Vec<DemonstrationInfo>,
}

/// `GET /v1/skills`: the list in an object, so that fields can be added.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Skills {
    /// The latest version of every skill.
    pub skills: Vec<SkillSummary>,
}

/// `GET /v1/arms`: the list in an object, so that fields can be added.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Arms {
    /// Every arm the skills service knows.
    pub arms: Vec<ArmJson>,
}

/// `POST /v1/skills/{name}/executions` (202): where to follow the execution.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Started {
    /// Execution id (`GET /v1/executions/{id}`).
    pub id: String,
}

/// `GET /v1/health`: liveness without a token.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Health {
    /// `ok`.
    pub status: String,
    /// The gateway's version.
    pub version: String,
    /// Services seen through their Zenoh liveliness tokens.
    pub services: Vec<crate::ServiceSeen>,
}

/// Every error answer: `{"error": {"code": .., "message": ..}}`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
#[schema(as = Error)]
pub struct ErrorBody {
    /// What went wrong.
    pub error: ErrorDetail,
}

/// The error of an [`ErrorBody`].
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ErrorDetail {
    /// Stable machine-readable code.
    #[schema(value_type = ErrorCodeJson)]
    pub code: String,
    /// For people.
    pub message: String,
    /// `plan_rejected`: the smallest τ that passes.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub min_tau: Option<f64>,
}

/// The error codes: the skills service's, and the gateway's own (JSON syntax, size, auth,
/// method, timeout, load).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCodeJson {
    /// Not JSON.
    InvalidJson,
    /// A wrong type, field or value.
    InvalidRequest,
    /// A demonstration that cannot be learned from.
    InvalidDemonstration,
    /// No such resource or route.
    NotFound,
    /// An arm is leased by another execution.
    ArmLeased,
    /// The plan breaks the arm limits.
    PlanRejected,
    /// Beyond a documented limit.
    LimitExceeded,
    /// A body over the size limit.
    PayloadTooLarge,
    /// Missing or wrong bearer token.
    Unauthorized,
    /// The route has no such method.
    MethodNotAllowed,
    /// Longer than the request timeout.
    Timeout,
    /// Too many requests or streams at once.
    Overloaded,
    /// A needed service is not reachable.
    Unavailable,
    /// The arm has a latched error: reset it first.
    ArmError,
    /// The arm is not ready (still moving, or not where it must be).
    ArmNotReady,
    /// A bug or a storage failure.
    Internal,
}
