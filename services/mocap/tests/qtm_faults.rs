//! The QTM link under faults, against the crate's fake QTM: a host that freezes with the
//! connection open, a framing error, a QTM older than protocol 1.25, the big-endian port, TCP
//! keepalive. Each recovery test prints its outage (last frame before the fault → first frame
//! after) and asserts the frame sequence and the connection counts; wall time only bounds the
//! wait.
#![allow(clippy::unwrap_used)]

use dqdmp_mocap::qtm::{self, FakeBody, FakeFaults, FakeHandle, FakeQtm, FakeServer, QtmOptions};
use dqdmp_mocap::{MocapCounters, SourceFrame};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

const RATE: f64 = 100.0;
/// Generous bound on any wait: the faults below recover in well under a second.
const PATIENCE: Duration = Duration::from_secs(20);
/// A retry interval no test waits out: a recovery inside [`PATIENCE`] proves the reconnect
/// did not wait it.
const NEVER: Duration = Duration::from_secs(3600);

/// One body whose x position (mm) is the frame number, identity rotation.
fn frames(n: usize) -> Vec<Vec<FakeBody>> {
    let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    (0..n)
        .map(|k| vec![Some(([k as f32, 0.0, 1000.0], identity, 0.5))])
        .collect()
}

fn fake(n: usize) -> FakeQtm {
    FakeQtm {
        names: vec!["tool".into()],
        frames: frames(n),
        rate_hz: RATE,
        garbage_after: None,
    }
}

fn opts(silence: Duration, retry: Duration) -> QtmOptions {
    QtmOptions {
        residuals: true,
        retry,
        silence,
        keepalive: Some(Duration::from_secs(2)),
    }
}

struct Run {
    /// `(arrival, frame number from the timestamp, frame number from the pose)`.
    got: Vec<(Instant, usize, usize)>,
    counters: MocapCounters,
    fake: FakeHandle,
}

impl Run {
    fn sequence(&self) -> Vec<usize> {
        self.got.iter().map(|g| g.1).collect()
    }

    /// Last frame of the first connection → first frame of the second.
    fn outage(&self) -> Duration {
        let cut = self
            .got
            .windows(2)
            .position(|w| w[1].1 < w[0].1)
            .expect("a restart of the frame numbers");
        self.got[cut + 1].0 - self.got[cut].0
    }
}

/// Streams from a fake QTM until `expect` frames arrived (or [`PATIENCE`] ran out).
async fn run(qtm: FakeQtm, server: FakeServer, opts: QtmOptions, expect: usize) -> Run {
    let stop = CancellationToken::new();
    let fake = qtm.spawn_with(server, stop.clone()).await.unwrap();
    let health = dqdmp_runtime::Health::new("mocap", "test").unwrap();
    let counters = MocapCounters::new(&health);
    let (tx, mut rx) = mpsc::channel::<SourceFrame>(1024);
    let client = tokio::spawn(qtm::stream(
        "127.0.0.1",
        fake.port,
        opts,
        tx,
        stop.clone(),
        counters.clone(),
    ));
    let mut got = Vec::new();
    let deadline = tokio::time::Instant::now() + PATIENCE;
    while got.len() < expect {
        match tokio::time::timeout_at(deadline, rx.recv()).await {
            Ok(Some(f)) => {
                let pose = f.bodies[0].pose.unwrap();
                let by_pose = (pose.translation().x * 1000.0).round() as usize;
                got.push((Instant::now(), (f.time * RATE).round() as usize, by_pose));
            }
            Ok(None) | Err(_) => break,
        }
    }
    stop.cancel();
    client.await.unwrap();
    Run {
        got,
        counters,
        fake,
    }
}

fn twice(first: usize, total: usize) -> Vec<usize> {
    (0..first).chain(0..total).collect()
}

#[tokio::test]
async fn a_frozen_host_is_dropped_after_the_silence_timeout_and_reconnected_at_once() {
    let silence = Duration::from_millis(300);
    let server = FakeServer {
        faults: FakeFaults {
            freeze_after: Some(20),
            ..Default::default()
        },
        ..Default::default()
    };
    let r = run(fake(60), server, opts(silence, NEVER), 80).await;
    assert_eq!(r.sequence(), twice(20, 60));
    assert!(
        r.got.iter().all(|g| g.1 == g.2),
        "timestamps and poses agree"
    );
    assert_eq!(r.counters.connects.get(), 2);
    assert_eq!(r.fake.connections(), 2);
    println!(
        "outage, frozen QTM host: {:.0} ms (last pose -> first pose; silence timeout {} ms, \
         retry interval {} s not waited)",
        r.outage().as_secs_f64() * 1e3,
        silence.as_millis(),
        NEVER.as_secs()
    );
}

#[tokio::test]
async fn a_framing_error_costs_one_immediate_reconnect() {
    let server = FakeServer {
        faults: FakeFaults {
            break_framing_after: Some(20),
            ..Default::default()
        },
        ..Default::default()
    };
    let r = run(fake(60), server, opts(Duration::from_secs(1), NEVER), 80).await;
    assert_eq!(r.sequence(), twice(20, 60));
    assert_eq!(r.counters.connects.get(), 2);
    assert_eq!(
        r.counters.invalid.get(),
        0,
        "a framing error is not a bad packet"
    );
    println!(
        "outage, framing error: {:.1} ms (last pose -> first pose; retry interval {} s not waited)",
        r.outage().as_secs_f64() * 1e3,
        NEVER.as_secs()
    );
}

#[tokio::test]
async fn a_qtm_older_than_1_25_is_connected_by_falling_back() {
    let server = FakeServer {
        newest_minor: Some(12),
        ..Default::default()
    };
    let r = run(fake(30), server, opts(Duration::from_secs(1), NEVER), 30).await;
    assert_eq!(r.sequence(), (0..30).collect::<Vec<_>>());
    assert_eq!(r.counters.connects.get(), 1);
    let mut expected: Vec<String> = (12..=25).rev().map(|m| format!("Version 1.{m}")).collect();
    expected.push("GetParameters 6D".into());
    expected.push("StreamFrames AllFrames 6DRes".into());
    assert_eq!(r.fake.commands(), expected);
    println!("QTM speaking 1.12 at most: connected after 14 Version commands (1.25 .. 1.12)");
}

#[tokio::test]
async fn a_qtm_older_than_1_8_is_refused_and_retried_with_backoff() {
    let stop = CancellationToken::new();
    let server = FakeServer {
        newest_minor: Some(7),
        ..Default::default()
    };
    let fake = fake(10).spawn_with(server, stop.clone()).await.unwrap();
    let counters = MocapCounters::new(&dqdmp_runtime::Health::new("mocap", "old").unwrap());
    let (tx, _rx) = mpsc::channel(16);
    let client = tokio::spawn(qtm::stream(
        "127.0.0.1",
        fake.port,
        opts(Duration::from_secs(1), Duration::from_millis(50)),
        tx,
        stop.clone(),
        counters.clone(),
    ));
    let deadline = Instant::now() + PATIENCE;
    while fake.connections() < 3 && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    stop.cancel();
    client.await.unwrap();
    assert!(fake.connections() >= 3, "kept retrying");
    assert_eq!(counters.connects.get(), 0);
    let commands = fake.commands();
    let one: Vec<String> = (8..=25).rev().map(|m| format!("Version 1.{m}")).collect();
    assert_eq!(
        commands[..one.len()],
        one[..],
        "1.25 down to 1.8, nothing older"
    );
    assert!(commands.iter().all(|c| c.starts_with("Version 1.")));
    assert_eq!(
        qtm::QtmError::NoVersion.to_string(),
        "QTM supports no protocol version from 1.25 down to 1.8"
    );
}

#[tokio::test]
async fn the_big_endian_port_is_named_in_the_error() {
    let stop = CancellationToken::new();
    let server = FakeServer {
        big_endian: true,
        ..Default::default()
    };
    let fake = fake(10).spawn_with(server, stop.clone()).await.unwrap();
    let mut s = qtm::connect(&format!("127.0.0.1:{}", fake.port), &QtmOptions::default())
        .await
        .unwrap();
    let e = qtm::read_packet(&mut s).await.unwrap_err();
    // The welcome is 8 + 27 bytes, a command packet (type 1).
    assert_eq!(
        e,
        qtm::QtmError::ByteOrder {
            size: 35u32.swap_bytes(),
            kind: 1u32.swap_bytes()
        }
    );
    let text = e.to_string();
    assert!(
        text.contains("big-endian it is a 35 byte packet of type 1"),
        "{text}"
    );
    assert!(text.contains("use the little-endian port 22223"), "{text}");
    // A size that is wrong either way stays a plain size error.
    assert!(!qtm::looks_big_endian(3, 1));
    assert!(qtm::looks_big_endian(35u32.swap_bytes(), 1u32.swap_bytes()));
    stop.cancel();
}

#[tokio::test]
async fn keepalive_is_set_as_configured() {
    let stop = CancellationToken::new();
    let fake = fake(1)
        .spawn_with(FakeServer::default(), stop.clone())
        .await
        .unwrap();
    let addr = format!("127.0.0.1:{}", fake.port);
    let on = QtmOptions {
        keepalive: Some(Duration::from_secs(3)),
        ..QtmOptions::default()
    };
    let s = qtm::connect(&addr, &on).await.unwrap();
    let sock = socket2::SockRef::from(&s);
    assert!(sock.keepalive().unwrap());
    assert_eq!(sock.tcp_keepalive_time().unwrap(), Duration::from_secs(3));
    assert_eq!(
        sock.tcp_keepalive_interval().unwrap(),
        Duration::from_secs(1)
    );
    assert_eq!(sock.tcp_keepalive_retries().unwrap(), 3);
    let off = QtmOptions {
        keepalive: None,
        ..QtmOptions::default()
    };
    let s = qtm::connect(&addr, &off).await.unwrap();
    assert!(!socket2::SockRef::from(&s).keepalive().unwrap());
    stop.cancel();
}

#[test]
fn only_repeated_failures_wait() {
    let retry = Duration::from_millis(750);
    assert_eq!(qtm::reconnect_delay(true, retry), Duration::ZERO);
    assert_eq!(qtm::reconnect_delay(false, retry), retry);
}
