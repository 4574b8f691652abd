//! Demonstrations: validated pose samples at arbitrary times, and their derivatives.

use crate::DmpError;
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{Quaternion, SVector, UnitQuaternion, Vector3};

/// Quaternions further than this from unit norm are rejected; closer ones are renormalised
/// with a warning (mocap rounding is ~1e-6; 1e-3 catches a broken stream, not noise).
pub const QUATERNION_TOLERANCE: f64 = 1e-3;

/// Fewest samples a demonstration may have: second derivatives need three.
pub const MIN_SAMPLES: usize = 3;

/// One arm's demonstration: poses at strictly increasing, possibly irregular, times.
#[derive(Clone, Debug, PartialEq)]
pub struct Demonstration {
    t: Vec<f64>,
    poses: Vec<Udq>,
}

impl Demonstration {
    /// From `(t, pose)` pairs. Checks the count (≥ 3), finiteness and strictly increasing
    /// times. Times are kept as given; learning measures them from the first sample.
    pub fn new(samples: impl IntoIterator<Item = (f64, Udq)>) -> Result<Self, DmpError> {
        let (t, poses): (Vec<f64>, Vec<Udq>) = samples.into_iter().unzip();
        for (i, (ti, p)) in t.iter().zip(&poses).enumerate() {
            if !ti.is_finite() {
                return Err(DmpError::NonFinite {
                    index: i,
                    what: "time",
                });
            }
            if !p.is_finite() {
                return Err(DmpError::NonFinite {
                    index: i,
                    what: "pose",
                });
            }
        }
        check_times(&t)?;
        Ok(Self { t, poses })
    }

    /// From times and raw poses `[x, y, z, qw, qx, qy, qz]` (the CSV column order).
    /// Quaternions within [`QUATERNION_TOLERANCE`] of unit norm are renormalised with a
    /// `tracing` warning; others are rejected, as are NaN/∞ and non-increasing times.
    pub fn from_raw(t: &[f64], poses: &[[f64; 7]]) -> Result<Self, DmpError> {
        if t.len() != poses.len() {
            return Err(DmpError::InvalidParameter {
                name: "poses",
                value: poses.len() as f64,
                reason: "must have one pose per timestamp",
            });
        }
        let mut out = Vec::with_capacity(poses.len());
        for (i, (&ti, p)) in t.iter().zip(poses).enumerate() {
            if !ti.is_finite() {
                return Err(DmpError::NonFinite {
                    index: i,
                    what: "time",
                });
            }
            if p[..3].iter().any(|c| !c.is_finite()) {
                return Err(DmpError::NonFinite {
                    index: i,
                    what: "position",
                });
            }
            if p[3..].iter().any(|c| !c.is_finite()) {
                return Err(DmpError::NonFinite {
                    index: i,
                    what: "quaternion",
                });
            }
            let q = Quaternion::new(p[3], p[4], p[5], p[6]);
            let norm = q.norm();
            let off = (norm - 1.0).abs();
            if !(off <= QUATERNION_TOLERANCE) {
                return Err(DmpError::NonUnitQuaternion {
                    index: i,
                    norm,
                    tolerance: QUATERNION_TOLERANCE,
                });
            }
            if off > 1e-9 {
                tracing::warn!(index = i, norm, "renormalising a non-unit quaternion");
            }
            let r = UnitQuaternion::new_unchecked(q / norm);
            out.push((ti, Udq::from_rt(&r, &Vector3::new(p[0], p[1], p[2]))));
        }
        Self::new(out)
    }

    /// Sample times as given.
    pub fn times(&self) -> &[f64] {
        &self.t
    }

    /// Sample poses.
    pub fn poses(&self) -> &[Udq] {
        &self.poses
    }

    /// Number of samples (≥ 3).
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Never true for a constructed demonstration.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Last time minus first time (> 0).
    pub fn duration(&self) -> f64 {
        self.t[self.t.len() - 1] - self.t[0]
    }

    /// The first pose.
    pub fn start(&self) -> Udq {
        self.poses[0]
    }

    /// The last pose: the learned goal.
    pub fn goal(&self) -> Udq {
        self.poses[self.poses.len() - 1]
    }
}

fn check_times(t: &[f64]) -> Result<(), DmpError> {
    if t.len() < MIN_SAMPLES {
        return Err(DmpError::TooFewSamples {
            got: t.len(),
            min: MIN_SAMPLES,
        });
    }
    for i in 1..t.len() {
        if !(t[i] > t[i - 1]) {
            return Err(DmpError::NonIncreasingTime {
                index: i,
                prev: t[i - 1],
                t: t[i],
            });
        }
    }
    Ok(())
}

/// First and second derivatives of samples at arbitrary increasing times.
///
/// Scheme: at each sample, the exact first and second derivative of the quadratic through
/// it and its two neighbours (non-uniform three-point Lagrange differences); at the ends,
/// the same quadratic through the first (last) three samples, evaluated at the end. First
/// derivatives are second-order accurate on any grid; second derivatives are second order
/// on uniform grids and first order where the spacing jumps. No smoothing: filter noisy
/// recordings first (the online filter does that).
pub fn derivatives<const N: usize>(
    t: &[f64],
    x: &[SVector<f64, N>],
) -> (Vec<SVector<f64, N>>, Vec<SVector<f64, N>>) {
    let n = t.len().min(x.len());
    let mut v = Vec::with_capacity(n);
    let mut a = Vec::with_capacity(n);
    if n < 3 {
        v.resize(n, SVector::zeros());
        a.resize(n, SVector::zeros());
        return (v, a);
    }
    for i in 0..n {
        let c = i.clamp(1, n - 2);
        let (ta, tb, tc) = (t[c - 1], t[c], t[c + 1]);
        let te = t[i];
        // Lagrange basis derivatives of the quadratic through (ta, tb, tc), at te.
        let da = (ta - tb) * (ta - tc);
        let db = (tb - ta) * (tb - tc);
        let dc = (tc - ta) * (tc - tb);
        let la1 = ((te - tb) + (te - tc)) / da;
        let lb1 = ((te - ta) + (te - tc)) / db;
        let lc1 = ((te - ta) + (te - tb)) / dc;
        v.push(x[c - 1] * la1 + x[c] * lb1 + x[c + 1] * lc1);
        a.push(x[c - 1] * (2.0 / da) + x[c] * (2.0 / db) + x[c + 1] * (2.0 / dc));
    }
    (v, a)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use dqdmp_dq::nalgebra::Vector1;

    #[test]
    fn derivatives_are_exact_for_quadratics_on_irregular_grids() {
        let t: Vec<f64> = (0..40)
            .map(|i| 0.05 * i as f64 + 0.013 * ((i * 7) % 5) as f64)
            .collect();
        let x: Vec<Vector1<f64>> = t
            .iter()
            .map(|&t| Vector1::new(3.0 - 2.0 * t + 0.7 * t * t))
            .collect();
        let (v, a) = derivatives(&t, &x);
        for i in 0..t.len() {
            assert!((v[i][0] - (-2.0 + 1.4 * t[i])).abs() < 1e-9, "v at {i}");
            assert!((a[i][0] - 1.4).abs() < 1e-8, "a at {i}");
        }
    }

    #[test]
    fn derivative_of_a_sine_converges_at_second_order() {
        let err = |h: f64| {
            let t: Vec<f64> = (0..=(2.0 / h) as usize)
                .map(|i| i as f64 * h + if i % 2 == 1 { 0.2 * h } else { 0.0 })
                .collect();
            let x: Vec<Vector1<f64>> = t.iter().map(|&t| Vector1::new(t.sin())).collect();
            let (v, _) = derivatives(&t, &x);
            t.iter()
                .zip(&v)
                .map(|(t, v)| (v[0] - t.cos()).abs())
                .fold(0.0, f64::max)
        };
        let order = (err(0.02) / err(0.01)).log2();
        assert!(order > 1.8, "observed order {order}");
    }

    #[test]
    fn bad_demonstrations_are_typed_errors() {
        let p = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
        assert_eq!(
            Demonstration::from_raw(&[0.0, 1.0], &[p, p]),
            Err(DmpError::TooFewSamples { got: 2, min: 3 })
        );
        assert!(matches!(
            Demonstration::from_raw(&[0.0, 1.0, 1.0], &[p, p, p]),
            Err(DmpError::NonIncreasingTime { index: 2, .. })
        ));
        assert!(matches!(
            Demonstration::from_raw(&[0.0, 1.0, 0.5], &[p, p, p]),
            Err(DmpError::NonIncreasingTime { index: 2, .. })
        ));
        let mut nan = p;
        nan[1] = f64::NAN;
        assert!(matches!(
            Demonstration::from_raw(&[0.0, 1.0, 2.0], &[p, nan, p]),
            Err(DmpError::NonFinite {
                index: 1,
                what: "position"
            })
        ));
        assert!(matches!(
            Demonstration::from_raw(&[0.0, f64::NAN, 2.0], &[p, p, p]),
            Err(DmpError::NonFinite {
                index: 1,
                what: "time"
            })
        ));
        let mut off = p;
        off[3] = 1.01;
        assert!(matches!(
            Demonstration::from_raw(&[0.0, 1.0, 2.0], &[p, p, off]),
            Err(DmpError::NonUnitQuaternion { index: 2, .. })
        ));
        // Within 1e-3: renormalised, and the pose keeps its position.
        let mut near = p;
        near[0] = 0.5;
        near[3] = 1.0005;
        let d = Demonstration::from_raw(&[0.0, 1.0, 2.0], &[p, near, p]).unwrap();
        assert!((d.poses()[1].real().norm() - 1.0).abs() < 1e-15);
        assert!((d.poses()[1].translation().x - 0.5).abs() < 1e-15);
    }
}
