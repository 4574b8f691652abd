//! The 50-digit oracle: every quantity of `dq_vectors.json` within tolerance.

use dqdmp_dq::vectors::{self, TOL_ILL, TOL_WELL};

#[test]
fn every_quantity_matches_the_oracle() {
    let json = include_str!("data/dq_vectors.json");
    let report = vectors::check_str(json).expect("vectors parse");
    for (q, s) in &report.quantities {
        println!(
            "{q:14} n={:4} well={:.2e} ill={:.2e} failures={}",
            s.n, s.max_err_well, s.max_err_ill, s.failures
        );
    }
    for f in &report.failures {
        println!("{f}");
    }
    assert_eq!(report.cases + report.skipped, 200);
    assert_eq!(report.skipped, 1, "only the ambiguous case is skipped");
    for name in [
        "matrix",
        "screw",
        "exp_coords",
        "log",
        "log_raw",
        "conj",
        "power",
        "power_raw",
        "product",
        "diff.log",
        "diff.log_raw",
        "sclerp",
        "sclerp_raw",
    ] {
        let s = report
            .quantities
            .get(name)
            .unwrap_or_else(|| panic!("{name} not compared"));
        assert!(s.n > 0);
        assert!(s.max_err_well <= TOL_WELL, "{name}: {}", s.max_err_well);
        assert!(s.max_err_ill <= TOL_ILL, "{name}: {}", s.max_err_ill);
    }
    assert!(report.pass);
}

#[test]
fn a_wrong_value_in_the_file_is_caught() {
    // The checker must be able to fail: perturb one log value by 1e-9.
    let json = include_str!("data/dq_vectors.json");
    let mut doc: serde_json::Value = serde_json::from_str(json).expect("json");
    let case = &mut doc["cases"][10];
    let v = case["x"]["log"][1].as_f64().expect("number");
    case["x"]["log"][1] = serde_json::json!(v + 1e-9);
    let report = vectors::check_str(&doc.to_string()).expect("parse");
    assert!(!report.pass);
    assert_eq!(report.quantities["log"].failures, 1);
}

#[test]
fn malformed_files_are_errors_not_panics() {
    assert!(vectors::check_str("not json").is_err());
    assert!(vectors::check_str("{}").is_err());
    assert!(vectors::check_str(r#"{"cases": [{"x": {"udq": [1, 0]}}]}"#).is_err());
}
