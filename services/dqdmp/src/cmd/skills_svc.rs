//! `dqdmp skills`: the skills service alone (store, learning, execution, Zenoh queryables).

use anyhow::Context;
use clap::Args;
use dqdmp_runtime::CommonArgs;
use dqdmp_skills::{ArmsLink, ServiceConfig, SkillsConfig};
use std::path::PathBuf;
use std::process::ExitCode;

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
        let mut skills: SkillsConfig = node
            .file
            .section("skills")
            .context("reading the [skills] section")?;
        skills.data_dir = args.data_dir.clone();
        // Plans are checked against the arms the arm service runs: the same [arm] section.
        let arm_cfg: dqdmp_arm::ArmServiceConfig = node
            .file
            .section("arm")
            .context("reading the [arm] section")?;
        let cfg = ServiceConfig {
            skills,
            arms: arm_cfg.arms,
            link: ArmsLink::Zenoh,
        };
        let ctx = node
            .service("skills")
            .await
            .context("declaring the service")?;
        dqdmp_skills::run(cfg, ctx).await.context("skills service")
    })
}
