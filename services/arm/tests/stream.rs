//! The jitter buffer in front of a simulated arm: a lossy stream is bridged so that the
//! arm's finite-difference rules see one command per tick.

use dqdmp_arm::stream::{CommandStream, StreamConfig, TickCommand};
use dqdmp_dq::nalgebra::Vector3;
use dqdmp_dq::{Twist, Udq};
use dqdmp_panda::panda::CONTROL_PERIOD;
use dqdmp_panda::{ArmConfig, ArmError, FrankaError, SimArm};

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

fn latched(arm: &SimArm) -> Option<FrankaError> {
    arm.error().map(|v| v.error)
}

/// Streams `poses` with every `lose`-th command lost, each command on its own tick. With
/// `buffer`, through the service's command buffer (which bridges a lost tick with its
/// constant-jerk model); without, straight into the arm with the next command's
/// interval spanning the gap. Returns the largest tracking error.
fn stream_lossy(
    arm: &mut SimArm,
    poses: &[Udq],
    lose: usize,
    buffer: bool,
) -> Result<f64, ArmError> {
    let mut buf = CommandStream::new(StreamConfig {
        delay_ticks: 0,
        ..StreamConfig::default()
    });
    let mut et = 0.0_f64;
    let mut gap = 0;
    for (k, p) in poses.iter().enumerate() {
        let lost = k % lose == lose - 1;
        if buffer {
            if !lost {
                buf.push(k as u64, *p, k as f64).expect("in order");
            }
            match buf.next(k as u64 + 1).expect("no communication error") {
                TickCommand::Execute { pose, .. } => arm.command_pose(&pose.to_array(), DT)?,
                other => panic!("{other:?}"),
            }
        } else if lost {
            gap += 1;
        } else {
            arm.command_pose(&p.to_array(), (gap + 1) as f64 * DT)?;
            gap = 0;
        }
        arm.step();
        if let Some(v) = arm.error() {
            return Err(ArmError::Violation(v.clone()));
        }
        et = et.max(arm.snapshot().tracking_error_translation);
    }
    Ok(et)
}

#[test]
fn lost_commands_in_an_accelerating_stream_are_bridged_not_mistaken_for_a_jerk() {
    let x0 = arm().pose();
    // The fast 0.3 m quintic (2.7 m/s², near the elbow's acceleration limit) with every
    // fifth command lost.
    let xi = Twist::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 0.3));
    let poses = screw_trajectory(&x0, &xi, 0.8);
    let mut a = arm();
    let et = stream_lossy(&mut a, &poses, 5, true).expect("a lossy smooth stream is accepted");
    assert!(et < 1e-4, "translation tracking {et} m");
    assert!(a.pose().dist_up_to_sign(poses.last().expect("poses")) < 1e-4);
    // Why the buffer extrapolates: differencing the next command over the 2 ms gap puts its
    // velocity half a period off, and the joint jerk of that reads over the elbow's limit.
    let mut naive = arm();
    assert!(stream_lossy(&mut naive, &poses, 5, false).is_err());
    assert_eq!(
        latched(&naive),
        Some(FrankaError::CartesianMotionGeneratorJointAccelerationDiscontinuity)
    );
    // The rules keep their strength: the too-fast version is still refused through the buffer.
    let mut b = arm();
    let fast = screw_trajectory(&x0, &xi, 0.55);
    assert!(stream_lossy(&mut b, &fast, 5, true).is_err());
    assert_eq!(
        latched(&b),
        Some(FrankaError::CartesianMotionGeneratorJointVelocityDiscontinuity)
    );
}
