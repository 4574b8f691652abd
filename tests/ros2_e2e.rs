//! End to end: `dqdmp mocap --ros2`, `dqdmp filter --ros2` and `dqdmp arm --ros2` as separate
//! processes on loopback, seen the way rmw_zenoh sees them: the liveliness graph, the data keys
//! with RIHS01 hashes, the attachment; and (when `DQDMP_PYTHON` names a Python with
//! `eclipse-zenoh`, `rosbags` and `xxhash`) `examples/python/ros2_check.py`, which checks the
//! CDR bytes against rosbags' serializer and subscribes like an rmw_zenoh subscriber.
//!
//! Run: `cargo test -p dqdmp --test ros2_e2e`. CI sets `DQDMP_PYTHON` and
//! `DQDMP_REQUIRE_PYTHON=1`, so the Python part cannot be skipped there.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use dqdmp_ros2::cdr::{Header, JointState, Pose, PoseStamped, RosMessage, Time};
use dqdmp_ros2::graph::Attachment;
use dqdmp_ros2::hash::{JOINT_STATE, POSE_STAMPED, rihs01};
use dqdmp_runtime::{CancellationToken, ConfigFile, Node, free_local_port, loopback_settings};
use std::io::Write;
use std::process::Command;
use std::time::{Duration, Instant};

mod common;
use common::{Proc, root, spawn, terminate};

/// `Some(python)` when the Python checks can run; `None` (after saying so) when they cannot.
fn python() -> Option<String> {
    match std::env::var("DQDMP_PYTHON") {
        Ok(py) => Some(py),
        Err(_) => {
            assert!(
                std::env::var("DQDMP_REQUIRE_PYTHON").is_err(),
                "DQDMP_REQUIRE_PYTHON is set but DQDMP_PYTHON is not"
            );
            // Straight to stderr, past the test harness's capture: a skip shows in every run.
            let _ = writeln!(
                std::io::stderr(),
                "skipped: the rosbags checks (DQDMP_PYTHON is not set; .ci/run sets it)"
            );
            None
        }
    }
}

fn run_check(py: &str, args: &[&str]) -> serde_json::Value {
    let out = Command::new(py)
        .arg(root().join("examples/python/ros2_check.py"))
        .args(args)
        .output()
        .expect("run ros2_check.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "ros2_check.py {args:?} failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.trim()).unwrap()
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Messages whose strings end at every alignment, as JSON vectors with our CDR bytes.
fn vectors() -> Vec<serde_json::Value> {
    let mut v = Vec::new();
    for n in 0..10 {
        let m = PoseStamped {
            header: Header {
                stamp: Time {
                    sec: 1_700_000_000 + n as i32,
                    nanosec: 999_999_999 - n as u32,
                },
                frame_id: "abcdefghij"[..n].to_owned(),
            },
            pose: Pose {
                position: [0.1 * n as f64, -2.5, 1e-300],
                orientation: [0.5, -0.5, 0.5, -0.5],
            },
        };
        v.push(serde_json::json!({
            "type": PoseStamped::TYPE_NAME,
            "type_hash": rihs01(&POSE_STAMPED),
            "header": {"sec": m.header.stamp.sec, "nanosec": m.header.stamp.nanosec,
                       "frame_id": m.header.frame_id},
            "position": m.pose.position,
            "orientation": m.pose.orientation,
            "cdr_hex": hex(&m.to_cdr()),
        }));
    }
    let arms: Vec<String> = ["left", "right"]
        .iter()
        .flat_map(|a| (1..=7).map(move |i| format!("{a}_panda_joint{i}")))
        .collect();
    let cases: Vec<(&str, Vec<String>, bool)> = vec![
        ("", vec![], false),
        ("b", vec!["j".into()], true),
        (
            "base",
            vec!["ab".into(), "abc".into(), "abcd".into()],
            false,
        ),
        ("world", arms, false),
    ];
    for (frame, names, effort) in cases {
        let k = names.len();
        let m = JointState {
            header: Header {
                stamp: Time {
                    sec: 42,
                    nanosec: 7,
                },
                frame_id: frame.into(),
            },
            position: (0..k).map(|i| i as f64 * 0.25 - 1.0).collect(),
            velocity: (0..k).map(|i| -(i as f64) * 0.125).collect(),
            effort: if effort { vec![3.5; k] } else { vec![] },
            name: names,
        };
        v.push(serde_json::json!({
            "type": JointState::TYPE_NAME,
            "type_hash": rihs01(&JOINT_STATE),
            "header": {"sec": 42, "nanosec": 7, "frame_id": frame},
            "name": m.name, "position": m.position, "velocity": m.velocity, "effort": m.effort,
            "cdr_hex": hex(&m.to_cdr()),
        }));
    }
    v
}

#[test]
fn cdr_bytes_and_hashes_equal_rosbags() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("vectors.json");
    let v = vectors();
    std::fs::write(&file, serde_json::to_string(&v).unwrap()).unwrap();
    let r = run_check(&py, &["vectors", file.to_str().unwrap()]);
    assert_eq!(r["vectors"], v.len());
    assert_eq!(r["failures"], serde_json::json!([]));
}

async fn liveliness_keys(node: &Node) -> Vec<String> {
    let replies = node.session.liveliness().get("@ros2_lv/**").await.unwrap();
    let mut out = Vec::new();
    while let Ok(Ok(r)) = tokio::time::timeout(Duration::from_secs(3), replies.recv_async()).await {
        if let Ok(s) = r.result() {
            out.push(s.key_expr().to_string());
        }
    }
    out
}

#[test]
fn services_publish_ros2_topics_that_rmw_zenoh_would_accept() {
    let ports: Vec<u16> = (0..3).map(|_| free_local_port().unwrap()).collect();
    let ep = |p: u16| format!("tcp/127.0.0.1:{p}");
    let ns = format!("ros2e2e{}", std::process::id());
    let dir = tempfile::tempdir().unwrap();
    // `enabled = false` in the file, `--ros2` on the command line: the flag turns it on.
    let config = dir.path().join("dqdmp.toml");
    std::fs::write(
        &config,
        "[ros2]\nenabled = false\ndomain_id = 0\nnamespace = \"/dqdmp\"\n\
         distro = \"jazzy\"\njoint_state_rate_hz = 100.0\n",
    )
    .unwrap();
    let cfg = config.to_str().unwrap();
    let common = |i: usize| -> Vec<String> {
        let mut a = vec![
            "--namespace".into(),
            ns.clone(),
            "--config".into(),
            cfg.into(),
            "--listen".into(),
            ep(ports[i]),
            "--ros2".into(),
        ];
        for (j, p) in ports.iter().enumerate() {
            if j < i {
                a.extend(["--connect".into(), ep(*p)]);
            }
        }
        a
    };
    let with = |cmd: &str, i: usize| {
        let mut a = vec![cmd.to_owned()];
        a.extend(common(i));
        a
    };
    let args: Vec<Vec<String>> = vec![with("mocap", 0), with("filter", 1), with("arm", 2)];
    let procs: Vec<Proc> = args
        .iter()
        .map(|a| spawn(&a.iter().map(String::as_str).collect::<Vec<_>>()))
        .collect();

    let rt = tokio::runtime::Runtime::new().unwrap();
    let pose_hash = rihs01(&POSE_STAMPED);
    let joint_hash = rihs01(&JOINT_STATE);
    let node = rt.block_on(async {
        tokio::time::timeout(
            Duration::from_secs(10),
            Node::open_settings(
                loopback_settings(0, &ports, &ns),
                ConfigFile::default(),
                CancellationToken::new(),
            ),
        )
        .await
        .unwrap()
        .unwrap()
    });
    let wanted = [
        ("/dqdmp/mocap/left/pose", "geometry_msgs/msg/PoseStamped"),
        ("/dqdmp/mocap/right/pose", "geometry_msgs/msg/PoseStamped"),
        (
            "/dqdmp/teleop/left/setpoint",
            "geometry_msgs/msg/PoseStamped",
        ),
        (
            "/dqdmp/teleop/right/setpoint",
            "geometry_msgs/msg/PoseStamped",
        ),
        ("/dqdmp/arm/left/tcp_pose", "geometry_msgs/msg/PoseStamped"),
        ("/dqdmp/arm/right/tcp_pose", "geometry_msgs/msg/PoseStamped"),
        ("/dqdmp/joint_states", "sensor_msgs/msg/JointState"),
    ];
    rt.block_on(async {
        // The graph: one node per service, one publisher token per topic, with type and hash.
        let t0 = Instant::now();
        let mut keys = Vec::new();
        while t0.elapsed() < Duration::from_secs(30) {
            keys = liveliness_keys(&node).await;
            let all = wanted.iter().all(|(topic, _)| {
                let m = format!("/{}/", topic.replace('/', "%"));
                keys.iter().any(|k| k.contains(&m))
            });
            if all {
                break;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        for svc in ["mocap", "filter", "arm"] {
            let suffix = format!("/NN/%/%dqdmp/{svc}");
            assert!(
                keys.iter().any(|k| k.ends_with(&suffix)),
                "no node token for {svc}: {keys:?}"
            );
        }
        for (topic, ty) in wanted {
            let (dds, hash) = if ty.ends_with("JointState") {
                ("sensor_msgs::msg::dds_::JointState_", &joint_hash)
            } else {
                ("geometry_msgs::msg::dds_::PoseStamped_", &pose_hash)
            };
            let tail = format!("/{}/{dds}/{hash}/::,10:,:,:,,", topic.replace('/', "%"));
            assert!(
                keys.iter()
                    .any(|k| k.contains("/MP/%/%dqdmp/") && k.ends_with(&tail)),
                "no publisher token ending {tail}: {keys:?}"
            );
        }
        // One data sample, taken as rmw_zenoh takes it: attachment first.
        let sub = node
            .session
            .declare_subscriber(format!(
                "0/dqdmp/joint_states/sensor_msgs::msg::dds_::JointState_/{joint_hash}"
            ))
            .await
            .unwrap();
        let mut last_seq = 0;
        let mut full = false;
        for _ in 0..100 {
            let s = tokio::time::timeout(Duration::from_secs(10), sub.recv_async())
                .await
                .expect("joint_states within 10 s")
                .unwrap();
            let a = Attachment::decode(&s.attachment().expect("attachment").to_bytes()).unwrap();
            assert!(a.sequence_number > last_seq);
            last_seq = a.sequence_number;
            let b = s.payload().to_bytes();
            assert_eq!(&b[..4], &[0, 1, 0, 0]);
            // 14 names after the empty frame id: the count at offset 16 (4 + 8 + 5, aligned)
            if u32::from_le_bytes(b[20..24].try_into().unwrap()) == 14 {
                full = true;
                break;
            }
        }
        assert!(full, "no joint_states with the 14 joints of both arms");
    });

    if let Some(py) = python() {
        let mut a = vec!["live".to_owned()];
        for p in &ports {
            a.extend(["--connect".into(), ep(*p)]);
        }
        for (topic, ty) in wanted {
            a.extend(["--topic".into(), format!("{topic}={ty}")]);
        }
        a.extend(["--count", "20", "--timeout", "40", "--compare-mocap", &ns].map(str::to_owned));
        let r = run_check(&py, &a.iter().map(String::as_str).collect::<Vec<_>>());
        assert_eq!(r["errors"], serde_json::json!([]));
        let t = &r["topics"];
        for (topic, _) in wanted {
            assert!(t[topic]["valid"].as_u64().unwrap() >= 20, "{topic}: {r}");
            assert_eq!(t[topic]["dropped_no_attachment"], 0);
        }
        for topic in ["/dqdmp/mocap/left/pose", "/dqdmp/arm/right/tcp_pose"] {
            assert_eq!(t[topic]["frame_id"], "world");
        }
        assert!(
            t["/dqdmp/mocap/left/pose"]["matched_dqdmp"]
                .as_u64()
                .unwrap()
                > 0
        );
        let names: Vec<String> =
            serde_json::from_value(t["/dqdmp/joint_states"]["names"].clone()).unwrap();
        let want: Vec<String> = ["left", "right"]
            .iter()
            .flat_map(|a| (1..=7).map(move |i| format!("{a}_panda_joint{i}")))
            .collect();
        assert_eq!(names, want);
        assert_eq!(t["/dqdmp/joint_states"]["positions"], 14);
        assert_eq!(t["/dqdmp/joint_states"]["velocities"], 14);
    }

    // Stopping a service removes its node and publishers from the graph.
    let mut procs = procs.into_iter();
    let mocap = procs.next().unwrap();
    assert!(
        terminate(mocap, Duration::from_secs(10)),
        "mocap exits 0 on SIGTERM"
    );
    rt.block_on(async {
        let t0 = Instant::now();
        loop {
            let keys = liveliness_keys(&node).await;
            let left = keys.iter().any(|k| k.contains("/%dqdmp/mocap"));
            if !left {
                assert!(keys.iter().any(|k| k.contains("/%dqdmp/arm")));
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "mocap tokens still there: {keys:?}"
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        node.close().await.unwrap();
    });
    for p in procs {
        assert!(terminate(p, Duration::from_secs(10)), "exits 0 on SIGTERM");
    }
}
