//! Building blocks of synthetic demonstrations: a seeded Gaussian generator for tracker-like
//! noise and the minimum-jerk blend. Shared by the mocap service's generators and the skills
//! service's demo motions, so both make noise the same way. Not for cryptography, not a
//! statistics library.

use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};

/// SplitMix64 with Box–Muller: tiny, seedable, reproducible across platforms.
#[derive(Debug, Clone)]
pub struct Gauss(u64);

impl Gauss {
    /// A generator; any seed works (SplitMix64 has no bad seeds).
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1]: never 0, so the logarithm of Box–Muller stays finite.
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    /// A standard normal sample.
    pub fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// `x` moved by world-frame noise, as a tracker's error is: `sigma_m` per axis of
    /// position, `sigma_rad` per axis of a small rotation applied on the left.
    pub fn perturb(&mut self, x: &Udq, sigma_m: f64, sigma_rad: f64) -> Udq {
        if sigma_m == 0.0 && sigma_rad == 0.0 {
            return *x;
        }
        let dp = Vector3::new(self.normal(), self.normal(), self.normal()) * sigma_m;
        let dr = Vector3::new(self.normal(), self.normal(), self.normal()) * sigma_rad;
        let r = UnitQuaternion::from_scaled_axis(dr) * x.rotation();
        Udq::from_rt(&r, &(x.translation() + dp))
    }
}

/// Minimum-jerk blend `10s³ − 15s⁴ + 6s⁵` of `s`, clamped to `[0, 1]`: zero velocity and
/// acceleration at both ends.
pub fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_has_unit_spread() {
        let mut g = Gauss::new(7);
        let n = 40_000;
        let xs: Vec<f64> = (0..n).map(|_| g.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        // Standard errors: 1/√n = 0.005 for the mean, 1/√(2n) = 0.0035 for σ; 4 of each.
        assert!(mean.abs() < 0.02, "{mean}");
        assert!((var.sqrt() - 1.0).abs() < 0.015, "{var}");
        // The fourth moment of a normal is 3 (Box–Muller, not merely unit variance).
        let m4 = xs.iter().map(|x| (x - mean).powi(4)).sum::<f64>() / n as f64 / (var * var);
        assert!((m4 - 3.0).abs() < 0.15, "{m4}");
    }

    #[test]
    fn perturb_moves_by_the_requested_spread_in_the_world_frame() {
        let x = Udq::from_rt(
            &UnitQuaternion::from_euler_angles(0.4, -0.2, 1.0),
            &Vector3::new(0.5, 0.1, 1.2),
        );
        let mut g = Gauss::new(3);
        let n = 20_000;
        let (mut sp, mut sr) = (0.0, 0.0);
        for _ in 0..n {
            let y = g.perturb(&x, 0.002, 0.01);
            sp += (y.translation() - x.translation()).norm_squared();
            sr += (y.rotation() * x.rotation().inverse())
                .scaled_axis()
                .norm_squared();
        }
        // E|d|² = 3σ² per vector.
        assert!(((sp / n as f64 / 3.0).sqrt() - 0.002).abs() < 0.00004);
        assert!(((sr / n as f64 / 3.0).sqrt() - 0.01).abs() < 0.0002);
        assert_eq!(g.perturb(&x, 0.0, 0.0), x);
    }

    #[test]
    fn min_jerk_is_the_quintic_with_rest_at_both_ends() {
        assert_eq!(
            (min_jerk(-1.0), min_jerk(0.0), min_jerk(1.0), min_jerk(2.0)),
            (0.0, 0.0, 1.0, 1.0)
        );
        assert!((min_jerk(0.5) - 0.5).abs() < 1e-15);
        let h = 1e-5;
        for s in [h, 1.0 - h] {
            let v = (min_jerk(s + h) - min_jerk(s - h)) / (2.0 * h);
            assert!(v.abs() < 1e-8, "{v}");
        }
    }
}
