//! `dqdmp bench pipeline`: the mocap → filter pipeline as two real processes on loopback,
//! measured from a third session (this process).
//!
//! Figures: latency from the mocap publish to the filter's first set-point reflecting that
//! sample (both stamps on this host's wall clock, carried in the payloads), with its transport
//! part (mocap publish → filter receive); Zenoh's own one-way latency (64-byte ping-pong between
//! two sessions over TCP loopback, half the round trip) measured in the same run; the period
//! jitter of the slot-scheduled set-points and how far ahead of its slot each set-point
//! published on a sample's arrival went out; lost set-points (sequence gaps); CPU and RSS of
//! each process.
//!
//! `--zenoh-config DIR` runs mocap and filter over the secure layout of
//! `deploy/secure/make-certs.sh DIR` instead (a router from its file, each with its role's
//! file, this process as the viewer), so each sample crosses the router twice; Zenoh's own
//! figures stay the plain-TCP anchors.

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use dqdmp_msgs::{Keys, SetPoint, decode_sample};
use dqdmp_runtime::CancellationToken;
use dqdmp_runtime::{ConfigFile, Node, free_local_port, loopback_settings};
use serde::Serialize;
use std::collections::BTreeMap;
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

mod layout;
mod soak;

use layout::Layout;

/// `dqdmp bench ...`.
#[derive(Debug, Subcommand)]
pub enum BenchCmd {
    /// Mocap → filter latency, jitter, loss, CPU and RSS, two processes on loopback.
    Pipeline(PipelineArgs),
    /// The whole system under load for a long window: 1 kHz set-points for 2 arms, mocap at
    /// 140 Hz for 10 bodies, a skill every 30 s; losses, latency, CPU and RSS at start and end.
    Soak(soak::SoakArgs),
    /// The echo process of the pipeline bench's cross-process ping-pong (started by it).
    #[command(hide = true)]
    Pong(PongArgs),
}

/// `dqdmp bench pong`.
#[derive(Debug, Args)]
pub struct PongArgs {
    /// Loopback TCP port to listen on.
    #[arg(long)]
    port: u16,
    /// Key root.
    #[arg(long)]
    namespace: String,
}

/// `dqdmp bench pipeline`.
#[derive(Debug, Args)]
pub struct PipelineArgs {
    /// Measurement window, seconds.
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Zenoh ping-pong round trips to time.
    #[arg(long, default_value_t = 5000)]
    pings: usize,
    /// JSON output.
    #[arg(long)]
    json: bool,
    /// The secure layout's directory (`deploy/secure/make-certs.sh DIR`): a router from its
    /// `router.json5`, mocap and filter with their roles' files (default: plain TCP on
    /// loopback, peer to peer).
    #[arg(long, value_name = "DIR")]
    zenoh_config: Option<std::path::PathBuf>,
}

/// Entry point.
pub fn run(cmd: BenchCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        BenchCmd::Pipeline(a) => pipeline(&a),
        BenchCmd::Soak(a) => soak::soak(&a),
        BenchCmd::Pong(a) => pong(&a),
    }
}

#[derive(Debug, Default, Serialize)]
struct Dist {
    n: usize,
    p50_us: f64,
    p99_us: f64,
    max_us: f64,
}

fn dist(mut v: Vec<f64>) -> Dist {
    if v.is_empty() {
        return Dist::default();
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    Dist {
        n: v.len(),
        p50_us: q(0.5),
        p99_us: q(0.99),
        max_us: v[v.len() - 1],
    }
}

#[derive(Debug, Serialize)]
struct ProcStats {
    cpu_percent: f64,
    rss_mb: f64,
    peak_rss_mb: f64,
}

#[derive(Debug, Serialize)]
struct ArmReport {
    received: u64,
    lost: u64,
    /// `|period − 1 ms|` between consecutive slot-scheduled set-points.
    period_jitter_receive: Dist,
    period_jitter_publish: Dist,
    /// Set-points published on a sample's arrival: how far ahead of their slot.
    on_arrival: u64,
    ahead_of_slot: Dist,
}

#[derive(Debug, Serialize)]
struct Report {
    layout: String,
    duration_s: f64,
    /// Half the round trip of 64-byte pings at the mocap rate (every 10 ms) to an echo in
    /// another process: the same hops and the same idle-then-wake pattern as a pose sample.
    zenoh_one_way: Dist,
    /// Half the round trip of back-to-back pings between two sessions of this process (hot
    /// threads, no process wake-up): the floor of what Zenoh can do on this machine.
    zenoh_one_way_in_process: Dist,
    mocap_to_setpoint: Dist,
    mocap_to_filter_receive: Dist,
    arms: BTreeMap<String, ArmReport>,
    mocap: ProcStats,
    filter: ProcStats,
}

struct Kill(Vec<Child>);
impl Drop for Kill {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn clock_ticks() -> f64 {
    // USER_HZ is 100 on every Linux configuration this runs on (sysconf is not in std).
    100.0
}

fn cpu_ticks(pid: u32) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let after = s.rsplit_once(')')?.1;
    let f: Vec<&str> = after.split_whitespace().collect();
    Some(f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?)
}

fn rss_mb(pid: u32, key: &str) -> f64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(key))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

#[derive(Default)]
struct Acc {
    latency: Vec<f64>,
    transport: Vec<f64>,
    per_arm: BTreeMap<String, ArmAcc>,
}

#[derive(Default)]
struct ArmAcc {
    first_seq: Option<u64>,
    last_seq: u64,
    received: u64,
    last_source: Option<u64>,
    prev: Option<Prev>,
    jitter_rx: Vec<f64>,
    jitter_pub: Vec<f64>,
    ahead: Vec<f64>,
}

#[derive(Clone, Copy)]
struct Prev {
    sequence: u64,
    publish_ns: u64,
    rx: Instant,
    on_arrival: bool,
}

/// A set-point sample: its arm and the set-point.
fn setpoint_of(keys: &Keys, sample: &zenoh::sample::Sample) -> Option<(String, SetPoint)> {
    let sp = decode_sample::<SetPoint>(sample).ok()?;
    match keys.parse(sample.key_expr().as_str()) {
        Some(dqdmp_msgs::Key::TeleopSetPoint { arm }) => Some((arm, sp)),
        _ => None,
    }
}

fn pipeline(a: &PipelineArgs) -> anyhow::Result<ExitCode> {
    if !(a.duration.is_finite() && a.duration > 0.0) {
        bail!("--duration must be > 0");
    }
    let exe = std::env::current_exe().context("locating the dqdmp binary")?;
    let layout = Layout::from_arg(a.zenoh_config.as_deref())?;
    let ns = layout.namespace(format!("bench{}", std::process::id()))?;
    let (p_mocap, p_filter, p_pong) = (free_local_port()?, free_local_port()?, free_local_port()?);
    let spawn = |args: &[String]| -> anyhow::Result<Child> {
        Command::new(&exe)
            .args(args)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .context("spawning dqdmp")
    };
    let s = |x: &str| x.to_owned();
    let router = layout.start_router(&exe)?;
    let (mocap_args, filter_args) = match &layout {
        Layout::Plain => (
            vec![
                s("mocap"),
                s("--namespace"),
                ns.clone(),
                s("--listen"),
                format!("tcp/127.0.0.1:{p_mocap}"),
            ],
            vec![
                s("filter"),
                s("--namespace"),
                ns.clone(),
                s("--listen"),
                format!("tcp/127.0.0.1:{p_filter}"),
                s("--connect"),
                format!("tcp/127.0.0.1:{p_mocap}"),
            ],
        ),
        Layout::Secure(_) => {
            let mut m = vec![s("mocap")];
            m.extend(layout.role("mocap"));
            let mut f = vec![s("filter")];
            f.extend(layout.role("robot"));
            (m, f)
        }
    };
    let mocap = spawn(&mocap_args)?;
    let filter = spawn(&filter_args)?;
    let echo = spawn(&[
        s("bench"),
        s("pong"),
        s("--port"),
        p_pong.to_string(),
        s("--namespace"),
        ns.clone(),
    ])?;
    let (mocap_pid, filter_pid) = (mocap.id(), filter.id());
    let mut children = vec![mocap, filter, echo];
    children.extend(router);
    let _guard = Kill(children);

    let rt = tokio::runtime::Runtime::new()?;
    let report = rt.block_on(async {
        let node = layout
            .open_viewer(&ns, async || {
                Ok(Node::open_settings(
                    loopback_settings(0, &[p_mocap, p_filter], &ns),
                    ConfigFile::default(),
                    CancellationToken::new(),
                )
                .await?)
            })
            .await?;
        let keys = Keys::new(&ns)?;
        let acc = Arc::new(Mutex::new(Acc::default()));
        let recording = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (acc2, rec2) = (acc.clone(), recording.clone());
        let keys2 = keys.clone();
        let _sub = node
            .session
            .declare_subscriber(keys.teleop_setpoint_any()?)
            .callback(move |sample| {
                let rx = Instant::now();
                if !rec2.load(std::sync::atomic::Ordering::Relaxed) {
                    return;
                }
                let Some((arm, sp)) = setpoint_of(&keys2, &sample) else {
                    return;
                };
                let Ok(mut g) = acc2.lock() else { return };
                let g = &mut *g;
                let arm_acc = g.per_arm.entry(arm).or_default();
                arm_acc.first_seq.get_or_insert(sp.sequence);
                arm_acc.last_seq = sp.sequence;
                arm_acc.received += 1;
                // The first set-point carrying a new sample is published on its arrival, ahead
                // of its slot; the others at their slot's deadline.
                let mut on_arrival = false;
                if let Some(src) = sp.source
                    && arm_acc.last_source != Some(src.sequence)
                {
                    let fresh = arm_acc.last_source.is_some();
                    arm_acc.last_source = Some(src.sequence);
                    if fresh {
                        on_arrival = true;
                        g.latency.push(
                            sp.publish_time_ns.saturating_sub(src.publish_time_ns) as f64 / 1e3,
                        );
                        g.transport.push(
                            src.receive_time_ns.saturating_sub(src.publish_time_ns) as f64 / 1e3,
                        );
                    }
                }
                if let Some(prev) = arm_acc.prev
                    && prev.sequence + 1 == sp.sequence
                {
                    let d_pub = sp.publish_time_ns.saturating_sub(prev.publish_ns) as f64 / 1e3;
                    let d_rx = rx.duration_since(prev.rx).as_secs_f64() * 1e6;
                    if !prev.on_arrival && !on_arrival {
                        arm_acc.jitter_pub.push((d_pub - 1000.0).abs());
                        arm_acc.jitter_rx.push((d_rx - 1000.0).abs());
                    } else if prev.on_arrival && !on_arrival {
                        // This one is due 1 ms after the previous one's slot.
                        arm_acc.ahead.push((d_pub - 1000.0).max(0.0));
                    }
                }
                arm_acc.prev = Some(Prev {
                    sequence: sp.sequence,
                    publish_ns: sp.publish_time_ns,
                    rx,
                    on_arrival,
                });
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;

        // Wait until both arms stream.
        let t0 = Instant::now();
        recording.store(true, std::sync::atomic::Ordering::Relaxed);
        loop {
            tokio::time::sleep(Duration::from_millis(100)).await;
            let n = acc.lock().map(|g| g.per_arm.len()).unwrap_or(0);
            if n >= 2 {
                break;
            }
            if t0.elapsed() > Duration::from_secs(20) {
                bail!("the pipeline did not start streaming set-points within 20 s");
            }
        }
        // Start the window clean.
        if let Ok(mut g) = acc.lock() {
            *g = Acc::default();
        }
        let (c0m, c0f) = (cpu_ticks(mocap_pid), cpu_ticks(filter_pid));
        let w0 = Instant::now();
        eprintln!("measuring for {} s ...", a.duration);
        let keys_pp = keys.bench_ping_pong()?;
        let in_process = ping_pong_in_process(&keys_pp, a.pings).await?;
        // At the mocap's 100 Hz, for most of the window.
        let paced_n = ((a.duration - w0.elapsed().as_secs_f64() - 1.5) * 100.0).max(10.0) as usize;
        let one_way = ping_pong_paced(&keys_pp, p_pong, &ns, paced_n).await?;
        let rest = Duration::from_secs_f64(a.duration).saturating_sub(w0.elapsed());
        tokio::time::sleep(rest).await;
        recording.store(false, std::sync::atomic::Ordering::Relaxed);
        let window = w0.elapsed().as_secs_f64();
        let (c1m, c1f) = (cpu_ticks(mocap_pid), cpu_ticks(filter_pid));
        let cpu = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(a), Some(b)) => (b - a) / clock_ticks() / window * 100.0,
            _ => f64::NAN,
        };
        let proc_stats = |pid: u32, c: f64| ProcStats {
            cpu_percent: c,
            rss_mb: rss_mb(pid, "VmRSS:"),
            peak_rss_mb: rss_mb(pid, "VmHWM:"),
        };
        let g = std::mem::take(&mut *acc.lock().map_err(|_| anyhow::anyhow!("poisoned"))?);
        let arms = g
            .per_arm
            .into_iter()
            .map(|(name, x)| {
                let expected = x.first_seq.map_or(0, |f| x.last_seq - f + 1);
                (
                    name,
                    ArmReport {
                        received: x.received,
                        lost: expected.saturating_sub(x.received),
                        period_jitter_receive: dist(x.jitter_rx),
                        period_jitter_publish: dist(x.jitter_pub),
                        on_arrival: x.ahead.len() as u64,
                        ahead_of_slot: dist(x.ahead),
                    },
                )
            })
            .collect();
        let report = Report {
            layout: layout.name(),
            duration_s: window,
            zenoh_one_way: dist(one_way),
            zenoh_one_way_in_process: dist(in_process),
            mocap_to_setpoint: dist(g.latency),
            mocap_to_filter_receive: dist(g.transport),
            arms,
            mocap: proc_stats(mocap_pid, cpu(c0m, c1m)),
            filter: proc_stats(filter_pid, cpu(c0f, c1f)),
        };
        node.close().await?;
        Ok::<Report, anyhow::Error>(report)
    })?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_report(&report);
    }
    Ok(ExitCode::SUCCESS)
}

fn print_report(r: &Report) {
    let row = |name: &str, d: &Dist| {
        println!(
            "{name:<40} n={:<7} p50 {:>8.1} us  p99 {:>8.1} us  max {:>8.1} us",
            d.n, d.p50_us, d.p99_us, d.max_us
        );
    };
    println!("{}: window {:.1} s", r.layout, r.duration_s);
    row(
        "zenoh one-way, in process, back to back",
        &r.zenoh_one_way_in_process,
    );
    row("zenoh one-way, 2 processes, at 100 Hz", &r.zenoh_one_way);
    row(
        "mocap publish -> filter receive",
        &r.mocap_to_filter_receive,
    );
    row("mocap publish -> set-point publish", &r.mocap_to_setpoint);
    for (arm, a) in &r.arms {
        println!(
            "arm {arm}: received {} set-points, lost {}",
            a.received, a.lost
        );
        row(
            "  |period - 1 ms| at the subscriber",
            &a.period_jitter_receive,
        );
        row(
            "  |period - 1 ms| at the filter (stamps)",
            &a.period_jitter_publish,
        );
        row("  on arrival: ahead of the slot", &a.ahead_of_slot);
    }
    for (name, p) in [("mocap", &r.mocap), ("filter", &r.filter)] {
        println!(
            "{name:<7} CPU {:>5.1} %  RSS {:>6.1} MB  peak RSS {:>6.1} MB",
            p.cpu_percent, p.rss_mb, p.peak_rss_mb
        );
    }
}

type PingPongKeys = (
    zenoh::key_expr::KeyExpr<'static>,
    zenoh::key_expr::KeyExpr<'static>,
);

fn z(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// Echoes every ping back as a pong, from inside the subscriber callback (no task hop), until
/// the parent kills the process.
async fn echo(session: &zenoh::Session, keys: &PingPongKeys) -> anyhow::Result<()> {
    let pong_pub = session
        .declare_publisher(keys.1.clone())
        .express(true)
        .await
        .map_err(z)?;
    session
        .declare_subscriber(keys.0.clone())
        .callback(move |s| {
            use zenoh::Wait;
            let _ = pong_pub.put(s.payload().clone()).wait();
        })
        .background()
        .await
        .map_err(z)?;
    Ok(())
}

/// `dqdmp bench pong`: the echo process.
fn pong(a: &PongArgs) -> anyhow::Result<ExitCode> {
    let keys = Keys::new(&a.namespace)?.bench_ping_pong()?;
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async {
        let config = loopback_settings(a.port, &[], &a.namespace)
            .zenoh_config()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let session = zenoh::open(config).await.map_err(z)?;
        echo(&session, &keys).await?;
        std::future::pending::<()>().await;
        Ok::<(), anyhow::Error>(())
    })?;
    Ok(ExitCode::SUCCESS)
}

/// Times `n` round trips from `pinger` (µs, halved), each stamped when the pong reaches the
/// subscriber callback, as the pipeline's receive stamps are; one ping every `interval`
/// (zero: back to back).
async fn ping(
    pinger: &zenoh::Session,
    keys: &PingPongKeys,
    n: usize,
    interval: Duration,
) -> anyhow::Result<Vec<f64>> {
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<Instant>();
    let ping_pub = pinger
        .declare_publisher(keys.0.clone())
        .express(true)
        .await
        .map_err(z)?;
    let _pong_sub = pinger
        .declare_subscriber(keys.1.clone())
        .callback(move |_| {
            let _ = tx.send(Instant::now());
        })
        .await
        .map_err(z)?;
    // Let the declarations propagate, then warm up with 100 pings.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let payload = vec![0u8; 64];
    let mut out = Vec::with_capacity(n);
    let mut next = Instant::now();
    for i in 0..n + 100 {
        if !interval.is_zero() {
            next += interval;
            tokio::time::sleep_until(next.into()).await;
        }
        while rx.try_recv().is_ok() {}
        let t = Instant::now();
        ping_pub.put(payload.clone()).await.map_err(z)?;
        if let Ok(Some(at)) = tokio::time::timeout(Duration::from_secs(1), rx.recv()).await
            && i >= 100
        {
            out.push(at.duration_since(t).as_secs_f64() * 1e6 / 2.0);
        }
    }
    Ok(out)
}

/// Back-to-back ping-pong between two sessions of this process over TCP loopback.
async fn ping_pong_in_process(keys: &PingPongKeys, n: usize) -> anyhow::Result<Vec<f64>> {
    let port = free_local_port()?;
    let open = |listen: u16, connect: &[u16]| {
        loopback_settings(listen, connect, "pingpong")
            .zenoh_config()
            .map_err(|e| anyhow::anyhow!("{e}"))
    };
    let ponger = zenoh::open(open(port, &[])?).await.map_err(z)?;
    let pinger = zenoh::open(open(0, &[port])?).await.map_err(z)?;
    echo(&ponger, keys).await?;
    let out = ping(&pinger, keys, n, Duration::ZERO).await?;
    pinger.close().await.map_err(z)?;
    ponger.close().await.map_err(z)?;
    Ok(out)
}

/// Ping-pong with the echo process, one ping per mocap period (10 ms).
async fn ping_pong_paced(
    keys: &PingPongKeys,
    port: u16,
    ns: &str,
    n: usize,
) -> anyhow::Result<Vec<f64>> {
    let config = loopback_settings(0, &[port], ns)
        .zenoh_config()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let pinger = zenoh::open(config).await.map_err(z)?;
    let out = ping(&pinger, keys, n, Duration::from_millis(10)).await?;
    pinger.close().await.map_err(z)?;
    Ok(out)
}
