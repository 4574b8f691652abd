//! `dqdmp skill learn` and `dqdmp skill rollout`: offline skill tools on trajectory files.
//!
//! Rollout output: a one-arm skill writes exactly `--out`; a skill with several arms writes
//! one file per arm, named after the arm: `--out traj.csv` gives `traj_left.csv` and
//! `traj_right.csv`. Every file has the columns `t,x,y,z,qw,qx,qy,qz` (t from 0).

use anyhow::{Context, bail, ensure};
use clap::{Args, Subcommand};
use dqdmp_dmp::Demonstration;
use dqdmp_dmp::demo::QUATERNION_TOLERANCE;
use dqdmp_dmp::io::{self, Format};
use dqdmp_dmp::skill::{DEFAULT_LAMBDA, Fit, LearnConfig, Method, RolloutOptions, Skill};
use dqdmp_dq::Udq;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Debug, Subcommand)]
pub enum SkillCmd {
    /// Learn a skill from a demonstration (two files, or two bodies, for a bimanual skill).
    Learn(LearnArgs),
    /// Replay a skill open loop into CSV trajectories.
    Rollout(RolloutArgs),
}

/// Weight estimation on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FitArg {
    /// Regularised least squares (default: best reproduction of the normalised mixture).
    Ls,
    /// Locally weighted regression.
    Lwr,
}

#[derive(Debug, Args)]
pub struct LearnArgs {
    /// Demonstration file (the left arm of a bimanual skill).
    #[arg(long)]
    input: PathBuf,
    /// Second demonstration file: makes a bimanual skill (left = --input, right = this).
    #[arg(long)]
    input_right: Option<PathBuf>,
    /// File format: tum (`t x y z qx qy qz qw`), csv (`t,x,y,z,qw,qx,qy,qz`) or qtm (6D TSV).
    #[arg(long)]
    format: Format,
    /// Track (body) to use from --input; default: its first track.
    #[arg(long)]
    body: Option<String>,
    /// Track for the right arm: from --input-right if given, else a second body of --input
    /// (a QTM file with both arms).
    #[arg(long)]
    body_right: Option<String>,
    /// coupled (DQ-DMP on the screw displacement) or decoupled (position + quaternion DMPs).
    #[arg(long, default_value = "coupled")]
    method: Method,
    /// Number of basis functions N.
    #[arg(long, default_value_t = 50)]
    basis: usize,
    /// Stiffness K, all six dimensions (D = 2√K).
    #[arg(long, default_value_t = 100.0)]
    k: f64,
    /// Phase decay α_s (1/s); default ln(100)/T so that the phase ends at 0.01.
    #[arg(long)]
    alpha_s: Option<f64>,
    /// Weight estimation.
    #[arg(long, value_enum, default_value_t = FitArg::Ls)]
    fit: FitArg,
    /// Ridge factor of least squares, relative to the mean diagonal of ΦᵀΦ.
    #[arg(long, default_value_t = DEFAULT_LAMBDA)]
    lambda: f64,
    /// Where to write the skill (JSON).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, Args)]
pub struct RolloutArgs {
    /// The skill (JSON, as written by `skill learn`).
    skill: PathBuf,
    /// Temporal scaling τ (2: twice as long along the same path).
    #[arg(long, default_value_t = 1.0)]
    tau: f64,
    /// Time step (s).
    #[arg(long, default_value_t = 0.001)]
    dt: f64,
    /// New start "x y z qw qx qy qz". Once per arm in arm order, or once for a multi-arm
    /// skill to move all starts rigidly with the first arm's (moveStart).
    #[arg(long, allow_hyphen_values = true)]
    start: Vec<String>,
    /// New goal "x y z qw qx qy qz", as --start.
    #[arg(long, allow_hyphen_values = true)]
    goal: Vec<String>,
    /// Length of the rollout (s); default τ × the demonstrated duration.
    #[arg(long)]
    duration: Option<f64>,
    /// Output CSV (per arm `STEM_<arm>.csv` for several arms).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(cmd: SkillCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        SkillCmd::Learn(a) => learn(&a),
        SkillCmd::Rollout(a) => rollout(&a),
    }
}

fn demonstration(path: &Path, format: Format, body: Option<&str>) -> anyhow::Result<Demonstration> {
    let rec = io::read(path, format).with_context(|| format!("reading {}", path.display()))?;
    let track = match body {
        Some(b) => rec.track(b).with_context(|| {
            let names: Vec<&str> = rec.tracks.iter().map(|t| t.body.as_str()).collect();
            format!("{}: no body {b:?} (bodies: {names:?})", path.display())
        })?,
        None => rec
            .first_track()
            .with_context(|| format!("{}: no tracks", path.display()))?,
    };
    track_demonstration(path, track)
}

fn track_demonstration(path: &Path, track: &io::Track) -> anyhow::Result<Demonstration> {
    let gaps = track.gaps();
    if gaps > 0 {
        tracing::warn!(
            body = %track.body,
            gaps,
            "skipping untracked frames; the demonstration is learned from irregular samples"
        );
    }
    let samples = track.samples();
    Demonstration::new(samples.iter().map(|s| (s.t, s.pose)))
        .with_context(|| format!("{}: body {:?}", path.display(), track.body))
}

pub fn learn_config(a: &LearnArgs) -> LearnConfig {
    LearnConfig {
        method: a.method,
        basis: a.basis,
        alpha_s: a.alpha_s,
        fit: match a.fit {
            FitArg::Ls => Fit::LeastSquares { lambda: a.lambda },
            FitArg::Lwr => Fit::Lwr,
        },
        ..LearnConfig::default().with_k(a.k)
    }
}

fn learn(a: &LearnArgs) -> anyhow::Result<ExitCode> {
    let mut demos = vec![demonstration(&a.input, a.format, a.body.as_deref())?];
    match (&a.input_right, &a.body_right) {
        (Some(path), body) => demos.push(demonstration(path, a.format, body.as_deref())?),
        (None, Some(body)) => demos.push(demonstration(&a.input, a.format, Some(body))?),
        (None, None) => {}
    }
    tracing::info!(
        arms = demos.len(),
        samples = demos[0].len(),
        duration_s = demos[0].duration(),
        method = %a.method,
        basis = a.basis,
        "learning"
    );
    let skill = Skill::learn(&demos, &learn_config(a)).context("learning the skill")?;
    let json = serde_json::to_string_pretty(&skill)?;
    write_atomically(&a.out, json.as_bytes())?;
    for arm in &skill.arms {
        let e = arm.training_error;
        println!(
            "{}: {} N={} T={:.3}s max_pos_err={:.3e} m max_rot_err={:.3e} rad forcing_rms={:.3e}",
            arm.name,
            skill.method,
            skill.basis.len(),
            skill.duration,
            e.max_pos_err_m,
            e.max_rot_err_rad,
            e.forcing_rms
        );
    }
    println!("wrote {}", a.out.display());
    Ok(ExitCode::SUCCESS)
}

/// Writes through a temporary file and a rename, so an existing skill is never left half
/// overwritten.
fn write_atomically(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// `"x y z qw qx qy qz"` (spaces and/or commas) as a pose.
pub fn parse_pose(text: &str) -> anyhow::Result<Udq> {
    let v: Vec<f64> = text
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<f64>()
                .with_context(|| format!("pose {text:?}: bad number {s:?}"))
        })
        .collect::<anyhow::Result<_>>()?;
    ensure!(
        v.len() == 7,
        "pose {text:?}: expected 7 numbers \"x y z qw qx qy qz\", got {}",
        v.len()
    );
    Udq::try_from_pose(
        [v[3], v[4], v[5], v[6]],
        [v[0], v[1], v[2]],
        QUATERNION_TOLERANCE,
    )
    .with_context(|| format!("pose {text:?}"))
}

/// Per-arm poses from the command line: one per arm, or one that moves every arm's
/// `learned` pose rigidly with the first arm's.
fn poses_for_arms(
    texts: &[String],
    learned: &[Udq],
    what: &str,
) -> anyhow::Result<Option<Vec<Udq>>> {
    if texts.is_empty() {
        return Ok(None);
    }
    let poses: Vec<Udq> = texts
        .iter()
        .map(|t| parse_pose(t))
        .collect::<anyhow::Result<_>>()?;
    if poses.len() == learned.len() {
        return Ok(Some(poses));
    }
    if poses.len() == 1 {
        // moveStart: T = new · learned₀⁻¹ applied to every arm keeps their relative poses.
        let tf = poses[0] * learned[0].conj();
        return Ok(Some(learned.iter().map(|p| tf * *p).collect()));
    }
    bail!(
        "{} --{what} values for a skill with {} arms (give one per arm, or one to move all)",
        poses.len(),
        learned.len()
    )
}

/// The output file of `arm` (see the module docs).
pub fn arm_path(out: &Path, arm: &str, arms: usize) -> PathBuf {
    if arms == 1 {
        return out.to_path_buf();
    }
    let stem = out
        .file_stem()
        .map_or_else(|| "traj".into(), |s| s.to_string_lossy());
    let ext = out
        .extension()
        .map_or_else(|| "csv".into(), |s| s.to_string_lossy());
    out.with_file_name(format!("{stem}_{arm}.{ext}"))
}

fn rollout(a: &RolloutArgs) -> anyhow::Result<ExitCode> {
    let text = std::fs::read_to_string(&a.skill)
        .with_context(|| format!("reading {}", a.skill.display()))?;
    let skill: Skill = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a skill", a.skill.display()))?;
    skill
        .validate()
        .with_context(|| format!("{}", a.skill.display()))?;
    let starts: Vec<Udq> = skill.arms.iter().map(|x| x.start).collect();
    let goals: Vec<Udq> = skill.arms.iter().map(|x| x.goal).collect();
    let opts = RolloutOptions {
        tau: a.tau,
        dt: a.dt,
        starts: poses_for_arms(&a.start, &starts, "start")?,
        goals: poses_for_arms(&a.goal, &goals, "goal")?,
        duration: a.duration,
    };
    let traj = skill.rollout(&opts).context("rolling out")?;
    for (arm, poses) in skill.arms.iter().zip(&traj.arms) {
        let path = arm_path(&a.out, &arm.name, skill.arms.len());
        let samples: Vec<io::Sample> = traj
            .t
            .iter()
            .zip(poses)
            .map(|(&t, &pose)| io::Sample { t, pose })
            .collect();
        let mut buf = Vec::with_capacity(samples.len() * 120);
        io::write_csv(&mut buf, &samples)?;
        write_atomically(&path, &buf)?;
        println!(
            "{}: {} samples -> {}",
            arm.name,
            samples.len(),
            path.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn poses_parse_and_bad_ones_are_errors() {
        let p = parse_pose("0.1 -0.2 0.3 1 0 0 0").unwrap();
        assert!(
            (p.translation() - dqdmp_dq::nalgebra::Vector3::new(0.1, -0.2, 0.3)).norm() < 1e-15
        );
        assert!(parse_pose("0.1,0.2,0.3,0.7071068,0.7071068,0,0").is_ok());
        assert!(parse_pose("0 0 0 1 0 0").is_err());
        assert!(parse_pose("0 0 0 2 0 0 0").is_err());
        assert!(parse_pose("0 0 x 1 0 0 0").is_err());
    }

    #[test]
    fn one_pose_moves_all_arms_rigidly() {
        let a = parse_pose("0 0 0 1 0 0 0").unwrap();
        let b = parse_pose("0.2 0 0 1 0 0 0").unwrap();
        let moved = poses_for_arms(&["0 0.5 0 0 0 0 1".into()], &[a, b], "start")
            .unwrap()
            .unwrap();
        assert!(moved[0].dist_up_to_sign(&parse_pose("0 0.5 0 0 0 0 1").unwrap()) < 1e-12);
        // Relative pose kept.
        let rel = moved[0].conj() * moved[1];
        assert!(rel.dist_up_to_sign(&(a.conj() * b)) < 1e-12);
        assert!(poses_for_arms(&vec!["0 0 0 1 0 0 0".to_string(); 3], &[a, b], "start").is_err());
    }

    /// A 3 s screw motion at 200 Hz, written as CSV through the io writer.
    fn write_demo(path: &Path, offset: f64) -> Vec<io::Sample> {
        use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};
        let samples: Vec<io::Sample> = (0..=600)
            .map(|i| {
                let t = i as f64 / 200.0;
                let u = t / 3.0;
                let s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
                let pose = Udq::from_rt(
                    &UnitQuaternion::from_scaled_axis(Vector3::new(0.2, 0.0, 1.0) * s),
                    &Vector3::new(0.4 + 0.2 * s, offset, 0.3 - 0.1 * s),
                );
                io::Sample { t, pose }
            })
            .collect();
        let mut buf = Vec::new();
        io::write_csv(&mut buf, &samples).unwrap();
        std::fs::write(path, buf).unwrap();
        samples
    }

    #[test]
    fn learn_then_rollout_through_files_reproduces_both_arms() {
        let dir = std::env::temp_dir().join(format!("dqdmp-skill-cli-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (left, right) = (dir.join("left.csv"), dir.join("right.csv"));
        let demos = [write_demo(&left, 0.0), write_demo(&right, 0.25)];
        let skill_path = dir.join("skill.json");
        let args = LearnArgs {
            input: left,
            input_right: Some(right),
            format: Format::Csv,
            body: None,
            body_right: None,
            method: Method::Coupled,
            basis: 40,
            k: 100.0,
            alpha_s: None,
            fit: FitArg::Ls,
            lambda: DEFAULT_LAMBDA,
            out: skill_path.clone(),
        };
        learn(&args).unwrap();
        let out = dir.join("traj.csv");
        rollout(&RolloutArgs {
            skill: skill_path,
            tau: 1.0,
            dt: 0.005,
            start: vec![],
            goal: vec![],
            duration: None,
            out: out.clone(),
        })
        .unwrap();
        for (arm, demo) in ["left", "right"].iter().zip(&demos) {
            let rec = io::read(&arm_path(&out, arm, 2), Format::Csv).unwrap();
            let got = rec.first_track().unwrap().samples();
            assert_eq!(got.len(), demo.len());
            for (g, d) in got.iter().zip(demo) {
                assert!((g.t - d.t).abs() < 1e-9);
                let (p, r) = dqdmp_dmp::skill::pose_error(&g.pose, &d.pose);
                assert!(p < 1e-3 && r < 1e-3, "{arm} at t={}: {p} m {r} rad", g.t);
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn arm_file_names() {
        let out = Path::new("/tmp/x/traj.csv");
        assert_eq!(arm_path(out, "arm", 1), out);
        assert_eq!(arm_path(out, "left", 2), Path::new("/tmp/x/traj_left.csv"));
        assert_eq!(
            arm_path(out, "right", 2),
            Path::new("/tmp/x/traj_right.csv")
        );
    }
}
