//! The skills interface that clients call: [`SkillsApi`], its request types and its errors.
//!
//! The skills service (`dqdmp-skills`) implements it in process; [`crate::ZenohSkills`]
//! implements it over Zenoh queries to that service, which is how the gateway reaches it, in
//! `dqdmp up` as across machines. The request types (defined in `dqdmp-msgs`, since they also
//! travel over Zenoh) are the HTTP JSON bodies too, so they reject unknown fields.

use dqdmp_msgs::{ExecuteRequest, ExecutionStatus, LearnRequest, SkillSummary, TeleopResumed};
use serde::{Deserialize, Serialize};

// The request and reply bodies are wire payloads too, so they live in the msgs crate.
pub use dqdmp_msgs::{
    ArmFile, ArmView, CreateDemonstration, DemonstrationInfo, RecordingInfo, RecordingSource,
    StartRecording,
};

/// What kind of failure an [`ApiError`] is; the gateway maps it to an HTTP status and the
/// Zenoh queryable sends [`ErrorCode::as_str`] as the `ErrorReply` code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum ErrorCode {
    /// A malformed or inconsistent request (400).
    InvalidRequest,
    /// A demonstration that cannot be learned from: NaN, a single sample, bad file (422).
    InvalidDemonstration,
    /// No such skill, version, demonstration, recording or execution (404).
    NotFound,
    /// An arm is leased by another execution or command source (409).
    ArmLeased,
    /// The planned motion breaks the arm limits (422); the message names the smallest τ.
    PlanRejected,
    /// A request beyond a documented limit of [`crate::limits`] (422); the message names it.
    LimitExceeded,
    /// A needed service (arm states, recording source) is not reachable (503).
    Unavailable,
    /// The arm has a latched error: reset it first (409).
    ArmError,
    /// The arm is not ready for what was asked (still moving, not where it must be) (409).
    ArmNotReady,
    /// A bug or a storage failure (500).
    Internal,
}

impl ErrorCode {
    /// The stable wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::InvalidRequest => "invalid_request",
            Self::InvalidDemonstration => "invalid_demonstration",
            Self::NotFound => "not_found",
            Self::ArmLeased => "arm_leased",
            Self::PlanRejected => "plan_rejected",
            Self::LimitExceeded => "limit_exceeded",
            Self::Unavailable => "unavailable",
            Self::ArmError => "arm_error",
            Self::ArmNotReady => "arm_not_ready",
            Self::Internal => "internal",
        }
    }

    /// Parses a wire name; unknown codes become [`ErrorCode::Internal`].
    pub fn parse(s: &str) -> Self {
        [
            Self::InvalidRequest,
            Self::InvalidDemonstration,
            Self::NotFound,
            Self::ArmLeased,
            Self::PlanRejected,
            Self::LimitExceeded,
            Self::Unavailable,
            Self::ArmError,
            Self::ArmNotReady,
        ]
        .into_iter()
        .find(|c| c.as_str() == s)
        .unwrap_or(Self::Internal)
    }
}

/// A failed skills operation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}: {message}", code.as_str())]
pub struct ApiError {
    /// The kind.
    pub code: ErrorCode,
    /// What went wrong, for a human.
    pub message: String,
    /// For [`ErrorCode::PlanRejected`]: the smallest τ that passes, when one was found.
    pub min_tau: Option<f64>,
}

impl ApiError {
    /// An error of `code` with a message.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
            min_tau: None,
        }
    }

    /// 400.
    pub fn invalid(message: impl Into<String>) -> Self {
        Self::new(ErrorCode::InvalidRequest, message)
    }

    /// 404.
    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(ErrorCode::NotFound, message)
    }

    /// 500; the detail is logged by the caller, the message stays generic enough to show.
    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(ErrorCode::Internal, message)
    }
}

/// The operations of the skills service.
#[async_trait::async_trait]
pub trait SkillsApi: Send + Sync + 'static {
    /// Parses, validates and stores an uploaded demonstration.
    async fn create_demonstration(
        &self,
        req: CreateDemonstration,
    ) -> Result<DemonstrationInfo, ApiError>;
    /// Every stored demonstration.
    async fn list_demonstrations(&self) -> Result<Vec<DemonstrationInfo>, ApiError>;
    /// One stored demonstration.
    async fn demonstration(&self, id: &str) -> Result<DemonstrationInfo, ApiError>;
    /// Starts recording the live streams.
    async fn start_recording(&self, req: StartRecording) -> Result<RecordingInfo, ApiError>;
    /// Stops a recording and stores it as a demonstration.
    async fn stop_recording(&self, id: &str) -> Result<DemonstrationInfo, ApiError>;
    /// Learns a new version of the skill `name`.
    async fn learn(&self, name: &str, req: LearnRequest) -> Result<SkillSummary, ApiError>;
    /// The latest version of every skill.
    async fn list_skills(&self) -> Result<Vec<SkillSummary>, ApiError>;
    /// One skill version (`None`: latest).
    async fn skill(&self, name: &str, version: Option<u32>) -> Result<SkillSummary, ApiError>;
    /// Deletes every version; returns how many.
    async fn delete_skill(&self, name: &str) -> Result<usize, ApiError>;
    /// SVG of demonstration vs learned rollout, per arm.
    async fn skill_plot(&self, name: &str, version: Option<u32>) -> Result<String, ApiError>;
    /// Plans, checks and starts an execution.
    async fn execute(&self, name: &str, req: ExecuteRequest) -> Result<ExecutionStatus, ApiError>;
    /// An execution's status.
    async fn execution(&self, id: &str) -> Result<ExecutionStatus, ApiError>;
    /// Cancels an execution (the arms stop smoothly).
    async fn cancel_execution(&self, id: &str) -> Result<ExecutionStatus, ApiError>;
    /// Both arms' latest states.
    async fn arms(&self) -> Result<Vec<ArmView>, ApiError>;
    /// Resumes teleoperation of `arm` after it stopped, re-anchored at the arm's measured pose
    /// (the filter's `<root>/teleop/<arm>/resume`; `operator` is logged). Without a filter to
    /// ask (the in-process service) it is `unavailable`.
    async fn resume_teleop(&self, arm: &str, operator: &str) -> Result<TeleopResumed, ApiError> {
        let _ = operator;
        Err(ApiError::new(
            ErrorCode::Unavailable,
            format!("no teleoperation filter of arm {arm} is reachable from here"),
        ))
    }
}
