//! A Zenoh-only reproduction of the arm command stream: no dqdmp code, only the `zenoh` crate.
//!
//! Three processes, as in a deployment: a router, a "sender" client (the skills service's
//! shape: two publishers at 1 kHz, RealTime priority, express, blocking congestion control,
//! the first 250 ms of samples sent at once) and an "arm" client (subscribes to both streams
//! and publishes two 1 kHz state streams back, express, dropping congestion control, which the
//! sender subscribes to). Each sample carries its due time (the sender's start plus its index
//! in milliseconds plus a 5 ms jitter buffer); the arm stamps its arrival, so the run says how
//! many came late or never, and the longest run of them, over TCP, TLS or QUIC with the same
//! certificates. Flags take one ingredient away at a time (`--no-states`,
//! `--no-state-subscriber`, `--no-express`, `--priority data`, `--lead 0`).
//!
//! ```sh
//! deploy/secure/make-certs.sh /tmp/certs
//! cargo run --release -p dqdmp --example link_check -- run --proto tls --certs /tmp/certs
//! cargo run --release -p dqdmp --example link_check -- run --proto quic --certs /tmp/certs
//! cargo run --release -p dqdmp --example link_check -- run --proto tcp
//! ```
//!
//! Not a test: it prints what it measured (one JSON line per run) and leaves the verdict to
//! the reader; `deploy/README.md` has the figures.

use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use zenoh::qos::{CongestionControl, Priority};
use zenoh::{Config, Wait};

const ARMS: [&str; 2] = ["left", "right"];

#[derive(Clone, Debug)]
struct Opts {
    proto: String,
    certs: Option<String>,
    port: u16,
    samples: u64,
    lead: u64,
    state_bytes: usize,
    command_bytes: usize,
    express: bool,
    states: bool,
    state_subscriber: bool,
    jitter_ms: u64,
    priority: Priority,
    runs: u32,
}

impl Default for Opts {
    fn default() -> Self {
        Self {
            proto: "tcp".into(),
            certs: None,
            port: 17447,
            samples: 4002,
            lead: 250,
            state_bytes: 700,
            command_bytes: 110,
            express: true,
            states: true,
            state_subscriber: true,
            jitter_ms: 5,
            priority: Priority::RealTime,
            runs: 1,
        }
    }
}

fn usage() -> ! {
    eprintln!(
        "usage: link_check run [--proto tcp|tls|quic] [--certs DIR] [--port P] [--samples N] \
         [--lead N] [--runs N] [--no-express] [--no-states] [--no-state-subscriber] \
         [--jitter-ms N] [--priority realtime|data] \
         [--state-bytes N] [--command-bytes N]"
    );
    std::process::exit(2)
}

fn parse(args: &[String]) -> Opts {
    let mut o = Opts::default();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut val = || it.next().cloned().unwrap_or_else(|| usage());
        match a.as_str() {
            "--proto" => o.proto = val(),
            "--certs" => o.certs = Some(val()),
            "--port" => o.port = val().parse().unwrap_or_else(|_| usage()),
            "--samples" => o.samples = val().parse().unwrap_or_else(|_| usage()),
            "--lead" => o.lead = val().parse().unwrap_or_else(|_| usage()),
            "--runs" => o.runs = val().parse().unwrap_or_else(|_| usage()),
            "--state-bytes" => o.state_bytes = val().parse().unwrap_or_else(|_| usage()),
            "--command-bytes" => o.command_bytes = val().parse().unwrap_or_else(|_| usage()),
            "--priority" => {
                o.priority = match val().as_str() {
                    "realtime" => Priority::RealTime,
                    "data" => Priority::Data,
                    _ => usage(),
                }
            }
            "--no-express" => o.express = false,
            "--no-states" => o.states = false,
            "--no-state-subscriber" => o.state_subscriber = false,
            "--jitter-ms" => o.jitter_ms = val().parse().unwrap_or_else(|_| usage()),
            _ => usage(),
        }
    }
    if o.proto != "tcp" && o.certs.is_none() {
        eprintln!(
            "--proto {} needs --certs DIR (deploy/secure/make-certs.sh DIR)",
            o.proto
        );
        std::process::exit(2)
    }
    o
}

fn to_args(o: &Opts) -> Vec<String> {
    let mut v = vec![
        "--proto".into(),
        o.proto.clone(),
        "--port".into(),
        o.port.to_string(),
        "--samples".into(),
        o.samples.to_string(),
        "--lead".into(),
        o.lead.to_string(),
        "--state-bytes".into(),
        o.state_bytes.to_string(),
        "--command-bytes".into(),
        o.command_bytes.to_string(),
        "--jitter-ms".into(),
        o.jitter_ms.to_string(),
        "--priority".into(),
        if o.priority == Priority::Data {
            "data"
        } else {
            "realtime"
        }
        .into(),
    ];
    if let Some(c) = &o.certs {
        v.extend(["--certs".into(), c.clone()]);
    }
    if !o.express {
        v.push("--no-express".into());
    }
    if !o.states {
        v.push("--no-states".into());
    }
    if !o.state_subscriber {
        v.push("--no-state-subscriber".into());
    }
    v
}

/// A session config: the router listens, clients connect, both on loopback; TLS and QUIC
/// share the `transport/link/tls` section (mutual TLS with the role's certificate).
fn config(o: &Opts, role: &str) -> zenoh::Result<Config> {
    let mut c = Config::default();
    let endpoint = format!("\"{}/127.0.0.1:{}\"", o.proto, o.port);
    c.insert_json5("scouting/multicast/enabled", "false")?;
    if role == "router" {
        c.insert_json5("mode", "\"router\"")?;
        c.insert_json5("listen/endpoints", &format!("[{endpoint}]"))?;
    } else {
        c.insert_json5("mode", "\"client\"")?;
        c.insert_json5("connect/endpoints", &format!("[{endpoint}]"))?;
    }
    if let Some(dir) = &o.certs {
        let q = |f: &str| format!("\"{dir}/{f}\"");
        c.insert_json5("transport/link/tls/root_ca_certificate", &q("ca.pem"))?;
        c.insert_json5("transport/link/tls/enable_mtls", "true")?;
        let cert = match role {
            "router" => "router",
            "arm" => "robot",
            _ => "server",
        };
        let (crt, key) = if role == "router" {
            ("listen_certificate", "listen_private_key")
        } else {
            ("connect_certificate", "connect_private_key")
        };
        c.insert_json5(
            &format!("transport/link/tls/{crt}"),
            &q(&format!("{cert}.pem")),
        )?;
        c.insert_json5(
            &format!("transport/link/tls/{key}"),
            &q(&format!("{cert}.key")),
        )?;
    }
    Ok(c)
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

fn stamp(buf: &mut [u8], seq: u64, due_ns: u64) {
    buf[..8].copy_from_slice(&seq.to_le_bytes());
    buf[8..16].copy_from_slice(&due_ns.to_le_bytes());
    buf[16..24].copy_from_slice(&now_ns().to_le_bytes());
}

fn read_u64(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

fn router(o: &Opts) -> zenoh::Result<()> {
    let _s = zenoh::open(config(o, "router")?).wait()?;
    // Runs until the parent kills it.
    loop {
        std::thread::sleep(Duration::from_secs(3600));
    }
}

/// Arrival of one command: (sequence, due, sent, received) [ns since the epoch].
type Arrivals = Arc<Mutex<Vec<(u64, u64, u64, u64)>>>;

fn arm(o: &Opts) -> zenoh::Result<()> {
    let s = zenoh::open(config(o, "arm")?).wait()?;
    let mut subs = Vec::new();
    let mut logs: Vec<Arrivals> = Vec::new();
    for a in ARMS {
        let log: Arrivals = Arc::default();
        let l = log.clone();
        subs.push(
            s.declare_subscriber(format!("linkcheck/{a}/command"))
                .callback(move |sample| {
                    let b = sample.payload().to_bytes();
                    let r = now_ns();
                    if let (Some(q), Some(d), Some(t)) =
                        (read_u64(&b, 0), read_u64(&b, 8), read_u64(&b, 16))
                    {
                        l.lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .push((q, d, t, r));
                    }
                })
                .wait()?,
        );
        logs.push(log);
    }
    let pubs = ARMS
        .iter()
        .map(|a| {
            s.declare_publisher(format!("linkcheck/{a}/state"))
                .congestion_control(CongestionControl::Drop)
                .express(true)
                .wait()
        })
        .collect::<zenoh::Result<Vec<_>>>()?;
    println!("ready");
    // States at 1 kHz until every command arrived or the stream is long over.
    let start = Instant::now();
    let limit = Duration::from_millis(o.samples + 10_000);
    let mut tick = 0u64;
    let mut state = vec![0u8; o.state_bytes.max(24)];
    while start.elapsed() < limit {
        let done = logs
            .iter()
            .all(|l| l.lock().unwrap_or_else(|p| p.into_inner()).len() as u64 >= o.samples);
        if done {
            break;
        }
        if o.states {
            for p in &pubs {
                stamp(&mut state, tick, 0);
                p.put(state.clone()).wait()?;
            }
        }
        tick += 1;
        let next = start + Duration::from_millis(tick);
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    // One summary line per arm.
    for (a, l) in ARMS.iter().zip(&logs) {
        let v = l.lock().unwrap_or_else(|p| p.into_inner()).clone();
        println!("{}", summary(a, &v, o.samples));
    }
    Ok(())
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn summary(arm: &str, v: &[(u64, u64, u64, u64)], samples: u64) -> String {
    let mut latency: Vec<f64> = v
        .iter()
        .map(|&(_, _, t, r)| (r as f64 - t as f64) / 1e3)
        .collect();
    let late: Vec<u64> = v
        .iter()
        .filter(|&&(_, d, _, r)| r > d)
        .map(|&(q, ..)| q)
        .collect();
    let min_margin_ms = v
        .iter()
        .map(|&(_, d, _, r)| (d as f64 - r as f64) / 1e6)
        .fold(f64::INFINITY, f64::min);
    let mut seen = vec![false; samples as usize];
    let mut out_of_order = 0;
    let mut last = None;
    for &(q, ..) in v {
        if let Some(s) = seen.get_mut(q as usize) {
            *s = true;
        }
        if last.is_some_and(|l| q < l) {
            out_of_order += 1;
        }
        last = Some(q);
    }
    let missing = seen.iter().filter(|s| !**s).count();
    // The longest run of consecutive commands that were late or never came.
    let mut bad = seen.iter().map(|s| !s).collect::<Vec<_>>();
    for q in &late {
        if let Some(b) = bad.get_mut(*q as usize) {
            *b = true;
        }
    }
    let (mut run, mut longest, mut first_bad) = (0, 0, None);
    for (i, b) in bad.iter().enumerate() {
        if *b {
            run += 1;
            first_bad.get_or_insert(i);
            longest = longest.max(run);
        } else {
            run = 0;
        }
    }
    let p50 = percentile(&mut latency, 0.5);
    let p99 = percentile(&mut latency, 0.99);
    let max = latency.last().copied().unwrap_or(f64::NAN);
    format!(
        "{{\"arm\":\"{arm}\",\"received\":{},\"missing\":{missing},\"late\":{},\
         \"longest_bad_run\":{longest},\"first_bad\":{},\"out_of_order\":{out_of_order},\
         \"min_margin_ms\":{min_margin_ms:.3},\"latency_us\":{{\"p50\":{p50:.1},\"p99\":{p99:.1},\"max\":{max:.1}}}}}",
        v.len(),
        late.len(),
        first_bad.map_or("null".to_owned(), |f| f.to_string()),
    )
}

fn sender(o: &Opts) -> zenoh::Result<()> {
    let s = zenoh::open(config(o, "sender")?).wait()?;
    let states = Arc::new(Mutex::new(0u64));
    let st = states.clone();
    // Without a subscriber the router forwards no state to this client: its link then
    // carries traffic one way only.
    let _sub = if o.state_subscriber {
        Some(
            s.declare_subscriber("linkcheck/*/state")
                .callback(move |_| *st.lock().unwrap_or_else(|p| p.into_inner()) += 1)
                .wait()?,
        )
    } else {
        None
    };
    let pubs = ARMS
        .iter()
        .map(|a| {
            s.declare_publisher(format!("linkcheck/{a}/command"))
                .congestion_control(CongestionControl::Block)
                .priority(o.priority)
                .express(o.express)
                .wait()
        })
        .collect::<zenoh::Result<Vec<_>>>()?;
    // Let the declarations reach the router and the arm before the stream starts.
    std::thread::sleep(Duration::from_millis(500));
    let t0 = Instant::now();
    let t0_ns = now_ns();
    let mut buf = vec![0u8; o.command_bytes.max(24)];
    for seq in 0..o.samples {
        // Sample `seq` is sent at t0 + (seq - lead) ms (the first `lead` at once) and due at
        // t0 + seq ms + the arm's jitter buffer, as the arm service executes it.
        let send_at = t0 + Duration::from_millis(seq.saturating_sub(o.lead));
        std::thread::sleep(send_at.saturating_duration_since(Instant::now()));
        for p in &pubs {
            stamp(&mut buf, seq, t0_ns + (seq + o.jitter_ms) * 1_000_000);
            p.put(buf.clone()).wait()?;
        }
    }
    let n = *states.lock().unwrap_or_else(|p| p.into_inner());
    eprintln!(
        "sender: {} commands per arm sent, {n} states received",
        o.samples
    );
    std::thread::sleep(Duration::from_millis(500));
    Ok(())
}

fn run(o: &Opts) -> std::io::Result<()> {
    let exe = std::env::current_exe()?;
    for i in 0..o.runs {
        let spawn = |role: &str, out: Stdio| {
            Command::new(&exe)
                .arg(role)
                .args(to_args(o))
                .stdout(out)
                .stderr(Stdio::inherit())
                .spawn()
        };
        let mut router = spawn("router", Stdio::null())?;
        std::thread::sleep(Duration::from_millis(500));
        let mut arm = spawn("arm", Stdio::piped())?;
        // Wait for the arm's "ready" before starting the sender.
        let mut out = arm.stdout.take().ok_or(std::io::ErrorKind::BrokenPipe)?;
        let mut first = [0u8; 6];
        std::io::Read::read_exact(&mut out, &mut first)?;
        let mut sender = spawn("sender", Stdio::null())?;
        let mut rest = String::new();
        std::io::Read::read_to_string(&mut out, &mut rest)?;
        let _ = arm.wait();
        let _ = sender.wait();
        let _ = router.kill();
        let _ = router.wait();
        for line in rest.lines().filter(|l| l.starts_with('{')) {
            println!(
                "{{\"run\":{i},\"proto\":\"{}\",\"express\":{},\"states\":{},\"priority\":\"{:?}\",\"result\":{line}}}",
                o.proto, o.express, o.states, o.priority
            );
        }
    }
    Ok(())
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some((role, rest)) = args.split_first() else {
        usage()
    };
    let o = parse(rest);
    let r = match role.as_str() {
        "run" => run(&o).map_err(|e| e.to_string()),
        "router" => router(&o).map_err(|e| e.to_string()),
        "arm" => arm(&o).map_err(|e| e.to_string()),
        "sender" => sender(&o).map_err(|e| e.to_string()),
        _ => usage(),
    };
    if let Err(e) = r {
        eprintln!("link_check {role}: {e}");
        std::process::exit(1);
    }
}
