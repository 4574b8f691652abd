//! The scissors experiment: the coupled DQ-DMP keeps the hinge fixed, the decoupled one
//! does not, and the coupled one reproduces the motion at least about as well.

#![allow(clippy::unwrap_used)]

use dqdmp_dmp::Method;
use dqdmp_dmp::scissors::{
    self, BASIS_SIZES, FINAL_ANGLE, HINGE_AXIS, HINGE_POINT, ScissorsConfig, hinge_drift,
};
use dqdmp_dmp::skill::Trajectory;
use dqdmp_dq::nalgebra::Vector3;

#[test]
fn the_demonstration_is_a_scissors_motion() {
    let demos = scissors::demonstrations().unwrap();
    assert_eq!(demos[0].len(), 5001);
    let traj = Trajectory {
        t: demos[0].times().to_vec(),
        arms: demos.iter().map(|d| d.poses().to_vec()).collect(),
    };
    assert!(hinge_drift(&traj) < 1e-12);
    // At the end the arms are π/2 apart about the hinge axis (screw parameters, world frame).
    // Each arm's world-frame displacement, the left's composed with the right's inverse.
    let left = demos[0].goal() * demos[0].start().conj();
    let right = demos[1].goal() * demos[1].start().conj();
    let sp = (left * right.conj()).screw();
    assert!((sp.theta - FINAL_ANGLE).abs() < 1e-12);
    assert!(sp.d.abs() < 1e-12);
    let l = Vector3::from(HINGE_AXIS).normalize();
    assert!((sp.l.unwrap() - l).norm() < 1e-12);
    // The hinge point lies on the screw axis.
    let p = Vector3::from(HINGE_POINT);
    assert!((p - sp.point).cross(&l).norm() < 1e-12);
    // Parabolic blend: at a quarter of the time, a quarter of the first half's angle.
    assert!((scissors::relative_angle(1.25) - FINAL_ANGLE / 8.0).abs() < 1e-15);
    assert!((scissors::relative_angle(2.5) - FINAL_ANGLE / 2.0).abs() < 1e-15);
}

#[test]
fn coupled_keeps_the_hinge_and_reproduces_at_least_as_well() {
    let report = scissors::run(&ScissorsConfig::default()).unwrap();
    assert_eq!(report.rows.len(), 2 * BASIS_SIZES.len());
    for n in BASIS_SIZES {
        let get = |m| {
            *report
                .rows
                .iter()
                .find(|r| r.basis == n && r.method == m)
                .unwrap()
        };
        let (c, d) = (get(Method::Coupled), get(Method::Decoupled));
        assert!(c.max_hinge_drift_m <= 1e-6, "N={n}: {c:?}");
        assert!(c.new_goal_max_hinge_drift_m <= 1e-6, "N={n}: {c:?}");
        assert!(
            c.max_pos_err_m <= 1.1 * d.max_pos_err_m,
            "N={n}: {c:?} vs {d:?}"
        );
        assert!(
            c.max_rot_err_rad <= 1.1 * d.max_rot_err_rad,
            "N={n}: {c:?} vs {d:?}"
        );
        // The decoupled DMP always lets the hinge move, and more so towards a new goal.
        assert!(d.max_hinge_drift_m > 1e-6, "N={n}: {d:?}");
        assert!(d.new_goal_max_hinge_drift_m > 1e-3, "N={n}: {d:?}");
        // Towards a new goal the decoupled hinge drift is the geometry's, not the fit's: a few
        // centimetres at every basis size (37.8-43.1 mm over N = 5..50).
        assert!(
            (0.03..=0.05).contains(&d.new_goal_max_hinge_drift_m),
            "N={n}: {d:?}"
        );
        if n == 10 {
            // The paper's setting: 1.51 mm, kept within 20 %.
            assert!(
                (1.2e-3..=1.8e-3).contains(&d.max_hinge_drift_m),
                "about 1.5 mm at N = 10: {d:?}"
            );
        }
    }
    // More basis functions fit better.
    let pos = |n, m| {
        report
            .rows
            .iter()
            .find(|r| r.basis == n && r.method == m)
            .unwrap()
            .max_pos_err_m
    };
    assert!(pos(50, Method::Coupled) < pos(5, Method::Coupled) / 100.0);
    // The decoupled drift at the demonstrated goal is fitting error: it shrinks as the fit does.
    let drift: Vec<f64> = BASIS_SIZES
        .iter()
        .map(|&n| {
            let r = report
                .rows
                .iter()
                .find(|r| r.basis == n && r.method == Method::Decoupled);
            r.unwrap().max_hinge_drift_m
        })
        .collect();
    assert!(drift.windows(2).all(|w| w[1] < w[0]), "{drift:?}");
    let json = serde_json::to_value(&report).unwrap();
    let row = &json["rows"][0];
    for key in [
        "method",
        "basis",
        "max_pos_err_m",
        "max_rot_err_rad",
        "max_hinge_drift_m",
        "new_goal_max_hinge_drift_m",
    ] {
        assert!(row.get(key).is_some(), "missing {key}");
    }
    assert_eq!(row["method"], "coupled");
}
