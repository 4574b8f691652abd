//! Synthetic two-hand motions with optional Gaussian noise: the scissors and a
//! pick-and-place-like task. Bodies are `left` and `right`, in a frame that puts the hands in
//! front of the default dual-arm set-up (bases at y = ±0.5 m, z = 1 m).
//!
//! Both motions are smooth (minimum-jerk blends, C² in position) and periodic, so a looping
//! source never jumps; the noise is the only roughness, as with a real tracker.

use crate::{BodyObservation, Motion, SourceFrame};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};
use std::f64::consts::PI;
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

use dqdmp_dmp::synth::{Gauss, min_jerk};

/// A motion generator.
#[derive(Debug, Clone)]
pub struct Generator {
    motion: Motion,
    cycle_s: f64,
    noise_m: f64,
    noise_rad: f64,
    rng: Gauss,
}

/// The two body names.
pub const BODIES: [&str; 2] = ["left", "right"];

impl Generator {
    /// A generator; `cycle_s` is one period of the motion.
    pub fn new(motion: Motion, cycle_s: f64, noise_m: f64, noise_rad: f64, seed: u64) -> Self {
        Self {
            motion,
            cycle_s,
            noise_m,
            noise_rad,
            rng: Gauss::new(seed),
        }
    }

    /// The noise-free pose of body `i` (0 = left, 1 = right) at time `t`.
    pub fn clean_pose(&self, i: usize, t: f64) -> Udq {
        let phase = (t / self.cycle_s).rem_euclid(1.0);
        let side = if i == 0 { 1.0 } else { -1.0 };
        match self.motion {
            Motion::Scissors => scissors(side, phase, t / self.cycle_s),
            Motion::PickAndPlace => pick_and_place(
                side,
                (phase + if i == 0 { 0.5 } else { 0.0 }).rem_euclid(1.0),
            ),
        }
    }

    /// Both bodies at `t`, with noise.
    pub fn frame(&mut self, t: f64) -> SourceFrame {
        let bodies = (0..2)
            .map(|i| {
                let clean = self.clean_pose(i, t);
                let pose = self.rng.perturb(&clean, self.noise_m, self.noise_rad);
                BodyObservation {
                    body: BODIES[i].to_owned(),
                    pose: Some(pose),
                    residual: Some(self.noise_m),
                }
            })
            .collect();
        SourceFrame { time: t, bodies }
    }
}

/// Scissors: hands on the two handles, 0.12 m behind a pivot at (0.45, 0, 1.25); the blades
/// open to 0.6 rad and close once per cycle while the pivot sways ±5 cm in y over two cycles.
fn scissors(side: f64, phase: f64, cycles: f64) -> Udq {
    let opening = 0.6 * 0.5 * (1.0 - (2.0 * PI * phase).cos());
    let pivot = Udq::from_translation(&Vector3::new(0.45, 0.05 * (PI * cycles).sin(), 1.25));
    let blade = Udq::from_rotation(&UnitQuaternion::from_axis_angle(
        &Vector3::z_axis(),
        side * opening / 2.0,
    ));
    let handle = Udq::from_translation(&Vector3::new(-0.12, side * 0.04, 0.0));
    // Hands point down the handle: a fixed grip rotation about x.
    let grip = Udq::from_rotation(&UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI));
    pivot * blade * handle * grip
}

/// One leg: (end of leg as a phase, from, to, yaw from, yaw to).
type Leg = (f64, Vector3<f64>, Vector3<f64>, f64, f64);

/// Pick-and-place for one hand (`side` +1 left, −1 right), `phase` in [0, 1):
/// above pick → down → (grasp) → up → arc to place while turning 90° → down → (release) → up →
/// back. Each leg is a minimum-jerk blend; waits keep the hand still.
fn pick_and_place(side: f64, phase: f64) -> Udq {
    let y_pick = side * 0.35;
    let y_place = side * 0.05;
    let (x, z_hi, z_lo) = (0.45, 1.2, 1.05);
    let hover_pick = Vector3::new(x, y_pick, z_hi);
    let at_pick = Vector3::new(x, y_pick, z_lo);
    let hover_place = Vector3::new(x, y_place, z_hi);
    let at_place = Vector3::new(x, y_place, z_lo);
    let legs: [Leg; 8] = [
        (0.12, hover_pick, at_pick, 0.0, 0.0),
        (0.18, at_pick, at_pick, 0.0, 0.0),
        (0.30, at_pick, hover_pick, 0.0, 0.0),
        (0.55, hover_pick, hover_place, 0.0, PI / 2.0),
        (0.67, hover_place, at_place, PI / 2.0, PI / 2.0),
        (0.73, at_place, at_place, PI / 2.0, PI / 2.0),
        (0.85, at_place, hover_place, PI / 2.0, PI / 2.0),
        (1.00, hover_place, hover_pick, PI / 2.0, 0.0),
    ];
    let mut start = 0.0;
    for (end, a, b, ya, yb) in legs {
        if phase < end || end >= 1.0 {
            let s = min_jerk((phase - start) / (end - start));
            let mut p = a + (b - a) * s;
            // The transport legs bulge upwards (an arc, not a straight line).
            if (a - b).norm() > 0.2 {
                p.z += 0.08 * (PI * s).sin();
            }
            let yaw = ya + (yb - ya) * s;
            let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI);
            let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), side * yaw) * down;
            return Udq::from_rt(&r, &p);
        }
        start = end;
    }
    Udq::from_translation(&hover_pick)
}

/// Generates frames at `rate_hz` into `tx` until `duration_s`, shutdown, or the receiver is gone.
/// Frame `k` is due at `start + k / rate` (absolute schedule: no drift).
pub async fn play(
    mut gen_: Generator,
    rate_hz: f64,
    duration_s: Option<f64>,
    tx: mpsc::Sender<SourceFrame>,
    shutdown: CancellationToken,
) {
    let start = Instant::now();
    let period = 1.0 / rate_hz;
    tracing::info!(motion = ?gen_.motion, rate_hz, "synthetic source");
    for k in 0u64.. {
        let t = k as f64 * period;
        if duration_s.is_some_and(|d| t > d) {
            return;
        }
        tokio::select! {
            () = shutdown.cancelled() => return,
            () = tokio::time::sleep_until(start + Duration::from_secs_f64(t)) => {}
        }
        if tx.send(gen_.frame(t)).await.is_err() {
            return;
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn speed(g: &Generator, i: usize, t: f64, h: f64) -> f64 {
        (g.clean_pose(i, t + h).translation() - g.clean_pose(i, t).translation()).norm() / h
    }

    #[test]
    fn motions_are_periodic_and_continuous() {
        for m in [Motion::Scissors, Motion::PickAndPlace] {
            let g = Generator::new(m, 4.0, 0.0, 0.0, 1);
            for i in 0..2 {
                let mut worst = 0.0f64;
                let n = 4000;
                for k in 0..n {
                    let t = 8.0 * k as f64 / n as f64;
                    let a = g.clean_pose(i, t);
                    let b = g.clean_pose(i, t + 1e-3);
                    worst = worst.max(a.dist_up_to_sign(&b));
                }
                // No jumps: 1 ms apart stays within 5 mm / 5 mrad (a jump would be centimetres).
                assert!(worst < 5e-3, "{m:?} {i} {worst}");
                assert!(speed(&g, i, 1.0, 1e-4) < 2.0);
            }
            if m == Motion::PickAndPlace {
                // Periodic in the cycle.
                let d = g.clean_pose(1, 0.3).dist_up_to_sign(&g.clean_pose(1, 4.3));
                assert!(d < 1e-9, "{d}");
            }
        }
    }

    #[test]
    fn pick_and_place_visits_pick_and_place_with_the_turn() {
        let g = Generator::new(Motion::PickAndPlace, 10.0, 0.0, 0.0, 1);
        // Right hand (i = 1) at the grasp wait: down at the pick spot, no yaw.
        let grasp = g.clean_pose(1, 1.5);
        assert!((grasp.translation() - Vector3::new(0.45, -0.35, 1.05)).norm() < 1e-12);
        // At the release wait: down at the place spot, turned by 90° about z.
        let release = g.clean_pose(1, 7.0);
        assert!((release.translation() - Vector3::new(0.45, -0.05, 1.05)).norm() < 1e-12);
        let turn = grasp.rotation().rotation_to(&release.rotation()).angle();
        assert!((turn - PI / 2.0).abs() < 1e-9, "{turn}");
    }

    #[test]
    fn noise_has_the_configured_spread() {
        let mut g = Generator::new(Motion::Scissors, 4.0, 0.002, 0.0, 7);
        let n = 4000;
        let mut sq = 0.0;
        for k in 0..n {
            let t = k as f64 * 0.01;
            let clean = g.clean_pose(0, t).translation();
            let f = g.frame(t);
            let p = f.bodies[0].pose.unwrap().translation();
            sq += (p - clean).norm_squared();
        }
        // E|d|² = 3σ² for isotropic noise; 4000 samples give ~2% accuracy.
        let sigma = (sq / (3.0 * n as f64)).sqrt();
        assert!((sigma - 0.002).abs() < 0.0002, "{sigma}");
    }
}
