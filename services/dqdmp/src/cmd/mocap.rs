//! `dqdmp mocap [CommonArgs]` runs the mocap service; `dqdmp mocap inspect FILE [--json]`
//! prints what a trajectory file holds.

use anyhow::Context;
use clap::{Args, Subcommand};
use dqdmp_dmp::io::Format;
use dqdmp_mocap::MocapConfig;
use dqdmp_ros2::Source;
use dqdmp_runtime::{CommonArgs, Node, run_with_shutdown};
use std::path::PathBuf;
use std::process::ExitCode;

/// `dqdmp mocap`.
#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct MocapArgs {
    #[command(subcommand)]
    cmd: Option<MocapCmd>,
    #[command(flatten)]
    common: CommonArgs,
    /// Replay this file instead of the configured source (format guessed from the content).
    #[arg(long)]
    file: Option<PathBuf>,
    /// Replay speed factor with `--file`.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Loop the `--file` replay.
    #[arg(long = "loop")]
    looping: bool,
    /// Body name for the single track of a TUM/CSV `--file`.
    #[arg(long)]
    body: Option<String>,
    /// Also publish the poses as ROS 2 topics for rmw_zenoh (`[ros2]` in the config).
    #[arg(long)]
    ros2: bool,
}

#[derive(Debug, Subcommand)]
enum MocapCmd {
    /// Print the format, bodies, frames, rate, duration, gaps and first pose of a file.
    Inspect {
        /// TUM, CSV or QTM 6D TSV file.
        file: PathBuf,
        /// Force the format (tum, csv, qtm) instead of guessing it.
        #[arg(long)]
        format: Option<Format>,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
}

/// Entry point.
pub fn run(args: MocapArgs) -> anyhow::Result<ExitCode> {
    match args.cmd {
        Some(MocapCmd::Inspect { file, format, json }) => inspect(&file, format, json),
        None => serve(args),
    }
}

fn inspect(file: &std::path::Path, format: Option<Format>, json: bool) -> anyhow::Result<ExitCode> {
    let rec =
        dqdmp_mocap::load(file, format).with_context(|| format!("reading {}", file.display()))?;
    let i = dqdmp_mocap::inspect(&rec);
    if json {
        println!("{}", serde_json::to_string(&i)?);
    } else {
        println!("format     {}", i.format);
        println!("bodies     {}", i.bodies.join(", "));
        println!("frames     {}", i.frames);
        match i.rate_hz {
            Some(r) => println!("rate       {r:.3} Hz"),
            None => println!("rate       unknown"),
        }
        println!("duration   {:.3} s", i.duration_s);
        println!("gaps       {}", i.gaps);
        if let Some(f) = &i.first {
            println!(
                "first      {} at t = {} s: translation {:?} m, rotation (w,x,y,z) {:?}",
                f.body, f.t, f.translation, f.rotation
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The `[mocap]` section of the config file, with the command-line overrides.
pub fn mocap_config(node: &Node, args: &MocapArgs) -> anyhow::Result<MocapConfig> {
    let mut cfg: MocapConfig = node.file.section("mocap")?;
    if let Some(path) = &args.file {
        cfg.source = dqdmp_mocap::SourceConfig::File {
            path: path.clone(),
            format: None,
            speed: args.speed,
            looping: args.looping,
            body: args.body.clone(),
        };
    }
    cfg.validate(node.file.dir())?;
    Ok(cfg)
}

fn serve(args: MocapArgs) -> anyhow::Result<ExitCode> {
    super::with_node(&args.common, async |node| {
        let cfg = mocap_config(node, &args)?;
        let ctx = node.service("mocap").await?;
        let mirror = super::ros2_mirror(node, args.ros2, "mocap", &[Source::MocapPoses]).await?;
        let served = run_with_shutdown(
            dqdmp_mocap::run(cfg, ctx),
            &node.shutdown,
            node.shutdown_timeout(),
        )
        .await;
        super::stop_ros2(mirror).await;
        served??;
        Ok(())
    })
}
