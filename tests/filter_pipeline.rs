//! In-process pipeline tests: mocap and filter services on their own Zenoh sessions over TCP
//! loopback (free ports, no multicast), watched by a third session. Every await is bounded;
//! the tests wait until the streams have produced what they check and assert on sequences and
//! stamps, never on how fast it came.
//!
//! - a TUM recording replayed through mocap → filter reaches a subscriber on the filter's
//!   1 kHz grid, with contiguous sequence numbers and the velocity limit respected; the mocap
//!   poses on the wire are the file's poses;
//! - the live Qualisys path against a fake QTM server: poses within f32 precision, lost frames
//!   published as gaps (never filled in), a corrupt packet counted and skipped;
//! - garbage bytes on a pose key are counted (`malformed`) and dropped while set-points go on.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use dqdmp_dmp::io::{self, Format};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};
use dqdmp_filter::{ArmInput, FilterServiceConfig, default_params};
use dqdmp_mocap::qtm::{FakeBody, FakeQtm};
use dqdmp_mocap::{BodyConfig, MocapConfig, SourceConfig};
use dqdmp_msgs::{HealthSummary, Keys, PoseSample, SetPoint, decode, decode_sample};
use dqdmp_runtime::{CancellationToken, ConfigFile, Node, free_local_port, loopback_settings};
use dqdmp_testkit::{LONG, until};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(15);

fn tum_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/dmp/tests/data/freiburg1_xyz-groundtruth.txt")
}

async fn node(ns: &str, listen: u16, connect: &[u16]) -> Node {
    tokio::time::timeout(
        T,
        Node::open_settings(
            loopback_settings(listen, connect, ns),
            ConfigFile::default(),
            CancellationToken::new(),
        ),
    )
    .await
    .expect("open in time")
    .expect("open")
}

struct Pipeline {
    mocap: Node,
    filter: Node,
    watch: Node,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    mocap_cfg: Option<MocapConfig>,
}

impl Pipeline {
    async fn start(ns: &str, mocap_cfg: MocapConfig, filter_cfg: FilterServiceConfig) -> Self {
        let (pm, pf) = (free_local_port().unwrap(), free_local_port().unwrap());
        let mocap = node(ns, pm, &[]).await;
        let filter = node(ns, pf, &[pm]).await;
        let watch = node(ns, 0, &[pm, pf]).await;
        let fctx = filter.service("filter").await.unwrap();
        let tasks = vec![tokio::spawn(async move {
            if let Err(e) = dqdmp_filter::run(filter_cfg, fctx).await {
                panic!("filter: {e}");
            }
        })];
        Self {
            mocap,
            filter,
            watch,
            tasks,
            mocap_cfg: Some(mocap_cfg),
        }
    }

    /// Starts the mocap source once the test's subscribers are declared, after a pause for
    /// the declarations to reach the publisher (so that the first samples are not missed).
    async fn start_mocap(&mut self) {
        tokio::time::sleep(Duration::from_millis(300)).await;
        let cfg = self.mocap_cfg.take().unwrap();
        let mctx = self.mocap.service("mocap").await.unwrap();
        self.tasks.push(tokio::spawn(async move {
            if let Err(e) = dqdmp_mocap::run(cfg, mctx).await {
                panic!("mocap: {e}");
            }
        }));
    }

    async fn health(&self, service: &str, node: &Node) -> HealthSummary {
        let key = self
            .watch
            .keys
            .health(service, &node.settings.instance)
            .unwrap();
        let replies = tokio::time::timeout(T, self.watch.session.get(key).timeout(T))
            .await
            .unwrap()
            .unwrap();
        let r = tokio::time::timeout(T, replies.recv_async())
            .await
            .unwrap()
            .unwrap();
        decode(&r.result().unwrap().payload().to_bytes()).unwrap()
    }

    async fn stop(self) {
        self.mocap.shutdown.cancel();
        self.filter.shutdown.cancel();
        for t in self.tasks {
            tokio::time::timeout(T, t).await.unwrap().unwrap();
        }
        for n in [self.watch, self.filter, self.mocap] {
            tokio::time::timeout(T, n.close()).await.unwrap().unwrap();
        }
    }
}

fn filter_cfg(arm: &str, body: &str) -> FilterServiceConfig {
    let mut arms = BTreeMap::new();
    arms.insert(
        arm.to_owned(),
        ArmInput {
            body: body.to_owned(),
        },
    );
    FilterServiceConfig {
        arms,
        params: default_params(),
        ..Default::default()
    }
}

type Collected<T> = Arc<Mutex<Vec<T>>>;

async fn collect<T: dqdmp_msgs::Payload + Send + 'static>(
    n: &Node,
    key: zenoh::key_expr::KeyExpr<'static>,
) -> (Collected<T>, zenoh::pubsub::Subscriber<()>) {
    let store: Collected<T> = Arc::new(Mutex::new(Vec::new()));
    let s2 = store.clone();
    let sub = tokio::time::timeout(
        T,
        n.session.declare_subscriber(key).callback(move |s| {
            if let Ok(v) = decode_sample::<T>(&s) {
                s2.lock().unwrap().push(v);
            }
        }),
    )
    .await
    .unwrap()
    .unwrap();
    (store, sub)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tum_replay_reaches_a_subscriber_at_1khz_under_the_limit() {
    let ns = "t_tum";
    let mocap_cfg = MocapConfig {
        source: SourceConfig::File {
            path: tum_path(),
            format: Some(Format::Tum),
            speed: 1.0,
            looping: false,
            body: Some("wrist".into()),
        },
        bodies: BTreeMap::new(),
        ..Default::default()
    };
    let fcfg = filter_cfg("right", "wrist");
    let limit = fcfg.params.limit;
    let mut p = Pipeline::start(ns, mocap_cfg, fcfg).await;
    let keys = Keys::new(ns).unwrap();
    let (poses, _s1) = collect::<PoseSample>(&p.watch, keys.mocap_pose("wrist").unwrap()).await;
    let (sps, _s2) = collect::<SetPoint>(&p.watch, keys.teleop_setpoint("right").unwrap()).await;
    p.start_mocap().await;
    // 3 s of the recording (100 Hz) and as many set-points as the filter made of them.
    until("300 poses and 3000 set-points", || {
        (poses.lock().unwrap().len() >= 300 && sps.lock().unwrap().len() >= 3000).then_some(())
    })
    .await;
    let poses = std::mem::take(&mut *poses.lock().unwrap());
    let sps = std::mem::take(&mut *sps.lock().unwrap());
    // The filter's counters once it has taken in every pose the watcher saw (it may see the
    // last ones a moment later).
    let t0 = Instant::now();
    let mut health = p.health("filter", &p.filter).await;
    while health.counter("accepted").unwrap() < poses.len() as u64 {
        assert!(
            t0.elapsed() < LONG,
            "the filter did not take in every pose: {health:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
        health = p.health("filter", &p.filter).await;
    }
    p.stop().await;

    // The wire carries the file's poses, in order, none skipped.
    let rec = io::read(&tum_path(), Format::Tum).unwrap();
    let frames = &rec.tracks[0].frames;
    for w in poses.windows(2) {
        assert_eq!(w[1].sequence, w[0].sequence + 1);
    }
    for s in &poses {
        let f = frames[s.sequence as usize];
        assert!((s.source_time - f.t).abs() < 1e-9);
        let d = s.pose.unwrap().dist_up_to_sign(&f.pose.unwrap());
        assert!(d < 1e-12, "pose {} off by {d}", s.sequence);
    }

    // On the 1 kHz grid of the filter's clock, contiguous, each made of a pose that was
    // published, under the limit.
    for w in sps.windows(2) {
        assert_eq!(w[1].sequence, w[0].sequence + 1, "lost set-points");
        assert!((w[1].time - w[0].time - 1e-3).abs() < 1e-9);
    }
    let sources: Vec<u64> = sps
        .iter()
        .filter_map(|s| s.source.map(|x| x.sequence))
        .collect();
    assert!(
        sources.windows(2).all(|w| w[0] <= w[1]),
        "sources out of order"
    );
    assert!(sources.iter().all(|&q| (q as usize) < frames.len()));
    for s in &sps {
        let r = limit.ratio(&s.velocity_twist());
        assert!(
            r <= 1.0 + 1e-9,
            "set-point {} at {r} of the limit",
            s.sequence
        );
    }
    // The filter follows: a critically damped follower lags a ramp of speed v by 2 v / √K
    // (closed form), so the last set-point is within that of the last pose it absorbed, with
    // v the recording's peak speed (capped by the limit) plus one sample interval of motion.
    let v_peak = frames
        .windows(2)
        .map(|w| {
            let d = w[1].pose.unwrap().translation() - w[0].pose.unwrap().translation();
            d.norm() / (w[1].t - w[0].t)
        })
        .fold(0.0f64, f64::max);
    let bound = 2.0 * v_peak / default_params().stiffness.sqrt() + v_peak * 0.01 + 0.005;
    let last = sps.last().unwrap();
    let src = last.source.unwrap().sequence as usize;
    let gap = (last.pose.translation() - frames[src].pose.unwrap().translation()).norm();
    assert!(
        gap < bound,
        "set-point {gap} m from the input (bound {bound})"
    );
    assert_eq!(health.counter("malformed"), Some(0));
    let accepted = health.counter("accepted").unwrap();
    // A sample gets its set-point on arrival unless it came in one burst with the one before
    // (then it waits for the next slot): how many did depends on delivery, not on the filter,
    // so only the bound is checked; the grid checks above show that the slots stayed
    // contiguous either way.
    let on_arrival = health.counter("setpoints_on_arrival").unwrap();
    assert!(
        on_arrival >= 1 && on_arrival <= accepted,
        "{on_arrival} of {accepted} on arrival"
    );
}

fn fake_body(p: &Udq) -> FakeBody {
    let t = p.translation() * 1000.0;
    let m = p.rotation().to_rotation_matrix();
    let mut r = [0f32; 9];
    for (o, v) in r.iter_mut().zip(m.matrix().iter()) {
        *o = *v as f32;
    }
    Some(([t.x as f32, t.y as f32, t.z as f32], r, 0.5))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fake_qtm_server_path_end_to_end_with_gaps_and_a_bad_packet() {
    let ns = "t_qtm";
    let truth: Vec<Udq> = (0..150)
        .map(|k| {
            let a = k as f64 * 0.01;
            Udq::from_rt(
                &UnitQuaternion::from_euler_angles(0.1 * a, 0.2, a),
                &Vector3::new(0.4 + 0.1 * a, -0.2, 1.1),
            )
        })
        .collect();
    let frames: Vec<Vec<FakeBody>> = truth
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let right = if (50..60).contains(&k) {
                None
            } else {
                fake_body(p)
            };
            vec![right, fake_body(&Udq::identity())]
        })
        .collect();
    let stop = CancellationToken::new();
    let port = FakeQtm {
        names: vec!["Right Hand".into(), "other".into()],
        frames,
        rate_hz: 100.0,
        garbage_after: Some((80, dqdmp_mocap::qtm::packet(3, &[1, 2, 3]))),
    }
    .spawn(stop.clone())
    .await
    .unwrap();
    let mut bodies = BTreeMap::new();
    bodies.insert(
        "Right Hand".to_owned(),
        BodyConfig {
            name: Some("rh".into()),
            arm: Some("right".into()),
            ..Default::default()
        },
    );
    let mocap_cfg = MocapConfig {
        source: SourceConfig::Qtm {
            host: "127.0.0.1".into(),
            port,
            reconnect_ms: 200,
            residuals: true,
            silence_ms: 1000,
            keepalive_ms: 2000,
        },
        bodies,
        ..Default::default()
    };
    let mut p = Pipeline::start(ns, mocap_cfg, filter_cfg("right", "rh")).await;
    let keys = Keys::new(ns).unwrap();
    let (poses, _s1) = collect::<PoseSample>(&p.watch, keys.mocap_pose("rh").unwrap()).await;
    let (sps, _s2) = collect::<SetPoint>(&p.watch, keys.teleop_setpoint("right").unwrap()).await;
    p.start_mocap().await;
    // The fake streams its 150 frames after the handshake; set-points follow from the first.
    until("150 poses and 100 set-points", || {
        (poses.lock().unwrap().len() >= 150 && sps.lock().unwrap().len() >= 100).then_some(())
    })
    .await;
    let health = p.health("mocap", &p.mocap).await;
    let poses = std::mem::take(&mut *poses.lock().unwrap());
    let sps = std::mem::take(&mut *sps.lock().unwrap());
    p.stop().await;
    stop.cancel();

    // Each frame once, in order: none lost, none duplicated, none invented.
    assert_eq!(poses.len(), 150, "{health:?}");
    for (k, s) in poses.iter().enumerate() {
        assert_eq!(s.sequence, k as u64);
        assert!((s.source_time - k as f64 * 0.01).abs() < 1e-6);
        if (50..60).contains(&k) {
            assert_eq!(s.pose, None, "frame {k} is a gap");
            assert_eq!(s.residual, None);
        } else {
            let got = s.pose.unwrap();
            assert!((got.translation() - truth[k].translation()).norm() < 1e-5);
            assert!(got.rotation().angle_to(&truth[k].rotation()) < 1e-5);
            assert!((s.residual.unwrap() - 0.0005).abs() < 1e-9);
        }
    }
    assert_eq!(health.counter("gaps"), Some(10), "{health:?}");
    assert_eq!(
        health.counter("invalid"),
        Some(1),
        "the bad packet is counted"
    );
    assert_eq!(
        health.counter("connects"),
        Some(1),
        "and the stream went on"
    );
    // The set-points are the filter's of these frames, contiguous, and none was made of a
    // gap frame (they hold the last tracked pose instead).
    for w in sps.windows(2) {
        assert_eq!(w[1].sequence, w[0].sequence + 1, "lost set-points");
    }
    for s in &sps {
        if let Some(src) = s.source {
            assert!(src.sequence < 150, "{src:?}");
            assert!(
                !(50..60).contains(&src.sequence),
                "set-point of gap frame {src:?}"
            );
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_on_a_pose_key_is_counted_and_dropped() {
    let ns = "t_garbage";
    let mocap_cfg = MocapConfig::default(); // synthetic left/right
    let mut p = Pipeline::start(ns, mocap_cfg, filter_cfg("right", "right")).await;
    let keys = Keys::new(ns).unwrap();
    let (sps, _s) = collect::<SetPoint>(&p.watch, keys.teleop_setpoint("right").unwrap()).await;
    p.start_mocap().await;
    until("100 set-points", || {
        (sps.lock().unwrap().len() >= 100).then_some(())
    })
    .await;
    let before = sps.lock().unwrap().len();
    let key = keys.mocap_pose("right").unwrap();
    for junk in [&b""[..], &[1u8, 2, 3][..], &[1u8; 100][..], &[0xff; 7][..]] {
        p.watch
            .session
            .put(key.clone(), junk.to_vec())
            .await
            .unwrap();
    }
    let t0 = Instant::now();
    let mut health = p.health("filter", &p.filter).await;
    while health.counter("malformed") < Some(4) {
        assert!(
            t0.elapsed() < LONG,
            "the garbage was not counted: {health:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
        health = p.health("filter", &p.filter).await;
    }
    // The stream goes on past the garbage without a hole.
    until("300 more set-points", || {
        (sps.lock().unwrap().len() > before + 300).then_some(())
    })
    .await;
    let sps = std::mem::take(&mut *sps.lock().unwrap());
    p.stop().await;
    assert_eq!(health.counter("malformed"), Some(4), "{health:?}");
    for w in sps.windows(2) {
        assert_eq!(w[1].sequence, w[0].sequence + 1, "lost set-points");
    }
}
