//! `dqdmp experiment filter`: the paper's online-filter experiment (Fig. 5-6) on a recording.

use anyhow::{Context, Result, bail};
use clap::Args;
use dqdmp_dmp::filter::experiment::{self, Experiment, ExperimentConfig, Stage, TracePoint};
use dqdmp_dmp::filter::{FilterConfig, Method, TwistLimit};
use dqdmp_dmp::io;
use dqdmp_dq::nalgebra::Quaternion;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Down-sample a recording, feed it to the coupled and decoupled filters at 1 kHz, and report
/// speed, smoothness and tracking error of interpolation alone and interpolation + DMP.
#[derive(Debug, Args)]
pub struct FilterArgs {
    /// Trajectory file.
    #[arg(long)]
    pub input: PathBuf,
    /// File format: tum, csv or qtm.
    #[arg(long)]
    pub format: io::Format,
    /// Rate the recording is down-sampled to, Hz (the paper: 2).
    #[arg(long, default_value_t = 2.0)]
    pub rate: f64,
    /// Linear speed limit, m/s.
    #[arg(long = "v-max", default_value_t = 0.5)]
    pub v_max: f64,
    /// Angular speed limit, rad/s.
    #[arg(long = "w-max", default_value_t = 0.5)]
    pub w_max: f64,
    /// DMP stiffness K (critically damped).
    #[arg(long, default_value_t = 50.0)]
    pub k: f64,
    /// Rigid body to use (QTM files with several); default: the first.
    #[arg(long)]
    pub body: Option<String>,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write the plots of Fig. 6 (speed.svg, position.svg, orientation.svg) into this folder.
    #[arg(long)]
    pub svg: Option<PathBuf>,
}

/// Runs the experiment and prints the report.
pub fn run(args: FilterArgs) -> Result<ExitCode> {
    let rec = io::read(&args.input, args.format)
        .with_context(|| format!("reading {}", args.input.display()))?;
    let track = match &args.body {
        Some(b) => rec
            .track(b)
            .with_context(|| format!("no body {b:?} in {}", args.input.display()))?,
        None => rec.first_track().context("the file has no track")?,
    };
    let samples = track.samples();
    if track.gaps() > 0 {
        tracing::warn!(gaps = track.gaps(), "untracked frames skipped");
    }
    if let Some(native) = rec.rate_hz().filter(|r| args.rate > r * 1.01) {
        tracing::warn!(
            rate_hz = args.rate,
            recording_hz = native,
            "--rate is above the recording's rate: every sample is used"
        );
    }
    if samples.len() < 2 {
        bail!("{} has fewer than two tracked poses", args.input.display());
    }
    let cfg = ExperimentConfig {
        rate_hz: args.rate,
        filter: FilterConfig {
            limit: TwistLimit::norm(args.w_max, args.v_max),
            stiffness: args.k,
            ..FilterConfig::default()
        },
        trace_every: if args.svg.is_some() { 20 } else { 0 },
        ..ExperimentConfig::default()
    };
    tracing::info!(
        input = %args.input.display(),
        poses = samples.len(),
        rate_hz = args.rate,
        "running the filter experiment"
    );
    let e = experiment::run(&samples, &cfg).context("filter experiment")?;
    for r in &e.runs {
        tracing::info!(
            method = r.method.as_str(),
            steps = r.steps,
            max_ratio_sclerp = r.max_ratio_sclerp,
            max_ratio_filtered = r.max_ratio_filtered,
            projections = r.stats.projections,
            "limit check (ratio 1 = at the limit, finite differences included)"
        );
    }
    if let Some(dir) = &args.svg {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let t0 = samples[0].t;
        let original: Vec<io::Sample> = samples
            .iter()
            .map(|s| io::Sample {
                t: s.t - t0,
                pose: s.pose,
            })
            .collect();
        plot_speed(&dir.join("speed.svg"), &e)?;
        plot_components(&dir.join("position.svg"), &e, &original, Part::Position)?;
        plot_components(
            &dir.join("orientation.svg"),
            &e,
            &original,
            Part::Orientation,
        )?;
        tracing::info!(dir = %dir.display(), "wrote speed.svg, position.svg, orientation.svg");
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&e.report)?);
    } else {
        print_table(&e);
    }
    Ok(ExitCode::SUCCESS)
}

fn print_table(e: &Experiment) {
    let r = &e.report;
    println!(
        "limits: v_max {} m/s, w_max {} rad/s; {} samples",
        r.v_max,
        r.w_max,
        r.rows.first().map_or(0, |x| x.samples)
    );
    println!(
        "{:<10} {:<9} {:>10} {:>10} {:>12} {:>12} {:>10} {:>10} {:>9}",
        "method",
        "stage",
        "max|v|",
        "max|w|",
        "max dv/step",
        "max dw/step",
        "rms pos",
        "rms rot",
        "rejected"
    );
    for x in &r.rows {
        let stage = match x.stage {
            Stage::Sclerp => "sclerp",
            Stage::Filtered => "filtered",
        };
        println!(
            "{:<10} {:<9} {:>10.4} {:>10.4} {:>12.3e} {:>12.3e} {:>10.4} {:>10.4} {:>9}",
            x.method.as_str(),
            stage,
            x.max_lin_speed,
            x.max_ang_speed,
            x.max_lin_dv_per_step,
            x.max_ang_dv_per_step,
            x.rms_pos_err_m,
            x.rms_rot_err_rad,
            x.samples_rejected
        );
    }
}

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plot: {e:?}")
}

fn run_of(e: &Experiment, m: Method) -> Result<&[TracePoint]> {
    e.runs
        .iter()
        .find(|r| r.method == m)
        .map(|r| r.trace.as_slice())
        .context("missing run")
}

/// Fig. 6 top left: speed magnitudes of interpolation and filter against the limit.
fn plot_speed(path: &Path, e: &Experiment) -> Result<()> {
    let root = SVGBackend::new(path, (1100, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let panels = root.split_evenly((2, 1));
    let top = e.report.v_max.max(e.report.w_max) * 1.15;
    for (area, m) in panels.iter().zip([Method::Coupled, Method::Decoupled]) {
        let tr = run_of(e, m)?;
        let t_end = tr.last().map_or(1.0, |p| p.t);
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!("{} — angular (solid) and linear (dashed) speed", m.as_str()),
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..t_end, 0.0..top)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc("rad/s, m/s")
            .draw()
            .map_err(plot_err)?;
        let series = [("interpolation", BLUE, true), ("filtered", RED, false)];
        for (name, color, is_ref) in series {
            let pick = |p: &TracePoint| if is_ref { p.reference_speed } else { p.speed };
            chart
                .draw_series(LineSeries::new(tr.iter().map(|p| (p.t, pick(p).1)), color))
                .map_err(plot_err)?
                .label(format!("{name} |ω|"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
            chart
                .draw_series(DashedLineSeries::new(
                    tr.iter().map(|p| (p.t, pick(p).0)),
                    6,
                    4,
                    color.stroke_width(1),
                ))
                .map_err(plot_err)?
                .label(format!("{name} |v| (dashed)"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 8, y)], color));
        }
        for lim in [e.report.v_max, e.report.w_max] {
            chart
                .draw_series(DashedLineSeries::new(
                    [(0.0, lim), (t_end, lim)],
                    3,
                    3,
                    RED.stroke_width(3),
                ))
                .map_err(plot_err)?;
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

#[derive(Clone, Copy, PartialEq)]
enum Part {
    Position,
    Orientation,
}

/// The components of a pose: x, y, z or qw, qx, qy, qz, with the quaternion's sign kept
/// continuous along a series (q and −q are the same rotation; plots should not jump).
fn components(
    part: Part,
    poses: impl Iterator<Item = (f64, dqdmp_dq::Udq)>,
) -> Vec<(f64, [f64; 4])> {
    let mut prev: Option<Quaternion<f64>> = None;
    poses
        .map(|(t, x)| match part {
            Part::Position => {
                let p = x.translation();
                (t, [p.x, p.y, p.z, 0.0])
            }
            Part::Orientation => {
                let mut q = *x.real();
                if prev.is_some_and(|p| p.dot(&q) < 0.0) {
                    q = -q;
                }
                prev = Some(q);
                (t, [q.w, q.i, q.j, q.k])
            }
        })
        .collect()
}

/// Fig. 6: position or quaternion components of original, sampled, interpolated and filtered.
fn plot_components(path: &Path, e: &Experiment, original: &[io::Sample], part: Part) -> Result<()> {
    let (n, names, unit): (usize, [&str; 4], &str) = match part {
        Part::Position => (3, ["x", "y", "z", ""], "m"),
        Part::Orientation => (4, ["qw", "qx", "qy", "qz"], ""),
    };
    let orig = components(part, original.iter().map(|s| (s.t, s.pose)));
    let sampled = components(part, e.sampled.iter().map(|s| (s.t, s.pose)));
    let coupled = run_of(e, Method::Coupled)?;
    let decoupled = run_of(e, Method::Decoupled)?;
    let series = [
        (
            "coupled ScLERP",
            components(part, coupled.iter().map(|p| (p.t, p.reference))),
            BLUE,
            false,
        ),
        (
            "coupled filtered",
            components(part, coupled.iter().map(|p| (p.t, p.pose))),
            RED,
            false,
        ),
        (
            "decoupled interp. (dashed)",
            components(part, decoupled.iter().map(|p| (p.t, p.reference))),
            BLUE,
            true,
        ),
        (
            "decoupled filtered (dashed)",
            components(part, decoupled.iter().map(|p| (p.t, p.pose))),
            RED,
            true,
        ),
    ];
    let t_end = coupled.last().map_or(1.0, |p| p.t);
    let root = SVGBackend::new(path, (1100, 260 * n as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let panels = root.split_evenly((n, 1));
    for (c, area) in panels.iter().enumerate() {
        let all = orig.iter().chain(series.iter().flat_map(|s| s.1.iter()));
        let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.1[c]), hi.max(p.1[c]))
        });
        let pad = ((hi - lo) * 0.08).max(1e-3);
        let mut chart = ChartBuilder::on(area)
            .caption(names[c], ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..t_end, (lo - pad)..(hi + pad))
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc(unit)
            .draw()
            .map_err(plot_err)?;
        chart
            .draw_series(DashedLineSeries::new(
                orig.iter().map(|p| (p.0, p.1[c])),
                2,
                2,
                BLACK.stroke_width(1),
            ))
            .map_err(plot_err)?
            .label("original")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
        chart
            .draw_series(
                sampled
                    .iter()
                    .map(|p| Circle::new((p.0, p.1[c]), 3, BLACK.filled())),
            )
            .map_err(plot_err)?
            .label("sampled")
            .legend(|(x, y)| Circle::new((x + 10, y), 3, BLACK.filled()));
        for (name, pts, color, dashed) in &series {
            let color = *color;
            let it = pts.iter().map(|p| (p.0, p.1[c]));
            let drawn = if *dashed {
                chart.draw_series(DashedLineSeries::new(it, 5, 3, color.stroke_width(1)))
            } else {
                chart.draw_series(LineSeries::new(it, color.stroke_width(1)))
            };
            drawn
                .map_err(plot_err)?
                .label(*name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        }
        if c == 0 {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(plot_err)?;
        }
    }
    root.present().map_err(plot_err)?;
    Ok(())
}
