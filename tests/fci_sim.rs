//! dqdmp's FCI client (`dqdmp-franka`) against franka-sim, an independent server of the
//! Franka robot's protocol (version 10, an FR3) with MuJoCo physics, its motion-limit and
//! communication checks on: the version handshake (and a refused version, named), the robot
//! model (an FR3 whose URDF chain is dqdmp's MDH kinematics), states whose joint positions are
//! the simulator's, motions driven at the robot's rate by its own state packets, a reflex the
//! robot raises (named with dqdmp's error names) and recovered, a stalled sender stopped by the
//! robot's communication reflex, and a robot that disappears (a clear error, no hang).
//!
//! Run: `cargo test -p dqdmp --test fci_sim` (skips with one line without franka-sim; `.ci/run`
//! installs it and makes a missing one a failure).

#![allow(clippy::unwrap_used)]

mod franka_sim;

use dqdmp_dq::Udq;
use dqdmp_franka::{
    ConnectOptions, FciError, MotionCommand, MoveGenerator, MoveRequest, Robot, RobotMode,
    RobotState,
};
use dqdmp_panda::panda::{self, Vec7};
use franka_sim::SimServer;
use nalgebra::{Matrix4, Vector3};

fn matrix(m: &[f64; 16]) -> Matrix4<f64> {
    Matrix4::from_column_slice(m)
}

/// The robot's end-effector frame on dqdmp's flange: `FK(q)⁻¹ · O_T_EE` from one state, under
/// dqdmp's MDH kinematics of the measured joints. On a real arm this is `F_T_EE`; whatever
/// it is, it is one rigid transform for every configuration if the joints are the ones the
/// pose comes from.
fn ee_on_flange(s: &RobotState) -> Udq {
    let fk = panda::fk_flange(&Vec7::from(s.q));
    let m = Udq::try_from_matrix(&matrix(&s.o_t_ee)).unwrap();
    fk.conj() * m
}

/// Translation [m] and rotation [rad] between two poses.
fn apart(a: &Udq, b: &Udq) -> (f64, f64) {
    let (dp, dr) = dqdmp_panda::checks::pose_difference(a, b);
    (dp.norm(), dr.norm())
}

/// A franka-sim server and the client connected to it, or `None` (skipped, said why).
fn connected() -> Option<(SimServer, Robot)> {
    let bin = franka_sim::available("fci_sim")?;
    let sim = SimServer::start(&bin);
    let robot = Robot::connect(sim.addr, ConnectOptions::default())
        .unwrap_or_else(|e| panic!("{e}\n{}", sim.log_tail()));
    Some((sim, robot))
}

#[test]
fn connects_reads_the_model_and_the_simulators_joints() {
    let Some((_sim, mut robot)) = connected() else {
        return;
    };
    assert_eq!(robot.server_version(), 10);
    let first = robot.read_state().unwrap();
    let urdf = robot.robot_model().unwrap();
    assert!(urdf.contains("<robot"), "not a URDF: {:.200}", urdf);
    model_matches_dqdmps_kinematics(&urdf);
    let mut ids = vec![first.message_id];
    let mut last = first.clone();
    for _ in 0..50 {
        last = robot.read_state().unwrap();
        ids.push(last.message_id);
    }
    assert!(ids.windows(2).all(|w| w[1] > w[0]), "ids {ids:?}");
    assert_eq!(last.robot_mode, RobotMode::Idle);
    assert!(last.errors.is_empty());
    let x = ee_on_flange(&last);
    println!(
        "franka-sim at rest: q = {:?}, O_T_EE on dqdmp's flange at t = {:?} m, {} states read, {} datagrams ignored",
        last.q,
        x.translation(),
        ids.len(),
        robot.ignored_datagrams()
    );
    // Rigid across the states read (the joints chatter by milliradians at rest).
    let (dp, dr) = apart(&x, &ee_on_flange(&first));
    assert!(dp < 1e-3 && dr < 1e-2, "{dp} m {dr} rad");
}

/// The robot's URDF: an FR3 whose chain is dqdmp's MDH kinematics to 1e-9 on random
/// configurations, with the FR3's published velocity limits and its ranges within the URDF's.
fn model_matches_dqdmps_kinematics(urdf: &str) {
    let m = dqdmp_franka::urdf::ArmModel::parse(urdf).unwrap();
    assert_eq!(m.kind, dqdmp_franka::urdf::ArmKind::Fr3, "{}", m.robot);
    let (lo, hi) = m.position_limits();
    let mut seed = 0x9e37_79b9_7f4a_7c15_u64;
    let mut uniform = || {
        // xorshift64*: reproducible configurations without a dependency.
        seed ^= seed >> 12;
        seed ^= seed << 25;
        seed ^= seed >> 27;
        (seed.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut worst: f64 = 0.0;
    for _ in 0..500 {
        let q: [f64; 7] = std::array::from_fn(|i| lo[i] + (hi[i] - lo[i]) * uniform());
        let u = m.fk_flange(&q).to_homogeneous();
        let d = panda::fk_flange(&Vec7::from(q)).to_matrix();
        worst = worst.max((u - d).abs().max());
    }
    let fr3 = panda::FR3_JOINT_LIMITS;
    let range_gap = (0..7)
        .map(|i| {
            (lo[i] - fr3.q_min[i])
                .abs()
                .max((hi[i] - fr3.q_max[i]).abs())
        })
        .fold(0.0, f64::max);
    println!(
        "robot model {:?} ({}): URDF chain vs MDH FK on 500 configurations: max |ΔT| = {worst:.1e}; \
         URDF ranges vs FR3 datasheet: max {range_gap:.4} rad",
        m.robot,
        m.kind.name()
    );
    assert!(worst < 1e-9, "{worst}");
    assert_eq!(m.velocity_limits(), fr3.dq_max);
    // The URDF's ranges are the datasheet's within a few hundredths (its own margins).
    assert!(range_gap < 0.05, "{range_gap}");
}

#[test]
fn a_version_the_robot_does_not_speak_is_refused_naming_both() {
    let Some(bin) = franka_sim::available("fci_sim") else {
        return;
    };
    let sim = SimServer::start(&bin);
    let timeout = std::time::Duration::from_secs(5);
    let e = dqdmp_franka::handshake(sim.addr, 9, timeout).unwrap_err();
    let text = e.to_string();
    println!("asking franka-sim for version 9: {text}");
    assert!(
        matches!(
            e,
            FciError::IncompatibleVersion {
                robot: 10,
                client: 9,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(
        text.contains("version 10") && text.contains("version 9"),
        "{text}"
    );
    // A version this client has no codec for is refused before a byte is sent.
    let e = Robot::connect(
        sim.addr,
        ConnectOptions {
            version: 9,
            ..ConnectOptions::default()
        },
    )
    .unwrap_err();
    assert!(
        matches!(e, FciError::UnsupportedVersion { version: 9, .. }),
        "{e:?}"
    );
    // And the server still serves the right version afterwards.
    assert_eq!(dqdmp_franka::handshake(sim.addr, 10, timeout).unwrap(), 10);
}

/// A rest-to-rest quintic blend over `n` ticks.
fn blend(k: u64, n: u64) -> f64 {
    let t = (k as f64 / n as f64).clamp(0.0, 1.0);
    t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
}

#[test]
fn a_cartesian_pose_motion_runs_at_the_robots_rate() {
    let Some((sim, mut robot)) = connected() else {
        return;
    };
    let start = robot.read_state().unwrap();
    let x0 = start.o_t_ee_d;
    let ee0 = ee_on_flange(&start);
    // 6 cm along base x and 3 cm down over 1.5 s, orientation held.
    let offset = Vector3::new(0.06, 0.0, -0.03);
    let n = 1500u64;
    let mut k = 0u64;
    let mut answered = 0u64;
    let mut first_id = None;
    let mut last_id = 0;
    let end = robot
        .control(&MoveRequest::new(MoveGenerator::CartesianPosition), |s| {
            first_id.get_or_insert(s.message_id);
            last_id = s.message_id;
            answered += 1;
            k = s.message_id - first_id.unwrap_or(s.message_id);
            let mut pose = x0;
            let b = blend(k, n);
            for i in 0..3 {
                pose[12 + i] += offset[i] * b;
            }
            MotionCommand {
                o_t_ee_c: pose,
                motion_generation_finished: k >= n,
                ..MotionCommand::default()
            }
        })
        .unwrap_or_else(|e| panic!("{e}\n{}", sim.log_tail()));
    // Where the robot stands once it has settled: the planned goal, to the physics' accuracy.
    let mut s = end.clone();
    for _ in 0..300 {
        s = robot.read_state().unwrap();
    }
    let goal = Vector3::new(x0[12], x0[13], x0[14]) + offset;
    let reached = Vector3::new(s.o_t_ee[12], s.o_t_ee[13], s.o_t_ee[14]);
    let err = (reached - goal).norm();
    let ticks = last_id - first_id.unwrap();
    println!(
        "Cartesian motion on franka-sim: {answered} states answered over {ticks} robot ticks ({} skipped by the client), \
         goal error {:.2} mm after settling, success rate {:.2}, mode {:?}",
        ticks + 1 - answered,
        err * 1e3,
        end.control_command_success_rate,
        s.robot_mode
    );
    // It ran to its last planned tick, every answered state in one motion, and got there.
    assert!(ticks >= n, "{ticks} ticks");
    assert!(answered <= ticks + 1);
    assert!(err < 5e-3, "{err} m from the goal");
    assert_eq!(s.robot_mode, RobotMode::Idle);
    assert!(
        s.errors.is_empty(),
        "{:?}",
        s.errors.names().collect::<Vec<_>>()
    );
    // The joints are the ones the pose comes from in the new configuration too.
    let (dp, dr) = apart(&ee0, &ee_on_flange(&s));
    assert!(dp < 1e-3 && dr < 1e-2, "{dp} m {dr} rad");
}

#[test]
fn a_command_jump_is_aborted_by_the_robot_with_its_error_name_and_recovered() {
    let Some((sim, mut robot)) = connected() else {
        return;
    };
    let x0 = robot.read_state().unwrap().o_t_ee_d;
    let mut k = 0u64;
    // 5 cm in one tick: 50 m/s, far over the Cartesian velocity limit.
    let e = robot
        .control(&MoveRequest::new(MoveGenerator::CartesianPosition), |_| {
            k += 1;
            let mut pose = x0;
            if k > 10 {
                pose[12] += 0.05;
            }
            MotionCommand {
                o_t_ee_c: pose,
                motion_generation_finished: k > 500,
                ..MotionCommand::default()
            }
        })
        .unwrap_err();
    println!("a 5 cm jump on franka-sim: {e}");
    let FciError::MotionAborted { status, errors } = &e else {
        panic!("{e:?}\n{}", sim.log_tail());
    };
    assert_eq!(*status, "reflex_aborted");
    assert!(
        errors
            .iter()
            .any(|n| n.starts_with("cartesian_motion_generator_")),
        "{errors:?}"
    );
    let s = robot.read_state().unwrap();
    assert_eq!(
        s.robot_mode,
        RobotMode::Reflex,
        "{:?}",
        s.errors.names().collect::<Vec<_>>()
    );
    robot.automatic_error_recovery().unwrap();
    let mut s = robot.read_state().unwrap();
    for _ in 0..200 {
        if s.robot_mode == RobotMode::Idle {
            break;
        }
        s = robot.read_state().unwrap();
    }
    assert_eq!(s.robot_mode, RobotMode::Idle);
    assert!(s.errors.is_empty());
}

/// A Cartesian hold at the current pose for `ticks` robot ticks; `at_tick` runs before each
/// answer (where a test stalls the sender or kills the robot).
fn hold_with_stall(
    robot: &mut Robot,
    ticks: u64,
    mut at_tick: impl FnMut(u64),
) -> Result<RobotState, FciError> {
    let x0 = robot.read_state()?.o_t_ee_d;
    let mut first = None;
    robot.control(&MoveRequest::new(MoveGenerator::CartesianPosition), |s| {
        let k = s.message_id - *first.get_or_insert(s.message_id);
        at_tick(k);
        MotionCommand {
            o_t_ee_c: x0,
            motion_generation_finished: k >= ticks,
            ..MotionCommand::default()
        }
    })
}

#[test]
fn a_stalled_sender_is_stopped_by_the_robots_communication_reflex() {
    let Some((sim, mut robot)) = connected() else {
        return;
    };
    let mut stalled = false;
    // 100 ms without an answer: five times the 20 lost cycles the robot tolerates.
    let e = hold_with_stall(&mut robot, 2000, |k| {
        if k >= 200 && !stalled {
            stalled = true;
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
    })
    .unwrap_err();
    println!("a 100 ms stall on franka-sim: {e}");
    let FciError::MotionAborted { errors, .. } = &e else {
        panic!("{e:?}\n{}", sim.log_tail());
    };
    assert!(
        errors.contains(&"communication_constraints_violation"),
        "{errors:?}"
    );
    assert_eq!(
        dqdmp_panda::FrankaError::from_name("communication_constraints_violation"),
        Some(dqdmp_panda::FrankaError::CommunicationConstraintsViolation)
    );
    robot.automatic_error_recovery().unwrap();
    // And the next motion runs.
    hold_with_stall(&mut robot, 200, |_| {}).unwrap_or_else(|e| panic!("{e}\n{}", sim.log_tail()));
}

#[test]
fn a_robot_that_disappears_is_a_clear_error_not_a_hang() {
    let Some(bin) = franka_sim::available("fci_sim") else {
        return;
    };
    let mut sim = SimServer::start(&bin);
    let mut robot = Robot::connect(
        sim.addr,
        ConnectOptions {
            udp_timeout: std::time::Duration::from_millis(300),
            ..ConnectOptions::default()
        },
    )
    .unwrap();
    let e = hold_with_stall(&mut robot, 5000, |k| {
        if k == 200 {
            sim.kill();
        }
    })
    .unwrap_err();
    println!("franka-sim killed mid-motion: {e}");
    assert!(
        matches!(
            e,
            FciError::Timeout { what: "state", .. } | FciError::Closed | FciError::Io { .. }
        ),
        "{e:?}"
    );
}
