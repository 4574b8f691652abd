//! Hostile input on every key the arm service listens to, while a lease holder streams: random,
//! truncated, oversized, wrong-version and forged commands, and the same on every control
//! operation. Each is a counted drop or an error reply; the holder's stream runs to its end on
//! its own ticks, nothing latches, the lease stays the holder's, memory stays bounded.

mod common;

use common::{Bench, made_up, within};
use dqdmp_arm::ArmServiceConfig;
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::Vector3;
use dqdmp_msgs::{
    ArmCommand, ArmControlOp, ArmControlReply, ArmStatus, LeaseRequest, LeaseToken, StopRequest,
    encode, encoding,
};

use std::time::Duration;

/// A small deterministic generator (xorshift64*), so a failure replays.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn bytes(&mut self, max: usize) -> Vec<u8> {
        let n = (self.next() as usize) % (max + 1);
        (0..n).map(|_| self.next() as u8).collect()
    }
}

fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        })
        .unwrap_or(0)
}

/// The payloads an attacker or a broken client sends on the command key, none of them the
/// holder's: (what, bytes).
fn command_corpus(valid: &ArmCommand) -> Vec<(String, Vec<u8>)> {
    let good = encode(valid).expect("encodes");
    let mut out = Vec::new();
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    for i in 0..200 {
        out.push((format!("random {i}"), rng.bytes(300)));
    }
    // Every prefix but the whole: the token of a truncated one is the forger's, so none may
    // latch anything even where it is readable.
    for cut in 0..good.len() {
        out.push((format!("truncated at {cut}"), good[..cut].to_vec()));
    }
    out.push(("oversized".into(), vec![2u8; 300 * 1024]));
    for v in [0u8, 1, 3, 255] {
        let mut b = good.clone();
        b[0] = v;
        out.push((format!("version {v}"), b));
    }
    let mut trailing = good.clone();
    trailing.push(0);
    out.push(("trailing byte".into(), trailing));
    // A forged token, with the highest sequence: before the fix one such command locked the
    // holder out.
    out.push(("forged max sequence".into(), good.clone()));
    // A forged token with a pose that is not a unit dual quaternion: undecodable, and not the
    // holder's, so no invalid_frame latch.
    let first = valid.pose.to_array()[0].to_le_bytes();
    let mut broken = good.clone();
    let at = broken
        .windows(8)
        .position(|w| w == first)
        .expect("pose bytes present");
    broken[at..at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
    out.push(("forged NaN pose".into(), broken));
    out
}

async fn put(b: &Bench, arm: &str, bytes: Vec<u8>) {
    let key = b.keys().arm_command(arm).expect("key");
    within(
        b.node
            .session
            .put(key, bytes)
            .encoding(encoding::<ArmCommand>()),
    )
    .await
    .expect("put");
}

fn counter(b: &Bench, name: &str) -> u64 {
    b.health
        .summary()
        .counters
        .iter()
        .find(|c| c.name == name)
        .map_or(0, |c| c.value)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_commands_and_control_queries_leave_the_holders_stream_alone() {
    let b = Bench::start(ArmServiceConfig::default()).await;
    let rss0 = rss_kib();
    let p0 = b.state("right").await.pose;
    // The holder: 1.5 s along world x, streamed 250 ms ahead like an execution.
    let n = 1500usize;
    let poses: Vec<Udq> = (0..n)
        .map(|k| {
            let tau = k as f64 / (n - 1) as f64;
            let s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
            Udq::from_translation(&Vector3::new(0.05 * s, 0.0, 0.0)) * p0
        })
        .collect();
    let token = b.lease("right", "skill/holder").await.expect("lease");
    let sender = {
        use zenoh::Wait;
        let session = b.node.session.clone();
        let key = b.keys().arm_command("right").expect("key");
        let poses = poses.clone();
        std::thread::spawn(move || {
            let start = std::time::Instant::now();
            let mut next = 0usize;
            while next < n {
                let upto = (start.elapsed().as_millis() as usize + 251).min(n);
                while next < upto {
                    let cmd = ArmCommand {
                        token,
                        sequence: next as u64,
                        time_ns: dqdmp_msgs::unix_ns(),
                        pose: poses[next],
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
        })
    };
    b.wait_for("right", |s| s.stream_sequence.is_some_and(|q| q >= 50))
        .await;
    let forged = ArmCommand {
        token: made_up("skill/holder"),
        sequence: u64::MAX,
        time_ns: 1,
        pose: p0,
        velocity: None,
    };
    let corpus = command_corpus(&forged);
    let hostile = corpus.len() as u64;
    for (_, bytes) in corpus.clone() {
        put(&b, "right", bytes).await;
    }
    // The same on the arm nobody leases, and the holder's token on the other arm.
    for (_, bytes) in corpus {
        put(&b, "left", bytes).await;
    }
    let wrong_arm = ArmCommand {
        token,
        sequence: 10_000,
        ..forged.clone()
    };
    put(&b, "left", encode(&wrong_arm).expect("encodes")).await;

    // Every control operation with every kind of bad payload: an error reply each, except
    // `state` and `reset`, which take no payload and ignore one.
    let mut rng = Rng(7);
    let stop_forged = encode(&StopRequest {
        token: made_up("x"),
    })
    .expect("encodes");
    let lease_other = encode(&LeaseRequest {
        owner: "teleop/intruder".into(),
        renew: None,
    })
    .expect("encodes");
    let lease_forged_renew = encode(&LeaseRequest {
        owner: "skill/holder".into(),
        renew: Some(made_up("skill/holder")),
    })
    .expect("encodes");
    let mut control_refused = 0u64;
    for op in ArmControlOp::ALL {
        let mut payloads: Vec<Option<Vec<u8>>> = vec![
            None,
            Some(Vec::new()),
            Some(vec![0xff; 300 * 1024]),
            Some(vec![9, 1, 2, 3]),
        ];
        for _ in 0..20 {
            payloads.push(Some(rng.bytes(64)));
        }
        payloads.push(Some(stop_forged.clone()));
        payloads.push(Some(lease_other.clone()));
        payloads.push(Some(lease_forged_renew.clone()));
        payloads.push(Some(stop_forged[..5].to_vec()));
        for p in payloads {
            let r = b.control("right", op, p.clone()).await;
            match (op, &r) {
                (ArmControlOp::State, Ok(ArmControlReply::State(_)))
                | (ArmControlOp::Info, Ok(ArmControlReply::Info(_)))
                | (ArmControlOp::Reset, Ok(ArmControlReply::Accepted { .. })) => {}
                (_, Err(e)) => {
                    control_refused += 1;
                    assert!(
                        [
                            "invalid_request",
                            "arm_leased",
                            "arm_stopped",
                            "busy",
                            "error_latched"
                        ]
                        .contains(&e.code.as_str()),
                        "{op}: {e:?}"
                    );
                }
                _ => panic!("{op} with {p:?} was accepted: {r:?}"),
            }
        }
    }
    // An unknown operation under the control queryable.
    let key = format!("{}/arm/right/control/explode", b.keys().root());
    let replies = within(
        b.node
            .session
            .get(key.as_str())
            .timeout(Duration::from_secs(2)),
    )
    .await
    .expect("get");
    let reply = within(replies.recv_async()).await.expect("a reply");
    assert!(reply.result().is_err(), "unknown op must be refused");
    control_refused += 1;

    // The holder's stream is untouched: it runs to the end on its own ticks.
    let done = b
        .wait_for("right", |s| {
            s.stream.is_some_and(|x| x.executed == n as u64)
        })
        .await;
    tokio::task::spawn_blocking(move || sender.join().expect("sender"))
        .await
        .expect("joined");
    assert_eq!(done.error, None, "{done:?}");
    assert_eq!(done.owner.as_deref(), Some("skill/holder"));
    assert_eq!(
        done.refused_commands, hostile,
        "exactly the hostile packets"
    );
    let st = done.stream.expect("stream statistics");
    assert_eq!(st.received, n as u64, "{st:?}");
    let rest = b.wait_for("right", |s| s.status == ArmStatus::Idle).await;
    assert!((rest.pose.translation() - poses[n - 1].translation()).norm() < 1e-4);
    assert_eq!(rest.error, None);
    // The left arm: every packet refused, nothing latched, no lease taken by any of them.
    let left = b.state("left").await;
    assert_eq!(left.refused_commands, hostile + 1);
    assert_eq!(
        (left.error, left.owner, left.status),
        (None, None, ArmStatus::Idle)
    );
    // The health counters tell the reasons apart.
    let undecodable = counter(&b, "commands_undecodable");
    let lease = counter(&b, "commands_refused_lease");
    assert_eq!(
        undecodable + lease,
        2 * hostile + 1,
        "{:?}",
        b.health.summary()
    );
    assert_eq!(
        lease,
        2 + 1,
        "the two forged max-sequence commands and the wrong arm"
    );
    assert_eq!(counter(&b, "commands_refused"), 2 * hostile + 1);
    assert_eq!(counter(&b, "commands_invalid_frame"), 0);
    assert_eq!(counter(&b, "control_refused"), control_refused);
    let grown = rss_kib().saturating_sub(rss0);
    println!(
        "{hostile} hostile commands per arm, {control_refused} refused control queries; RSS grew {grown} KiB"
    );
    assert!(grown < 64 * 1024, "RSS grew {grown} KiB");
    b.stop().await;
}

/// A refused command changes no state: the holder's own stale or duplicate commands neither
/// move its sequence nor refresh its lease, and a lease nobody feeds expires even under a
/// flood of forged commands.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forged_commands_do_not_keep_a_lease_alive_or_move_its_sequence() {
    let b = Bench::start(ArmServiceConfig::default()).await;
    let p0 = b.state("left").await.pose;
    let token = b.lease("left", "teleop/real").await.expect("lease");
    let cmd = |token: LeaseToken, sequence: u64| ArmCommand {
        token,
        sequence,
        time_ns: 1,
        pose: p0,
        velocity: None,
    };
    put(&b, "left", encode(&cmd(token, 5)).expect("encodes")).await;
    put(&b, "left", encode(&cmd(token, 5)).expect("encodes")).await;
    put(&b, "left", encode(&cmd(token, 4)).expect("encodes")).await;
    let s = b.wait_for("left", |s| s.refused_commands == 2).await;
    assert_eq!(s.owner.as_deref(), Some("teleop/real"));
    // A flood of forged commands for longer than the lease timeout: the lease still expires.
    let forged = made_up("teleop/real");
    let t0 = std::time::Instant::now();
    let mut sent = 0;
    while t0.elapsed() < Duration::from_millis(400) {
        put(
            &b,
            "left",
            encode(&cmd(forged, u64::MAX - sent)).expect("encodes"),
        )
        .await;
        sent += 1;
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    let s = b.wait_for("left", |s| s.owner.is_none()).await;
    assert_eq!(s.error, None);
    assert_eq!(s.refused_commands, 2 + sent);
    // The old token is dead; a new lease works and starts a fresh sequence.
    put(&b, "left", encode(&cmd(token, 6)).expect("encodes")).await;
    let s = b.wait_for("left", |s| s.refused_commands == 3 + sent).await;
    assert_eq!(s.owner, None);
    let again = b.lease("left", "teleop/real").await.expect("lease again");
    assert_ne!(again, token);
    put(&b, "left", encode(&cmd(again, 0)).expect("encodes")).await;
    let s = b
        .wait_for("left", |s| s.stream.is_some_and(|x| x.received == 1))
        .await;
    assert_eq!(s.refused_commands, 3 + sent);
    b.stop().await;
}
