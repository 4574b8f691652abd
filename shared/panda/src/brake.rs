//! A stop that keeps the path: the commanded poses slow down *along* the planned path under
//! one time scaling, so arms that brake together stay where the plan puts them relative to
//! each other (a path-maintaining stop, IEC 60204-1 stop category 1), instead of each joint
//! decelerating on its own profile and the TCP leaving the path.
//!
//! The path is a sampled stream at 1 kHz (sample `k` is command sequence `k`). From sequence
//! `from` on, sequence `k` no longer executes sample `k` but the path at position `σ(k)`:
//!
//! `σ̇(t) = 1 − (3u² − 2u³)`, `u = t / T`, `t = k − from` (ticks), so
//! `σ(k) = from + T (u − u³ + u⁴/2)`: the rate falls from 1 to 0 with zero acceleration at
//! both ends (`σ̈ = −6u(1 − u) / T`, at most `1.5 / T`; `|σ⃛| ≤ 6 / T²`), and the stop covers
//! `T / 2` samples of path. Every arm that uses the same `(from, T)` is at the same path
//! position on every sequence, so in command space the relative pose of two arms is the
//! plan's exactly; what remains is each arm's tracking.
//!
//! The duration ([`brake_ticks`]) is the shortest `T` whose braked commands pass the arm's
//! own Cartesian rules at `fraction` of the limits (the same finite differences as
//! [`crate::checks::CartesianChecker`], seeded with the path's motion before `from`), and
//! whose added joint acceleration and jerk (the measured joint speeds times `1.5 / T` and
//! `6 / T²`) stay within `fraction` of the joint limits: the rest of the limits is left for
//! the plan's own acceleration, which the braked motion also carries (scaled by `σ̇² ≤ 1`).
//!
//! It is not a planner: the path must exist up to `from + T / 2` (the caller's plan, or the
//! commands an arm buffered).

use crate::checks::pose_difference;
use crate::panda::{CONTROL_PERIOD, CartesianLimits, DOF, JointLimits};
use dqdmp_dq::Udq;
use nalgebra::Vector3;

/// Shortest stop, ticks: a path that barely moves still ends its stream on a whole profile.
pub const MIN_BRAKE_TICKS: u64 = 20;

/// Longest stop, ticks (2 s): a path that cannot be stopped within its limits faster than
/// this is stopped in this time anyway (the arm's own rules then decide).
pub const MAX_BRAKE_TICKS: u64 = 2000;

/// One common time scaling of a path-keeping stop: from sequence `from` on, the rate along
/// the path ramps from 1 to 0 over `ticks` (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PathBrake {
    /// First sequence that executes a braked command.
    pub from: u64,
    /// Duration of the ramp, ticks (≥ 1).
    pub ticks: u64,
}

impl PathBrake {
    /// A stop from `from` over `ticks` (at least one tick).
    pub fn new(from: u64, ticks: u64) -> Self {
        Self {
            from,
            ticks: ticks.max(1),
        }
    }

    /// Path position (in samples) that sequence `seq` executes.
    pub fn position(&self, seq: u64) -> f64 {
        let t = self.ticks as f64;
        if seq <= self.from {
            return seq as f64;
        }
        let u = ((seq - self.from) as f64 / t).min(1.0);
        self.from as f64 + t * (u - u.powi(3) + 0.5 * u.powi(4))
    }

    /// Rate along the path at sequence `seq` (1 before the stop, 0 at rest).
    pub fn rate(&self, seq: u64) -> f64 {
        if seq <= self.from {
            return 1.0;
        }
        let u = ((seq - self.from) as f64 / self.ticks as f64).min(1.0);
        1.0 - u * u * (3.0 - 2.0 * u)
    }

    /// The first sequence at rest: from here on every command is the path's end position.
    pub fn rest_sequence(&self) -> u64 {
        self.from + self.ticks
    }

    /// Where the stop ends on the path, samples.
    pub fn end_position(&self) -> f64 {
        self.from as f64 + 0.5 * self.ticks as f64
    }

    /// The last path sample the stop reads (the one after its end position).
    pub fn last_sample(&self) -> u64 {
        self.end_position().ceil() as u64
    }
}

/// The pose at path position `s` of a sampled path: the screw interpolation between the
/// samples around it. `None` when a needed sample is missing.
pub fn pose_at(path: impl Fn(u64) -> Option<Udq>, s: f64) -> Option<Udq> {
    let s = s.max(0.0);
    let i = s.floor() as u64;
    let u = s - i as f64;
    let a = path(i)?;
    if u <= 1e-12 {
        return Some(a);
    }
    Some(a.sclerp(&path(i + 1)?, u))
}

/// Why [`brake_ticks`] could not find a stop.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum BrakeError {
    /// A sample the stop needs is not on the path.
    #[error("the path has no sample {0} (a stop from {1} needs it)")]
    MissingSample(u64, u64),
}

/// Finite-difference state over a command sequence: the Cartesian checker's, without a start
/// pose (the sequence is a continuation of a running stream).
#[derive(Clone, Copy, Debug)]
struct Rates {
    last: Udq,
    v: Vector3<f64>,
    w: Vector3<f64>,
    a: Vector3<f64>,
    alpha: Vector3<f64>,
}

impl Rates {
    /// Differences the next command; returns `(‖v‖, ‖ω‖, ‖a‖, ‖α‖, ‖j‖, ‖j_r‖)`.
    fn push(&mut self, cmd: &Udq) -> [f64; 6] {
        let dt = CONTROL_PERIOD;
        let (dp, dr) = pose_difference(&self.last, cmd);
        let (v, w) = (dp / dt, dr / dt);
        let (a, alpha) = ((v - self.v) / dt, (w - self.w) / dt);
        let (j, jr) = ((a - self.a) / dt, (alpha - self.alpha) / dt);
        *self = Self {
            last: *cmd,
            v,
            w,
            a,
            alpha,
        };
        [
            v.norm(),
            w.norm(),
            a.norm(),
            alpha.norm(),
            j.norm(),
            jr.norm(),
        ]
    }
}

/// The largest `(v, ω, a, α, j, j_r)` of the braked commands of `path` for `brake`, seeded
/// with the path's motion over the three samples before `from`.
pub fn braked_peaks(
    path: &impl Fn(u64) -> Option<Udq>,
    brake: &PathBrake,
) -> Result<[f64; 6], BrakeError> {
    let from = brake.from;
    let sample = |k: u64| path(k).ok_or(BrakeError::MissingSample(k, from));
    // Seed: the motion the arm is in when the stop begins (what the arm's checker holds).
    let k0 = from.saturating_sub(3);
    let mut r = Rates {
        last: sample(k0)?,
        v: Vector3::zeros(),
        w: Vector3::zeros(),
        a: Vector3::zeros(),
        alpha: Vector3::zeros(),
    };
    for k in k0 + 1..from {
        r.push(&sample(k)?);
    }
    let mut peaks = [0.0_f64; 6];
    // One past rest, so the last deceleration to zero is differenced too.
    for k in from..=brake.rest_sequence() + 1 {
        let pose = pose_at(path, brake.position(k)).ok_or(BrakeError::MissingSample(
            brake.position(k).ceil() as u64,
            from,
        ))?;
        let p = r.push(&pose);
        // The first few are the plan's own motion, differenced from the seed: counted too.
        for (m, x) in peaks.iter_mut().zip(p) {
            *m = m.max(x);
        }
    }
    Ok(peaks)
}

/// The stop's duration from sequence `from` (see the module docs): the shortest number of
/// ticks, at least [`MIN_BRAKE_TICKS`] and at most [`MAX_BRAKE_TICKS`], whose braked commands
/// stay within `fraction` of `cart` and whose added joint acceleration and jerk, for the joint
/// speeds `dq` (measured when the stop begins), stay within `fraction` of `joint`. Every path
/// in `paths` gets the same stop (the longest any of them needs), so arms that hold one
/// object brake together; `dq` has one entry per path.
pub fn brake_ticks(
    paths: &[&dyn Fn(u64) -> Option<Udq>],
    dq: &[[f64; DOF]],
    from: u64,
    cart: &CartesianLimits,
    joint: &JointLimits,
    fraction: f64,
) -> Result<u64, BrakeError> {
    let f = fraction.clamp(0.05, 1.0);
    let mut t = MIN_BRAKE_TICKS as f64 * CONTROL_PERIOD;
    for q in dq {
        for ((v, a_max), j_max) in q.iter().zip(&joint.ddq_max).zip(&joint.dddq_max) {
            let v = v.abs();
            t = t
                .max(1.5 * v / (f * a_max))
                .max((6.0 * v / (f * j_max)).sqrt());
        }
    }
    let mut ticks = ((t / CONTROL_PERIOD).ceil() as u64).clamp(MIN_BRAKE_TICKS, MAX_BRAKE_TICKS);
    let limit = [
        cart.v_trans,
        cart.v_rot,
        f * cart.a_trans,
        f * cart.a_rot,
        f * cart.j_trans,
        f * cart.j_rot,
    ];
    loop {
        let brake = PathBrake::new(from, ticks);
        let mut ok = true;
        for p in paths {
            let peaks = braked_peaks(p, &brake)?;
            ok &= peaks.iter().zip(&limit).all(|(x, l)| *x <= *l);
        }
        if ok || ticks >= MAX_BRAKE_TICKS {
            return Ok(ticks);
        }
        // Longer by a quarter: the added acceleration falls as 1/T, the jerk as 1/T².
        ticks = (ticks + ticks / 4 + 1).min(MAX_BRAKE_TICKS);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::panda::{PANDA_CARTESIAN_LIMITS, PANDA_JOINT_LIMITS};
    use nalgebra::UnitQuaternion;

    /// A straight line at `v` m/s along x with a turn at `w` rad/s about z.
    fn line(v: f64, w: f64) -> impl Fn(u64) -> Option<Udq> {
        move |k| {
            let t = k as f64 * CONTROL_PERIOD;
            Some(Udq::from_rt(
                &UnitQuaternion::from_axis_angle(&Vector3::z_axis(), w * t),
                &Vector3::new(0.3 + v * t, 0.0, 0.5),
            ))
        }
    }

    #[test]
    fn the_scaling_integrates_its_rate_and_ends_at_half_its_duration() {
        let b = PathBrake::new(1000, 200);
        assert_eq!(b.position(1000), 1000.0);
        assert_eq!(b.position(900), 900.0);
        assert!((b.position(1200) - 1100.0).abs() < 1e-12);
        assert!((b.position(5000) - b.end_position()).abs() < 1e-12);
        // Trapezoidal integration of the rate against the closed form, on a fine grid.
        let fine = PathBrake::new(0, 200_000);
        let mut s = 0.0;
        for k in 0..200_000u64 {
            s += 0.5 * (fine.rate(k) + fine.rate(k + 1));
            if k % 20_000 == 19_999 {
                assert!((s - fine.position(k + 1)).abs() < 1e-6, "{k}: {s}");
            }
        }
        // Monotone, rate continuous at both ends.
        assert_eq!(b.rate(1000), 1.0);
        assert!((b.rate(1001) - 1.0).abs() < 1e-3);
        assert!(b.rate(1199) < 1e-3);
        assert_eq!(b.rate(1200), 0.0);
        for k in 1000..1201 {
            assert!(b.position(k + 1) >= b.position(k));
        }
    }

    #[test]
    fn braked_commands_lie_on_the_path() {
        let path = line(0.4, 0.8);
        let b = PathBrake::new(500, 150);
        for k in [500, 530, 575, 620, 650, 700] {
            let s = b.position(k);
            let got = pose_at(&path, s).unwrap();
            // Between two samples the interpolation follows their screw; the line-and-turn
            // path is not one, so they differ by at most v ω Δt² / 8 = 4e-8 m.
            let t = s * CONTROL_PERIOD;
            let want = Udq::from_rt(
                &UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.8 * t),
                &Vector3::new(0.3 + 0.4 * t, 0.0, 0.5),
            );
            let (dp, dr) = pose_difference(&got, &want);
            assert!(dp.norm() < 5e-8 && dr.norm() < 1e-12, "{k}: {dp} {dr}");
        }
        // The end of the stop: half the ramp further along the path.
        let end = pose_at(&path, b.position(b.rest_sequence())).unwrap();
        assert!((end.translation().x - (0.3 + 0.4 * 0.575)).abs() < 1e-12);
        assert_eq!(pose_at(|k| (k < 600).then(Udq::identity), 600.5), None);
    }

    #[test]
    fn the_duration_is_the_shortest_within_the_limits() {
        let path = line(0.5, 1.0);
        let f = 0.5;
        let panda = |paths: &[&dyn Fn(u64) -> Option<Udq>], dq: &[[f64; DOF]], from: u64| {
            brake_ticks(
                paths,
                dq,
                from,
                &PANDA_CARTESIAN_LIMITS,
                &PANDA_JOINT_LIMITS,
                f,
            )
        };
        let ticks = panda(&[&path], &[[0.0; DOF]], 1000).unwrap();
        // Closed form for a straight line: peak deceleration v·1.5/T against f·a_max, peak
        // jerk v·6/T² against f·j_max (rotation alike); the longest of them, to the growth
        // step of the search.
        let need = [
            1.5 * 0.5 / (f * 13.0),
            (6.0 * 0.5 / (f * 6500.0)).sqrt(),
            1.5 * 1.0 / (f * 25.0),
            (6.0 * 1.0 / (f * 12500.0)).sqrt(),
        ]
        .into_iter()
        .fold(0.0_f64, f64::max)
            / CONTROL_PERIOD;
        assert!(
            (ticks as f64) >= need && (ticks as f64) < 1.26 * need + 2.0,
            "{ticks} vs {need}"
        );
        let peaks = braked_peaks(&path, &PathBrake::new(1000, ticks)).unwrap();
        assert!(peaks[2] <= f * 13.0 && peaks[3] <= f * 25.0, "{peaks:?}");
        // Joint speeds lengthen it: 1 rad/s on joint 2 (7.5 rad/s²) needs 1.5 / (0.5 · 7.5) s.
        let mut dq = [0.0; DOF];
        dq[1] = 1.0;
        let ticks = panda(&[&path], &[dq], 1000).unwrap();
        assert_eq!(ticks, (1.5 / (0.5 * 7.5) / CONTROL_PERIOD).ceil() as u64);
        // Two paths: the slower stop for both.
        let slow = line(0.05, 0.0);
        let both = panda(&[&slow, &path], &[[0.0; DOF]; 2], 1000).unwrap();
        let one = panda(&[&path], &[[0.0; DOF]], 1000).unwrap();
        assert_eq!(both, one);
        // A path at rest stops in the shortest time.
        let rest = |_k: u64| Some(Udq::identity());
        let t = panda(&[&rest], &[[0.0; DOF]], 10).unwrap();
        assert_eq!(t, MIN_BRAKE_TICKS);
        // A path that ends before the stop does is an error, not a guess.
        let short = |k: u64| (k < 1010).then(Udq::identity);
        assert!(matches!(
            panda(&[&short], &[[0.0; DOF]], 1000),
            Err(BrakeError::MissingSample(..))
        ));
    }
}
