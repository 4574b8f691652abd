//! Skills: coupled DQ-DMPs and the decoupled baseline, learned from demonstrations of one or
//! more arms, stored as serde values and replayed open-loop or step by step.
//!
//! # The coupled DQ-DMP (paper eq. 10-12)
//! The state of each arm is the screw displacement to its goal,
//!
//! ```text
//! ϑ = 2 ln(x_g* x) = (θ l, d l + θ m)        (goal frame; angular part first),
//! ```
//!
//! driven to 0 by a 6-D copy of eq. 5 (goal 0, start ϑ0 = 2 ln(x_g* x0)), and mapped back to
//! a pose by `x = x_g exp(ϑ/2)` ([`Udq::from_twist`]). The goal frame is fixed during a
//! movement, so ϑ lives in one vector space, eq. 5 is exactly linear in it, and learning
//! (which differentiates the demonstrated ϑ) and rollout (which integrates it) use the same
//! representation: a demonstration is reproduced up to the basis-function fit.
//!
//! Relation to the paper's `ϑ_p = ln(x_t* x_g)` (eq. 12): since `x_g* x_t = (x_t* x_g)⁻¹` and
//! the screw logarithm of an inverse is the negated logarithm, `ϑ = −2 ϑ_p` *as pure dual
//! quaternions*: the same screw axis (a screw leaves its own axis invariant, so its Plücker
//! coordinates read the same in the current and in the goal frame), the same angle and
//! translation, opposite direction, and the factor 2 of the twist convention. The term
//! `K(g − x)` of eq. 5 is therefore `K (0 − ϑ) = 2K ϑ_p`, which is eq. 10. The difference
//! between the two is in the dynamics: the paper's displacement is re-expressed in the moving
//! current frame, ours in the fixed goal frame; for a motion about a fixed axis both describe
//! the same screw at every instant, and for general motions ours is the one whose time
//! derivative is a plain vector derivative.
//!
//! The logarithm is taken continuously along the demonstration (the sign of `x_g* x` is kept
//! continuous, starting from the goal, and the raw logarithm of that representative is used),
//! so a demonstration that turns by more than π relative to its goal is learned as shown.
//!
//! # The decoupled baseline
//! Three position DMPs (eq. 5 on x, y, z) and the quaternion DMP of Ude et al. (2014) on
//! `e = 2 log(g ∘ q̄)` ([`QuaternionSystem`]), with the same K, D, N and α_s, so that a
//! comparison of the two is fair. Gains are always given as 6-vectors ordered angular (or
//! rotation) first, then linear (position): `[ωx ωy ωz vx vy vz]`.
//!
//! # Learning
//! Times are taken relative to each arm's first sample; the skill's duration T is the
//! longest arm's, and one canonical system and one basis serve all arms. Derivatives come
//! from [`crate::demo::derivatives`]; the target forcing term at τ = 1 is
//! `f = (ẍ + D ẋ)/K + (x − g) + (g − x0) s` per dimension (eq. 5 solved for f). Weights are
//! fitted by [`Fit::LeastSquares`] (the default) or [`Fit::Lwr`].
//!
//! Regularised least squares is the default because it minimises the error of the forcing
//! term the rollout actually uses, the *normalised* mixture `Σψθs/Σψ`, so it reproduces a
//! demonstration best, most visibly at small N. Locally weighted regression fits each
//! kernel on its own and ignores their overlap (it is the incremental, classic choice, kept
//! for comparison). The ridge term `λ · mean(diag ΦᵀΦ)` (λ = 1e-8 by default) only keeps
//! kernels with no samples under them (sparse or short demonstrations) at zero weight.
//! The normal equations are banded ([`crate::basis::PSI_CUTOFF`]), so learning costs
//! O(samples) and a 500 s demonstration costs 100 times a 5 s one.
//!
//! # Rollout
//! [`Runner`] integrates all arms under one canonical system with an allocation-free
//! [`Runner::step`]; [`Skill::rollout`] runs it open loop over a time grid. Temporal scaling
//! τ (τ = 2: twice as long, same path), new starts and new goals are options; the forcing
//! term keeps its shape in the goal frame (coupled) or in world axes (decoupled). Moving both
//! starts and goals of a coupled skill by one rigid transform T moves every arm's trajectory
//! by exactly T (the paper's *moveStart*), because ϑ0 = 2 ln((T x_g)* T x0) = 2 ln(x_g* x0).
//! Rollouts start at rest.

use crate::DmpError;
use crate::basis::{Basis, CanonicalSystem, PSI_CUTOFF, check_positive, exp_neg};
use crate::demo::{Demonstration, derivatives};
use crate::transform::{
    Gains, QuaternionSystem, StepCoefficients, TransformationSystem, drive, quat_exp2, quat_log2,
};
use dqdmp_dq::nalgebra::{DMatrix, Quaternion, SVector, UnitQuaternion, Vector3, Vector4, Vector6};
use dqdmp_dq::{DqLog, Twist, Udq};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Current version of the [`Skill`] format.
pub const SKILL_FORMAT_VERSION: u32 = 1;

/// Most steps of one [`Skill::rollout`]: beyond this the sample count is not even a sane
/// integer, let alone an allocation (callers bound their durations far below it).
pub const MAX_ROLLOUT_STEPS: f64 = 1e10;

/// Default ridge factor of [`Fit::LeastSquares`].
pub const DEFAULT_LAMBDA: f64 = 1e-8;

/// Which movement primitive a skill uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The coupled DQ-DMP on the screw displacement (the paper's method).
    Coupled,
    /// Position DMP + quaternion DMP (the conventional baseline).
    Decoupled,
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Coupled => "coupled",
            Self::Decoupled => "decoupled",
        })
    }
}

impl FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "coupled" => Ok(Self::Coupled),
            "decoupled" => Ok(Self::Decoupled),
            other => Err(format!(
                "unknown method {other:?} (expected coupled|decoupled)"
            )),
        }
    }
}

/// How the basis-function weights are estimated.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fit {
    /// Regularised least squares on the normalised mixture (default; see the module docs).
    LeastSquares {
        /// Ridge factor relative to the mean diagonal of ΦᵀΦ.
        lambda: f64,
    },
    /// Locally weighted regression, one kernel at a time.
    Lwr,
}

impl Default for Fit {
    fn default() -> Self {
        Self::LeastSquares {
            lambda: DEFAULT_LAMBDA,
        }
    }
}

/// What to learn and how.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LearnConfig {
    /// Coupled or decoupled.
    pub method: Method,
    /// Number of basis functions N (≥ 1).
    pub basis: usize,
    /// Stiffness per dimension, `[angular ×3, linear ×3]`.
    pub k: [f64; 6],
    /// Damping per dimension; `None`: critical, `2√K`.
    pub d: Option<[f64; 6]>,
    /// Phase decay α_s; `None`: `ln(100) / T`, so the phase ends at 0.01 whatever the
    /// demonstration's length T.
    pub alpha_s: Option<f64>,
    /// Weight estimation.
    pub fit: Fit,
    /// Measure the reproduction error (an open-loop rollout at the demonstration's sample
    /// times, about as costly as the fit itself) into [`TrainingError`]; when false its
    /// position and orientation fields are NaN.
    pub evaluate: bool,
}

impl Default for LearnConfig {
    fn default() -> Self {
        Self {
            method: Method::Coupled,
            basis: 50,
            k: [100.0; 6],
            d: None,
            alpha_s: None,
            fit: Fit::default(),
            evaluate: true,
        }
    }
}

impl LearnConfig {
    /// The same stiffness in all six dimensions.
    pub fn with_k(mut self, k: f64) -> Self {
        self.k = [k; 6];
        self
    }

    fn gains(&self) -> Result<Gains<6>, DmpError> {
        let k = Vector6::from(self.k);
        match self.d {
            Some(d) => Gains::new(k, Vector6::from(d)),
            None => Gains::from_stiffness(k),
        }
    }
}

/// How well a skill reproduces its demonstration (open-loop rollout at τ = 1, compared at
/// the demonstration's own sample times).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainingError {
    /// Largest position error (m); NaN (stored as `null`) when not evaluated.
    #[serde(with = "nan_as_none")]
    pub max_pos_err_m: f64,
    /// Largest orientation error (rad); NaN (stored as `null`) when not evaluated.
    #[serde(with = "nan_as_none")]
    pub max_rot_err_rad: f64,
    /// RMS error of the fitted forcing term over all samples and dimensions.
    pub forcing_rms: f64,
}

/// NaN is stored as "none" (`null` in JSON, which has no NaN), so a skill learned without
/// evaluation still round-trips.
mod nan_as_none {
    use serde::{Deserialize, Deserializer, Serializer};

    pub(super) fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_nan() {
            s.serialize_none()
        } else {
            s.serialize_some(v)
        }
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// One arm of a skill.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArmSkill {
    /// Arm name (`arm`, or `left`/`right` for two arms).
    pub name: String,
    /// Demonstrated start pose.
    pub start: Udq,
    /// Demonstrated goal pose.
    pub goal: Udq,
    /// The learned start displacement: ϑ0 (coupled) or `[e0, x0 − g]` (decoupled). It fixes
    /// which way round a rotation goes when a new start or goal is given.
    pub start_error: [f64; 6],
    /// Weights θ_i, one row of six per basis function (same order as the gains).
    pub weights: Vec<[f64; 6]>,
    /// Reproduction error of the demonstration.
    pub training_error: TrainingError,
}

/// A learned skill: everything needed to replay it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Skill {
    /// Format version ([`SKILL_FORMAT_VERSION`]).
    pub version: u32,
    /// Coupled or decoupled.
    pub method: Method,
    /// How the weights were fitted.
    pub fit: Fit,
    /// Stiffness per dimension `[angular ×3, linear ×3]`.
    pub k: [f64; 6],
    /// Damping per dimension.
    pub d: [f64; 6],
    /// Phase decay α_s (1/s at τ = 1).
    pub alpha_s: f64,
    /// Basis functions shared by all arms.
    pub basis: Basis,
    /// Demonstrated duration T (s); a rollout at τ lasts τ T.
    pub duration: f64,
    /// Per-arm data; all arms share one canonical system.
    pub arms: Vec<ArmSkill>,
}

/// Options of a rollout.
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutOptions {
    /// Temporal scaling τ (1: as demonstrated, 2: twice as long).
    pub tau: f64,
    /// Time step (s).
    pub dt: f64,
    /// New start per arm (`None`: the demonstrated starts).
    pub starts: Option<Vec<Udq>>,
    /// New goal per arm (`None`: the demonstrated goals).
    pub goals: Option<Vec<Udq>>,
    /// Length of the rollout (s); `None`: τ T.
    pub duration: Option<f64>,
}

impl Default for RolloutOptions {
    fn default() -> Self {
        Self {
            tau: 1.0,
            dt: 1e-3,
            starts: None,
            goals: None,
            duration: None,
        }
    }
}

/// An open-loop rollout: poses per arm on a time grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    /// Times from 0 (s).
    pub t: Vec<f64>,
    /// `arms[a][n]`: arm `a`'s pose at `t[n]`.
    pub arms: Vec<Vec<Udq>>,
}

struct ArmTargets {
    s: Vec<f64>,
    f: Vec<Vector6<f64>>,
    start_error: Vector6<f64>,
}

fn check_fit(fit: &Fit) -> Result<(), DmpError> {
    if let Fit::LeastSquares { lambda } = *fit
        && !(lambda.is_finite() && lambda >= 0.0)
    {
        return Err(DmpError::InvalidParameter {
            name: "lambda",
            value: lambda,
            reason: "must be finite and >= 0",
        });
    }
    Ok(())
}

fn default_names(n: usize) -> Vec<String> {
    match n {
        1 => vec!["arm".into()],
        2 => vec!["left".into(), "right".into()],
        _ => (0..n).map(|i| format!("arm{i}")).collect(),
    }
}

/// The sign of `p` continuous with `reference` (same pose, nearer representative).
pub(crate) fn continuous(p: Udq, reference: &Quaternion<f64>) -> Udq {
    if p.real().dot(reference) < 0.0 {
        p.negated()
    } else {
        p
    }
}

/// `2 ln p` of this representative (θ in [0, 2π)); the principal log where that is undefined.
pub(crate) fn twist_raw(p: &Udq) -> Vector6<f64> {
    p.log_raw()
        .map(|l| l.to_twist())
        .unwrap_or_else(|_| p.to_twist())
        .to_vector6()
}

fn phases(demo: &Demonstration, cs: &CanonicalSystem) -> (Vec<f64>, Vec<f64>) {
    let t0 = demo.times()[0];
    let t: Vec<f64> = demo.times().iter().map(|t| t - t0).collect();
    // The phase exp(−α_s t) by the inlined exponential (within 2 ulp of libm's, and one
    // libm call per sample was a tenth of learning); t ≥ 0 here.
    let s = t.iter().map(|&t| exp_neg(cs.alpha_s * t)).collect();
    (t, s)
}

fn coupled_targets(demo: &Demonstration, gains: &Gains<6>, cs: &CanonicalSystem) -> ArmTargets {
    let poses = demo.poses();
    let n = poses.len();
    let gc = demo.goal().conj();
    let mut theta = vec![Vector6::zeros(); n];
    let mut reference = Quaternion::identity();
    for i in (0..n).rev() {
        let p = continuous(gc * poses[i], &reference);
        theta[i] = twist_raw(&p);
        reference = *p.real();
    }
    let (t, s) = phases(demo, cs);
    let (v, a) = derivatives(&t, &theta);
    let th0 = theta[0];
    let f = (0..n)
        .map(|i| {
            (a[i] + gains.d.component_mul(&v[i])).component_div(&gains.k) + theta[i] - th0 * s[i]
        })
        .collect();
    ArmTargets {
        s,
        f,
        start_error: th0,
    }
}

fn quat_vec4(q: &Quaternion<f64>) -> Vector4<f64> {
    Vector4::new(q.w, q.i, q.j, q.k)
}

fn vec4_quat(v: &Vector4<f64>) -> Quaternion<f64> {
    Quaternion::new(v[0], v[1], v[2], v[3])
}

fn decoupled_targets(demo: &Demonstration, gains: &Gains<6>, cs: &CanonicalSystem) -> ArmTargets {
    let poses = demo.poses();
    let n = poses.len();
    let pos: Vec<Vector3<f64>> = poses.iter().map(Udq::translation).collect();
    // Orientations with a continuous sign, anchored at the goal, so e ends at exactly 0.
    let mut quats = vec![Vector4::zeros(); n];
    let mut reference = *poses[n - 1].real();
    for i in (0..n).rev() {
        let mut q = *poses[i].real();
        if q.dot(&reference) < 0.0 {
            q = -q;
        }
        quats[i] = quat_vec4(&q);
        reference = q;
    }
    let g = vec4_quat(&quats[n - 1]);
    let (t, s) = phases(demo, cs);
    let (qd, qdd) = derivatives(&t, &quats);
    let (pd, pdd) = derivatives(&t, &pos);
    let e: Vec<Vector3<f64>> = quats
        .iter()
        .map(|q| quat_log2(&(g * vec4_quat(q).conjugate())))
        .collect();
    let (e0, p0, pg) = (e[0], pos[0], pos[n - 1]);
    let (kr, dr) = (gains.k.fixed_rows::<3>(0), gains.d.fixed_rows::<3>(0));
    let (kp, dp) = (gains.k.fixed_rows::<3>(3), gains.d.fixed_rows::<3>(3));
    let f = (0..n)
        .map(|i| {
            let q = vec4_quat(&quats[i]);
            let q1 = vec4_quat(&qd[i]);
            let q2 = vec4_quat(&qdd[i]);
            // q̇ = ½ ω q  ⇒  ω = 2 q̇ q̄ and ω̇ = 2 (q̈ q̄ + q̇ q̄̇).
            let w = (q1 * q.conjugate()).imag() * 2.0;
            let wd = (q2 * q.conjugate() + q1 * q1.conjugate()).imag() * 2.0;
            let fr = (wd + dr.component_mul(&w)).component_div(&kr) - e[i] + e0 * s[i];
            let fp = (pdd[i] + dp.component_mul(&pd[i])).component_div(&kp) + pos[i] - pg
                + (pg - p0) * s[i];
            Vector6::new(fr.x, fr.y, fr.z, fp.x, fp.y, fp.z)
        })
        .collect();
    let se = p0 - pg;
    ArmTargets {
        s,
        f,
        start_error: Vector6::new(e0.x, e0.y, e0.z, se.x, se.y, se.z),
    }
}

/// One arm's weights (a row of six per basis function) and its forcing RMS.
type FittedArm = (Vec<[f64; 6]>, f64);

/// The regressors of every sample, computed once and stored by *kernel*: `values[i]` holds
/// `φ_i(s_n)` for the samples `n = start[i], start[i] + 1, …` where kernel `i` is active.
///
/// Why columns: the phase decreases along a demonstration, so each kernel is active on one
/// contiguous run of samples. Then `ΦᵀΦ` is a band of dot products of contiguous slices and
/// `ΦᵀF` a sum over one run per kernel: tight loops that accumulate in registers, with half
/// the work of per-sample outer products (only `j ≥ i` is computed).
struct KernelColumns {
    start: Vec<usize>,
    values: Vec<Vec<f64>>,
}

impl KernelColumns {
    /// Kernel by kernel: each kernel's run of samples is found by bisection (its argument
    /// falls while the phase approaches its centre and rises after) and evaluated in one
    /// contiguous, vectorisable loop, with no per-sample window search. The kernels are
    /// summed per sample in ascending order and scaled by `s / Σψ`, exactly as
    /// [`Basis::regressors`] does, so learning and rollout see the same regressors.
    fn new(basis: &Basis, s: &[f64]) -> Self {
        let (centres, widths) = (basis.centres(), basis.widths());
        let nb = centres.len();
        let mut sum = vec![0.0; s.len()];
        let mut start = Vec::with_capacity(nb);
        let mut values = Vec::with_capacity(nb);
        for (&c, &h) in centres.iter().zip(widths) {
            let arg = |sn: f64| {
                let d = sn - c;
                h * d * d
            };
            let mid = s.partition_point(|&sn| sn > c);
            let lo = s[..mid].partition_point(|&sn| arg(sn) > PSI_CUTOFF);
            let hi = mid + s[mid..].partition_point(|&sn| arg(sn) <= PSI_CUTOFF);
            // Arguments first, then a branch-free exponential pass that vectorises.
            let mut col: Vec<f64> = s[lo..hi].iter().map(|&sn| arg(sn)).collect();
            for v in &mut col {
                *v = exp_neg(*v);
            }
            for (acc, v) in sum[lo..hi].iter_mut().zip(&col) {
                *acc += v;
            }
            start.push(lo);
            values.push(col);
        }
        if sum.iter().any(|&t| t <= 0.0) || s.windows(2).any(|w| w[1] > w[0]) {
            // A sample beyond every kernel's support (or a phase that is not decreasing):
            // the per-sample path handles it as the rollout does.
            return Self::by_sample(basis, s);
        }
        let scale: Vec<f64> = s.iter().zip(&sum).map(|(sn, t)| sn / t).collect();
        for (&n0, col) in start.iter().zip(&mut values) {
            for (v, k) in col.iter_mut().zip(&scale[n0..]) {
                *v *= k;
            }
        }
        Self { start, values }
    }

    /// The same columns from [`Basis::regressors_from`] sample by sample.
    fn by_sample(basis: &Basis, s: &[f64]) -> Self {
        let nb = basis.len();
        let mut phi = vec![0.0; nb];
        let mut start = vec![0; nb];
        let mut values: Vec<Vec<f64>> = vec![Vec::new(); nb];
        let mut hint = 0;
        for (n, &sn) in s.iter().enumerate() {
            let (r, h) = basis.regressors_from(sn, hint, &mut phi);
            hint = h;
            for i in r {
                let col = &mut values[i];
                if col.is_empty() {
                    start[i] = n;
                } else if start[i] + col.len() != n {
                    // Not contiguous: pad the gap with exact zeros.
                    col.resize(n - start[i], 0.0);
                }
                col.push(phi[i]);
            }
        }
        Self { start, values }
    }

    /// Kernel `i`'s samples as `(first sample, values)`.
    fn column(&self, i: usize) -> (usize, &[f64]) {
        (self.start[i], &self.values[i])
    }
}

/// Weights and the forcing RMS of each arm in a group of arms sampled at the same times
/// (so they share the regressors and, for least squares, the normal matrix).
fn fit_weights(
    basis: &Basis,
    s: &[f64],
    targets: &[&[Vector6<f64>]],
    fit: &Fit,
) -> Result<Vec<FittedArm>, DmpError> {
    let nb = basis.len();
    let na = targets.len();
    let cols_phi = KernelColumns::new(basis, s);
    let mut weights = vec![vec![[0.0; 6]; nb]; na];
    match *fit {
        Fit::LeastSquares { lambda } => {
            // Normal equations (ΦᵀΦ + λ̄ I) W = Φᵀ F, accumulated on the band each sample
            // touches; one matrix for all arms, one right-hand side column per arm dimension.
            let cols = 6 * na;
            let (ata, atb) = normal_equations(&cols_phi, targets);
            let mut a = DMatrix::from_row_slice(nb, nb, &ata);
            let mean_diag = a.diagonal().mean();
            let ridge = lambda * mean_diag.max(f64::MIN_POSITIVE);
            for i in 0..nb {
                a[(i, i)] += ridge;
            }
            let b = DMatrix::from_row_slice(nb, cols, &atb);
            let chol = a.cholesky().ok_or(DmpError::Regression)?;
            let w = chol.solve(&b);
            for (arm, wa) in weights.iter_mut().enumerate() {
                for (i, row) in wa.iter_mut().enumerate() {
                    for d in 0..6 {
                        row[d] = w[(i, 6 * arm + d)];
                    }
                }
            }
        }
        Fit::Lwr => {
            let mut psi = vec![0.0; nb];
            let mut num = vec![vec![[0.0; 6]; nb]; na];
            let mut den = vec![0.0; nb];
            for (n, &sn) in s.iter().enumerate() {
                for i in basis.kernels(sn, &mut psi) {
                    let ws = psi[i] * sn;
                    den[i] += ws * sn;
                    for (arm, f) in targets.iter().enumerate() {
                        for d in 0..6 {
                            num[arm][i][d] += ws * f[n][d];
                        }
                    }
                }
            }
            let empty = den.iter().filter(|&&d| d <= f64::MIN_POSITIVE).count();
            if empty > 0 {
                tracing::warn!(
                    empty,
                    "LWR: basis functions without samples keep zero weight"
                );
            }
            for (wa, na) in weights.iter_mut().zip(&num) {
                for i in 0..nb {
                    if den[i] > f64::MIN_POSITIVE {
                        for d in 0..6 {
                            wa[i][d] = na[i][d] / den[i];
                        }
                    }
                }
            }
        }
    }
    let mut out = Vec::with_capacity(na);
    for (wa, f) in weights.into_iter().zip(targets) {
        if wa.iter().flatten().any(|w| !w.is_finite()) {
            return Err(DmpError::Regression);
        }
        // The fitted forcing term at every sample, accumulated kernel by kernel.
        let mut fhat = vec![[0.0; 6]; f.len()];
        for (i, w) in wa.iter().enumerate() {
            let (n0, phi) = cols_phi.column(i);
            for (fh, &p) in fhat[n0..n0 + phi.len()].iter_mut().zip(phi) {
                for d in 0..6 {
                    fh[d] += p * w[d];
                }
            }
        }
        let mut sq = 0.0;
        for (fh, fnn) in fhat.iter().zip(f.iter()) {
            sq += (Vector6::from(*fh) - fnn).norm_squared();
        }
        let rms = (sq / (6 * f.len()) as f64).sqrt();
        out.push((wa, rms));
    }
    Ok(out)
}

/// `ΦᵀΦ` (row-major `nb × nb`) and `ΦᵀF` (row-major `nb × 6·arms`) from the kernel columns.
fn normal_equations(cols: &KernelColumns, targets: &[&[Vector6<f64>]]) -> (Vec<f64>, Vec<f64>) {
    let nb = cols.values.len();
    let mut ata = vec![0.0; nb * nb];
    for i in 0..nb {
        let (ni, pi) = cols.column(i);
        let end_i = ni + pi.len();
        for j in i..nb {
            let (nj, pj) = cols.column(j);
            // Later kernels start later: once one starts after kernel i's run, all do.
            if nj >= end_i && !pj.is_empty() {
                break;
            }
            let (lo, hi) = (ni.max(nj), end_i.min(nj + pj.len()));
            if lo >= hi {
                continue;
            }
            let dot = dot(&pi[lo - ni..hi - ni], &pj[lo - nj..hi - nj]);
            ata[i * nb + j] = dot;
            ata[j * nb + i] = dot;
        }
    }
    let mut atb = vec![vec![[0.0; 6]; nb]; targets.len()];
    for (rows, f) in atb.iter_mut().zip(targets) {
        for (i, row) in rows.iter_mut().enumerate() {
            let (n0, phi) = cols.column(i);
            let mut acc = [0.0; 6];
            for (&p, fnn) in phi.iter().zip(&f[n0..]) {
                for d in 0..6 {
                    acc[d] += p * fnn[d];
                }
            }
            *row = acc;
        }
    }
    (ata, interleave(&atb))
}

/// `Σ a_k b_k` in four interleaved partial sums (so the loop vectorises and pipelines).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    (acc[0] + acc[2]) + (acc[1] + acc[3]) + tail
}

/// Per-arm `nb × 6` right-hand sides as one row-major `nb × 6·arms` matrix.
fn interleave(per_arm: &[Vec<[f64; 6]>]) -> Vec<f64> {
    let nb = per_arm.first().map_or(0, Vec::len);
    let mut out = Vec::with_capacity(nb * 6 * per_arm.len());
    for i in 0..nb {
        for arm in per_arm {
            out.extend_from_slice(&arm[i]);
        }
    }
    out
}

/// `Σ_a φ_a θ_{lo + a}` over an active window `phi` starting at basis index `lo`.
#[inline]
fn forcing(weights: &[[f64; 6]], phi: &[f64], lo: usize) -> Vector6<f64> {
    let mut f = [0.0; 6];
    for (p, w) in phi.iter().zip(&weights[lo..]) {
        for d in 0..6 {
            f[d] += p * w[d];
        }
    }
    Vector6::from(f)
}

impl Skill {
    /// Learns a skill from one demonstration per arm (one canonical system for all).
    pub fn learn(demos: &[Demonstration], config: &LearnConfig) -> Result<Self, DmpError> {
        if demos.is_empty() {
            return Err(DmpError::ArmCount {
                what: "demonstrations",
                expected: 1,
                got: 0,
            });
        }
        if config.basis == 0 {
            return Err(DmpError::NoBasisFunctions);
        }
        let gains = config.gains()?;
        check_fit(&config.fit)?;
        let duration = demos
            .iter()
            .map(Demonstration::duration)
            .fold(0.0, f64::max);
        let shortest = demos
            .iter()
            .map(Demonstration::duration)
            .fold(f64::INFINITY, f64::min);
        if shortest < 0.99 * duration {
            tracing::warn!(
                shortest,
                longest = duration,
                "arm demonstrations differ in length; all share one phase of the longest"
            );
        }
        let alpha_s = match config.alpha_s {
            Some(a) => a,
            None => 100f64.ln() / duration,
        };
        let cs = CanonicalSystem::new(alpha_s)?;
        let basis = Basis::new(config.basis, &cs, duration)?;
        let targets: Vec<ArmTargets> = demos
            .iter()
            .map(|demo| match config.method {
                Method::Coupled => coupled_targets(demo, &gains, &cs),
                Method::Decoupled => decoupled_targets(demo, &gains, &cs),
            })
            .collect();
        // Arms recorded together (one QTM file, one filter clock) share sample times, hence
        // regressors and normal matrix: fit them as one group.
        let mut fitted: Vec<Option<FittedArm>> = vec![None; demos.len()];
        for a in 0..demos.len() {
            if fitted[a].is_some() {
                continue;
            }
            let group: Vec<usize> = (a..demos.len())
                .filter(|&b| fitted[b].is_none() && demos[b].times() == demos[a].times())
                .collect();
            let fs: Vec<&[Vector6<f64>]> = group.iter().map(|&b| targets[b].f.as_slice()).collect();
            let results = fit_weights(&basis, &targets[a].s, &fs, &config.fit)?;
            for (b, r) in group.into_iter().zip(results) {
                fitted[b] = Some(r);
            }
        }
        let names = default_names(demos.len());
        let mut arms = Vec::with_capacity(demos.len());
        for ((demo, name), (t, fit)) in demos.iter().zip(names).zip(targets.iter().zip(fitted)) {
            let (weights, forcing_rms) = fit.ok_or(DmpError::Regression)?;
            arms.push(ArmSkill {
                name,
                start: demo.start(),
                goal: demo.goal(),
                start_error: t.start_error.into(),
                weights,
                training_error: TrainingError {
                    forcing_rms,
                    ..TrainingError::default()
                },
            });
        }
        let mut skill = Self {
            version: SKILL_FORMAT_VERSION,
            method: config.method,
            fit: config.fit,
            k: gains.k.into(),
            d: gains.d.into(),
            alpha_s,
            basis,
            duration,
            arms,
        };
        let errors = if config.evaluate {
            skill.reproduction_error(demos)?
        } else {
            vec![(f64::NAN, f64::NAN); demos.len()]
        };
        for (arm, (pos, rot)) in skill.arms.iter_mut().zip(errors) {
            arm.training_error.max_pos_err_m = pos;
            arm.training_error.max_rot_err_rad = rot;
        }
        Ok(skill)
    }

    /// Checks internal consistency (after loading from outside).
    pub fn validate(&self) -> Result<(), DmpError> {
        if self.version != SKILL_FORMAT_VERSION {
            return Err(DmpError::InvalidSkill(format!(
                "format version {} (this build reads {SKILL_FORMAT_VERSION})",
                self.version
            )));
        }
        if self.arms.is_empty() {
            return Err(DmpError::InvalidSkill("no arms".into()));
        }
        Gains::new(Vector6::from(self.k), Vector6::from(self.d))?;
        check_positive("alpha_s", self.alpha_s)?;
        check_positive("duration", self.duration)?;
        check_fit(&self.fit)?;
        for arm in &self.arms {
            if arm.weights.len() != self.basis.len() {
                return Err(DmpError::InvalidSkill(format!(
                    "arm {:?} has {} weight rows for {} basis functions",
                    arm.name,
                    arm.weights.len(),
                    self.basis.len()
                )));
            }
            if arm
                .weights
                .iter()
                .flatten()
                .chain(&arm.start_error)
                .any(|w| !w.is_finite())
            {
                return Err(DmpError::InvalidSkill(format!(
                    "arm {:?} has non-finite weights",
                    arm.name
                )));
            }
        }
        Ok(())
    }

    /// The stiffness/damping as gains.
    pub fn gains(&self) -> Result<Gains<6>, DmpError> {
        Gains::new(Vector6::from(self.k), Vector6::from(self.d))
    }

    /// The canonical system.
    pub fn canonical(&self) -> CanonicalSystem {
        CanonicalSystem {
            alpha_s: self.alpha_s,
        }
    }

    /// An online runner at the demonstrated starts and goals.
    pub fn runner(&self, tau: f64) -> Result<Runner, DmpError> {
        Runner::new(self, tau, None, None)
    }

    /// Open-loop rollout on the grid `0, dt, 2dt, …` up to the duration (the last step is
    /// shortened to land on it).
    pub fn rollout(&self, opts: &RolloutOptions) -> Result<Trajectory, DmpError> {
        check_positive("dt", opts.dt)?;
        let mut runner = Runner::new(
            self,
            opts.tau,
            opts.starts.as_deref(),
            opts.goals.as_deref(),
        )?;
        let duration = opts.duration.unwrap_or(self.duration * opts.tau);
        check_positive("duration", duration)?;
        let steps = duration / opts.dt * (1.0 + 1e-12);
        if !(steps < MAX_ROLLOUT_STEPS) {
            return Err(DmpError::InvalidParameter {
                name: "duration",
                value: duration,
                reason: "is more than 1e10 steps of dt",
            });
        }
        let full = steps.floor() as usize;
        let n = if (full as f64 * opts.dt - duration).abs() < 1e-9 * opts.dt.max(duration) {
            full + 1
        } else {
            full + 2
        };
        // A failed allocation aborts the process; a rollout too long for memory is an error.
        let reserve = |v: &mut Vec<Udq>| v.try_reserve_exact(n);
        let mut t: Vec<f64> = Vec::new();
        let mut arms: Vec<Vec<Udq>> = (0..self.arms.len()).map(|_| Vec::new()).collect();
        if t.try_reserve_exact(n).is_err() || arms.iter_mut().any(|a| reserve(a).is_err()) {
            return Err(DmpError::InvalidParameter {
                name: "duration",
                value: duration,
                reason: "the rollout does not fit in memory at this dt",
            });
        }
        t.push(0.0);
        for (a, p) in arms.iter_mut().zip(runner.poses()) {
            a.push(*p);
        }
        for k in 1..n {
            // Exactly dt per step (so the step constants are reused), the last one shortened
            // to land on the duration; times are k·dt, not an accumulated sum.
            let tk = (k as f64 * opts.dt).min(duration);
            let h = if k + 1 == n {
                tk - (k - 1) as f64 * opts.dt
            } else {
                opts.dt
            };
            runner.step(h);
            t.push(tk);
            for (a, p) in arms.iter_mut().zip(runner.poses()) {
                a.push(*p);
            }
        }
        Ok(Trajectory { t, arms })
    }

    /// Per arm, the largest position (m) and orientation (rad) error of an open-loop rollout
    /// at τ = 1 against `demos`, compared at each demonstration's own sample times (relative
    /// to its first), integrating with steps of at most 1 ms in between.
    pub fn reproduction_error(&self, demos: &[Demonstration]) -> Result<Vec<(f64, f64)>, DmpError> {
        Ok(self
            .reproduction_errors(demos)?
            .into_iter()
            .map(|e| (e.position_max_m, e.rotation_max_rad))
            .collect())
    }

    /// As [`Skill::reproduction_error`], with the RMS errors too. Memory is O(samples): the
    /// runner is stepped from sample time to sample time, no trajectory is stored, so a
    /// demonstration with few samples over a long span costs its span in steps only.
    pub fn reproduction_errors(
        &self,
        demos: &[Demonstration],
    ) -> Result<Vec<ReproductionError>, DmpError> {
        if demos.len() != self.arms.len() {
            return Err(DmpError::ArmCount {
                what: "demonstrations",
                expected: self.arms.len(),
                got: demos.len(),
            });
        }
        let mut runner = self.runner(1.0)?;
        // Every arm's sample times, merged, so one runner serves all arms.
        let mut events: Vec<(f64, usize, usize)> = demos
            .iter()
            .enumerate()
            .flat_map(|(a, d)| {
                let t0 = d.times()[0];
                d.times()
                    .iter()
                    .enumerate()
                    .map(move |(i, t)| (t - t0, a, i))
            })
            .collect();
        if demos.len() > 1 {
            // Stable: arms with equal times keep their order, already sorted ones stay put.
            events.sort_by(|x, y| x.0.total_cmp(&y.0));
        }
        let mut sums = vec![(0.0f64, 0.0f64); demos.len()];
        let mut err = vec![ReproductionError::default(); demos.len()];
        for (t, a, i) in events {
            let gap = t - runner.time();
            if gap > 0.0 {
                let steps = (gap / 1e-3).ceil().max(1.0);
                let h = gap / steps;
                for _ in 0..steps as usize {
                    runner.step(h);
                }
            }
            let (pos, rot) = pose_error(&runner.poses()[a], &demos[a].poses()[i]);
            let e = &mut err[a];
            e.position_max_m = e.position_max_m.max(pos);
            e.rotation_max_rad = e.rotation_max_rad.max(rot);
            sums[a].0 += pos * pos;
            sums[a].1 += rot * rot;
        }
        for ((e, (sp, sr)), d) in err.iter_mut().zip(sums).zip(demos) {
            let n = d.len().max(1) as f64;
            e.position_rms_m = (sp / n).sqrt();
            e.rotation_rms_rad = (sr / n).sqrt();
        }
        Ok(err)
    }
}

/// How far an open-loop rollout at τ = 1 is from one arm's demonstration, at its samples.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ReproductionError {
    /// RMS position error, m.
    pub position_rms_m: f64,
    /// Largest position error, m.
    pub position_max_m: f64,
    /// RMS rotation error, rad.
    pub rotation_rms_rad: f64,
    /// Largest rotation error, rad.
    pub rotation_max_rad: f64,
}

/// Position distance (m) and rotation angle (rad) between two poses.
pub fn pose_error(a: &Udq, b: &Udq) -> (f64, f64) {
    let pos = (a.translation() - b.translation()).norm();
    let q = a.real() * b.real().conjugate();
    let rot = 2.0 * q.imag().norm().atan2(q.w.abs());
    (pos, rot)
}

#[derive(Clone, Debug)]
enum ArmState {
    Coupled {
        ts: TransformationSystem<6>,
        goal: Udq,
        start_error: Vector6<f64>,
        r: Vector6<f64>,
    },
    Decoupled {
        pos: TransformationSystem<3>,
        rot: QuaternionSystem,
        goal_p: Vector3<f64>,
        goal_q: UnitQuaternion<f64>,
        start_error: Vector6<f64>,
        r_pos: Vector3<f64>,
        c_rot: Vector3<f64>,
    },
}

impl ArmState {
    fn new(method: Method, gains: &Gains<6>, arm: &ArmSkill, start: &Udq, goal: &Udq) -> Self {
        let learned = Vector6::from(arm.start_error);
        match method {
            Method::Coupled => {
                // Take the way round that the demonstration took.
                let reference = *Udq::from_twist(&Twist::from_vector6(&learned)).real();
                let th0 = twist_raw(&continuous(goal.conj() * *start, &reference));
                Self::Coupled {
                    ts: TransformationSystem::at_rest(*gains, th0),
                    goal: *goal,
                    start_error: th0,
                    r: Vector6::zeros(),
                }
            }
            Method::Decoupled => {
                let split = |v: &SVector<f64, 6>, o: usize| Vector3::new(v[o], v[o + 1], v[o + 2]);
                let g3 = |o| Gains::<3> {
                    k: split(&gains.k, o),
                    d: split(&gains.d, o),
                };
                let (q0, qg) = (start.rotation(), goal.rotation());
                let reference = *quat_exp2(&split(&learned, 0)).quaternion();
                let mut err = qg.quaternion() * q0.quaternion().conjugate();
                if err.dot(&reference) < 0.0 {
                    err = -err;
                }
                let e0 = quat_log2(&err);
                let (p0, pg) = (start.translation(), goal.translation());
                let se = p0 - pg;
                Self::Decoupled {
                    pos: TransformationSystem::at_rest(g3(3), p0),
                    rot: QuaternionSystem::with_reference(g3(0), q0, err),
                    goal_p: pg,
                    goal_q: qg,
                    start_error: Vector6::new(e0.x, e0.y, e0.z, se.x, se.y, se.z),
                    r_pos: Vector3::zeros(),
                    c_rot: Vector3::zeros(),
                }
            }
        }
    }

    fn set_drive(&mut self, s: f64, f: &Vector6<f64>) {
        match self {
            Self::Coupled { start_error, r, .. } => *r = coupled_drive(start_error, s, f),
            Self::Decoupled {
                goal_p,
                start_error,
                r_pos,
                c_rot,
                ..
            } => (*r_pos, *c_rot) = decoupled_drive(goal_p, start_error, s, f),
        }
    }

    fn step(&mut self, s1: f64, f1: &Vector6<f64>, c: &Coefficients) -> Udq {
        match self {
            Self::Coupled {
                ts,
                goal,
                start_error,
                r,
            } => {
                let r1 = coupled_drive(start_error, s1, f1);
                ts.step_with(&c.six, r, &r1);
                *r = r1;
                *goal * screw_exp(&ts.x)
            }
            Self::Decoupled {
                pos,
                rot,
                goal_p,
                goal_q,
                start_error,
                r_pos,
                c_rot,
            } => {
                let (rp, cr) = decoupled_drive(goal_p, start_error, s1, f1);
                pos.step_with(&c.three, r_pos, &rp);
                rot.step(goal_q, c_rot, &cr, c.tau, c.dt);
                *r_pos = rp;
                *c_rot = cr;
                Udq::from_rt(&rot.q, &pos.x)
            }
        }
    }
}

/// The pose offset `exp(ϑ/2)` of a screw displacement (the rollout's `x = x_g exp(ϑ/2)`).
#[inline]
pub(crate) fn screw_exp(theta: &Vector6<f64>) -> Udq {
    Udq::exp(&DqLog {
        a: Vector3::new(theta[0], theta[1], theta[2]) * 0.5,
        b: Vector3::new(theta[3], theta[4], theta[5]) * 0.5,
    })
}

/// The coupled drive towards ϑ = 0 at phase `s`: `r = 0 − (0 − ϑ0) s + f = ϑ0 s + f`.
#[inline]
fn coupled_drive(start_error: &Vector6<f64>, s: f64, f: &Vector6<f64>) -> Vector6<f64> {
    start_error * s + f
}

/// The decoupled drives at phase `s`: the position system's `r = g − (g − p0) s + f_p` and
/// the quaternion system's `−e0 s + f_r`.
#[inline]
fn decoupled_drive(
    goal_p: &Vector3<f64>,
    start_error: &Vector6<f64>,
    s: f64,
    f: &Vector6<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let e0 = Vector3::new(start_error[0], start_error[1], start_error[2]);
    let p0 = goal_p + Vector3::new(start_error[3], start_error[4], start_error[5]);
    let fr = Vector3::new(f[0], f[1], f[2]);
    let fp = Vector3::new(f[3], f[4], f[5]);
    (drive(goal_p, &p0, s, &fp), -e0 * s + fr)
}

/// Per-(τ, dt) constants of a step, recomputed only when `dt` changes.
#[derive(Clone, Copy, Debug)]
struct Coefficients {
    tau: f64,
    dt: f64,
    decay: f64,
    six: StepCoefficients<6>,
    three: StepCoefficients<3>,
}

impl Coefficients {
    fn new(cs: &CanonicalSystem, gains: &Gains<6>, tau: f64, dt: f64) -> Self {
        let pos = Gains::<3> {
            k: gains.k.fixed_rows::<3>(3).into_owned(),
            d: gains.d.fixed_rows::<3>(3).into_owned(),
        };
        Self {
            tau,
            dt,
            decay: cs.decay(dt, tau),
            six: gains.step_coefficients(tau, dt),
            three: pos.step_coefficients(tau, dt),
        }
    }
}

/// Online execution of a skill: all arms under one canonical system.
///
/// [`Runner::step`] is allocation-free: one kernel evaluation serves every arm.
#[derive(Clone, Debug)]
pub struct Runner {
    canonical: CanonicalSystem,
    basis: Basis,
    tau: f64,
    t: f64,
    s: f64,
    phi: Vec<f64>,
    weights: Vec<Vec<[f64; 6]>>,
    arms: Vec<ArmState>,
    poses: Vec<Udq>,
    gains: Gains<6>,
    coefficients: Coefficients,
    /// Where the kernel window was last found.
    hint: usize,
}

impl Runner {
    /// At rest at the starts (demonstrated or given), heading for the goals, time 0.
    pub fn new(
        skill: &Skill,
        tau: f64,
        starts: Option<&[Udq]>,
        goals: Option<&[Udq]>,
    ) -> Result<Self, DmpError> {
        skill.validate()?;
        check_positive("tau", tau)?;
        let n = skill.arms.len();
        for (what, list) in [("starts", starts), ("goals", goals)] {
            if let Some(l) = list {
                if l.len() != n {
                    return Err(DmpError::ArmCount {
                        what,
                        expected: n,
                        got: l.len(),
                    });
                }
                if let Some(i) = l.iter().position(|p| !p.is_finite()) {
                    return Err(DmpError::NonFinite { index: i, what });
                }
            }
        }
        let gains = skill.gains()?;
        let mut arms = Vec::with_capacity(n);
        for (i, arm) in skill.arms.iter().enumerate() {
            let start = starts.map_or(arm.start, |s| s[i]);
            let goal = goals.map_or(arm.goal, |g| g[i]);
            arms.push(ArmState::new(skill.method, &gains, arm, &start, &goal));
        }
        let poses = skill
            .arms
            .iter()
            .enumerate()
            .map(|(i, a)| starts.map_or(a.start, |s| s[i]))
            .collect();
        let mut runner = Self {
            canonical: skill.canonical(),
            basis: skill.basis.clone(),
            tau,
            t: 0.0,
            s: 1.0,
            phi: vec![0.0; skill.basis.len()],
            weights: skill.arms.iter().map(|a| a.weights.clone()).collect(),
            arms,
            poses,
            gains,
            coefficients: Coefficients::new(&skill.canonical(), &gains, tau, 1e-3),
            hint: 0,
        };
        let range = runner.basis.regressors(1.0, &mut runner.phi);
        for (arm, w) in runner.arms.iter_mut().zip(&runner.weights) {
            let f = forcing(w, &runner.phi[range.clone()], range.start);
            arm.set_drive(1.0, &f);
        }
        Ok(runner)
    }

    /// Advances every arm by `dt` seconds (any `dt > 0`; non-positive or non-finite `dt` is
    /// ignored). Allocation-free.
    pub fn step(&mut self, dt: f64) {
        if !(dt > 0.0 && dt.is_finite()) {
            return;
        }
        // Within 1e-9 relative the cached constants are reused: jitter of that size in a
        // fixed-rate loop's dt changes the step by far less than the integrator's error.
        if (dt - self.coefficients.dt).abs() > 1e-9 * dt {
            self.coefficients = Coefficients::new(&self.canonical, &self.gains, self.tau, dt);
        }
        let c = &self.coefficients;
        let s1 = self.s * c.decay;
        // One kernel evaluation for all arms: they share the canonical system.
        let (range, hint) = self.basis.regressors_from(s1, self.hint, &mut self.phi);
        self.hint = hint;
        let phi = &self.phi[range.clone()];
        for ((arm, w), pose) in self.arms.iter_mut().zip(&self.weights).zip(&mut self.poses) {
            let f = forcing(w, phi, range.start);
            *pose = arm.step(s1, &f, c);
        }
        self.s = s1;
        self.t += dt;
    }

    /// Current poses, one per arm.
    pub fn poses(&self) -> &[Udq] {
        &self.poses
    }

    /// Time since the start (s).
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Current phase s.
    pub fn phase(&self) -> f64 {
        self.s
    }

    /// Temporal scaling τ.
    pub fn tau(&self) -> f64 {
        self.tau
    }

    /// Arm `i`'s goal and screw displacement ϑ (coupled skills; `None` for decoupled ones).
    pub(crate) fn screw_state(&self, i: usize) -> Option<(Udq, Vector6<f64>)> {
        match self.arms.get(i)? {
            ArmState::Coupled { ts, goal, .. } => Some((*goal, ts.x)),
            ArmState::Decoupled { .. } => None,
        }
    }

    /// The stiffness and damping every arm runs with.
    pub(crate) fn gains(&self) -> &Gains<6> {
        &self.gains
    }
}
