//! [`ZenohSkills`]: the skills API over Zenoh queries, for the gateway (or any client) of a
//! skills service in this process or another one.
//!
//! Every operation is one query to the skills service's queryables (the keys are in
//! `dqdmp_msgs::Keys`: `<root>/skills/**`, `<root>/executions/**`, `<root>/demonstrations/**`,
//! `<root>/recordings/**` and `<root>/skills/@arms`); errors come back as `SkillsError` replies
//! and become the same [`ApiError`] the in-process service returns, so a gateway using this
//! client answers exactly as the service would in process.

use crate::api::{
    ApiError, ArmView, CreateDemonstration, DemonstrationInfo, ErrorCode, RecordingInfo, SkillsApi,
    StartRecording,
};
use dqdmp_msgs::{
    ArmViews, ErrorReply, ExecuteRequest, ExecutionStatus, Keys, LearnRequest, Payload,
    SkillDeleted, SkillPlot, SkillSummary, SkillsError, TeleopResume, TeleopResumed, decode,
    encode, encoding,
};
use std::time::Duration;
use zenoh::query::ConsolidationMode;

/// The skills service as a Zenoh client sees it.
pub struct ZenohSkills {
    session: zenoh::Session,
    keys: Keys,
    timeout: Duration,
}

impl std::fmt::Debug for ZenohSkills {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohSkills")
            .field("root", &self.keys.root())
            .finish_non_exhaustive()
    }
}

impl ZenohSkills {
    /// A client on `session`; `timeout` bounds each query (learning may take seconds).
    pub fn new(session: zenoh::Session, keys: Keys, timeout: Duration) -> Self {
        Self {
            session,
            keys,
            timeout,
        }
    }

    async fn query<T: Payload>(
        &self,
        key: zenoh::key_expr::KeyExpr<'static>,
        body: Option<(Vec<u8>, zenoh::bytes::Encoding)>,
    ) -> Result<Vec<T>, ApiError> {
        // No consolidation: a list's replies then arrive as sent (in the store's order), not
        // buffered per key until the query ends.
        let mut get = self
            .session
            .get(key)
            .consolidation(ConsolidationMode::None)
            .timeout(self.timeout);
        if let Some((b, enc)) = body {
            get = get.payload(b).encoding(enc);
        }
        let replies = get
            .await
            .map_err(|e| ApiError::new(ErrorCode::Unavailable, format!("query: {e}")))?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            match reply.result() {
                Ok(sample) => out.push(
                    decode::<T>(&sample.payload().to_bytes())
                        .map_err(|e| ApiError::internal(format!("bad reply: {e}")))?,
                ),
                Err(err) => return Err(error_reply(err)),
            }
        }
        Ok(out)
    }

    async fn one<T: Payload>(
        &self,
        key: zenoh::key_expr::KeyExpr<'static>,
        body: Option<(Vec<u8>, zenoh::bytes::Encoding)>,
    ) -> Result<T, ApiError> {
        self.query::<T>(key, body)
            .await?
            .into_iter()
            .next()
            .ok_or_else(|| ApiError::new(ErrorCode::Unavailable, "no skills service answered"))
    }
}

/// The `ApiError` of an error reply: a `SkillsError` (with `min_tau`), or the plain `Error`
/// of an older skills service.
fn error_reply(err: &zenoh::query::ReplyError) -> ApiError {
    let bytes = err.payload().to_bytes();
    if *err.encoding() != encoding::<ErrorReply>()
        && let Ok(r) = decode::<SkillsError>(&bytes)
    {
        return ApiError {
            code: ErrorCode::parse(&r.code),
            message: r.message,
            min_tau: r.min_tau,
        };
    }
    match decode::<ErrorReply>(&bytes) {
        Ok(r) => ApiError::new(ErrorCode::parse(&r.code), r.message),
        // A timeout or a transport failure comes from Zenoh itself, as text.
        Err(_) => match err.payload().try_to_string() {
            Ok(text) => ApiError::new(
                ErrorCode::Unavailable,
                format!(
                    "query failed: {}",
                    text.chars().take(200).collect::<String>()
                ),
            ),
            Err(_) => ApiError::internal("undecodable error reply"),
        },
    }
}

/// An id or name that cannot be a key chunk names nothing the service stores: the same 404 the
/// in-process service gives for it (a lookup that finds nothing), not a 400.
fn not_found(what: &str, id: &str) -> ApiError {
    ApiError::not_found(format!("no {what} {id:?}"))
}

fn key(
    k: Result<zenoh::key_expr::KeyExpr<'static>, dqdmp_msgs::KeyError>,
) -> Result<zenoh::key_expr::KeyExpr<'static>, ApiError> {
    k.map_err(|e| ApiError::invalid(e.to_string()))
}

fn body<T: Payload>(v: &T) -> Result<Option<(Vec<u8>, zenoh::bytes::Encoding)>, ApiError> {
    encode(v)
        .map(|b| Some((b, encoding::<T>())))
        .map_err(|e| ApiError::invalid(e.to_string()))
}

#[async_trait::async_trait]
impl SkillsApi for ZenohSkills {
    async fn create_demonstration(
        &self,
        req: CreateDemonstration,
    ) -> Result<DemonstrationInfo, ApiError> {
        self.one(key(self.keys.demonstrations())?, body(&req)?)
            .await
    }
    async fn list_demonstrations(&self) -> Result<Vec<DemonstrationInfo>, ApiError> {
        let mut v: Vec<DemonstrationInfo> = self
            .query(key(self.keys.demonstrations_any())?, None)
            .await?;
        // Two skills services on one root would both answer; keep each id once.
        let mut seen = std::collections::BTreeSet::new();
        v.retain(|d| seen.insert(d.id.clone()));
        Ok(v)
    }
    async fn demonstration(&self, id: &str) -> Result<DemonstrationInfo, ApiError> {
        self.one(
            key(self.keys.demonstration(id)).map_err(|_| not_found("demonstration", id))?,
            None,
        )
        .await
    }
    async fn start_recording(&self, req: StartRecording) -> Result<RecordingInfo, ApiError> {
        self.one(key(self.keys.recordings())?, body(&req)?).await
    }
    async fn stop_recording(&self, id: &str) -> Result<DemonstrationInfo, ApiError> {
        self.one(
            key(self.keys.recording_stop(id)).map_err(|_| not_found("active recording", id))?,
            None,
        )
        .await
    }
    async fn learn(&self, name: &str, req: LearnRequest) -> Result<SkillSummary, ApiError> {
        // An id the wire cannot carry names no stored demonstration, as in process.
        if !dqdmp_msgs::is_ident(&req.demonstration) {
            return Err(not_found("demonstration", &req.demonstration));
        }
        self.one(key(self.keys.skill_learn(name))?, body(&req)?)
            .await
    }
    async fn list_skills(&self) -> Result<Vec<SkillSummary>, ApiError> {
        let mut v: Vec<SkillSummary> = self.query(key(self.keys.skills_queryable())?, None).await?;
        v.sort_by(|a, b| a.name.cmp(&b.name));
        v.dedup_by(|a, b| a.name == b.name);
        Ok(v)
    }
    async fn skill(&self, name: &str, version: Option<u32>) -> Result<SkillSummary, ApiError> {
        let k = match version {
            Some(v) => self.keys.skill_version(name, v),
            None => self.keys.skill(name),
        };
        self.one(key(k).map_err(|_| not_found("skill", name))?, None)
            .await
    }
    async fn delete_skill(&self, name: &str) -> Result<usize, ApiError> {
        let d: SkillDeleted = self
            .one(
                key(self.keys.skill_delete(name)).map_err(|_| not_found("skill", name))?,
                None,
            )
            .await?;
        Ok(usize::try_from(d.versions).unwrap_or(usize::MAX))
    }
    async fn skill_plot(&self, name: &str, version: Option<u32>) -> Result<String, ApiError> {
        let p: SkillPlot = self
            .one(
                key(self.keys.skill_plot(name, version)).map_err(|_| not_found("skill", name))?,
                None,
            )
            .await?;
        Ok(p.svg)
    }
    async fn execute(&self, name: &str, req: ExecuteRequest) -> Result<ExecutionStatus, ApiError> {
        self.one(
            key(self.keys.skill_execute(name)).map_err(|_| not_found("skill", name))?,
            body(&req)?,
        )
        .await
    }
    async fn execution(&self, id: &str) -> Result<ExecutionStatus, ApiError> {
        self.one(
            key(self.keys.execution(id)).map_err(|_| not_found("execution", id))?,
            None,
        )
        .await
    }
    async fn cancel_execution(&self, id: &str) -> Result<ExecutionStatus, ApiError> {
        self.one(
            key(self.keys.execution_cancel(id)).map_err(|_| not_found("execution", id))?,
            None,
        )
        .await
    }
    async fn resume_teleop(&self, arm: &str, operator: &str) -> Result<TeleopResumed, ApiError> {
        let k = self
            .keys
            .teleop_resume(arm)
            .map_err(|_| not_found("arm", arm))?;
        let req = TeleopResume {
            operator: operator.to_owned(),
        };
        self.query::<TeleopResumed>(k, body(&req)?)
            .await?
            .into_iter()
            .next()
            .ok_or_else(|| {
                ApiError::new(
                    ErrorCode::Unavailable,
                    format!("no teleoperation filter of arm {arm} answered"),
                )
            })
    }

    async fn arms(&self) -> Result<Vec<ArmView>, ApiError> {
        let v: ArmViews = self.one(key(self.keys.skills_arms())?, None).await?;
        Ok(v.arms)
    }
}
