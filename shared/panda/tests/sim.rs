//! The simulated arm: IK tracking, every libfranka rule from a crafted command stream, the
//! watchdog stop, joint motions, two arms, and the rollout pre-flight check.

use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};
use dqdmp_dq::{Twist, Udq};
use dqdmp_panda::panda::{self, CONTROL_PERIOD, DOF, PANDA_JOINT_LIMITS, Q_READY, Vec7};
use dqdmp_panda::{
    ArmConfig, ArmError, ArmSide, ArmStatus, DualArm, DualArmConfig, FrankaError, RolloutChecker,
    RolloutOptions, SimArm, StopCause, check_cartesian_rollout,
};

const DT: f64 = CONTROL_PERIOD;

fn arm() -> SimArm {
    SimArm::new(ArmConfig::default()).expect("default config")
}

/// Minimum-jerk screw motion from `x0` by the body twist `xi` over `duration` seconds,
/// sampled at 1 kHz (first sample = x0, at rest).
fn screw_trajectory(x0: &Udq, xi: &Twist, duration: f64) -> Vec<Udq> {
    let n = (duration / DT).round() as usize;
    (0..=n)
        .map(|k| {
            let tau = k as f64 / n as f64;
            let s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
            *x0 * Udq::from_twist(&(*xi * s))
        })
        .collect()
}

/// Stream poses, stepping after each; returns the max tracking error (translation, rotation).
fn stream(arm: &mut SimArm, poses: &[Udq]) -> Result<(f64, f64), ArmError> {
    let (mut et, mut er) = (0.0_f64, 0.0_f64);
    for p in poses {
        arm.command_pose(&p.to_array(), DT)?;
        arm.step();
        if let Some(v) = arm.error() {
            return Err(ArmError::Violation(v.clone()));
        }
        let s = arm.snapshot();
        et = et.max(s.tracking_error_translation);
        er = er.max(s.tracking_error_rotation);
    }
    Ok((et, er))
}

fn latched(arm: &SimArm) -> Option<FrankaError> {
    arm.error().map(|v| v.error)
}

#[test]
fn ik_tracks_a_smooth_trajectory_with_sub_millimetre_error() {
    let mut a = arm();
    let x0 = a.pose();
    // 0.25 m and 0.6 rad screw in 1.5 s: peak 0.31 m/s, 0.75 rad/s.
    let xi = Twist::new(Vector3::new(0.3, -0.4, 0.3), Vector3::new(0.1, 0.15, -0.15));
    let poses = screw_trajectory(&x0, &xi, 1.5);
    let (et, er) = stream(&mut a, &poses).expect("a reachable smooth trajectory is accepted");
    assert!(et < 1e-4, "translation tracking {et} m");
    assert!(er < 1e-3, "rotation tracking {er} rad");
    // Hold the final pose: the error converges (first-order loop at K = 300/s).
    let goal = *poses.last().expect("non-empty");
    for _ in 0..50 {
        a.command_pose(&goal.to_array(), DT)
            .expect("holding is fine");
        a.step();
    }
    let s = a.snapshot();
    assert!(
        s.tracking_error_translation < 1e-7,
        "{}",
        s.tracking_error_translation
    );
    assert!(a.pose().dist_up_to_sign(&goal) < 1e-6);
    // The pose is the FK of the joints (independent of the IK's bookkeeping).
    let fk = panda::fk_ee(a.q(), &panda::hand_tcp());
    assert!(fk.dist_up_to_sign(&a.pose()) < 1e-15);
}

#[test]
fn ik_tracks_a_fast_trajectory() {
    let mut a = arm();
    let x0 = a.pose();
    // 0.3 m down (TCP z) in 0.8 s: peak 0.70 m/s, 2.7 m/s². Faster quintics of this size need
    // more than the elbow's 12.5 rad/s²: the arm refuses them, as the real one would.
    let xi = Twist::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 0.3));
    let poses = screw_trajectory(&x0, &xi, 0.8);
    let (et, _) = stream(&mut a, &poses).expect("within the Cartesian limits");
    assert!(et < 1e-4, "translation tracking {et} m");
    // Same size in 0.55 s: joint 4 would need more than its acceleration limit.
    let mut b = arm();
    let fast = screw_trajectory(&x0, &xi, 0.55);
    assert!(stream(&mut b, &fast).is_err());
    assert_eq!(
        latched(&b),
        Some(FrankaError::CartesianMotionGeneratorJointVelocityDiscontinuity)
    );
}

#[test]
fn the_first_command_is_judged_against_rest_like_any_other_tick() {
    let x0 = arm().pose();
    let off = |d: f64| Udq::from_translation(&Vector3::new(d, 0.0, 0.0)) * x0;
    // 50 µm in one tick from rest: v = 0.05 m/s, a = 50 m/s² > 13 m/s², as libfranka's motion
    // generator differences its first command against the pose at rest.
    let mut a = arm();
    let err = a
        .command_pose(&off(5e-5).to_array(), DT)
        .expect_err("refused");
    assert!(matches!(err, ArmError::Violation(_)), "{err:?}");
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianMotionGeneratorVelocityDiscontinuity)
    );
    assert!(
        a.error()
            .expect("latched")
            .detail
            .contains("‖a‖ = 50.0000 m/s²"),
        "{:?}",
        a.error()
    );
    // 10 µm: 10 m/s² passes, its jerk (10⁴ m/s³ > 6500) does not.
    let mut a = arm();
    a.command_pose(&off(1e-5).to_array(), DT)
        .expect_err("refused");
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianMotionGeneratorAccelerationDiscontinuity)
    );
    // Beyond the start tolerance (0.1 mm) it is a start-pose error, before any rate.
    let mut a = arm();
    a.command_pose(&off(2e-4).to_array(), DT)
        .expect_err("refused");
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianPositionMotionGeneratorStartPoseInvalid)
    );
    // The rest pose itself is accepted, and so is a stream that starts there.
    let mut a = arm();
    a.command_pose(&x0.to_array(), DT).expect("the rest pose");
    a.step();
    assert_eq!(a.status(), ArmStatus::CartesianStreaming);
    assert!(a.error().is_none());
    // The joint stream's first command likewise: 50 µrad on joint 1 in one tick is 50 rad/s².
    let mut a = arm();
    let mut q = Q_READY;
    q[0] += 5e-5;
    a.command_joints(&q, DT).expect_err("refused");
    assert_eq!(
        latched(&a),
        Some(FrankaError::JointMotionGeneratorVelocityDiscontinuity)
    );
    let mut a = arm();
    a.command_joints(&Q_READY, DT)
        .expect("the rest configuration");
}

#[test]
fn a_small_accepted_first_step_is_followed_by_its_feed_forward() {
    let mut a = arm();
    let x0 = a.pose();
    // A 0.3 µm step, then held: 0.3 m/s² and 600 m/s³ at most, inside every Cartesian limit,
    // and inside the joint limits once the first command is judged against rest (about
    // 1 rad/s² and 1900 rad/s³ on joint 2; a 1 µm step there needs 6300 rad/s³, over 3750).
    // The first command is differenced against rest, so its step is the feed-forward of
    // that tick: the arm is on the target after one tick, and the IK correction has nothing
    // left to decay: what stays is the rounding of the null-space motion, far below a
    // nanometre.
    let target = Udq::from_translation(&Vector3::new(3e-7, 0.0, 0.0)) * x0;
    let mut errs = Vec::new();
    for _ in 0..40 {
        a.command_pose(&target.to_array(), DT).expect("accepted");
        a.step();
        errs.push(a.snapshot().tracking_error_translation);
    }
    let worst = errs.iter().copied().fold(0.0, f64::max);
    assert!(worst < 1e-10, "tracking error up to {worst:e} m");
    let moved = (a.pose().translation() - x0.translation()).norm();
    assert!((moved - 3e-7).abs() < 1e-10, "moved {moved:e} m");
}

fn start_stream(a: &mut SimArm) -> Udq {
    let x0 = a.pose();
    a.command_pose(&x0.to_array(), DT)
        .expect("start at the current pose");
    a.step();
    x0
}

#[test]
fn invalid_frames_latch_invalid_frame() {
    for raw in [
        [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0], // r·d ≠ 0: not a rigid transform
    ] {
        let mut a = arm();
        let err = a.command_pose(&raw, DT).expect_err("refused");
        assert!(matches!(err, ArmError::Violation(_)));
        assert_eq!(
            latched(&a),
            Some(FrankaError::CartesianPositionMotionGeneratorInvalidFrame)
        );
    }
}

#[test]
fn first_command_away_from_the_pose_latches_start_pose_invalid() {
    let mut a = arm();
    let far = Udq::from_translation(&Vector3::new(0.01, 0.0, 0.0)) * a.pose();
    a.command_pose(&far.to_array(), DT).expect_err("refused");
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianPositionMotionGeneratorStartPoseInvalid)
    );
    // Both spellings name it.
    assert_eq!(
        FrankaError::from_name("cartesian_motion_generator_start_pose_invalid"),
        Some(FrankaError::CartesianPositionMotionGeneratorStartPoseInvalid)
    );
    // The robot's error flag of an invalid frame carries a suffix of its own.
    assert_eq!(
        FrankaError::from_name("cartesian_position_motion_generator_invalid_frame_flag"),
        Some(FrankaError::CartesianPositionMotionGeneratorInvalidFrame)
    );
}

/// After a start at rest, one command displaced by `(dp, dθ about z)`.
fn one_jump(dp: f64, dtheta: f64) -> SimArm {
    let mut a = arm();
    let x0 = start_stream(&mut a);
    let jump = Udq::from_rt(
        &UnitQuaternion::from_axis_angle(&Vector3::z_axis(), dtheta),
        &Vector3::new(dp, 0.0, 0.0),
    );
    // World-frame displacement about the TCP: T(p) R_z x0 with the rotation at the TCP.
    let p = x0.translation();
    let x1 = Udq::from_translation(&(p + Vector3::new(dp, 0.0, 0.0)))
        * Udq::from_rotation(&jump.rotation())
        * Udq::from_translation(&(-p))
        * x0;
    let _ = a.command_pose(&x1.to_array(), DT);
    a
}

#[test]
fn finite_difference_rules_latch_their_errors() {
    // 2 mm in 1 ms = 2 m/s > 1.7 m/s.
    let a = one_jump(2e-3, 0.0);
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianMotionGeneratorVelocityLimitsViolation)
    );
    // 3 mrad in 1 ms = 3 rad/s > 2.5 rad/s.
    let a = one_jump(0.0, 3e-3);
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianMotionGeneratorVelocityLimitsViolation)
    );
    // 0.1 mm from rest: 0.1 m/s, fine, but 100 m/s² > 13 m/s².
    let a = one_jump(1e-4, 0.0);
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianMotionGeneratorVelocityDiscontinuity)
    );
    // 0.1 mrad: 0.1 rad/s but 100 rad/s² > 25 rad/s².
    let a = one_jump(0.0, 1e-4);
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianMotionGeneratorVelocityDiscontinuity)
    );
    // 10 µm: 0.01 m/s, 10 m/s² (< 13) but a jerk of 10⁴ m/s³ > 6500.
    let a = one_jump(1e-5, 0.0);
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianMotionGeneratorAccelerationDiscontinuity)
    );
    // 20 µrad: 20 rad/s² (< 25) but 2·10⁴ rad/s³ > 12500.
    let a = one_jump(0.0, 2e-5);
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianMotionGeneratorAccelerationDiscontinuity)
    );
    // Just under every limit passes: 5 µm → 5 m/s², 5000 m/s³.
    let a = one_jump(5e-6, 0.0);
    assert_eq!(latched(&a), None);
}

#[test]
fn a_ramp_past_the_speed_limit_latches_the_velocity_violation() {
    // A jerk-limited ramp of the speed (5000 m/s³, 10 m/s²) that does not stop at 1.7 m/s: the
    // acceleration and jerk stay legal, the velocity does not. The arm's joints are given room
    // (a custom config with lenient joint limits) so that the Cartesian rule fires first.
    let mut cfg = ArmConfig::default();
    cfg.joint_limits.dq_max = [100.0; DOF];
    cfg.joint_limits.ddq_max = [1e4; DOF];
    cfg.joint_limits.dddq_max = [1e7; DOF];
    let mut a = SimArm::new(cfg).expect("config");
    let x0 = start_stream(&mut a);
    let (mut p, mut v, mut acc) = (0.0_f64, 0.0_f64, 0.0_f64);
    let mut hit = None;
    for k in 0..400 {
        acc = (acc + 5000.0 * DT).min(10.0);
        v += acc * DT;
        p += v * DT;
        let x = Udq::from_translation(&Vector3::new(0.0, 0.0, -p)) * x0;
        if a.command_pose(&x.to_array(), DT).is_err() {
            hit = Some((k, v));
            break;
        }
        a.step();
    }
    let (_, v_at) = hit.expect("the ramp is refused");
    assert!(v_at > 1.7 && v_at < 1.72, "refused at {v_at} m/s");
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianMotionGeneratorVelocityLimitsViolation)
    );
}

#[test]
fn errors_latch_until_reset_and_the_arm_stops_smoothly() {
    let mut a = one_jump(2e-3, 0.0);
    let e = latched(&a).expect("latched");
    // Still latched: refused with the same error, for any kind of motion.
    let x = a.pose();
    assert!(matches!(a.command_pose(&x.to_array(), DT), Err(ArmError::Latched(v)) if v.error == e));
    assert!(matches!(
        a.move_to_joints(&Q_READY, None),
        Err(ArmError::Latched(_))
    ));
    for _ in 0..100 {
        a.step();
    }
    assert_eq!(a.status(), ArmStatus::Idle);
    assert_eq!(latched(&a), Some(e));
    assert_eq!(a.snapshot().last_stop, Some(StopCause::Error));
    assert_eq!(a.reset_error().map(|v| v.error), Some(e));
    // After the reset a new motion starts from the current pose.
    let x = a.pose();
    a.command_pose(&x.to_array(), DT)
        .expect("new start accepted");
    a.step();
    assert_eq!(a.status(), ArmStatus::CartesianStreaming);
}

#[test]
fn cartesian_command_needing_too_fast_joints_latches_joint_velocity_violation() {
    let mut cfg = ArmConfig::default();
    cfg.joint_limits.dq_max = [0.3; DOF];
    let mut a = SimArm::new(cfg).expect("config");
    let x0 = a.pose();
    // 0.3 m in 0.6 s (peak 0.94 m/s): legal in Cartesian space, too fast for 0.3 rad/s joints.
    let poses = screw_trajectory(
        &x0,
        &Twist::new(Vector3::zeros(), Vector3::new(0.0, 0.3, 0.0)),
        0.6,
    );
    let r = stream(&mut a, &poses);
    assert!(r.is_err());
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianMotionGeneratorJointVelocityLimitsViolation)
    );
}

#[test]
fn cartesian_command_needing_too_much_joint_acceleration_latches_joint_velocity_discontinuity() {
    let mut cfg = ArmConfig::default();
    cfg.joint_limits.ddq_max = [1.0; DOF];
    let mut a = SimArm::new(cfg).expect("config");
    let x0 = a.pose();
    // Peak 5.8 m/s² of Cartesian acceleration: ≫ 1 rad/s² at the joints.
    let poses = screw_trajectory(
        &x0,
        &Twist::new(Vector3::zeros(), Vector3::new(0.0, 0.0, -0.1)),
        0.25,
    );
    assert!(stream(&mut a, &poses).is_err());
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianMotionGeneratorJointVelocityDiscontinuity)
    );
}

#[test]
fn cartesian_command_needing_too_much_joint_jerk_latches_joint_acceleration_discontinuity() {
    let mut cfg = ArmConfig::default();
    cfg.joint_limits.dddq_max = [5.0; DOF];
    let mut a = SimArm::new(cfg).expect("config");
    let x0 = a.pose();
    // Peak jerk 60·0.1/0.5³ = 48 m/s³ at the start: ≫ 5 rad/s³ at the joints.
    let poses = screw_trajectory(
        &x0,
        &Twist::new(Vector3::zeros(), Vector3::new(0.0, 0.0, -0.1)),
        0.5,
    );
    assert!(stream(&mut a, &poses).is_err());
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianMotionGeneratorJointAccelerationDiscontinuity)
    );
}

#[test]
fn every_error_name_round_trips() {
    for e in FrankaError::ALL {
        assert_eq!(FrankaError::from_name(e.name()), Some(e));
        let json = serde_json::to_string(&e).expect("serialises");
        assert_eq!(json, format!("\"{}\"", e.name()));
    }
}

#[test]
fn cartesian_command_driving_a_joint_out_of_range_latches_joint_position_violation() {
    let mut a = arm();
    // Joint 1 close to its upper limit (2.8973).
    let mut q = Q_READY;
    q[0] = 2.80;
    let d = a.move_to_joints(&q, Some(1.0)).expect("goal inside limits");
    for _ in 0..((d / DT) as usize + 2) {
        a.step();
    }
    assert_eq!(a.status(), ArmStatus::Idle);
    // Rotate the hand about the base z axis (joint 1's axis) by 0.3 rad: joint 1 must pass
    // its limit.
    let x0 = a.pose();
    let n = 600;
    let mut refused = false;
    for k in 0..=n {
        let tau = k as f64 / n as f64;
        let s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
        let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3 * s);
        let x = Udq::from_rotation(&r) * x0;
        if a.command_pose(&x.to_array(), DT).is_err() {
            refused = true;
            break;
        }
        a.step();
        if a.error().is_some() {
            refused = true;
            break;
        }
        assert!(a.q()[0] <= PANDA_JOINT_LIMITS.q_max[0]);
    }
    assert!(refused);
    assert_eq!(
        latched(&a),
        Some(FrankaError::CartesianMotionGeneratorJointPositionLimitsViolation)
    );
    for _ in 0..500 {
        a.step();
        assert!(a.q()[0] <= PANDA_JOINT_LIMITS.q_max[0]);
    }
    assert_eq!(a.status(), ArmStatus::Idle);
}

#[test]
fn joint_stream_rules_latch_their_errors() {
    let ready = Vec7::from(Q_READY);
    let run = |second: Vec7| -> Option<FrankaError> {
        let mut a = arm();
        a.command_joints(&Q_READY, DT)
            .expect("start at the current configuration");
        a.step();
        let _ = a.command_joints(&second.into(), DT);
        latched(&a)
    };
    let mut q = ready;
    q[0] += 3e-3; // 3 rad/s > 2.175
    assert_eq!(
        run(q),
        Some(FrankaError::JointMotionGeneratorVelocityLimitsViolation)
    );
    let mut q = ready;
    q[0] += 1e-4; // 0.1 rad/s, 100 rad/s² > 15
    assert_eq!(
        run(q),
        Some(FrankaError::JointMotionGeneratorVelocityDiscontinuity)
    );
    let mut q = ready;
    q[0] += 1e-5; // 10 rad/s² < 15, 10⁴ rad/s³ > 7500
    assert_eq!(
        run(q),
        Some(FrankaError::JointMotionGeneratorAccelerationDiscontinuity)
    );
    let mut q = ready;
    q[0] += 5e-6; // 5 rad/s², 5000 rad/s³: legal
    assert_eq!(run(q), None);
    let mut q = ready;
    q[3] = 0.0; // q4 must be ≤ −0.0698
    assert_eq!(
        run(q),
        Some(FrankaError::JointMotionGeneratorPositionLimitsViolation)
    );
    let mut q = ready;
    q[2] = f64::NAN;
    assert_eq!(
        run(q),
        Some(FrankaError::JointMotionGeneratorPositionLimitsViolation)
    );
    // Start away from the current configuration.
    let mut a = arm();
    let mut q = Q_READY;
    q[5] += 0.05;
    a.command_joints(&q, DT).expect_err("refused");
    assert_eq!(
        latched(&a),
        Some(FrankaError::JointPositionMotionGeneratorStartPoseInvalid)
    );
}

/// Finite differences of a joint trajectory: max |v|, |a|, |j| ratio to the limits.
fn rate_ratios(qs: &[Vec7]) -> (f64, f64, f64) {
    let l = PANDA_JOINT_LIMITS;
    let v: Vec<Vec7> = qs.windows(2).map(|w| (w[1] - w[0]) / DT).collect();
    let a: Vec<Vec7> = v.windows(2).map(|w| (w[1] - w[0]) / DT).collect();
    let j: Vec<Vec7> = a.windows(2).map(|w| (w[1] - w[0]) / DT).collect();
    let ratio = |xs: &[Vec7], lim: &[f64; DOF]| {
        xs.iter()
            .flat_map(|x| (0..DOF).map(move |i| x[i].abs() / lim[i]))
            .fold(0.0_f64, f64::max)
    };
    (
        ratio(&v, &l.dq_max),
        ratio(&a, &l.ddq_max),
        ratio(&j, &l.dddq_max),
    )
}

#[test]
fn watchdog_stops_a_silent_stream_smoothly_and_holds() {
    let mut a = arm();
    let x0 = a.pose();
    // Accelerate smoothly to ~0.4 m/s along y, then go silent mid-motion.
    let poses = screw_trajectory(
        &x0,
        &Twist::new(Vector3::zeros(), Vector3::new(0.0, 0.4, 0.0)),
        1.8,
    );
    let mut qs = vec![*a.q()];
    for p in &poses[..900] {
        a.command_pose(&p.to_array(), DT).expect("accepted");
        a.step();
        qs.push(*a.q());
    }
    let moving = (qs[900] - qs[899]).norm() / DT;
    assert!(moving > 0.3, "joints moving at {moving} rad/s");
    let mut stopped_at = None;
    for k in 0..600 {
        a.step();
        qs.push(*a.q());
        if k == 15 {
            // Still bridging the gap before the 20 ms timeout.
            assert_eq!(a.status(), ArmStatus::CartesianStreaming);
        }
        if stopped_at.is_none() && a.status() == ArmStatus::Idle {
            stopped_at = Some(k);
        }
    }
    let k = stopped_at.expect("the arm came to rest");
    assert!(k > 20 && k < 400, "rest after {k} ms");
    assert_eq!(a.error(), None);
    assert_eq!(a.snapshot().last_stop, Some(StopCause::Watchdog));
    // Never a jump: the whole joint trajectory, stop included, is within every joint limit.
    let (rv, ra, rj) = rate_ratios(&qs);
    assert!(rv <= 1.0 && ra <= 1.0 && rj <= 1.0, "v {rv} a {ra} j {rj}");
    // Holds: the last 100 ticks did not move.
    let n = qs.len();
    assert!((qs[n - 1] - qs[n - 100]).amax() == 0.0);
    // The Cartesian motion of the stop stays inside the Cartesian velocity limit too.
    let tcp: Vec<Vector3<f64>> = qs
        .iter()
        .map(|q| panda::fk_ee(q, &panda::hand_tcp()).translation())
        .collect();
    let vmax = tcp
        .windows(2)
        .map(|w| (w[1] - w[0]).norm() / DT)
        .fold(0.0, f64::max);
    assert!(vmax < 1.7);
}

#[test]
fn joint_motion_reaches_the_goal_within_limits() {
    let mut a = arm();
    let goal = [0.5, -0.3, -0.4, -2.0, 0.3, 1.9, 0.2];
    let d = a.move_to_joints(&goal, Some(0.5)).expect("valid goal");
    assert!(d > 0.5 && d < 5.0, "duration {d}");
    let mut qs = vec![*a.q()];
    for _ in 0..((d / DT).round() as usize) {
        a.step();
        qs.push(*a.q());
    }
    assert_eq!(a.status(), ArmStatus::Idle);
    assert_eq!(*a.q(), Vec7::from(goal));
    let (rv, ra, rj) = rate_ratios(&qs);
    // At half the limits, with the duration set by the binding limit.
    assert!(
        rv <= 0.5 + 1e-6 && ra <= 0.5 + 1e-3 && rj <= 0.5 + 1e-2,
        "v {rv} a {ra} j {rj}"
    );
    assert!(
        rv.max(ra).max(rj) > 0.45,
        "the binding limit is used: v {rv} a {ra} j {rj}"
    );
    // Invalid goals are refused without latching anything.
    let mut bad = goal;
    bad[3] = 0.5;
    assert!(matches!(
        a.move_to_joints(&bad, None),
        Err(ArmError::InvalidRequest(_))
    ));
    assert!(matches!(
        a.move_to_joints(&goal, Some(1.5)),
        Err(ArmError::InvalidRequest(_))
    ));
    assert_eq!(a.error(), None);
}

#[test]
fn two_arms_step_together_in_their_base_frames() {
    let cfg = DualArmConfig::default();
    let mut bench = DualArm::simulated(&cfg).expect("default");
    let tcp_ready = Vector3::new(0.3069, 0.0, 0.4869);
    let right0 = bench.pose_world(ArmSide::Right);
    let left0 = bench.pose_world(ArmSide::Left);
    assert!((right0.translation() - (Vector3::new(0.0, -0.5, 1.0) + tcp_ready)).amax() < 6e-5);
    assert!((left0.translation() - (Vector3::new(0.0, 0.5, 1.0) + tcp_ready)).amax() < 6e-5);
    // Mirrored world-frame motions: both arms move towards each other by 0.1 m.
    let r = screw_trajectory(
        &Udq::identity(),
        &Twist::new(Vector3::zeros(), Vector3::new(0.0, 0.1, 0.0)),
        0.8,
    );
    for d in &r {
        let dy = d.translation();
        let right = Udq::from_translation(&dy) * right0;
        let left = Udq::from_translation(&(-dy)) * left0;
        bench
            .command_pose_world(ArmSide::Right, &right.to_array(), DT)
            .expect("right");
        bench
            .command_pose_world(ArmSide::Left, &left.to_array(), DT)
            .expect("left");
        bench.step();
    }
    assert_eq!(
        bench.arm(ArmSide::Right).tick(),
        bench.arm(ArmSide::Left).tick()
    );
    let right1 = bench.pose_world(ArmSide::Right).translation();
    let left1 = bench.pose_world(ArmSide::Left).translation();
    assert!((right1 - right0.translation() - Vector3::new(0.0, 0.1, 0.0)).norm() < 1e-4);
    assert!((left1 - left0.translation() + Vector3::new(0.0, 0.1, 0.0)).norm() < 1e-4);
    // Each arm moved only by its own command: the left went −y in its base frame.
    let ql = panda::fk_ee(bench.arm(ArmSide::Left).q(), &panda::hand_tcp());
    assert!((ql.translation() - Vector3::new(0.3069, -0.1, 0.4869)).amax() < 1e-3);
}

#[test]
fn rollout_check_agrees_with_the_arm() {
    let cfg = ArmConfig::default();
    let base = Udq::from_translation(&Vector3::new(0.0, -0.5, 1.0));
    let x0 = base * panda::fk_ee(&Vec7::from(Q_READY), &cfg.flange_t_ee);
    let good = screw_trajectory(
        &x0,
        &Twist::new(Vector3::new(0.0, 0.0, 0.5), Vector3::new(0.1, 0.0, 0.0)),
        1.0,
    );
    let r = check_cartesian_rollout(&cfg, &Q_READY, &base, &good, RolloutOptions::default())
        .expect("valid");
    assert!(r.ok(), "{:?}", r.first_violation);
    assert!(r.max_tracking_error < 1e-4);
    // Too fast: the same screw in 0.1 s needs 1.9 m/s... and 9.4 rad/s.
    let fast = screw_trajectory(
        &x0,
        &Twist::new(Vector3::new(0.0, 0.0, 0.5), Vector3::new(0.1, 0.0, 0.0)),
        0.1,
    );
    let r = check_cartesian_rollout(&cfg, &Q_READY, &base, &fast, RolloutOptions::default())
        .expect("valid");
    let (k, v) = r.first_violation.expect("refused");
    // The quintic's acceleration is reached before its velocity peak.
    assert_eq!(
        v.error,
        FrankaError::CartesianMotionGeneratorVelocityDiscontinuity
    );
    assert!(k > 0 && k < 50, "at sample {k}");
    // Stopping abruptly (the trajectory cut mid-motion, final pose held) is refused.
    let cut = &good[..500];
    let r = check_cartesian_rollout(&cfg, &Q_READY, &base, cut, RolloutOptions::default())
        .expect("valid");
    let (k, v) = r.first_violation.expect("refused");
    assert_eq!(k, 500);
    assert_eq!(
        v.error,
        FrankaError::CartesianMotionGeneratorVelocityDiscontinuity
    );
    // The arm latches the same error at the same sample.
    let mut a = SimArm::new(cfg.clone()).expect("config");
    let mut at = None;
    for (i, p) in fast.iter().enumerate() {
        let pb = base.conj() * *p;
        if a.command_pose(&pb.to_array(), DT).is_err() {
            at = Some(i);
            break;
        }
        a.step();
    }
    let (kf, _) = check_cartesian_rollout(&cfg, &Q_READY, &base, &fast, RolloutOptions::default())
        .expect("valid")
        .first_violation
        .expect("refused");
    assert_eq!(at, Some(kf));
    assert!(
        check_cartesian_rollout(&cfg, &Q_READY, &base, &[], RolloutOptions::default()).is_err()
    );
}

/// The sample-by-sample check (a stream computed while it runs) refuses exactly what the
/// whole-rollout check refuses, at the same sample with the same error: a stream within the
/// limits, one too fast for the Cartesian limits, and one within them that turns the wrist
/// past joint 7's range (found only through the IK).
#[test]
fn the_check_sample_by_sample_is_the_rollout_check() {
    let cfg = ArmConfig::default();
    let base = Udq::from_translation(&Vector3::new(0.0, -0.5, 1.0));
    let x0 = base * panda::fk_ee(&Vec7::from(Q_READY), &cfg.flange_t_ee);
    let screw =
        |w: Vector3<f64>, v: Vector3<f64>, t: f64| screw_trajectory(&x0, &Twist::new(w, v), t);
    let cases = [
        (
            "within",
            screw(
                Vector3::new(0.0, 0.0, 0.5),
                Vector3::new(0.1, 0.0, 0.0),
                1.0,
            ),
        ),
        (
            "fast",
            screw(
                Vector3::new(0.0, 0.0, 0.5),
                Vector3::new(0.1, 0.0, 0.0),
                0.1,
            ),
        ),
        (
            "wrist +3 rad",
            screw(Vector3::new(0.0, 0.0, 3.0), Vector3::zeros(), 3.0),
        ),
        (
            "wrist -3 rad",
            screw(Vector3::new(0.0, 0.0, -3.0), Vector3::zeros(), 3.0),
        ),
    ];
    let mut refused = Vec::new();
    for (name, poses) in &cases {
        let opts = RolloutOptions {
            hold_final_samples: 0,
        };
        let whole = check_cartesian_rollout(&cfg, &Q_READY, &base, poses, opts)
            .expect("valid")
            .first_violation;
        let mut c = RolloutChecker::new(&cfg, &Q_READY, &base).expect("config");
        let each = poses
            .iter()
            .enumerate()
            .find_map(|(k, p)| c.check(p).err().map(|v| (k, v)));
        println!("{name}: whole {whole:?}, sample by sample {each:?}");
        assert_eq!(each, whole, "{name}");
        refused.push(each.map(|(_, v)| v.error));
    }
    assert_eq!(refused[0], None);
    assert_eq!(
        refused[1],
        Some(FrankaError::CartesianMotionGeneratorVelocityDiscontinuity)
    );
    // One way the wrist leaves joint 7's range (q7 = π/4 at the ready pose), the other not.
    let wrist: Vec<_> = refused[2..].iter().flatten().collect();
    assert_eq!(wrist.len(), 1, "{refused:?}");
    assert!(
        format!("{:?}", wrist[0]).contains("Joint"),
        "a joint-level refusal: {refused:?}"
    );
}
