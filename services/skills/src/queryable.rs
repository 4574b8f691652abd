//! The skills service on Zenoh: queryables on `<root>/skills/**` and `<root>/executions/**`.
//!
//! - `get <root>/skills/**` (or any wildcard under it): one `SkillSummary` reply per skill
//!   (latest version), on `<root>/skills/<name>`;
//! - `get <root>/skills/<name>[/version/<n>]`: that skill;
//! - `get <root>/skills/<name>/learn` with a `LearnRequest` payload: learns, replies the summary;
//! - `get <root>/skills/<name>/execute` with an `ExecuteRequest`: starts, replies the status;
//! - `get <root>/executions/<id>[/cancel]`: status (cancelling first).
//!
//! Failures are `reply_err` with an `ErrorReply` (`code` as in [`crate::api::ErrorCode`]).

use crate::api::{ApiError, SkillsApi};
use dqdmp_msgs::{ErrorReply, Key, Keys, Payload, decode, encode, encoding};
use std::sync::Arc;
use tokio_util::sync::CancellationToken;
use zenoh::query::Query;

async fn reply<T: Payload>(q: &Query, key: zenoh::key_expr::KeyExpr<'static>, v: &T) {
    match encode(v) {
        Ok(bytes) => {
            if let Err(e) = q.reply(key, bytes).encoding(encoding::<T>()).await {
                tracing::debug!(error = %e, "reply failed");
            }
        }
        Err(e) => tracing::error!(error = %e, "cannot encode a reply"),
    }
}

async fn reply_err(q: &Query, e: &ApiError) {
    let r = ErrorReply {
        code: e.code.as_str().to_owned(),
        message: e.message.chars().take(4000).collect(),
    };
    if let Ok(bytes) = encode(&r)
        && let Err(e) = q.reply_err(bytes).encoding(encoding::<ErrorReply>()).await
    {
        tracing::debug!(error = %e, "error reply failed");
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
/// `cancel`) answer on the key they were asked on.
fn own_key(q: &Query) -> zenoh::key_expr::KeyExpr<'static> {
    q.key_expr().clone().into_owned()
}

async fn handle(api: Arc<dyn SkillsApi>, keys: Keys, q: Query) {
    let key = q.key_expr().as_str().to_owned();
    let parsed = keys.parse(&key);
    let res: Result<(), ApiError> = async {
        match parsed {
            Some(Key::Skill { name, version }) => {
                let s = api.skill(&name, version).await?;
                let k = match version {
                    Some(v) => keys.skill_version(&name, v),
                    None => keys.skill(&name),
                }
                .map_err(|e| ApiError::internal(e.to_string()))?;
                reply(&q, k, &s).await;
            }
            Some(Key::SkillLearn { name }) => {
                let req = payload(&q)?;
                let s = api.learn(&name, req).await?;
                reply(&q, own_key(&q), &s).await;
            }
            Some(Key::SkillExecute { name }) => {
                let req = payload(&q)?;
                let st = api.execute(&name, req).await?;
                reply(&q, own_key(&q), &st).await;
            }
            Some(Key::Execution { id }) => {
                let st = api.execution(&id).await?;
                let k = keys
                    .execution(&id)
                    .map_err(|e| ApiError::internal(e.to_string()))?;
                reply(&q, k, &st).await;
            }
            Some(Key::ExecutionCancel { id }) => {
                let st = api.cancel_execution(&id).await?;
                reply(&q, own_key(&q), &st).await;
            }
            _ => {
                // A wildcard (e.g. `<root>/skills/**`): every skill whose key it matches.
                let ke = q.key_expr().clone();
                for s in api.list_skills().await? {
                    if let Ok(k) = keys.skill(&s.name)
                        && ke.intersects(&k)
                    {
                        reply(&q, k, &s).await;
                    }
                }
            }
        }
        Ok(())
    }
    .await;
    if let Err(e) = res {
        reply_err(&q, &e).await;
    }
}

/// Serves `api` on the skills and executions queryables until `shutdown`.
pub async fn serve(
    api: Arc<dyn SkillsApi>,
    session: zenoh::Session,
    keys: Keys,
    shutdown: CancellationToken,
) -> Result<(), String> {
    let skills = session
        .declare_queryable(keys.skills_queryable().map_err(|e| e.to_string())?)
        .await
        .map_err(|e| e.to_string())?;
    let executions = session
        .declare_queryable(keys.executions_queryable().map_err(|e| e.to_string())?)
        .await
        .map_err(|e| e.to_string())?;
    tracing::info!(root = keys.root(), "skills queryables declared");
    loop {
        let q = tokio::select! {
            _ = shutdown.cancelled() => break,
            q = skills.recv_async() => q,
            q = executions.recv_async() => q,
        };
        match q {
            Ok(q) => {
                tokio::spawn(handle(api.clone(), keys.clone(), q));
            }
            Err(_) => break,
        }
    }
    Ok(())
}
