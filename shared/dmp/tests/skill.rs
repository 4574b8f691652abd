//! Learning and replaying skills, checked against the analytic demonstrations they were
//! learned from (closed forms), not against stored numbers.

#![allow(clippy::unwrap_used)]

use dqdmp_dmp::skill::{Fit, LearnConfig, Method, RolloutOptions, Skill, pose_error};
use dqdmp_dmp::{Demonstration, DmpError};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};

const T: f64 = 5.0;

/// A smooth 5 s demonstration that starts and ends at rest: minimum-jerk progress along a
/// line and a rotation, plus a sin² bump so that the path is curved and the rotation axis
/// changes.
fn smooth_pose(t: f64, variant: f64) -> Udq {
    let u = (t / T).clamp(0.0, 1.0);
    let sigma = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
    let bump = (std::f64::consts::PI * u).sin().powi(2);
    let p = Vector3::new(0.4, -0.2 + variant, 0.3)
        + Vector3::new(0.3, 0.2, -0.1) * sigma
        + Vector3::new(0.0, 0.05, 0.08) * bump;
    let r = UnitQuaternion::from_scaled_axis(
        Vector3::new(0.8, -0.4 + variant, 1.2) * sigma + Vector3::new(0.3, 0.2, 0.0) * bump,
    );
    Udq::from_rt(&r, &p)
}

fn demo_at(times: &[f64], variant: f64) -> Demonstration {
    Demonstration::new(times.iter().map(|&t| (t, smooth_pose(t, variant)))).unwrap()
}

fn uniform_times(rate: f64) -> Vec<f64> {
    let n = (T * rate).round() as usize;
    (0..=n).map(|i| i as f64 / rate).collect()
}

fn config(method: Method, n: usize) -> LearnConfig {
    LearnConfig {
        method,
        basis: n,
        ..LearnConfig::default()
    }
}

/// Largest error of a rollout at τ against the analytic demonstration at t/τ.
fn max_error_vs_truth(skill: &Skill, tau: f64, variant: f64) -> (f64, f64) {
    let traj = skill
        .rollout(&RolloutOptions {
            tau,
            ..RolloutOptions::default()
        })
        .unwrap();
    let mut e = (0.0f64, 0.0f64);
    for (t, x) in traj.t.iter().zip(&traj.arms[0]) {
        let (p, r) = pose_error(x, &smooth_pose(t / tau, variant));
        e = (e.0.max(p), e.1.max(r));
    }
    e
}

#[test]
fn learning_then_rollout_reproduces_a_smooth_demonstration() {
    let demo = demo_at(&uniform_times(1000.0), 0.0);
    for method in [Method::Coupled, Method::Decoupled] {
        let skill = Skill::learn(std::slice::from_ref(&demo), &config(method, 50)).unwrap();
        let (pos, rot) = max_error_vs_truth(&skill, 1.0, 0.0);
        assert!(pos <= 1e-3, "{method}: position error {pos} m");
        assert!(rot <= 1e-3, "{method}: orientation error {rot} rad");
        // The stored training error is the same comparison at the sample times.
        let te = skill.arms[0].training_error;
        assert!((te.max_pos_err_m - pos).abs() < 1e-4, "{te:?} vs {pos}");
        assert!(te.forcing_rms.is_finite() && te.forcing_rms >= 0.0);
        // Starts exactly at the demonstrated start and ends near the goal.
        let traj = skill.rollout(&RolloutOptions::default()).unwrap();
        assert_eq!(traj.t.len(), 5001);
        assert!(traj.arms[0][0].dist_up_to_sign(&demo.start()) < 1e-12);
    }
}

#[test]
fn irregular_timestamps_are_learned() {
    // About 100 Hz with ±40% jitter, as a mocap stream with dropped and late frames.
    let mut times = vec![0.0];
    let mut k = 0u64;
    while *times.last().unwrap() < T - 0.02 {
        k = k
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let jitter = ((k >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.8;
        times.push(times.last().unwrap() + 0.01 * (1.0 + jitter));
    }
    times.push(T);
    let demo = demo_at(&times, 0.0);
    let skill = Skill::learn(&[demo], &config(Method::Coupled, 50)).unwrap();
    let (pos, rot) = max_error_vs_truth(&skill, 1.0, 0.0);
    assert!(pos <= 2e-3, "position error {pos} m");
    assert!(rot <= 2e-3, "orientation error {rot} rad");
}

#[test]
fn least_squares_fits_better_than_lwr() {
    let demo = demo_at(&uniform_times(200.0), 0.0);
    for n in [10, 30] {
        let ls = Skill::learn(std::slice::from_ref(&demo), &config(Method::Coupled, n)).unwrap();
        let lwr = Skill::learn(
            std::slice::from_ref(&demo),
            &LearnConfig {
                fit: Fit::Lwr,
                ..config(Method::Coupled, n)
            },
        )
        .unwrap();
        let (a, b) = (ls.arms[0].training_error, lwr.arms[0].training_error);
        assert!(a.forcing_rms < b.forcing_rms, "N={n}: {a:?} vs {b:?}");
        assert!(a.max_pos_err_m < b.max_pos_err_m, "N={n}: {a:?} vs {b:?}");
    }
}

#[test]
fn zero_forcing_converges_to_the_goal() {
    let demo = demo_at(&uniform_times(100.0), 0.0);
    for method in [Method::Coupled, Method::Decoupled] {
        let mut skill = Skill::learn(std::slice::from_ref(&demo), &config(method, 20)).unwrap();
        for w in &mut skill.arms[0].weights {
            *w = [0.0; 6];
        }
        let traj = skill
            .rollout(&RolloutOptions {
                duration: Some(4.0 * T),
                ..RolloutOptions::default()
            })
            .unwrap();
        let end = traj.arms[0].last().unwrap();
        let (p, r) = pose_error(end, &demo.goal());
        assert!(
            p < 1e-6 && r < 1e-6,
            "{method}: {p} m, {r} rad from the goal"
        );
    }
}

#[test]
fn tau_two_takes_twice_as_long_along_the_same_path() {
    let demo = demo_at(&uniform_times(200.0), 0.0);
    for method in [Method::Coupled, Method::Decoupled] {
        let skill = Skill::learn(std::slice::from_ref(&demo), &config(method, 30)).unwrap();
        let a = skill.rollout(&RolloutOptions::default()).unwrap();
        let b = skill
            .rollout(&RolloutOptions {
                tau: 2.0,
                ..RolloutOptions::default()
            })
            .unwrap();
        assert_eq!(b.t.len(), 2 * a.t.len() - 1);
        assert!((b.t.last().unwrap() - 2.0 * T).abs() < 1e-9);
        let mut worst = 0.0f64;
        for (k, x) in a.arms[0].iter().enumerate() {
            let (p, r) = pose_error(x, &b.arms[0][2 * k]);
            worst = worst.max(p).max(r);
        }
        // Only the integrator's O(dt²) error differs between the two time scales.
        assert!(worst < 1e-5, "{method}: {worst}");
    }
}

#[test]
fn new_start_and_new_goal_converge() {
    let demo = demo_at(&uniform_times(200.0), 0.0);
    let shift = Udq::from_rt(
        &UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.3, -0.2)),
        &Vector3::new(0.05, -0.1, 0.02),
    );
    for method in [Method::Coupled, Method::Decoupled] {
        let skill = Skill::learn(std::slice::from_ref(&demo), &config(method, 30)).unwrap();
        let start = shift * demo.start();
        let goal = demo.goal() * shift;
        let traj = skill
            .rollout(&RolloutOptions {
                starts: Some(vec![start]),
                goals: Some(vec![goal]),
                duration: Some(3.0 * T),
                ..RolloutOptions::default()
            })
            .unwrap();
        assert!(traj.arms[0][0].dist_up_to_sign(&start) < 1e-12);
        let (p, r) = pose_error(traj.arms[0].last().unwrap(), &goal);
        assert!(
            p < 1e-6 && r < 1e-6,
            "{method}: {p} m, {r} rad from the new goal"
        );
        // It still moves like the demonstration: the midpoint is near the demonstrated one.
        let mid = traj.arms[0][traj.t.len() / 6];
        let (pm, _) = pose_error(&mid, &smooth_pose(traj.t[traj.t.len() / 6], 0.0));
        // The moved motion blends from the new start to the new goal, so halfway it is off the
        // demonstration by no more than the larger of the two displacements.
        let moved = (start.translation() - demo.start().translation())
            .norm()
            .max((goal.translation() - demo.goal().translation()).norm());
        assert!(
            pm <= moved,
            "{method}: {pm} m off, displacements up to {moved} m"
        );
    }
}

#[test]
fn move_start_moves_each_arm_rigidly() {
    let times = uniform_times(500.0);
    let demos = [demo_at(&times, 0.0), demo_at(&times, 0.25)];
    let skill = Skill::learn(&demos, &config(Method::Coupled, 30)).unwrap();
    assert_eq!(skill.arms.len(), 2);
    assert_eq!(
        (skill.arms[0].name.as_str(), skill.arms[1].name.as_str()),
        ("left", "right")
    );
    let tf = Udq::from_rt(
        &UnitQuaternion::from_scaled_axis(Vector3::new(0.4, -1.1, 0.7)),
        &Vector3::new(0.3, -0.5, 0.2),
    );
    let learned = skill.rollout(&RolloutOptions::default()).unwrap();
    let moved = skill
        .rollout(&RolloutOptions {
            starts: Some(skill.arms.iter().map(|a| tf * a.start).collect()),
            goals: Some(skill.arms.iter().map(|a| tf * a.goal).collect()),
            ..RolloutOptions::default()
        })
        .unwrap();
    let mut worst = 0.0f64;
    for arm in 0..2 {
        for (x, y) in learned.arms[arm].iter().zip(&moved.arms[arm]) {
            worst = worst.max((tf * *x).dist_up_to_sign(y));
        }
    }
    assert!(worst < 1e-12, "moveStart deviation {worst}");
    // The relative pose of the arms is kept along the whole motion.
    for n in (0..learned.t.len()).step_by(97) {
        let rel_a = learned.arms[0][n].conj() * learned.arms[1][n];
        let rel_b = moved.arms[0][n].conj() * moved.arms[1][n];
        assert!(rel_a.dist_up_to_sign(&rel_b) < 1e-12);
    }
}

#[test]
fn one_canonical_system_drives_both_arms() {
    // A bimanual skill replays each arm exactly as the single-arm skill of that arm does.
    let times = uniform_times(200.0);
    let demos = [demo_at(&times, 0.0), demo_at(&times, 0.25)];
    let both = Skill::learn(&demos, &config(Method::Decoupled, 20)).unwrap();
    let single = Skill::learn(&demos[1..], &config(Method::Decoupled, 20)).unwrap();
    let a = both.rollout(&RolloutOptions::default()).unwrap();
    let b = single.rollout(&RolloutOptions::default()).unwrap();
    for (x, y) in a.arms[1].iter().zip(&b.arms[0]) {
        assert!(x.dist_up_to_sign(y) < 1e-12);
    }
    let mut runner = both.runner(1.0).unwrap();
    for _ in 0..100 {
        runner.step(1e-3);
    }
    assert!((runner.phase() - (-both.alpha_s * 0.1f64).exp()).abs() < 1e-12);
    assert!(runner.poses()[0].dist_up_to_sign(&a.arms[0][100]) < 1e-12);
}

#[test]
fn skill_round_trips_json_and_postcard() {
    let demo = demo_at(&uniform_times(100.0), 0.0);
    for method in [Method::Coupled, Method::Decoupled] {
        let skill = Skill::learn(std::slice::from_ref(&demo), &config(method, 10)).unwrap();
        let json = serde_json::to_string(&skill).unwrap();
        let back: Skill = serde_json::from_str(&json).unwrap();
        assert_eq!(back, skill);
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(v["method"], method.to_string());
        assert_eq!(v["arms"][0]["weights"].as_array().unwrap().len(), 10);
        let bytes = postcard::to_stdvec(&skill).unwrap();
        let back: Skill = postcard::from_bytes(&bytes).unwrap();
        assert_eq!(back, skill);
        assert_eq!(
            back.rollout(&RolloutOptions::default()).unwrap(),
            skill.rollout(&RolloutOptions::default()).unwrap()
        );
    }
}

#[test]
fn an_unevaluated_skill_round_trips_too() {
    let demo = demo_at(&uniform_times(100.0), 0.0);
    let skill = Skill::learn(
        std::slice::from_ref(&demo),
        &LearnConfig {
            evaluate: false,
            ..config(Method::Coupled, 10)
        },
    )
    .unwrap();
    assert!(skill.arms[0].training_error.max_pos_err_m.is_nan());
    let json = serde_json::to_string(&skill).unwrap();
    assert!(json.contains("\"max_pos_err_m\":null"));
    let from_json: Skill = serde_json::from_str(&json).unwrap();
    let from_postcard: Skill = postcard::from_bytes(&postcard::to_stdvec(&skill).unwrap()).unwrap();
    for back in [from_json, from_postcard] {
        assert!(back.arms[0].training_error.max_rot_err_rad.is_nan());
        assert_eq!(back.arms[0].weights, skill.arms[0].weights);
        assert_eq!(back.basis, skill.basis);
    }
}

#[test]
fn bad_skills_and_options_are_typed_errors() {
    let demo = demo_at(&uniform_times(100.0), 0.0);
    assert_eq!(
        Skill::learn(std::slice::from_ref(&demo), &config(Method::Coupled, 0)),
        Err(DmpError::NoBasisFunctions)
    );
    assert!(matches!(
        Skill::learn(
            std::slice::from_ref(&demo),
            &LearnConfig::default().with_k(-1.0)
        ),
        Err(DmpError::InvalidParameter { name: "k", .. })
    ));
    assert!(matches!(
        Skill::learn(
            std::slice::from_ref(&demo),
            &LearnConfig {
                alpha_s: Some(f64::NAN),
                ..LearnConfig::default()
            }
        ),
        Err(DmpError::InvalidParameter {
            name: "alpha_s",
            ..
        })
    ));
    assert!(matches!(
        Skill::learn(&[], &LearnConfig::default()),
        Err(DmpError::ArmCount { .. })
    ));
    let skill = Skill::learn(std::slice::from_ref(&demo), &config(Method::Coupled, 10)).unwrap();
    for (tau, dt) in [(0.0, 1e-3), (1.0, 0.0), (f64::NAN, 1e-3)] {
        assert!(matches!(
            skill.rollout(&RolloutOptions {
                tau,
                dt,
                ..RolloutOptions::default()
            }),
            Err(DmpError::InvalidParameter { .. })
        ));
    }
    assert!(matches!(
        skill.rollout(&RolloutOptions {
            goals: Some(vec![Udq::identity(); 2]),
            ..RolloutOptions::default()
        }),
        Err(DmpError::ArmCount {
            expected: 1,
            got: 2,
            ..
        })
    ));
    // Inconsistent stored skills are rejected, on load or before a rollout.
    let mut broken = skill.clone();
    broken.arms[0].weights.pop();
    assert!(matches!(
        broken.rollout(&RolloutOptions::default()),
        Err(DmpError::InvalidSkill(_))
    ));
    let mut json: serde_json::Value = serde_json::to_value(&skill).unwrap();
    json["basis"]["centres"][0] = serde_json::json!(7.0);
    assert!(serde_json::from_value::<Skill>(json).is_err());
    let mut json: serde_json::Value = serde_json::to_value(&skill).unwrap();
    json["arms"][0]["goal"][0] = serde_json::json!(3.0);
    assert!(serde_json::from_value::<Skill>(json).is_err());
}

#[test]
fn minimal_and_sparse_demonstrations_learn_without_panicking() {
    // Three samples and more kernels than samples: the ridge keeps the fit well posed.
    let demo = demo_at(&[0.0, 2.5, 5.0], 0.0);
    for method in [Method::Coupled, Method::Decoupled] {
        for fit in [Fit::default(), Fit::Lwr] {
            let skill = Skill::learn(
                std::slice::from_ref(&demo),
                &LearnConfig {
                    fit,
                    ..config(method, 50)
                },
            )
            .unwrap();
            let traj = skill.rollout(&RolloutOptions::default()).unwrap();
            assert!(traj.arms[0].iter().all(Udq::is_finite), "{method} {fit:?}");
        }
    }
}

#[test]
fn a_turn_of_more_than_half_a_revolution_is_learned_the_way_it_was_shown() {
    // 1.5π about z: relative to the goal, the start is 1.5π away, beyond the principal log.
    let times = uniform_times(200.0);
    let demo = Demonstration::new(times.iter().map(|&t| {
        let u = t / T;
        let s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
        let r = UnitQuaternion::from_scaled_axis(Vector3::new(
            0.0,
            0.0,
            1.5 * std::f64::consts::PI * s,
        ));
        (t, Udq::from_rt(&r, &Vector3::new(0.2 * s, 0.0, 0.0)))
    }))
    .unwrap();
    for method in [Method::Coupled, Method::Decoupled] {
        let skill = Skill::learn(std::slice::from_ref(&demo), &config(method, 40)).unwrap();
        let traj = skill.rollout(&RolloutOptions::default()).unwrap();
        let mut worst = 0.0f64;
        for (t, x) in traj.t.iter().zip(&traj.arms[0]) {
            let k = (t * 200.0).round() as usize;
            if (k as f64 / 200.0 - t).abs() < 1e-9 {
                let (p, r) = pose_error(x, &demo.poses()[k]);
                worst = worst.max(p).max(r);
            }
        }
        assert!(worst < 2e-3, "{method}: {worst}");
    }
}
