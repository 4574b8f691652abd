//! End to end: the real `dqdmp mocap` and `dqdmp filter` binaries as separate processes on
//! loopback, a Zenoh session of this test watching, and (when `DQDMP_PYTHON` names a Python
//! with `eclipse-zenoh`) the Python example subscriber decoding the poses. Guards the process
//! boundary: flags, config layering, wire format across processes, SIGTERM shutdown.
//!
//! Run: `cargo test -p dqdmp --test pipeline_e2e`. CI sets `DQDMP_PYTHON` and
//! `DQDMP_REQUIRE_PYTHON=1`, so the Python part cannot be skipped there.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use dqdmp_msgs::{Keys, PoseSample, SetPoint, decode_sample};
use dqdmp_runtime::CancellationToken;
use dqdmp_runtime::{ConfigFile, Node, free_local_port, loopback_settings};
use std::io::Write;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

mod common;
use common::{root, spawn, terminate};
use dqdmp_testkit::until;

#[test]
fn mocap_and_filter_processes_stream_to_rust_and_python_clients() {
    let (pm, pf) = (free_local_port().unwrap(), free_local_port().unwrap());
    let ns = format!("e2e{}", std::process::id());
    let tum = root().join("shared/dmp/tests/data/freiburg1_xyz-groundtruth.txt");
    let (lm, lf, cm) = (
        format!("tcp/127.0.0.1:{pm}"),
        format!("tcp/127.0.0.1:{pf}"),
        format!("tcp/127.0.0.1:{pm}"),
    );
    let filter = spawn(&[
        "filter",
        "--namespace",
        &ns,
        "--listen",
        &lf,
        "--connect",
        &cm,
    ]);
    let mocap = spawn(&[
        "mocap",
        "--namespace",
        &ns,
        "--listen",
        &lm,
        "--file",
        tum.to_str().unwrap(),
        "--body",
        "right",
    ]);

    let rt = tokio::runtime::Runtime::new().unwrap();
    let (poses, sps) = rt.block_on(async {
        let node = tokio::time::timeout(
            Duration::from_secs(10),
            Node::open_settings(
                loopback_settings(0, &[pm, pf], &ns),
                ConfigFile::default(),
                CancellationToken::new(),
            ),
        )
        .await
        .unwrap()
        .unwrap();
        let keys = Keys::new(&ns).unwrap();
        let poses = Arc::new(Mutex::new(Vec::<PoseSample>::new()));
        let sps = Arc::new(Mutex::new(Vec::<SetPoint>::new()));
        let (p2, s2) = (poses.clone(), sps.clone());
        let _a = node
            .session
            .declare_subscriber(keys.mocap_pose("right").unwrap())
            .callback(move |s| {
                if let Ok(v) = decode_sample::<PoseSample>(&s) {
                    p2.lock().unwrap().push(v);
                }
            })
            .await
            .unwrap();
        let _b = node
            .session
            .declare_subscriber(keys.teleop_setpoint("right").unwrap())
            .callback(move |s| {
                if let Ok(v) = decode_sample::<SetPoint>(&s) {
                    s2.lock().unwrap().push(v);
                }
            })
            .await
            .unwrap();
        // Once the stream runs, record 150 poses (1.5 s of the recording) and what the filter
        // made of them, however long that takes on this machine.
        until("the stream", || {
            (sps.lock().unwrap().len() >= 100).then_some(())
        })
        .await;
        sps.lock().unwrap().clear();
        poses.lock().unwrap().clear();
        until("150 poses and 1500 set-points", || {
            (poses.lock().unwrap().len() >= 150 && sps.lock().unwrap().len() >= 1500).then_some(())
        })
        .await;
        let out = (
            std::mem::take(&mut *poses.lock().unwrap()),
            std::mem::take(&mut *sps.lock().unwrap()),
        );
        tokio::time::timeout(Duration::from_secs(10), node.close())
            .await
            .unwrap()
            .unwrap();
        out
    });

    for w in poses.windows(2) {
        assert_eq!(w[1].sequence, w[0].sequence + 1, "a pose was lost");
    }
    for w in sps.windows(2) {
        assert_eq!(w[1].sequence, w[0].sequence + 1, "a set-point was lost");
    }
    let limit = dqdmp_dmp::filter::TwistLimit::default();
    for s in &sps {
        assert!(limit.ratio(&s.velocity_twist()) <= 1.0 + 1e-9);
    }
    // The set-point follows the recording: a critically damped follower (K = 50) lags a ramp
    // of speed v by 2 v / √K (closed form), at most 0.17 m at the recording's 0.6 m/s peak.
    // Checked on the last set-point made of a pose this client also received (the very last
    // ones may come from a pose still on its way here).
    let (sp, p) = sps
        .iter()
        .rev()
        .find_map(|sp| {
            let src = sp.source?.sequence;
            poses.iter().find(|p| p.sequence == src).map(|p| (sp, p))
        })
        .expect("a set-point made of a received pose");
    let d = (p.pose.unwrap().translation() - sp.pose.translation()).norm();
    assert!(
        d < 2.0 * 0.61 / 50f64.sqrt() + 0.01,
        "set-point {} is {d} m from its input {}",
        sp.sequence,
        p.sequence
    );

    match std::env::var("DQDMP_PYTHON") {
        Ok(py) => {
            let out = Command::new(py)
                .arg(root().join("examples/python/subscribe_poses.py"))
                .args([
                    "--connect",
                    &lm,
                    "--namespace",
                    &ns,
                    "--count",
                    "20",
                    "--timeout",
                    "20",
                ])
                .output()
                .expect("run the Python example");
            let stdout = String::from_utf8_lossy(&out.stdout);
            assert!(
                out.status.success(),
                "python example failed: {}\n{stdout}",
                String::from_utf8_lossy(&out.stderr)
            );
            let lines: Vec<serde_json::Value> = stdout
                .lines()
                .map(|l| serde_json::from_str(l).unwrap())
                .collect();
            assert_eq!(lines.len(), 20);
            // Python's decoding agrees with the file: translations inside the recording's range.
            for l in &lines {
                assert_eq!(l["body"], "right");
                assert_eq!(l["frame"], "world");
                let t: Vec<f64> = serde_json::from_value(l["translation"].clone()).unwrap();
                assert!(
                    t[0] > 1.0 && t[0] < 1.6 && t[2] > 1.3 && t[2] < 1.9,
                    "{t:?}"
                );
            }
        }
        Err(_) => {
            assert!(
                std::env::var("DQDMP_REQUIRE_PYTHON").is_err(),
                "DQDMP_REQUIRE_PYTHON is set but DQDMP_PYTHON is not"
            );
            // Straight to stderr, past the test harness's capture: a skip shows in every run.
            let _ = writeln!(
                std::io::stderr(),
                "skipped: the Python example subscriber (examples/python/subscribe_poses.py), because DQDMP_PYTHON does not name a Python with eclipse-zenoh"
            );
        }
    }

    assert!(
        terminate(mocap, Duration::from_secs(10)),
        "mocap exits 0 on SIGTERM"
    );
    assert!(
        terminate(filter, Duration::from_secs(10)),
        "filter exits 0 on SIGTERM"
    );
}

/// The multi-machine layout on one host: `dqdmp router`, and mocap and filter as clients of
/// it (no peer links, no multicast); a client session of the test sees the set-points.
#[test]
fn services_meet_through_dqdmp_router_as_clients() {
    let pr = free_local_port().unwrap();
    let ns = format!("e2er{}", std::process::id());
    let router_ep = format!("tcp/127.0.0.1:{pr}");
    let router = spawn(&["router", "--listen", &router_ep]);
    std::thread::sleep(Duration::from_millis(500));
    let client = |svc: &str| {
        spawn(&[
            svc,
            "--mode",
            "client",
            "--connect",
            &router_ep,
            "--namespace",
            &ns,
        ])
    };
    let filter = client("filter");
    let mocap = client("mocap");
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (n_left, n_right) = rt.block_on(async {
        let mut settings = loopback_settings(0, &[pr], &ns);
        settings.mode = dqdmp_runtime::Mode::Client;
        let node = tokio::time::timeout(
            Duration::from_secs(10),
            Node::open_settings(settings, ConfigFile::default(), CancellationToken::new()),
        )
        .await
        .unwrap()
        .unwrap();
        let keys = Keys::new(&ns).unwrap();
        let seen = Arc::new(Mutex::new((0usize, 0usize)));
        let s2 = seen.clone();
        let k2 = keys.clone();
        let _s = node
            .session
            .declare_subscriber(keys.teleop_setpoint_any().unwrap())
            .callback(move |s| {
                if decode_sample::<SetPoint>(&s).is_ok() {
                    let mut g = s2.lock().unwrap();
                    match k2.parse(s.key_expr().as_str()) {
                        Some(dqdmp_msgs::Key::TeleopSetPoint { arm }) if arm == "left" => g.0 += 1,
                        Some(dqdmp_msgs::Key::TeleopSetPoint { .. }) => g.1 += 1,
                        _ => {}
                    }
                }
            })
            .await
            .unwrap();
        let t0 = Instant::now();
        loop {
            tokio::time::sleep(Duration::from_millis(100)).await;
            let g = *seen.lock().unwrap();
            if (g.0 > 500 && g.1 > 500) || t0.elapsed() > Duration::from_secs(20) {
                break;
            }
        }
        let out = *seen.lock().unwrap();
        tokio::time::timeout(Duration::from_secs(10), node.close())
            .await
            .unwrap()
            .unwrap();
        out
    });
    assert!(
        n_left > 500 && n_right > 500,
        "set-points via the router: {n_left} left, {n_right} right"
    );
    assert!(terminate(mocap, Duration::from_secs(10)));
    assert!(terminate(filter, Duration::from_secs(10)));
    assert!(terminate(router, Duration::from_secs(10)));
}
