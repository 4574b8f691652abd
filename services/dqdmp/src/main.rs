//! `dqdmp`: the command line of dqdmp. Offline tools (vector checks, skill learning,
//! experiments), every service, and the demo. It is a thin layer: parsing, output formatting
//! and exit codes; the work lives in the library crates.

mod cmd;
mod progress;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Debug, Parser)]
#[command(
    name = "dqdmp",
    version,
    about = "Dual quaternion DMPs: learn from demonstration, replay safely"
)]
struct Cli {
    /// More log lines on stderr: -v INFO, -vv DEBUG (interactive commands log only warnings
    /// by default, services INFO; RUST_LOG overrides both).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Unit dual quaternion tools.
    #[command(subcommand)]
    Dq(cmd::dq::DqCmd),
    /// Learn skills from demonstration files and replay them (offline).
    #[command(subcommand)]
    Skill(cmd::skill::SkillCmd),
    /// The paper's experiments, as tables and plots.
    #[command(subcommand)]
    Experiment(cmd::experiment::ExperimentCmd),
    /// The arm service (simulated dual Panda); `arm check-fk FILE` checks the kinematics.
    Arm(cmd::arm::ArmArgs),
    /// The mocap service; `mocap inspect FILE [--json]` describes a trajectory file.
    Mocap(cmd::mocap::MocapArgs),
    /// The 1 kHz filter service (mocap poses in, set-points and teleop commands out).
    Filter(cmd::filter_svc::FilterArgs),
    /// A Zenoh router for multi-machine deployments.
    ///
    /// Listens on tcp/127.0.0.1:7447 unless --listen or the --zenoh-config file says otherwise
    /// (deploy/secure/make-certs.sh writes a router.json5 with mutual TLS and access control).
    Router(dqdmp_runtime::CommonArgs),
    /// Benchmarks (`bench pipeline`).
    #[command(subcommand)]
    Bench(cmd::bench::BenchCmd),
    /// Every service in one process: arm, skills (SQLite), gateway (HTTP).
    ///
    /// Each service starts through the same entry point as its own command, on one Zenoh
    /// session; the gateway reaches the skills service over it, as it would across machines.
    ///
    /// With no --listen (and no --connect or --zenoh-config file that says otherwise) the Zenoh
    /// session opens no network endpoint at all: an isolated in-process system that only the
    /// HTTP gateway exposes. --listen tcp/127.0.0.1:7447 opts in, so that other processes
    /// (dqdmp mocap, Python, ...) can reach it over Zenoh.
    Up(cmd::up::UpArgs),
    /// The skills service alone (store, learning, execution, Zenoh queryables).
    Skills(cmd::skills_svc::SkillsArgs),
    /// The HTTP gateway alone, reaching the skills service over Zenoh.
    Gateway(cmd::gateway_svc::GatewayArgs),
    /// The paper's foam-in-the-box bimanual demo, end to end.
    ///
    /// With no --listen (and no --connect or --zenoh-config file that says otherwise) the Zenoh
    /// session opens no network endpoint at all; --listen opts in (e.g. to watch the poses
    /// from another process).
    Demo(cmd::demo::DemoArgs),
}

impl Command {
    /// Long-running services log at INFO; commands a person runs and watches log warnings
    /// only, so their own output (progress, tables) stays readable.
    fn is_service(&self) -> bool {
        matches!(
            self,
            Self::Arm(_)
                | Self::Mocap(_)
                | Self::Filter(_)
                | Self::Router(_)
                | Self::Up(_)
                | Self::Skills(_)
                | Self::Gateway(_)
        )
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let level = match (cli.verbose, cli.command.is_service()) {
        (0, false) => "warn",
        (0, true) | (1, _) => "info",
        _ => "debug",
    };
    init_tracing(level);
    let result = match cli.command {
        Command::Dq(c) => cmd::dq::run(c),
        Command::Skill(c) => cmd::skill::run(c),
        Command::Experiment(c) => cmd::experiment::run(c),
        Command::Arm(a) => cmd::arm::run(a),
        Command::Mocap(a) => cmd::mocap::run(a),
        Command::Filter(a) => cmd::filter_svc::run(a),
        Command::Router(a) => cmd::router::run(a),
        Command::Bench(c) => cmd::bench::run(c),
        Command::Up(a) => cmd::up::run(a),
        Command::Skills(a) => cmd::skills_svc::run(a),
        Command::Gateway(a) => cmd::gateway_svc::run(a),
        Command::Demo(a) => cmd::demo::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Logs go to stderr so that `--json` output on stdout stays machine-readable.
fn init_tracing(level: &str) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(level));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
}
