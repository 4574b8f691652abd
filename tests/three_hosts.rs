//! Three hosts in network namespaces, the layout of `deploy/README.md`: `tracker` runs
//! `dqdmp mocap`, `robot` runs `dqdmp arm` and `dqdmp filter`, `server` runs `dqdmp router`,
//! `dqdmp skills` and `dqdmp gateway`. Each host is a namespace with one veth onto a bridge
//! that lives in a namespace of its own; addresses come only from the documentation range
//! 198.51.100.0/24 and exist only inside those namespaces. Everything made here is removed by
//! a guard's `Drop`, also when an assertion fails (names carry the test's pid, so runs never
//! collide; namespaces of runs that died by a signal are removed by the next run).
//!
//! Over HTTP from the server host (curl inside its namespace) a bimanual skill is uploaded,
//! learned and executed; a teleoperation run streams mocap → filter → arm across the hosts.
//! Faults, each printing its figures: kill -9 of the router mid-execution then a restart, and
//! the robot host's link down for 2 s; kill -9 of the skills service mid-execution, of the
//! filter mid-teleoperation (then the operator's resume over HTTP), and of the skills service
//! during a burst of 200 uploads and learns from four clients. A probe (this test binary again, run inside the robot
//! namespace, see [`netns_probe`]) records every arm state the arm publishes, straight from
//! the arm's own listener so the router's death does not blind it.
//!
//! Every scenario runs over the secure layout of `deploy/secure/make-certs.sh` (QUIC with
//! client certificates and access control by role; `Layout::Secure`: the one parameter that
//! switches the hosts' Zenoh flags to their roles' files). Plain TCP keeps one run of the
//! skill and the router kill beside it, where the probe also reads the arm at its own
//! listener while the router is down.
//!
//! Needs root (namespaces) and openssl (the certificates); where either is missing every test
//! here prints one line saying so and passes.

#![allow(clippy::unwrap_used)]

use serde_json::{Value, json};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_dqdmp");
/// Bound on any wait; the runs below take seconds.
const LONG: Duration = Duration::from_secs(90);
const ROUTER_PORT: u16 = 7447;
/// The arm's own Zenoh listener on the robot host's loopback (the probe's way in).
const ARM_PORT: u16 = 7450;
const HTTP: &str = "127.0.0.1:8080";
const HOSTS: [(&str, u8); 3] = [("tracker", 11), ("robot", 12), ("server", 13)];
const PREFIX: &str = "dqdmp-h";

/// Which Zenoh layout the hosts use.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Layout {
    /// Plain TCP endpoints, no authentication.
    Plain,
    /// `deploy/secure/`: QUIC with mutual TLS 1.3 and access control by certificate.
    Secure,
}

fn addr(host: &str) -> String {
    let last = HOSTS.iter().find(|h| h.0 == host).unwrap().1;
    format!("198.51.100.{last}")
}

fn run(cmd: &mut Command) -> Result<String, String> {
    let o = cmd.output().map_err(|e| format!("{cmd:?}: {e}"))?;
    if o.status.success() {
        Ok(String::from_utf8_lossy(&o.stdout).into_owned())
    } else {
        Err(format!(
            "{cmd:?}: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        ))
    }
}

fn ip(args: &[&str]) -> Result<String, String> {
    run(Command::new("ip").args(args))
}

fn pid_alive(pid: &str) -> bool {
    Path::new("/proc").join(pid).exists()
}

/// The namespaces of one run; deleting them deletes every link and address made inside.
struct Net {
    tag: String,
    made: Vec<String>,
    dir: tempfile::TempDir,
    layout: Layout,
}

impl Drop for Net {
    fn drop(&mut self) {
        for ns in self.made.iter().rev() {
            if let Err(e) = ip(&["netns", "del", ns]) {
                eprintln!("cleanup: {e}");
            }
        }
    }
}

impl Net {
    /// Makes the bridge and the three hosts, or `Ok(None)` where namespaces are not permitted.
    fn create(test: &str, layout: Layout) -> Result<Option<Net>, String> {
        if layout == Layout::Secure
            && !Command::new("openssl")
                .arg("version")
                .output()
                .is_ok_and(|o| o.status.success())
        {
            println!("skipped {test}: openssl not found (make-certs.sh needs it)");
            return Ok(None);
        }
        // Namespaces of earlier runs that were killed (no Drop ran): their pid is gone.
        if let Ok(list) = ip(&["netns", "list"]) {
            for name in list.lines().filter_map(|l| l.split_whitespace().next()) {
                if let Some(rest) = name.strip_prefix(PREFIX)
                    && let Some(pid) = rest.split('-').next()
                    && !pid_alive(pid)
                {
                    let _ = ip(&["netns", "del", name]);
                }
            }
        }
        let tag = format!("{PREFIX}{}-{test}", std::process::id());
        let mut net = Net {
            tag,
            made: Vec::new(),
            dir: tempfile::tempdir().map_err(|e| e.to_string())?,
            layout,
        };
        let bridge = net.ns("br");
        if let Err(e) = ip(&["netns", "add", &bridge]) {
            println!("skipped {test}: network namespaces not permitted here ({e})");
            return Ok(None);
        }
        net.made.push(bridge.clone());
        ip(&["-n", &bridge, "link", "set", "lo", "up"])?;
        ip(&["-n", &bridge, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", &bridge, "link", "set", "br0", "up"])?;
        for (host, _) in HOSTS {
            let ns = net.ns(host);
            ip(&["netns", "add", &ns])?;
            net.made.push(ns.clone());
            let side = format!("v-{host}");
            ip(&[
                "-n", &bridge, "link", "add", &side, "type", "veth", "peer", "name", "eth0",
                "netns", &ns,
            ])?;
            ip(&["-n", &bridge, "link", "set", &side, "master", "br0", "up"])?;
            ip(&["-n", &ns, "link", "set", "lo", "up"])?;
            ip(&[
                "-n",
                &ns,
                "addr",
                "add",
                &format!("{}/24", addr(host)),
                "dev",
                "eth0",
            ])?;
            ip(&["-n", &ns, "link", "set", "eth0", "up"])?;
        }
        if layout == Layout::Secure {
            let script = concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../deploy/secure/make-certs.sh"
            );
            // As an operator would: on the router's host, which checks that it has the
            // address the router is to listen on.
            let ep = format!("quic/{}:{ROUTER_PORT}", addr("server"));
            run(Command::new("ip")
                .args(["netns", "exec", &net.ns("server"), "bash", script])
                .arg(net.certs())
                .args(["--listen", &ep, "--connect", &ep]))?;
        }
        Ok(Some(net))
    }

    fn ns(&self, host: &str) -> String {
        format!("{}-{host}", self.tag)
    }

    fn certs(&self) -> PathBuf {
        self.dir.path().join("certs")
    }

    /// The robot host's link to the bridge, down or up.
    fn link(&self, host: &str, up: bool) {
        let side = format!("v-{host}");
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.ns("br"), "link", "set", &side, state]).unwrap();
    }

    /// The Zenoh flags of a service of `role` (`router`, `mocap`, `robot`, `server`).
    fn zenoh_args(&self, role: &str) -> Vec<String> {
        let router = format!("{}:{ROUTER_PORT}", addr("server"));
        match self.layout {
            Layout::Plain if role == "router" => vec!["--listen".into(), format!("tcp/{router}")],
            // The files of deploy/hosts/ name the router already.
            Layout::Plain => Vec::new(),
            Layout::Secure => {
                let file = self.certs().join(format!("{role}.json5"));
                let mut v = vec!["--zenoh-config".into(), file.display().to_string()];
                if role != "router" {
                    v.extend(["--connect".into(), format!("quic/{router}")]);
                }
                v
            }
        }
    }

    /// `dqdmp ARGS` inside `host`'s namespace, its log beside the others.
    fn spawn(&self, host: &str, name: &str, args: &[String]) -> Proc {
        let log = self.dir.path().join(format!("{name}.log"));
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", &self.ns(host), BIN])
            .args(args)
            // DQDMP_THREE_HOSTS_LOG: the services' log filter (default `warn`), to look into
            // a failure through the log tails the test prints.
            .env(
                "RUST_LOG",
                std::env::var("DQDMP_THREE_HOSTS_LOG").unwrap_or_else(|_| "warn".into()),
            )
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(
                std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(&log)
                    .unwrap(),
            );
        let child = cmd.spawn().unwrap();
        Proc {
            child: Some(child),
            log,
            cmd,
        }
    }

    /// One HTTP request from the server host (curl in its namespace): status and JSON body.
    fn http(&self, method: &str, path: &str, body: Option<&Value>) -> (u16, Value) {
        let mut c = Command::new("ip");
        c.args([
            "netns",
            "exec",
            &self.ns("server"),
            "curl",
            "-sS",
            "-m",
            "60",
        ])
        .args(["-X", method, "-H", "Content-Type: application/json"])
        .args(["-w", "\n%{http_code}"]);
        if body.is_some() {
            c.args(["--data-binary", "@-"]);
        }
        c.arg(format!("http://{HTTP}{path}"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::null());
        let mut child = c.spawn().unwrap();
        let mut stdin = child.stdin.take().unwrap();
        if let Some(b) = body {
            stdin.write_all(b.to_string().as_bytes()).unwrap();
        }
        drop(stdin);
        let out = child.wait_with_output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        let (json, code) = text.rsplit_once('\n').unwrap_or(("", &text));
        (
            code.trim().parse().unwrap_or(0),
            serde_json::from_str(json).unwrap_or(Value::Null),
        )
    }

    /// Waits until the gateway's health lists every service of the three hosts.
    fn wait_services(&self) {
        let want = ["mocap", "arm", "filter", "skills", "gateway"];
        let t0 = Instant::now();
        loop {
            let (s, v) = self.http("GET", "/v1/health", None);
            let seen: Vec<&str> = v["services"]
                .as_array()
                .map(|a| a.iter().filter_map(|x| x["service"].as_str()).collect())
                .unwrap_or_default();
            if s == 200 && want.iter().all(|w| seen.contains(w)) {
                return;
            }
            assert!(
                t0.elapsed() < LONG,
                "services seen through the gateway: {seen:?}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// Waits until the arms answer through the gateway with a state each.
    fn wait_arms(&self) -> Value {
        let t0 = Instant::now();
        loop {
            let (s, v) = self.http("GET", "/v1/arms", None);
            if s == 200
                && v["arms"]
                    .as_array()
                    .is_some_and(|a| a.len() == 2 && a.iter().all(|x| !x["state"].is_null()))
            {
                return v;
            }
            assert!(
                t0.elapsed() < LONG,
                "arms not seen through the gateway: {s} {v}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// Where the probe connects: the arm's own listener (plain), else through the router
    /// with the viewer's certificate (which may read arm states).
    fn probe_connect(&self) -> String {
        match self.layout {
            Layout::Plain => format!("tcp/127.0.0.1:{ARM_PORT}"),
            Layout::Secure => format!("file:{}", self.certs().join("viewer.json5").display()),
        }
    }

    /// Starts the probe inside the robot namespace for `seconds`, recording arm states.
    fn probe(&self, seconds: f64) -> Probe {
        let out = self.dir.path().join("probe.tsv");
        let exe = std::env::current_exe().unwrap();
        let child = Command::new("ip")
            .args(["netns", "exec", &self.ns("robot")])
            .arg(exe)
            .args([
                "--exact",
                "netns_probe",
                "--nocapture",
                "--test-threads",
                "1",
            ])
            .env("DQDMP_NETNS_PROBE", self.probe_connect())
            .env("DQDMP_NETNS_PROBE_OUT", &out)
            .env("DQDMP_NETNS_PROBE_SECONDS", seconds.to_string())
            .stdout(Stdio::null())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        // The probe writes a first line once it is subscribed.
        while std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0) == 0 {
            assert!(t0.elapsed() < LONG, "probe did not start");
            std::thread::sleep(Duration::from_millis(50));
        }
        Probe { child, out }
    }
}

/// A `dqdmp` process in a namespace (`ip netns exec` execs it, so its pid is the service's).
struct Proc {
    child: Option<Child>,
    log: PathBuf,
    cmd: Command,
}

impl Proc {
    /// SIGKILL: no shutdown handler runs.
    fn kill9(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// Starts the same command again.
    fn restart(&mut self) {
        self.kill9();
        self.child = Some(self.cmd.spawn().unwrap());
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill9();
        if std::thread::panicking() {
            let text = std::fs::read_to_string(&self.log).unwrap_or_default();
            eprintln!("--- {} (last lines)", self.log.display());
            let tail: Vec<&str> = text.lines().rev().take(20).collect();
            for l in tail.iter().rev() {
                eprintln!("{l}");
            }
        }
    }
}

struct Probe {
    child: Child,
    out: PathBuf,
}

/// One arm state as the probe wrote it.
#[derive(Debug, Clone)]
struct Sample {
    arm: String,
    sequence: u64,
    time_ns: u64,
    status: String,
    owner: String,
    stream_sequence: Option<u64>,
    received: u64,
    refused: u64,
    dq: [f64; 7],
}

impl Probe {
    fn finish(mut self) -> Vec<Sample> {
        let t0 = Instant::now();
        while self.child.try_wait().unwrap().is_none() {
            assert!(t0.elapsed() < LONG, "probe did not end");
            std::thread::sleep(Duration::from_millis(50));
        }
        std::fs::read_to_string(&self.out)
            .unwrap()
            .lines()
            .skip(1)
            .filter_map(|l| {
                let f: Vec<&str> = l.split('\t').collect();
                (f.len() == 15).then(|| Sample {
                    arm: f[0].into(),
                    sequence: f[1].parse().unwrap(),
                    time_ns: f[2].parse().unwrap(),
                    status: f[3].into(),
                    owner: f[4].into(),
                    stream_sequence: f[5].parse().ok(),
                    received: f[6].parse().unwrap(),
                    refused: f[7].parse().unwrap(),
                    dq: std::array::from_fn(|i| f[8 + i].parse().unwrap()),
                })
            })
            .collect()
    }
}

/// How `arm` came to rest after `after_ns`: the largest per-tick change of any joint
/// velocity (rad/s) between consecutive states up to rest (states the probe missed are not
/// bridged: only neighbours count), the ticks from the first state after `after_ns` to the
/// first at rest (every |dq| < 1e-3 rad/s), the statuses seen on the way.
fn braking(samples: &[Sample], arm: &str, after_ns: u64) -> (f64, u64, Vec<String>) {
    let mine: Vec<&Sample> = samples
        .iter()
        .filter(|s| s.arm == arm && s.time_ns >= after_ns)
        .collect();
    let rest = mine
        .iter()
        .position(|s| s.dq.iter().all(|v| v.abs() < 1e-3))
        .unwrap_or_else(|| panic!("{arm} never came to rest ({} states)", mine.len()));
    let stop = &mine[..=rest];
    let mut worst = 0f64;
    for w in stop.windows(2) {
        if w[1].sequence == w[0].sequence + 1 {
            for j in 0..7 {
                worst = worst.max((w[1].dq[j] - w[0].dq[j]).abs());
            }
        }
    }
    let mut statuses: Vec<String> = stop.iter().map(|s| s.status.clone()).collect();
    statuses.dedup();
    (worst, stop[rest].sequence - stop[0].sequence, statuses)
}

/// The largest joint speed of `arm` in its first `stopping` state after `after_ns`: near zero
/// when it braked along its path and its stream ended at rest, the plan's speed when its own
/// stop began mid-motion.
fn speed_when_stopping(samples: &[Sample], arm: &str, after_ns: u64) -> Option<f64> {
    samples
        .iter()
        .find(|s| s.arm == arm && s.time_ns >= after_ns && s.status == "stopping")
        .map(|s| s.dq.iter().fold(0.0f64, |m, v| m.max(v.abs())))
}

/// How much a counter grew over a series, across resets (a stream's statistics start again
/// with each lease).
fn grown(values: impl Iterator<Item = u64>) -> u64 {
    let mut prev: Option<u64> = None;
    let mut sum = 0;
    for v in values {
        if let Some(p) = prev {
            sum += if v >= p { v - p } else { v };
        }
        prev = Some(v);
    }
    sum
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

/// The whole system on three hosts.
struct System {
    router: Proc,
    _arm: Proc,
    filter: Proc,
    _mocap: Proc,
    skills: Proc,
    _gateway: Proc,
}

fn deploy(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/hosts")).join(name)
}

/// The tracker's file of `deploy/hosts/` with the synthetic two-hand motion in place of QTM
/// (bodies `left` and `right` under the same wire names).
fn tracker_config(net: &Net) -> PathBuf {
    let text = std::fs::read_to_string(deploy("tracker.toml")).unwrap();
    let source = text
        .lines()
        .find(|l| l.starts_with("source = "))
        .unwrap()
        .to_owned();
    let text = text
        .replace(
            &source,
            r#"source = { kind = "synthetic", motion = "scissors" }"#,
        )
        .replace(r#""Right Wrist""#, "right")
        .replace(r#""Left Wrist""#, "left");
    let path = net.dir.path().join("tracker.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// Starts the system on the three hosts with the files of `deploy/hosts/` (in the secure
/// layout, the role's Zenoh file and its `quic/` endpoint override their `[session]`).
fn start(net: &Net) -> System {
    let mut router_args = vec!["router".to_owned()];
    router_args.extend(net.zenoh_args("router"));
    let router = net.spawn("server", "router", &router_args);
    let t0 = Instant::now();
    // Services that find no router at start give up on it; wait until it listens (a TCP
    // connection for plain TCP; QUIC is UDP, so its bound socket).
    let listening = || match net.layout {
        Layout::Plain => Command::new("ip")
            .args(["netns", "exec", &net.ns("server"), "bash", "-c"])
            .arg(format!("exec 3<>/dev/tcp/{}/{ROUTER_PORT}", addr("server")))
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success()),
        Layout::Secure => Command::new("ip")
            .args(["netns", "exec", &net.ns("server"), "ss", "-Hlun"])
            .arg(format!("sport = :{ROUTER_PORT}"))
            .output()
            .is_ok_and(|o| o.status.success() && !o.stdout.is_empty()),
    };
    while !listening() {
        assert!(t0.elapsed() < LONG, "router did not listen");
        std::thread::sleep(Duration::from_millis(100));
    }
    let args = |cmd: &str, role: &str, file: &Path, extra: &[&str]| {
        let mut v = vec![
            cmd.to_owned(),
            "--config".into(),
            file.display().to_string(),
        ];
        v.extend(net.zenoh_args(role));
        v.extend(extra.iter().map(|s| (*s).to_owned()));
        v
    };
    let robot = deploy("robot.toml");
    let server = deploy("server.toml");
    // Plain layout: the arm also listens on its host's loopback for the probe (as a peer it
    // keeps its router link as the clients do).
    let arm_listen = format!("tcp/127.0.0.1:{ARM_PORT}");
    let arm_extra: &[&str] = match net.layout {
        Layout::Plain => &["--mode", "peer", "--listen", &arm_listen],
        Layout::Secure => &[],
    };
    let arm = net.spawn("robot", "arm", &args("arm", "robot", &robot, arm_extra));
    let filter = net.spawn("robot", "filter", &args("filter", "robot", &robot, &[]));
    let mocap = net.spawn(
        "tracker",
        "mocap",
        &args("mocap", "mocap", &tracker_config(net), &[]),
    );
    let data = net.dir.path().join("data");
    let skills = net.spawn(
        "server",
        "skills",
        &args(
            "skills",
            "server",
            &server,
            &["--data-dir", data.to_str().unwrap()],
        ),
    );
    let gateway = net.spawn(
        "server",
        "gateway",
        &args("gateway", "server", &server, &["--http-addr", HTTP]),
    );
    System {
        router,
        _arm: arm,
        filter,
        _mocap: mocap,
        skills,
        _gateway: gateway,
    }
}

fn csv(samples: &[dqdmp_dmp::io::Sample]) -> String {
    let mut buf = Vec::new();
    dqdmp_dmp::io::write_csv(&mut buf, samples).unwrap();
    String::from_utf8(buf).unwrap()
}

fn translation(arms: &Value, arm: &str) -> dqdmp_dq::nalgebra::Vector3<f64> {
    let a = arms["arms"]
        .as_array()
        .unwrap()
        .iter()
        .find(|a| a["arm"] == arm)
        .unwrap();
    let t: Vec<f64> = serde_json::from_value(a["state"]["pose"]["translation"].clone()).unwrap();
    dqdmp_dq::nalgebra::Vector3::new(t[0], t[1], t[2])
}

/// Uploads a bimanual foam demonstration of `seconds` starting at the arms and learns it as
/// `foam`.
fn learn_foam(net: &Net, seconds: f64) {
    net.wait_services();
    let arms = net.wait_arms();
    let (l, r) = (translation(&arms, "left"), translation(&arms, "right"));
    let foam = dqdmp_skills::synthetic::Foam {
        centre: 0.5 * (l + r),
        width: (l - r).norm(),
        duration: seconds,
        ..Default::default()
    };
    let (left, right) = foam.sample(100.0, 0.0, 0.0, 1);
    let body = json!({"name": "foam", "arms": {"left": {"format": "csv", "data": csv(&left)}, "right": {"format": "csv", "data": csv(&right)}}});
    let (s, d) = net.http("POST", "/v1/demonstrations", Some(&body));
    assert_eq!(s, 201, "{d}");
    let (s, k) = net.http(
        "POST",
        "/v1/skills",
        Some(&json!({"name": "foam", "demonstration": d["id"], "method": "coupled", "basis": 40})),
    );
    assert_eq!(s, 201, "{k}");
}

/// Posts an execution of `foam`; its id once accepted (202), or the refusal.
fn execute(net: &Net) -> Result<String, (u16, Value)> {
    let (s, e) = net.http(
        "POST",
        "/v1/skills/foam/executions",
        Some(&json!({"tau": "auto", "start": "current"})),
    );
    if s == 202 {
        Ok(e["id"].as_str().unwrap().to_owned())
    } else {
        Err((s, e))
    }
}

fn execution(net: &Net, id: &str) -> Value {
    net.http("GET", &format!("/v1/executions/{id}"), None).1
}

fn wait_done(net: &Net, id: &str) -> Value {
    let t0 = Instant::now();
    loop {
        let st = execution(net, id);
        if st["state"]
            .as_str()
            .is_some_and(|s| !["pending", "running"].contains(&s))
        {
            return st;
        }
        assert!(t0.elapsed() < LONG, "execution {id} did not finish: {st}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn wait_running(net: &Net, id: &str, progress: f64) {
    let t0 = Instant::now();
    loop {
        let st = execution(net, id);
        if st["state"] == "running" && st["progress"].as_f64().unwrap_or(0.0) >= progress {
            return;
        }
        assert!(
            st["state"] == "pending" || st["state"] == "running",
            "execution {id} ended early: {st}"
        );
        assert!(t0.elapsed() < LONG, "execution {id} not running: {st}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A finished execution succeeded and its planned commands reached each arm across the hosts
/// (counts of the arm's own stream statistics, in the report): all but a few, which the arm
/// bridged; returns `(commands, [(arm, received, late, bridged)])`.
fn assert_delivered(done: &Value) -> (u64, Vec<(String, u64, u64, u64)>) {
    assert_eq!(done["state"], "succeeded", "{done}");
    let report = &done["report"];
    let n = report["commands"].as_u64().unwrap();
    assert!(n > 1000, "{report}");
    let mut out = Vec::new();
    for arm in ["left", "right"] {
        let stream = &report["arms"][arm]["stream"];
        let count = |k: &str| stream[k].as_u64().unwrap();
        let (received, late, bridged) = (count("received"), count("late"), count("bridged_ticks"));
        assert!(received + late <= n, "{arm}: {stream}");
        assert!(20 * (received + late) >= 19 * n, "{arm}: {stream}");
        assert!(count("executed") + bridged <= n, "{arm}: {stream}");
        assert!(report["arms"][arm]["error"].is_null(), "{report}");
        out.push((arm.to_owned(), received, late, bridged));
    }
    (n, out)
}

/// After a fault: the first execution accepted may still meet the tail of the fault (a
/// reconnecting link delivering late); it ends either way, and if it failed (with a reason)
/// the next one must succeed, with no manual step between.
fn settles(net: &Net, first: &str, fault: &str) {
    let done = wait_done(net, first);
    if done["state"] == "succeeded" {
        assert_delivered(&done);
        println!("{fault}: the first execution accepted after it succeeded");
        return;
    }
    let reason = done["message"].as_str().unwrap_or("");
    assert!(done["state"] == "failed" && !reason.is_empty(), "{done}");
    println!("{fault}: the first execution accepted after it failed: {reason}");
    let (again, _, _) = accepted_after(net, Instant::now());
    assert_delivered(&wait_done(net, &again));
    println!("{fault}: the next one succeeded");
}

/// Retries an execution until one is accepted; the time from `since`.
fn accepted_after(net: &Net, since: Instant) -> (String, Duration, usize) {
    let mut refused = 0;
    loop {
        let last = match execute(net) {
            Ok(id) => return (id, since.elapsed(), refused),
            Err(e) => e,
        };
        refused += 1;
        assert!(
            since.elapsed() < LONG,
            "no execution accepted; the last refusal: {last:?}; arms {}",
            net.wait_arms()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// One three-host system at a time: the machine has few cores and 1 kHz streams to keep.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[test]
fn three_hosts_bimanual_skill_over_http_and_teleoperation() {
    let _one = serial();
    if let Some(net) = Net::create("secure", Layout::Secure).unwrap() {
        skill_and_teleoperation(&net);
    }
}

/// Plain TCP beside the secure layout: the skill, then the router's kill, with the probe at
/// the arm's own listener showing how the arms came to rest while the router was down.
#[test]
fn three_hosts_plain_tcp_skill_and_router_kill() {
    let _one = serial();
    let Some(net) = Net::create("plain", Layout::Plain).unwrap() else {
        return;
    };
    let mut sys = start(&net);
    learn_foam(&net, 6.0);
    let id = execute(&net).unwrap();
    let (n, arms) = assert_delivered(&wait_done(&net, &id));
    println!(
        "three hosts (Plain): bimanual execution {id} succeeded, {n} commands per arm over the router; \
         (arm, received, late, bridged ticks): {arms:?}"
    );
    arms_rest(&net);
    router_kill(&net, &mut sys);
}

/// Waits until both arms rest with no lease (an execution's plan has run out).
fn arms_rest(net: &Net) {
    let t0 = Instant::now();
    while !net.wait_arms()["arms"].as_array().unwrap().iter().all(|a| {
        let st = &a["state"];
        st["status"] == "idle"
            && st["owner"].is_null()
            && st["dq"].as_array().is_some_and(|dq| {
                dq.iter()
                    .all(|v| v.as_f64().is_some_and(|v| v.abs() < 1e-4))
            })
    }) {
        assert!(t0.elapsed() < LONG, "the arms did not come to rest");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Replaces the filter by one that teleoperates and waits until it holds both leases.
fn start_teleop(net: &Net, sys: &mut System) {
    sys.filter.kill9();
    let mut cmd_args = vec![
        "filter".to_owned(),
        "--config".into(),
        deploy("robot.toml").display().to_string(),
    ];
    cmd_args.extend(net.zenoh_args("robot"));
    cmd_args.push("--teleop".into());
    sys.filter = net.spawn("robot", "filter-teleop", &cmd_args);
    wait_teleop(net);
}

fn wait_teleop(net: &Net) {
    let t0 = Instant::now();
    while !net.wait_arms()["arms"].as_array().unwrap().iter().all(|a| {
        a["state"]["owner"]
            .as_str()
            .is_some_and(|o| o.starts_with("teleop/"))
    }) {
        assert!(t0.elapsed() < LONG, "teleoperation did not take the leases");
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The arms' latched errors as the gateway shows them (null when clear).
fn arm_errors(net: &Net) -> Vec<Value> {
    net.wait_arms()["arms"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["state"]["error"].clone())
        .collect()
}

#[test]
fn three_hosts_skills_and_filter_kill() {
    let _one = serial();
    let Some(net) = Net::create("kill", Layout::Secure).unwrap() else {
        return;
    };
    let mut sys = start(&net);
    learn_foam(&net, 6.0);

    // kill -9 of the skills service mid-execution, restart after 1 s.
    let id = execute(&net).unwrap();
    wait_running(&net, &id, 0.2);
    let probe = net.probe(3.0);
    let killed_ns = unix_ns();
    sys.skills.kill9();
    std::thread::sleep(Duration::from_secs(1));
    sys.skills.restart();
    let restarted = Instant::now();
    let samples = probe.finish();
    for arm in ["left", "right"] {
        let (step, ticks, statuses) = braking(&samples, arm, killed_ns);
        // The stream stops with the service: the arm's watchdog brakes it; nothing latches
        // (libfranka would at most raise communication_constraints_violation).
        assert!(
            !statuses.iter().any(|s| s == "error"),
            "{arm}: {statuses:?}"
        );
        // Nobody streams the braked commands: the arm service brakes both arms along the
        // paths they buffered, so each is at rest on its path when its stream ends.
        let speed = speed_when_stopping(&samples, arm, killed_ns);
        assert!(
            speed.is_none_or(|v| v < 0.02),
            "{arm}: {speed:?} rad/s when its stream ended"
        );
        println!(
            "skills kill -9, {arm}: at rest {ticks} ticks after the kill, largest per-tick joint velocity change {step:.5} rad/s; joint speed when the stream ended {speed:?} rad/s (braked along the buffered path); statuses {statuses:?}"
        );
    }
    for e in arm_errors(&net) {
        assert!(
            e.is_null() || e == "communication_constraints_violation",
            "{e}"
        );
    }
    // The interrupted execution reads back failed, with its reason, from the restarted store.
    let t0 = Instant::now();
    let old = loop {
        let (s, v) = net.http("GET", &format!("/v1/executions/{id}"), None);
        if s == 200 && v["state"] != "running" && v["state"] != "pending" {
            break v;
        }
        assert!(
            t0.elapsed() < LONG,
            "execution {id} after the restart: {s} {v}"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(old["state"], "failed", "{old}");
    let reason = old["message"].as_str().unwrap_or("").to_owned();
    assert!(!reason.is_empty(), "{old}");
    let (next, reconnect, refused) = accepted_after(&net, restarted);
    println!(
        "skills kill -9: restart -> next execution accepted {:.0} ms ({refused} refused); the interrupted one reads back failed: {reason}",
        reconnect.as_secs_f64() * 1e3
    );
    settles(&net, &next, "skills kill -9");

    // kill -9 of the filter mid-teleoperation, restart, resume over HTTP.
    arms_rest(&net);
    start_teleop(&net, &mut sys);
    let probe = net.probe(3.0);
    std::thread::sleep(Duration::from_millis(500));
    let killed_ns = unix_ns();
    sys.filter.kill9();
    std::thread::sleep(Duration::from_secs(1));
    sys.filter.restart();
    let samples = probe.finish();
    for arm in ["left", "right"] {
        let (step, ticks, statuses) = braking(&samples, arm, killed_ns);
        assert!(
            !statuses.iter().any(|s| s == "error"),
            "{arm}: {statuses:?}"
        );
        println!(
            "filter kill -9, {arm}: at rest {ticks} ticks after the kill (the watchdog), largest per-tick joint velocity change {step:.5} rad/s; statuses {statuses:?}"
        );
    }
    // The operator resumes each arm; teleoperation runs on from the arm's pose.
    let t0 = Instant::now();
    for arm in ["left", "right"] {
        let r = loop {
            let (s, r) = net.http("POST", &format!("/v1/teleop/{arm}/resume"), None);
            if s == 200 {
                break r;
            }
            // The restarted filter may not have joined yet.
            assert!(t0.elapsed() < LONG, "resume {arm}: {s} {r}");
            std::thread::sleep(Duration::from_millis(200));
        };
        assert_eq!(r["arm"], arm, "{r}");
        println!("filter kill -9, {arm}: resume answered {r}");
    }
    wait_teleop(&net);
    let probe = net.probe(2.0);
    let samples = probe.finish();
    for arm in ["left", "right"] {
        let mine: Vec<&Sample> = samples.iter().filter(|s| s.arm == arm).collect();
        let received = grown(mine.iter().map(|s| s.received));
        let following = mine.iter().filter(|s| s.status == "following").count();
        assert!(
            received > 500,
            "{arm}: {received} commands after the resume"
        );
        assert!(!mine.iter().any(|s| s.status == "error"), "{arm}");
        println!(
            "filter kill -9, {arm}: after restart + resume {received} commands accepted, {following} of {} states following, no error",
            mine.len()
        );
    }
    assert!(arm_errors(&net).iter().all(Value::is_null));
}

/// One acknowledged write of the burst: what the client was told.
#[derive(Debug)]
enum Acked {
    Demo {
        id: String,
        samples: u64,
    },
    Skill {
        name: String,
        version: u64,
        demo: String,
    },
}

#[test]
fn three_hosts_skills_kill_during_a_write_burst() {
    let _one = serial();
    let Some(net) = Net::create("burst", Layout::Secure).unwrap() else {
        return;
    };
    let mut sys = start(&net);
    net.wait_services();
    let arms = net.wait_arms();
    let r = translation(&arms, "right");
    const CLIENTS: usize = 4;
    const OPS: usize = 200;
    let acked = std::sync::Mutex::new(Vec::<Acked>::new());
    let failed = std::sync::atomic::AtomicUsize::new(0);
    let done = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|scope| {
        for c in 0..CLIENTS {
            let (net, acked, failed, done) = (&net, &acked, &failed, &done);
            scope.spawn(move || {
                // Each client: upload, learn it, and again: OPS / CLIENTS writes.
                let mut k = 0;
                while k < OPS / CLIENTS {
                    let samples = 100 + 10 * c + k;
                    let foam = dqdmp_skills::synthetic::Foam {
                        centre: r,
                        duration: samples as f64 / 100.0,
                        ..Default::default()
                    };
                    let (_, right) = foam.sample(100.0, 0.0, 0.0, 1);
                    let body = json!({"name": format!("burst{c}-{k}"), "arms": {"right": {"format": "csv", "data": csv(&right)}}});
                    let (s, d) = net.http("POST", "/v1/demonstrations", Some(&body));
                    k += 1;
                    done.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    if s != 201 {
                        failed.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                        continue;
                    }
                    let id = d["id"].as_str().unwrap().to_owned();
                    let n = d["arms"][0]["samples"].as_u64().unwrap_or(right.len() as u64);
                    acked.lock().unwrap().push(Acked::Demo { id: id.clone(), samples: n });
                    if k >= OPS / CLIENTS {
                        break;
                    }
                    let name = format!("burst{c}");
                    let (s, sk) = net.http(
                        "POST",
                        "/v1/skills",
                        Some(&json!({"name": name, "demonstration": id, "method": "coupled", "basis": 10})),
                    );
                    k += 1;
                    done.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    if s != 201 {
                        failed.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                        continue;
                    }
                    acked.lock().unwrap().push(Acked::Skill {
                        name,
                        version: sk["version"].as_u64().unwrap(),
                        demo: id,
                    });
                }
            });
        }
        // kill -9 of the skills service a quarter into the burst, restart after 1 s.
        let t0 = Instant::now();
        while done.load(std::sync::atomic::Ordering::SeqCst) < OPS / 4 {
            assert!(t0.elapsed() < LONG, "the burst did not start");
            std::thread::sleep(Duration::from_millis(10));
        }
        sys.skills.kill9();
        let at = done.load(std::sync::atomic::Ordering::SeqCst);
        std::thread::sleep(Duration::from_secs(1));
        sys.skills.restart();
        println!("write burst: skills killed after {at} of {OPS} writes were sent");
    });
    let acked = acked.into_inner().unwrap();
    let failed = failed.into_inner();
    // Every acknowledged write reads back whole from the restarted service.
    let t0 = Instant::now();
    while net.http("GET", "/v1/skills", None).0 != 200 {
        assert!(
            t0.elapsed() < LONG,
            "the restarted skills service did not answer"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let (mut demos, mut skills) = (0, 0);
    for a in &acked {
        match a {
            Acked::Demo { id, samples } => {
                let (s, d) = net.http("GET", &format!("/v1/demonstrations/{id}"), None);
                assert_eq!(s, 200, "acknowledged demonstration {id}: {d}");
                assert_eq!(d["arms"][0]["samples"].as_u64(), Some(*samples), "{d}");
                demos += 1;
            }
            Acked::Skill {
                name,
                version,
                demo,
            } => {
                let (s, k) = net.http("GET", &format!("/v1/skills/{name}?version={version}"), None);
                assert_eq!(s, 200, "acknowledged skill {name} v{version}: {k}");
                assert_eq!(k["demonstration"], demo.as_str(), "{k}");
                assert!(k["arms"].as_array().is_some_and(|a| !a.is_empty()), "{k}");
                skills += 1;
            }
        }
    }
    // Nothing stored is partial: every demonstration listed reads back with its samples, every
    // skill listed with its arms.
    let (_, list) = net.http("GET", "/v1/demonstrations", None);
    let listed = list["demonstrations"].as_array().unwrap();
    let mut partial = 0;
    for d in listed {
        let (s, full) = net.http(
            "GET",
            &format!("/v1/demonstrations/{}", d["id"].as_str().unwrap()),
            None,
        );
        if s != 200 || full["arms"][0]["samples"].as_u64().is_none_or(|n| n < 100) {
            partial += 1;
        }
    }
    let (_, sk) = net.http("GET", "/v1/skills", None);
    for k in sk["skills"].as_array().unwrap() {
        if k["arms"].as_array().is_none_or(Vec::is_empty) {
            partial += 1;
        }
    }
    let acked_demos = acked
        .iter()
        .filter(|a| matches!(a, Acked::Demo { .. }))
        .count();
    println!(
        "write burst: {OPS} writes from {CLIENTS} clients, {} acknowledged ({acked_demos} uploads, {} learns), {failed} refused or cut off; \
         after the restart {demos} + {skills} acknowledged writes present and whole, {} demonstrations stored ({} not acknowledged to their client), {partial} partial",
        acked.len(),
        acked.len() - acked_demos,
        listed.len(),
        listed.len() - acked_demos,
    );
    assert_eq!(partial, 0);
    assert!(listed.len() >= acked_demos);
}

fn skill_and_teleoperation(net: &Net) {
    let mut sys = start(net);
    learn_foam(net, 3.0);
    let id = execute(net).unwrap();
    let (n, arms) = assert_delivered(&wait_done(net, &id));
    println!(
        "three hosts ({:?}): bimanual execution {id} succeeded, {n} commands per arm over the router; \
         (arm, received, late, bridged ticks): {arms:?}",
        net.layout
    );

    // Teleoperation: the filter on the robot host takes both leases and streams what the
    // tracker sends. It anchors at the arms' poses when it takes the leases, so it starts once
    // the arms have run out the execution and rest (an arm still braking moves away from the
    // anchor and refuses the first command as `start_pose_invalid`).
    arms_rest(net);
    start_teleop(net, &mut sys);
    let probe = net.probe(3.0);
    let samples = probe.finish();
    for arm in ["left", "right"] {
        let mine: Vec<&Sample> = samples.iter().filter(|s| s.arm == arm).collect();
        assert!(mine.len() > 1000, "{arm}: {} states in 3 s", mine.len());
        let (first, last) = (mine[0], mine[mine.len() - 1]);
        let leased = mine
            .iter()
            .filter(|s| s.owner.starts_with("teleop/"))
            .count();
        assert!(leased > 0, "{arm}: teleoperation never held the lease");
        let stream_max = mine.iter().filter_map(|s| s.stream_sequence).max();
        // Every command that reaches the arm is counted, accepted (`received`) or refused:
        // what arrives is the tracker's motion through the filter, across the three hosts.
        let received = grown(mine.iter().map(|s| s.received));
        let refused = grown(mine.iter().map(|s| s.refused));
        let ticks = last.sequence - first.sequence;
        // A stall on this loaded machine may stop an arm: the filter then pauses that arm
        // (no command until resumed) instead of restarting the stream away from the arm, so
        // the commands may end early but the arm never latches an error.
        assert!(
            received > 100,
            "{arm}: {received} + {refused} commands reached the arm in {ticks} ticks"
        );
        assert!(
            !mine.iter().any(|s| s.status == "error"),
            "{arm}: an error latched under teleoperation"
        );
        let following = mine.iter().filter(|s| s.status == "following").count();
        let mut statuses: Vec<&str> = mine.iter().map(|s| s.status.as_str()).collect();
        statuses.dedup();
        println!(
            "teleoperation {arm}: {received} commands accepted and {refused} refused by the arm in {ticks} ticks; \
             {following} of {} states following, {leased} under the teleoperation lease, last stream sequence {stream_max:?}; \
             statuses {statuses:?}",
            mine.len()
        );
    }
}

/// The probe over the layout's own path: at the arm's listener (plain TCP), which outlives
/// the router, or through the router (secure: the arm has no listener of its own), which a
/// router kill or a cut link blinds, so then there is nothing to record.
fn fault_probe(net: &Net, seconds: f64) -> Option<Probe> {
    (net.layout == Layout::Plain).then(|| net.probe(seconds))
}

/// How both arms came to rest after a fault at `at_ns`, as the probe saw it.
fn print_braking(probe: Option<Probe>, at_ns: u64, fault: &str) {
    let Some(probe) = probe else {
        println!(
            "{fault}: no arm states while the router path is down (secure layout: the arm listens nowhere else)"
        );
        return;
    };
    let samples = probe.finish();
    for arm in ["left", "right"] {
        let (step, ticks, statuses) = braking(&samples, arm, at_ns);
        println!(
            "{fault}, {arm}: at rest {ticks} ticks after it, largest per-tick joint velocity change {step:.5} rad/s; statuses {statuses:?}"
        );
    }
}

/// kill -9 of the router mid-execution, restart after 1 s: the execution fails with a reason,
/// the next one is accepted and succeeds with no manual step between.
fn router_kill(net: &Net, sys: &mut System) {
    let id = execute(net).unwrap();
    wait_running(net, &id, 0.2);
    let probe = fault_probe(net, 4.0);
    let killed_ns = unix_ns();
    sys.router.kill9();
    std::thread::sleep(Duration::from_secs(1));
    sys.router.restart();
    let restarted = Instant::now();
    let (next, reconnect, refused) = accepted_after(net, restarted);
    print_braking(probe, killed_ns, "router kill -9");
    let old = wait_done(net, &id);
    assert_eq!(old["state"], "failed", "{old}");
    let reason = old["message"].as_str().unwrap_or("");
    assert!(!reason.is_empty(), "{old}");
    println!(
        "router kill -9 ({:?}): restart -> next execution accepted {:.0} ms ({refused} refused); the interrupted one failed: {reason}",
        net.layout,
        reconnect.as_secs_f64() * 1e3
    );
    settles(net, &next, "router kill -9");
}

#[test]
fn three_hosts_router_kill_and_link_cut() {
    let _one = serial();
    let Some(net) = Net::create("fault", Layout::Secure).unwrap() else {
        return;
    };
    let mut sys = start(&net);
    learn_foam(&net, 6.0);
    router_kill(&net, &mut sys);

    // The robot host cut off for 2 s mid-execution.
    let id = execute(&net).unwrap();
    wait_running(&net, &id, 0.2);
    let probe = fault_probe(&net, 4.0);
    let cut_ns = unix_ns();
    net.link("robot", false);
    std::thread::sleep(Duration::from_secs(2));
    net.link("robot", true);
    let up = Instant::now();
    let (next, reconnect, refused) = accepted_after(&net, up);
    print_braking(probe, cut_ns, "robot link down 2 s");
    let old = wait_done(&net, &id);
    assert_eq!(old["state"], "failed", "{old}");
    let reason = old["message"].as_str().unwrap_or("");
    assert!(!reason.is_empty(), "{old}");
    println!(
        "robot link down 2 s ({:?}): link up -> next execution accepted {:.0} ms ({refused} refused); the interrupted one failed: {reason}",
        net.layout,
        reconnect.as_secs_f64() * 1e3
    );
    settles(&net, &next, "robot link down 2 s");
}

/// Not a test of its own: [`Net::probe`] runs this binary with `--exact netns_probe` inside
/// the robot namespace. It subscribes to both arms' states at the arm's own listener and
/// writes one line per state until its time is up.
#[test]
fn netns_probe() {
    let Ok(connect) = std::env::var("DQDMP_NETNS_PROBE") else {
        println!("netns_probe: nothing to do on its own (three_hosts runs it inside a namespace)");
        return;
    };
    let out = PathBuf::from(std::env::var("DQDMP_NETNS_PROBE_OUT").unwrap());
    let seconds: f64 = std::env::var("DQDMP_NETNS_PROBE_SECONDS")
        .unwrap()
        .parse()
        .unwrap();
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let config = match connect.strip_prefix("file:") {
            Some(file) => zenoh::Config::from_file(file).unwrap(),
            None => {
                let mut c = zenoh::Config::default();
                c.insert_json5("mode", "\"client\"").unwrap();
                c.insert_json5("connect/endpoints", &format!("[\"{connect}\"]"))
                    .unwrap();
                c.insert_json5("scouting/multicast/enabled", "false")
                    .unwrap();
                c
            }
        };
        let session = zenoh::open(config).await.unwrap();
        let (tx, rx) = std::sync::mpsc::channel::<(String, dqdmp_msgs::ArmState)>();
        let _sub = session
            .declare_subscriber("dqdmp/arm/*/state")
            .callback(move |s| {
                if let Ok(st) = dqdmp_msgs::decode_sample::<dqdmp_msgs::ArmState>(&s) {
                    let arm = s
                        .key_expr()
                        .as_str()
                        .split('/')
                        .nth(2)
                        .unwrap_or("")
                        .to_owned();
                    let _ = tx.send((arm, st));
                }
            })
            .await
            .unwrap();
        let mut file = std::io::BufWriter::new(std::fs::File::create(&out).unwrap());
        writeln!(
            file,
            "# arm sequence time_ns status owner stream_sequence received refused dq1..dq7"
        )
        .unwrap();
        file.flush().unwrap();
        let t0 = Instant::now();
        while t0.elapsed().as_secs_f64() < seconds {
            let Ok((arm, st)) = rx.recv_timeout(Duration::from_millis(100)) else {
                continue;
            };
            let dq: Vec<String> = st.dq.iter().map(|v| format!("{v:e}")).collect();
            writeln!(
                file,
                "{arm}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}",
                st.sequence,
                st.time_ns,
                format!("{:?}", st.status).to_lowercase(),
                st.owner.clone().unwrap_or_default(),
                st.stream_sequence
                    .map(|s| s.to_string())
                    .unwrap_or_default(),
                st.stream.as_ref().map_or(0, |s| s.received),
                st.refused_commands,
                dq.join("\t")
            )
            .unwrap();
        }
        file.flush().unwrap();
        let _ = session.close().await;
    });
}
