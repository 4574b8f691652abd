//! Kinematics against the shared Panda vectors (three independent implementations agree on
//! them) and against finite differences of our own FK.

use dqdmp_dq::Udq;
use dqdmp_panda::panda::{self, DOF, PANDA_JOINT_LIMITS, Q_READY, Vec7};
use dqdmp_panda::vectors::{self, TOL_JACOBIAN, TOL_POSE};

fn vectors_text() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/panda_fk_vectors.json"
    ))
    .expect("vector file is in tests/data")
}

#[test]
fn fk_tcp_and_jacobians_match_the_shared_vectors() {
    let r = vectors::check_str(&vectors_text()).expect("file parses");
    assert_eq!(r.cases, 53);
    assert!(r.max_err_pose <= TOL_POSE, "pose {}", r.max_err_pose);
    assert!(r.max_err_tcp <= TOL_POSE, "tcp {}", r.max_err_tcp);
    assert!(
        r.max_err_jacobian <= TOL_JACOBIAN,
        "jacobian {}",
        r.max_err_jacobian
    );
    assert!(
        r.max_err_dq_jacobian <= TOL_JACOBIAN,
        "dq jacobian {}",
        r.max_err_dq_jacobian
    );
    assert!(r.pass);
}

#[test]
fn check_fails_on_a_perturbed_file() {
    let mut v: serde_json::Value = serde_json::from_str(&vectors_text()).expect("json");
    // Move one flange position by 1e-9: above the 1e-12 tolerance.
    let x = v["cases"][5]["T_base_flange"][0][3]
        .as_f64()
        .expect("number");
    v["cases"][5]["T_base_flange"][0][3] = serde_json::json!(x + 1e-9);
    let r = vectors::check_str(&v.to_string()).expect("file parses");
    assert!(!r.pass);
    assert!(
        r.max_err_pose > 5e-10 && r.max_err_pose < 2e-9,
        "{}",
        r.max_err_pose
    );
    // A wrong Jacobian entry fails the Jacobian only.
    let mut v: serde_json::Value = serde_json::from_str(&vectors_text()).expect("json");
    let j = v["cases"][7]["dq_pose_jacobian_8x7"][2][3]
        .as_f64()
        .expect("number");
    v["cases"][7]["dq_pose_jacobian_8x7"][2][3] = serde_json::json!(j + 1e-6);
    let r = vectors::check_str(&v.to_string()).expect("file parses");
    assert!(!r.pass && r.max_err_pose <= TOL_POSE && r.max_err_dq_jacobian > 9e-7);
}

#[test]
fn malformed_files_are_errors() {
    assert!(vectors::check_str("{").is_err());
    assert!(vectors::check_str(r#"{"cases": []}"#).is_err());
    let mut v: serde_json::Value = serde_json::from_str(&vectors_text()).expect("json");
    v["cases"][0]["q"] = serde_json::json!([0.0, 1.0]);
    assert!(vectors::check_str(&v.to_string()).is_err());
}

#[test]
fn ready_pose_matches_the_documented_positions() {
    let q = Vec7::from(Q_READY);
    let flange = panda::fk_flange(&q).translation();
    let tcp = panda::fk_ee(&q, &panda::hand_tcp()).translation();
    // README: flange at (0.3069, 0, 0.5903), hand TCP at (0.3069, 0, 0.4869), 4 decimals.
    assert!((flange - dqdmp_dq::nalgebra::Vector3::new(0.3069, 0.0, 0.5903)).amax() < 6e-5);
    assert!((tcp - dqdmp_dq::nalgebra::Vector3::new(0.3069, 0.0, 0.4869)).amax() < 6e-5);
}

fn sample_configs() -> Vec<Vec7> {
    // Deterministic spread over the joint ranges (a Halton-like sequence, no RNG crate).
    (1..40)
        .map(|k| {
            Vec7::from_fn(|i, _| {
                let frac = ((k as f64) * (0.618_033_988_75 + 0.1 * i as f64)).fract();
                PANDA_JOINT_LIMITS.q_min[i]
                    + frac * (PANDA_JOINT_LIMITS.q_max[i] - PANDA_JOINT_LIMITS.q_min[i])
            })
        })
        .collect()
}

#[test]
fn geometric_jacobian_matches_central_differences() {
    let h = 1e-6;
    for q in sample_configs() {
        let j = panda::geometric_jacobian(&q);
        let x = panda::fk_flange(&q);
        for i in 0..DOF {
            let mut qp = q;
            let mut qm = q;
            qp[i] += h;
            qm[i] -= h;
            let (xp, xm) = (panda::fk_flange(&qp), panda::fk_flange(&qm));
            let v = (xp.translation() - xm.translation()) / (2.0 * h);
            // Angular velocity from the relative rotation, base frame.
            let w = (xp.rotation() * xm.rotation().inverse()).scaled_axis() / (2.0 * h);
            for r in 0..3 {
                assert!((j[(r, i)] - v[r]).abs() < 1e-8, "v row {r} col {i}");
                assert!((j[(r + 3, i)] - w[r]).abs() < 1e-8, "w row {r} col {i}");
            }
            let _ = x;
        }
    }
}

#[test]
fn dq_pose_jacobian_matches_central_differences_of_vec8() {
    let h = 1e-6;
    let tcp = panda::hand_tcp();
    for q in sample_configs() {
        let f = panda::frames(&q);
        for ee in [Udq::identity(), tcp] {
            let (x, j) = panda::pose_jacobian_at(&f, &ee);
            let xa = x.to_array();
            for i in 0..DOF {
                let mut qp = q;
                let mut qm = q;
                qp[i] += h;
                qm[i] -= h;
                // Same representative as x (FK is continuous in q, so pick by sign).
                let pick = |y: Udq| {
                    let a = y.to_array();
                    let d: f64 = a.iter().zip(&xa).map(|(p, r)| p * r).sum();
                    if d < 0.0 { y.negated().to_array() } else { a }
                };
                let (ap, am) = (pick(panda::fk_ee(&qp, &ee)), pick(panda::fk_ee(&qm, &ee)));
                for r in 0..8 {
                    let fd = (ap[r] - am[r]) / (2.0 * h);
                    assert!(
                        (j[(r, i)] - fd).abs() < 1e-8,
                        "row {r} col {i}: {} vs {fd}",
                        j[(r, i)]
                    );
                }
            }
        }
    }
}

#[test]
fn tcp_jacobian_is_the_flange_jacobian_shifted() {
    // v_tcp = v_flange + ω × (p_tcp − p_flange): a closed form against our Jacobian at a point.
    for q in sample_configs().into_iter().take(10) {
        let f = panda::frames(&q);
        let tcp = (f.flange * panda::hand_tcp()).translation();
        let jf = panda::geometric_jacobian_at(&f, &f.flange_pos);
        let jt = panda::geometric_jacobian_at(&f, &tcp);
        for i in 0..DOF {
            let w = jf.fixed_view::<3, 1>(3, i).into_owned();
            let vf = jf.fixed_view::<3, 1>(0, i).into_owned();
            let vt = jt.fixed_view::<3, 1>(0, i).into_owned();
            assert!((vt - (vf + w.cross(&(tcp - f.flange_pos)))).amax() < 1e-14);
        }
    }
}
