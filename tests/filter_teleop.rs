//! Teleoperation against the arm service in-process (one loopback session): the filter takes
//! the arm's lease and streams with its token; garbage on the pose key and forged commands on
//! the arm's key are counted drops that leave the teleoperation stream running. Every await is
//! bounded.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use dqdmp_arm::ArmServiceConfig;
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::Vector3;
use dqdmp_filter::{ArmInput, FilterServiceConfig, TeleopConfig, TeleopMode, default_params};
use dqdmp_msgs::{
    ArmCommand, ArmControlOp, ArmControlReply, ArmState, LeaseToken, PoseSample, decode, encode,
    encoding,
};
use dqdmp_runtime::{CommonArgs, Health, Node};
use dqdmp_testkit::{LONG, Paced, T, within};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// The arm's state from its control queryable, asked again until the arm service (started
/// with the test) has declared it.
async fn state(node: &Node, arm: &str) -> ArmState {
    let key = node.keys.arm_control(arm, ArmControlOp::State).unwrap();
    let t0 = Instant::now();
    loop {
        let replies = within(node.session.get(&key).timeout(T)).await.unwrap();
        if let Ok(r) = within(replies.recv_async()).await {
            match decode::<ArmControlReply>(&r.result().unwrap().payload().to_bytes()).unwrap() {
                ArmControlReply::State(s) => return *s,
                other => panic!("{other:?}"),
            }
        }
        assert!(t0.elapsed() < LONG, "no state of {arm}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

async fn wait_for(node: &Node, arm: &str, what: impl Fn(&ArmState) -> bool) -> ArmState {
    let t0 = Instant::now();
    while t0.elapsed() < LONG {
        let s = state(node, arm).await;
        if what(&s) {
            return s;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!(
        "condition not reached on {arm}: {:?}",
        state(node, arm).await
    );
}

fn counter(h: &Health, name: &str) -> u64 {
    h.summary()
        .counters
        .iter()
        .find(|c| c.name == name)
        .map_or(0, |c| c.value)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn teleoperation_takes_the_lease_and_shrugs_off_garbage_and_forgeries() {
    let node = within(Node::open(&CommonArgs::default())).await.unwrap();
    let actx = within(node.service("arm")).await.unwrap();
    let arm = tokio::spawn(dqdmp_arm::run(ArmServiceConfig::default(), actx));
    let fctx = within(node.service("filter")).await.unwrap();
    let fhealth = fctx.health.clone();
    let label = format!("teleop/{}", fhealth.instance());
    let cfg = FilterServiceConfig {
        params: default_params(),
        arms: BTreeMap::from([(
            "right".to_owned(),
            ArmInput {
                body: "hand".into(),
            },
        )]),
        teleop: TeleopConfig {
            enabled: true,
            mode: TeleopMode::Relative,
            owner: None,
        },
        ..FilterServiceConfig::default()
    };
    let filter = tokio::spawn(dqdmp_filter::run(cfg, fctx));
    // The hand, still, at 100 Hz for as long as the test runs.
    let mocap = {
        let (session, keys) = (node.session.clone(), node.keys.clone());
        let pose = Udq::from_translation(&Vector3::new(0.3, 0.0, 0.4));
        let key = keys.mocap_pose("hand").unwrap();
        Paced::spawn(Duration::from_millis(10), move |k| {
            let s = PoseSample {
                sequence: k,
                source_time: k as f64 * 0.01,
                publish_time_ns: dqdmp_msgs::unix_ns(),
                frame: "world".into(),
                pose: Some(pose),
                residual: None,
            };
            session
                .put(&key, encode(&s).unwrap())
                .encoding(encoding::<PoseSample>())
                .wait()
                .unwrap();
            true
        })
    };
    let s = wait_for(&node, "right", |s| {
        s.owner.as_deref() == Some(label.as_str()) && s.stream.is_some_and(|x| x.executed > 100)
    })
    .await;
    assert_eq!(s.error, None);
    let refused0 = s.refused_commands;
    // Garbage on the pose key: counted as malformed, dropped.
    let malformed0 = counter(&fhealth, "malformed");
    for bytes in [vec![], vec![1u8], vec![7; 50], vec![1; 300 * 1024]] {
        node.session
            .put(node.keys.mocap_pose("hand").unwrap(), bytes)
            .wait()
            .unwrap();
    }
    // Forged commands on the arm's key, one with the highest sequence.
    for seq in [u64::MAX, 1, 2] {
        let cmd = ArmCommand {
            token: LeaseToken::from_bytes([3; 16]),
            sequence: seq,
            time_ns: 0,
            pose: s.pose,
            velocity: None,
        };
        node.session
            .put(
                node.keys.arm_command("right").unwrap(),
                encode(&cmd).unwrap(),
            )
            .encoding(encoding::<ArmCommand>())
            .wait()
            .unwrap();
    }
    let executed = s.stream.map_or(0, |x| x.executed);
    let later = wait_for(&node, "right", |x| {
        x.stream.is_some_and(|st| st.executed > executed + 200)
    })
    .await;
    assert_eq!(later.error, None, "{later:?}");
    assert_eq!(later.owner.as_deref(), Some(label.as_str()));
    assert_eq!(later.refused_commands, refused0 + 3);
    assert_eq!(counter(&fhealth, "malformed") - malformed0, 4);
    assert!(mocap.stop() > 0);
    node.shutdown.cancel();
    within(filter).await.unwrap().unwrap();
    within(arm).await.unwrap().unwrap();
    within(node.close()).await.unwrap();
}
