//! The HTTP JSON shapes, and their conversion to and from the wire types of `dqdmp-msgs`.
//!
//! The msgs types are made for postcard (enums as variant indices, poses as 8 numbers); the
//! HTTP API speaks in lowercase names and `{"translation": [x, y, z], "rotation": [w, x, y, z]}`
//! poses, which is what a person writing `curl` expects. Request bodies reject unknown fields.

use dqdmp_dq::Udq;
use dqdmp_msgs::{
    ArmGoal, ArmState, ArmStatus, ExecuteRequest, ExecutionStatus, LearnMethod, LearnRequest,
    SkillSummary, Start, Tau, TrainingError,
};
use dqdmp_skills_api::api::{ApiError, ArmView};
use dqdmp_skills_api::limits;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A pose: translation in metres, rotation as a unit quaternion `[w, x, y, z]`.
pub use dqdmp_msgs::RigidTransform as PoseJson;

/// `p` as a UDQ; `what` names the field in the error.
fn pose_udq(p: &PoseJson, what: &str) -> Result<Udq, ApiError> {
    p.to_udq()
        .map_err(|e| ApiError::invalid(format!("{what}: {e}")))
}

fn method_str(m: LearnMethod) -> &'static str {
    match m {
        LearnMethod::Coupled => "coupled",
        LearnMethod::Decoupled => "decoupled",
    }
}

/// `POST /v1/skills`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnBody {
    /// Skill name.
    pub name: String,
    /// Demonstration id.
    pub demonstration: String,
    /// `coupled` (default) or `decoupled`.
    #[serde(default)]
    pub method: Option<String>,
    /// Number of basis functions (a JSON number, so `1e9` is refused by the limit, not as a
    /// type error).
    #[serde(default)]
    pub basis: Option<f64>,
    /// Stiffness K.
    #[serde(default)]
    pub k: Option<f64>,
    /// Canonical decay α_s.
    #[serde(default)]
    pub alpha_s: Option<f64>,
}

impl LearnBody {
    /// The wire request.
    pub fn to_request(&self) -> Result<LearnRequest, ApiError> {
        let method = match self.method.as_deref() {
            None | Some("coupled") => LearnMethod::Coupled,
            Some("decoupled") => LearnMethod::Decoupled,
            Some(other) => {
                return Err(ApiError::invalid(format!(
                    "method {other:?}: expected \"coupled\" or \"decoupled\""
                )));
            }
        };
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

/// Training error of one arm.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainingErrorJson {
    /// Arm.
    pub arm: String,
    /// RMS position error, m.
    pub position_rms_m: f64,
    /// Largest position error, m.
    pub position_max_m: f64,
    /// RMS rotation error, rad.
    pub rotation_rms_rad: f64,
    /// Largest rotation error, rad.
    pub rotation_max_rad: f64,
}

impl From<&TrainingError> for TrainingErrorJson {
    fn from(e: &TrainingError) -> Self {
        Self {
            arm: e.arm.clone(),
            position_rms_m: e.position_rms_m,
            position_max_m: e.position_max_m,
            rotation_rms_rad: e.rotation_rms_rad,
            rotation_max_rad: e.rotation_max_rad,
        }
    }
}

/// A skill summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SkillJson {
    /// Name.
    pub name: String,
    /// Version (1, 2, ...).
    pub version: u32,
    /// `coupled` or `decoupled`.
    pub method: &'static str,
    /// Arms it moves.
    pub arms: Vec<String>,
    /// Basis functions.
    pub basis: u32,
    /// Stiffness K.
    pub k: f64,
    /// α_s.
    pub alpha_s: f64,
    /// Duration at τ = 1, s.
    pub duration_s: f64,
    /// Source demonstration id.
    pub demonstration: String,
    /// UNIX ms.
    pub created_unix_ms: u64,
    /// Per-arm training errors.
    pub training_errors: Vec<TrainingErrorJson>,
}

impl From<&SkillSummary> for SkillJson {
    fn from(s: &SkillSummary) -> Self {
        Self {
            name: s.name.clone(),
            version: s.version,
            method: method_str(s.method),
            arms: s.arms.clone(),
            basis: s.basis,
            k: s.k,
            alpha_s: s.alpha_s,
            duration_s: s.duration_s,
            demonstration: s.demonstration.clone(),
            created_unix_ms: s.created_unix_ms,
            training_errors: s.training_errors.iter().map(Into::into).collect(),
        }
    }
}

/// `"tau"`: a number, `"auto"` or `"default"`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum TauJson {
    /// An explicit τ.
    Value(f64),
    /// `"auto"` or `"default"`.
    Word(String),
}

/// `{"transform": {"translation": .., "rotation": ..}}`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransformStart {
    /// The rigid transform applied to the whole skill (world frame, left-multiplied).
    pub transform: PoseJson,
}

/// `"start"`: `"current"` or a transform.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum StartJson {
    /// `"current"`.
    Word(String),
    /// moveStart.
    Transform(TransformStart),
}

/// `"goal"`: one pose (single-arm skills) or one per arm.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum GoalJson {
    /// The goal of the only arm.
    Pose(PoseJson),
    /// Goals by arm name.
    PerArm(BTreeMap<String, PoseJson>),
}

/// `POST /v1/skills/{name}/executions`.
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ExecuteBody {
    /// Time scaling (default 1).
    #[serde(default)]
    pub tau: Option<TauJson>,
    /// Start option (default `"current"`).
    #[serde(default)]
    pub start: Option<StartJson>,
    /// Goal override.
    #[serde(default)]
    pub goal: Option<GoalJson>,
    /// Skill version (default latest).
    #[serde(default)]
    pub version: Option<u32>,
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
            Some(TauJson::Word(w)) if w == "auto" => Tau::Auto,
            Some(TauJson::Word(w)) if w == "default" => Tau::Default,
            Some(TauJson::Word(w)) => {
                return Err(ApiError::invalid(format!(
                    "tau {w:?}: expected a number, \"auto\" or \"default\""
                )));
            }
        };
        let start = match &self.start {
            None => Start::Current,
            Some(StartJson::Word(w)) if w == "current" => Start::Current,
            Some(StartJson::Word(w)) => {
                return Err(ApiError::invalid(format!(
                    "start {w:?}: expected \"current\" or {{\"transform\": ..}}"
                )));
            }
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
        })
    }
}

/// `GET /v1/executions/{id}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExecutionJson {
    /// Id.
    pub id: String,
    /// Skill name.
    pub skill: String,
    /// Skill version.
    pub version: u32,
    /// `pending`, `running`, `succeeded`, `failed`, `cancelled`.
    pub state: &'static str,
    /// 0..1.
    pub progress: f64,
    /// Detail.
    pub message: String,
    /// The report, once finished.
    pub report: Option<serde_json::Value>,
}

impl From<&ExecutionStatus> for ExecutionJson {
    fn from(s: &ExecutionStatus) -> Self {
        Self {
            id: s.id.clone(),
            skill: s.skill.clone(),
            version: s.version,
            state: s.state.as_str(),
            progress: s.progress,
            message: s.message.clone(),
            report: s
                .report_json
                .as_deref()
                .and_then(|r| serde_json::from_str(r).ok()),
        }
    }
}

fn status_str(s: ArmStatus) -> &'static str {
    match s {
        ArmStatus::Idle => "idle",
        ArmStatus::Following => "following",
        ArmStatus::Stopping => "stopping",
        ArmStatus::MovingJoints => "moving_joints",
        ArmStatus::Error => "error",
    }
}

/// One arm's state.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ArmStateJson {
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
    /// `idle`, `following`, `stopping`, `moving_joints`, `error`.
    pub status: &'static str,
    /// Latched libfranka error name.
    pub error: Option<String>,
    /// Lease holder.
    pub owner: Option<String>,
    /// Refused commands since start.
    pub refused_commands: u64,
    /// Wall clock of the state, UNIX ns.
    pub time_ns: u64,
}

impl From<&ArmState> for ArmStateJson {
    fn from(s: &ArmState) -> Self {
        Self {
            pose: PoseJson::from_udq(&s.pose),
            q: s.q,
            dq: s.dq,
            tracking_error_m: s.tracking_error_m,
            tracking_error_rad: s.tracking_error_rad,
            status: status_str(s.status),
            error: s.error.clone(),
            owner: s.owner.clone(),
            refused_commands: s.refused_commands,
            time_ns: s.time_ns,
        }
    }
}

/// One entry of `GET /v1/arms`.
#[derive(Debug, Clone, PartialEq, Serialize)]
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
