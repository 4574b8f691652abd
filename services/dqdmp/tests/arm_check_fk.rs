//! `dqdmp arm check-fk`: the JSON report, its field order, and the exit-status rule.

use std::process::Command;

const VECTORS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/panda/tests/data/panda_fk_vectors.json"
);

fn run(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_dqdmp"))
        .args(args)
        .output()
        .expect("dqdmp runs");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

#[test]
fn shared_vectors_pass_with_the_documented_json() {
    let (code, stdout) = run(&["arm", "check-fk", VECTORS, "--json"]);
    assert_eq!(code, Some(0), "{stdout}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON object");
    assert_eq!(v["cases"], 53);
    assert_eq!(v["pass"], true);
    for k in ["max_err_pose", "max_err_tcp"] {
        assert!(v[k].as_f64().expect(k) <= 1e-12, "{k}");
    }
    for k in ["max_err_jacobian", "max_err_dq_jacobian"] {
        assert!(v[k].as_f64().expect(k) <= 1e-9, "{k}");
    }
    // Field order is part of the `--json` layout.
    let order: Vec<usize> = [
        "\"cases\"",
        "\"max_err_pose\"",
        "\"max_err_tcp\"",
        "\"max_err_jacobian\"",
        "\"max_err_dq_jacobian\"",
        "\"pass\"",
    ]
    .iter()
    .map(|k| stdout.find(k).expect("field present"))
    .collect();
    assert!(order.windows(2).all(|w| w[0] < w[1]), "{stdout}");
}

#[test]
fn a_wrong_vector_fails_with_status_1_and_bad_input_with_status_2() {
    let text = std::fs::read_to_string(VECTORS).expect("vectors");
    let mut v: serde_json::Value = serde_json::from_str(&text).expect("json");
    let x = v["cases"][3]["jacobian_base_6x7"][1][2]
        .as_f64()
        .expect("number");
    v["cases"][3]["jacobian_base_6x7"][1][2] = serde_json::json!(x + 1e-7);
    let dir = std::env::temp_dir().join(format!("dqdmp-arm-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let bad = dir.join("bad.json");
    std::fs::write(&bad, v.to_string()).expect("write");
    let (code, stdout) = run(&["arm", "check-fk", bad.to_str().expect("utf-8"), "--json"]);
    assert_eq!(code, Some(1));
    let r: serde_json::Value = serde_json::from_str(&stdout).expect("json");
    assert_eq!(r["pass"], false);
    assert!(r["max_err_jacobian"].as_f64().expect("number") > 9e-8);
    let garbage = dir.join("garbage.json");
    std::fs::write(&garbage, "{\"cases\": [").expect("write");
    assert_eq!(
        run(&["arm", "check-fk", garbage.to_str().expect("utf-8")]).0,
        Some(2)
    );
    assert_eq!(
        run(&["arm", "check-fk", "/nonexistent/file.json"]).0,
        Some(2)
    );
    std::fs::remove_dir_all(&dir).ok();
}
