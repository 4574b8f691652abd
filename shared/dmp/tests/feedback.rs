//! Closed-loop execution on a simulated pair of arms: each arm follows its commands as a
//! first-order lag (screw interpolation towards the command, one 1 ms step behind), and
//! one arm can be held, pushed or slowed. The skill is a rigid bar carried by two arms,
//! learned from a synthetic demonstration; every figure asserted is derived from the runs.
//!
//! `cargo test -p dqdmp-dmp --test feedback -- --nocapture` prints the table of all runs.

#![allow(clippy::unwrap_used)]

use dqdmp_dmp::feedback::{ClosedLoop, Feedback, Tuning, relative_pose_error};
use dqdmp_dmp::skill::{LearnConfig, Method, Skill, pose_error};
use dqdmp_dmp::synth::min_jerk;
use dqdmp_dmp::{Demonstration, DmpError};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};

const T: f64 = 4.0;
const DT: f64 = 1e-3;
/// Lag rate of the simulated arms (1/s): a 20 ms time constant.
const LAG: f64 = 50.0;
/// The gains the experiment runs with.
const ALPHA_E: f64 = 1e7;
const K_C: f64 = 400.0;
/// The slowed arm's share of its speed.
const SLOW: f64 = 0.15;

/// The experiment's tuning: the tracking error is taken against the command one lag back
/// (the simulated arms trail by 1/LAG), so the phase-stop band can be 1 mm.
fn tuning() -> Tuning {
    Tuning {
        lag_s: 1.0 / LAG,
        phase_stop_band_m: 1e-3,
        ..Tuning::default()
    }
}

fn feedback(phase_stop: Option<f64>, relative: Option<f64>) -> Feedback {
    Feedback {
        phase_stop,
        relative,
        tuning: tuning(),
        ..Feedback::default()
    }
}

/// The bar's pose along the demonstration.
fn bar(t: f64) -> Udq {
    let s = min_jerk(t / T);
    let axis = Vector3::new(0.2, 0.3, 1.0).normalize();
    Udq::from_rt(
        &UnitQuaternion::from_scaled_axis(axis * (0.8 * s)),
        &(Vector3::new(0.5, 0.0, 0.4) + Vector3::new(0.25, 0.15, -0.1) * s),
    )
}

/// Where each hand holds the bar: 0.2 m either side, the right hand turned to face the left.
fn grips() -> [Udq; 2] {
    [
        Udq::from_translation(&Vector3::new(0.0, 0.2, 0.0)),
        Udq::from_rt(
            &UnitQuaternion::from_scaled_axis(Vector3::new(std::f64::consts::FRAC_PI_2, 0.0, 0.0)),
            &Vector3::new(0.0, -0.2, 0.0),
        ),
    ]
}

fn skill(method: Method) -> Skill {
    let demos: Vec<Demonstration> = grips()
        .iter()
        .map(|g| {
            Demonstration::new((0..=800).map(|i| {
                let t = i as f64 * T / 800.0;
                (t, bar(t) * *g)
            }))
            .unwrap()
        })
        .collect();
    Skill::learn(
        &demos,
        &LearnConfig {
            method,
            basis: 40,
            ..LearnConfig::default()
        },
    )
    .unwrap()
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Disturbance {
    None,
    /// The left arm stands still over [1.0, 1.6] s.
    Hold,
    /// The left arm is pushed by up to 3.6 cm (smooth bump over [1.0, 1.8] s).
    Push,
    /// The left arm follows at 15 % of its speed over [0.8, 2.4] s.
    Slow,
}

const DISTURBANCES: [Disturbance; 4] = [
    Disturbance::None,
    Disturbance::Hold,
    Disturbance::Push,
    Disturbance::Slow,
];

fn push_offset(t: f64, scale: f64) -> Vector3<f64> {
    if (1.0..1.8).contains(&t) {
        let b = (std::f64::consts::PI * (t - 1.0) / 0.8).sin().powi(2);
        Vector3::new(0.0, 0.03, 0.02) * (b * scale)
    } else {
        Vector3::zeros()
    }
}

/// Two first-order-lag arms; the left one (index 0) is the disturbed one.
struct Plant {
    x: [Udq; 2],
    lag: f64,
    disturbance: Disturbance,
    push_scale: f64,
}

impl Plant {
    fn advance(&mut self, cmd: &[Udq], t: f64) {
        for (i, (x, c)) in self.x.iter_mut().zip(cmd).enumerate() {
            let mut rate = self.lag;
            if i == 0 {
                match self.disturbance {
                    Disturbance::Hold if (1.0..1.6).contains(&t) => rate = 0.0,
                    Disturbance::Slow if (0.8..2.4).contains(&t) => rate *= SLOW,
                    _ => {}
                }
            }
            let u = 1.0 - (-rate * DT).exp();
            *x = x.sclerp(c, u);
        }
    }

    fn measure(&self, t: f64) -> [Udq; 2] {
        let mut m = self.x;
        if self.disturbance == Disturbance::Push {
            m[0] = Udq::from_translation(&push_offset(t, self.push_scale)) * m[0];
        }
        m
    }
}

struct Run {
    max_rel_pos_m: f64,
    max_rel_rot_rad: f64,
    /// Relative position error over the last 0.5 s.
    tail_rel_pos_m: f64,
    final_goal_err_m: f64,
    duration_s: f64,
    /// Largest translation between a command and the plan's pose.
    max_correction_m: f64,
    /// Largest weighted tracking error of the plan (m).
    max_tracking_m: f64,
    /// Steps with a saturated coupling term.
    saturated: usize,
    commands: Vec<[Udq; 2]>,
}

impl std::fmt::Debug for Run {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "rel {:.3e} m {:.3e} rad, tail {:.3e} m, goal {:.3e} m, {:.3} s, correction {:.3e} m, \
             tracking {:.3e} m, saturated {}",
            self.max_rel_pos_m,
            self.max_rel_rot_rad,
            self.tail_rel_pos_m,
            self.final_goal_err_m,
            self.duration_s,
            self.max_correction_m,
            self.max_tracking_m,
            self.saturated
        )
    }
}

fn run(skill: &Skill, fb: Feedback, disturbance: Disturbance, lag: f64, push_scale: f64) -> Run {
    let mut cl = ClosedLoop::new(skill, 1.0, None, None, fb).unwrap();
    let mut plant = Plant {
        x: [skill.arms[0].start, skill.arms[1].start],
        lag,
        disturbance,
        push_scale,
    };
    let mut meas = plant.measure(0.0);
    let mut out = Run {
        max_rel_pos_m: 0.0,
        max_rel_rot_rad: 0.0,
        tail_rel_pos_m: 0.0,
        final_goal_err_m: f64::NAN,
        duration_s: 0.0,
        max_correction_m: 0.0,
        max_tracking_m: 0.0,
        saturated: 0,
        commands: Vec::new(),
    };
    let mut rel_pos = Vec::new();
    let mut settled_at = None;
    let mut n = 0usize;
    loop {
        let t = n as f64 * DT;
        let cmd: [Udq; 2] = cl.step(&meas, DT).unwrap().try_into().unwrap();
        out.commands.push(cmd);
        out.max_tracking_m = out.max_tracking_m.max(cl.info().tracking_err_m);
        out.saturated += usize::from(cl.info().saturated);
        for (c, p) in cmd.iter().zip(cl.plan()) {
            out.max_correction_m = out
                .max_correction_m
                .max((c.translation() - p.translation()).norm());
        }
        plant.advance(&cmd, t);
        n += 1;
        meas = plant.measure(n as f64 * DT);
        let (p, r) = relative_pose_error(cl.plan(), &meas).unwrap();
        out.max_rel_pos_m = out.max_rel_pos_m.max(p);
        out.max_rel_rot_rad = out.max_rel_rot_rad.max(r);
        rel_pos.push(p);
        // Run on for 1.5 s after the plan has finished (the arms settle on the goals).
        if settled_at.is_none() && cl.plan_done() {
            settled_at = Some(n);
        }
        if settled_at.is_some_and(|s| n >= s + 1500) || n > 30_000 {
            break;
        }
    }
    out.duration_s = n as f64 * DT;
    out.tail_rel_pos_m = rel_pos[rel_pos.len() - 500..]
        .iter()
        .fold(0.0, |a: f64, &b| a.max(b));
    out.final_goal_err_m = meas
        .iter()
        .zip(&skill.arms)
        .map(|(m, a)| (m.translation() - a.goal.translation()).norm())
        .fold(0.0, f64::max);
    out
}

fn modes() -> [(&'static str, Feedback); 4] {
    [
        ("none", Feedback::default()),
        ("phase_stop", feedback(Some(ALPHA_E), None)),
        ("relative", feedback(None, Some(K_C))),
        ("both", feedback(Some(ALPHA_E), Some(K_C))),
    ]
}

/// Every method × disturbance × feedback, printed as the experiment's table.
fn table(method: Method) -> Vec<(Disturbance, &'static str, Run)> {
    let skill = skill(method);
    let mut rows = Vec::new();
    for d in DISTURBANCES {
        for (name, fb) in modes() {
            let r = run(&skill, fb, d, LAG, 1.0);
            println!(
                "{method:9} {:5} {name:10} {r:?}",
                format!("{d:?}").to_lowercase()
            );
            rows.push((d, name, r));
        }
    }
    rows
}

fn find<'a>(rows: &'a [(Disturbance, &'static str, Run)], d: Disturbance, mode: &str) -> &'a Run {
    &rows.iter().find(|r| r.0 == d && r.1 == mode).unwrap().2
}

/// Undisturbed, the feedback changes no command measurably (≤ 1e-6 m, 1e-6 rad).
fn undisturbed_commands_are_unchanged(rows: &[(Disturbance, &'static str, Run)]) {
    let open = find(rows, Disturbance::None, "none");
    for (mode, _) in modes() {
        let r = find(rows, Disturbance::None, mode);
        assert_eq!(r.commands.len(), open.commands.len(), "{mode}");
        let (mut pos, mut rot) = (0.0f64, 0.0f64);
        for (a, b) in r
            .commands
            .iter()
            .zip(&open.commands)
            .flat_map(|(a, b)| a.iter().zip(b))
        {
            let (p, q) = pose_error(a, b);
            pos = pos.max(p);
            rot = rot.max(q);
        }
        println!("undisturbed, {mode}: commands moved by at most {pos:.1e} m, {rot:.1e} rad");
        assert!(pos <= 1e-6 && rot <= 1e-6, "{mode}: {pos} m, {rot} rad");
    }
}

#[test]
fn both_terms_cut_the_relative_error_tenfold_and_every_run_reaches_its_goal() {
    let rows = table(Method::Coupled);
    for d in [Disturbance::Hold, Disturbance::Push, Disturbance::Slow] {
        let (open, both) = (find(&rows, d, "none"), find(&rows, d, "both"));
        let ratio = open.max_rel_pos_m / both.max_rel_pos_m;
        println!("{d:?}: relative position error {ratio:.1}x lower with both terms");
        assert!(
            ratio >= 10.0,
            "{d:?}: only {ratio:.2}x ({open:?} vs {both:?})"
        );
        // Where the disturbance turns the relative pose, the rotation error falls as much.
        if open.max_rel_rot_rad > 1e-2 {
            let rot = open.max_rel_rot_rad / both.max_rel_rot_rad;
            assert!(rot >= 10.0, "{d:?}: rotation only {rot:.2}x");
        }
    }
    for (d, mode, r) in &rows {
        assert!(
            r.final_goal_err_m <= 1e-3,
            "{d:?}/{mode}: ends {} m from the goal",
            r.final_goal_err_m
        );
    }
    undisturbed_commands_are_unchanged(&rows);
}

#[test]
fn the_decoupled_baseline_with_its_coupling_term_also_reaches_its_goals() {
    let rows = table(Method::Decoupled);
    for (d, mode, r) in &rows {
        assert!(
            r.final_goal_err_m <= 1e-3,
            "{d:?}/{mode}: ends {} m from the goal",
            r.final_goal_err_m
        );
    }
    for d in [Disturbance::Hold, Disturbance::Push, Disturbance::Slow] {
        let (open, both) = (find(&rows, d, "none"), find(&rows, d, "both"));
        assert!(
            both.max_rel_pos_m < open.max_rel_pos_m,
            "{d:?}: {both:?} vs {open:?}"
        );
    }
    undisturbed_commands_are_unchanged(&rows);
}

/// The stability sweep of the module docs: gains from none to far beyond the experiment's,
/// slow to fast arms, every disturbance, shares coming back at once and over 1 s (the
/// executor's). Each run's relative error stays below the open loop's, has decayed to the
/// coupling's dead band 0.5 s after the end, and ends at the goal.
#[test]
fn coupling_is_stable_over_a_sweep_of_gains_lags_and_disturbances() {
    let skill = skill(Method::Coupled);
    let band = Tuning::default().relative_band_m;
    for lag in [15.0, 50.0, 200.0] {
        for d in [Disturbance::Hold, Disturbance::Push, Disturbance::Slow] {
            let open = run(&skill, Feedback::default(), d, lag, 1.0);
            for k_c in [10.0, 100.0, 400.0, 800.0] {
                for phase_stop in [None, Some(ALPHA_E)] {
                    for recovery in [0.0, 1.0] {
                        let mut fb = feedback(phase_stop, Some(k_c));
                        fb.tuning.share_recovery_s = recovery;
                        let r = run(&skill, fb, d, lag, 1.0);
                        let what = format!(
                            "lag {lag} {d:?} k_c {k_c} phase_stop {phase_stop:?} \
                             share recovery {recovery} s"
                        );
                        assert!(r.max_rel_pos_m < open.max_rel_pos_m, "{what}: {r:?}");
                        assert!(r.tail_rel_pos_m <= band + 1e-4, "{what}: tail {r:?}");
                        assert!(r.final_goal_err_m <= 1e-3, "{what}: goal {r:?}");
                    }
                }
            }
        }
    }
}

/// A push far beyond what the coupling may correct: each command stays within the bound
/// on the correction, and the arms still reach their goals once it is over.
#[test]
fn the_correction_is_bounded_by_its_saturation() {
    let skill = skill(Method::Coupled);
    let max = Tuning::default().max_offset_m;
    // A 36 cm push: the bound, not the error, limits the correction.
    let fb = feedback(Some(ALPHA_E), Some(K_C));
    let r = run(&skill, fb, Disturbance::Push, LAG, 10.0);
    println!("max correction {:.4} m (bound {max} m)", r.max_correction_m);
    assert!(r.max_correction_m > 0.5 * max, "{r:?}");
    // ϑ's linear part is the translation up to the rotation's lever arm: 10 % slack.
    assert!(r.max_correction_m <= 1.1 * max, "{r:?}");
    assert!(r.final_goal_err_m <= 1e-3, "{r:?}");
}

#[test]
fn options_read_the_http_shape_and_are_checked() {
    let fb: Feedback = serde_json::from_str(r#"{"phase_stop": 1e5, "relative": 150}"#).unwrap();
    assert_eq!(fb, Feedback::both(1e5, 150.0));
    let off: Feedback = serde_json::from_str("{}").unwrap();
    assert_eq!(off, Feedback::default());
    assert!(!off.is_on());
    let w: Feedback = serde_json::from_str(r#"{"relative": 10, "weights": [0.2, 0.8]}"#).unwrap();
    assert_eq!((w.weights.left, w.weights.right), (0.2, 0.8));
    let bytes = postcard::to_allocvec(&w).unwrap();
    assert_eq!(postcard::from_bytes::<Feedback>(&bytes).unwrap(), w);

    let two = skill(Method::Coupled);
    let bad = Feedback {
        relative: Some(-1.0),
        ..Feedback::default()
    };
    assert!(matches!(
        ClosedLoop::new(&two, 1.0, None, None, bad),
        Err(DmpError::InvalidParameter {
            name: "relative",
            ..
        })
    ));
    let mut one = two.clone();
    one.arms.truncate(1);
    assert!(matches!(
        ClosedLoop::new(&one, 1.0, None, None, Feedback::both(1.0, 1.0)),
        Err(DmpError::ArmCount {
            expected: 2,
            got: 1,
            ..
        })
    ));
    let mut cl = ClosedLoop::new(&two, 1.0, None, None, Feedback::both(1.0, 1.0)).unwrap();
    let start = [two.arms[0].start, two.arms[1].start];
    assert!(matches!(
        cl.step(&start[..1], DT),
        Err(DmpError::ArmCount { got: 1, .. })
    ));
    let mut nan = start;
    nan[1] = Udq::from_translation(&Vector3::new(f64::NAN, 0.0, 0.0));
    assert!(matches!(
        cl.step(&nan, DT),
        Err(DmpError::NonFinite { index: 1, .. })
    ));
    assert!(cl.step(&start, 0.0).is_err());
    assert_eq!(cl.time(), 0.0, "a refused step advances nothing");
    assert!(cl.step(&start, DT).is_ok());
}
