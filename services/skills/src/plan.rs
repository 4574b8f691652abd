//! Planning an execution: the 1 kHz command stream of every arm (a twist-limited approach to
//! the start, the skill's rollout, a settling tail) and its check against the arm limits,
//! including the search for the smallest time scaling τ that passes.
//!
//! The check is the arm crate's own ([`dqdmp_panda::check_cartesian_rollout`]): the same
//! simulated controller, libfranka checks and IK the arm runs, from the arm's current joint
//! configuration, so a plan that passes here is accepted by the arm. The τ search first
//! bisects with the Cartesian finite-difference checks alone (cheap), then confirms with the
//! full check (which adds the joint limits through the IK) and steps τ up until that passes.

use crate::arms::ArmModel;
use crate::limits;
use dqdmp_dmp::feedback::{ClosedLoop, Feedback};
use dqdmp_dmp::skill::{RolloutOptions, Skill};
use dqdmp_dq::Udq;
use dqdmp_panda::checks::CartesianChecker;
use dqdmp_panda::{RolloutOptions as CheckOptions, Violation, check_cartesian_rollout};

/// Control period of the command stream, s.
pub const DT: f64 = dqdmp_skills_api::limits::CONTROL_PERIOD_S;

/// τ is searched on a grid of this many steps per unit (hundredths): the smallest passing τ
/// is a grid value, so the one a refusal names is exactly the one `"tau": "auto"` runs, prints
/// and round-trips through JSON.
pub const TAU_GRID: f64 = 100.0;

/// Largest τ the search tries.
pub const TAU_MAX: f64 = 50.0;

/// Limits of the approach to the start: a fraction of the Panda's Cartesian limits, so the
/// approach never is what makes a plan fail.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ApproachLimits {
    /// Translational speed, m/s.
    pub v: f64,
    /// Rotational speed, rad/s.
    pub w: f64,
    /// Translational acceleration, m/s².
    pub a: f64,
    /// Rotational acceleration, rad/s².
    pub alpha: f64,
    /// Translational jerk, m/s³.
    pub j: f64,
    /// Rotational jerk, rad/s³.
    pub jr: f64,
}

impl Default for ApproachLimits {
    fn default() -> Self {
        Self {
            v: 0.15,
            w: 0.4,
            a: 0.5,
            alpha: 1.0,
            j: 20.0,
            jr: 40.0,
        }
    }
}

/// Peaks of s', s'', s''' of the quintic blend `10u³ − 15u⁴ + 6u⁵` on [0, 1].
const QUINTIC_PEAKS: (f64, f64, f64) = (1.875, 5.773_502_691_896_258, 60.0);

fn quintic(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
}

/// The path "lengths" of the screw motion from `a` to `b`: the largest translational speed
/// along u ∈ [0, 1] (m per unit u, sampled: a screw path is not a straight line) and the
/// rotation angle.
fn screw_extent(a: &Udq, b: &Udq) -> (f64, f64) {
    const N: usize = 64;
    let mut max_v = 0.0_f64;
    let mut prev = a.translation();
    for i in 1..=N {
        let p = a.sclerp(b, i as f64 / N as f64).translation();
        max_v = max_v.max((p - prev).norm() * N as f64);
        prev = p;
    }
    let (_, rot) = dqdmp_dmp::skill::pose_error(a, b);
    (max_v, rot)
}

/// Duration of the quintic screw approach from `a` to `b` within `lim` (0 when already there).
pub fn approach_duration(a: &Udq, b: &Udq, lim: &ApproachLimits) -> f64 {
    let (l, th) = screw_extent(a, b);
    if l < 1e-7 && th < 1e-7 {
        return 0.0;
    }
    let (pv, pa, pj) = QUINTIC_PEAKS;
    let t = [
        pv * l / lim.v,
        (pa * l / lim.a).sqrt(),
        (pj * l / lim.j).cbrt(),
        pv * th / lim.w,
        (pa * th / lim.alpha).sqrt(),
        (pj * th / lim.jr).cbrt(),
        0.2,
    ];
    t.into_iter().fold(0.0, f64::max)
}

/// The approach from `a` to `b` over `duration` at 1 kHz: ScLERP along the screw with a
/// quintic time law, so it starts and ends at rest with continuous acceleration. Includes
/// both ends.
pub fn approach(a: &Udq, b: &Udq, duration: f64) -> Vec<Udq> {
    let n = (duration / DT).ceil().max(1.0) as usize;
    (0..=n)
        .map(|k| a.sclerp(b, quintic(k as f64 / n as f64)))
        .collect()
}

/// How an execution places the skill.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Placement {
    /// Each arm's motion is moved rigidly so that it starts where the arm is.
    Current,
    /// The whole skill is moved by one rigid transform (moveStart).
    Transform(Udq),
}

/// What is fixed before τ is chosen.
#[derive(Debug, Clone)]
pub struct PlanInput {
    /// The skill.
    pub skill: Skill,
    /// Arm names, in the skill's arm order.
    pub arms: Vec<String>,
    /// Current world pose of each arm.
    pub current: Vec<Udq>,
    /// Current joint configuration of each arm.
    pub q: Vec<[f64; 7]>,
    /// Each arm's model.
    pub models: Vec<ArmModel>,
    /// Placement.
    pub placement: Placement,
    /// Goal override per arm (world frame).
    pub goals: Vec<Option<Udq>>,
    /// Approach limits.
    pub approach: ApproachLimits,
}

/// A checked plan.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The τ used.
    pub tau: f64,
    /// World-frame command streams, one per arm, equally long.
    pub streams: Vec<Vec<Udq>>,
    /// Samples of the approach at the start of each stream.
    pub approach_len: usize,
    /// Samples of the nominal rollout (τ T) after the approach.
    pub rollout_len: usize,
    /// The transform applied to each arm's learned motion.
    pub transforms: Vec<Udq>,
}

/// Why no τ up to the largest passes.
#[derive(Debug, Clone, PartialEq)]
pub enum NoTau {
    /// The smallest plannable τ (the floor, or the τ asked from) is above the largest (the
    /// plan length limit, or [`TAU_MAX`]).
    Empty {
        /// Smallest plannable τ.
        from: f64,
        /// Largest plannable τ.
        max: f64,
    },
    /// Even the largest τ tried breaks this limit.
    Violation(Violation),
}

impl std::fmt::Display for NoTau {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Empty { from, max } => write!(
                f,
                "the smallest plannable tau ({from}) is above the largest ({max})"
            ),
            Self::Violation(v) => write!(f, "{v}"),
        }
    }
}

/// Why a plan fails.
#[derive(Debug, Clone, PartialEq)]
pub enum PlanError {
    /// The inputs do not fit together.
    Invalid(String),
    /// The plan would be longer than a limit of [`crate::limits`] allows (the message names it).
    Limit(String),
    /// τ is below [`PlanInput::tau_floor`]: the motion would be skipped, not executed.
    TooFast {
        /// τ that was asked for.
        tau: f64,
        /// The floor.
        floor: f64,
        /// The smallest τ that passes, when one was found.
        min_tau: Option<f64>,
    },
    /// The plan at `tau` breaks a limit; `min_tau` passes (if one ≤ [`TAU_MAX`] was found).
    Limits {
        /// τ that was asked for.
        tau: f64,
        /// Arm that breaks it.
        arm: String,
        /// Sample index in that arm's stream.
        index: usize,
        /// What the arm would report.
        violation: Violation,
        /// The smallest τ that passes.
        min_tau: Option<f64>,
        /// Why no τ was found, when none was.
        reason: Option<NoTau>,
    },
    /// No τ up to [`TAU_MAX`] passes ([`PlanInput::min_tau`]).
    NoTau(NoTau),
}

impl PlanError {
    /// The smallest τ that passes, for a plan refused at the asked τ.
    pub fn min_tau(&self) -> Option<f64> {
        match self {
            Self::TooFast { min_tau, .. } | Self::Limits { min_tau, .. } => *min_tau,
            _ => None,
        }
    }
}

impl std::error::Error for PlanError {}

impl std::fmt::Display for PlanError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Invalid(m) | Self::Limit(m) => f.write_str(m),
            Self::NoTau(r) => write!(f, "no tau up to {TAU_MAX} passes: {r}"),
            Self::TooFast {
                tau,
                floor,
                min_tau,
            } => {
                write!(
                    f,
                    "tau = {tau:e} is below min_tau_floor = {floor:.4}: the planned motion must last at \
                     least one {} ms control step per basis function",
                    DT * 1e3
                )?;
                match min_tau {
                    Some(t) => write!(
                        f,
                        "; the smallest tau that passes is {t} (send \"tau\": {t} or \"tau\": \"auto\")"
                    ),
                    None => write!(f, "; no tau passes"),
                }
            }
            Self::Limits {
                tau,
                arm,
                index,
                violation,
                min_tau,
                reason,
            } => {
                write!(
                    f,
                    "the planned motion at tau = {tau} breaks the limits of arm {arm} at t = {:.3} s: {violation}",
                    *index as f64 * DT
                )?;
                match (min_tau, reason) {
                    (Some(t), _) => write!(
                        f,
                        "; the smallest tau that passes is {t} (send \"tau\": {t} or \"tau\": \"auto\")"
                    ),
                    (None, Some(r)) => write!(f, "; no tau up to {TAU_MAX} passes: {r}"),
                    (None, None) => Ok(()),
                }
            }
        }
    }
}

impl PlanInput {
    /// The transform of each arm's learned motion.
    pub fn transforms(&self) -> Vec<Udq> {
        self.skill
            .arms
            .iter()
            .zip(&self.current)
            .map(|(arm, cur)| match self.placement {
                Placement::Current => *cur * arm.start.conj(),
                Placement::Transform(t) => t,
            })
            .collect()
    }

    /// Smallest τ that is planned at all: one control step per basis function of the
    /// nominal motion. Below it the rollout would jump over the learned motion in a few
    /// commands (τ = 1e-300 would "succeed" after one).
    pub fn tau_floor(&self) -> f64 {
        let segments = self.skill.basis.len().max(1) as f64;
        segments * DT / self.skill.duration
    }

    /// Largest τ whose plan (rollout and settling tail) fits in [`limits::MAX_PLAN_S`].
    pub fn tau_ceiling(&self) -> f64 {
        let c = limits::MAX_PLAN_S / (self.skill.duration + 3.0);
        // On the search grid, rounded down, so the ceiling itself passes the length check.
        (c * TAU_GRID).floor() / TAU_GRID
    }

    /// The streams at `tau` (not checked).
    pub fn streams(&self, tau: f64) -> Result<(Vec<Vec<Udq>>, usize, usize), PlanError> {
        let skill = &self.skill;
        let n_arms = skill.arms.len();
        if self.current.len() != n_arms || self.goals.len() != n_arms {
            return Err(PlanError::Invalid("arm count mismatch".into()));
        }
        let ts = self.transforms();
        let settle = 3.0 * tau;
        let duration = skill.duration * tau + settle;
        // Before anything is allocated from τ: the rollout below holds `duration / DT` poses.
        if !(duration <= limits::MAX_PLAN_S) {
            return Err(PlanError::Limit(format!(
                "tau = {tau:e} makes a planned motion of {duration:e} s, longer than max_plan_s = {} s \
                 (the largest tau for this skill is {})",
                limits::MAX_PLAN_S,
                self.tau_ceiling()
            )));
        }
        let overrides = self.goals.iter().any(Option::is_some);
        let traj = if overrides {
            let (starts, goals) = self.moved_ends(&ts);
            skill.rollout(&RolloutOptions {
                tau,
                dt: DT,
                starts: Some(starts),
                goals: Some(goals),
                duration: Some(duration),
            })
        } else {
            skill
                .rollout(&RolloutOptions {
                    tau,
                    dt: DT,
                    duration: Some(duration),
                    ..RolloutOptions::default()
                })
                .map(|mut tr| {
                    for (arm, t) in tr.arms.iter_mut().zip(&ts) {
                        for p in arm.iter_mut() {
                            *p = *t * *p;
                        }
                    }
                    tr
                })
        }
        .map_err(|e| PlanError::Invalid(format!("rollout failed: {e}")))?;
        let nominal = ((skill.duration * tau) / DT).round() as usize + 1;
        // Cut the settling tail once every arm has (nearly) stopped, so the final hold is
        // within the acceleration and jerk limits.
        let len = traj.arms[0].len();
        let mut end = len;
        for k in nominal.min(len.saturating_sub(1)).max(1)..len {
            let slow = traj.arms.iter().all(|a| {
                let (dp, dr) = dqdmp_dmp::skill::pose_error(&a[k], &a[k - 1]);
                dp / DT < 2e-3 && dr / DT < 5e-3
            });
            if slow {
                end = k + 1;
                break;
            }
        }
        let mut streams: Vec<Vec<Udq>> = traj
            .arms
            .into_iter()
            .map(|mut a| {
                a.truncate(end);
                a
            })
            .collect();
        // The approach: all arms together, for as long as the slowest needs.
        let t_app = self
            .current
            .iter()
            .zip(&streams)
            .map(|(c, s)| approach_duration(c, &s[0], &self.approach))
            .fold(0.0, f64::max);
        if !(t_app <= limits::MAX_APPROACH_S) {
            return Err(PlanError::Limit(format!(
                "the approach to the start would take {t_app:.1} s, longer than max_approach_s = {} s \
                 (is the start or goal far outside the workspace?)",
                limits::MAX_APPROACH_S
            )));
        }
        let mut approach_len = 0;
        if t_app > 0.0 {
            for (c, s) in self.current.iter().zip(streams.iter_mut()) {
                let mut a = approach(c, &s[0], t_app);
                a.pop();
                approach_len = a.len();
                a.append(s);
                *s = a;
            }
        }
        Ok((streams, approach_len, nominal.min(end)))
    }

    /// Each arm's start and goal moved by its transform, a goal given in the request taking
    /// the place of the moved one.
    fn moved_ends(&self, ts: &[Udq]) -> (Vec<Udq>, Vec<Udq>) {
        let arms = &self.skill.arms;
        let starts = ts.iter().zip(arms).map(|(t, a)| *t * a.start).collect();
        let goals = ts
            .iter()
            .zip(arms)
            .zip(&self.goals)
            .map(|((t, a), g)| g.unwrap_or(*t * a.goal))
            .collect();
        (starts, goals)
    }

    /// The closed-loop execution of the rollout that [`PlanInput::streams`] plans at `tau`,
    /// with `feedback`, and the frame of each arm's loop in the world: the loop runs in each
    /// arm's own placement frame (the transforms) as the planned rollout does, or in the world
    /// with goal overrides. With both terms off (or inside their dead bands) its commands are
    /// the planned rollout's samples.
    pub fn closed_loop(
        &self,
        tau: f64,
        feedback: Feedback,
    ) -> Result<(ClosedLoop, Vec<Udq>), PlanError> {
        let skill = &self.skill;
        let ts = self.transforms();
        let invalid = |e: dqdmp_dmp::DmpError| PlanError::Invalid(format!("feedback: {e}"));
        if self.goals.iter().any(Option::is_some) {
            let (starts, goals) = self.moved_ends(&ts);
            let cl = ClosedLoop::new(skill, tau, Some(&starts), Some(&goals), feedback)
                .map_err(invalid)?;
            Ok((cl, vec![Udq::identity(); ts.len()]))
        } else {
            let cl = ClosedLoop::new(skill, tau, None, None, feedback).map_err(invalid)?;
            Ok((cl, ts))
        }
    }

    /// The first Cartesian violation of the streams (finite differences only, no IK).
    fn cartesian_violation(&self, streams: &[Vec<Udq>]) -> Option<(usize, usize, Violation)> {
        for (a, (s, m)) in streams.iter().zip(&self.models).enumerate() {
            let mut c = CartesianChecker::new(m.config.cartesian_limits);
            let base_inv = m.base.conj();
            let current = base_inv * self.current[a];
            let tol = m.config.start_tolerance;
            let last = s.len().saturating_sub(1);
            for k in 0..s.len() + CheckOptions::default().hold_final_samples {
                let pose = base_inv * s[k.min(last)];
                if let Err(v) = c.check(&pose, &current, DT, &tol) {
                    return Some((a, k, v));
                }
            }
        }
        None
    }

    /// The first violation of the full check (the arm's controller, IK and joint limits).
    fn full_violation(
        &self,
        streams: &[Vec<Udq>],
    ) -> Result<Option<(usize, usize, Violation)>, PlanError> {
        for (a, (s, m)) in streams.iter().zip(&self.models).enumerate() {
            let r =
                check_cartesian_rollout(&m.config, &self.q[a], &m.base, s, CheckOptions::default())
                    .map_err(|e| {
                        PlanError::Invalid(format!("plan check of arm {}: {e}", self.arms[a]))
                    })?;
            if let Some((k, v)) = r.first_violation {
                return Ok(Some((a, k, v)));
            }
        }
        Ok(None)
    }

    fn check(&self, tau: f64, full: bool) -> Result<Option<(usize, usize, Violation)>, PlanError> {
        let (streams, _, _) = self.streams(tau)?;
        if let Some(v) = self.cartesian_violation(&streams) {
            return Ok(Some(v));
        }
        if full {
            self.full_violation(&streams)
        } else {
            Ok(None)
        }
    }

    /// The smallest grid index `k ≥ k_from` (τ = k / [`TAU_GRID`]) for which `breaks` finds
    /// no violation, or [`PlanError::NoTau`] with the last violation when none up to
    /// [`TAU_MAX`] passes. A slower rollout has smaller velocities, accelerations and jerks, so
    /// passing is taken as monotone in τ: bracket geometrically, then bisect on the integers,
    /// so the answer does not depend on the bracket.
    fn smallest_passing(
        k_from: u64,
        tau_max: f64,
        mut breaks: impl FnMut(f64) -> Result<Option<Violation>, PlanError>,
    ) -> Result<u64, PlanError> {
        let tau = |k: u64| k as f64 / TAU_GRID;
        let none = |v: Violation| PlanError::NoTau(NoTau::Violation(v));
        let Some(mut last_violation) = breaks(tau(k_from))? else {
            return Ok(k_from);
        };
        let mut hi = k_from;
        let mut lo;
        loop {
            lo = hi;
            hi = ((hi as f64 * 1.5).ceil() as u64).max(hi + 1);
            if tau(hi) > tau_max {
                // The last grid value within range gets a try before giving up.
                let last = (tau_max * TAU_GRID).floor() as u64;
                if last <= lo {
                    return Err(none(last_violation));
                }
                hi = last;
                match breaks(tau(hi))? {
                    Some(v) => return Err(none(v)),
                    None => break,
                }
            }
            match breaks(tau(hi))? {
                Some(v) => last_violation = v,
                None => break,
            }
        }
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            if breaks(tau(mid))?.is_some() {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Ok(hi)
    }

    /// The smallest grid τ ≥ `from` whose plan passes the full check, or
    /// [`PlanError::NoTau`] saying why none ≤ [`TAU_MAX`] does. The cheap Cartesian check
    /// finds the bound first; the full check (the arm's controller, IK and joint limits) then
    /// searches upward from there, so the τ returned is always one that passed the full check.
    pub fn min_tau(&self, from: f64) -> Result<f64, PlanError> {
        let from = from.max(self.tau_floor());
        let tau_max = TAU_MAX.min(self.tau_ceiling());
        if !(from <= tau_max) {
            return Err(PlanError::NoTau(NoTau::Empty { from, max: tau_max }));
        }
        // The epsilon keeps a grid value (1.0, 0.07) from rounding up past itself.
        let k_from = ((from * TAU_GRID - 1e-9).ceil() as u64).max(1);
        let violation = |v: Option<(usize, usize, Violation)>| v.map(|(_, _, v)| v);
        let cheap =
            Self::smallest_passing(k_from, tau_max, |t| self.check(t, false).map(violation))?;
        Ok(
            Self::smallest_passing(cheap, tau_max, |t| self.check(t, true).map(violation))? as f64
                / TAU_GRID,
        )
    }

    /// The τ a refusal at `tau` names: what `"tau": "auto"` would run whenever that is ≥ 1
    /// (the same search from the same start), else the smallest passing τ below 1.
    fn refusal_min_tau(&self, tau: f64) -> Result<f64, PlanError> {
        if tau >= 1.0 {
            return self.min_tau(1.0);
        }
        match self.min_tau(tau) {
            Ok(m) if m >= 1.0 => self.min_tau(1.0),
            other => other,
        }
    }

    /// Plans at `tau` (`None`: the smallest passing τ ≥ 1) and checks it.
    pub fn plan(&self, tau: Option<f64>) -> Result<Plan, PlanError> {
        let tau = match tau {
            Some(t) => {
                if !(t.is_finite() && t > 0.0) {
                    return Err(PlanError::Invalid(format!("tau {t} must be positive")));
                }
                let floor = self.tau_floor();
                if t < floor {
                    return Err(PlanError::TooFast {
                        tau: t,
                        floor,
                        min_tau: match self.refusal_min_tau(floor) {
                            Ok(m) => Some(m),
                            Err(PlanError::NoTau(_)) => None,
                            Err(e) => return Err(e),
                        },
                    });
                }
                if let Some((a, k, v)) = self.check(t, true)? {
                    let (min_tau, reason) = match self.refusal_min_tau(t) {
                        Ok(m) => (Some(m), None),
                        Err(PlanError::NoTau(r)) => (None, Some(r)),
                        Err(e) => return Err(e),
                    };
                    return Err(PlanError::Limits {
                        tau: t,
                        arm: self.arms[a].clone(),
                        index: k,
                        violation: v,
                        min_tau,
                        reason,
                    });
                }
                t
            }
            // Exactly the τ a refusal names: it passed the full check, which is the arm's own.
            None => match self.min_tau(1.0) {
                Ok(t) => t,
                Err(PlanError::NoTau(reason)) => {
                    let last = TAU_MAX.min(self.tau_ceiling());
                    let Some((a, k, v)) = self.check(last, true)? else {
                        return Err(PlanError::NoTau(reason));
                    };
                    return Err(PlanError::Limits {
                        tau: last,
                        arm: self.arms[a].clone(),
                        index: k,
                        violation: v,
                        min_tau: None,
                        reason: Some(reason),
                    });
                }
                Err(e) => return Err(e),
            },
        };
        let (streams, approach_len, rollout_len) = self.streams(tau)?;
        Ok(Plan {
            tau,
            streams,
            approach_len,
            rollout_len,
            transforms: self.transforms(),
        })
    }
}
