//! `dqdmp filter [CommonArgs] [--teleop]`: the 1 kHz filter service.

use clap::Args;
use dqdmp_filter::FilterServiceConfig;
use dqdmp_mocap::MocapConfig;
use dqdmp_ros2::Source;
use dqdmp_runtime::{CommonArgs, Node, run_with_shutdown};
use std::process::ExitCode;

/// `dqdmp filter`.
#[derive(Debug, Args)]
pub struct FilterArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Publish arm commands (teleoperation) as well as set-points.
    #[arg(long)]
    teleop: bool,
    /// Also publish the set-points as ROS 2 topics for rmw_zenoh (`[ros2]` in the config).
    #[arg(long)]
    ros2: bool,
}

/// The `[filter]` section, arms defaulting to the `[mocap]` body-to-arm map.
pub fn filter_config(node: &Node) -> anyhow::Result<FilterServiceConfig> {
    let mocap: MocapConfig = node.file.section("mocap")?;
    let cfg: FilterServiceConfig = node.file.section("filter")?;
    let cfg = cfg.with_arm_map(&mocap.arm_map());
    cfg.validate()?;
    Ok(cfg)
}

/// Entry point.
pub fn run(args: FilterArgs) -> anyhow::Result<ExitCode> {
    super::with_node(&args.common, async |node| {
        let mut cfg = filter_config(node)?;
        cfg.teleop.enabled |= args.teleop;
        let ctx = node.service("filter").await?;
        let mirror = super::ros2_mirror(node, args.ros2, "filter", &[Source::SetPoints]).await?;
        let served = run_with_shutdown(
            dqdmp_filter::run(cfg, ctx),
            &node.shutdown,
            node.shutdown_timeout(),
        )
        .await;
        super::stop_ros2(mirror).await;
        served??;
        Ok(())
    })
}
