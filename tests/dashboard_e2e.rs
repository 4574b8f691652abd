//! The dashboard in a real browser: headless Chromium driven over WebDriver (chromedriver)
//! against `dqdmp up` as a process. Upload the TUM recording, learn it, execute it and watch
//! the progress reach 100 % and the report appear, cancel a second execution, and fail on any
//! JavaScript error, in the console or caught by the page. A screenshot of each step goes to
//! `<target>/tmp/dashboard-screenshots/`.
//!
//! Needs `chromium` and `chromedriver` (Debian: `chromium`, `chromium-driver`; `.ci/run`
//! installs them): without them the test says so in one line and passes, unless
//! `DQDMP_REQUIRE_BROWSER` is set (CI), where a missing browser is a failure.

#![allow(clippy::unwrap_used)]

use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{Value, json};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;

use common::{Proc, free_port, tum};

fn which(names: &[&str]) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    for dir in std::env::split_paths(&path) {
        for n in names {
            let p = dir.join(n);
            if p.is_file() {
                return Some(p);
            }
        }
    }
    None
}

/// The browser and its driver: `DQDMP_CHROMIUM` / `DQDMP_CHROMEDRIVER`, else from PATH.
fn browser() -> Option<(PathBuf, PathBuf)> {
    let env = |k: &str| std::env::var_os(k).map(PathBuf::from);
    let chromium = env("DQDMP_CHROMIUM").or_else(|| which(&["chromium", "chromium-browser"]))?;
    let driver = env("DQDMP_CHROMEDRIVER").or_else(|| which(&["chromedriver"]))?;
    Some((chromium, driver))
}

fn wait_port(addr: SocketAddr, limit: Duration) {
    let t0 = Instant::now();
    while TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_err() {
        assert!(t0.elapsed() < limit, "nothing listens on {addr}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn start_up(data: &Path, addr: SocketAddr) -> Proc {
    let log = std::fs::File::create(data.with_extension("log")).unwrap();
    let child = Command::new(common::BIN)
        .args(["up", "--data-dir"])
        .arg(data)
        .args(["--http-addr", &addr.to_string()])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();
    let up = Proc(Some(child));
    let t0 = Instant::now();
    loop {
        if let Ok((200, v)) = common::request(addr, "GET", "/v1/arms", None, b"")
            && v["arms"]
                .as_array()
                .is_some_and(|a| !a.is_empty() && a.iter().all(|x| !x["state"].is_null()))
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

struct Shots {
    dir: PathBuf,
    n: usize,
}

impl Shots {
    async fn take(&mut self, c: &Client, name: &str) {
        self.n += 1;
        let png = c.screenshot().await.unwrap();
        let p = self.dir.join(format!("{:02}-{name}.png", self.n));
        std::fs::write(&p, png).unwrap();
    }
}

/// Evaluates `expr` in the page.
async fn js(c: &Client, expr: &str) -> Value {
    c.execute(&format!("return ({expr});"), vec![])
        .await
        .unwrap()
}

/// Waits until `expr` is truthy in the page; its value.
async fn until(c: &Client, what: &str, expr: &str, limit: Duration) -> Value {
    let t0 = Instant::now();
    loop {
        let v = js(c, expr).await;
        if !(v.is_null() || v == json!(false) || v == json!("") || v == json!(0)) {
            return v;
        }
        if t0.elapsed() > limit {
            let errors = js(c, "window.__dqdmp && window.__dqdmp.errors").await;
            let msgs = js(
                c,
                "[...document.querySelectorAll('.msg')].map(e => e.id + ': ' + e.textContent).join(' | ')",
            )
            .await;
            panic!("timed out waiting for {what} ({expr}); page errors {errors}; messages {msgs}");
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

fn text(id: &str) -> String {
    format!("document.getElementById('{id}').textContent")
}

async fn type_into(c: &Client, id: &str, value: &str) {
    let e = c.find(Locator::Id(id)).await.unwrap();
    e.clear().await.unwrap();
    e.send_keys(value).await.unwrap();
}

async fn click(c: &Client, id: &str) {
    c.find(Locator::Id(id))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
}

/// The browser's console entries (chromedriver's log endpoint, fed by `goog:loggingPrefs`).
fn browser_log(driver: SocketAddr, session: &str) -> Vec<Value> {
    let (s, v) = common::request(
        driver,
        "POST",
        &format!("/session/{session}/se/log"),
        None,
        br#"{"type": "browser"}"#,
    )
    .unwrap();
    assert_eq!(s, 200, "browser log: {v}");
    v["value"].as_array().cloned().unwrap_or_default()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_uploads_learns_executes_and_cancels_in_a_real_browser() {
    let Some((chromium, driver_bin)) = browser() else {
        assert!(
            std::env::var_os("DQDMP_REQUIRE_BROWSER").is_none(),
            "DQDMP_REQUIRE_BROWSER is set but chromium/chromedriver are not installed"
        );
        println!(
            "skipped: dashboard browser test needs chromium and chromedriver (apt-get install chromium chromium-driver)"
        );
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let shots_dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("dashboard-screenshots");
    let _ = std::fs::remove_dir_all(&shots_dir);
    std::fs::create_dir_all(&shots_dir).unwrap();
    let mut shots = Shots {
        dir: shots_dir.clone(),
        n: 0,
    };

    let addr: SocketAddr = format!("127.0.0.1:{}", free_port()).parse().unwrap();
    let _up = start_up(&dir.path().join("data"), addr);

    let dport = free_port();
    let driver_addr: SocketAddr = format!("127.0.0.1:{dport}").parse().unwrap();
    let _driver = Proc(Some(
        Command::new(&driver_bin)
            .arg(format!("--port={dport}"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    ));
    wait_port(driver_addr, Duration::from_secs(30));

    let profile = dir.path().join("chromium-profile");
    let caps = json!({
        "goog:chromeOptions": {
            "binary": chromium,
            // No network beyond loopback: nothing in the background, no updates, no sync.
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1400,1800", "--no-first-run", "--no-default-browser-check",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--disable-extensions", "--disable-default-apps",
                format!("--user-data-dir={}", profile.display())],
        },
        "goog:loggingPrefs": {"browser": "ALL"},
    });
    let mut builder = ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new());
    builder.capabilities(caps.as_object().unwrap().clone());
    let c = builder
        .connect(&format!("http://{driver_addr}"))
        .await
        .unwrap();
    let session = c.session_id().await.unwrap().unwrap();

    let long = Duration::from_secs(120);
    let short = Duration::from_secs(30);
    c.goto(&format!("http://{addr}/")).await.unwrap();
    until(
        &c,
        "the page to start",
        "window.__dqdmp && window.__dqdmp.ready",
        short,
    )
    .await;
    // Both arms live over /v1/arms/events.
    until(
        &c,
        "both arms' live states",
        "document.querySelectorAll('#arms-table tbody tr[data-arm] .st-idle').length === 2",
        short,
    )
    .await;
    until(
        &c,
        "the services list",
        &format!("{}.includes('skills')", text("services-list")),
        short,
    )
    .await;
    shots.take(&c, "loaded").await;

    // Upload: the first 4 s of the real TUM recording, for the right arm.
    let file = dir.path().join("freiburg1_xyz.txt");
    std::fs::write(&file, tum(400)).unwrap();
    type_into(&c, "upload-name", "freiburg1_xyz").await;
    c.find(Locator::Id("file-right"))
        .await
        .unwrap()
        .send_keys(file.to_str().unwrap())
        .await
        .unwrap();
    click(&c, "upload-btn").await;
    let msg = until(
        &c,
        "the upload",
        &format!("{0}.startsWith('stored') && {0}", text("upload-msg")),
        short,
    )
    .await;
    let (_, list) = common::request(addr, "GET", "/v1/demonstrations", None, b"").unwrap();
    let demo = &list["demonstrations"][0];
    let demo_id = demo["id"].as_str().unwrap();
    assert_eq!(demo["arms"][0]["arm"], "right");
    assert_eq!(demo["arms"][0]["samples"], 400);
    assert_eq!(
        msg.as_str().unwrap(),
        format!(
            "stored {demo_id}: right 400 samples, {:.2} s",
            demo["arms"][0]["duration_s"].as_f64().unwrap()
        )
    );
    until(
        &c,
        "the demonstration in the table",
        &format!("document.querySelector('#demos-table tr[data-id=\"{demo_id}\"]')"),
        short,
    )
    .await;
    assert_eq!(
        js(&c, "document.getElementById('learn-demo').value").await,
        json!(demo_id)
    );
    shots.take(&c, "uploaded").await;

    // Learn.
    type_into(&c, "learn-name", "xyz").await;
    type_into(&c, "learn-basis", "50").await;
    type_into(&c, "learn-k", "100").await;
    type_into(&c, "learn-alpha", "2").await;
    click(&c, "learn-btn").await;
    until(
        &c,
        "the learn",
        &format!("{}.startsWith('learned xyz v1')", text("learn-msg")),
        long,
    )
    .await;
    let (_, skill) = common::request(addr, "GET", "/v1/skills/xyz", None, b"").unwrap();
    assert_eq!(skill["basis"], 50);
    assert_eq!(skill["k"], 100.0);
    assert_eq!(skill["alpha_s"], 2.0);
    assert_eq!(skill["demonstration"], demo_id);
    until(
        &c,
        "the skill plot",
        "!document.getElementById('plot').hidden && document.getElementById('plot-img').naturalWidth > 0",
        short,
    )
    .await;
    assert_eq!(
        js(&c, "document.getElementById('exec-skill').value").await,
        json!("xyz")
    );
    shots.take(&c, "learned").await;

    // Execute (tau auto, from the current pose): progress to 100 %, then the report.
    click(&c, "exec-btn").await;
    until(
        &c,
        "the execution to run",
        "document.getElementById('exec-progress').value > 0.2",
        long,
    )
    .await;
    shots.take(&c, "executing").await;
    until(
        &c,
        "the execution to succeed",
        &format!("{} === 'succeeded'", text("exec-state")),
        long,
    )
    .await;
    let exec_id = js(&c, &text("exec-id")).await;
    let exec_id = exec_id.as_str().unwrap();
    assert_eq!(js(&c, &text("exec-pct")).await, json!("100 %"));
    assert_eq!(
        js(&c, "document.getElementById('exec-progress').value").await,
        json!(1)
    );
    until(
        &c,
        "the report",
        "!document.getElementById('report').hidden",
        short,
    )
    .await;
    let report_text = js(&c, &text("report")).await;
    let report_text = report_text.as_str().unwrap();
    let (_, st) =
        common::request(addr, "GET", &format!("/v1/executions/{exec_id}"), None, b"").unwrap();
    assert_eq!(st["state"], "succeeded");
    let r = &st["report"];
    // The page shows the API's own numbers.
    let tau = r["tau"].as_f64().unwrap();
    let tau_cell = if tau.fract() == 0.0 {
        format!("{tau}")
    } else {
        format!("{tau:.3}")
    };
    assert!(
        report_text.contains(&format!("τ{tau_cell}")),
        "{report_text}"
    );
    let track = r["arms"]["right"]["tracking_error_max_m"].as_f64().unwrap();
    assert!(track < 1e-3, "{r}");
    assert!(
        report_text.contains(&format!("{:.3} mm", track * 1e3)),
        "{report_text}"
    );
    assert!(report_text.contains("The command stream as each arm saw it"));
    assert!(report_text.contains(&format!(
        "received{}",
        r["arms"]["right"]["stream"]["received"]
    )));
    // The right arm's executed path is drawn in both views.
    for view in ["path-top", "path-side"] {
        let n = js(
            &c,
            &format!(
                "(document.querySelector('#{view} polyline.right:not(.ref)') || {{getAttribute: () => ''}}).getAttribute('points').split(' ').length"
            ),
        )
        .await;
        assert!(n.as_u64().unwrap() >= 10, "{view}: {n} points");
    }
    c.execute("document.getElementById('exec').scrollIntoView()", vec![])
        .await
        .unwrap();
    shots.take(&c, "report").await;

    // A second execution, cancelled while it runs.
    click(&c, "exec-btn").await;
    until(
        &c,
        "the second execution to run",
        &format!(
            "{} !== '{exec_id}' && {} === 'running' && document.getElementById('exec-progress').value > 0.05",
            text("exec-id"),
            text("exec-state")
        ),
        long,
    )
    .await;
    let second = js(&c, &text("exec-id")).await;
    let second = second.as_str().unwrap().to_owned();
    click(&c, "exec-cancel").await;
    until(
        &c,
        "the cancel",
        &format!("{} === 'cancelled'", text("exec-state")),
        long,
    )
    .await;
    let (_, st2) =
        common::request(addr, "GET", &format!("/v1/executions/{second}"), None, b"").unwrap();
    assert_eq!(st2["state"], "cancelled", "{st2}");
    assert!(st2["progress"].as_f64().unwrap() < 1.0);
    assert_eq!(
        js(&c, "document.getElementById('exec-cancel').disabled").await,
        json!(true)
    );
    // Both executions are listed with their final states.
    let listed = js(&c, &text("exec-list")).await;
    let listed = listed.as_str().unwrap();
    assert!(
        listed.contains(&format!("{exec_id} xyz: succeeded 100 %")),
        "{listed}"
    );
    assert!(
        listed.contains(&format!("{second} xyz: cancelled")),
        "{listed}"
    );
    shots.take(&c, "cancelled").await;
    c.execute("window.scrollTo(0, 0)", vec![]).await.unwrap();
    shots.take(&c, "overview").await;

    // No JavaScript error anywhere: none caught by the page, none in the console.
    assert_eq!(
        js(&c, "window.__dqdmp.errors").await,
        json!([]),
        "errors caught by the page"
    );
    let log = browser_log(driver_addr, &session);
    let severe: Vec<&Value> = log.iter().filter(|e| e["level"] == "SEVERE").collect();
    assert!(severe.is_empty(), "console errors: {severe:?}");
    c.close().await.unwrap();
    println!(
        "dashboard screenshots ({}) in {}",
        shots.n,
        shots_dir.display()
    );
}
