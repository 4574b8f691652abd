//! The mirror on a real Zenoh session (loopback, in process): what a service publishes comes
//! out on the rmw_zenoh data key with the attachment and the liveliness tokens; gaps and other
//! sessions' samples do not.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use dqdmp_msgs::{ArmState, ArmStatus, Keys, PoseSample, encode, encoding};
use dqdmp_ros2::graph::{Attachment, gid};
use dqdmp_ros2::hash::{JOINT_STATE, POSE_STAMPED, rihs01};
use dqdmp_ros2::{Mirror, Ros2Config, Source};
use dqdmp_runtime::{CancellationToken, ConfigFile, Node, loopback_settings};
use std::time::Duration;

async fn node(ns: &str, connect: &[u16]) -> Node {
    Node::open_settings(
        loopback_settings(0, connect, ns),
        ConfigFile::default(),
        CancellationToken::new(),
    )
    .await
    .unwrap()
}

fn pose_sample(seq: u64, t_ns: u64, x: f64, tracked: bool) -> PoseSample {
    PoseSample {
        sequence: seq,
        source_time: seq as f64 * 0.01,
        publish_time_ns: t_ns,
        frame: "world".into(),
        pose: tracked.then(|| {
            dqdmp_dq::Udq::try_from_pose([1.0, 0.0, 0.0, 0.0], [x, 0.2, 0.3], 1e-9).unwrap()
        }),
        residual: None,
    }
}

async fn tokens(n: &Node) -> Vec<String> {
    let replies = n.session.liveliness().get("@ros2_lv/**").await.unwrap();
    let mut out = Vec::new();
    while let Ok(Ok(r)) = tokio::time::timeout(Duration::from_secs(2), replies.recv_async()).await {
        if let Ok(s) = r.result() {
            out.push(s.key_expr().to_string());
        }
    }
    out.sort();
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mocap_poses_are_mirrored_with_attachment_and_tokens_and_gaps_are_skipped() {
    let ns = format!("ros2mirror{}", std::process::id());
    let n = node(&ns, &[]).await;
    let keys = Keys::new(&ns).unwrap();
    let cfg = Ros2Config {
        enabled: true,
        namespace: "/m1".into(),
        ..Ros2Config::default()
    };
    let mirror = Mirror::start(&n.session, &keys, &cfg, "mocap", &[Source::MocapPoses])
        .await
        .unwrap();
    let hash = rihs01(&POSE_STAMPED);
    let data_key = format!("0/m1/mocap/tool0/pose/geometry_msgs::msg::dds_::PoseStamped_/{hash}");
    let ros = n.session.declare_subscriber(&data_key).await.unwrap();

    // Another process's mocap on the same key: not ours, never mirrored.
    let other = node(&ns, &[]).await;
    let pubs = [&other, &n];
    let samples = [
        (0, pose_sample(1, 1_700_000_000_000_000_001, 9.0, true)),
        (1, pose_sample(1, 1_700_000_000_000_000_123, 0.1, true)),
        (1, pose_sample(2, 1_700_000_000_010_000_000, 0.2, false)),
        (1, pose_sample(3, 1_700_000_001_020_000_000, 0.3, true)),
    ];
    for (who, s) in &samples {
        pubs[*who]
            .session
            .put(keys.mocap_pose("tool0").unwrap(), encode(s).unwrap())
            .encoding(encoding::<PoseSample>())
            .await
            .unwrap();
    }
    let mut got = Vec::new();
    while got.len() < 2 {
        let s = tokio::time::timeout(Duration::from_secs(10), ros.recv_async())
            .await
            .expect("mirrored sample")
            .unwrap();
        got.push(s);
    }
    // Nothing more: the gap and the foreign sample published nothing.
    assert!(
        tokio::time::timeout(Duration::from_millis(500), ros.recv_async())
            .await
            .is_err()
    );
    let token = tokens(&n)
        .await
        .into_iter()
        .find(|t| t.contains("/MP/"))
        .expect("publisher token");
    assert!(
        token.ends_with(&format!(
            "/MP/%/%m1/mocap/%m1%mocap%tool0%pose/geometry_msgs::msg::dds_::PoseStamped_/{hash}/::,10:,:,:,,"
        )),
        "{token}"
    );
    let want: [(f64, (i32, u32)); 2] = [
        (0.1, (1_700_000_000, 123)),
        (0.3, (1_700_000_001, 20_000_000)),
    ];
    for (i, (s, (want_x, want_stamp))) in got.iter().zip(want).enumerate() {
        let a = Attachment::decode(&s.attachment().unwrap().to_bytes()).unwrap();
        assert_eq!(a.sequence_number, i as i64 + 1);
        assert_eq!(a.source_gid, gid(&token));
        let b = s.payload().to_bytes();
        assert_eq!(&b[..4], &[0, 1, 0, 0]);
        assert_eq!(&b[4..8], &want_stamp.0.to_le_bytes());
        assert_eq!(&b[8..12], &want_stamp.1.to_le_bytes());
        assert_eq!(&b[12..16], &6u32.to_le_bytes());
        assert_eq!(&b[16..22], b"world\0");
        assert_eq!(b.len(), 4 + 24 + 56);
        let x = f64::from_le_bytes(b[28..36].try_into().unwrap());
        assert!((x - want_x).abs() < 1e-12, "{x}");
        let w = f64::from_le_bytes(b[76..84].try_into().unwrap());
        assert_eq!(w, 1.0);
    }
    let node_token = tokens(&n).await.into_iter().find(|t| t.contains("/NN/"));
    assert_eq!(
        node_token.unwrap(),
        format!(
            "@ros2_lv/0/{}/{}/{}/NN/%/%m1/mocap",
            n.session.zid(),
            mirror.node().nid,
            mirror.node().nid
        )
    );
    mirror.stop().await;
    assert!(
        tokens(&n).await.iter().all(|t| !t.contains("%m1")),
        "tokens remain after stop"
    );
    other.close().await.unwrap();
    n.close().await.unwrap();
}

fn arm_state(seq: u64, q0: f64) -> ArmState {
    ArmState {
        sequence: seq,
        time_ns: 1_700_000_000_000_000_000 + seq,
        pose: dqdmp_dq::Udq::identity(),
        q: [q0, 0.1, 0.2, -1.5, 0.0, 1.6, 0.7],
        dq: [0.01; 7],
        tracking_error_m: 0.0,
        tracking_error_rad: 0.0,
        status: ArmStatus::Idle,
        error: None,
        error_sequence: None,
        owner: None,
        refused_commands: 0,
        stream_sequence: None,
        stream: None,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn arm_states_give_tcp_poses_and_joint_states_of_both_arms() {
    let ns = format!("ros2arm{}", std::process::id());
    let n = node(&ns, &[]).await;
    let keys = Keys::new(&ns).unwrap();
    let cfg = Ros2Config {
        enabled: true,
        namespace: "/m2".into(),
        joint_state_rate_hz: 200.0,
        ..Ros2Config::default()
    };
    let mirror = Mirror::start(&n.session, &keys, &cfg, "arm", &[Source::ArmStates])
        .await
        .unwrap();
    let js = n
        .session
        .declare_subscriber(format!(
            "0/m2/joint_states/sensor_msgs::msg::dds_::JointState_/{}",
            rihs01(&JOINT_STATE)
        ))
        .await
        .unwrap();
    let tcp = n
        .session
        .declare_subscriber(format!(
            "0/m2/arm/left/tcp_pose/geometry_msgs::msg::dds_::PoseStamped_/{}",
            rihs01(&POSE_STAMPED)
        ))
        .await
        .unwrap();
    for (arm, q0) in [("right", -0.5), ("left", 0.5)] {
        n.session
            .put(
                keys.arm_state(arm).unwrap(),
                encode(&arm_state(1, q0)).unwrap(),
            )
            .encoding(encoding::<ArmState>())
            .await
            .unwrap();
    }
    let t = tokio::time::timeout(Duration::from_secs(10), tcp.recv_async())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(&t.payload().to_bytes()[16..22], b"world\0");
    // Joint states arrive at the configured rate once an arm has spoken; wait for one with both.
    let want: Vec<String> = ["left", "right"]
        .iter()
        .flat_map(|a| (1..=7).map(move |i| format!("{a}_panda_joint{i}")))
        .collect();
    let latest = std::collections::BTreeMap::from([
        ("left".to_owned(), arm_state(1, 0.5)),
        ("right".to_owned(), arm_state(1, -0.5)),
    ]);
    let expected = dqdmp_ros2::joint_state(&latest, 0);
    assert_eq!(expected.name, want);
    assert_eq!(expected.position[0], 0.5);
    assert_eq!(expected.position[7], -0.5);
    let mut found = false;
    for _ in 0..50 {
        let s = tokio::time::timeout(Duration::from_secs(10), js.recv_async())
            .await
            .unwrap()
            .unwrap();
        let b = s.payload().to_bytes();
        assert!(s.attachment().is_some());
        // Same bytes as the expected message, the stamp (bytes 4..12) aside.
        let mut e = dqdmp_ros2::cdr::RosMessage::to_cdr(&expected);
        if b.len() == e.len() {
            e[4..12].copy_from_slice(&b[4..12]);
            assert_eq!(b.to_vec(), e);
            found = true;
            break;
        }
    }
    assert!(found, "no joint_states with both arms");
    mirror.stop().await;
    n.close().await.unwrap();
}
