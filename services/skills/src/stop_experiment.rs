//! The stop experiment (`dqdmp experiment stop`): the foam-in-the-box skill
//! ([`crate::synthetic::Foam`], two arms holding one object) executed on the in-process
//! simulated arms and ended early: cancelled at a quarter, half and three quarters of the
//! rollout, each with the stop along the path and with independent stops; a command of the
//! right arm lost once (the execution fails, both arms can still follow: along the path);
//! and the left arm latching an error (it cannot follow: the right arm stops at once). Each
//! row is the execution's own [`StopReport`].

use crate::arms::{ArmLink, ArmLinkError, ArmModel, SimArms};
use crate::exec::{self, ExecHandle};
use crate::experiment::{
    DisturbanceConfig, ExperimentError, foam_job, fresh_arms, learn, plan_input,
};
use crate::stop::{StopMode, StopReport};
use dqdmp_dmp::skill::Method;
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::Vector3;
use dqdmp_msgs::{ArmCommand, ArmState, LeaseToken};
use serde::Serialize;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// How the execution is ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// Cancelled when this share of the rollout was sent.
    Cancel,
    /// One command of the right arm is refused by the link (the execution fails; the arm
    /// still follows).
    LostCommand,
    /// The left arm latches an error (a command that jumps).
    LatchedError,
}

/// One run, as `{"rows": [...]}` shows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StopRow {
    /// How the execution ended.
    pub ending: Ending,
    /// Share of the rollout sent when it ended.
    pub at: f64,
    /// The stop asked for: `path` or `independent`.
    pub asked: String,
    /// The execution's final state.
    pub state: String,
    /// What the execution reported of its stop.
    pub stop: StopReport,
}

/// The arms, ending the execution at sequence `at` in the way `ending` says.
#[derive(Debug)]
struct Ender {
    arms: SimArms,
    at: u64,
    ending: Ending,
    handle: Arc<ExecHandle>,
    /// The ending happened (once).
    done: AtomicBool,
}

impl ArmLink for Ender {
    fn arm_names(&self) -> Vec<String> {
        self.arms.arm_names()
    }
    fn latest(&self, arm: &str) -> Option<(ArmState, Instant)> {
        self.arms.latest(arm)
    }
    fn take_states(&self, arm: &str) -> Vec<ArmState> {
        self.arms.take_states(arm)
    }
    fn model(&self, arm: &str) -> Option<ArmModel> {
        self.arms.model(arm)
    }
    fn lease(&self, arm: &str, owner: &str) -> Result<LeaseToken, String> {
        self.arms.lease(arm, owner)
    }
    fn command(&self, arm: &str, cmd: &ArmCommand) -> Result<(), ArmLinkError> {
        let acts = cmd.sequence == self.at
            && match self.ending {
                Ending::Cancel => true,
                Ending::LostCommand => arm == "right",
                Ending::LatchedError => arm == "left",
            };
        if acts && !self.done.swap(true, Ordering::SeqCst) {
            match self.ending {
                Ending::Cancel => self.handle.cancel.store(true, Ordering::SeqCst),
                Ending::LostCommand => {
                    return Err(ArmLinkError::Zenoh("the command was lost".into()));
                }
                Ending::LatchedError => {
                    // A 5 cm jump in one tick: 50 m/s, over the velocity limit.
                    let mut bad = cmd.clone();
                    bad.pose = Udq::from_translation(&Vector3::new(0.0, 0.0, 0.05)) * cmd.pose;
                    return self.arms.command(arm, &bad);
                }
            }
        }
        self.arms.command(arm, cmd)
    }
    fn tick(&self) {
        self.arms.tick();
    }
    fn release(&self, arm: &str, token: &LeaseToken) {
        self.arms.release(arm, token);
    }
    fn stop(&self, arm: &str, token: &LeaseToken) -> Result<String, ArmLinkError> {
        self.arms.stop(arm, token)
    }
    fn brake(&self, arm: &str, token: &LeaseToken, from: u64) -> Result<String, ArmLinkError> {
        self.arms.brake(arm, token, from)
    }
    fn realtime(&self) -> bool {
        false
    }
}

/// Every run: cancels at ¼, ½ and ¾ of the rollout with each stop, then the lost command
/// and the latched error; `progress(done, total)` after each.
pub fn run(
    cfg: &DisturbanceConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<StopRow>, ExperimentError> {
    let mut cases = Vec::new();
    for at in [0.25, 0.5, 0.75] {
        for mode in [StopMode::Path, StopMode::Independent] {
            cases.push((Ending::Cancel, at, mode));
        }
    }
    cases.push((Ending::LostCommand, 0.5, StopMode::Path));
    cases.push((Ending::LatchedError, 0.5, StopMode::Path));
    let (skill, demo) = learn(cfg, &fresh_arms()?, Method::Coupled)?;
    let mut rows = Vec::with_capacity(cases.len());
    for (i, (ending, at, mode)) in cases.iter().copied().enumerate() {
        let arms = fresh_arms()?;
        let input = plan_input(&arms, &skill)?;
        let plan = input.plan(Some(1.0))?;
        let seq = plan.approach_len as u64 + (at * plan.rollout_len as f64).round() as u64;
        let id = format!("stop-{i}");
        let handle = ExecHandle::new(&id, "foam", 1);
        let link = Arc::new(Ender {
            arms,
            at: seq,
            ending,
            handle: handle.clone(),
            done: AtomicBool::new(false),
        });
        let job = foam_job(&id, plan, &demo, mode);
        let dyn_link: Arc<dyn ArmLink> = link;
        let report = exec::run(job, dyn_link, handle, &|_| {});
        let stop = report
            .stop
            .clone()
            .ok_or_else(|| ExperimentError::Setup(format!("run {id} reported no stop")))?;
        rows.push(StopRow {
            ending,
            at,
            asked: match mode {
                StopMode::Path => "path".into(),
                StopMode::Independent => "independent".into(),
            },
            state: report.state.clone(),
            stop,
        });
        progress(i + 1, cases.len());
    }
    Ok(rows)
}
