//! The arm service in-process on Zenoh (one loopback session, multicast scouting off): lease,
//! watchdog, control queryable. Every await is time-limited.

use dqdmp_arm::ArmServiceConfig;
use dqdmp_arm::panda::{PANDA_JOINT_LIMITS, Q_READY};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::Vector3;
use dqdmp_msgs::{
    ArmCommand, ArmControlOp, ArmControlReply, ArmState, ArmStatus, LeaseToken, MoveToJoints,
    decode, encode, encoding,
};
use std::time::Duration;

mod common;
use common::{Bench, within};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_owner_at_a_time_and_the_lease_expires_when_silent() {
    let b = Bench::start(ArmServiceConfig::default()).await;
    let s0 = b.state("right").await;
    assert_eq!(s0.status, ArmStatus::Idle);
    assert_eq!(s0.owner, None);
    let p0 = s0.pose;
    // The world-frame pose: base (0, −0.5, 1) + ready TCP (0.3069, 0, 0.4869).
    assert!((p0.translation() - Vector3::new(0.3069, -0.5, 1.4869)).amax() < 6e-5);
    // A 1 kHz stream: every sequence up to the sender's millisecond clock (the protocol: one
    // sequence step per control period), whatever this task's wake-ups.
    let start = tokio::time::Instant::now();
    let mut last = 0;
    while last < 40 {
        let now = (start.elapsed().as_millis() as u64 + 1).min(40);
        for seq in last + 1..=now {
            b.send("right", "teleop/a", seq, &p0).await;
            if seq % 8 == 0 {
                b.send("right", "skill/b", seq, &p0).await;
            }
        }
        last = last.max(now);
        tokio::time::sleep(Duration::from_micros(500)).await;
    }
    let s = b.wait_for("right", |s| s.refused_commands >= 5).await;
    assert_eq!(s.owner.as_deref(), Some("teleop/a"));
    assert_eq!(s.refused_commands, 5, "exactly the other owner's commands");
    assert_eq!(s.error, None);
    // The left arm is untouched.
    let l = b.state("left").await;
    assert_eq!((l.owner, l.refused_commands), (None, 0));
    // While leased, a joint move is refused.
    let mv = encode(&MoveToJoints {
        q: Q_READY,
        speed_scale: 0.5,
    })
    .expect("encodes");
    let r = b
        .control("right", ArmControlOp::MoveToJoints, Some(mv))
        .await;
    assert_eq!(r.expect_err("leased").code, "arm_leased");
    // Silence: the lease (200 ms) expires; the other owner takes over from the current pose.
    let s = b.wait_for("right", |s| s.owner.is_none()).await;
    assert_eq!(s.status, ArmStatus::Idle);
    for seq in 100..110 {
        b.send("right", "skill/b", seq, &s.pose).await;
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    let s = b.wait_for("right", |s| s.owner.is_some()).await;
    assert_eq!(s.owner.as_deref(), Some("skill/b"));
    assert_eq!(s.refused_commands, 5);
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watchdog_stops_a_silent_owner_without_a_jump() {
    let b = Bench::start(ArmServiceConfig::default()).await;
    let p0 = b.state("left").await.pose;
    let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::<ArmState>::new()));
    let sink = seen.clone();
    let sub = within(
        b.node
            .session
            .declare_subscriber(b.keys().arm_state("left").expect("key"))
            .callback(move |sample| {
                let s: ArmState = decode(&sample.payload().to_bytes()).expect("state decodes");
                sink.lock().expect("lock").push(s);
            }),
    )
    .await
    .expect("subscriber");
    // A 0.1 m quintic along world y over 1 s, cut off after 0.4 s (moving at ≈ 0.13 m/s).
    // Every sequence up to the sender's millisecond clock plus 20 ms of lead: a late wake-up
    // of this task sends the missed samples in a burst, which the arm's jitter buffer spreads
    // over their ticks.
    let start = tokio::time::Instant::now();
    let mut last = 0;
    while last < 400 {
        let now = (start.elapsed().as_millis() as u64 + 21).min(400);
        for seq in last + 1..=now {
            let tau = (seq - 1) as f64 / 1000.0;
            let s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
            let pose = Udq::from_translation(&Vector3::new(0.0, 0.1 * s, 0.0)) * p0;
            b.send("left", "teleop/x", seq, &pose).await;
        }
        last = last.max(now);
        tokio::time::sleep(Duration::from_micros(500)).await;
    }
    let s = b.wait_for("left", |s| s.status == ArmStatus::Idle).await;
    assert_eq!(s.error, None, "{s:?}");
    assert!(
        s.pose.translation().y - p0.translation().y > 0.01,
        "it moved"
    );
    // Every published state, in order: the stop is continuous within the joint limits.
    drop(sub);
    let states = seen.lock().expect("lock").clone();
    assert!(states.len() > 300, "{} states", states.len());
    assert!(states.iter().any(|s| s.status == ArmStatus::Stopping));
    let dt = 1e-3;
    let mut checked = 0;
    for w in states.windows(3) {
        if w[1].sequence != w[0].sequence + 1 || w[2].sequence != w[1].sequence + 1 {
            continue; // a dropped sample (congestion control Drop) or a query in between
        }
        for i in 0..7 {
            let v1 = (w[1].q[i] - w[0].q[i]) / dt;
            let v2 = (w[2].q[i] - w[1].q[i]) / dt;
            assert!(v2.abs() <= PANDA_JOINT_LIMITS.dq_max[i]);
            assert!(
                ((v2 - v1) / dt).abs() <= PANDA_JOINT_LIMITS.ddq_max[i] * 1.0001,
                "joint {i} accel"
            );
        }
        checked += 1;
    }
    assert!(checked > 200);
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn control_queryable_moves_resets_and_refuses_bad_requests() {
    let b = Bench::start(ArmServiceConfig::default()).await;
    // A first command 1 cm away from the pose: start_pose_invalid, latched.
    let p0 = b.state("right").await.pose;
    let far = Udq::from_translation(&Vector3::new(0.01, 0.0, 0.0)) * p0;
    b.send("right", "teleop/a", 1, &far).await;
    let s = b.wait_for("right", |s| s.error.is_some()).await;
    assert_eq!(
        s.error.as_deref(),
        Some("cartesian_position_motion_generator_start_pose_invalid")
    );
    assert_eq!(s.status, ArmStatus::Error);
    assert_eq!(s.refused_commands, 1);
    // Garbage on the command key is refused and counted, nothing else.
    let key = b.keys().arm_command("right").expect("key");
    within(b.node.session.put(key, vec![1u8, 2, 3]))
        .await
        .expect("put");
    let s = b.wait_for("right", |s| s.refused_commands == 2).await;
    assert_eq!(
        s.error.as_deref(),
        Some("cartesian_position_motion_generator_start_pose_invalid")
    );
    // Reset clears the error.
    match b.control("right", ArmControlOp::Reset, None).await {
        Ok(ArmControlReply::Accepted { message }) => {
            assert!(message.contains("start_pose_invalid"), "{message}")
        }
        other => panic!("{other:?}"),
    }
    let s = b.wait_for("right", |s| s.owner.is_none()).await;
    assert_eq!(s.error, None);
    assert_eq!(s.status, ArmStatus::Idle);
    // Joint moves: bad requests are refused with a reason; a good one reaches its goal.
    let r = b.control("right", ArmControlOp::MoveToJoints, None).await;
    assert_eq!(r.expect_err("no payload").code, "invalid_request");
    let mut bad = Q_READY;
    bad[3] = 0.5;
    let r = b
        .control(
            "right",
            ArmControlOp::MoveToJoints,
            Some(
                encode(&MoveToJoints {
                    q: bad,
                    speed_scale: 0.5,
                })
                .expect("enc"),
            ),
        )
        .await;
    assert_eq!(r.expect_err("outside limits").code, "invalid_request");
    let goal = [0.2, -0.6, 0.1, -2.2, 0.0, 1.7, 0.6];
    let r = b
        .control(
            "right",
            ArmControlOp::MoveToJoints,
            Some(
                encode(&MoveToJoints {
                    q: goal,
                    speed_scale: 1.0,
                })
                .expect("enc"),
            ),
        )
        .await;
    assert!(matches!(r, Ok(ArmControlReply::Accepted { .. })), "{r:?}");
    let moving = b.state("right").await;
    assert_eq!(moving.status, ArmStatus::MovingJoints);
    let s = b.wait_for("right", |s| s.status == ArmStatus::Idle).await;
    assert_eq!(s.q, goal);
    // An unknown arm has no queryable: no reply at all.
    assert!(
        b.try_control("middle", ArmControlOp::State, None)
            .await
            .is_none()
    );
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_broken_pose_in_a_leased_stream_latches_invalid_frame_on_its_tick() {
    // A long jitter buffer, so that all six commands are there before the first one runs
    // whatever the machine's load: the broken one still waits for its own tick. A long lease,
    // so that the stop below still finds it however late this test gets to send it.
    let b = Bench::start(ArmServiceConfig {
        jitter_buffer_ms: 300,
        lease_timeout_ms: 10_000,
        ..ArmServiceConfig::default()
    })
    .await;
    let p0 = b.state("right").await.pose;
    for seq in 1..=5 {
        b.send("right", "teleop/a", seq, &p0).await;
    }
    // The next command with its pose's real part scaled to norm 2: decodes as bytes but not as
    // a unit dual quaternion. The f64s of the pose follow the header fields in postcard.
    let cmd = ArmCommand {
        token: b.token("right", "teleop/a").await,
        sequence: 6,
        time_ns: 1,
        pose: p0,
        velocity: None,
    };
    let mut bytes = encode(&cmd).expect("encodes");
    let first = p0.to_array()[0].to_le_bytes();
    let at = bytes
        .windows(8)
        .position(|w| w == first)
        .expect("pose bytes present");
    for k in 0..4 {
        let range = at + 8 * k..at + 8 * k + 8;
        let v = f64::from_le_bytes(bytes[range.clone()].try_into().expect("8 bytes")) * 2.0;
        bytes[range].copy_from_slice(&v.to_le_bytes());
    }
    let key = b.keys().arm_command("right").expect("key");
    within(
        b.node
            .session
            .put(key, bytes)
            .encoding(encoding::<ArmCommand>()),
    )
    .await
    .expect("put");
    // Not on arrival: the five commands before it are still to run.
    let early = b.state("right").await;
    assert_eq!(early.error, None, "{early:?}");
    let s = b.wait_for("right", |s| s.error.is_some()).await;
    assert_eq!(
        s.error.as_deref(),
        Some("cartesian_position_motion_generator_invalid_frame")
    );
    assert_eq!(
        s.error_sequence,
        Some(6),
        "the broken command's own sequence"
    );
    assert_eq!(s.stream.map(|st| st.executed), Some(5), "{s:?}");
    assert_eq!(s.refused_commands, 1);
    // The safe order after an error: stop (the lease outlives the error), reset, lease again.
    let stop = b.stop_request("right", "teleop/a");
    match b.control("right", ArmControlOp::Stop, stop).await {
        Ok(ArmControlReply::Accepted { message }) => assert_eq!(
            message,
            "the stream had already failed at command 6 with cartesian_position_motion_generator_invalid_frame after 5 executed commands; 0 buffered commands dropped, lease freed (reset before the next motion)"
        ),
        other => panic!("{other:?}"),
    }
    match b.control("right", ArmControlOp::Reset, None).await {
        Ok(ArmControlReply::Accepted { message }) => assert_eq!(
            message,
            "cleared cartesian_position_motion_generator_invalid_frame (latched by command 6)"
        ),
        other => panic!("{other:?}"),
    }
    let s = b.state("right").await;
    assert_eq!((s.error, s.error_sequence, s.owner), (None, None, None));
    b.stop().await;
}

/// How a test sender misbehaves.
#[derive(Clone, Copy)]
struct Sender {
    /// Samples sent ahead of the sender's clock.
    lead: u64,
    /// Every `.0` ms the sender stalls for `.1` ms, then sends what it owes in a burst.
    stall: Option<(u64, u64)>,
    /// Sequences never sent (lost).
    lose: fn(u64) -> bool,
}

/// Streams `poses` (sample `k` has sequence `k + 1`) from a plain thread, on the sender's own
/// millisecond clock, as a 1 kHz client would.
fn spawn_sender(
    b: &Bench,
    arm: &str,
    token: LeaseToken,
    poses: Vec<Udq>,
    how: Sender,
) -> std::thread::JoinHandle<()> {
    use zenoh::Wait;
    let session = b.node.session.clone();
    let key = b.keys().arm_command(arm).expect("key");
    std::thread::spawn(move || {
        let start = std::time::Instant::now();
        let n = poses.len() as u64;
        let mut next = 0u64;
        let mut stalled_at = 0u64;
        while next < n {
            let now = start.elapsed().as_millis() as u64;
            if let Some((every, pause)) = how.stall
                && now >= stalled_at + every
            {
                stalled_at = now;
                std::thread::sleep(Duration::from_millis(pause));
            }
            let upto = (start.elapsed().as_millis() as u64 + 1 + how.lead).min(n);
            while next < upto {
                let sequence = next + 1;
                if !(how.lose)(sequence) {
                    let cmd = ArmCommand {
                        token,
                        sequence,
                        time_ns: dqdmp_msgs::unix_ns(),
                        pose: poses[next as usize],
                        velocity: None,
                    };
                    session
                        .put(&key, encode(&cmd).expect("encodes"))
                        .encoding(encoding::<ArmCommand>())
                        .wait()
                        .expect("put");
                }
                next += 1;
            }
            std::thread::sleep(Duration::from_micros(300));
        }
    })
}

/// Joint velocities and accelerations between consecutive published states stay within the
/// Panda's limits; returns how many triples were checked.
fn assert_continuous(states: &[ArmState]) -> usize {
    let dt = 1e-3;
    let mut checked = 0;
    for w in states.windows(3) {
        if w[1].sequence != w[0].sequence + 1 || w[2].sequence != w[1].sequence + 1 {
            continue;
        }
        for i in 0..7 {
            let v1 = (w[1].q[i] - w[0].q[i]) / dt;
            let v2 = (w[2].q[i] - w[1].q[i]) / dt;
            assert!(
                v2.abs() <= PANDA_JOINT_LIMITS.dq_max[i] * 1.0001,
                "joint {i} speed"
            );
            assert!(
                ((v2 - v1) / dt).abs() <= PANDA_JOINT_LIMITS.ddq_max[i] * 1.0001,
                "joint {i} accel {} at state {}",
                (v2 - v1) / dt,
                w[2].sequence
            );
        }
        checked += 1;
    }
    checked
}

fn record(
    b: &Bench,
    arm: &str,
) -> (
    zenoh::pubsub::Subscriber<()>,
    std::sync::Arc<std::sync::Mutex<Vec<ArmState>>>,
) {
    let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::<ArmState>::new()));
    let sink = seen.clone();
    use zenoh::Wait;
    let sub = b
        .node
        .session
        .declare_subscriber(b.keys().arm_state(arm).expect("key"))
        .callback(move |sample| {
            let s: ArmState = decode(&sample.payload().to_bytes()).expect("state decodes");
            sink.lock().expect("lock").push(s);
        })
        .wait()
        .expect("subscriber");
    (sub, seen)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalling_bursty_sender_is_executed_on_its_own_ticks() {
    let b = Bench::start(ArmServiceConfig::default()).await;
    let p0 = b.state("right").await.pose;
    // A 0.1 m quintic along world x in 0.6 s, then 50 samples at rest. The sender streams
    // 40 ms ahead and stalls for 10 ms every 50 ms, then catches up in a burst.
    let n = 650;
    let poses: Vec<Udq> = (0..n)
        .map(|k| {
            let tau = (k as f64 / 600.0).min(1.0);
            let s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
            Udq::from_translation(&Vector3::new(0.1 * s, 0.0, 0.0)) * p0
        })
        .collect();
    let goal = poses[n - 1];
    let (sub, seen) = record(&b, "right");
    let how = Sender {
        lead: 40,
        stall: Some((50, 10)),
        lose: |_| false,
    };
    let sender = spawn_sender(
        &b,
        "right",
        b.token("right", "skill/bursty").await,
        poses,
        how,
    );
    tokio::task::spawn_blocking(move || sender.join().expect("sender"))
        .await
        .expect("joined");
    // The arm finishes the buffered samples, then its watchdog stops it at the goal.
    let s = b
        .wait_for("right", |s| {
            s.stream_sequence.is_none()
                && s.stream.is_some_and(|st| st.received + st.late == n as u64)
        })
        .await;
    assert_eq!(s.error, None, "{s:?}");
    let st = s.stream.expect("stream statistics");
    // Every sample is accounted for, and every one that came before its tick ran on it; the
    // arrivals came with gaps of at least the stall. (Whether a sample came in time depends on
    // how this machine scheduled the sender, so the late ones are counted, not forbidden.)
    assert_eq!(st.received + st.late, n as u64, "{st:?}");
    assert_eq!(st.executed, st.received, "{st:?}");
    assert!(st.bridged_ticks <= st.late, "{st:?}");
    assert!(st.max_arrival_gap_ms > 5.0, "{st:?}");
    println!(
        "bursty sender: {} of {n} in time, {} late, {} bridged, min margin {:.2} ms",
        st.executed, st.late, st.bridged_ticks, st.min_margin_ms
    );
    let s = b.wait_for("right", |s| s.status == ArmStatus::Idle).await;
    assert!(
        (s.pose.translation() - goal.translation()).norm() < 1e-4,
        "{:?} vs {:?}",
        s.pose.translation(),
        goal.translation()
    );
    drop(sub);
    let states = seen.lock().expect("lock").clone();
    // Sub-millimetre tracking all along, and a continuous motion within the joint limits.
    let streaming: Vec<&ArmState> = states
        .iter()
        .filter(|s| s.stream_sequence.is_some())
        .collect();
    assert!(streaming.len() > 500, "{}", streaming.len());
    let worst = streaming
        .iter()
        .map(|s| s.tracking_error_m)
        .fold(0.0, f64::max);
    assert!(worst < 1e-4, "tracking {worst}");
    // The sequences advance one per tick: states in order carry consecutive stream positions.
    for w in streaming.windows(2) {
        if w[1].sequence == w[0].sequence + 1 {
            assert_eq!(w[1].stream_sequence, w[0].stream_sequence.map(|q| q + 1));
        }
    }
    assert!(assert_continuous(&states) > 400);
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_that_keeps_losing_commands_aborts_with_communication_constraints_violation() {
    let b = Bench::start(ArmServiceConfig::default()).await;
    let p0 = b.state("left").await.pose;
    // Every third command lost: the success rate over 100 ticks falls to 2/3.
    let how = Sender {
        lead: 20,
        stall: None,
        lose: |q| q % 3 == 0,
    };
    let sender = spawn_sender(
        &b,
        "left",
        b.token("left", "teleop/lossy").await,
        vec![p0; 400],
        how,
    );
    let s = b.wait_for("left", |s| s.error.is_some()).await;
    assert_eq!(
        s.error.as_deref(),
        Some("communication_constraints_violation")
    );
    let st = s.stream.expect("stream statistics");
    assert!(st.min_success_rate < 0.8, "{st:?}");
    // 21 of the last 100 ticks lost: one bridged tick at a time.
    assert!(st.bridged_ticks >= 21, "{st:?}");
    assert_eq!(st.max_bridged_run, 1, "{st:?}");
    tokio::task::spawn_blocking(move || sender.join().expect("sender"))
        .await
        .expect("joined");
    b.stop().await;
}

/// Streams `poses[k]` as sequence `k`, `lead` samples ahead of its millisecond clock, until
/// done or `halt` is set (a cancelled execution); returns how many it sent.
fn spawn_halting_sender(
    b: &Bench,
    arm: &str,
    token: LeaseToken,
    poses: Vec<Udq>,
    lead: u64,
    halt: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<u64> {
    use zenoh::Wait;
    let session = b.node.session.clone();
    let key = b.keys().arm_command(arm).expect("key");
    std::thread::spawn(move || {
        let start = std::time::Instant::now();
        let n = poses.len() as u64;
        let mut next = 0u64;
        while next < n && !halt.load(std::sync::atomic::Ordering::SeqCst) {
            let upto = (start.elapsed().as_millis() as u64 + 1 + lead).min(n);
            while next < upto {
                let cmd = ArmCommand {
                    token,
                    sequence: next,
                    time_ns: dqdmp_msgs::unix_ns(),
                    pose: poses[next as usize],
                    velocity: None,
                };
                session
                    .put(&key, encode(&cmd).expect("encodes"))
                    .encoding(encoding::<ArmCommand>())
                    .wait()
                    .expect("put");
                next += 1;
            }
            std::thread::sleep(Duration::from_micros(300));
        }
        next
    })
}

/// A quintic of `dist` m along world x over `n` samples from `p0`.
fn quintic_x(p0: &Udq, dist: f64, n: usize) -> Vec<Udq> {
    (0..n)
        .map(|k| {
            let tau = k as f64 / (n - 1) as f64;
            let s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
            Udq::from_translation(&Vector3::new(dist * s, 0.0, 0.0)) * *p0
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_owners_stop_drops_the_buffer_and_brakes_within_the_limits() {
    let b = Bench::start(ArmServiceConfig::default()).await;
    let p0 = b.state("right").await.pose;
    // 0.2 m in 2 s, streamed 250 ms ahead like an execution; stopped near the peak speed.
    let poses = quintic_x(&p0, 0.2, 2000);
    let (sub, seen) = record(&b, "right");
    let halt = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sender = spawn_halting_sender(
        &b,
        "right",
        b.token("right", "skill/stopper").await,
        poses.clone(),
        250,
        halt.clone(),
    );
    b.wait_for("right", |s| s.stream_sequence.is_some_and(|q| q >= 800))
        .await;
    // As an execution cancels: stop sending, then stop the arm.
    halt.store(true, std::sync::atomic::Ordering::SeqCst);
    let sent = tokio::task::spawn_blocking(move || sender.join().expect("sender"))
        .await
        .expect("joined");
    let before = b.state("right").await;
    let q_before = before.stream_sequence.expect("streaming");
    let r = b
        .control(
            "right",
            ArmControlOp::Stop,
            b.stop_request("right", "skill/stopper"),
        )
        .await;
    assert!(matches!(r, Ok(ArmControlReply::Accepted { .. })), "{r:?}");
    // A command of the stopped lease still in flight is refused: its token is dead.
    b.send(
        "right",
        "skill/stopper",
        sent,
        &poses[(sent as usize).min(poses.len() - 1)],
    )
    .await;
    let rest = b.wait_for("right", |s| s.status == ArmStatus::Idle).await;
    assert!(rest.refused_commands > before.refused_commands, "{rest:?}");
    assert_eq!(rest.error, None, "{rest:?}");
    assert_eq!(rest.owner, None, "the lease is free");
    assert_eq!(rest.stream_sequence, None);
    assert_eq!(rest.dq, [0.0; 7]);
    drop(sub);
    let states = seen.lock().expect("lock").clone();
    assert!(states.iter().all(|s| s.error.is_none()));
    // The buffer was dropped: the arm executed only up to a few ticks after the stop, not the
    // 250 samples of lead it had been sent.
    let st = rest.stream.expect("statistics of the stopped stream");
    assert_eq!(st.received, sent, "{st:?}");
    let q_last = states
        .iter()
        .filter_map(|s| s.stream_sequence)
        .max()
        .expect("streamed");
    assert!(q_last >= q_before, "{q_last} vs {q_before}");
    assert!(q_last + 150 < sent, "stopped at {q_last}, {sent} sent");
    assert!(st.executed + 150 < st.received, "{st:?}");
    // It came to rest near where it was at the stop, far short of the last buffered pose.
    let x = |p: &Udq| p.translation().x;
    let travelled_after = x(&rest.pose) - x(&poses[q_last as usize]);
    let buffered_ahead = x(&poses[sent as usize - 1]) - x(&poses[q_last as usize]);
    assert!(
        (0.0..0.3 * buffered_ahead).contains(&travelled_after),
        "braked over {travelled_after} m; the buffer held {buffered_ahead} m more"
    );
    // Continuous within the joint limits; the stop is the watchdog's jerk-limited brake.
    let stopping: Vec<&ArmState> = states
        .iter()
        .filter(|s| s.status == ArmStatus::Stopping)
        .collect();
    assert!(stopping.len() > 5, "{} stopping states", stopping.len());
    let peak = stopping[0].dq.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(peak > 0.05, "it was moving when stopped: {peak} rad/s");
    assert!(assert_continuous(&states) > 500);
    let first_stop = states
        .iter()
        .position(|s| s.status == ArmStatus::Stopping)
        .expect("stopping");
    let at_rest = states[first_stop..]
        .iter()
        .position(|s| s.status == ArmStatus::Idle)
        .expect("idle");
    println!(
        "stop at sequence {q_last} (state before the query at {q_before}), {} buffered commands dropped, braking {at_rest} published states (1 kHz ticks) from {peak:.3} rad/s over {:.1} mm",
        st.received - st.executed,
        travelled_after * 1e3
    );
    // Anyone else may take the free lease.
    b.send("right", "teleop/next", 1, &rest.pose).await;
    b.wait_for("right", |s| s.owner.as_deref() == Some("teleop/next"))
        .await;
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stop_from_another_owner_is_refused_and_the_stream_goes_on() {
    let b = Bench::start(ArmServiceConfig::default()).await;
    // Nobody holds the lease: nothing to stop, and that is no error.
    let r = b
        .control(
            "left",
            ArmControlOp::Stop,
            b.stop_request("left", "teleop/b"),
        )
        .await;
    assert!(matches!(r, Ok(ArmControlReply::Accepted { .. })), "{r:?}");
    match b.control("left", ArmControlOp::Stop, None).await {
        Err(e) => assert_eq!(e.code, "invalid_request"),
        other => panic!("{other:?}"),
    }
    // A version 1 stop (an owner string), and a truncated token.
    let bad = vec![1u8, 9, b'a', b' ', b'b', b'c', b'd', b'e', b'f', b'g'];
    match b.control("left", ArmControlOp::Stop, Some(bad)).await {
        Err(e) => assert_eq!(e.code, "invalid_request"),
        other => panic!("{other:?}"),
    }
    let bad = vec![2u8, 1, 2, 3];
    match b.control("left", ArmControlOp::Stop, Some(bad)).await {
        Err(e) => assert_eq!(e.code, "invalid_request"),
        other => panic!("{other:?}"),
    }
    let p0 = b.state("left").await.pose;
    let n = 800;
    let poses = quintic_x(&p0, 0.05, n);
    let halt = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sender = spawn_halting_sender(
        &b,
        "left",
        b.token("left", "skill/a").await,
        poses.clone(),
        250,
        halt,
    );
    let s = b
        .wait_for("left", |s| s.stream_sequence.is_some_and(|q| q >= 100))
        .await;
    match b
        .control(
            "left",
            ArmControlOp::Stop,
            b.stop_request("left", "teleop/b"),
        )
        .await
    {
        Err(e) => {
            assert_eq!(e.code, "arm_leased");
            assert!(e.message.contains("skill/a"), "{}", e.message);
        }
        other => panic!("{other:?}"),
    }
    // The stream runs to its end on its own ticks.
    let done = b
        .wait_for("left", |st| {
            st.stream.is_some_and(|x| x.executed == n as u64)
        })
        .await;
    assert!(
        done.stream_sequence
            .is_none_or(|q| q > s.stream_sequence.unwrap_or(0))
    );
    assert_eq!(done.error, None);
    assert_eq!(
        tokio::task::spawn_blocking(move || sender.join().expect("sender"))
            .await
            .expect("joined"),
        n as u64
    );
    let rest = b.wait_for("left", |s| s.status == ArmStatus::Idle).await;
    assert!((rest.pose.translation() - poses[n - 1].translation()).norm() < 1e-4);
    b.stop().await;
}

/// `control/info` tells a client where each arm stands and how it starts, before it streams.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn info_gives_each_arms_base_pose_and_start_configuration() {
    let mut cfg = ArmServiceConfig {
        state_rate_hz: 250.0,
        ..ArmServiceConfig::default()
    };
    let mut q = dqdmp_panda::panda::Q_READY;
    q[0] = 0.3;
    cfg.arms.left.arm.initial_q = q;
    let b = Bench::start(cfg).await;
    for (arm, y, q0) in [("right", -0.5, 0.0), ("left", 0.5, 0.3)] {
        let info = match b.control(arm, ArmControlOp::Info, None).await {
            Ok(ArmControlReply::Info(i)) => i,
            other => panic!("not an info: {other:?}"),
        };
        let base = info.base_pose;
        assert!(
            (base.translation() - Vector3::new(0.0, y, 1.0)).norm() < 1e-15,
            "{arm}"
        );
        assert!(base.rotation().angle() < 1e-15);
        assert_eq!(info.initial_q[0], q0);
        assert_eq!(&info.initial_q[1..], &dqdmp_panda::panda::Q_READY[1..]);
        assert!(
            info.flange_t_ee
                .dist_up_to_sign(&dqdmp_panda::panda::hand_tcp())
                < 1e-15
        );
        assert_eq!(
            (
                info.lease_timeout_ms,
                info.jitter_buffer_ms,
                info.max_lead_ms
            ),
            (200, 5, 500)
        );
        assert_eq!(info.state_rate_hz, 250.0);
        // What a client computes from it is what the arm reports: world_T_base · FK(q0) · F_T_EE.
        let st = b.state(arm).await;
        assert_eq!(st.q, info.initial_q);
        let fk = base * dqdmp_panda::panda::fk_ee(&info.initial_q.into(), &info.flange_t_ee);
        assert!(fk.dist_up_to_sign(&st.pose) < 1e-12, "{arm}");
    }
    b.stop().await;
}

#[test]
fn service_config_parses_from_toml_with_defaults() {
    let cfg: ArmServiceConfig = toml::from_str(
        r#"
        state_rate_hz = 250.0
        [arms.right]
        base_position = [0.0, -0.6, 0.9]
        [arms.left.arm]
        watchdog_timeout = 0.05
        "#,
    )
    .expect("parses");
    assert_eq!(cfg.state_rate_hz, 250.0);
    assert_eq!(cfg.arms.right.base_position, [0.0, -0.6, 0.9]);
    assert_eq!(cfg.arms.left.base_position, [0.0, 0.5, 1.0]);
    assert_eq!(cfg.arms.left.arm.watchdog_timeout, 0.05);
    assert_eq!(cfg.arms.right.arm.watchdog_timeout, 0.02);
    assert!(toml::from_str::<ArmServiceConfig>("bogus = 1").is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_owner_of_both_arms_is_braked_along_the_buffered_paths() {
    let b = Bench::start(ArmServiceConfig::default()).await;
    let (l0, r0) = (b.state("left").await.pose, b.state("right").await.pose);
    // Both arms 0.2 m along world x in 2 s with the same profile, as two arms carrying one
    // object: their relative pose is the same all along the path, `l0* r0`.
    let (pl, pr) = (quintic_x(&l0, 0.2, 2000), quintic_x(&r0, 0.2, 2000));
    let want = l0.conj() * r0;
    let ((sub_l, seen_l), (sub_r, seen_r)) = (record(&b, "left"), record(&b, "right"));
    let halt = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let owner = "skill/held";
    let senders = [
        spawn_halting_sender(
            &b,
            "left",
            b.token("left", owner).await,
            pl.clone(),
            250,
            halt.clone(),
        ),
        spawn_halting_sender(
            &b,
            "right",
            b.token("right", owner).await,
            pr.clone(),
            250,
            halt.clone(),
        ),
    ];
    b.wait_for("right", |s| s.stream_sequence.is_some_and(|q| q >= 700))
        .await;
    // The sender dies: no stop, no release, the buffers hold 250 ms of moving path.
    halt.store(true, std::sync::atomic::Ordering::SeqCst);
    let mut sent = Vec::new();
    for s in senders {
        sent.push(
            tokio::task::spawn_blocking(move || s.join().expect("sender"))
                .await
                .expect("joined"),
        );
    }
    let rest_l = b.wait_for("left", |s| s.status == ArmStatus::Idle).await;
    let rest_r = b.wait_for("right", |s| s.status == ArmStatus::Idle).await;
    drop((sub_l, sub_r));
    for (arm, rest, n, path, states) in [
        ("left", &rest_l, sent[0], &pl, seen_l.clone()),
        ("right", &rest_r, sent[1], &pr, seen_r.clone()),
    ] {
        let states = states.lock().expect("lock").clone();
        assert!(states.iter().all(|s| s.error.is_none()), "{arm}");
        assert_eq!(rest.error, None, "{arm}: {rest:?}");
        let q_last = states
            .iter()
            .filter_map(|s| s.stream_sequence)
            .max()
            .expect("streamed");
        // Braked on the path: the ticks ran on past the last buffered sequence while the
        // poses slowed down along the path, never beyond its last buffered pose (the old
        // watchdog extrapolated past it for 20 ms before braking on its own).
        assert!(q_last >= n, "{arm}: stream up to {q_last}, {n} sent");
        let x = |p: &Udq| p.translation().x;
        assert!(
            x(&rest.pose) <= x(&path[n as usize - 1]) + 1e-4,
            "{arm}: {} vs {}",
            x(&rest.pose),
            x(&path[n as usize - 1])
        );
        assert!(assert_continuous(&states) > 500, "{arm}");
        println!(
            "{arm}: {n} sent, stream ran to {q_last}, at rest {:.2} mm short of the last buffered pose",
            (x(&path[n as usize - 1]) - x(&rest.pose)) * 1e3
        );
    }
    // The relative pose of the two arms, tick by tick (paired by the sequence each ran),
    // from the halt to rest.
    let by_seq = |v: &[ArmState]| -> std::collections::BTreeMap<u64, Udq> {
        v.iter()
            .filter_map(|s| Some((s.stream_sequence?, s.pose)))
            .collect()
    };
    let (ls, rs) = (
        seen_l.lock().expect("lock").clone(),
        seen_r.lock().expect("lock").clone(),
    );
    let (lm, rm) = (by_seq(&ls), by_seq(&rs));
    let (mut dm, mut dr, mut n) = (0.0f64, 0.0f64, 0);
    for (q, l) in lm.range(700..) {
        let Some(r) = rm.get(q) else { continue };
        let (p, a) = dqdmp_panda::checks::pose_difference(&want, &(l.conj() * *r));
        dm = dm.max(p.norm());
        dr = dr.max(a.norm());
        n += 1;
    }
    println!("relative pose from the halt to rest over {n} ticks: {dm:.3e} m, {dr:.3e} rad");
    assert!(n > 200, "{n} paired ticks");
    assert!(dm <= 1e-4 && dr <= 1e-3, "{dm} m, {dr} rad");
    b.stop().await;
}
