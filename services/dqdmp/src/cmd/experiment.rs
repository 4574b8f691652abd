//! `dqdmp experiment ...`: the paper's experiments as reproducible numbers and plots.

use clap::Subcommand;
use std::process::ExitCode;

use super::scissors;

#[derive(Debug, Subcommand)]
pub enum ExperimentCmd {
    /// Scissors (Sec. VII-B.1): coupled vs decoupled DMP on a relative rotation about a hinge.
    Scissors(scissors::ScissorsArgs),
    /// Online filter (Sec. VII-A, Fig. 5-6): ScLERP + DMP filter, coupled vs decoupled, on a
    /// down-sampled recording under a twist limit.
    Filter(super::filter_exp::FilterArgs),
    /// Closed loop: the foam-in-the-box skill on the simulated arms with one arm held, pushed
    /// or slowed, open loop and with phase stopping, relative coupling and both.
    Disturbance(super::disturbance::DisturbanceArgs),
    /// Stopping early: a two-arm skill cancelled or failed mid-motion, stopped along its
    /// paths (one time scaling) and independently; relative pose deviation, ticks and travel
    /// to rest.
    Stop(super::stop_exp::StopArgs),
}

pub fn run(cmd: ExperimentCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        ExperimentCmd::Scissors(a) => scissors::run(&a),
        ExperimentCmd::Filter(a) => super::filter_exp::run(a),
        ExperimentCmd::Disturbance(a) => super::disturbance::run(&a),
        ExperimentCmd::Stop(a) => super::stop_exp::run(&a),
    }
}
