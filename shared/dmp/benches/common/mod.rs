//! The demonstration the DMP bench and the instruction-count example share, so both measure
//! the same work.

use dqdmp_dmp::Demonstration;
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};

/// A smooth demonstration of `duration` seconds at 1 kHz: one minimum-jerk screw-like move
/// with a sin² bump per 5 s segment.
pub fn demo(duration: f64, variant: f64) -> Demonstration {
    let n = (duration * 1000.0).round() as usize;
    Demonstration::new((0..=n).map(|i| {
        let t = i as f64 / 1000.0;
        let u = t / duration;
        let sigma = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
        let bump = (std::f64::consts::PI * t / 5.0).sin().powi(2);
        let p = Vector3::new(0.4, -0.2 + variant, 0.3)
            + Vector3::new(0.3, 0.2, -0.1) * sigma
            + Vector3::new(0.0, 0.05, 0.08) * bump;
        let r = UnitQuaternion::from_scaled_axis(
            Vector3::new(0.8, -0.4, 1.2) * sigma + Vector3::new(0.3, 0.2, 0.0) * bump,
        );
        (t, Udq::from_rt(&r, &p))
    }))
    .expect("valid demonstration")
}
