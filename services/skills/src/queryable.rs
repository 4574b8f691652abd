//! The skills service on Zenoh: queryables on `<root>/skills/**`, `<root>/executions/**`,
//! `<root>/demonstrations/**` and `<root>/recordings/**`, so every [`SkillsApi`] operation is
//! reachable by any Zenoh client (`dqdmp_skills_api::ZenohSkills`, the gateway's, is one).
//!
//! - `get <root>/skills/**` (or any wildcard under it): one `SkillSummary` reply per skill
//!   (latest version), on `<root>/skills/<name>`;
//! - `get <root>/skills/<name>[/version/<n>]`: that skill;
//! - `get <root>/skills/<name>/learn` with a `LearnRequest` payload: learns, replies the summary;
//! - `get <root>/skills/<name>/execute` with an `ExecuteRequest`: starts, replies the status;
//! - `get <root>/skills/<name>/delete`: deletes every version, replies `SkillDeleted`;
//! - `get <root>/skills/<name>[/version/<n>]/plot`: replies `SkillPlot` (SVG);
//! - `get <root>/executions/<id>[/cancel]`: status (cancelling first);
//! - `get <root>/demonstrations` with a `CreateDemonstration`: stores, replies
//!   `DemonstrationInfo`; `get <root>/demonstrations/<id>`: that one; a wildcard
//!   (`<root>/demonstrations/*`): one reply per demonstration on its own key;
//! - `get <root>/recordings` with a `StartRecording`: replies `RecordingInfo`;
//!   `get <root>/recordings/<id>/stop`: stores it, replies `DemonstrationInfo`;
//! - `get <root>/skills/@arms`: replies `ArmViews`, the arms as this service sees them.
//!
//! Failures are `reply_err` with a `SkillsError` (`code` as in [`ErrorCode`], and
//! `min_tau` for a refused plan), so a client gets what the in-process API returns. A request
//! refused as malformed (`invalid_request`: an undecodable, truncated, wrong-version or
//! oversized payload, a missing one) is also counted (`queries_invalid`) and logged at WARN,
//! at most once a second.

use dqdmp_msgs::{
    ArmViews, Key, KeyError, Keys, Payload, SkillDeleted, SkillPlot, SkillsError, decode, encode,
    encoding,
};
use dqdmp_runtime::{Health, Refusals};
use dqdmp_skills_api::{ApiError, ErrorCode, SkillsApi};
use std::sync::Arc;
use tokio_util::sync::CancellationToken;
use zenoh::key_expr::KeyExpr;
use zenoh::query::Query;

async fn reply<T: Payload>(q: &Query, key: KeyExpr<'static>, v: &T) -> Result<(), ApiError> {
    // A value that does not encode (a stored NaN, an oversized plot) is the service's failure:
    // the client hears it as an error instead of waiting for a reply that never comes.
    let bytes = encode(v).map_err(|e| {
        tracing::error!(error = %e, schema = T::NAME, "cannot encode a reply");
        ApiError::internal(format!("cannot encode the {} reply: {e}", T::NAME))
    })?;
    if let Err(e) = q.reply(key, bytes).encoding(encoding::<T>()).await {
        tracing::debug!(error = %e, "reply failed");
    }
    Ok(())
}

async fn reply_err(q: &Query, e: &ApiError) {
    let r = SkillsError {
        code: e.code.as_str().to_owned(),
        // Keep the text within the payload's bounds and free of control characters, whatever
        // a lower layer put into it.
        message: e
            .message
            .chars()
            .map(|c| if c.is_control() && c != '\n' { ' ' } else { c })
            .take(4000)
            .collect(),
        min_tau: e.min_tau.filter(|t| t.is_finite() && *t > 0.0),
    };
    match encode(&r) {
        Ok(bytes) => {
            if let Err(e) = q.reply_err(bytes).encoding(encoding::<SkillsError>()).await {
                tracing::debug!(error = %e, "error reply failed");
            }
        }
        Err(err) => tracing::error!(error = %err, "cannot encode an error reply"),
    }
}

fn payload<T: Payload>(q: &Query) -> Result<T, ApiError> {
    let bytes = q
        .payload()
        .map(|p| p.to_bytes().to_vec())
        .ok_or_else(|| ApiError::invalid(format!("this query needs a {} payload", T::NAME)))?;
    decode::<T>(&bytes).map_err(|e| ApiError::invalid(format!("bad {} payload: {e}", T::NAME)))
}

/// A reply must carry a key that intersects the query's: operations (`learn`, `execute`,
/// `cancel`, ...) answer on the key they were asked on.
fn own_key(q: &Query) -> KeyExpr<'static> {
    q.key_expr().clone().into_owned()
}

fn built(k: Result<KeyExpr<'static>, dqdmp_msgs::KeyError>) -> Result<KeyExpr<'static>, ApiError> {
    k.map_err(|e| ApiError::internal(e.to_string()))
}

/// Which queryable a query reached. A wide wildcard (`<root>/**`) reaches all of them; each
/// lists only its own resources, so nothing is answered twice.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scope {
    Skills,
    Executions,
    Demonstrations,
    Recordings,
    Arms,
}

async fn handle(api: Arc<dyn SkillsApi>, keys: Keys, q: Query, scope: Scope, log: Refusals) {
    let key = q.key_expr().as_str().to_owned();
    let parsed = keys.parse(&key);
    let res: Result<(), ApiError> = async {
        match parsed {
            Some(Key::Skill { name, version }) => {
                let s = api.skill(&name, version).await?;
                let k = match version {
                    Some(v) => keys.skill_version(&name, v),
                    None => keys.skill(&name),
                };
                reply(&q, built(k)?, &s).await
            }
            Some(Key::SkillLearn { name }) => {
                let req = payload(&q)?;
                let s = api.learn(&name, req).await?;
                reply(&q, own_key(&q), &s).await
            }
            Some(Key::SkillExecute { name }) => {
                let req = payload(&q)?;
                let st = api.execute(&name, req).await?;
                reply(&q, own_key(&q), &st).await
            }
            Some(Key::SkillDelete { name }) => {
                let n = api.delete_skill(&name).await?;
                let versions = u64::try_from(n).unwrap_or(u64::MAX);
                reply(&q, own_key(&q), &SkillDeleted { name, versions }).await
            }
            Some(Key::SkillPlot { name, version }) => {
                let svg = api.skill_plot(&name, version).await?;
                reply(&q, own_key(&q), &SkillPlot { svg }).await
            }
            Some(Key::Execution { id }) => {
                let st = api.execution(&id).await?;
                reply(&q, built(keys.execution(&id))?, &st).await
            }
            Some(Key::ExecutionCancel { id }) => {
                let st = api.cancel_execution(&id).await?;
                reply(&q, own_key(&q), &st).await
            }
            Some(Key::Demonstrations) => {
                let req = payload::<dqdmp_msgs::CreateDemonstration>(&q).map_err(|e| {
                    ApiError::invalid(format!(
                        "{}; to list the demonstrations, get {}/demonstrations/*",
                        e.message,
                        keys.root()
                    ))
                })?;
                let d = api.create_demonstration(req).await?;
                reply(&q, own_key(&q), &d).await
            }
            Some(Key::Demonstration { id }) => {
                let d = api.demonstration(&id).await?;
                reply(&q, built(keys.demonstration(&id))?, &d).await
            }
            Some(Key::Recordings) => {
                let req = payload(&q)?;
                let r = api.start_recording(req).await?;
                reply(&q, own_key(&q), &r).await
            }
            Some(Key::RecordingStop { id }) => {
                let d = api.stop_recording(&id).await?;
                reply(&q, own_key(&q), &d).await
            }
            Some(Key::SkillsArms) => {
                let arms = api.arms().await?;
                reply(&q, own_key(&q), &ArmViews { arms }).await
            }
            _ => list(&*api, &keys, &q, scope).await,
        }
    }
    .await;
    if let Err(e) = res {
        if e.code == ErrorCode::InvalidRequest {
            log.refuse(
                "queries_invalid",
                format_args!("query {key} refused: {}", e.message),
            );
        }
        reply_err(&q, &e).await;
    }
}

/// A wildcard query (`<root>/skills/**`, `<root>/demonstrations/*`, ...): every skill and
/// demonstration whose key it matches, each on its own key.
async fn list(api: &dyn SkillsApi, keys: &Keys, q: &Query, scope: Scope) -> Result<(), ApiError> {
    let ke = q.key_expr().clone();
    if scope == Scope::Skills {
        for s in api.list_skills().await? {
            if let Ok(k) = keys.skill(&s.name)
                && ke.intersects(&k)
            {
                reply(q, k, &s).await?;
            }
        }
    }
    if scope == Scope::Demonstrations {
        for d in api.list_demonstrations().await? {
            if let Ok(k) = keys.demonstration(&d.id)
                && ke.intersects(&k)
            {
                reply(q, k, &d).await?;
            }
        }
    }
    Ok(())
}

/// Why the queryables could not be declared.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServeError {
    /// A queryable key could not be built (a bad namespace).
    #[error(transparent)]
    Key(#[from] KeyError),
    /// Zenoh refused a queryable.
    #[error("declaring the queryable {key}: {reason}")]
    Declare {
        /// The key.
        key: String,
        /// Zenoh's reason.
        reason: String,
    },
}

/// Serves `api` on the skills, executions, demonstrations, recordings and arms queryables
/// until `shutdown`; malformed requests are counted in `health` (the service's, so
/// `/v1/health` and the Zenoh health reply show them).
pub async fn serve(
    api: Arc<dyn SkillsApi>,
    session: &zenoh::Session,
    keys: &Keys,
    shutdown: &CancellationToken,
    health: &Health,
) -> Result<(), ServeError> {
    let log = Refusals::new(health);
    let declare = async |k: Result<KeyExpr<'static>, KeyError>| -> Result<_, ServeError> {
        let k = k?;
        session
            .declare_queryable(k.clone())
            .await
            .map_err(|e| ServeError::Declare {
                key: k.to_string(),
                reason: e.to_string(),
            })
    };
    let skills = declare(keys.skills_queryable()).await?;
    let executions = declare(keys.executions_queryable()).await?;
    let demonstrations = declare(keys.demonstrations_queryable()).await?;
    let recordings = declare(keys.recordings_queryable()).await?;
    let arms = declare(keys.skills_arms()).await?;
    tracing::info!(root = keys.root(), "skills queryables declared");
    loop {
        let (q, scope) = tokio::select! {
            _ = shutdown.cancelled() => break,
            q = skills.recv_async() => (q, Scope::Skills),
            q = executions.recv_async() => (q, Scope::Executions),
            q = demonstrations.recv_async() => (q, Scope::Demonstrations),
            q = recordings.recv_async() => (q, Scope::Recordings),
            q = arms.recv_async() => (q, Scope::Arms),
        };
        match q {
            Ok(q) => {
                tokio::spawn(handle(api.clone(), keys.clone(), q, scope, log.clone()));
            }
            Err(_) => break,
        }
    }
    Ok(())
}
