//! `dqdmp bench soak`: the whole system under its steady load for a long window. `dqdmp up`
//! (both arms over Zenoh, skills, gateway), `dqdmp mocap` reading a fake QTM that streams 10
//! bodies at 140 Hz, and `dqdmp filter` turning two of them into 1 kHz set-points, as separate
//! processes on loopback; a bimanual skill executed over HTTP every `--skill-every` seconds.
//!
//! Figures: poses and set-points lost (sequence gaps seen by this process's subscriber),
//! mocap publish → set-point latency, CPU and RSS of each process over the first and the last
//! 10 s of the window, executions succeeded, and the executions' commands as the arms saw them
//! (late, bridged, the smallest margin before a command's tick).
//!
//! `--zenoh-config DIR` runs it over the secure layout of `deploy/secure/make-certs.sh DIR`
//! instead: a router from its file, the arm service (robot role), skills and gateway (server
//! role), mocap and filter each as its own process with its role's file, so every command
//! crosses the router as it does between hosts.

use super::layout::Layout;
use super::{Dist, Kill, clock_ticks, cpu_ticks, dist, rss_mb, setpoint_of};
use anyhow::{Context, bail};
use clap::Args;
use dqdmp_mocap::qtm::{FakeBody, FakeQtm};
use dqdmp_msgs::{Keys, PoseSample, decode_sample};
use dqdmp_runtime::{CancellationToken, ConfigFile, Node, free_local_port, loopback_settings};
use serde::Serialize;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const BODIES: usize = 10;
const MOCAP_HZ: f64 = 140.0;
/// CPU and RSS are read over windows this long at the start and the end.
const STAT_WINDOW: Duration = Duration::from_secs(10);

/// `dqdmp bench soak`.
#[derive(Debug, Args)]
pub struct SoakArgs {
    /// Measurement window, seconds.
    #[arg(long, default_value_t = 600.0)]
    duration: f64,
    /// Seconds between skill executions.
    #[arg(long, default_value_t = 30.0)]
    skill_every: f64,
    /// JSON output.
    #[arg(long)]
    json: bool,
    /// The secure layout's directory (`deploy/secure/make-certs.sh DIR`): a router from its
    /// `router.json5`, every service with its role's file (default: plain TCP on loopback).
    #[arg(long, value_name = "DIR")]
    zenoh_config: Option<PathBuf>,
}

/// The executions' command streams as the arms counted them (their reports), over every arm.
#[derive(Debug, Default, Serialize)]
struct Commands {
    received: u64,
    late: u64,
    bridged_ticks: u64,
    /// The smallest margin any command arrived with before its tick [ms].
    min_margin_ms: f64,
}

#[derive(Debug, Default, Serialize)]
struct Stream {
    received: u64,
    lost: u64,
}

#[derive(Debug, Serialize)]
struct ProcWindow {
    cpu_percent: f64,
    rss_mb: f64,
}

#[derive(Debug, Serialize)]
struct ProcSoak {
    start: ProcWindow,
    end: ProcWindow,
    peak_rss_mb: f64,
}

#[derive(Debug, Serialize)]
struct SoakReport {
    layout: String,
    duration_s: f64,
    poses: Stream,
    bodies: usize,
    setpoints: BTreeMap<String, Stream>,
    mocap_to_setpoint: Dist,
    executions: u64,
    executions_succeeded: u64,
    executions_other: Vec<String>,
    commands: Commands,
    processes: BTreeMap<String, ProcSoak>,
}

#[derive(Default)]
struct Seq {
    first: Option<u64>,
    last: u64,
    received: u64,
}

impl Seq {
    fn see(&mut self, s: u64) {
        self.first.get_or_insert(s);
        self.last = self.last.max(s);
        self.received += 1;
    }
    fn stream(&self) -> Stream {
        let expected = self.first.map_or(0, |f| self.last - f + 1);
        Stream {
            received: self.received,
            lost: expected.saturating_sub(self.received),
        }
    }
}

#[derive(Default)]
struct Acc {
    on: bool,
    poses: BTreeMap<String, Seq>,
    setpoints: BTreeMap<String, Seq>,
    last_source: BTreeMap<String, u64>,
    latency: Vec<f64>,
}

/// Waits until something listens on `127.0.0.1:port` (at most 60 s). The probe connects and
/// closes before any handshake, which a Zenoh listener logs at debug level only.
fn wait_listening(port: u16) -> anyhow::Result<()> {
    let addr = SocketAddr::from(([127, 0, 0, 1], port));
    let t0 = Instant::now();
    while TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_err() {
        if t0.elapsed() > Duration::from_secs(60) {
            bail!("nothing listens on {addr} after 60 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}

/// One request, `Connection: close`: status and JSON body.
fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: Option<&Value>,
) -> anyhow::Result<(u16, Value)> {
    let payload = body.map(Value::to_string).unwrap_or_default();
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(5))?;
    s.set_read_timeout(Some(Duration::from_secs(60)))?;
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{payload}",
        payload.len()
    )?;
    let mut resp = String::new();
    s.read_to_string(&mut resp)?;
    let (head, rest) = resp.split_once("\r\n\r\n").unwrap_or((&resp, ""));
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    Ok((status, serde_json::from_str(rest).unwrap_or(Value::Null)))
}

/// `GET /v1/arms` until both arms have a state; their TCP translations.
fn arm_translations(addr: SocketAddr) -> anyhow::Result<BTreeMap<String, [f64; 3]>> {
    let t0 = Instant::now();
    loop {
        if let Ok((200, v)) = http(addr, "GET", "/v1/arms", None) {
            let arms: BTreeMap<String, [f64; 3]> = v["arms"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|a| {
                    let t: [f64; 3] =
                        serde_json::from_value(a["state"]["pose"]["translation"].clone()).ok()?;
                    Some((a["arm"].as_str()?.to_owned(), t))
                })
                .collect();
            if arms.len() == 2 {
                return Ok(arms);
            }
        }
        if t0.elapsed() > Duration::from_secs(60) {
            bail!("the arms did not answer through the gateway within 60 s");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn csv(samples: &[dqdmp_dmp::io::Sample]) -> anyhow::Result<String> {
    let mut buf = Vec::new();
    dqdmp_dmp::io::write_csv(&mut buf, samples)?;
    Ok(String::from_utf8(buf)?)
}

/// Uploads a 5 s bimanual foam demonstration starting at the arms and learns it as `soak`.
fn learn(addr: SocketAddr) -> anyhow::Result<()> {
    let arms = arm_translations(addr)?;
    let v = |n: &str| {
        arms.get(n)
            .map(|t| dqdmp_dq::nalgebra::Vector3::new(t[0], t[1], t[2]))
    };
    let (Some(l), Some(r)) = (v("left"), v("right")) else {
        bail!("no left and right arm");
    };
    let foam = dqdmp_skills::synthetic::Foam {
        centre: 0.5 * (l + r),
        width: (l - r).norm(),
        duration: 5.0,
        ..Default::default()
    };
    let (left, right) = foam.sample(100.0, 0.0, 0.0, 1);
    let body = json!({"name": "soak", "arms": {"left": {"format": "csv", "data": csv(&left)?}, "right": {"format": "csv", "data": csv(&right)?}}});
    let (s, d) = http(addr, "POST", "/v1/demonstrations", Some(&body))?;
    if s != 201 {
        bail!("uploading the demonstration: {s} {d}");
    }
    let req = json!({"name": "soak", "demonstration": d["id"], "method": "coupled", "basis": 40});
    let (s, k) = http(addr, "POST", "/v1/skills", Some(&req))?;
    if s != 201 {
        bail!("learning: {s} {k}");
    }
    Ok(())
}

/// Ten bodies on slow circles (2 s apart in phase), `n` frames at 140 Hz.
fn qtm_frames(n: usize) -> Vec<Vec<FakeBody>> {
    let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    (0..n)
        .map(|k| {
            let t = k as f64 / MOCAP_HZ;
            (0..BODIES)
                .map(|b| {
                    let a = 0.5 * t + b as f64;
                    let p = [
                        (100.0 * b as f64 + 50.0 * a.cos()) as f32,
                        (50.0 * a.sin()) as f32,
                        1000.0,
                    ];
                    Some((p, identity, 0.5))
                })
                .collect()
        })
        .collect()
}

fn body_name(b: usize) -> String {
    match b {
        0 => "left".into(),
        1 => "right".into(),
        _ => format!("body{b}"),
    }
}

#[derive(Clone, Copy)]
struct Snap {
    at: Instant,
    cpu: Option<f64>,
}

fn window(a: Snap, b: Snap) -> f64 {
    match (a.cpu, b.cpu) {
        (Some(x), Some(y)) => (y - x) / clock_ticks() / (b.at - a.at).as_secs_f64() * 100.0,
        _ => f64::NAN,
    }
}

/// Entry point.
pub fn soak(a: &SoakArgs) -> anyhow::Result<ExitCode> {
    if !(a.duration.is_finite() && a.duration >= 2.0 * STAT_WINDOW.as_secs_f64()) {
        bail!(
            "--duration must be at least {} s",
            2 * STAT_WINDOW.as_secs()
        );
    }
    if !(a.skill_every.is_finite() && a.skill_every > 0.0) {
        bail!("--skill-every must be > 0");
    }
    let exe = std::env::current_exe().context("locating the dqdmp binary")?;
    let layout = Layout::from_arg(a.zenoh_config.as_deref())?;
    let ns = layout.namespace(format!("soak{}", std::process::id()))?;
    let dir = std::env::temp_dir().join(format!("dqdmp-soak-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let rt = tokio::runtime::Runtime::new()?;
    let stop = CancellationToken::new();
    // The fake QTM streams the whole window and a minute of start-up.
    let qtm_port = rt.block_on(
        FakeQtm {
            names: (0..BODIES).map(body_name).collect(),
            frames: qtm_frames(((a.duration + 60.0) * MOCAP_HZ) as usize),
            rate_hz: MOCAP_HZ,
            garbage_after: None,
        }
        .spawn(stop.clone()),
    )?;
    let config = dir.join("soak.toml");
    std::fs::write(
        &config,
        format!(
            "[mocap]\nsource = {{ kind = \"qtm\", host = \"127.0.0.1\", port = {qtm_port} }}\n\
             [mocap.bodies.left]\narm = \"left\"\n[mocap.bodies.right]\narm = \"right\"\n"
        ),
    )?;
    let (p_up, p_mocap, p_filter) = (free_local_port()?, free_local_port()?, free_local_port()?);
    let http_addr: SocketAddr = format!("127.0.0.1:{}", free_local_port()?).parse()?;
    let spawn = |args: Vec<String>| -> anyhow::Result<Child> {
        Command::new(&exe)
            .args(args)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .context("spawning dqdmp")
    };
    let ep = |p: u16| format!("tcp/127.0.0.1:{p}");
    let s = |x: &str| x.to_owned();
    let cfg = config.display().to_string();
    let data = dir.join("data").display().to_string();
    // Each process starts once the ones it connects to listen, and the bench's own session
    // once all do: a Zenoh peer whose connect endpoints do not answer yet warns that its
    // start conditions were not met. Killed in reverse when dropped: the services before the
    // router they talk through.
    let mut names: Vec<&str> = Vec::new();
    let mut guard = Kill(Vec::new());
    let mut procs = |name: &'static str, child: Child| {
        names.push(name);
        guard.0.push(child);
    };
    if let Some(router) = layout.start_router(&exe)? {
        procs("router", router);
    }
    let with = |mut v: Vec<String>, role: &str| {
        v.extend(layout.role(role));
        v
    };
    match layout {
        Layout::Plain => {
            let up = spawn(vec![
                s("up"),
                s("--namespace"),
                ns.clone(),
                s("--data-dir"),
                data,
                s("--http-addr"),
                http_addr.to_string(),
                s("--listen"),
                ep(p_up),
            ])?;
            procs("up", up);
            wait_listening(p_up)?;
            let mocap = spawn(vec![
                s("mocap"),
                s("--config"),
                cfg.clone(),
                s("--namespace"),
                ns.clone(),
                s("--listen"),
                ep(p_mocap),
                s("--connect"),
                ep(p_up),
            ])?;
            procs("mocap", mocap);
            wait_listening(p_mocap)?;
            let filter = spawn(vec![
                s("filter"),
                s("--config"),
                cfg,
                s("--namespace"),
                ns.clone(),
                s("--listen"),
                ep(p_filter),
                s("--connect"),
                format!("{},{}", ep(p_up), ep(p_mocap)),
            ])?;
            procs("filter", filter);
            wait_listening(p_filter)?;
        }
        Layout::Secure(_) => {
            procs("arm", spawn(with(vec![s("arm")], "robot"))?);
            let skills = with(vec![s("skills"), s("--data-dir"), data], "server");
            procs("skills", spawn(skills)?);
            let gateway = with(
                vec![s("gateway"), s("--http-addr"), http_addr.to_string()],
                "server",
            );
            procs("gateway", spawn(gateway)?);
            procs(
                "mocap",
                spawn(with(vec![s("mocap"), s("--config"), cfg.clone()], "mocap"))?,
            );
            procs(
                "filter",
                spawn(with(vec![s("filter"), s("--config"), cfg], "robot"))?,
            );
        }
    }
    let pids: Vec<(&str, u32)> = names
        .iter()
        .zip(&guard.0)
        .map(|(n, c)| (*n, c.id()))
        .collect();
    guard.0.reverse();

    let report = rt.block_on(async {
        let node = layout
            .open_viewer(&ns, async || {
                Ok(Node::open_settings(
                    loopback_settings(0, &[p_up, p_mocap, p_filter], &ns),
                    ConfigFile::default(),
                    CancellationToken::new(),
                )
                .await?)
            })
            .await?;
        let keys = Keys::new(&ns)?;
        let acc = Arc::new(Mutex::new(Acc::default()));
        let (acc_p, keys_p) = (acc.clone(), keys.clone());
        let poses_sub = node
            .session
            .declare_subscriber(keys.mocap_pose_any()?)
            .callback(move |sample| {
                let Ok(p) = decode_sample::<PoseSample>(&sample) else {
                    return;
                };
                let Some(dqdmp_msgs::Key::MocapPose { body }) =
                    keys_p.parse(sample.key_expr().as_str())
                else {
                    return;
                };
                if let Ok(mut g) = acc_p.lock()
                    && g.on
                {
                    g.poses.entry(body).or_default().see(p.sequence);
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let (acc_s, keys_s) = (acc.clone(), keys.clone());
        let setpoints_sub = node
            .session
            .declare_subscriber(keys.teleop_setpoint_any()?)
            .callback(move |sample| {
                let Some((arm, sp)) = setpoint_of(&keys_s, &sample) else {
                    return;
                };
                let Ok(mut g) = acc_s.lock() else { return };
                if !g.on {
                    return;
                }
                let g = &mut *g;
                g.setpoints.entry(arm.clone()).or_default().see(sp.sequence);
                // The first set-point carrying a new sample: its latency from the mocap publish.
                if let Some(src) = sp.source
                    && g.last_source
                        .insert(arm, src.sequence)
                        .is_some_and(|s| s != src.sequence)
                {
                    g.latency
                        .push(sp.publish_time_ns.saturating_sub(src.publish_time_ns) as f64 / 1e3);
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;

        tokio::task::spawn_blocking(move || learn(http_addr)).await??;
        // Wait until both arms get set-points and all bodies arrive, then start clean.
        if let Ok(mut g) = acc.lock() {
            g.on = true;
        }
        let t0 = Instant::now();
        loop {
            tokio::time::sleep(Duration::from_millis(100)).await;
            let ready = acc
                .lock()
                .map(|g| g.setpoints.len() >= 2 && g.poses.len() >= BODIES)
                .unwrap_or(false);
            if ready {
                break;
            }
            if t0.elapsed() > Duration::from_secs(60) {
                bail!("set-points for both arms and {BODIES} bodies did not arrive within 60 s");
            }
        }
        if let Ok(mut g) = acc.lock() {
            *g = Acc {
                on: true,
                ..Acc::default()
            };
        }
        let snap = |pid: u32| Snap {
            at: Instant::now(),
            cpu: cpu_ticks(pid),
        };
        let w0 = Instant::now();
        let start0: Vec<Snap> = pids.iter().map(|p| snap(p.1)).collect();
        let mut start1: Option<(Vec<Snap>, Vec<f64>)> = None;
        let mut end0: Option<Vec<Snap>> = None;
        let total = Duration::from_secs_f64(a.duration);
        let every = Duration::from_secs_f64(a.skill_every);
        let mut next_exec = w0;
        let mut executions: Vec<String> = Vec::new();
        let mut refused: Vec<String> = Vec::new();
        eprintln!("soaking for {} s ...", a.duration);
        while w0.elapsed() < total {
            if start1.is_none() && w0.elapsed() >= STAT_WINDOW {
                start1 = Some((
                    pids.iter().map(|p| snap(p.1)).collect(),
                    pids.iter().map(|p| rss_mb(p.1, "VmRSS:")).collect(),
                ));
            }
            if end0.is_none() && w0.elapsed() >= total - STAT_WINDOW {
                end0 = Some(pids.iter().map(|p| snap(p.1)).collect());
            }
            if Instant::now() >= next_exec {
                next_exec += every;
                // Each execution at the demonstrated place (the identity transform, reached by
                // the approach): from "current" every run would start where the last one
                // ended and the repeated task would walk the arms into a joint limit.
                let req = json!({"tau": "auto", "start": {"transform": {
                    "translation": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0]}}});
                let r = tokio::task::spawn_blocking(move || {
                    http(http_addr, "POST", "/v1/skills/soak/executions", Some(&req))
                })
                .await?;
                match r {
                    Ok((202, e)) => executions.push(e["id"].as_str().unwrap_or("").to_owned()),
                    Ok((s, e)) => refused.push(format!("refused {s}: {e}")),
                    Err(e) => refused.push(format!("refused: {e}")),
                }
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let end1: Vec<Snap> = pids.iter().map(|p| snap(p.1)).collect();
        let g = std::mem::take(&mut *acc.lock().map_err(|_| anyhow::anyhow!("poisoned"))?);
        let window_s = w0.elapsed().as_secs_f64();
        let (start1, rss0) = start1.context("window too short")?;
        let end0 = end0.context("window too short")?;
        let mut processes = BTreeMap::new();
        for (i, (name, pid)) in pids.iter().enumerate() {
            processes.insert(
                (*name).to_owned(),
                ProcSoak {
                    start: ProcWindow {
                        cpu_percent: window(start0[i], start1[i]),
                        rss_mb: rss0[i],
                    },
                    end: ProcWindow {
                        cpu_percent: window(end0[i], end1[i]),
                        rss_mb: rss_mb(*pid, "VmRSS:"),
                    },
                    peak_rss_mb: rss_mb(*pid, "VmHWM:"),
                },
            );
        }
        // The last execution may still run: wait for every one to end.
        let mut succeeded = 0;
        let mut other = refused;
        let mut commands = Commands {
            min_margin_ms: f64::INFINITY,
            ..Commands::default()
        };
        for id in &executions {
            let path = format!("/v1/executions/{id}");
            let t0 = Instant::now();
            loop {
                let p = path.clone();
                let (_, st) =
                    tokio::task::spawn_blocking(move || http(http_addr, "GET", &p, None)).await??;
                let state = st["state"].as_str().unwrap_or("").to_owned();
                if !["pending", "running"].contains(&state.as_str()) {
                    for arm in st["report"]["arms"].as_object().into_iter().flatten() {
                        let stream = &arm.1["stream"];
                        let n = |k: &str| stream[k].as_u64().unwrap_or(0);
                        commands.received += n("received");
                        commands.late += n("late");
                        commands.bridged_ticks += n("bridged_ticks");
                        if let Some(m) = stream["min_margin_ms"].as_f64() {
                            commands.min_margin_ms = commands.min_margin_ms.min(m);
                        }
                    }
                }
                if state == "succeeded" {
                    succeeded += 1;
                    break;
                }
                if !["pending", "running"].contains(&state.as_str())
                    || t0.elapsed() > Duration::from_secs(60)
                {
                    other.push(format!("{id}: {state} {}", st["message"]));
                    break;
                }
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        }
        let mut poses = Stream::default();
        for s in g.poses.values() {
            let x = s.stream();
            poses.received += x.received;
            poses.lost += x.lost;
        }
        let report = SoakReport {
            layout: layout.name(),
            duration_s: window_s,
            bodies: g.poses.len(),
            poses,
            setpoints: g
                .setpoints
                .iter()
                .map(|(k, v)| (k.clone(), v.stream()))
                .collect(),
            mocap_to_setpoint: dist(g.latency),
            executions: executions.len() as u64,
            executions_succeeded: succeeded,
            executions_other: other,
            commands,
            processes,
        };
        // Its subscribers go first and the streams to them stop, then the session: one closed
        // while poses still arrive logs each sample it can no longer resolve as an error.
        drop((poses_sub, setpoints_sub));
        tokio::time::sleep(Duration::from_millis(200)).await;
        node.close().await?;
        Ok::<SoakReport, anyhow::Error>(report)
    });
    // The services first, then their fake QTM: no reconnect noise at the end.
    drop(guard);
    stop.cancel();
    let _ = std::fs::remove_dir_all(&dir);
    let report = report?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_soak(&report);
    }
    Ok(ExitCode::SUCCESS)
}

fn print_soak(r: &SoakReport) {
    println!("{}: window {:.1} s", r.layout, r.duration_s);
    println!(
        "poses ({} bodies at {MOCAP_HZ} Hz): received {}, lost {}",
        r.bodies, r.poses.received, r.poses.lost
    );
    for (arm, s) in &r.setpoints {
        println!(
            "set-points {arm} (1 kHz): received {}, lost {}",
            s.received, s.lost
        );
    }
    let d = &r.mocap_to_setpoint;
    println!(
        "mocap publish -> set-point publish: n={} p50 {:.1} us  p99 {:.1} us  max {:.1} us",
        d.n, d.p50_us, d.p99_us, d.max_us
    );
    println!(
        "executions: {} started, {} succeeded",
        r.executions, r.executions_succeeded
    );
    for o in &r.executions_other {
        println!("  {o}");
    }
    let c = &r.commands;
    println!(
        "executions' commands at the arms: {} received, {} late, {} ticks bridged, smallest margin {:.1} ms",
        c.received, c.late, c.bridged_ticks, c.min_margin_ms
    );
    for (name, p) in &r.processes {
        println!(
            "{name:<7} CPU {:>5.1} % -> {:>5.1} %  RSS {:>6.1} MB -> {:>6.1} MB  peak RSS {:>6.1} MB",
            p.start.cpu_percent, p.end.cpu_percent, p.start.rss_mb, p.end.rss_mb, p.peak_rss_mb
        );
    }
}
