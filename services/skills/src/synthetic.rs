//! The paper's *foam in the box* bimanual motion (Sec. VII-B.2, Fig. 9-10), synthesised: two
//! hands hold the ends of a foam strip, bend it into a U (each end turns by `bend` about the
//! strip's normal while the ends come closer), then lower it into a box. With optional
//! mocap-like noise (a seeded Gaussian on position and rotation), for the demo and the tests.

use dqdmp_dmp::io::Sample;
use dqdmp_dmp::synth::{Gauss, min_jerk};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};

/// Parameters of the motion.
#[derive(Debug, Clone, PartialEq)]
pub struct Foam {
    /// Midpoint between the hands at the start (world), m.
    pub centre: Vector3<f64>,
    /// Distance between the hands at the start, m.
    pub width: f64,
    /// How much closer the ends come when bent, m.
    pub squeeze: f64,
    /// Angle each end turns by, rad.
    pub bend: f64,
    /// Downward and forward travel into the box, m.
    pub lower: f64,
    /// Forward travel, m.
    pub forward: f64,
    /// Duration, s.
    pub duration: f64,
}

impl Default for Foam {
    fn default() -> Self {
        Self {
            centre: Vector3::new(0.45, 0.0, 1.40),
            width: 0.30,
            squeeze: 0.06,
            bend: 0.9,
            lower: 0.12,
            forward: 0.05,
            duration: 6.0,
        }
    }
}

impl Foam {
    /// The default foam motion of `duration` s, starting with the hands at `left` and `right`
    /// (their midpoint and distance; the orientations are the motion's own).
    pub fn between(left: &Udq, right: &Udq, duration: f64) -> Self {
        let (l, r) = (left.translation(), right.translation());
        Self {
            centre: 0.5 * (l + r),
            width: (l - r).norm(),
            duration,
            ..Self::default()
        }
    }

    /// The exact poses of (left, right) at time `t`. Tool z points down (TCP looking into the
    /// box), as a Panda hand holding the strip from above.
    pub fn poses(&self, t: f64) -> (Udq, Udq) {
        let u = t / self.duration;
        // Bending leads, lowering follows: the two overlap as a person's motion does.
        let b = min_jerk(u / 0.7);
        let l = min_jerk((u - 0.3) / 0.7);
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let half = 0.5 * self.width - 0.5 * self.squeeze * b;
        let lift = 0.04 * (std::f64::consts::PI * b).sin();
        let c = self.centre + Vector3::new(self.forward * l, 0.0, lift - self.lower * l);
        let left_r = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), self.bend * b) * down;
        let right_r = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -self.bend * b) * down;
        (
            Udq::from_rt(&left_r, &(c + Vector3::new(0.0, half, 0.0))),
            Udq::from_rt(&right_r, &(c - Vector3::new(0.0, half, 0.0))),
        )
    }

    /// Sampled at `rate_hz` from 0 to the duration, with Gaussian noise of `noise_m` (per
    /// axis) and `noise_rad` (per axis of a small rotation); `seed` makes it reproducible.
    pub fn sample(
        &self,
        rate_hz: f64,
        noise_m: f64,
        noise_rad: f64,
        seed: u64,
    ) -> (Vec<Sample>, Vec<Sample>) {
        let n = (self.duration * rate_hz).round() as usize;
        let mut rng = Gauss::new(seed);
        let mut left = Vec::with_capacity(n + 1);
        let mut right = Vec::with_capacity(n + 1);
        for k in 0..=n {
            let t = k as f64 / rate_hz;
            let (l, r) = self.poses(t);
            left.push(Sample {
                t,
                pose: rng.perturb(&l, noise_m, noise_rad),
            });
            right.push(Sample {
                t,
                pose: rng.perturb(&r, noise_m, noise_rad),
            });
        }
        (left, right)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn foam_starts_and_ends_at_rest_and_bends_symmetrically() {
        let f = Foam::default();
        let (l0, r0) = f.poses(0.0);
        assert!(((l0.translation() - r0.translation()).norm() - f.width).abs() < 1e-12);
        let (l1, r1) = f.poses(f.duration);
        // Ends closer by the squeeze, lowered and moved forward.
        assert!(
            ((l1.translation() - r1.translation()).norm() - (f.width - f.squeeze)).abs() < 1e-12
        );
        let mid = 0.5 * (l1.translation() + r1.translation());
        assert!((mid - f.centre - Vector3::new(f.forward, 0.0, -f.lower)).norm() < 1e-12);
        // The relative rotation is twice the bend.
        let rel = l1.rotation().inverse() * r1.rotation();
        assert!((rel.angle() - 2.0 * f.bend).abs() < 1e-12);
        // At rest at both ends (finite differences).
        let h = 1e-4;
        for t in [0.0, f.duration - h] {
            let (a, _) = f.poses(t);
            let (b, _) = f.poses(t + h);
            assert!((a.translation() - b.translation()).norm() / h < 1e-3);
        }
    }
}
