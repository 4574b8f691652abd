//! `dqdmp demo` as a process: the foam-in-the-box demonstration goes through mocap → filter
//! → recording, is learned and executed from a moved start; the report shows the relative
//! pose between the hands kept within 1 mm / 0.01 rad of the demonstration's and
//! sub-millimetre tracking, and the plots are written.

#![allow(clippy::unwrap_used)]

use std::process::Command;

#[test]
fn demo_runs_end_to_end_and_meets_its_expectations() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let o = Command::new(env!("CARGO_BIN_EXE_dqdmp"))
        .args(["demo", "--out"])
        .arg(&out)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("succeeded"), "{stdout}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let exec = &r["execution"]["report"];
    assert_eq!(r["execution"]["state"], "succeeded");
    let rel = &exec["relative_pose"];
    assert!(
        rel["max_position_error_m"].as_f64().unwrap() <= 1e-3,
        "{rel}"
    );
    assert!(
        rel["max_rotation_error_rad"].as_f64().unwrap() <= 0.01,
        "{rel}"
    );
    for arm in ["left", "right"] {
        assert!(exec["arms"][arm]["tracking_error_max_m"].as_f64().unwrap() < 1e-3);
        assert!(exec["arms"][arm]["error"].is_null());
    }
    // Learned with the paper's parameters, from a recording of both arms.
    assert_eq!(r["skill"]["k"], 25.0);
    assert_eq!(r["skill"]["alpha_s"], 0.1);
    assert_eq!(r["demonstration"]["arms"].as_array().unwrap().len(), 2);
    assert_eq!(r["demonstration"]["source"], "recording");
    for f in ["skill.svg", "relative_pose.svg"] {
        let svg = std::fs::read_to_string(out.join(f)).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("polyline"), "{f}");
    }
}
