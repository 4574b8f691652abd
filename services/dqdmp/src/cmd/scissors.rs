//! `dqdmp experiment scissors`: the paper's synthetic scissors experiment (Sec. VII-B.1), its
//! table of errors and hinge drift, and SVG plots of the paths (as Fig. 7) and of the drift.

use anyhow::Context;
use clap::Args;
use dqdmp_dmp::Method;
use dqdmp_dmp::scissors::{self, HINGE_POINT, ScissorsConfig, ScissorsReport};
use dqdmp_dmp::skill::Trajectory;
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::Vector3;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Debug, Args)]
pub struct ScissorsArgs {
    /// Print `{"rows": [...]}` instead of a table.
    #[arg(long)]
    json: bool,
    /// Write `scissors_paths.svg` and `scissors_drift.svg` into this directory.
    #[arg(long)]
    svg: Option<PathBuf>,
    /// Stiffness K of both methods, all dimensions (D = 2√K).
    #[arg(long, default_value_t = ScissorsConfig::default().k)]
    k: f64,
    /// Phase decay α_s of both methods.
    #[arg(long, default_value_t = ScissorsConfig::default().alpha_s)]
    alpha_s: f64,
    /// Number of basis functions of the plotted rollouts.
    #[arg(long, default_value_t = 10)]
    plot_basis: usize,
}

pub fn run(a: &ScissorsArgs) -> anyhow::Result<ExitCode> {
    let cfg = ScissorsConfig {
        k: a.k,
        alpha_s: a.alpha_s,
    };
    let report = scissors::run(&cfg).context("running the scissors experiment")?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report);
    }
    if let Some(dir) = &a.svg {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        plot(dir, a.plot_basis, &cfg)?;
    }
    Ok(ExitCode::SUCCESS)
}

fn print_table(report: &ScissorsReport) {
    println!(
        "{:<10} {:>5} {:>14} {:>16} {:>18} {:>27}",
        "method",
        "basis",
        "max_pos_err_m",
        "max_rot_err_rad",
        "max_hinge_drift_m",
        "new_goal_max_hinge_drift_m"
    );
    for r in &report.rows {
        println!(
            "{:<10} {:>5} {:>14.3e} {:>16.3e} {:>18.3e} {:>27.3e}",
            r.method.to_string(),
            r.basis,
            r.max_pos_err_m,
            r.max_rot_err_rad,
            r.max_hinge_drift_m,
            r.new_goal_max_hinge_drift_m
        );
    }
}

type Path3 = Vec<(f64, f64, f64)>;

/// A drift curve: legend, colour, thin (new goal) or not, and (t, mm) points.
type DriftCurve = (String, RGBColor, bool, Vec<(f64, f64)>);

fn positions(poses: &[Udq]) -> Path3 {
    poses
        .iter()
        .map(|p| {
            let t = p.translation();
            (t.x, t.y, t.z)
        })
        .collect()
}

/// Hinge drift over time, in mm, of every arm (the largest at each instant).
fn drift_series(traj: &Trajectory) -> Vec<(f64, f64)> {
    let p = Vector3::from(HINGE_POINT);
    let locals: Vec<Vector3<f64>> = traj
        .arms
        .iter()
        .map(|a| a.first().map_or(p, |s| s.conj().transform_point(&p)))
        .collect();
    traj.t
        .iter()
        .enumerate()
        .map(|(n, &t)| {
            let d = traj
                .arms
                .iter()
                .zip(&locals)
                .map(|(a, l)| (a[n].transform_point(l) - p).norm())
                .fold(0.0, f64::max);
            (t, d * 1e3)
        })
        .collect()
}

fn plot(dir: &Path, n: usize, cfg: &ScissorsConfig) -> anyhow::Result<()> {
    let demos = scissors::demonstrations()?;
    let mut runs = Vec::new();
    for method in [Method::Coupled, Method::Decoupled] {
        let skill = scissors::learn(&demos, method, n, cfg)?;
        let (reproduction, new_goal) = scissors::rollouts(&skill)?;
        runs.push((method, reproduction, new_goal));
    }
    let paths = dir.join("scissors_paths.svg");
    plot_paths(&paths, &demos, &runs, n)
        .with_context(|| format!("plotting {}", paths.display()))?;
    let drift = dir.join("scissors_drift.svg");
    plot_drift(&drift, &runs, n).with_context(|| format!("plotting {}", drift.display()))?;
    println!("wrote {} and {}", paths.display(), drift.display());
    Ok(())
}

fn method_colour(m: Method) -> RGBColor {
    match m {
        Method::Coupled => RGBColor(0, 114, 178),
        Method::Decoupled => RGBColor(213, 94, 0),
    }
}

fn plot_paths(
    path: &Path,
    demos: &[dqdmp_dmp::Demonstration; 2],
    runs: &[(Method, Trajectory, Trajectory)],
    n: usize,
) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (900, 760)).into_drawing_area();
    root.fill(&WHITE)?;
    let h = HINGE_POINT;
    let mut all: Path3 = demos.iter().flat_map(|d| positions(d.poses())).collect();
    all.push((h[0], h[1], h[2]));
    for (_, a, b) in runs {
        for arm in a.arms.iter().chain(&b.arms) {
            all.extend(positions(arm));
        }
    }
    let range = |f: fn(&(f64, f64, f64)) -> f64| {
        let lo = all.iter().map(f).fold(f64::INFINITY, f64::min);
        let hi = all.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
        let pad = 0.05 * (hi - lo).max(1e-3);
        (lo - pad)..(hi + pad)
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Scissors: end-effector paths, N = {n} (dashed: new goal 2π/3)"),
            ("sans-serif", 22),
        )
        .margin(20)
        .build_cartesian_3d(range(|p| p.0), range(|p| p.1), range(|p| p.2))?;
    chart.with_projection(|mut p| {
        p.yaw = 0.6;
        p.pitch = 0.35;
        p.scale = 0.85;
        p.into_matrix()
    });
    chart
        .configure_axes()
        .light_grid_style(BLACK.mix(0.08))
        .max_light_lines(3)
        .draw()?;
    for (i, d) in demos.iter().enumerate() {
        let s = chart.draw_series(LineSeries::new(positions(d.poses()), BLACK.stroke_width(3)))?;
        if i == 0 {
            s.label("demonstration").legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(3))
            });
        }
    }
    for (method, reproduction, new_goal) in runs {
        let c = method_colour(*method);
        for (i, arm) in reproduction.arms.iter().enumerate() {
            let s = chart.draw_series(LineSeries::new(positions(arm), c.stroke_width(1)))?;
            if i == 0 {
                s.label(method.to_string())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
            }
        }
        for arm in &new_goal.arms {
            // Dashes: every other stretch of 80 ms.
            let pts = positions(arm);
            chart.draw_series(
                pts.chunks(80)
                    .step_by(2)
                    .map(|seg| PathElement::new(seg.to_vec(), c.stroke_width(2))),
            )?;
        }
    }
    chart
        .draw_series(std::iter::once(Circle::new(
            (h[0], h[1], h[2]),
            5,
            BLACK.filled(),
        )))?
        .label("hinge point")
        .legend(|(x, y)| Circle::new((x + 10, y), 4, BLACK.filled()));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    root.present()?;
    Ok(())
}

fn plot_drift(
    path: &Path,
    runs: &[(Method, Trajectory, Trajectory)],
    n: usize,
) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (900, 500)).into_drawing_area();
    root.fill(&WHITE)?;
    let series: Vec<DriftCurve> = runs
        .iter()
        .flat_map(|(m, a, b)| {
            [
                (
                    format!("{m}, reproduction"),
                    method_colour(*m),
                    false,
                    drift_series(a),
                ),
                (
                    format!("{m}, new goal 2π/3"),
                    method_colour(*m),
                    true,
                    drift_series(b),
                ),
            ]
        })
        .collect();
    let t_max = series
        .iter()
        .flat_map(|s| s.3.last().map(|p| p.0))
        .fold(0.0, f64::max);
    let d_max = series
        .iter()
        .flat_map(|s| s.3.iter().map(|p| p.1))
        .fold(0.0, f64::max)
        .max(1e-3);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Scissors: hinge-point drift, N = {n}"),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, 0.0..d_max * 1.05)?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc("drift (mm)")
        .light_line_style(BLACK.mix(0.05))
        .draw()?;
    for (label, c, dashed, pts) in series {
        let width = if dashed { 1 } else { 3 };
        chart
            .draw_series(LineSeries::new(pts, c.stroke_width(width)))?
            .label(label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(width))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()?;
    root.present()?;
    Ok(())
}
