//! `dqdmp experiment disturbance --json` end to end: the foam-in-the-box skill on the
//! simulated arms, each disturbance with each feedback mode for both methods, checked from
//! the rows it prints: for both methods both terms cut the relative pose error at least
//! tenfold under every disturbance (held, pushed, slowed arm), every run ends within 1 mm of
//! its goals with no limit refusal, and without a disturbance the feedback changes the
//! relative error by no more than 1e-6 m.

#![allow(clippy::unwrap_used)]

use serde_json::Value;
use std::collections::BTreeSet;
use std::process::Command;

const KEYS: [&str; 8] = [
    "method",
    "disturbance",
    "feedback",
    "max_rel_pos_err_m",
    "max_rel_rot_err_rad",
    "final_goal_err_m",
    "duration_s",
    "limit_refusals",
];

fn num(row: &Value, key: &str) -> f64 {
    row[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} of {row}"))
}

#[test]
fn feedback_holds_the_relative_pose_under_every_disturbance() {
    let out = Command::new(env!("CARGO_BIN_EXE_dqdmp"))
        .args(["experiment", "disturbance", "--json"])
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc: Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)));
    let obj = doc.as_object().unwrap();
    assert_eq!(obj.keys().collect::<Vec<_>>(), ["rows"]);
    let rows = doc["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2 * 4 * 4);
    let mut seen = BTreeSet::new();
    for r in rows {
        let keys: BTreeSet<&str> = r.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(keys, KEYS.into_iter().collect(), "{r}");
        seen.insert((
            r["method"].as_str().unwrap().to_owned(),
            r["disturbance"].as_str().unwrap().to_owned(),
            r["feedback"].as_str().unwrap().to_owned(),
        ));
        assert!(num(r, "final_goal_err_m") <= 1e-3, "not at the goal: {r}");
        assert_eq!(r["limit_refusals"].as_u64(), Some(0), "{r}");
        assert!(num(r, "duration_s") > 0.0, "{r}");
    }
    assert_eq!(seen.len(), rows.len(), "one row per run");
    let find = |m: &str, d: &str, f: &str| {
        rows.iter()
            .find(|r| r["method"] == m && r["disturbance"] == d && r["feedback"] == f)
            .unwrap_or_else(|| panic!("no row {m} {d} {f}"))
    };
    for m in ["coupled", "decoupled"] {
        let calm = num(find(m, "none", "none"), "max_rel_pos_err_m");
        for f in ["phase_stop", "relative", "both"] {
            let with = num(find(m, "none", f), "max_rel_pos_err_m");
            assert!(
                (with - calm).abs() <= 1e-6,
                "{m}: undisturbed, {f} changes the relative error from {calm:e} to {with:e}"
            );
        }
        for d in ["hold", "push", "slow"] {
            let open = find(m, d, "none");
            let both = find(m, d, "both");
            let (o, b) = (
                num(open, "max_rel_pos_err_m"),
                num(both, "max_rel_pos_err_m"),
            );
            // The disturbance really disturbs: far beyond the undisturbed error.
            assert!(o > 10.0 * calm, "{m} {d}: open loop {o:e} vs calm {calm:e}");
            assert!(
                b * 10.0 <= o,
                "{m} {d}: both terms {b:e} m, open loop {o:e} m: less than tenfold"
            );
        }
    }
}
