//! Every `SkillsApi` call over Zenoh: the queryables on one loopback session, [`ZenohSkills`]
//! on another, each answer compared with what the in-process [`LocalSkills`] gives for the same
//! call (values and error codes), plus raw queries with a malformed or missing payload. So a
//! gateway over Zenoh answers as one inside `dqdmp up`. Every await is under a timeout.

#![allow(clippy::unwrap_used)]

use dqdmp_dmp::io::Sample;
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};
use dqdmp_msgs::{
    DemoSource, ExecuteRequest, LearnMethod, LearnRequest, SetPoint, SetPointStatus, SkillsError,
    Start, Tau, decode, encode, encoding,
};
use dqdmp_panda::DualArmConfig;
use dqdmp_runtime::{ConfigFile, Node, free_local_port, loopback_settings};
use dqdmp_skills::arms::{ArmLink, SimArms};
use dqdmp_skills::store::NewDemonstration;
use dqdmp_skills::synthetic::Foam;
use dqdmp_skills::{LocalSkills, Skills, SkillsConfig};
use dqdmp_skills_api::ZenohSkills;
use dqdmp_skills_api::api::{
    ApiError, ArmFile, CreateDemonstration, ErrorCode, RecordingSource, SkillsApi, StartRecording,
};
use std::future::IntoFuture;
use std::sync::Arc;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

const T: Duration = Duration::from_secs(60);

async fn within<F: IntoFuture>(f: F) -> F::Output {
    tokio::time::timeout(T, f).await.expect("timed out")
}

async fn node(listen: u16, connect: &[u16], ns: &str) -> Node {
    let s = loopback_settings(listen, connect, ns);
    within(Node::open_settings(
        s,
        ConfigFile::default(),
        CancellationToken::new(),
    ))
    .await
    .unwrap()
}

struct Setup {
    _dir: tempfile::TempDir,
    server: Node,
    client: Node,
    skills: Arc<Skills>,
    local: LocalSkills,
    remote: ZenohSkills,
    link: Arc<SimArms>,
    shutdown: CancellationToken,
    serve: tokio::task::JoinHandle<Result<(), dqdmp_skills::queryable::ServeError>>,
}

impl Setup {
    async fn new(ns: &str) -> Self {
        let port = free_local_port().unwrap();
        let server = node(port, &[], ns).await;
        let client = node(0, &[port], ns).await;
        let dir = tempfile::tempdir().unwrap();
        let link = Arc::new(SimArms::new(DualArmConfig::default(), false).unwrap());
        let skills = Skills::open(
            SkillsConfig {
                data_dir: dir.path().to_owned(),
                ..SkillsConfig::default()
            },
            link.clone(),
            Some((server.session.clone(), server.keys.clone())),
        )
        .unwrap();
        let local = LocalSkills(skills.clone());
        let shutdown = CancellationToken::new();
        let serve = {
            let (api, session, keys, shutdown) = (
                Arc::new(local.clone()),
                server.session.clone(),
                server.keys.clone(),
                shutdown.clone(),
            );
            tokio::spawn(async move {
                let health = dqdmp_runtime::Health::new("skills", "test").unwrap();
                dqdmp_skills::queryable::serve(api, &session, &keys, &shutdown, &health).await
            })
        };
        let remote = ZenohSkills::new(client.session.clone(), client.keys.clone(), T);
        // Until the sessions have connected and the four queryable declarations arrived, a
        // query finds nobody (`unavailable`); then each answers `not_found` for an unknown id.
        for _ in 0..200 {
            let answers = [
                within(remote.skill("none", None)).await,
                within(remote.execution("none"))
                    .await
                    .map(|_| unreachable()),
                within(remote.demonstration("none"))
                    .await
                    .map(|_| unreachable()),
                within(remote.stop_recording("none"))
                    .await
                    .map(|_| unreachable()),
            ];
            if answers
                .iter()
                .all(|a| matches!(a, Err(e) if e.code == ErrorCode::NotFound))
            {
                return Self {
                    _dir: dir,
                    server,
                    client,
                    skills,
                    local,
                    remote,
                    link,
                    shutdown,
                    serve,
                };
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        panic!("the skills queryables never answered");
    }

    async fn stop(self) {
        self.shutdown.cancel();
        within(self.serve).await.unwrap().unwrap();
        within(self.client.close()).await.unwrap();
        within(self.server.close()).await.unwrap();
    }

    fn foam(&self, duration: f64) -> (Vec<Sample>, Vec<Sample>) {
        let l = self.link.latest("left").unwrap().0.pose;
        let r = self.link.latest("right").unwrap().0.pose;
        Foam::between(&l, &r, duration).sample(100.0, 0.0, 0.0, 3)
    }
}

fn unreachable() -> dqdmp_msgs::SkillSummary {
    panic!("an unknown id was found")
}

/// A set-point publisher for `arm` on the client side, once the skills session subscribes.
async fn setpoint_publisher(s: &Setup, arm: &str) -> zenoh::pubsub::Publisher<'static> {
    let publisher = within(
        s.client
            .session
            .declare_publisher(s.client.keys.teleop_setpoint(arm).unwrap())
            .congestion_control(zenoh::qos::CongestionControl::Block),
    )
    .await
    .unwrap();
    for _ in 0..200 {
        if within(publisher.matching_status())
            .await
            .unwrap()
            .matching()
        {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    publisher
}

/// Publishes `smp` as a tracking set-point numbered `k`.
async fn put_setpoint(publisher: &zenoh::pubsub::Publisher<'static>, k: usize, smp: &Sample) {
    let sp = SetPoint {
        sequence: k as u64,
        time: smp.t,
        publish_time_ns: dqdmp_msgs::unix_ns(),
        frame: "world".into(),
        pose: smp.pose,
        velocity: [0.0; 6],
        acceleration: [0.0; 6],
        status: SetPointStatus::Tracking,
        source: None,
    };
    within(
        publisher
            .put(encode(&sp).unwrap())
            .encoding(encoding::<SetPoint>()),
    )
    .await
    .unwrap();
}

/// Sample `k` of a slow screw motion at 100 Hz.
fn moving(k: usize) -> Sample {
    let t = k as f64 * 0.01;
    let r = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2 * t);
    Sample {
        t,
        pose: Udq::from_rt(&r, &Vector3::new(0.4 + 0.1 * t, 0.0, 0.5)),
    }
}

fn code<T: std::fmt::Debug>(r: Result<T, ApiError>) -> ErrorCode {
    r.unwrap_err().code
}

fn csv(samples: &[Sample]) -> String {
    let mut buf = Vec::new();
    dqdmp_dmp::io::write_csv(&mut buf, samples).unwrap();
    String::from_utf8(buf).unwrap()
}

fn file(format: &str, data: String) -> ArmFile {
    ArmFile {
        format: format.into(),
        data,
        body: None,
    }
}

fn upload(name: &str, arms: Vec<(&str, ArmFile)>) -> CreateDemonstration {
    CreateDemonstration {
        name: name.into(),
        arms: arms.into_iter().map(|(a, f)| (a.to_owned(), f)).collect(),
    }
}

/// A raw query (as any Zenoh client would send it): the error reply, decoded.
async fn raw_error(
    s: &Setup,
    key: zenoh::key_expr::KeyExpr<'static>,
    payload: Option<Vec<u8>>,
) -> SkillsError {
    let mut get = s.client.session.get(key).timeout(T);
    if let Some(p) = payload {
        get = get.payload(p);
    }
    let replies = within(get).await.unwrap();
    let reply = within(replies.recv_async()).await.unwrap();
    let err = reply.result().expect_err("an error reply");
    assert_eq!(*err.encoding(), encoding::<SkillsError>());
    decode::<SkillsError>(&err.payload().to_bytes()).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn demonstrations_and_recordings_over_zenoh_match_in_process() {
    let s = Setup::new("zapi_demos").await;
    // The whole 100 Hz TUM recording as both arms: about 400 kB, more than a streamed payload
    // may be, so the upload limit and Zenoh's fragmentation are both on the path.
    let tum = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/dmp/tests/data/freiburg1_xyz-groundtruth.txt"
    ))
    .unwrap();
    let rows = tum
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .count();
    let big = upload(
        "xyz",
        vec![
            ("left", file("tum", tum.clone())),
            ("right", file("tum", tum.clone())),
        ],
    );
    assert!(encode(&big).unwrap().len() > dqdmp_msgs::MAX_PAYLOAD_LEN);
    let xyz = within(s.remote.create_demonstration(big)).await.unwrap();
    assert_eq!((xyz.name.as_str(), xyz.source), ("xyz", DemoSource::Upload));
    assert_eq!(
        xyz.arms
            .iter()
            .map(|a| (a.arm.as_str(), a.samples))
            .collect::<Vec<_>>(),
        vec![("left", rows), ("right", rows)]
    );
    assert_eq!(within(s.local.demonstration(&xyz.id)).await.unwrap(), xyz);
    assert_eq!(within(s.remote.demonstration(&xyz.id)).await.unwrap(), xyz);

    let (left, right) = s.foam(2.0);
    let foam = within(s.remote.create_demonstration(upload(
        "foam",
        vec![
            ("left", file("csv", csv(&left))),
            ("right", file("csv", csv(&right))),
        ],
    )))
    .await
    .unwrap();
    let stored = s.skills.store().demonstration(&foam.id).unwrap().unwrap();
    assert_eq!(stored.arms[0].1.len(), left.len());
    assert!((stored.arms[0].1[5].t - left[5].t).abs() < 1e-9);

    // Bad uploads: the same error code either way, and nothing is stored.
    let bad = [
        upload("x", vec![("left", file("xml", "<a/>".into()))]),
        upload("x", vec![("left", file("csv", csv(&left[..1])))]),
        upload(
            "x",
            vec![(
                "left",
                file("tum", "0.0 nan 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n".into()),
            )],
        ),
        upload("x", vec![("a/b", file("csv", csv(&left)))]),
        upload("", vec![("left", file("csv", csv(&left)))]),
        upload("x", vec![]),
    ];
    for req in bad {
        let want = code(within(s.local.create_demonstration(req.clone())).await);
        let got = code(within(s.remote.create_demonstration(req.clone())).await);
        assert_eq!(got, want, "{req:?}");
        assert!(
            matches!(
                want,
                ErrorCode::InvalidRequest | ErrorCode::InvalidDemonstration
            ),
            "{want:?}"
        );
    }
    let list = within(s.remote.list_demonstrations()).await.unwrap();
    assert_eq!(list, within(s.local.list_demonstrations()).await.unwrap());
    assert_eq!(list, vec![xyz.clone(), foam.clone()]);
    for id in ["demo-999", "nope", "a b", "*"] {
        assert_eq!(
            code(within(s.remote.demonstration(id)).await),
            ErrorCode::NotFound,
            "{id}"
        );
        assert_eq!(
            code(within(s.local.demonstration(id)).await),
            ErrorCode::NotFound,
            "{id}"
        );
    }

    // Any client: malformed, missing or foreign payloads are `invalid_request`, never a crash.
    let keys = &s.client.keys;
    for payload in [
        vec![1, 0xff, 0xff, 0xff],
        vec![9, 1, 2],
        vec![],
        encode(&foam).unwrap(),
    ] {
        let e = raw_error(&s, keys.demonstrations().unwrap(), Some(payload.clone())).await;
        assert_eq!(e.code, "invalid_request", "{payload:?}: {}", e.message);
        assert!(e.message.contains("CreateDemonstration"), "{}", e.message);
    }
    let e = raw_error(&s, keys.demonstrations().unwrap(), None).await;
    assert_eq!(e.code, "invalid_request");
    assert!(e.message.contains("demonstrations/*"), "{}", e.message);
    let e = raw_error(&s, keys.recordings().unwrap(), Some(vec![1, 0x80])).await;
    assert_eq!(e.code, "invalid_request", "{}", e.message);
    let e = raw_error(&s, keys.skill_learn("foam").unwrap(), None).await;
    assert_eq!(e.code, "invalid_request", "{}", e.message);
    assert_eq!(
        within(s.remote.list_demonstrations()).await.unwrap().len(),
        2
    );

    // A live recording of the set-point stream, fed from the client side as a filter would.
    let bad_start = StartRecording {
        name: "live".into(),
        arms: None,
        bodies: Some([("left".to_owned(), "a/b".to_owned())].into()),
        source: RecordingSource::Mocap,
        decimate: None,
    };
    assert_eq!(
        code(within(s.remote.start_recording(bad_start.clone())).await),
        code(within(s.local.start_recording(bad_start)).await),
    );
    let rec = within(s.remote.start_recording(StartRecording {
        name: "live".into(),
        arms: Some(vec!["left".into()]),
        bodies: None,
        source: RecordingSource::Setpoint,
        decimate: None,
    }))
    .await
    .unwrap();
    assert_eq!(
        (rec.name.as_str(), rec.state.as_str()),
        ("live", "recording")
    );
    let publisher = setpoint_publisher(&s, "left").await;
    let sent: Vec<Sample> = (0..60).map(moving).collect();
    for (k, smp) in sent.iter().enumerate() {
        put_setpoint(&publisher, k, smp).await;
    }
    // Delivery is asynchronous: give the subscriber a moment, then check what arrived is
    // exactly what was sent, in order (a prefix, at worst).
    tokio::time::sleep(Duration::from_millis(300)).await;
    let done = within(s.remote.stop_recording(&rec.id)).await.unwrap();
    assert_eq!(done.source, DemoSource::Recording);
    assert_eq!(done.arms.len(), 1);
    let arm = &done.arms[0];
    assert_eq!(
        (arm.arm.as_str(), arm.format.as_str()),
        ("left", "setpoint")
    );
    assert!(
        arm.samples >= sent.len() / 2 && arm.samples <= sent.len(),
        "{arm:?}"
    );
    assert!((arm.rate_hz - 100.0).abs() < 1e-6, "{arm:?}");
    let got = s.skills.store().demonstration(&done.id).unwrap().unwrap();
    for (g, w) in got.arms[0].1.iter().zip(&sent) {
        assert_eq!(g.t, w.t);
        assert!(g.pose.dist_up_to_sign(&w.pose) < 1e-12);
    }
    assert_eq!(
        within(s.remote.demonstration(&done.id)).await.unwrap(),
        done
    );
    assert_eq!(
        code(within(s.remote.stop_recording(&rec.id)).await),
        ErrorCode::NotFound
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn skill_delete_plot_and_refusals_over_zenoh_match_in_process() {
    let s = Setup::new("zapi_skills").await;
    // The arms as the service sees them (here the simulated pair, which publishes nothing on
    // Zenoh): the same arms and states over Zenoh as in process.
    let remote_arms = within(s.remote.arms()).await.unwrap();
    let local_arms = within(s.local.arms()).await.unwrap();
    let names =
        |v: &[dqdmp_skills_api::ArmView]| v.iter().map(|a| a.arm.clone()).collect::<Vec<_>>();
    assert_eq!(names(&remote_arms), vec!["left", "right"]);
    assert_eq!(names(&remote_arms), names(&local_arms));
    for (r, l) in remote_arms.iter().zip(&local_arms) {
        let (rs, ls) = (r.state.as_ref().unwrap(), l.state.as_ref().unwrap());
        // Read at two moments: the same joints and status, the pose rebuilt from them (equal
        // up to rounding).
        assert_eq!((rs.q, rs.status), (ls.q, ls.status), "{}", r.arm);
        assert!(rs.pose.dist_up_to_sign(&ls.pose) < 1e-12, "{}", r.arm);
        assert!(r.age_s.unwrap() >= 0.0);
    }
    let (left, right) = s.foam(3.0);
    let demo = s
        .skills
        .store_demonstration(NewDemonstration::bimanual("foam", left, right))
        .unwrap();
    let learn = |basis| LearnRequest {
        demonstration: demo.id.clone(),
        method: LearnMethod::Coupled,
        basis: Some(basis),
        k: Some(25.0),
        alpha_s: Some(0.1),
    };
    let v1 = within(s.remote.learn("foam", learn(20))).await.unwrap();
    let v2 = within(s.remote.learn("foam", learn(30))).await.unwrap();
    assert_eq!((v1.version, v2.version), (1, 2));

    // Plots: the same SVG as in process, per version.
    let latest = within(s.remote.skill_plot("foam", None)).await.unwrap();
    assert!(
        latest.starts_with("<svg") && latest.contains("foam v2"),
        "{}",
        &latest[..80]
    );
    assert_eq!(
        latest,
        within(s.local.skill_plot("foam", None)).await.unwrap()
    );
    let first = within(s.remote.skill_plot("foam", Some(1))).await.unwrap();
    assert!(first.contains("foam v1"));
    assert_eq!(
        first,
        within(s.local.skill_plot("foam", Some(1))).await.unwrap()
    );
    for (name, version) in [("foam", Some(9)), ("none", None), ("a/b", None)] {
        assert_eq!(
            code(within(s.remote.skill_plot(name, version)).await),
            ErrorCode::NotFound
        );
        assert_eq!(
            code(within(s.local.skill_plot(name, version)).await),
            ErrorCode::NotFound
        );
    }

    // A refused plan carries its smallest tau over Zenoh too.
    let too_fast = ExecuteRequest {
        version: None,
        tau: Tau::Value(0.05),
        start: Start::Current,
        goals: vec![],
        feedback: Default::default(),
    };
    let remote = within(s.remote.execute("foam", too_fast.clone()))
        .await
        .unwrap_err();
    let local = within(s.local.execute("foam", too_fast)).await.unwrap_err();
    assert_eq!(remote.code, ErrorCode::PlanRejected, "{remote}");
    let m = remote.min_tau.expect("min_tau travels");
    assert_eq!(remote, local);
    assert!(
        remote.message.contains(&format!("{m}")),
        "{}",
        remote.message
    );
    // Limits: over Zenoh the same refusal as in process, naming the limit, before any work.
    for (what, req) in [
        ("max_basis", learn(100_000)),
        (
            "k_range",
            LearnRequest {
                k: Some(1e9),
                ..learn(20)
            },
        ),
        (
            "alpha_s_range",
            LearnRequest {
                alpha_s: Some(1e-9),
                ..learn(20)
            },
        ),
    ] {
        let r = within(s.remote.learn("big", req.clone()))
            .await
            .unwrap_err();
        let l = within(s.local.learn("big", req)).await.unwrap_err();
        assert_eq!(r.code, ErrorCode::LimitExceeded, "{r}");
        assert!(r.message.contains(what), "{}", r.message);
        assert_eq!(r, l);
    }
    for (tau, want, what) in [
        (1e9, ErrorCode::LimitExceeded, "max_plan_s"),
        (1e-300, ErrorCode::PlanRejected, "min_tau_floor"),
    ] {
        let req = ExecuteRequest {
            version: None,
            tau: Tau::Value(tau),
            start: Start::Current,
            goals: vec![],
            feedback: Default::default(),
        };
        let r = within(s.remote.execute("foam", req.clone()))
            .await
            .unwrap_err();
        let l = within(s.local.execute("foam", req)).await.unwrap_err();
        assert_eq!(r.code, want, "{r}");
        assert!(r.message.contains(what), "{}", r.message);
        assert_eq!(r, l);
        if want == ErrorCode::PlanRejected {
            // The τ named passes: it is the one `auto` runs.
            assert_eq!(r.min_tau, Some(m), "{r}");
        }
    }
    assert_eq!(
        code(
            within(s.remote.execute(
                "none",
                ExecuteRequest {
                    version: None,
                    tau: Tau::Auto,
                    start: Start::Current,
                    goals: vec![],
                    feedback: Default::default(),
                }
            ))
            .await
        ),
        ErrorCode::NotFound
    );
    for id in ["exec-404", "x/y"] {
        assert_eq!(
            code(within(s.remote.execution(id)).await),
            ErrorCode::NotFound
        );
        assert_eq!(
            code(within(s.remote.cancel_execution(id)).await),
            ErrorCode::NotFound
        );
    }

    // Delete: every version goes, then the name is unknown, as in process.
    assert_eq!(within(s.remote.delete_skill("foam")).await.unwrap(), 2);
    assert_eq!(
        code(within(s.remote.skill("foam", None)).await),
        ErrorCode::NotFound
    );
    assert_eq!(
        code(within(s.local.skill("foam", Some(1))).await),
        ErrorCode::NotFound
    );
    assert!(within(s.remote.list_skills()).await.unwrap().is_empty());
    for name in ["foam", "a b"] {
        assert_eq!(
            code(within(s.remote.delete_skill(name)).await),
            ErrorCode::NotFound
        );
        assert_eq!(
            code(within(s.local.delete_skill(name)).await),
            ErrorCode::NotFound
        );
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recording_whose_stop_fails_is_kept_and_stored_by_a_later_stop() {
    let s = Setup::new("zapi_rec_keep").await;
    let rec = within(s.remote.start_recording(StartRecording {
        name: "early".into(),
        arms: Some(vec!["left".into()]),
        bodies: None,
        source: RecordingSource::Setpoint,
        decimate: None,
    }))
    .await
    .unwrap();
    let publisher = setpoint_publisher(&s, "left").await;
    for k in 0..2 {
        put_setpoint(&publisher, k, &moving(k)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    // Two samples are not a demonstration: refused, and nothing is lost.
    let e = within(s.remote.stop_recording(&rec.id)).await.unwrap_err();
    assert_eq!(e.code, ErrorCode::InvalidDemonstration, "{e}");
    assert!(e.message.contains("still recording"), "{}", e.message);
    assert!(
        within(s.remote.list_demonstrations())
            .await
            .unwrap()
            .is_empty()
    );
    for k in 2..40 {
        put_setpoint(&publisher, k, &moving(k)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let done = within(s.remote.stop_recording(&rec.id)).await.unwrap();
    let got = s.skills.store().demonstration(&done.id).unwrap().unwrap();
    let samples = &got.arms[0].1;
    // Both samples from before the failed stop are in, first of all.
    assert_eq!((samples[0].t, samples[1].t), (0.0, 0.01));
    assert!(
        samples.len() >= 20 && samples.len() <= 40,
        "{}",
        samples.len()
    );
    assert_eq!(
        code(within(s.remote.stop_recording(&rec.id)).await),
        ErrorCode::NotFound
    );
    s.stop().await;
}
