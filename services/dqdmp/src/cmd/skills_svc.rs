//! `dqdmp skills`: the skills service alone (store, learning, execution, Zenoh queryables).

use anyhow::Context;
use clap::Args;
use dqdmp_runtime::CommonArgs;
use dqdmp_skills::arms::ZenohArms;
use dqdmp_skills::{LocalSkills, Skills, SkillsConfig};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

/// Flags of `dqdmp skills`.
#[derive(Debug, Args)]
pub struct SkillsArgs {
    /// Where the SQLite database lives.
    #[arg(long, default_value = "dqdmp-data", env = "DQDMP_DATA_DIR")]
    pub data_dir: PathBuf,
    /// Zenoh and config flags.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// Runs the service until Ctrl-C or SIGTERM.
pub fn run(args: SkillsArgs) -> anyhow::Result<ExitCode> {
    super::with_node(&args.common, async |node| {
        let mut cfg: SkillsConfig = node
            .file
            .section("skills")
            .context("reading the [skills] section")?;
        cfg.data_dir = args.data_dir.clone();
        let arm_cfg: dqdmp_arm::ArmServiceConfig = node
            .file
            .section("arm")
            .context("reading the [arm] section")?;
        let link = Arc::new(
            ZenohArms::new(&node.session, &node.keys, arm_cfg.arms)
                .await
                .map_err(anyhow::Error::msg)?,
        );
        let skills = Skills::open(
            cfg,
            link.clone(),
            Some((node.session.clone(), node.keys.clone())),
        )
        .map_err(|e| anyhow::anyhow!("{e}"))?;
        let ctx = node
            .service("skills")
            .await
            .context("declaring the service")?;
        link.count_in(&ctx.health);
        dqdmp_skills::queryable::serve_counted(
            Arc::new(LocalSkills(skills)),
            node.session.clone(),
            node.keys.clone(),
            ctx.shutdown.clone(),
            &ctx.health,
        )
        .await
        .map_err(anyhow::Error::msg)?;
        drop(ctx);
        Ok(())
    })
}
