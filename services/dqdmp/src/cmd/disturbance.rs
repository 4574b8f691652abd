//! `dqdmp experiment disturbance`: the foam-in-the-box skill on the in-process simulated arms
//! with the left arm held, pushed or slowed, open loop and with each feedback term
//! ([`dqdmp_skills::experiment`]); a table or `{"rows": [...]}`, and SVG plots of the relative
//! pose error over time.

use crate::progress::{Progress, table};
use anyhow::Context;
use clap::Args;
use dqdmp_dmp::Method;
use dqdmp_skills::experiment::{self, Disturb, DisturbanceConfig, Run, Terms};
use plotters::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Debug, Args)]
pub struct DisturbanceArgs {
    /// Print exactly `{"rows": [...]}` instead of a table.
    #[arg(long)]
    json: bool,
    /// Write `disturbance_<method>.svg` (relative pose error over time) into this directory.
    #[arg(long)]
    svg: Option<PathBuf>,
    /// Phase stopping gain α_e, 1/m².
    #[arg(long, default_value_t = DisturbanceConfig::default().alpha_e)]
    phase_stop: f64,
    /// Relative coupling gain k_c, 1/s.
    #[arg(long, default_value_t = DisturbanceConfig::default().k_c)]
    relative: f64,
}

#[derive(Serialize)]
struct Rows<'a> {
    rows: Vec<&'a experiment::Row>,
}

pub fn run(a: &DisturbanceArgs) -> anyhow::Result<ExitCode> {
    let cfg = DisturbanceConfig {
        alpha_e: a.phase_stop,
        k_c: a.relative,
        ..DisturbanceConfig::default()
    };
    tracing::info!(
        alpha_e = cfg.alpha_e,
        k_c = cfg.k_c,
        "running the disturbance experiment (foam in the box, simulated arms)"
    );
    // With --json stdout carries the document only: a bar on a terminal, no plain lines.
    let mut bar = Progress::new("disturbance runs", (!a.json).then_some(0.25));
    let runs = experiment::run(&cfg, &mut |done, total, r: &Run| {
        tracing::info!(
            method = %r.row.method,
            disturbance = r.row.disturbance.as_str(),
            feedback = r.row.feedback.as_str(),
            state = %r.state,
            "run {done}/{total}"
        );
        if r.state != "succeeded" {
            tracing::warn!(message = %r.message, "run did not succeed");
        }
        bar.set(done as f64 / total as f64);
    })
    .context("running the disturbance experiment")?;
    bar.finish();
    if a.json {
        let rows = Rows {
            rows: runs.iter().map(|r| &r.row).collect(),
        };
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        print_table(&runs);
    }
    if let Some(dir) = &a.svg {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for m in &cfg.methods {
            let path = dir.join(format!("disturbance_{m}.svg"));
            plot(&path, &runs, *m).with_context(|| format!("plotting {}", path.display()))?;
            if !a.json {
                println!("wrote {}", path.display());
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn print_table(runs: &[Run]) {
    let rows: Vec<Vec<String>> = runs
        .iter()
        .map(|r| {
            let w = &r.row;
            vec![
                w.method.clone(),
                w.disturbance.as_str().into(),
                w.feedback.as_str().into(),
                format!("{:.3e}", w.max_rel_pos_err_m),
                format!("{:.3e}", w.max_rel_rot_err_rad),
                format!("{:.3e}", w.final_goal_err_m),
                format!("{:.3}", w.duration_s),
                w.limit_refusals.to_string(),
                r.state.clone(),
            ]
        })
        .collect();
    println!(
        "{}",
        table(
            &[
                "method",
                "disturbance",
                "feedback",
                "max_rel_pos_err_m",
                "max_rel_rot_err_rad",
                "final_goal_err_m",
                "duration_s",
                "limit_refusals",
                "state",
            ],
            &rows
        )
    );
}

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plot: {e:?}")
}

/// One panel per disturbance: the relative position error (mm) over the rollout, one curve
/// per feedback mode, on a log scale.
fn plot(path: &Path, runs: &[Run], method: Method) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (1100, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let panels = root.split_evenly((Disturb::ALL.len(), 1));
    let colours = [BLACK, BLUE, RGBColor(0, 150, 0), RED];
    for (area, d) in panels.iter().zip(Disturb::ALL) {
        let mine: Vec<&Run> = runs
            .iter()
            .filter(|r| r.row.method == method.to_string() && r.row.disturbance == d)
            .collect();
        let t_end = mine
            .iter()
            .filter_map(|r| r.trace.last().map(|p| p.0))
            .fold(1.0, f64::max);
        let floor = 1e-4;
        let top = mine
            .iter()
            .flat_map(|r| r.trace.iter().map(|p| p.1 * 1e3))
            .fold(floor * 10.0, f64::max)
            * 2.0;
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!(
                    "{method}, {}: relative position error against the skill",
                    d.as_str()
                ),
                ("sans-serif", 16),
            )
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_end, (floor..top).log_scale())
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("t since the rollout's start [s]")
            .y_desc("mm")
            .draw()
            .map_err(plot_err)?;
        for (t, colour) in Terms::ALL.into_iter().zip(colours) {
            let Some(r) = mine.iter().find(|r| r.row.feedback == t) else {
                continue;
            };
            chart
                .draw_series(LineSeries::new(
                    r.trace.iter().map(|p| (p.0, (p.1 * 1e3).max(floor))),
                    colour,
                ))
                .map_err(plot_err)?
                .label(t.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(plot_err)?;
    }
    root.present().map_err(plot_err)?;
    Ok(())
}
