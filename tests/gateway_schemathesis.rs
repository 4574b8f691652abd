//! The OpenAPI document against requests generated from it, not chosen by hand: `dqdmp up
//! --token` as a real process on loopback, and schemathesis (an independent OpenAPI fuzzer,
//! installed by `.ci/run` into its venv) reading the document the gateway serves and sending,
//! with the token, the requests it allows and requests it does not. Any failure of its checks
//! fails the test: a server error, a status the document does not list for the route, an
//! answer outside its schema (the events of the two event streams included), a request the
//! schema allows refused as malformed (400, 413), a request it forbids accepted.
//!
//! A schema-valid request may still be refused for what no schema can state: 404 (no such
//! resource), 409 (the arm is busy), 422 (a file that does not parse, a plan beyond the arm's
//! limits, a limit of running work) and 503; those are the statuses the positive check
//! accepts besides 2xx and 401. 503 is no server error either: it is the documented answer
//! when a needed service is missing, as the teleoperation filter is in a `dqdmp up` without
//! `[filter]` (a resume of a real arm).
//!
//! Bounded: a fixed seed and number of examples per operation, one worker, event streams
//! that end after a second (`[gateway] sse_lifetime_s`), and a time limit on the whole run.
//! The store starts empty and the fuzzer cannot write a demonstration that parses, so nothing
//! is learned and no arm moves.
//!
//! Run: `cargo test -p dqdmp --test gateway_schemathesis`. Needs `DQDMP_PYTHON` naming a
//! Python with schemathesis (`.ci/run` sets it and `DQDMP_REQUIRE_PYTHON=1`, so it cannot be
//! skipped there); without it the test prints one line and passes.

#![allow(clippy::unwrap_used)]

mod common;

use common::Proc;
use dqdmp_testkit::{Http, free_addr, free_port};
use std::io::Write;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The schemathesis release `.ci/run` installs (its checks and their options are this one's).
const SCHEMATHESIS: &str = "4.32.5";
const TOKEN: &str = "fuzz-token";
/// Test cases per operation and phase.
const MAX_EXAMPLES: u32 = 40;
/// The whole run, generous: the fuzzer itself takes about a minute here.
const RUN_LIMIT: Duration = Duration::from_secs(110);

/// The Python with schemathesis, or `None` (one line printed) when this machine has none.
fn python() -> Option<String> {
    let required = std::env::var("DQDMP_REQUIRE_PYTHON").is_ok();
    let skip = |why: &str| {
        assert!(!required, "DQDMP_REQUIRE_PYTHON is set but {why}");
        // Straight to stderr, past the test harness's capture: a skip shows in every run.
        let _ = writeln!(
            std::io::stderr(),
            "skipped: the schemathesis run ({why}; .ci/run installs it)"
        );
        None
    };
    let Ok(py) = std::env::var("DQDMP_PYTHON") else {
        return skip("DQDMP_PYTHON is not set");
    };
    let version = Command::new(&py)
        .args([
            "-c",
            "import importlib.metadata as m; print(m.version('schemathesis'))",
        ])
        .output();
    match version {
        Ok(o) if o.status.success() => {
            let v = String::from_utf8_lossy(&o.stdout).trim().to_owned();
            assert_eq!(v, SCHEMATHESIS, "{py} has schemathesis {v}");
            Some(py)
        }
        _ => skip(&format!("{py} has no schemathesis")),
    }
}

#[test]
fn requests_generated_from_the_served_document_find_no_failure() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let addr = free_addr();
    let config = dir.path().join("dqdmp.toml");
    // Event streams end after a second, so that a stream without `count` answers in time.
    std::fs::write(&config, "[gateway]\nsse_lifetime_s = 1.0\n").unwrap();
    let log = std::fs::File::create(dir.path().join("up.log")).unwrap();
    let up = Proc(Some(
        Command::new(common::BIN)
            .args(["up", "--token", TOKEN, "--data-dir"])
            .arg(dir.path().join("data"))
            .args(["--http-addr", &addr.to_string(), "--config"])
            .arg(&config)
            .args([
                "--listen",
                &format!("tcp/127.0.0.1:{}", free_port()),
                "--namespace",
                &format!("fuzz{}", std::process::id()),
            ])
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap(),
    ));
    let auth = format!("Bearer {TOKEN}");
    let http = Http::new(addr);
    let t0 = Instant::now();
    loop {
        if let Ok((200, v)) = http.request("GET", "/v1/arms", Some(&auth), b"")
            && v["arms"]
                .as_array()
                .is_some_and(|a| !a.is_empty() && a.iter().all(|x| !x["state"].is_null()))
        {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "dqdmp up did not come up"
        );
        std::thread::sleep(Duration::from_millis(100));
    }

    // The statuses a valid request may get besides 2xx, and the one 5xx that is an answer,
    // not a fault (see the module docs).
    let st = dir.path().join("schemathesis.toml");
    std::fs::write(
        &st,
        "[checks.positive_data_acceptance]\n\
         expected-statuses = [\"2xx\", \"401\", \"404\", \"409\", \"422\", \"503\"]\n\
         [checks.not_a_server_error]\n\
         expected-statuses = [\"2xx\", \"3xx\", \"4xx\", \"503\"]\n",
    )
    .unwrap();
    let checks = [
        "not_a_server_error",
        "status_code_conformance",
        "content_type_conformance",
        "response_schema_conformance",
        "negative_data_rejection",
        "positive_data_acceptance",
    ];
    let mut child = Command::new(&py)
        .args(["-m", "schemathesis.cli", "--no-color", "--config-file"])
        .arg(&st)
        .arg("run")
        .arg(format!("http://{addr}/openapi.json"))
        .args(["--header", &format!("Authorization: {auth}")])
        .args(["--checks", &checks.join(",")])
        .args(["--phases", "examples,coverage,fuzzing"])
        .args(["--max-examples", &MAX_EXAMPLES.to_string()])
        .args(["--seed", "1", "--workers", "1"])
        .args(["--request-timeout", "10"])
        .args(["--generation-database", "none"])
        .args(["--suppress-health-check", "all"])
        .current_dir(dir.path())
        .env("NO_COLOR", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run schemathesis");
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if t0.elapsed() > RUN_LIMIT {
            let _ = child.kill();
            let _ = child.wait();
            panic!("schemathesis did not finish within {RUN_LIMIT:?}");
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    drop(up);
    let server = std::fs::read_to_string(dir.path().join("up.log")).unwrap_or_default();
    assert!(
        status.success(),
        "schemathesis found failures (exit {status}):\n{stdout}\n{stderr}\n--- dqdmp up:\n{server}"
    );
    // Every operation of the document was tested, and every case passed.
    let field = |name: &str| {
        stdout
            .lines()
            .find_map(|l| l.trim().strip_prefix(name))
            .map(str::trim)
            .unwrap_or_else(|| panic!("no {name:?} in the summary:\n{stdout}"))
            .to_owned()
    };
    let selected = field("Selected:");
    let (selected, total) = selected.split_once('/').unwrap();
    assert_eq!(selected, total, "{stdout}");
    assert_eq!(field("Tested:"), total, "{stdout}");
    assert!(total.parse::<u32>().unwrap() >= 18, "{stdout}");
    let cases = stdout
        .lines()
        .find(|l| l.contains(" generated, "))
        .unwrap_or_else(|| panic!("no test case count:\n{stdout}"));
    let n: Vec<u64> = cases
        .split(|c: char| !c.is_ascii_digit())
        .filter_map(|w| w.parse().ok())
        .collect();
    assert!(
        n.len() == 2 && n[0] == n[1] && n[0] >= 500,
        "not every generated case passed: {cases}"
    );
}
