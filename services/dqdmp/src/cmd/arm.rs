//! `dqdmp arm`: the arm service (no subcommand) and its offline tools.

use anyhow::Context;
use clap::{Args, Subcommand};
use dqdmp_arm::vectors;
use dqdmp_ros2::Source;
use dqdmp_runtime::CommonArgs;
use std::{path::PathBuf, process::ExitCode};

/// `dqdmp arm [FLAGS]` runs the service; `dqdmp arm check-fk FILE` checks the kinematics.
#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct ArmArgs {
    #[command(subcommand)]
    cmd: Option<ArmCmd>,
    #[command(flatten)]
    common: CommonArgs,
    /// Also publish the TCP poses and joint states as ROS 2 topics for rmw_zenoh (`[ros2]` in
    /// the config).
    #[arg(long)]
    ros2: bool,
}

#[derive(Debug, Subcommand)]
enum ArmCmd {
    /// Compare the Panda kinematics with a file of the `panda_fk_vectors.json` schema.
    CheckFk {
        /// The vector file.
        file: PathBuf,
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(args: ArmArgs) -> anyhow::Result<ExitCode> {
    match args.cmd {
        Some(ArmCmd::CheckFk { file, json }) => check_fk(&file, json),
        None => serve(&args.common, args.ros2),
    }
}

fn check_fk(file: &std::path::Path, json: bool) -> anyhow::Result<ExitCode> {
    let text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let r = vectors::check_str(&text).with_context(|| format!("checking {}", file.display()))?;
    if json {
        // The report's field order is the documented one: cases, the four errors, pass.
        let out = serde_json::to_string(&r)?;
        println!("{out}");
    } else {
        println!("{} cases", r.cases);
        println!("{:<20} {:>12} {:>10}", "quantity", "max_err", "tolerance");
        for (name, e, tol) in [
            ("pose", r.max_err_pose, vectors::TOL_POSE),
            ("tcp", r.max_err_tcp, vectors::TOL_POSE),
            ("jacobian", r.max_err_jacobian, vectors::TOL_JACOBIAN),
            ("dq_jacobian", r.max_err_dq_jacobian, vectors::TOL_JACOBIAN),
        ] {
            println!("{name:<20} {e:>12.3e} {tol:>10.0e}");
        }
        println!("{}", if r.pass { "PASS" } else { "FAIL" });
    }
    Ok(if r.pass {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn serve(common: &CommonArgs, ros2: bool) -> anyhow::Result<ExitCode> {
    super::with_node(common, async |node| {
        let cfg: dqdmp_arm::ArmServiceConfig = node
            .file
            .section("arm")
            .context("reading the [arm] section")?;
        let ctx = node.service("arm").await.context("declaring the service")?;
        let mirror = super::ros2_mirror(node, ros2, "arm", &[Source::ArmStates]).await?;
        let served = dqdmp_arm::run(cfg, ctx).await;
        super::stop_ros2(mirror).await;
        served.context("arm service")
    })
}
