//! `dqdmp experiment stop`: a two-arm skill ended early (cancelled at ¼, ½ and ¾ of its
//! rollout, a lost command, a latched error) on the in-process simulated arms, stopped along
//! its paths and independently ([`dqdmp_skills::stop_experiment`]); a table or
//! `{"rows": [...]}` with each execution's stop report.

use crate::progress::{Progress, table};
use anyhow::Context;
use clap::Args;
use dqdmp_skills::experiment::DisturbanceConfig;
use dqdmp_skills::stop_experiment::{self, StopRow};
use serde::Serialize;
use std::process::ExitCode;

#[derive(Debug, Args)]
pub struct StopArgs {
    /// Print exactly `{"rows": [...]}` instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct Rows<'a> {
    rows: &'a [StopRow],
}

pub fn run(a: &StopArgs) -> anyhow::Result<ExitCode> {
    tracing::info!("running the stop experiment (foam in the box, simulated arms)");
    let mut bar = Progress::new("stop runs", (!a.json).then_some(0.25));
    let rows = stop_experiment::run(&DisturbanceConfig::default(), &mut |done, total| {
        bar.set(done as f64 / total as f64);
    })
    .context("running the stop experiment")?;
    bar.finish();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&Rows { rows: &rows })?);
        return Ok(ExitCode::SUCCESS);
    }
    let cells: Vec<Vec<String>> = rows
        .iter()
        .map(|r| {
            let s = &r.stop;
            let most = |f: &dyn Fn(&dqdmp_skills::stop::ArmStopReport) -> f64| {
                s.arms.values().map(f).fold(0.0, f64::max)
            };
            let opt = |v: Option<f64>| v.map_or_else(|| "-".into(), |v| format!("{v:.3e}"));
            vec![
                serde_json::to_value(r.ending)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_owned))
                    .unwrap_or_default(),
                format!("{}", r.at),
                r.asked.clone(),
                s.kind.clone(),
                r.state.clone(),
                s.from_sequence.to_string(),
                s.brake_ticks.map_or_else(|| "-".into(), |t| t.to_string()),
                opt(s.max_relative_deviation_m),
                opt(s.max_relative_deviation_rad),
                format!("{:.0}", most(&|a| a.ticks_to_rest as f64)),
                format!("{:.2}", most(&|a| a.travel_m) * 1e3),
                format!("{:.2}", most(&|a| a.max_joint_acceleration_rad_s2)),
            ]
        })
        .collect();
    println!(
        "{}",
        table(
            &[
                "ending",
                "at",
                "asked",
                "kind",
                "state",
                "from",
                "ramp_ticks",
                "rel_dev_m",
                "rel_dev_rad",
                "ticks_to_rest",
                "travel_mm",
                "max_qdd_rad_s2",
            ],
            &cells
        )
    );
    Ok(ExitCode::SUCCESS)
}
