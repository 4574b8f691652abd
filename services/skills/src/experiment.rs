//! The closed-loop experiment (`dqdmp experiment disturbance`): the foam-in-the-box skill
//! ([`crate::synthetic::Foam`]) executed on the in-process simulated arms ([`SimArms`]) while
//! the left arm is held, pushed or slowed ([`dqdmp_panda::Disturbance`]), without feedback,
//! with phase stopping, with relative coupling and with both, for the coupled (DQ) and the
//! decoupled skill. Each run is a whole execution ([`crate::exec::run`]: plan, lease, the
//! 1 kHz stream with the per-command limit check, the report); the relative pose error is
//! measured on the simulated arms' states against the skill's relative pose at the phase of
//! each executed sample, the goal error on the arms' final poses against the skill's goals.

use crate::arms::{ArmLink, SimArms};
use crate::exec::{self, ClosedPlan, ExecHandle, Job, RelativePoint};
use crate::plan::{ApproachLimits, DT, Placement, PlanInput};
use crate::synthetic::Foam;
use dqdmp_dmp::io::Sample;
use dqdmp_dmp::skill::{LearnConfig, Method, Skill};
use dqdmp_dmp::{Demonstration, DmpError};
use dqdmp_dq::nalgebra::Vector3;
use dqdmp_panda::{Disturbance, DualArmConfig};
use serde::Serialize;
use std::sync::Arc;

/// What happens to the left arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Disturb {
    /// Nothing.
    None,
    /// Held still.
    Hold,
    /// Pushed off its path and let go.
    Push,
    /// Slowed down.
    Slow,
}

impl Disturb {
    /// All, in table order.
    pub const ALL: [Self; 4] = [Self::None, Self::Hold, Self::Push, Self::Slow];

    /// The JSON name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Hold => "hold",
            Self::Push => "push",
            Self::Slow => "slow",
        }
    }
}

/// Which feedback terms are on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Terms {
    /// Open loop (the plan as streamed today).
    None,
    /// Phase stopping only.
    PhaseStop,
    /// Relative coupling only.
    Relative,
    /// Both.
    Both,
}

impl Terms {
    /// All, in table order.
    pub const ALL: [Self; 4] = [Self::None, Self::PhaseStop, Self::Relative, Self::Both];

    /// The JSON name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::PhaseStop => "phase_stop",
            Self::Relative => "relative",
            Self::Both => "both",
        }
    }
}

/// The experiment's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct DisturbanceConfig {
    /// Length of the foam demonstration (and of the rollout at τ = 1), s.
    pub duration_s: f64,
    /// Basis functions of the learned skills.
    pub basis: usize,
    /// Stiffness K (all dimensions; D = 2√K).
    pub k: f64,
    /// Phase stopping gain α_e, 1/m²: 1e7, so 1 mm of tracking error beyond the band slows
    /// the plan 11× and 3 mm 91×, and a held arm stops the plan before its command is far
    /// ahead of it (the library's bar experiment runs with the same).
    pub alpha_e: f64,
    /// Relative coupling gain k_c, 1/s.
    pub k_c: f64,
    /// When the hold and the push begin, s into the rollout.
    pub at_s: f64,
    /// How long the arm is held, s.
    pub hold_s: f64,
    /// The push: largest displacement (world, m) and the bump's length, s.
    pub push_m: [f64; 3],
    /// Length of the push, s.
    pub push_s: f64,
    /// The slowed arm's share of its speed, from `at_s − 0.2` s for `slow_s` s.
    pub slow_factor: f64,
    /// How long the arm is slowed, s.
    pub slow_s: f64,
    /// Methods to run.
    pub methods: Vec<Method>,
}

impl Default for DisturbanceConfig {
    fn default() -> Self {
        Self {
            duration_s: 4.0,
            basis: 30,
            k: 100.0,
            alpha_e: 1e7,
            k_c: 400.0,
            at_s: 1.0,
            hold_s: 0.6,
            push_m: [0.0, 0.03, 0.02],
            push_s: 0.8,
            slow_factor: 0.15,
            slow_s: 1.6,
            methods: vec![Method::Coupled, Method::Decoupled],
        }
    }
}

/// One run, as `{"rows": [...]}` shows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// `coupled` or `decoupled`.
    pub method: String,
    /// `none`, `hold`, `push` or `slow`.
    pub disturbance: Disturb,
    /// `none`, `phase_stop`, `relative` or `both`.
    pub feedback: Terms,
    /// Largest position error of the arms' relative pose against the skill's, m.
    pub max_rel_pos_err_m: f64,
    /// Largest rotation error of the same, rad.
    pub max_rel_rot_err_rad: f64,
    /// Largest distance of an arm's final position from its goal, m.
    pub final_goal_err_m: f64,
    /// Length of the execution (approach, rollout and settling; commands × 1 ms), s.
    pub duration_s: f64,
    /// Corrected commands refused by the limit check.
    pub limit_refusals: u64,
}

/// A run with what the table does not show.
#[derive(Debug, Clone)]
pub struct Run {
    /// The row.
    pub row: Row,
    /// The execution's final state and message (`succeeded` unless something broke).
    pub state: String,
    /// The message.
    pub message: String,
    /// The relative pose error per executed sample of the rollout (times from its start).
    pub trace: Vec<(f64, f64, f64)>,
}

/// Why the experiment could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExperimentError {
    /// The simulated arms could not be made.
    #[error("simulated arms: {0}")]
    Arms(#[from] crate::arms::ArmLinkError),
    /// Learning failed.
    #[error("learning the foam skill: {0}")]
    Learn(#[from] DmpError),
    /// Planning failed.
    #[error("planning the foam skill: {0}")]
    Plan(#[from] crate::plan::PlanError),
    /// Something else is missing.
    #[error("{0}")]
    Setup(String),
}

pub(crate) const ARMS: [&str; 2] = ["left", "right"];

pub(crate) fn fresh_arms() -> Result<SimArms, ExperimentError> {
    Ok(SimArms::new(DualArmConfig::default(), false)?)
}

/// The foam demonstration from the arms' ready poses, and the skill learned from it.
pub(crate) fn learn(
    cfg: &DisturbanceConfig,
    link: &SimArms,
    method: Method,
) -> Result<(Skill, Vec<Vec<Sample>>), ExperimentError> {
    let pose = |a: &str| {
        link.latest(a)
            .map(|(s, _)| s.pose)
            .ok_or_else(|| ExperimentError::Setup(format!("no state of arm {a}")))
    };
    let (l, r) =
        Foam::between(&pose("left")?, &pose("right")?, cfg.duration_s).sample(100.0, 0.0, 0.0, 5);
    let demos = [&l, &r]
        .map(|s| Demonstration::new(s.iter().map(|x| (x.t, x.pose))))
        .into_iter()
        .collect::<Result<Vec<_>, _>>()?;
    let config = LearnConfig {
        method,
        basis: cfg.basis,
        alpha_s: Some(0.1),
        ..LearnConfig::default()
    }
    .with_k(cfg.k);
    Ok((Skill::learn(&demos, &config)?, vec![l, r]))
}

/// The planner's input for `skill` from where the simulated arms stand, at the skill's own
/// placement.
pub(crate) fn plan_input(link: &SimArms, skill: &Skill) -> Result<PlanInput, ExperimentError> {
    let mut states = Vec::with_capacity(ARMS.len());
    let mut models = Vec::with_capacity(ARMS.len());
    for a in ARMS {
        states.push(
            link.latest(a)
                .map(|(s, _)| s)
                .ok_or_else(|| ExperimentError::Setup(format!("no state of arm {a}")))?,
        );
        models.push(
            link.model(a)
                .ok_or_else(|| ExperimentError::Setup(format!("no model of arm {a}")))?,
        );
    }
    Ok(PlanInput {
        skill: skill.clone(),
        arms: ARMS.iter().map(|a| (*a).to_owned()).collect(),
        current: states.iter().map(|s| s.pose).collect(),
        q: states.iter().map(|s| s.q).collect(),
        models,
        placement: Placement::Current,
        goals: vec![None, None],
        approach: ApproachLimits::default(),
    })
}

/// An open-loop execution `id` of the foam skill (version 1) from the arms' current poses.
pub(crate) fn foam_job(
    id: &str,
    plan: crate::plan::Plan,
    demo: &[Vec<Sample>],
    stop: crate::stop::StopMode,
) -> Job {
    Job {
        id: id.to_owned(),
        skill: "foam".into(),
        version: 1,
        start: "current".into(),
        arms: ARMS.iter().map(|a| (*a).to_owned()).collect(),
        plan,
        demo: demo.to_vec(),
        closed: None,
        trace: false,
        stop,
    }
}

/// Runs one execution on fresh simulated arms.
fn run_one(
    cfg: &DisturbanceConfig,
    skill: &Skill,
    demo: &[Vec<Sample>],
    method: Method,
    disturbance: Disturb,
    terms: Terms,
) -> Result<Run, ExperimentError> {
    let link = Arc::new(fresh_arms()?);
    let input = plan_input(link.as_ref(), skill)?;
    let plan = input.plan(Some(1.0))?;
    let (phase_stop, relative) = match terms {
        Terms::None => (None, None),
        Terms::PhaseStop => (Some(cfg.alpha_e), None),
        Terms::Relative => (None, Some(cfg.k_c)),
        Terms::Both => (Some(cfg.alpha_e), Some(cfg.k_c)),
    };
    let closed = if terms == Terms::None {
        None
    } else {
        let (closed, frames) =
            input.closed_loop(plan.tau, exec::feedback_of(phase_stop, relative))?;
        Some(ClosedPlan { closed, frames })
    };
    let goals: Vec<_> = plan
        .transforms
        .iter()
        .zip(&skill.arms)
        .map(|(t, a)| *t * a.goal)
        .collect();
    let ap = plan.approach_len as u64;
    let ticks = |s: f64| (s / DT).round() as u64;
    let what = match disturbance {
        Disturb::None => None,
        Disturb::Hold => Some((Disturbance::Hold, cfg.at_s, cfg.hold_s)),
        Disturb::Push => Some((
            Disturbance::Push {
                offset: Vector3::from(cfg.push_m),
            },
            cfg.at_s,
            cfg.push_s,
        )),
        Disturb::Slow => Some((
            Disturbance::Slow {
                factor: cfg.slow_factor,
            },
            (cfg.at_s - 0.2).max(0.0),
            cfg.slow_s,
        )),
    };
    if let Some((d, from, len)) = what {
        link.disturb("left", d, ap + ticks(from), ticks(len))?;
    }
    let id = format!("{}-{}-{}", method, disturbance.as_str(), terms.as_str());
    let mut job = foam_job(&id, plan, demo, crate::stop::StopMode::Path);
    job.closed = closed;
    job.trace = true;
    let handle = ExecHandle::new(&id, "foam", 1);
    let dyn_link: Arc<dyn ArmLink> = link.clone();
    let report = exec::run(job, dyn_link, handle.clone(), &|_| {});
    let status = handle.snapshot();
    let final_goal_err_m = ARMS
        .iter()
        .zip(&goals)
        .map(|(a, g)| {
            link.latest(a).map_or(f64::INFINITY, |(s, _)| {
                (s.pose.translation() - g.translation()).norm()
            })
        })
        .fold(0.0, f64::max);
    if let Some(f) = &report.feedback {
        tracing::debug!(?f, "closed loop");
    }
    let rel = report.relative_pose.clone().unwrap_or_default();
    let trace = report
        .relative_trace
        .iter()
        .filter(|p| p.sequence >= ap)
        .map(|p: &RelativePoint| ((p.sequence - ap) as f64 * DT, p.position_m, p.rotation_rad))
        .collect();
    Ok(Run {
        row: Row {
            method: method.to_string(),
            disturbance,
            feedback: terms,
            max_rel_pos_err_m: rel.skill_max_position_error_m,
            max_rel_rot_err_rad: rel.skill_max_rotation_error_rad,
            final_goal_err_m,
            duration_s: report.commands as f64 * DT,
            limit_refusals: report.feedback.as_ref().map_or(0, |f| f.limit_refusals),
        },
        state: report.state.clone(),
        message: status.message,
        trace,
    })
}

/// Every run of `cfg`: per method, every disturbance with every feedback mode, in table
/// order; `progress(done, total)` after each.
pub fn run(
    cfg: &DisturbanceConfig,
    progress: &mut dyn FnMut(usize, usize, &Run),
) -> Result<Vec<Run>, ExperimentError> {
    let total = cfg.methods.len() * Disturb::ALL.len() * Terms::ALL.len();
    let mut runs = Vec::with_capacity(total);
    let link = fresh_arms()?;
    for &method in &cfg.methods {
        let (skill, demo) = learn(cfg, &link, method)?;
        for d in Disturb::ALL {
            for t in Terms::ALL {
                let r = run_one(cfg, &skill, &demo, method, d, t)?;
                tracing::debug!(
                    method = %method,
                    disturbance = d.as_str(),
                    feedback = t.as_str(),
                    max_rel_pos_err_m = r.row.max_rel_pos_err_m,
                    state = %r.state,
                    "run done"
                );
                runs.push(r);
                progress(
                    runs.len(),
                    total,
                    runs.last()
                        .ok_or_else(|| ExperimentError::Setup("no run".into()))?,
                );
            }
        }
    }
    Ok(runs)
}
