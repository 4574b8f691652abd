//! End to end: `dqdmp up` as a real process on loopback with its data in a temporary
//! directory. Upload the TUM recording as a demonstration, learn it, execute it on the
//! simulated dual arm through the arm service over Zenoh (real time, 1 kHz), poll to
//! `succeeded`, SIGKILL the
//! process, start it again on the same data directory and find the skill unchanged. Bad
//! requests get clear 4xx answers and change nothing stored.

#![allow(clippy::unwrap_used)]

use serde_json::{Value, json};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod common;

use common::tum;
use dqdmp_testkit::{Http, HttpError, free_addr};

/// One request with an optional JSON body.
fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: Option<&Value>,
) -> Result<(u16, Value), HttpError> {
    let payload = body.map(|b| b.to_string()).unwrap_or_default();
    Http::new(addr).request(method, path, None, payload.as_bytes())
}

struct Up(Child);

impl Drop for Up {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn start(data: &std::path::Path, addr: SocketAddr) -> Up {
    let log = std::fs::File::create(data.with_extension("log")).unwrap();
    // The default system: the arm service with its default (libfranka-like) limits and
    // 20 ms watchdog, executions streamed to it over Zenoh.
    let child = Command::new(env!("CARGO_BIN_EXE_dqdmp"))
        .args(["up", "--data-dir"])
        .arg(data)
        .args(["--http-addr", &addr.to_string()])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();
    let up = Up(child);
    let t0 = Instant::now();
    loop {
        if let Ok((200, v)) = http(addr, "GET", "/v1/arms", None)
            && v["arms"]
                .as_array()
                .is_some_and(|a| a.iter().all(|x| !x["state"].is_null()))
        {
            return up;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "dqdmp up did not come up"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn up_learn_execute_kill_restart_keeps_the_skill() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let addr = free_addr();
    let up = start(&data, addr);
    let (s, h) = http(addr, "GET", "/v1/health", None).unwrap();
    assert_eq!(s, 200);
    let seen: Vec<&str> = h["services"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|x| x["service"].as_str())
        .collect();
    for svc in ["skills", "gateway"] {
        assert!(seen.contains(&svc), "{svc} not in {seen:?}");
    }

    // The first 4 s of the recording keep the test short; the data are the real file's.
    let (s, d) = http(addr, "POST", "/v1/demonstrations", Some(&json!({"name": "freiburg1_xyz", "arms": {"right": {"format": "tum", "data": tum(400)}}}))).unwrap();
    assert_eq!(s, 201, "{d}");
    let demo = d["id"].as_str().unwrap().to_owned();
    let (s, skill) = http(addr, "POST", "/v1/skills", Some(&json!({"name": "xyz", "demonstration": demo, "method": "coupled", "basis": 50, "k": 100.0, "alpha_s": 2.0}))).unwrap();
    assert_eq!(s, 201, "{skill}");

    // Bad input: clear 4xx, nothing stored changes.
    for (path, body, want) in [
        (
            "/v1/demonstrations",
            json!({"name": "x", "arms": {"right": {"format": "tum", "data": "1 0 0 0 0 0 0 1\n"}}}),
            422,
        ),
        (
            "/v1/demonstrations",
            json!({"name": "x", "arms": {"right": {"format": "tum", "data": "1 0 0 0 0 0 0 1\n2 nan 0 0 0 0 0 1\n3 0 0 0 0 0 0 1\n"}}}),
            422,
        ),
        (
            "/v1/demonstrations",
            json!({"name": "x", "arms": {}, "unknown": true}),
            400,
        ),
        (
            "/v1/skills",
            json!({"name": "xyz", "demonstration": "demo-999"}),
            404,
        ),
        ("/v1/skills/nope/executions", json!({"tau": "auto"}), 404),
    ] {
        let (s, v) = http(addr, "POST", path, Some(&body)).unwrap();
        assert_eq!(s, want, "{path} {body}: {v}");
        assert!(
            v["error"]["code"].is_string() && v["error"]["message"].is_string(),
            "{v}"
        );
    }

    let (s, e) = http(
        addr,
        "POST",
        "/v1/skills/xyz/executions",
        Some(&json!({"tau": "auto", "start": "current"})),
    )
    .unwrap();
    assert_eq!(s, 202, "{e}");
    let id = e["id"].as_str().unwrap().to_owned();
    // A second execution on the leased arm.
    let (s, v) = http(
        addr,
        "POST",
        "/v1/skills/xyz/executions",
        Some(&json!({"tau": "auto"})),
    )
    .unwrap();
    assert_eq!(s, 409, "{v}");
    let t0 = Instant::now();
    let done = loop {
        let (s, st) = http(addr, "GET", &format!("/v1/executions/{id}"), None).unwrap();
        assert_eq!(s, 200);
        if !["pending", "running"].contains(&st["state"].as_str().unwrap()) {
            break st;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "execution did not finish: {st}"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(done["state"], "succeeded", "{done}");
    let report = &done["report"];
    let right = &report["arms"]["right"];
    assert!(
        right["tracking_error_max_m"].as_f64().unwrap() < 1e-3,
        "{right}"
    );
    assert!(right["error"].is_null(), "{right}");
    // Through the arm service: every planned sample reached the arm (in time, or late and
    // bridged), as the arm's stream statistics show (they exist only on the service path).
    let stream = &right["stream"];
    let count = |k: &str| stream[k].as_u64().unwrap();
    let n = report["commands"].as_u64().unwrap();
    assert!(n > 1000, "{report}");
    assert_eq!(count("received") + count("late"), n, "{stream}");
    assert!(count("executed") <= count("received"), "{stream}");
    assert!(count("executed") + count("bridged_ticks") <= n, "{stream}");
    assert!(stream["success_rate"].as_f64().unwrap() >= 0.8, "{stream}");

    let (_, before) = http(addr, "GET", "/v1/skills/xyz", None).unwrap();
    let (_, demos_before) = http(addr, "GET", "/v1/demonstrations", None).unwrap();
    assert_eq!(before, skill);
    // SIGKILL: no shutdown handler runs.
    let mut up = up;
    up.0.kill().unwrap();
    up.0.wait().unwrap();
    drop(up);

    let up = start(&data, addr);
    let (s, after) = http(addr, "GET", "/v1/skills/xyz", None).unwrap();
    assert_eq!(s, 200);
    assert_eq!(after, before, "the skill survived SIGKILL unchanged");
    let (_, v1) = http(addr, "GET", "/v1/skills/xyz?version=1", None).unwrap();
    assert_eq!(v1, before);
    let (_, demos_after) = http(addr, "GET", "/v1/demonstrations", None).unwrap();
    assert_eq!(demos_after, demos_before);
    // Learning again under the name makes version 2; version 1 stays readable.
    let (s, v2) = http(
        addr,
        "POST",
        "/v1/skills",
        Some(&json!({"name": "xyz", "demonstration": demo})),
    )
    .unwrap();
    assert_eq!((s, v2["version"].as_u64()), (201, Some(2)), "{v2}");
    drop(up);
}
