//! Teleoperation against the arm service in-process (one loopback session): the filter takes
//! the arm's lease and streams with its token; garbage on the pose key and forged commands on
//! the arm's key are counted drops that leave the teleoperation stream running. A stalled
//! filter (the real `dqdmp filter`, stopped with SIGSTOP) leaves the arm stopped by its
//! watchdog and then sends nothing until the operator resumes, which re-anchors the stream at
//! the arm's pose. Every await is bounded.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use dqdmp_arm::ArmServiceConfig;
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::Vector3;
use dqdmp_filter::{ArmInput, FilterServiceConfig, TeleopConfig, TeleopMode, default_params};
use dqdmp_msgs::{
    ArmCommand, ArmControlOp, ArmControlReply, ArmState, ArmStatus, ErrorReply, LeaseToken,
    PoseSample, SetPoint, TeleopResume, TeleopResumed, decode, decode_sample, encode, encoding,
};
use dqdmp_runtime::{CommonArgs, Health, Mode, Node};
use dqdmp_testkit::{LONG, Paced, T, free_port, within};
use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// The arm's state from its control queryable, asked again until the arm service (started
/// with the test) has declared it.
async fn state(node: &Node, arm: &str) -> ArmState {
    let key = node.keys.arm_control(arm, ArmControlOp::State).unwrap();
    let t0 = Instant::now();
    loop {
        let replies = within(node.session.get(&key).timeout(T)).await.unwrap();
        // No reply: the arm service has not declared its queryable yet.
        if let Ok(r) = within(replies.recv_async()).await {
            match decode::<ArmControlReply>(&r.result().unwrap().payload().to_bytes()).unwrap() {
                ArmControlReply::State(s) => return *s,
                other => panic!("{other:?}"),
            }
        }
        assert!(t0.elapsed() < LONG, "arm {arm} never answered");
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
            ..TeleopConfig::default()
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

/// The real `dqdmp filter` as a child process; SIGKILL on drop.
struct Child(std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn signal(pid: u32, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok, "kill {sig} {pid}");
}

async fn resume(node: &Node, arm: &str) -> Result<TeleopResumed, ErrorReply> {
    let req = TeleopResume {
        operator: "test".into(),
    };
    let replies = within(
        node.session
            .get(node.keys.teleop_resume(arm).unwrap())
            .payload(encode(&req).unwrap())
            .encoding(encoding::<TeleopResume>())
            .timeout(T),
    )
    .await
    .unwrap();
    let r = within(replies.recv_async()).await.unwrap();
    match r.result() {
        Ok(s) => Ok(decode(&s.payload().to_bytes()).unwrap()),
        Err(e) => Err(decode(&e.payload().to_bytes()).unwrap()),
    }
}

/// Translation (m) and rotation angle (rad) between two poses.
fn apart(a: &Udq, b: &Udq) -> (f64, f64) {
    let d = a.conj() * *b;
    (d.translation().norm(), d.rotation().angle())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_filter_sends_nothing_until_resumed_at_the_arms_pose() {
    let port = free_port();
    let ns = format!("stall{}", std::process::id());
    let args = CommonArgs {
        mode: Some(Mode::Peer),
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        namespace: Some(ns.clone()),
        ..CommonArgs::default()
    };
    let node = within(Node::open(&args)).await.unwrap();
    let actx = within(node.service("arm")).await.unwrap();
    let arm = tokio::spawn(dqdmp_arm::run(ArmServiceConfig::default(), actx));

    // Every command and set-point the filter sends for the right arm.
    let commands: Arc<Mutex<Vec<ArmCommand>>> = Arc::default();
    let c2 = commands.clone();
    let _cmd_sub = within(
        node.session
            .declare_subscriber(node.keys.arm_command("right").unwrap())
            .callback(move |s| {
                if let Ok(c) = decode_sample::<ArmCommand>(&s) {
                    c2.lock().unwrap().push(c);
                }
            }),
    )
    .await
    .unwrap();
    let setpoints: Arc<Mutex<Option<SetPoint>>> = Arc::default();
    let s2 = setpoints.clone();
    let _sp_sub = within(
        node.session
            .declare_subscriber(node.keys.teleop_setpoint("right").unwrap())
            .callback(move |s| {
                if let Ok(sp) = decode_sample::<SetPoint>(&s) {
                    *s2.lock().unwrap() = Some(sp);
                }
            }),
    )
    .await
    .unwrap();
    let last_sp = || setpoints.lock().unwrap().as_ref().map_or(0, |s| s.sequence);

    // The hand moves (3 cm amplitude, 0.5 Hz: up to 9.4 cm/s), so an arm stopped by its
    // watchdog comes to rest away from where the old stream would go on.
    let mocap = {
        let (session, keys) = (node.session.clone(), node.keys.clone());
        let key = keys.mocap_pose("hand").unwrap();
        Paced::spawn(Duration::from_millis(10), move |k| {
            let t = k as f64 * 0.01;
            let x = 0.03 * (std::f64::consts::PI * t).sin();
            let s = PoseSample {
                sequence: k,
                source_time: t,
                publish_time_ns: dqdmp_msgs::unix_ns(),
                frame: "world".into(),
                pose: Some(Udq::from_translation(&Vector3::new(0.3 + x, 0.0, 0.4))),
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
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("filter.toml");
    std::fs::write(
        &file,
        "[filter.arms.right]\nbody = \"hand\"\n[filter.teleop]\nenabled = true\nowner = \"teleop/stall\"\n",
    )
    .unwrap();
    let child = Child(
        Command::new(env!("CARGO_BIN_EXE_dqdmp"))
            .args(["filter", "--config", file.to_str().unwrap()])
            .args([
                "--mode",
                "peer",
                "--connect",
                &format!("tcp/127.0.0.1:{port}"),
            ])
            .args(["--namespace", &ns, "--instance", "stall"])
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let pid = child.0.id();
    let label = "teleop/stall";
    let before = wait_for(&node, "right", |s| {
        s.owner.as_deref() == Some(label)
            && s.status == ArmStatus::Following
            && s.stream.is_some_and(|x| x.executed > 500)
    })
    .await;
    assert_eq!(before.error, None, "{before:?}");

    // The stall: the filter process stops; the arm's watchdog stops the arm and it rests.
    signal(pid, "-STOP");
    let rest = wait_for(&node, "right", |s| {
        s.status == ArmStatus::Idle && s.dq.iter().all(|v| v.abs() < 1e-3)
    })
    .await;
    assert_eq!(
        rest.error, None,
        "the watchdog stop latches nothing: {rest:?}"
    );
    let sent_before = commands.lock().unwrap().len();
    let cmd_before = commands.lock().unwrap().last().unwrap().clone();
    let sp_stalled = last_sp();
    signal(pid, "-CONT");
    // The filter runs again: 1000 more set-points (1 s of them), no command.
    let t0 = Instant::now();
    while last_sp() < sp_stalled + 1000 {
        assert!(
            t0.elapsed() < LONG,
            "the filter did not run on after the stall"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let paused_setpoints = last_sp() - sp_stalled;
    // At most the one command the stop caught between its check and its delivery (queued in
    // the stopped process), continuing the old stream; nothing after it.
    let late: Vec<u64> = commands.lock().unwrap()[sent_before..]
        .iter()
        .map(|c| c.sequence)
        .collect();
    assert!(
        late.is_empty() || late == [cmd_before.sequence + 1],
        "commands after the stall, before any resume: {late:?} (last before: {})",
        cmd_before.sequence
    );
    let sent_before = sent_before + late.len();
    // The filter stopped its lease: the arm is free, at rest, with no error.
    let free = wait_for(&node, "right", |s| s.owner.is_none()).await;
    assert_eq!(free.error, None, "{free:?}");
    assert_eq!(free.status, ArmStatus::Idle);
    // What the old stream would have started with: its offset applied to the set-point now.
    let (rest_m, _) = apart(&cmd_before.pose, &free.pose);

    // Meanwhile another client latches an error on the arm (a first command 1 cm away): the
    // resume is refused until the arm is reset.
    let control = |op: ArmControlOp, body: Option<Vec<u8>>| {
        let (session, key) = (
            node.session.clone(),
            node.keys.arm_control("right", op).unwrap(),
        );
        async move {
            let mut get = session.get(key).timeout(T);
            if let Some(b) = body {
                get = get.payload(b);
            }
            let replies = within(get).await.unwrap();
            let r = within(replies.recv_async()).await.unwrap();
            decode::<ArmControlReply>(&r.result().unwrap().payload().to_bytes()).unwrap()
        }
    };
    let lease = dqdmp_msgs::LeaseRequest {
        owner: "test/other".into(),
        renew: None,
    };
    let ArmControlReply::Leased(grant) =
        control(ArmControlOp::Lease, Some(encode(&lease).unwrap())).await
    else {
        panic!("no lease for the other client");
    };
    let away = Udq::from_translation(&Vector3::new(0.01, 0.0, 0.0)) * free.pose;
    let bad = ArmCommand {
        token: grant.token,
        sequence: 1,
        time_ns: dqdmp_msgs::unix_ns(),
        pose: away,
        velocity: None,
    };
    node.session
        .put(
            node.keys.arm_command("right").unwrap(),
            encode(&bad).unwrap(),
        )
        .encoding(encoding::<ArmCommand>())
        .await
        .unwrap();
    let latched = wait_for(&node, "right", |s| s.error.is_some()).await;
    let refused = resume(&node, "right").await.unwrap_err();
    assert_eq!(refused.code, "arm_error", "{refused:?}");
    let stop = dqdmp_msgs::StopRequest { token: grant.token };
    control(ArmControlOp::Stop, Some(encode(&stop).unwrap())).await;
    control(ArmControlOp::Reset, None).await;
    let free = wait_for(&node, "right", |s| {
        s.error.is_none() && s.owner.is_none() && s.status == ArmStatus::Idle
    })
    .await;
    // The other client's one command went through the test's command subscriber too.
    commands.lock().unwrap().retain(|c| c.token != grant.token);

    let r = resume(&node, "right").await.unwrap();
    assert!(r.was_paused, "{r:?}");
    assert_eq!(r.owner, label);
    // Anchored at the arm's measured pose (the arm rests: a state of the arm's own says so).
    let (dm, drad) = apart(&r.pose, &free.pose);
    assert!(dm < 1e-9 && drad < 1e-9, "{dm} m {drad} rad");
    assert!(r.state_sequence > free.sequence);
    let t0 = Instant::now();
    while commands.lock().unwrap().len() < sent_before + 1000 {
        assert!(t0.elapsed() < LONG, "no commands after the resume");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // The new stream's statistics start with its lease.
    let after = wait_for(&node, "right", |s| {
        s.owner.as_deref() == Some(label)
            && s.status == ArmStatus::Following
            && s.stream.is_some_and(|x| x.executed > 500)
    })
    .await;
    assert_eq!(after.error, None, "{after:?}");
    let cmds = commands.lock().unwrap().clone();
    let first = &cmds[sent_before];
    assert!(
        r.setpoint_sequence.is_some_and(|s| first.sequence > s),
        "{r:?} {}",
        first.sequence
    );
    // The arm's own start tolerance is 1e-4 m / 1e-3 rad; the first command is the pose itself.
    let (fm, frad) = apart(&first.pose, &r.pose);
    assert!(
        fm < 1e-9 && frad < 1e-9,
        "first command {fm} m / {frad} rad off"
    );
    // A second resume while streaming changes nothing.
    let again = resume(&node, "right").await.unwrap();
    assert!(!again.was_paused);
    let later = state(&node, "right").await;
    assert_eq!(later.error, None, "{later:?}");
    assert_eq!(later.refused_commands, free.refused_commands);
    println!(
        "latched {:?} while paused: resume refused with {} until reset, then accepted",
        latched.error, refused.code
    );
    println!(
        "stall: {} commands before it ({} delivered after it), arm at rest {:.2} mm from the last one; {paused_setpoints} set-points \
         and 0 commands while paused; resumed at the arm's pose (state {}), first command #{} {fm:.1e} m off; \
         {} commands executed after it, no error",
        sent_before,
        late.len(),
        rest_m * 1e3,
        r.state_sequence,
        first.sequence,
        after.stream.map_or(0, |x| x.executed)
    );
    assert!(mocap.stop() > 0);
    drop(child);
    node.shutdown.cancel();
    within(arm).await.unwrap().unwrap();
    within(node.close()).await.unwrap();
}
