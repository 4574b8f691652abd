//! End to end: the secure layout of `deploy/secure/`. `make-certs.sh` writes a CA, one
//! certificate per role and the Zenoh files into a temporary directory; `dqdmp router` runs
//! from `router.json5` (QUIC only, mutual TLS 1.3, access control) and `dqdmp arm` (robot),
//! `dqdmp mocap` (mocap), `dqdmp skills` and `dqdmp gateway` (server) each from their role's
//! file. Sessions opened here with a role's file (`zenoh::Config::from_file`) check that
//! every role does its job, that a viewer reaches nothing it may not (the arm's counters show
//! nothing arrived; its queries get no reply), and that a client without a certificate of the
//! CA cannot connect at all. A second router with the optional anonymous plain-TCP listener
//! gives a client without a certificate the viewer's read-only rights and nothing more.
//! The main job runs over it: a two-arm skill uploaded, learned and executed over HTTP several
//! times in a row, then teleoperation mocap → filter → arm.

// The serialising guard is held across awaits on purpose: one test's system at a time.
#![allow(clippy::unwrap_used, clippy::await_holding_lock)]

use dqdmp_msgs::{
    ArmCommand, ArmControlReply, ArmFile, ArmState, CreateDemonstration, DemonstrationInfo,
    PoseSample, decode, encode, encoding,
};
use std::collections::{BTreeMap, BTreeSet};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const LONG: Duration = Duration::from_secs(60);
/// One system at a time: each test starts an arm service with its 1 kHz loop, and the main
/// job's executions need the machine's two cores for their streams.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

/// How long a query that the router drops is given to (not) answer.
const DENIED_WAIT: Duration = Duration::from_millis(1500);

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn openssl_missing() -> bool {
    !Command::new("openssl")
        .arg("version")
        .output()
        .is_ok_and(|o| o.status.success())
}

fn make_certs(out: &Path, args: &[&str]) {
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../deploy/secure/make-certs.sh"
    );
    let o = Command::new("bash")
        .arg(script)
        .arg(out)
        .args(args)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "make-certs.sh failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A `dqdmp` process, killed when dropped; its log is printed if the test fails.
struct Proc {
    child: Child,
    log: PathBuf,
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if std::thread::panicking() {
            let text = std::fs::read_to_string(&self.log).unwrap_or_default();
            let tail: Vec<&str> = text.lines().rev().take(30).collect();
            eprintln!("--- {} (last lines)", self.log.display());
            for l in tail.iter().rev() {
                eprintln!("{l}");
            }
        }
    }
}

fn spawn(dir: &Path, name: &str, args: &[&str]) -> Proc {
    let log = dir.join(format!("{name}.log"));
    let child = Command::new(env!("CARGO_BIN_EXE_dqdmp"))
        .args(args)
        .env(
            "RUST_LOG",
            std::env::var("DQDMP_SECURE_LOG").unwrap_or_else(|_| "warn".into()),
        )
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    Proc { child, log }
}

/// Waits until the router accepts TCP connections (clients give up at once otherwise).
fn wait_listening(port: u16) {
    let t0 = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(t0.elapsed() < LONG, "the router did not listen on {port}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Waits until the router's QUIC socket is bound (UDP: nothing to connect to, but the port is
/// then taken).
fn wait_listening_quic(port: u16) {
    let t0 = Instant::now();
    while std::net::UdpSocket::bind(("127.0.0.1", port)).is_ok() {
        assert!(
            t0.elapsed() < LONG,
            "the router did not listen on {port}/udp"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The server role's services with its file: skills (its data under `dir`) and the gateway on
/// a free loopback port; `suffix` names their instances (`skills1`, ...) when not empty.
fn server_role(dir: &Path, file: &str, suffix: &str) -> (Proc, Proc, SocketAddr) {
    let data = dir.join("data");
    let http: SocketAddr = format!("127.0.0.1:{}", free_port()).parse().unwrap();
    let instance = |name: &str| {
        if suffix.is_empty() {
            Vec::new()
        } else {
            vec!["--instance".to_owned(), format!("{name}{suffix}")]
        }
    };
    let args = |name: &str, extra: [&str; 2]| {
        let mut v: Vec<String> = vec![name.into(), "--zenoh-config".into(), file.into()];
        v.extend(instance(name));
        v.extend(extra.iter().map(|s| (*s).to_owned()));
        v
    };
    let run = |name: &str, extra: [&str; 2]| {
        let v = args(name, extra);
        spawn(dir, name, &v.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let skills = run("skills", ["--data-dir", data.to_str().unwrap()]);
    let gateway = run("gateway", ["--http-addr", &http.to_string()]);
    (skills, gateway, http)
}

fn role_config(dir: &Path, role: &str) -> zenoh::Config {
    zenoh::Config::from_file(dir.join(format!("{role}.json5"))).unwrap()
}

async fn open(config: zenoh::Config) -> zenoh::Result<zenoh::Session> {
    tokio::time::timeout(Duration::from_secs(20), zenoh::open(config))
        .await
        .map_err(|_| zenoh::Error::from("timed out opening the session"))?
}

/// A subscriber that keeps only the newest samples. A test that stops reading a default
/// (FIFO) subscriber fills its channel, which blocks the session's receive path: its later
/// query replies never arrive and the router drops the link, so a denial would be
/// indistinguishable from a stalled client.
async fn ring(
    s: &zenoh::Session,
    key: &str,
) -> zenoh::pubsub::Subscriber<zenoh::handlers::RingChannelHandler<zenoh::sample::Sample>> {
    s.declare_subscriber(key)
        .with(zenoh::handlers::RingChannel::new(64))
        .await
        .unwrap()
}

/// Every reply of a `get` as `Ok(payload)` / `Err(payload)`.
async fn get(
    s: &zenoh::Session,
    key: &str,
    body: Option<Vec<u8>>,
    timeout: Duration,
) -> Vec<Result<Vec<u8>, Vec<u8>>> {
    let mut g = s
        .get(key)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout);
    if let Some(b) = body {
        g = g.payload(b);
    }
    let replies = g.await.unwrap();
    let mut out = Vec::new();
    while let Ok(r) = replies.recv_async().await {
        out.push(match r.result() {
            Ok(s) => Ok(s.payload().to_bytes().to_vec()),
            Err(e) => Err(e.payload().to_bytes().to_vec()),
        });
    }
    out
}

/// The arms' own count of refused command packets, read from their state over the control
/// query: any command packet that reaches an arm without its lease's token moves it (a
/// viewer has no token, so anything of its that arrived would show here).
async fn arm_command_counters(server: &zenoh::Session) -> u64 {
    let mut sum = 0;
    for arm in ["left", "right"] {
        sum += arm_state(server, arm).await.refused_commands;
    }
    sum
}

async fn arm_state(server: &zenoh::Session, arm: &str) -> ArmState {
    let key = format!("dqdmp/arm/{arm}/control/state");
    // An empty answer means the router knew no arm queryable at that instant (a client link
    // re-established under load): ask again within the deadline, and say so.
    let t0 = Instant::now();
    loop {
        let replies = get(server, &key, None, Duration::from_secs(5)).await;
        match replies.first() {
            Some(Ok(b)) => match decode::<ArmControlReply>(b).unwrap() {
                ArmControlReply::State(s) => return *s,
                other => panic!("not a state: {other:?}"),
            },
            None if t0.elapsed() < LONG => {
                println!("control/state for {arm}: no queryable answered yet, asking again");
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            other => panic!("no control/state reply for {arm}: {other:?}"),
        }
    }
}

/// Waits until every one of `services` answers on `<root>/@health/**`: by its liveliness
/// token, or by its health queryable.
async fn wait_for_services(s: &zenoh::Session, tokens: bool, services: &[&str]) {
    let t0 = Instant::now();
    loop {
        let replies = if tokens {
            s.liveliness()
                .get("dqdmp/@health/**")
                .timeout(Duration::from_secs(2))
                .await
        } else {
            s.get("dqdmp/@health/**")
                .consolidation(zenoh::query::ConsolidationMode::None)
                .timeout(Duration::from_secs(5))
                .await
        }
        .unwrap();
        let mut seen = BTreeSet::new();
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                seen.insert(s.key_expr().as_str().split('/').nth(2).unwrap().to_owned());
            }
        }
        if services.iter().all(|s| seen.contains(*s)) {
            return;
        }
        let what = if tokens { "tokens" } else { "health replies" };
        assert!(t0.elapsed() < LONG, "{what} from: {seen:?}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// GET over HTTP/1.1 (one request per connection, `Connection: close`).
fn http_get(addr: SocketAddr, path: &str) -> std::io::Result<(u16, serde_json::Value)> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(2))?;
    s.set_read_timeout(Some(Duration::from_secs(30)))?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )?;
    let mut resp = String::new();
    s.read_to_string(&mut resp)?;
    let (head, body) = resp.split_once("\r\n\r\n").unwrap_or((&resp, ""));
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    Ok((status, serde_json::from_str(body).unwrap_or_default()))
}

fn tum(lines: usize) -> String {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/dmp/tests/data/freiburg1_xyz-groundtruth.txt"
    );
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .take(lines)
        .map(|l| format!("{l}\n"))
        .collect()
}

fn forged_command() -> ArmCommand {
    ArmCommand {
        // A token it never got: a forged lease.
        token: dqdmp_msgs::LeaseToken::from_bytes([7; 16]),
        // The largest sequence: accepted, it would lock every real owner out.
        sequence: u64::MAX,
        time_ns: dqdmp_msgs::unix_ns(),
        pose: dqdmp_dq::Udq::identity(),
        velocity: None,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn secure_layout_roles_do_their_jobs_and_nothing_else() {
    if openssl_missing() {
        println!("skipped secure_layout_roles_do_their_jobs_and_nothing_else: openssl not found");
        return;
    }
    let _one = serial();
    let mut tmp = tempfile::tempdir().unwrap();
    tmp.disable_cleanup(std::env::var_os("DQDMP_SECURE_KEEP").is_some());
    let dir = tmp.path().join("certs");
    let port = free_port();
    let listen = format!("quic/127.0.0.1:{port}");
    make_certs(&dir, &["--listen", &listen]);
    let z = |role: &str| dir.join(format!("{role}.json5")).display().to_string();

    let _router = spawn(
        tmp.path(),
        "router",
        &["router", "--zenoh-config", &z("router")],
    );
    wait_listening_quic(port);
    let _arm = spawn(
        tmp.path(),
        "arm",
        &["arm", "--zenoh-config", &z("robot"), "--instance", "robot1"],
    );
    let _mocap = spawn(
        tmp.path(),
        "mocap",
        &[
            "mocap",
            "--zenoh-config",
            &z("mocap"),
            "--instance",
            "mocap1",
        ],
    );
    let (_skills, _gateway, http) = server_role(tmp.path(), &z("server"), "1");

    let server = open(role_config(&dir, "server")).await.unwrap();
    let viewer = open(role_config(&dir, "viewer")).await.unwrap();

    // The server role sees every service's liveliness token (the router's too) ...
    wait_for_services(
        &server,
        true,
        &["arm", "mocap", "skills", "gateway", "router"],
    )
    .await;
    // ... and one health probe on every health key is answered by every service of every
    // role (the router forwards a wildcard query only where a rule includes it).
    wait_for_services(&server, false, &["arm", "mocap", "skills", "gateway"]).await;

    // mocap → viewer: poses; robot → viewer: arm states.
    let poses = ring(&viewer, "dqdmp/mocap/**").await;
    let states = ring(&viewer, "dqdmp/arm/*/state").await;
    let pose = tokio::time::timeout(LONG, poses.recv_async())
        .await
        .unwrap()
        .unwrap();
    let p: PoseSample = dqdmp_msgs::decode_sample(&pose).unwrap();
    assert!(pose.key_expr().as_str().ends_with("/pose"));
    assert!(p.pose.is_some(), "the synthetic hands are tracked");
    let mut arms_seen = BTreeMap::new();
    while arms_seen.len() < 2 {
        let s = tokio::time::timeout(LONG, states.recv_async())
            .await
            .unwrap()
            .unwrap();
        let st: ArmState = dqdmp_msgs::decode_sample(&s).unwrap();
        arms_seen.insert(s.key_expr().as_str().to_owned(), st);
    }
    assert_eq!(
        arms_seen.keys().collect::<Vec<_>>(),
        ["dqdmp/arm/left/state", "dqdmp/arm/right/state"]
    );

    // server → robot: arm control queries are answered.
    let left = arm_state(&server, "left").await;
    assert!(left.error.is_none());
    // server → server: the skills service stores a demonstration the gateway then lists.
    let create = CreateDemonstration {
        name: "secure".into(),
        arms: BTreeMap::from([(
            "right".to_owned(),
            ArmFile {
                format: "tum".into(),
                data: tum(60),
                body: None,
            },
        )]),
    };
    let replies = get(
        &server,
        "dqdmp/demonstrations",
        Some(encode(&create).unwrap()),
        Duration::from_secs(20),
    )
    .await;
    let demo: DemonstrationInfo = match replies.as_slice() {
        [Ok(b)] => decode(b).unwrap(),
        other => panic!("creating a demonstration: {other:?}"),
    };
    assert_eq!(demo.name, "secure");
    let (code, listed) = http_get(http, "/v1/demonstrations").unwrap();
    assert_eq!(code, 200, "{listed}");
    assert!(
        listed["demonstrations"]
            .as_array()
            .unwrap()
            .iter()
            .any(|d| d["id"] == demo.id.as_str()),
        "{listed}"
    );
    // The gateway (server role) reads the arm states.
    let t0 = Instant::now();
    loop {
        let (code, arms) = http_get(http, "/v1/arms").unwrap();
        assert_eq!(code, 200, "{arms}");
        let a = arms["arms"].as_array().unwrap();
        if a.len() == 2 && a.iter().all(|x| !x["state"].is_null()) {
            break;
        }
        assert!(t0.elapsed() < LONG, "{arms}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // The viewer: commands, control queries, skills keys, health and forged replies.
    let before = arm_command_counters(&server).await;
    let refused_before = (
        arm_state(&server, "left").await.refused_commands,
        arm_state(&server, "right").await.refused_commands,
    );
    // Remote samples only: the viewer's own puts below reach its local subscriber.
    let snoop = viewer
        .declare_subscriber("dqdmp/arm/*/command")
        .allowed_origin(zenoh::sample::Locality::Remote)
        .with(zenoh::handlers::RingChannel::new(64))
        .await
        .unwrap();
    let forged_demo = viewer
        .declare_queryable("dqdmp/demonstrations/**")
        .callback(|q| {
            let _ = zenoh::Wait::wait(q.reply(q.key_expr().clone(), b"forged".to_vec()));
        })
        .await
        .unwrap();
    let cmd = encode(&forged_command()).unwrap();
    for arm in ["left", "right"] {
        let key = format!("dqdmp/arm/{arm}/command");
        viewer
            .put(&key, cmd.clone())
            .encoding(encoding::<ArmCommand>())
            .await
            .unwrap();
        viewer.put(&key, vec![0xffu8; 16]).await.unwrap();
    }
    let mut forged_state = left.clone();
    forged_state.sequence = u64::MAX;
    let server_states = ring(&server, "dqdmp/arm/left/state").await;
    viewer
        .put("dqdmp/arm/left/state", encode(&forged_state).unwrap())
        .encoding(encoding::<ArmState>())
        .await
        .unwrap();
    let denied = [
        "dqdmp/arm/left/control/state",
        "dqdmp/arm/left/control/reset",
        "dqdmp/arm/left/control/stop",
        "dqdmp/arm/right/control/move_to_joints",
        "dqdmp/skills/**",
        "dqdmp/skills/anything/delete",
        "dqdmp/executions/**",
        "dqdmp/recordings",
        "dqdmp/@health/**",
    ];
    let answers = futures_join(&viewer, &denied).await;
    for (key, replies) in denied.iter().zip(&answers) {
        // A query the router drops is never finalised, so the viewer's own session ends it
        // with a local `Timeout` error: that is the denial, not an answer.
        let answered: Vec<_> = replies
            .iter()
            .filter(|r| r.as_ref().err().is_none_or(|e| e.as_slice() != b"Timeout"))
            .collect();
        assert!(
            answered.is_empty(),
            "the viewer got replies on {key}: {answered:?}"
        );
    }
    // Those timeouts are the router's denials, not a stalled viewer: its session still
    // receives fresh poses.
    while poses.try_recv().unwrap().is_some() {}
    let fresh = tokio::time::timeout(LONG, poses.recv_async())
        .await
        .expect("the viewer still receives poses after its denied queries")
        .unwrap();
    let fresh: PoseSample = dqdmp_msgs::decode_sample(&fresh).unwrap();
    assert!(
        fresh.sequence > p.sequence,
        "{} after {}",
        fresh.sequence,
        p.sequence
    );
    // The server's list holds the real demonstration only, nothing the viewer forged.
    let listed = get(
        &server,
        "dqdmp/demonstrations/*",
        None,
        Duration::from_secs(5),
    )
    .await;
    assert!(!listed.is_empty());
    for r in &listed {
        let b = r.as_ref().unwrap();
        assert_ne!(b.as_slice(), b"forged");
        assert_eq!(decode::<DemonstrationInfo>(b).unwrap().id, demo.id);
    }
    drop(forged_demo);
    // Nothing the viewer sent reached the arm: its command counters did not move.
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert_eq!(arm_command_counters(&server).await, before);
    assert_eq!(
        (
            arm_state(&server, "left").await.refused_commands,
            arm_state(&server, "right").await.refused_commands
        ),
        refused_before
    );
    while let Ok(Some(s)) = server_states.try_recv() {
        let st: ArmState = dqdmp_msgs::decode_sample(&s).unwrap();
        assert_ne!(st.sequence, u64::MAX, "the viewer's forged state arrived");
    }
    // The counters do see a command that arrives: the server role's (with a token no lease
    // has, so the arm refuses it and its state stays as it is).
    server
        .put("dqdmp/arm/left/command", encode(&forged_command()).unwrap())
        .await
        .unwrap();
    let t0 = Instant::now();
    while arm_command_counters(&server).await == before {
        assert!(
            t0.elapsed() < LONG,
            "the server's command never reached the arm"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // ... and the viewer may not even listen to commands.
    assert!(snoop.try_recv().unwrap().is_none());

    // No certificate of this CA, no connection: QUIC without a client certificate, plain TCP
    // to the QUIC port, and a certificate of another CA.
    let mut no_cert = role_config(&dir, "viewer");
    no_cert
        .insert_json5("transport/link/tls/enable_mtls", "false")
        .unwrap();
    no_cert
        .insert_json5("transport/link/tls/connect_certificate", "null")
        .unwrap();
    no_cert
        .insert_json5("transport/link/tls/connect_private_key", "null")
        .unwrap();
    assert!(
        open(no_cert).await.is_err(),
        "QUIC without a client certificate"
    );
    let mut plain = zenoh::Config::default();
    plain.insert_json5("mode", r#""client""#).unwrap();
    plain
        .insert_json5("connect/endpoints", &format!(r#"["tcp/127.0.0.1:{port}"]"#))
        .unwrap();
    plain
        .insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    assert!(open(plain).await.is_err(), "plain TCP");
    let other = tmp.path().join("other-ca");
    make_certs(&other, &["--listen", &listen]);
    assert!(
        open(role_config(&other, "server")).await.is_err(),
        "a certificate of another CA"
    );

    viewer.close().await.unwrap();
    server.close().await.unwrap();
}

/// The replies to each of `keys` from `s`, all queried at once.
async fn futures_join(s: &zenoh::Session, keys: &[&str]) -> Vec<Vec<Result<Vec<u8>, Vec<u8>>>> {
    let tasks: Vec<_> = keys
        .iter()
        .map(|k| {
            let (s, k) = (s.clone(), (*k).to_owned());
            tokio::spawn(async move { get(&s, &k, Some(b"x".to_vec()), DENIED_WAIT).await })
        })
        .collect();
    let mut out = Vec::new();
    for t in tasks {
        out.push(t.await.unwrap());
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn anonymous_tcp_clients_get_the_viewers_rights_only() {
    let Some(net) = Secure::with_anonymous("anonymous_tcp_clients_get_the_viewers_rights_only")
    else {
        return;
    };
    let (dir, tcp) = (&net.dir, net.anonymous.unwrap());
    let mocap = open(role_config(dir, "mocap")).await.unwrap();
    let robot = open(role_config(dir, "robot")).await.unwrap();
    let server = open(role_config(dir, "server")).await.unwrap();
    let mut anon_cfg = zenoh::Config::default();
    anon_cfg.insert_json5("mode", r#""client""#).unwrap();
    anon_cfg
        .insert_json5("connect/endpoints", &format!(r#"["tcp/127.0.0.1:{tcp}"]"#))
        .unwrap();
    anon_cfg
        .insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    let anon = open(anon_cfg).await.unwrap();

    // The robot role stands in for the arm: its command subscriber and control queryable.
    let commands = ring(&robot, "dqdmp/arm/*/command").await;
    let _control = robot
        .declare_queryable("dqdmp/arm/*/control/*")
        .callback(|q| {
            let _ = zenoh::Wait::wait(q.reply(q.key_expr().clone(), b"done".to_vec()));
        })
        .await
        .unwrap();
    let poses = ring(&anon, "dqdmp/mocap/**").await;
    // Read-only: the poses reach the anonymous client (declarations take a moment to travel,
    // so publish until one arrives).
    let t0 = Instant::now();
    let got = loop {
        mocap
            .put("dqdmp/mocap/hand/pose", b"p".to_vec())
            .await
            .unwrap();
        if let Ok(Ok(s)) =
            tokio::time::timeout(Duration::from_millis(200), poses.recv_async()).await
        {
            break s;
        }
        assert!(t0.elapsed() < LONG, "no pose reached the anonymous client");
    };
    assert_eq!(got.key_expr().as_str(), "dqdmp/mocap/hand/pose");
    // Nothing else: no command, no control query.
    anon.put("dqdmp/arm/left/command", b"forged".to_vec())
        .await
        .unwrap();
    let r = get(&anon, "dqdmp/arm/left/control/stop", None, DENIED_WAIT).await;
    assert!(r.is_empty(), "{r:?}");
    // Authorised clients still are: the server role's command and query go through.
    let t0 = Instant::now();
    loop {
        let r = get(&server, "dqdmp/arm/left/control/stop", None, DENIED_WAIT).await;
        if r.len() == 1 {
            assert_eq!(r[0].as_deref().unwrap(), b"done");
            break;
        }
        assert!(t0.elapsed() < LONG, "the server's query was never answered");
    }
    server
        .put("dqdmp/arm/left/command", b"real".to_vec())
        .await
        .unwrap();
    let first = tokio::time::timeout(LONG, commands.recv_async())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(
        first.payload().to_bytes().as_ref(),
        b"real",
        "only the server's command arrives"
    );
    for s in [anon, server, robot, mocap] {
        s.close().await.unwrap();
    }
}

/// The teleoperation resume: the filter (robot role) serves it, the gateway or an operator's
/// tool (server role) calls it, the viewer may not; and the filter may call the arm's control
/// queries (its lease), which another robot-role session serves.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn teleop_resume_is_for_the_server_role_not_the_viewer() {
    let Some(net) = Secure::start("teleop_resume_is_for_the_server_role_not_the_viewer") else {
        return;
    };
    let dir = &net.dir;
    let filter = open(role_config(dir, "robot")).await.unwrap();
    let arm = open(role_config(dir, "robot")).await.unwrap();
    let server = open(role_config(dir, "server")).await.unwrap();
    let viewer = open(role_config(dir, "viewer")).await.unwrap();
    let resume_key = dqdmp_msgs::Keys::default().teleop_resume("left").unwrap();
    let lease_key = dqdmp_msgs::Keys::default()
        .arm_control("left", dqdmp_msgs::ArmControlOp::Lease)
        .unwrap();
    let _resume = filter
        .declare_queryable(&resume_key)
        .callback(|q| {
            let _ = zenoh::Wait::wait(q.reply(q.key_expr().clone(), b"resumed".to_vec()));
        })
        .await
        .unwrap();
    let _control = arm
        .declare_queryable("dqdmp/arm/*/control/*")
        .callback(|q| {
            let _ = zenoh::Wait::wait(q.reply(q.key_expr().clone(), b"leased".to_vec()));
        })
        .await
        .unwrap();
    // Declarations take a moment to reach the router: ask until answered.
    for (who, session, key, want) in [
        ("server", &server, resume_key.as_str(), &b"resumed"[..]),
        ("filter", &filter, lease_key.as_str(), &b"leased"[..]),
    ] {
        let t0 = Instant::now();
        loop {
            let r = get(session, key, Some(b"x".to_vec()), DENIED_WAIT).await;
            if r.len() == 1 {
                assert_eq!(r[0].as_deref().unwrap(), want, "{who} on {key}");
                break;
            }
            assert!(
                t0.elapsed() < LONG,
                "{who}'s query on {key} was never answered"
            );
        }
    }
    // The viewer's resume is dropped by the router: no reply.
    let r = get(
        &viewer,
        resume_key.as_str(),
        Some(b"x".to_vec()),
        DENIED_WAIT,
    )
    .await;
    assert!(r.is_empty(), "the viewer resumed teleoperation: {r:?}");
    println!(
        "teleoperation resume: answered for the server role, the filter's lease query answered, the viewer's dropped"
    );
    for s in [viewer, server, arm, filter] {
        s.close().await.unwrap();
    }
}

/// The secure layout on loopback (QUIC on a free port) with its router running, one at a time.
struct Secure {
    _one: std::sync::MutexGuard<'static, ()>,
    tmp: tempfile::TempDir,
    dir: PathBuf,
    /// The router's anonymous plain-TCP port, when asked for.
    anonymous: Option<u16>,
    _router: Proc,
}

impl Secure {
    /// `None` (after one line saying so) where openssl is missing.
    fn start(test: &str) -> Option<Self> {
        Self::open(test, false)
    }

    /// The same with the router's optional anonymous (viewer-only) plain-TCP listener.
    fn with_anonymous(test: &str) -> Option<Self> {
        Self::open(test, true)
    }

    fn open(test: &str, anonymous: bool) -> Option<Self> {
        if openssl_missing() {
            println!("skipped {test}: openssl not found");
            return None;
        }
        let one = serial();
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("certs");
        let port = free_port();
        let anonymous = anonymous.then(free_port);
        let mut args = vec!["--listen".to_owned(), format!("quic/127.0.0.1:{port}")];
        if let Some(tcp) = anonymous {
            args.extend(["--anonymous".to_owned(), format!("tcp/127.0.0.1:{tcp}")]);
        }
        make_certs(&dir, &args.iter().map(String::as_str).collect::<Vec<_>>());
        let cfg = dir.join("router.json5");
        let router = spawn(
            tmp.path(),
            "router",
            &["router", "--zenoh-config", cfg.to_str().unwrap()],
        );
        wait_listening_quic(port);
        if let Some(tcp) = anonymous {
            wait_listening(tcp);
        }
        Some(Self {
            _one: one,
            tmp,
            dir,
            anonymous,
            _router: router,
        })
    }

    /// The path of a role's file.
    fn file(&self, role: &str) -> String {
        self.dir.join(format!("{role}.json5")).display().to_string()
    }
}

/// A host file of `deploy/hosts/` for a service beside its role's Zenoh file: its sections
/// without `[session]` (the role file says how to reach the router), with `replace` applied.
fn host_file(out: &Path, name: &str, replace: &[(&str, &str)]) -> PathBuf {
    let src = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/hosts/");
    let text = std::fs::read_to_string(format!("{src}{name}")).unwrap();
    let mut kept = String::new();
    let mut in_session = false;
    for l in text.lines() {
        if l.starts_with('[') {
            in_session = l.trim() == "[session]";
        }
        if !in_session {
            kept.push_str(l);
            kept.push('\n');
        }
    }
    for (from, to) in replace {
        let line = kept
            .lines()
            .find(|l| l.starts_with(from))
            .map(str::to_owned)
            .unwrap_or_else(|| (*from).to_owned());
        kept = kept.replace(&line, to);
    }
    let path = out.join(name);
    std::fs::write(&path, kept).unwrap();
    path
}

/// Polls `f` every 200 ms until it gives a value, failing after [`LONG`].
fn poll<R>(what: &str, mut f: impl FnMut() -> Option<R>) -> R {
    let t0 = Instant::now();
    loop {
        if let Some(r) = f() {
            return r;
        }
        assert!(t0.elapsed() < LONG, "{what}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The arms as the gateway shows them, once both have a state.
fn arms_of(http: &dqdmp_testkit::Http) -> serde_json::Value {
    poll("the arms through the gateway", || {
        let (s, v) = http.get("/v1/arms").ok()?;
        let both = v["arms"]
            .as_array()
            .is_some_and(|a| a.len() == 2 && a.iter().all(|x| !x["state"].is_null()));
        (s == 200 && both).then_some(v)
    })
}

fn arm_field<'a>(arms: &'a serde_json::Value, arm: &str) -> &'a serde_json::Value {
    arms["arms"]
        .as_array()
        .unwrap()
        .iter()
        .find(|a| a["arm"] == arm)
        .map(|a| &a["state"])
        .unwrap()
}

/// The main job over the secure layout on one host: every service from its role's file
/// through the QUIC router, a two-arm skill uploaded, learned and executed over HTTP three
/// times in a row, each to `succeeded` with its commands delivered; then teleoperation
/// mocap → filter → arm.
#[test]
fn secure_layout_runs_skills_and_teleoperation() {
    let Some(net) = Secure::start("secure_layout_runs_skills_and_teleoperation") else {
        return;
    };
    let (tmp, z) = (&net.tmp, |role: &str| net.file(role));
    let robot = host_file(tmp.path(), "robot.toml", &[]);
    let tracker = host_file(
        tmp.path(),
        "tracker.toml",
        &[
            (
                "source = ",
                r#"source = { kind = "synthetic", motion = "scissors" }"#,
            ),
            (r#"[mocap.bodies."Right Wrist"]"#, "[mocap.bodies.right]"),
            (r#"[mocap.bodies."Left Wrist"]"#, "[mocap.bodies.left]"),
        ],
    );
    let robot = robot.to_str().unwrap();
    let _arm = spawn(tmp.path(), "arm", &["arm", "--zenoh-config", &z("robot")]);
    let filter = spawn(
        tmp.path(),
        "filter",
        &["filter", "--zenoh-config", &z("robot"), "--config", robot],
    );
    let _mocap = spawn(
        tmp.path(),
        "mocap",
        &[
            "mocap",
            "--zenoh-config",
            &z("mocap"),
            "--config",
            tracker.to_str().unwrap(),
        ],
    );
    let (_skills, _gateway, addr) = server_role(tmp.path(), &z("server"), "");
    let http = dqdmp_testkit::Http::new(addr);
    poll("every service in the gateway's health", || {
        let (s, v) = http.get("/v1/health").ok()?;
        let seen: Vec<&str> = v["services"]
            .as_array()?
            .iter()
            .filter_map(|x| x["service"].as_str())
            .collect();
        let all = ["mocap", "arm", "filter", "skills", "gateway"]
            .iter()
            .all(|w| seen.contains(w));
        (s == 200 && all).then_some(())
    });

    // A bimanual foam demonstration between the arms' TCPs, learned coupled.
    let arms = arms_of(&http);
    let at = |arm: &str| {
        let t: Vec<f64> =
            serde_json::from_value(arm_field(&arms, arm)["pose"]["translation"].clone()).unwrap();
        dqdmp_dq::nalgebra::Vector3::new(t[0], t[1], t[2])
    };
    let (l, r) = (at("left"), at("right"));
    let foam = dqdmp_skills::synthetic::Foam {
        centre: 0.5 * (l + r),
        width: (l - r).norm(),
        duration: 3.0,
        ..Default::default()
    };
    let (left, right) = foam.sample(100.0, 0.0, 0.0, 1);
    let csv = |s: &[dqdmp_dmp::io::Sample]| {
        let mut buf = Vec::new();
        dqdmp_dmp::io::write_csv(&mut buf, s).unwrap();
        String::from_utf8(buf).unwrap()
    };
    let body = serde_json::json!({"name": "foam", "arms": {
        "left": {"format": "csv", "data": csv(&left)},
        "right": {"format": "csv", "data": csv(&right)}}});
    let (s, d) = http.post("/v1/demonstrations", &body).unwrap();
    assert_eq!(s, 201, "{d}");
    let (s, k) = http
        .post(
            "/v1/skills",
            &serde_json::json!({"name": "foam", "demonstration": d["id"], "method": "coupled", "basis": 40}),
        )
        .unwrap();
    assert_eq!(s, 201, "{k}");

    for run in 1..=3 {
        let (s, e) = http
            .post(
                "/v1/skills/foam/executions",
                &serde_json::json!({"tau": "auto", "start": "current"}),
            )
            .unwrap();
        assert_eq!(s, 202, "execution {run}: {e}");
        let id = e["id"].as_str().unwrap().to_owned();
        let done = poll(&format!("execution {run} ({id}) to finish"), || {
            let (_, v) = http.get(&format!("/v1/executions/{id}")).ok()?;
            let st = v["state"].as_str()?;
            (st != "pending" && st != "running").then_some(v)
        });
        assert_eq!(done["state"], "succeeded", "execution {run}: {done}");
        let report = &done["report"];
        let n = report["commands"].as_u64().unwrap();
        let mut figures = Vec::new();
        for arm in ["left", "right"] {
            let stream = &report["arms"][arm]["stream"];
            let count = |k: &str| stream[k].as_u64().unwrap();
            assert!(report["arms"][arm]["error"].is_null(), "{report}");
            // Every planned command reached the arm in time (the arm bridges at most a few).
            assert!(20 * count("received") >= 19 * n, "{arm}: {stream}");
            figures.push(format!(
                "{arm}: {} of {n} received, {} late, {} bridged, min margin {:.1} ms",
                count("received"),
                count("late"),
                count("bridged_ticks"),
                stream["min_margin_ms"].as_f64().unwrap_or(f64::NAN)
            ));
        }
        println!(
            "secure layout, execution {run} succeeded; {}",
            figures.join("; ")
        );
        // The next starts where this one ended, once both arms rest.
        poll("the arms to rest", || {
            let arms = arms_of(&http);
            let rest = ["left", "right"].iter().all(|a| {
                let st = arm_field(&arms, a);
                st["status"] == "idle" && st["owner"].is_null()
            });
            rest.then_some(())
        });
    }

    // Teleoperation: a filter that takes both leases and streams the tracker's motion.
    drop(filter);
    let _teleop = spawn(
        tmp.path(),
        "filter-teleop",
        &[
            "filter",
            "--zenoh-config",
            &z("robot"),
            "--config",
            robot,
            "--teleop",
        ],
    );
    let received = |arms: &serde_json::Value, arm: &str| {
        arm_field(arms, arm)["stream"]["received"]
            .as_u64()
            .unwrap_or(0)
    };
    let start = poll("teleoperation to take both leases", || {
        let arms = arms_of(&http);
        let leased = ["left", "right"].iter().all(|a| {
            arm_field(&arms, a)["owner"]
                .as_str()
                .is_some_and(|o| o.starts_with("teleop/"))
        });
        leased.then_some(arms)
    });
    std::thread::sleep(Duration::from_secs(3));
    let end = arms_of(&http);
    for arm in ["left", "right"] {
        let st = arm_field(&end, arm);
        assert!(st["error"].is_null(), "{arm} under teleoperation: {st}");
        let grew = received(&end, arm).saturating_sub(received(&start, arm));
        assert!(
            grew > 100,
            "{arm}: {grew} teleoperation commands in 3 s: {st}"
        );
        println!(
            "secure layout, teleoperation {arm}: {grew} commands accepted in 3 s, status {}",
            st["status"]
        );
    }
}
