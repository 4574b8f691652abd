//! Two limit checkers, one table: bracketed commands at 90 / 99 / 101 / 110 % of each of the
//! FR3's Cartesian limits, sent through dqdmp's FCI client directly to franka-sim (its
//! motion-limit checks on) and, the same command sequence, to dqdmp's simulated arm with the
//! FR3's limits, started at the robot's configuration. Prints both verdicts side by side
//! (`docs/BENCHMARKS.md` has the table).
//!
//! Run: `cargo test -p dqdmp --test fci_limits -- --nocapture`.

#![allow(clippy::unwrap_used)]

mod franka_sim;

use dqdmp_dq::Udq;
use dqdmp_franka::{
    ConnectOptions, FciError, MotionCommand, MoveGenerator, MoveRequest, Robot, RobotState,
};
use dqdmp_panda::panda::{self, FR3_CARTESIAN_LIMITS, FR3_JOINT_LIMITS, Vec7};
use dqdmp_panda::{ArmConfig, SimArm};
use nalgebra::{Matrix4, Unit, UnitQuaternion, Vector3};

const DT: f64 = 1e-3;

/// A rest-to-rest scalar profile given by its jerk per tick; returns the position per tick
/// (finite differences of it are exactly the velocities, accelerations and jerks built).
fn integrate(jerks: &[f64]) -> Vec<f64> {
    let (mut a, mut v, mut p) = (0.0, 0.0, 0.0);
    jerks
        .iter()
        .map(|j| {
            a += j * DT;
            v += a * DT;
            p += v * DT;
            p
        })
        .collect()
}

/// Jerks of a pulse to velocity `vel` with acceleration `acc` and jerk `jerk` ramps, held
/// `cruise` ticks, and back to rest.
fn velocity_pulse(vel: f64, acc: f64, jerk: f64, cruise: usize) -> Vec<f64> {
    let ramp = ((acc / (jerk * DT)).ceil() as usize).max(1);
    let hold = ((vel / (acc * DT)).round() as usize).saturating_sub(ramp);
    // Scale the acceleration so that the velocity reached is exactly `vel`.
    let a = vel / ((ramp + hold) as f64 * DT);
    let j = a / (ramp as f64 * DT);
    let mut out = Vec::new();
    let up = |out: &mut Vec<f64>, s: f64| {
        out.extend(std::iter::repeat_n(s * j, ramp));
        out.extend(std::iter::repeat_n(0.0, hold));
        out.extend(std::iter::repeat_n(-s * j, ramp));
    };
    up(&mut out, 1.0);
    out.extend(std::iter::repeat_n(0.0, cruise));
    up(&mut out, -1.0);
    out
}

/// Jerks of the shortest pulse that peaks at acceleration `acc` (ramped at `jerk`).
fn acceleration_pulse(acc: f64, jerk: f64) -> Vec<f64> {
    let ramp = ((acc / (jerk * DT)).ceil() as usize).max(1);
    let j = acc / (ramp as f64 * DT);
    let hold = 20;
    let mut out = Vec::new();
    for s in [1.0, -1.0] {
        out.extend(std::iter::repeat_n(s * j, ramp));
        out.extend(std::iter::repeat_n(0.0, hold));
        out.extend(std::iter::repeat_n(-s * j, ramp));
        out.extend(std::iter::repeat_n(-s * j, ramp));
        out.extend(std::iter::repeat_n(0.0, hold));
        out.extend(std::iter::repeat_n(s * j, ramp));
        if s > 0.0 {
            // Coast at the velocity reached before braking.
            out.extend(std::iter::repeat_n(0.0, 10));
        }
    }
    // As written the pulse accelerates and brakes twice; keep the first rest-to-rest half.
    out.truncate(4 * ramp + 2 * hold);
    out
}

/// Jerks of one jerk step `jerk` up and back: |j| = jerk on four ticks, at rest at the end.
fn jerk_pulse(jerk: f64) -> Vec<f64> {
    vec![jerk, -jerk, -jerk, jerk]
}

fn matrix(m: &[f64; 16]) -> Matrix4<f64> {
    Matrix4::from_column_slice(m)
}

fn column_major(x: &Udq) -> [f64; 16] {
    let mut out = [0.0; 16];
    out.copy_from_slice(x.to_matrix().as_slice());
    out
}

#[derive(Clone, Copy, Debug)]
enum Limit {
    VTrans,
    ATrans,
    JTrans,
    VRot,
    ARot,
    JRot,
}

impl Limit {
    const ALL: [Limit; 6] = [
        Self::VTrans,
        Self::ATrans,
        Self::JTrans,
        Self::VRot,
        Self::ARot,
        Self::JRot,
    ];

    fn name(self) -> &'static str {
        match self {
            Self::VTrans => "translational velocity",
            Self::ATrans => "translational acceleration",
            Self::JTrans => "translational jerk",
            Self::VRot => "rotational velocity",
            Self::ARot => "rotational acceleration",
            Self::JRot => "rotational jerk",
        }
    }

    fn value(self) -> f64 {
        let l = FR3_CARTESIAN_LIMITS;
        match self {
            Self::VTrans => l.v_trans,
            Self::ATrans => l.a_trans,
            Self::JTrans => l.j_trans,
            Self::VRot => l.v_rot,
            Self::ARot => l.a_rot,
            Self::JRot => l.j_rot,
        }
    }

    fn rotational(self) -> bool {
        matches!(self, Self::VRot | Self::ARot | Self::JRot)
    }

    /// The profile that reaches `fraction` of this limit and stays within half of the others.
    fn jerks(self, fraction: f64) -> Vec<f64> {
        let l = FR3_CARTESIAN_LIMITS;
        let x = fraction * self.value();
        match self {
            Self::VTrans => velocity_pulse(x, 0.5 * l.a_trans, 0.5 * l.j_trans, 20),
            Self::VRot => velocity_pulse(x, 0.5 * l.a_rot, 0.5 * l.j_rot, 20),
            Self::ATrans => acceleration_pulse(x, 0.5 * l.j_trans),
            Self::ARot => acceleration_pulse(x, 0.5 * l.j_rot),
            Self::JTrans | Self::JRot => jerk_pulse(x),
        }
    }
}

/// The poses of a profile from `x0`: along base x for translation, about the end effector's
/// own z axis (the seventh joint's) for rotation, `sign` choosing the direction.
fn poses(limit: Limit, fraction: f64, x0: &Udq, sign: f64) -> Vec<Udq> {
    let s = integrate(&limit.jerks(fraction));
    let r0 = x0.rotation();
    let p0 = x0.translation();
    let axis = Unit::new_normalize(r0 * Vector3::z());
    let rest = std::iter::repeat_n(*s.last().unwrap_or(&0.0), 20);
    std::iter::repeat_n(0.0, 5)
        .chain(s.iter().copied())
        .chain(rest)
        .map(|v| {
            if limit.rotational() {
                Udq::from_rt(
                    &(UnitQuaternion::from_axis_angle(&axis, sign * v) * r0),
                    &p0,
                )
            } else {
                Udq::from_rt(&r0, &(p0 + Vector3::x() * sign * v))
            }
        })
        .collect()
}

/// dqdmp's simulated arm with the FR3's limits, at the robot's configuration, with the
/// robot's end-effector frame: the first error the sequence raises, if any.
fn sim_verdict(q: [f64; 7], flange_t_ee: Udq, seq: &[Udq]) -> Option<&'static str> {
    let mut arm = SimArm::new(ArmConfig {
        joint_limits: FR3_JOINT_LIMITS,
        cartesian_limits: FR3_CARTESIAN_LIMITS,
        flange_t_ee,
        initial_q: q,
        ..ArmConfig::default()
    })
    .unwrap();
    for x in seq {
        if arm.command_pose(&x.to_array(), DT).is_err() {
            return arm.error().map(|v| v.error.name());
        }
        arm.step();
    }
    // Let the arm settle on the last command, as the robot does.
    for _ in 0..50 {
        if arm
            .command_pose(&seq[seq.len() - 1].to_array(), DT)
            .is_err()
        {
            return arm.error().map(|v| v.error.name());
        }
        arm.step();
    }
    None
}

fn settle(robot: &mut Robot) -> RobotState {
    let mut s = robot.read_state().unwrap();
    for _ in 0..300 {
        s = robot.read_state().unwrap();
    }
    s
}

#[test]
fn bracketed_cartesian_limits_on_franka_sim_and_on_dqdmps_arm() {
    let Some(bin) = franka_sim::available("fci_limits") else {
        return;
    };
    let sim = franka_sim::SimServer::start(&bin);
    let mut rows = Vec::new();
    let mut sign = 1.0;
    for limit in Limit::ALL {
        for fraction in [0.90, 0.99, 1.01, 1.10] {
            // Every case on a new connection: franka-sim starts each client from its initial
            // state, so no case inherits the pose or the flags of the one before.
            let mut robot = Robot::connect(sim.addr, ConnectOptions::default()).unwrap();
            let s = settle(&mut robot);
            // The robot's desired state at rest is where its next motion starts.
            let q = s.q_d;
            let x0 = Udq::try_from_matrix(&matrix(&s.o_t_ee_d)).unwrap();
            let ee = panda::fk_flange(&Vec7::from(q)).conj() * x0;
            let seq = poses(limit, fraction, &x0, sign);
            sign = -sign;
            let ours = sim_verdict(q, ee, &seq);
            // Indexed by the robot's clock: a state the client missed is a tick the robot
            // extrapolated, so the next command is the one of the robot's tick, not the next
            // in line (which would read as a jump back).
            let mut first = None;
            let r = robot.control(&MoveRequest::new(MoveGenerator::CartesianPosition), |st| {
                let k = (st.message_id - *first.get_or_insert(st.message_id)) as usize;
                let x = seq[k.min(seq.len() - 1)];
                MotionCommand {
                    o_t_ee_c: column_major(&x),
                    motion_generation_finished: k + 1 >= seq.len(),
                    ..MotionCommand::default()
                }
            });
            let theirs = match &r {
                Ok(_) => None,
                // franka-sim raises every flag a command breaks at once, in wire order.
                Err(FciError::MotionAborted { errors, .. }) => Some(errors.join(", ")),
                Err(e) => panic!("{e}\n{}", sim.log_tail()),
            };
            let theirs = theirs.unwrap_or_else(|| "accepted".to_owned());
            rows.push((
                limit,
                fraction,
                theirs,
                ours.unwrap_or("accepted").to_owned(),
            ));
        }
    }
    println!("| limit | value | % | franka-sim | dqdmp simulated arm | same |");
    println!("|---|---|---|---|---|---|");
    let mut same = 0;
    for (limit, fraction, theirs, ours) in &rows {
        // The same verdict: both accept, or franka-sim raises dqdmp's error among its flags.
        let agree = theirs.split(", ").any(|t| t == ours);
        same += usize::from(agree);
        println!(
            "| {} | {} | {:.0} | {theirs} | {ours} | {} |",
            limit.name(),
            limit.value(),
            fraction * 100.0,
            if agree { "yes" } else { "no" }
        );
    }
    println!("{same} of {} verdicts agree", rows.len());
    // dqdmp's own checker refuses every command over 110 % of a Cartesian limit, and a
    // communication fault never decided a case.
    for (limit, fraction, theirs, ours) in &rows {
        if *fraction > 1.05 {
            assert_ne!(ours, "accepted", "{} at {fraction}", limit.name());
        }
        assert_ne!(theirs, "communication_constraints_violation");
    }
}
