//! `dqdmp demo`: the paper's *foam in the box* bimanual scenario, end to end, on an embedded
//! system (arm, filter and skills services in this process, over one Zenoh session).
//!
//! 1. A synthetic bimanual demonstration (both ends of a foam strip bent into a U and lowered
//!    into a box) with mocap-like noise is published as mocap poses at 50 Hz; the filter
//!    service turns them into 1 kHz twist-limited set-points; the skills service records them.
//! 2. The recording is learned as one coupled DQ-DMP for both arms (K = 25, α_s = 0.1).
//! 3. The skill is executed on the simulated dual Panda from a new start that keeps the
//!    relative pose between the arms (moveStart), τ chosen to pass the arm limits: streamed
//!    in real time at 1 kHz over Zenoh to the arm service (its jitter buffer runs each command
//!    on its own control tick), or with `--sim-arms` to an in-process arm paced at 1 kHz.
//! 4. A summary is printed; `report.json` and SVG plots are written to `--out`.

use crate::cmd::up::Embedded;
use crate::progress::Progress;
use anyhow::{Context, bail};
use clap::Args;
use dqdmp_dmp::skill::{RolloutOptions, Skill, pose_error};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};
use dqdmp_msgs::{
    ExecuteRequest, ExecutionState, LearnMethod, LearnRequest, PoseSample, Start, Tau,
};
use dqdmp_runtime::{CommonArgs, Node};
use dqdmp_skills::plot::{Line, Panel};
use dqdmp_skills::store::{Store, StoreError};
use dqdmp_skills::synthetic::Foam;
use dqdmp_skills_api::api::{RecordingSource, StartRecording};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// Flags of `dqdmp demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Where report.json and the plots go.
    #[arg(long, default_value = "dqdmp-demo")]
    pub out: PathBuf,
    /// Basis functions of the skill.
    #[arg(long, default_value_t = 50)]
    pub basis: u32,
    /// Mocap position noise (standard deviation per axis), m.
    #[arg(long, default_value_t = 2e-4)]
    pub noise_m: f64,
    /// Mocap rotation noise (standard deviation per axis), rad.
    #[arg(long, default_value_t = 1e-3)]
    pub noise_rad: f64,
    /// Drive an in-process simulated dual arm, one control step per command (still paced at
    /// 1 kHz wall clock), instead of streaming to the arm service over Zenoh.
    #[arg(long)]
    pub sim_arms: bool,
    /// Zenoh and config flags.
    #[command(flatten)]
    pub common: CommonArgs,
}

const MOCAP_RATE_HZ: f64 = 50.0;
const BODIES: [(&str, &str); 2] = [("left", "foam_left"), ("right", "foam_right")];

/// Runs the demo; exit status 0 only when every expectation holds.
pub fn run(mut args: DemoArgs) -> anyhow::Result<ExitCode> {
    // Everything runs in this process: no Zenoh endpoint unless asked for.
    args.common.isolated_by_default = true;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(demo(args))
}

async fn demo(args: DemoArgs) -> anyhow::Result<ExitCode> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let data_dir = args.out.join("dqdmp-data");
    let node = Node::open_with_signals(&args.common)
        .await
        .context("opening the Zenoh session")?;
    let mut filter = dqdmp_filter::FilterServiceConfig {
        arms: BODIES
            .iter()
            .map(|(arm, body)| {
                (
                    (*arm).to_owned(),
                    dqdmp_filter::ArmInput {
                        body: (*body).to_owned(),
                    },
                )
            })
            .collect(),
        ..dqdmp_filter::FilterServiceConfig::default()
    };
    filter.params.sample_rate_hz = Some(MOCAP_RATE_HZ);
    let sys = Embedded::start(node, data_dir, Some(filter), args.sim_arms.then_some(true)).await?;
    let result = scenario(&sys, &args).await;
    let data_dir = sys.data_dir.clone();
    sys.stop().await?;
    let ran = result?;
    // The stored skill and recording are read back once the skills service has let go of
    // its store.
    let store = open_store(&data_dir).await?;
    let plot = args.out.join("relative_pose.svg");
    std::fs::write(&plot, relative_plot(&store, &ran)?)
        .with_context(|| format!("writing {}", plot.display()))?;
    println!("   report: {}", args.out.join("report.json").display());
    println!(
        "   plots:  {}, {}",
        args.out.join("skill.svg").display(),
        plot.display()
    );
    println!(
        "   open the dashboard on this data: dqdmp up --data-dir {}   then http://{}/",
        data_dir.display(),
        dqdmp_gateway::DEFAULT_HTTP_ADDR
    );
    if !ran.passed {
        bail!("the demo did not meet its expectations: {}", ran.message);
    }
    Ok(ExitCode::SUCCESS)
}

/// What the scenario leaves for the plot of the relative pose.
#[derive(Debug)]
struct Ran {
    skill: String,
    version: u32,
    demonstration: String,
    transform: Udq,
    passed: bool,
    message: String,
}

/// The store under `data_dir`, once the stopped skills service has released it (a query
/// finishing on another thread may hold it a moment longer).
async fn open_store(data_dir: &std::path::Path) -> anyhow::Result<Store> {
    let t0 = std::time::Instant::now();
    loop {
        match Store::open(data_dir) {
            Err(StoreError::Locked { .. }) if t0.elapsed() < Duration::from_secs(10) => {
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            r => return r.context("reading the demo's store"),
        }
    }
}

async fn scenario(sys: &Embedded, args: &DemoArgs) -> anyhow::Result<Ran> {
    let api = sys.api();
    sys.wait_for_arms(Duration::from_secs(10)).await?;
    let arms = api.arms().await?;
    let pose_of = |name: &str| {
        arms.iter()
            .find(|a| a.arm == name)
            .and_then(|a| a.state.as_ref().map(|s| s.pose))
            .context("arm state")
    };
    let (l0, r0) = (pose_of("left")?, pose_of("right")?);
    // The demonstration is made in front of the arms, a little inside their ready poses.
    let mid = 0.5 * (l0.translation() + r0.translation());
    let foam = Foam {
        centre: mid + Vector3::new(0.05, 0.0, -0.05),
        width: 0.6,
        ..Foam::default()
    };
    let (left, right) = foam.sample(MOCAP_RATE_HZ, args.noise_m, args.noise_rad, 2022);
    println!(
        "1/4 demonstrating: foam in the box, {} s, {} mocap frames per hand at {MOCAP_RATE_HZ} Hz (noise {:.1} mm, {:.2} deg)",
        foam.duration,
        left.len(),
        args.noise_m * 1e3,
        args.noise_rad.to_degrees()
    );
    let rec = api
        .start_recording(StartRecording {
            name: "foam-in-the-box".into(),
            arms: Some(vec!["left".into(), "right".into()]),
            bodies: None,
            source: RecordingSource::Setpoint,
            decimate: Some(10),
        })
        .await?;
    let mut bar = Progress::new("demonstrating", None);
    publish_mocap(sys, &left, &right, &mut bar).await?;
    bar.finish();
    // Let the filter finish the last segment and settle.
    tokio::time::sleep(Duration::from_millis(600)).await;
    let demo = api.stop_recording(&rec.id).await?;
    println!(
        "   recorded {} through mocap -> filter (1 kHz set-points, kept every 10th): {} samples per arm",
        demo.id,
        demo.arms.first().map_or(0, |a| a.samples)
    );
    let skill = api
        .learn(
            "foam-in-the-box",
            LearnRequest {
                demonstration: demo.id.clone(),
                method: LearnMethod::Coupled,
                basis: Some(args.basis),
                k: Some(25.0),
                alpha_s: Some(0.1),
            },
        )
        .await?;
    println!(
        "2/4 learned {} v{}: coupled DQ-DMP, N = {}, K = 25, alpha_s = 0.1, both arms on one phase",
        skill.name, skill.version, skill.basis
    );
    for e in &skill.training_errors {
        println!(
            "   training error {:>5}: {:.3} mm max, {:.3} mm rms, {:.4} rad max",
            e.arm,
            e.position_max_m * 1e3,
            e.position_rms_m * 1e3,
            e.rotation_max_rad
        );
    }
    // The new start: the whole task 8 cm to the side and turned 10 degrees about the vertical
    // through the foam's centre (moveStart keeps the relative pose between the hands).
    let centre = foam.centre;
    let turn = Udq::from_rt(
        &UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 10f64.to_radians()),
        &Vector3::zeros(),
    );
    let transform = Udq::from_translation(&(centre + Vector3::new(0.0, 0.08, 0.0)))
        * turn
        * Udq::from_translation(&(-centre));
    let st = api
        .execute(
            &skill.name,
            ExecuteRequest {
                version: None,
                tau: Tau::Auto,
                start: Start::Transform(transform),
                goals: Vec::new(),
                feedback: Default::default(),
            },
        )
        .await?;
    println!(
        "3/4 executing {} on the simulated dual Panda from a moved start (tau auto), {}",
        st.id,
        if args.sim_arms {
            "in process at 1 kHz"
        } else {
            "streamed at 1 kHz over Zenoh to the arm service"
        }
    );
    let mut bar = Progress::new("executing", Some(0.2));
    let status = loop {
        let s = api.execution(&st.id).await?;
        bar.set(s.progress);
        if s.state.is_final() {
            break s;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    bar.finish();
    let report: serde_json::Value = status
        .report_json
        .as_deref()
        .map(serde_json::from_str)
        .transpose()?
        .unwrap_or(serde_json::Value::Null);
    let rel = &report["relative_pose"];
    let f = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
    let rel_m = f(&rel["max_position_error_m"]);
    let rel_rad = f(&rel["max_rotation_error_rad"]);
    let track = ["left", "right"]
        .iter()
        .map(|a| f(&report["arms"][a]["tracking_error_max_m"]))
        .fold(0.0, f64::max);
    let ok = status.state == ExecutionState::Succeeded
        && rel_m <= 1e-3
        && rel_rad <= 0.01
        && track < 1e-3;
    println!(
        "4/4 {}: tau = {}, {:.2} s; relative pose vs demonstration {:.3} mm / {:.4} rad max (limit 1 mm / 0.01 rad); tracking {:.2} µm max",
        status.state.as_str(),
        f(&report["tau"]),
        f(&report["duration_s"]),
        rel_m * 1e3,
        rel_rad,
        track * 1e6
    );
    if status.state != ExecutionState::Succeeded {
        println!("   {}", status.message);
    }
    let planned = f(&report["planned_duration_s"]);
    println!(
        "   real time: {:.3} s for {:.3} s planned; sender {:.0} ms ahead, {:.1} ms late at worst",
        f(&report["duration_s"]),
        planned,
        f(&report["lead_ms"]),
        f(&report["max_tick_lateness_ms"])
    );
    for a in ["left", "right"] {
        let st = &report["arms"][a]["stream"];
        if st.is_object() {
            println!(
                "   {a:>5} arm saw: {} commands, max gap {:.1} ms, min margin {:.1} ms, {} late, {} bridged (longest {}), success rate >= {:.2}",
                st["received"],
                f(&st["max_arrival_gap_ms"]),
                f(&st["min_margin_ms"]),
                st["late"],
                st["bridged_ticks"],
                st["max_bridged_run"],
                f(&st["min_success_rate"])
            );
        }
    }
    // Files: the report and the skill's plot (the relative pose is plotted from the store).
    let full = serde_json::json!({
        "demonstration": demo,
        "skill": {
            "name": skill.name, "version": skill.version, "basis": skill.basis, "k": skill.k,
            "alpha_s": skill.alpha_s, "duration_s": skill.duration_s,
            "training_errors": skill.training_errors.iter().map(|e| serde_json::json!({
                "arm": e.arm, "position_rms_m": e.position_rms_m, "position_max_m": e.position_max_m,
                "rotation_rms_rad": e.rotation_rms_rad, "rotation_max_rad": e.rotation_max_rad})).collect::<Vec<_>>(),
        },
        "execution": {"id": status.id, "state": status.state.as_str(), "message": status.message, "report": report},
        "expectations": {"relative_pose_max_m": 1e-3, "relative_pose_max_rad": 0.01, "tracking_max_m": 1e-3, "passed": ok},
    });
    let rp = args.out.join("report.json");
    std::fs::write(&rp, serde_json::to_string_pretty(&full)?)
        .with_context(|| format!("writing {}", rp.display()))?;
    let svg = api.skill_plot(&skill.name, Some(skill.version)).await?;
    std::fs::write(args.out.join("skill.svg"), svg)?;
    let pass = |b: bool| if b { "ok" } else { "FAILED" }.to_owned();
    let mut rows = vec![
        vec![
            "relative pose, position (max)".into(),
            format!("{:.3} mm", rel_m * 1e3),
            "1 mm".into(),
            pass(rel_m <= 1e-3),
        ],
        vec![
            "relative pose, rotation (max)".into(),
            format!("{rel_rad:.4} rad"),
            "0.01 rad".into(),
            pass(rel_rad <= 0.01),
        ],
        vec![
            "tracking, both arms (max)".into(),
            format!("{:.2} µm", track * 1e6),
            "1 mm".into(),
            pass(track < 1e-3),
        ],
    ];
    for e in &skill.training_errors {
        rows.push(vec![
            format!("training error, {} (max)", e.arm),
            format!("{:.3} mm", e.position_max_m * 1e3),
            String::new(),
            String::new(),
        ]);
    }
    rows.push(vec![
        "tau, real / planned time".into(),
        format!(
            "{}, {:.2} / {planned:.2} s",
            f(&report["tau"]),
            f(&report["duration_s"])
        ),
        String::new(),
        String::new(),
    ]);
    println!(
        "\n{}\n",
        crate::progress::table(&["summary", "value", "limit", ""], &rows)
    );
    Ok(Ran {
        skill: skill.name,
        version: skill.version,
        demonstration: demo.id,
        transform,
        passed: ok,
        message: status.message,
    })
}

/// Publishes the two hands' poses as mocap samples, paced at their own rate.
async fn publish_mocap(
    sys: &Embedded,
    left: &[dqdmp_dmp::io::Sample],
    right: &[dqdmp_dmp::io::Sample],
    bar: &mut Progress,
) -> anyhow::Result<()> {
    let mut pubs = BTreeMap::new();
    for (_, body) in BODIES {
        let p = sys
            .node
            .session
            .declare_publisher(sys.node.keys.mocap_pose(body)?)
            .encoding(dqdmp_msgs::encoding::<PoseSample>())
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        pubs.insert(body, p);
    }
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / MOCAP_RATE_HZ));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    for (k, (l, r)) in left.iter().zip(right).enumerate() {
        tick.tick().await;
        bar.set(k as f64 / left.len().max(1) as f64);
        for ((_, body), s) in BODIES.iter().zip([l, r]) {
            let sample = PoseSample {
                sequence: k as u64,
                source_time: s.t,
                publish_time_ns: dqdmp_msgs::unix_ns(),
                frame: "world".into(),
                pose: Some(s.pose),
                residual: Some(2e-4),
            };
            let bytes = dqdmp_msgs::encode(&sample)?;
            pubs[body]
                .put(bytes)
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?;
        }
    }
    Ok(())
}

/// Distance between the hands and their relative angle: demonstration, learned rollout, and
/// the rollout moved by the demo's transform (identical by construction of moveStart).
fn relative_plot(store: &Store, ran: &Ran) -> anyhow::Result<String> {
    let stored = store
        .skill(&ran.skill, Some(ran.version))?
        .context("the learned skill is stored")?;
    let skill: Skill = serde_json::from_str(&stored.skill_json)?;
    let demo = store
        .demonstration(&ran.demonstration)?
        .context("the recorded demonstration is stored")?;
    let transform = &ran.transform;
    let traj = skill.rollout(&RolloutOptions::default())?;
    let rel = |a: &Udq, b: &Udq| a.conj() * *b;
    let mut dist = Vec::new();
    let mut ang = Vec::new();
    if let [(_, l), (_, r)] = demo.arms.as_slice() {
        let t0 = l.first().map_or(0.0, |s| s.t);
        let pts: Vec<(f64, Udq)> = l
            .iter()
            .zip(r)
            .map(|(a, b)| (a.t - t0, rel(&a.pose, &b.pose)))
            .collect();
        dist.push(Line {
            label: "demonstration".into(),
            points: pts
                .iter()
                .map(|(t, x)| (*t, x.translation().norm()))
                .collect(),
            color: 0,
            dashed: true,
        });
        ang.push(Line {
            label: "demonstration".into(),
            points: pts
                .iter()
                .map(|(t, x)| (*t, pose_error(x, &Udq::identity()).1))
                .collect(),
            color: 0,
            dashed: true,
        });
    }
    for (label, tf, color) in [
        ("learned", Udq::identity(), 1),
        ("executed plan (moved start)", *transform, 2),
    ] {
        let pts: Vec<(f64, Udq)> = traj
            .t
            .iter()
            .zip(traj.arms[0].iter().zip(&traj.arms[1]))
            .map(|(t, (a, b))| (*t, rel(&(tf * *a), &(tf * *b))))
            .collect();
        dist.push(Line {
            label: label.into(),
            points: pts
                .iter()
                .map(|(t, x)| (*t, x.translation().norm()))
                .collect(),
            color,
            dashed: false,
        });
        ang.push(Line {
            label: label.into(),
            points: pts
                .iter()
                .map(|(t, x)| (*t, pose_error(x, &Udq::identity()).1))
                .collect(),
            color,
            dashed: false,
        });
    }
    Ok(dqdmp_skills::plot::panels(
        "foam in the box: relative pose between the hands",
        "t [s] (tau = 1)",
        &[
            Panel {
                title: "distance between the hands".into(),
                y_label: "m".into(),
                lines: dist,
            },
            Panel {
                title: "relative rotation angle".into(),
                y_label: "rad".into(),
                lines: ang,
            },
        ],
        2,
    )?)
}
