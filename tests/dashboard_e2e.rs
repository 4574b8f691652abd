//! The dashboard in a real browser: headless Chromium driven over WebDriver (chromedriver,
//! through Selenium: `tests/dashboard_browser.py`) against `dqdmp up` as a process. Upload the
//! TUM recording, learn it, execute it and watch the progress reach 100 % and the report
//! appear, cancel a second execution, and fail on any JavaScript error, in the console or
//! caught by the page. A screenshot of each step goes to
//! `<target>/tmp/dashboard-screenshots/`. What the page showed is checked here against the
//! API's own answers.
//!
//! Needs `chromium`, `chromedriver` (Debian: `chromium`, `chromium-driver`) and a Python with
//! `selenium` in `DQDMP_PYTHON`; `.ci/run` installs all three and sets
//! `DQDMP_REQUIRE_BROWSER`, which turns a missing one into a failure. Elsewhere the test says
//! what is missing in one line and passes.

#![allow(clippy::unwrap_used)]

use serde_json::Value;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;

use common::{Proc, tum};
use dqdmp_testkit::{Http, free_addr};

fn which(names: &[&str]) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .flat_map(|dir| names.iter().map(move |n| dir.join(n)))
        .find(|p| p.is_file())
}

/// Python with selenium, the browser and its driver; or what is missing.
fn tools() -> Result<(String, PathBuf, PathBuf), String> {
    let env = |k: &str| std::env::var_os(k).map(PathBuf::from);
    let chromium = env("DQDMP_CHROMIUM")
        .or_else(|| which(&["chromium", "chromium-browser"]))
        .ok_or("chromium is not installed")?;
    let driver = env("DQDMP_CHROMEDRIVER")
        .or_else(|| which(&["chromedriver"]))
        .ok_or("chromedriver is not installed")?;
    let py = std::env::var("DQDMP_PYTHON").map_err(|_| "DQDMP_PYTHON is not set")?;
    let ok = Command::new(&py)
        .args(["-c", "import selenium"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        return Err(format!("{py} has no selenium"));
    }
    Ok((py, chromium, driver))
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
        if let Ok((200, v)) = Http::new(addr).get("/v1/arms")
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

fn get(addr: SocketAddr, path: &str) -> Value {
    let (s, v) = Http::new(addr).get(path).unwrap();
    assert_eq!(s, 200, "{path}: {v}");
    v
}

#[test]
fn dashboard_uploads_learns_executes_and_cancels_in_a_real_browser() {
    let (py, chromium, driver) = match tools() {
        Ok(t) => t,
        Err(why) => {
            assert!(
                std::env::var_os("DQDMP_REQUIRE_BROWSER").is_none(),
                "DQDMP_REQUIRE_BROWSER is set but {why}"
            );
            println!("skipped: the dashboard browser test ({why}; .ci/run installs it)");
            return;
        }
    };
    let dir = tempfile::tempdir().unwrap();
    let shots = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("dashboard-screenshots");
    let _ = std::fs::remove_dir_all(&shots);
    std::fs::create_dir_all(&shots).unwrap();
    let addr = free_addr();
    let _up = start_up(&dir.path().join("data"), addr);

    // The first 4 s of the real TUM recording, for the right arm.
    let file = dir.path().join("freiburg1_xyz.txt");
    std::fs::write(&file, tum(150)).unwrap();
    let o = Command::new(&py)
        .arg(common::root().join("tests/dashboard_browser.py"))
        .arg("--url")
        .arg(format!("http://{addr}/"))
        .arg("--chromium")
        .arg(&chromium)
        .arg("--driver")
        .arg(&driver)
        .arg("--demo-file")
        .arg(&file)
        .arg("--shots")
        .arg(&shots)
        .arg("--profile")
        .arg(dir.path().join("chromium-profile"))
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let seen: Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();

    // No JavaScript error anywhere: none caught by the page, none in the console.
    assert_eq!(seen["page_errors"], serde_json::json!([]), "{seen}");
    assert_eq!(seen["console_errors"], serde_json::json!([]), "{seen}");
    assert_eq!(seen["shots"].as_array().unwrap().len(), 7);
    for s in seen["shots"].as_array().unwrap() {
        let png = std::fs::read(s.as_str().unwrap()).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    }

    // The page showed the API's own answers.
    let demo_id = seen["demonstration"].as_str().unwrap();
    let demo = get(addr, &format!("/v1/demonstrations/{demo_id}"));
    assert_eq!(demo["arms"][0]["arm"], "right");
    assert_eq!(demo["arms"][0]["samples"], 150);
    assert_eq!(
        seen["upload_msg"],
        format!(
            "stored {demo_id}: right 150 samples, {:.2} s",
            demo["arms"][0]["duration_s"].as_f64().unwrap()
        )
    );
    let skill = get(addr, "/v1/skills/xyz");
    assert_eq!(
        (&skill["basis"], &skill["k"], &skill["alpha_s"]),
        (&50.into(), &100.0.into(), &2.0.into())
    );
    assert_eq!(skill["demonstration"], demo_id);
    let err_mm = skill["training_errors"][0]["position_max_m"]
        .as_f64()
        .unwrap()
        * 1e3;
    assert_eq!(
        seen["learn_msg"],
        format!("learned xyz v1: right {err_mm:.3} mm max")
    );

    let first = seen["first"].as_str().unwrap();
    let st = get(addr, &format!("/v1/executions/{first}"));
    assert_eq!(st["state"], "succeeded");
    assert_eq!(st["progress"], 1.0);
    assert_eq!(seen["pct"], "100 %");
    assert_eq!(seen["progress"], 1);
    let r = &st["report"];
    let report = seen["report"].as_str().unwrap();
    let tau = r["tau"].as_f64().unwrap();
    let tau_cell = if tau.fract() == 0.0 {
        format!("{tau}")
    } else {
        format!("{tau:.3}")
    };
    assert!(report.contains(&format!("τ{tau_cell}")), "{report}");
    let track = r["arms"]["right"]["tracking_error_max_m"].as_f64().unwrap();
    assert!(track < 1e-3, "{r}");
    assert!(
        report.contains(&format!("max position{:.3} mm", track * 1e3)),
        "{report}"
    );
    let (_, saw) = report
        .split_once("The command stream as each arm saw itright")
        .unwrap_or_else(|| panic!("no stream section: {report}"));
    let stream = &r["arms"]["right"]["stream"];
    for k in ["received", "executed", "late"] {
        assert!(
            saw.contains(&format!("{k}{}", stream[k])),
            "{k}: {saw}\n{r}"
        );
    }
    // The right arm's executed path is drawn in both views.
    for view in ["path-top", "path-side"] {
        assert!(seen["points"][view].as_u64().unwrap() >= 10, "{seen}");
    }

    let second = seen["second"].as_str().unwrap();
    let st2 = get(addr, &format!("/v1/executions/{second}"));
    assert_eq!(st2["state"], "cancelled", "{st2}");
    assert!(st2["progress"].as_f64().unwrap() < 1.0);
    assert_eq!(seen["cancel_disabled"], true);
    // The cancelled execution's report says how the arms stopped, as the API's report does.
    let stop_report = seen["stop_report"].as_str().unwrap();
    let kind = st2["report"]["stop"]["kind"].as_str().unwrap_or_default();
    assert!(!kind.is_empty(), "{st2}");
    for want in ["How the arms stopped", "ticks to rest", "travel"] {
        assert!(stop_report.contains(want), "{want}: {stop_report}");
    }
    let listed = seen["listed"].as_str().unwrap();
    assert!(
        listed.contains(&format!("{first} xyz: succeeded 100 %")),
        "{listed}"
    );
    assert!(
        listed.contains(&format!("{second} xyz: cancelled")),
        "{listed}"
    );
    println!("dashboard screenshots in {}", shots.display());
}
