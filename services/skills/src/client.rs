//! [`ZenohSkills`]: the skills API over Zenoh queries, for a gateway (or any client) in
//! another process than the skills service.
//!
//! Skills, learning, executions and cancel go through the skills service's queryables; arm
//! states come from the arm state stream. Demonstration uploads, recordings, deletes and plots
//! have no Zenoh key yet: they answer `unavailable` (run the gateway inside `dqdmp up` for them).

use crate::api::{
    ApiError, ArmView, CreateDemonstration, ErrorCode, RecordingInfo, SkillsApi, StartRecording,
};
use crate::store::DemonstrationInfo;
use dqdmp_msgs::{
    ArmState, ErrorReply, ExecuteRequest, ExecutionStatus, Keys, LearnRequest, Payload,
    SkillSummary, decode, encode,
};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

type States = Arc<Mutex<BTreeMap<String, (ArmState, Instant)>>>;

/// The skills service as a Zenoh client sees it.
pub struct ZenohSkills {
    session: zenoh::Session,
    keys: Keys,
    timeout: Duration,
    states: States,
    _sub: zenoh::pubsub::Subscriber<()>,
}

impl std::fmt::Debug for ZenohSkills {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohSkills")
            .field("root", &self.keys.root())
            .finish_non_exhaustive()
    }
}

fn unavailable(what: &str) -> ApiError {
    ApiError::new(
        ErrorCode::Unavailable,
        format!(
            "{what} is not reachable over Zenoh yet: run the gateway in the skills service's process (dqdmp up)"
        ),
    )
}

impl ZenohSkills {
    /// A client on `session`; `timeout` bounds each query (learning may take seconds).
    pub async fn new(
        session: zenoh::Session,
        keys: Keys,
        timeout: Duration,
    ) -> Result<Self, String> {
        let states: States = Arc::default();
        let st = states.clone();
        let k = keys.clone();
        let sub = session
            .declare_subscriber(keys.arm_state_any().map_err(|e| e.to_string())?)
            .callback(move |sample| {
                if let Some(dqdmp_msgs::Key::ArmState { arm }) = k.parse(sample.key_expr().as_str())
                    && let Ok(s) = dqdmp_msgs::decode_sample::<ArmState>(&sample)
                {
                    st.lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .insert(arm, (s, Instant::now()));
                }
            })
            .await
            .map_err(|e| e.to_string())?;
        Ok(Self {
            session,
            keys,
            timeout,
            states,
            _sub: sub,
        })
    }

    async fn query<T: Payload>(
        &self,
        key: zenoh::key_expr::KeyExpr<'static>,
        body: Option<Vec<u8>>,
    ) -> Result<Vec<T>, ApiError> {
        let mut get = self.session.get(key).timeout(self.timeout);
        if let Some(b) = body {
            get = get.payload(b);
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
                Err(err) => {
                    let r = decode::<ErrorReply>(&err.payload().to_bytes())
                        .map_err(|e| ApiError::internal(format!("bad error reply: {e}")))?;
                    return Err(ApiError::new(ErrorCode::parse(&r.code), r.message));
                }
            }
        }
        Ok(out)
    }

    async fn one<T: Payload>(
        &self,
        key: zenoh::key_expr::KeyExpr<'static>,
        body: Option<Vec<u8>>,
    ) -> Result<T, ApiError> {
        self.query::<T>(key, body)
            .await?
            .into_iter()
            .next()
            .ok_or_else(|| ApiError::new(ErrorCode::Unavailable, "no skills service answered"))
    }
}

fn key(
    k: Result<zenoh::key_expr::KeyExpr<'static>, dqdmp_msgs::KeyError>,
) -> Result<zenoh::key_expr::KeyExpr<'static>, ApiError> {
    k.map_err(|e| ApiError::invalid(e.to_string()))
}

fn body<T: Payload>(v: &T) -> Result<Option<Vec<u8>>, ApiError> {
    encode(v)
        .map(Some)
        .map_err(|e| ApiError::invalid(e.to_string()))
}

#[async_trait::async_trait]
impl SkillsApi for ZenohSkills {
    async fn create_demonstration(
        &self,
        _: CreateDemonstration,
    ) -> Result<DemonstrationInfo, ApiError> {
        Err(unavailable("uploading a demonstration"))
    }
    async fn list_demonstrations(&self) -> Result<Vec<DemonstrationInfo>, ApiError> {
        Err(unavailable("listing demonstrations"))
    }
    async fn demonstration(&self, _: &str) -> Result<DemonstrationInfo, ApiError> {
        Err(unavailable("reading a demonstration"))
    }
    async fn start_recording(&self, _: StartRecording) -> Result<RecordingInfo, ApiError> {
        Err(unavailable("recording"))
    }
    async fn stop_recording(&self, _: &str) -> Result<DemonstrationInfo, ApiError> {
        Err(unavailable("recording"))
    }
    async fn learn(&self, name: &str, req: LearnRequest) -> Result<SkillSummary, ApiError> {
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
        self.one(key(k)?, None).await
    }
    async fn delete_skill(&self, _: &str) -> Result<usize, ApiError> {
        Err(unavailable("deleting a skill"))
    }
    async fn skill_plot(&self, _: &str, _: Option<u32>) -> Result<String, ApiError> {
        Err(unavailable("plotting a skill"))
    }
    async fn execute(&self, name: &str, req: ExecuteRequest) -> Result<ExecutionStatus, ApiError> {
        self.one(key(self.keys.skill_execute(name))?, body(&req)?)
            .await
    }
    async fn execution(&self, id: &str) -> Result<ExecutionStatus, ApiError> {
        self.one(key(self.keys.execution(id))?, None).await
    }
    async fn cancel_execution(&self, id: &str) -> Result<ExecutionStatus, ApiError> {
        self.one(key(self.keys.execution_cancel(id))?, None).await
    }
    async fn arms(&self) -> Result<Vec<ArmView>, ApiError> {
        let s = self.states.lock().unwrap_or_else(|p| p.into_inner());
        Ok(["left", "right"]
            .into_iter()
            .map(|arm| {
                let l = s.get(arm);
                ArmView {
                    arm: arm.to_owned(),
                    age_s: l.map(|(_, at)| at.elapsed().as_secs_f64()),
                    state: l.map(|(st, _)| st.clone()),
                }
            })
            .collect())
    }
}
