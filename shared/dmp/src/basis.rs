//! Canonical system and Gaussian basis functions (paper eq. 7-9).

use crate::DmpError;
use serde::{Deserialize, Serialize};
use std::ops::Range;

/// `ψ_i` is treated as exactly 0 once `h_i (s − c_i)² > PSI_CUTOFF` (ψ < 1.4e-11).
///
/// Why: each phase then touches only the ten basis functions around it (five spacings either
/// way), which makes the normal equations banded (learning linear in the number of samples)
/// and an online step cost ten `exp` calls instead of N. The nearest centre is always within
/// one spacing (ψ ≥ e⁻¹), so the dropped terms change the normalised mixture by < 4e-11 of
/// a weight: far below any fit error, and learning and rollout use the same evaluation, so
/// they agree exactly.
pub const PSI_CUTOFF: f64 = 25.0;

/// `exp(−a)` for `a ≥ 0`, inlined and branch-free: the libm call dominated kernel evaluation.
///
/// `−a = n ln2 + r` with `|r| ≤ ln2/2` (Cody–Waite, two-part ln 2), so `exp(−a) = 2^n e^r`,
/// with the degree-13 Taylor polynomial for `e^r` (truncation < 5e-18 relative) in Estrin
/// form (short dependency chain) and `2^n` built from exponent bits: within about 2 ulp of
/// `f64::exp`. Why no table: without a lookup (a gather) and without float-to-int
/// conversion, a loop over a kernel window vectorises, which halves its cost per kernel.
#[inline(always)]
pub(crate) fn exp_neg(a: f64) -> f64 {
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    // Adding 1.5·2^52 rounds to the nearest integer n and leaves n in the low mantissa bits.
    const ROUND: f64 = 6_755_399_441_055_744.0;
    let x = -a.clamp(0.0, 700.0);
    let t = x * std::f64::consts::LOG2_E + ROUND;
    let nf = t - ROUND;
    let r = (x - nf * LN2_HI) - nf * LN2_LO;
    let r2 = r * r;
    let r4 = r2 * r2;
    let r8 = r4 * r4;
    let q0 = (1.0 + r) + r2 * (1.0 / 2.0 + r * (1.0 / 6.0));
    let q1 = (1.0 / 24.0 + r * (1.0 / 120.0)) + r2 * (1.0 / 720.0 + r * (1.0 / 5040.0));
    let q2 = (1.0 / 40_320.0 + r * (1.0 / 362_880.0))
        + r2 * (1.0 / 3_628_800.0 + r * (1.0 / 39_916_800.0));
    let q3 = 1.0 / 479_001_600.0 + r * (1.0 / 6_227_020_800.0);
    let p = (q0 + r4 * q1) + r8 * (q2 + r4 * q3);
    // n ∈ [−1010, 0]: shifting the low mantissa bits into the exponent field and adding the
    // bias gives the bits of the normal number 2^n (the wrap-around is the two's complement).
    let scale = f64::from_bits((t.to_bits() << 52).wrapping_add(1023 << 52));
    p * scale
}

/// The canonical system `τ ṡ = −α_s s`: the phase decays from 1 towards 0.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CanonicalSystem {
    /// Decay rate α_s in 1/s at τ = 1.
    pub alpha_s: f64,
}

impl CanonicalSystem {
    /// Checks that `alpha_s` is finite and positive.
    pub fn new(alpha_s: f64) -> Result<Self, DmpError> {
        check_positive("alpha_s", alpha_s)?;
        Ok(Self { alpha_s })
    }

    /// The phase at time `t` under time scaling `tau`: `exp(−α_s t / τ)` (the exact solution,
    /// so a rollout never accumulates phase error).
    pub fn phase(&self, t: f64, tau: f64) -> f64 {
        (-self.alpha_s * t / tau).exp()
    }

    /// The factor `s(t + dt) / s(t)`.
    pub fn decay(&self, dt: f64, tau: f64) -> f64 {
        (-self.alpha_s * dt / tau).exp()
    }
}

pub(crate) fn check_positive(name: &'static str, value: f64) -> Result<(), DmpError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(DmpError::InvalidParameter {
            name,
            value,
            reason: "must be finite and > 0",
        })
    }
}

/// N Gaussian basis functions `ψ_i(s) = exp(−h_i (s − c_i)²)` over the phase.
///
/// Centres are spread evenly in *time* over the demonstration, `c_i = exp(−α_s T i/(N−1))`,
/// so that slow phase at the end gets as many kernels as the fast start. Widths come from
/// the spacing, `h_i = 1 / (c_{i+1} − c_i)²` (the last reuses the previous gap): neighbours
/// overlap at `ψ = e⁻¹`, enough for a smooth mixture and little enough for a local fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "BasisData")]
pub struct Basis {
    centres: Vec<f64>,
    widths: Vec<f64>,
}

/// The stored form of a [`Basis`], checked by [`Basis::from_parts`] when loaded.
#[derive(Deserialize)]
struct BasisData {
    centres: Vec<f64>,
    widths: Vec<f64>,
}

impl TryFrom<BasisData> for Basis {
    type Error = DmpError;
    fn try_from(b: BasisData) -> Result<Self, DmpError> {
        Self::from_parts(b.centres, b.widths)
    }
}

impl Basis {
    /// `n` basis functions for a movement of `duration` seconds under `canonical`.
    pub fn new(n: usize, canonical: &CanonicalSystem, duration: f64) -> Result<Self, DmpError> {
        if n == 0 {
            return Err(DmpError::NoBasisFunctions);
        }
        check_positive("alpha_s", canonical.alpha_s)?;
        check_positive("duration", duration)?;
        if n == 1 {
            // One kernel: the normalised mixture is constant whatever its width.
            return Ok(Self {
                centres: vec![1.0],
                widths: vec![1.0],
            });
        }
        let centres: Vec<f64> = (0..n)
            .map(|i| canonical.phase(duration * i as f64 / (n - 1) as f64, 1.0))
            .collect();
        let mut widths = Vec::with_capacity(n);
        for i in 0..n {
            let gap = if i + 1 < n {
                centres[i] - centres[i + 1]
            } else {
                centres[i - 1] - centres[i]
            };
            widths.push(1.0 / (gap * gap));
        }
        Self::from_parts(centres, widths)
    }

    /// From stored centres and widths, checking them (used when a skill is loaded).
    pub fn from_parts(centres: Vec<f64>, widths: Vec<f64>) -> Result<Self, DmpError> {
        if centres.is_empty() {
            return Err(DmpError::NoBasisFunctions);
        }
        if centres.len() != widths.len() {
            return Err(DmpError::InvalidSkill(format!(
                "{} basis centres but {} widths",
                centres.len(),
                widths.len()
            )));
        }
        for (&c, &h) in centres.iter().zip(&widths) {
            if !(c.is_finite() && c > 0.0 && c <= 1.0 && h.is_finite() && h > 0.0) {
                return Err(DmpError::InvalidSkill(format!(
                    "basis centre {c} / width {h} out of range (centre in (0, 1], width > 0)"
                )));
            }
        }
        if centres.windows(2).any(|w| w[1] >= w[0]) {
            return Err(DmpError::InvalidSkill(
                "basis centres must decrease strictly".into(),
            ));
        }
        Ok(Self { centres, widths })
    }

    /// Number of basis functions N.
    pub fn len(&self) -> usize {
        self.centres.len()
    }

    /// Never true for a constructed basis; here for API completeness.
    pub fn is_empty(&self) -> bool {
        self.centres.is_empty()
    }

    /// Centres `c_i` (decreasing, in the phase).
    pub fn centres(&self) -> &[f64] {
        &self.centres
    }

    /// Widths `h_i`.
    pub fn widths(&self) -> &[f64] {
        &self.widths
    }

    /// The kernels `ψ_i(s)`, truncated at [`PSI_CUTOFF`], written into `out[range]` (entries
    /// outside the returned range are not written). Empty range: every kernel is negligible.
    pub fn kernels(&self, s: f64, out: &mut [f64]) -> Range<usize> {
        let k = self.centres.partition_point(|&c| c > s);
        self.kernels_at(s, k, out)
    }

    /// The index of the first centre at or below `s`, found by walking from `hint` (the
    /// previous answer): O(1) when the phase moves a little per call, as in a rollout.
    pub fn locate_from(&self, s: f64, hint: usize) -> usize {
        let c = &self.centres;
        let mut k = hint.min(c.len());
        while k < c.len() && c[k] > s {
            k += 1;
        }
        while k > 0 && c[k - 1] <= s {
            k -= 1;
        }
        k
    }

    /// As [`Basis::regressors`], locating the window from `hint` ([`Basis::locate_from`]);
    /// returns the range and the new hint.
    pub fn regressors_from(&self, s: f64, hint: usize, out: &mut [f64]) -> (Range<usize>, usize) {
        let k = self.locate_from(s, hint);
        let range = self.kernels_at(s, k, out);
        (self.normalise(s, range, out), k)
    }

    /// Kernels around the first centre at or below `s`, index `k`.
    fn kernels_at(&self, s: f64, k: usize, out: &mut [f64]) -> Range<usize> {
        let n = self.centres.len().min(out.len());
        // Equal-length slices: the loops below then need no bounds checks.
        let (centres, widths, out) = (&self.centres[..n], &self.widths[..n], &mut out[..n]);
        let k = k.min(n);
        let arg = |i: usize| {
            let d = s - centres[i];
            widths[i] * d * d
        };
        // From the first centre at or below s outwards while within the cutoff. Kernels are
        // unimodal in i around s (the spacing and the width scale together), so the active
        // window is contiguous. The arguments are stored first and exponentiated in a second,
        // branch-free pass that the compiler vectorises.
        let mut hi = k;
        while hi < n {
            let a = arg(hi);
            if a > PSI_CUTOFF {
                break;
            }
            out[hi] = a;
            hi += 1;
        }
        let mut lo = k;
        while lo > 0 {
            let a = arg(lo - 1);
            if a > PSI_CUTOFF {
                break;
            }
            out[lo - 1] = a;
            lo -= 1;
        }
        for v in &mut out[lo..hi] {
            *v = exp_neg(*v);
        }
        if lo == hi { 0..0 } else { lo..hi }
    }

    /// The regressors `φ_i(s) = ψ_i(s) s / Σ_j ψ_j(s)` of the forcing term
    /// `f(s) = Σ_i φ_i(s) θ_i` (eq. 8), written into `out[range]`; entries outside the
    /// returned range are zero and are *not* written (callers read only the range).
    ///
    /// `out` must hold [`Basis::len`] values. Allocation-free. Past the last centre, where
    /// every kernel is below the cutoff, the last kernel alone carries the phase.
    pub fn regressors(&self, s: f64, out: &mut [f64]) -> Range<usize> {
        let range = self.kernels(s, out);
        self.normalise(s, range, out)
    }

    fn normalise(&self, s: f64, range: Range<usize>, out: &mut [f64]) -> Range<usize> {
        let sum: f64 = out[range.clone()].iter().sum();
        if range.is_empty() || sum <= 0.0 {
            // s is beyond every kernel's support (far past the end of the movement).
            let i = self.nearest(s);
            if i < out.len() {
                out[i] = s;
            }
            return i..(i + 1).min(out.len());
        }
        let scale = s / sum;
        for v in &mut out[range.clone()] {
            *v *= scale;
        }
        range
    }

    fn nearest(&self, s: f64) -> usize {
        let mut best = 0;
        let mut best_d = f64::INFINITY;
        for (i, &c) in self.centres.iter().enumerate() {
            let d = (s - c).abs();
            if d < best_d {
                best_d = d;
                best = i;
            }
        }
        best
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn centres_are_even_in_time_and_regressors_sum_to_s() {
        let cs = CanonicalSystem::new(2.0).unwrap();
        let b = Basis::new(11, &cs, 5.0).unwrap();
        for (i, &c) in b.centres().iter().enumerate() {
            let t = 0.5 * i as f64;
            assert!((c - (-2.0 * t).exp()).abs() < 1e-15);
        }
        let mut out = vec![0.0; b.len()];
        for k in 0..=100 {
            let s = cs.phase(0.06 * k as f64, 1.0);
            out.iter_mut().for_each(|v| *v = 0.0);
            let r = b.regressors(s, &mut out);
            let total: f64 = out[r].iter().sum();
            // Σ φ_i = s: the mixture is a partition of unity times s.
            assert!(
                (total - s).abs() < 1e-14 * s.max(1e-300),
                "s={s} total={total}"
            );
        }
    }

    #[test]
    fn truncated_regressors_match_the_full_sum() {
        let cs = CanonicalSystem::new(1.0).unwrap();
        let b = Basis::new(50, &cs, 5.0).unwrap();
        let mut out = vec![0.0; 50];
        for k in 0..=50 {
            let s = cs.phase(0.1 * k as f64, 1.0);
            out.iter_mut().for_each(|v| *v = 0.0);
            let _ = b.regressors(s, &mut out);
            let psi: Vec<f64> = b
                .centres()
                .iter()
                .zip(b.widths())
                .map(|(c, h)| (-h * (s - c) * (s - c)).exp())
                .collect();
            let sum: f64 = psi.iter().sum();
            for i in 0..50 {
                let exact = psi[i] * s / sum;
                // Equal up to the truncated tails (each ψ < e^-25, the sum ≥ e^-1).
                assert!(
                    (out[i] - exact).abs() <= 1e-10 * s,
                    "s={s} i={i} {} vs {exact}",
                    out[i]
                );
            }
        }
    }

    #[test]
    fn inline_exp_matches_libm() {
        let mut worst: f64 = 0.0;
        for i in 0..=100_000 {
            let a = 30.0 * i as f64 / 100_000.0;
            let rel = (exp_neg(a) - (-a).exp()).abs() / (-a).exp();
            worst = worst.max(rel);
        }
        assert!(worst < 5e-16, "relative error {worst}");
        assert!((exp_neg(700.0) / (-700f64).exp() - 1.0).abs() < 1e-15);
        assert_eq!(exp_neg(0.0), 1.0);
    }

    #[test]
    fn bad_parameters_are_errors() {
        let cs = CanonicalSystem::new(1.0).unwrap();
        assert_eq!(Basis::new(0, &cs, 1.0), Err(DmpError::NoBasisFunctions));
        assert!(Basis::new(3, &cs, f64::NAN).is_err());
        assert!(CanonicalSystem::new(-1.0).is_err());
        assert!(Basis::from_parts(vec![0.5, 0.9], vec![1.0, 1.0]).is_err());
    }
}
