//! The skills service's entry point, [`run`]: the same shape as every dqdmp service.

use crate::arms::{ArmLink, SimArms, ZenohArms};
use crate::queryable::{self, ServeError};
use crate::{LocalSkills, Skills, SkillsConfig};
use dqdmp_panda::DualArmConfig;
use dqdmp_runtime::ServiceContext;
use dqdmp_skills_api::ApiError;
use std::sync::Arc;

/// How executions reach the arms.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum ArmsLink {
    /// Streamed over Zenoh to the arm service, in this process or on another machine.
    #[default]
    Zenoh,
    /// An in-process simulated dual arm, one control step per command: paced at 1 kHz wall
    /// clock when `realtime`, as fast as it steps otherwise. Its states stay in this service
    /// (`<root>/skills/@arms` shows them).
    Simulated {
        /// Pace executions at 1 kHz wall clock.
        realtime: bool,
    },
}

/// What the skills service runs with.
#[derive(Debug, Clone, Default)]
pub struct ServiceConfig {
    /// The `[skills]` section.
    pub skills: SkillsConfig,
    /// The arms (the `[arm]` section's `arms`): plans are checked against them, so they must
    /// describe the arms the arm service runs.
    pub arms: DualArmConfig,
    /// How executions reach the arms.
    pub link: ArmsLink,
}

/// Why the skills service stopped before its shutdown was asked for.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServiceError {
    /// The store under the data directory could not be opened (in use by another service,
    /// unreadable, or written by a newer version).
    #[error("opening the skills store: {0}")]
    Store(ApiError),
    /// The arms could not be reached (Zenoh declarations) or simulated (a bad configuration).
    #[error("arms: {0}")]
    Arms(String),
    /// The queryables could not be declared.
    #[error(transparent)]
    Serve(#[from] ServeError),
}

/// Runs the skills service on `ctx` until its shutdown token is cancelled: opens the store,
/// connects the arms and serves every [`dqdmp_skills_api::SkillsApi`] operation on the Zenoh
/// queryables (reached with `dqdmp_skills_api::ZenohSkills`, from this process or another).
pub async fn run(cfg: ServiceConfig, ctx: ServiceContext) -> Result<(), ServiceError> {
    let link: Arc<dyn ArmLink> = match cfg.link {
        ArmsLink::Simulated { realtime } => Arc::new(
            SimArms::new(cfg.arms, realtime).map_err(|e| ServiceError::Arms(e.to_string()))?,
        ),
        ArmsLink::Zenoh => {
            let z = ZenohArms::new(&ctx.session, &ctx.keys, cfg.arms)
                .await
                .map_err(|e| ServiceError::Arms(e.to_string()))?;
            z.count_in(&ctx.health);
            Arc::new(z)
        }
    };
    let skills = Skills::open(
        cfg.skills,
        link,
        Some((ctx.session.clone(), ctx.keys.clone())),
    )
    .map_err(ServiceError::Store)?;
    queryable::serve(
        Arc::new(LocalSkills(skills)),
        &ctx.session,
        &ctx.keys,
        &ctx.shutdown,
        &ctx.health,
    )
    .await?;
    Ok(())
}
