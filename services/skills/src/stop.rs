//! How an execution that ends early brings its arms to rest, and what the stop did.
//!
//! - **Along the path** ([`StopMode::Path`], the default for executions of two or more
//!   arms): on a cancel, or a failure that leaves every arm able to follow (a limit refusal
//!   of a corrected command, a lost answer), every arm brakes along the path it was
//!   commanded under one common time scaling ([`dqdmp_panda::brake`]): the execution asks
//!   each arm to let it replace its commands from a sequence a little past the newest one
//!   executed ([`ArmLink::brake`]), computes one stop duration that keeps every arm's braked
//!   commands within its limits, and streams the braked commands. Every arm is at the same
//!   path position on every sequence, so the commanded relative pose is the plan's and the
//!   measured one differs by tracking only; then the leases end.
//! - **Each arm on its own** ([`StopMode::Independent`], and whenever an arm cannot follow:
//!   a latched error, a lost lease, a stream the arm already ended, nothing executed yet):
//!   every arm is stopped at once ([`ArmLink::stop`]) and brakes on its own joint-space
//!   profile; the relative pose drifts while they do.
//!
//! Either way the arms' states are followed until they rest and the stop is reported
//! ([`StopReport`]): ticks and travel to rest, the largest joint acceleration while braking,
//! and for two arms the deviation of their measured relative pose from the plan's (at the
//! common path position along the path; at the sequence the stop began for independent
//! stops). Along the path the arms' states are paired by the command sequence each tick ran
//! (the stream lasts until they rest); independent stops end the streams at once, so their
//! states are paired by the count since the stop (the arm service and the in-process arms
//! publish one state a tick for every arm).

use crate::arms::ArmLink;
use crate::exec::relative;
use crate::plan::DT;
use dqdmp_dmp::skill::pose_error;
use dqdmp_dq::Udq;
use dqdmp_msgs::{ArmCommand, ArmState, LeaseToken};
use dqdmp_panda::brake::{self, PathBrake};
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// How an execution that ends early stops its arms (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopMode {
    /// Executions of two or more arms brake along their paths under one time scaling.
    #[default]
    Path,
    /// Every arm brakes at once on its own profile.
    Independent,
}

/// What one arm did while stopping.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ArmStopReport {
    /// What the arm answered to the stop (or the brake).
    pub message: String,
    /// Ticks from the stop's first sequence until the arm rested (its TCP below 1 mm/s and
    /// 10 mrad/s).
    pub ticks_to_rest: u64,
    /// Distance its TCP travelled in that time, m.
    pub travel_m: f64,
    /// Largest joint acceleration while braking (per-tick change of a joint velocity), rad/s².
    pub max_joint_acceleration_rad_s2: f64,
    /// Whether the arm was seen at rest before the stop's time limit.
    pub rested: bool,
}

/// What the stop of an execution that ended early did.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct StopReport {
    /// `path` (along the paths, one time scaling) or `independent` (each arm's own stop).
    pub kind: String,
    /// Why a stop of several arms was not along the path.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub why_independent: Option<String>,
    /// First sequence of the stop: the first braked command, or the newest executed one when
    /// the arms were stopped.
    pub from_sequence: u64,
    /// Duration of the common time scaling's ramp, ticks (path stops).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub brake_ticks: Option<u64>,
    /// Per arm.
    pub arms: BTreeMap<String, ArmStopReport>,
    /// Two arms: largest deviation of the measured relative pose from the plan's while
    /// stopping, m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_relative_deviation_m: Option<f64>,
    /// Same, rad.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_relative_deviation_rad: Option<f64>,
}

/// Everything the stop needs from the execution.
pub(crate) struct StopInput<'a> {
    /// Execution id, for the log.
    pub id: &'a str,
    /// Arm names, in skill order.
    pub arms: &'a [String],
    /// The leases (`None`: not ours).
    pub tokens: &'a [Option<LeaseToken>],
    /// Per arm, its commanded path by sequence: what was sent, then the plan's continuation.
    pub paths: Vec<Box<dyn Fn(u64) -> Option<Udq> + 'a>>,
    /// Per arm, the commands it took (`0..accepted`).
    pub accepted: Vec<u64>,
    /// Per arm, the newest state of ours seen.
    pub last: Vec<Option<ArmState>>,
    /// Per arm, the newest executed sequence.
    pub position: Vec<Option<u64>>,
    /// Why the arms cannot follow a path stop (`None`: they can).
    pub cannot_follow: Option<String>,
    /// The mode asked for.
    pub mode: StopMode,
    /// Real-time pacing: the stream's start and lead.
    pub t0: Instant,
    /// Samples streamed ahead.
    pub lead: usize,
}

/// TCP speeds below which an arm counts as resting, m/s and rad/s.
const REST_M_S: f64 = 1e-3;
const REST_RAD_S: f64 = 1e-2;

/// States in a row that must show rest.
const REST_STATES: usize = 5;

/// Most ticks the end of the path is held for the arms to rest (1 s).
const HOLD_TICKS: u64 = 1000;

/// Stops every arm of the execution (see the module docs) and reports how.
pub(crate) fn stop(input: StopInput<'_>, link: &dyn ArmLink) -> StopReport {
    let newest = input.position.iter().flatten().copied().max();
    let path_wanted = input.mode == StopMode::Path && input.arms.len() >= 2;
    let why = if !path_wanted {
        None
    } else if let Some(w) = &input.cannot_follow {
        Some(w.clone())
    } else if input.tokens.iter().any(Option::is_none) {
        Some("an arm's lease is not held".into())
    } else if newest.is_none() {
        Some("no arm had executed a command yet".into())
    } else {
        None
    };
    if path_wanted && why.is_none() {
        match path_stop(&input, link, newest.unwrap_or(0)) {
            Ok(r) => return r,
            Err(e) => {
                tracing::warn!(id = %input.id, error = %e, "stop along the path not possible; stopping each arm");
                return independent(&input, link, Some(e));
            }
        }
    }
    independent(&input, link, if path_wanted { why } else { None })
}

/// Each arm's own stop, at once.
fn independent(input: &StopInput<'_>, link: &dyn ArmLink, why: Option<String>) -> StopReport {
    let from = input.position.iter().flatten().copied().min().unwrap_or(0);
    let mut rec = Recorder::new(input, link, from, false);
    let mut messages = vec![String::new(); input.arms.len()];
    for (a, (arm, token)) in input.arms.iter().zip(input.tokens).enumerate() {
        let Some(token) = token else { continue };
        messages[a] = match link.stop(arm, token) {
            Ok(what) => {
                tracing::info!(id = %input.id, arm = %arm, %what, "arm stopped");
                what
            }
            Err(e) => {
                tracing::warn!(id = %input.id, arm = %arm, error = %e, "arm stop refused");
                format!("stop refused: {e}")
            }
        };
    }
    // The plan's relative pose where the stop began: what the held object had.
    let reference = (input.paths.len() == 2)
        .then(|| Some(relative(&(input.paths[0])(from)?, &(input.paths[1])(from)?)))
        .flatten();
    rec.follow(link, None, Duration::from_secs(3));
    rec.report("independent", why, None, messages, &|_| reference)
}

/// One stop duration from `from` for every arm: the longest any of them needs within its own
/// limits.
fn common_ticks(input: &StopInput<'_>, link: &dyn ArmLink, from: u64) -> Result<u64, String> {
    let mut ticks = 0;
    for (a, arm) in input.arms.iter().enumerate() {
        let m = link
            .model(arm)
            .ok_or_else(|| format!("no model of arm {arm}"))?;
        let dq = input.last[a].as_ref().map_or([0.0; 7], |s| s.dq);
        let t = brake::brake_ticks(
            &[input.paths[a].as_ref()],
            &[dq],
            from,
            &m.config.cartesian_limits,
            &m.config.joint_limits,
            m.config.stop_limit_fraction,
        )
        .map_err(|e| format!("arm {arm}: {e}"))?;
        ticks = ticks.max(t);
    }
    Ok(ticks)
}

/// The stop along the paths under one time scaling.
fn path_stop(input: &StopInput<'_>, link: &dyn ArmLink, newest: u64) -> Result<StopReport, String> {
    let margin = link.brake_margin();
    // A link without a margin runs each command as it is sent: the stop starts after the
    // newest one any arm took.
    let mut from = if margin == 0 {
        input
            .accepted
            .iter()
            .copied()
            .max()
            .unwrap_or(0)
            .max(newest + 1)
    } else {
        newest + 1 + margin
    };
    // Per arm: the first sequence it dropped (it needs commands from there on again).
    let mut dropped: Vec<Option<u64>> = vec![None; input.arms.len()];
    let mut messages = vec![String::new(); input.arms.len()];
    // Worked out before the arms are asked to drop their buffers: from then on they run
    // towards `from` with nothing after it.
    let mut ticks = common_ticks(input, link, from)?;
    let mut tries = 0;
    'retry: loop {
        tries += 1;
        for (a, (arm, token)) in input.arms.iter().zip(input.tokens).enumerate() {
            let Some(token) = token else {
                return Err(format!("arm {arm}: lease not held"));
            };
            match link.brake(arm, token, from) {
                Ok(m) => {
                    messages[a] = m;
                    dropped[a] = Some(dropped[a].map_or(from, |d| d.min(from)));
                }
                Err(e) if e.is_too_late() && tries < 4 => {
                    tracing::info!(id = %input.id, arm = %arm, from, error = %e, "brake too late; further on");
                    from += margin.max(10) * 2;
                    ticks = common_ticks(input, link, from)?;
                    continue 'retry;
                }
                Err(e) => return Err(format!("arm {arm} refused to brake: {e}")),
            }
        }
        break;
    }
    let paths: Vec<&dyn Fn(u64) -> Option<Udq>> = input.paths.iter().map(|p| p.as_ref()).collect();
    let b = PathBrake::new(from, ticks);
    tracing::info!(id = %input.id, from, ticks, "stopping along the path");
    let mut rec = Recorder::new(input, link, from, true);
    // Each arm needs commands from the first one it dropped, or from the first one it was
    // never sent.
    let starts: Vec<u64> = dropped
        .iter()
        .zip(&input.accepted)
        .map(|(d, acc)| d.unwrap_or(from).min(*acc))
        .collect();
    let first = starts.iter().copied().min().unwrap_or(from);
    let end = b.rest_sequence();
    let realtime = link.realtime();
    // Braked commands, then the path's end held until every arm rests (so its states keep
    // naming the sequence they ran), at most a second.
    let mut k = first;
    while k <= end || (!rec.rested(Some(end)) && k <= end + HOLD_TICKS) {
        if realtime {
            let deadline =
                input.t0 + Duration::from_secs_f64(k.saturating_sub(input.lead as u64) as f64 * DT);
            let now = Instant::now();
            if deadline > now {
                std::thread::sleep(deadline - now);
            }
        }
        let s = b.position(k);
        for (a, arm) in input.arms.iter().enumerate() {
            if k < starts[a] {
                continue;
            }
            let (Some(token), Some(pose)) = (input.tokens[a], brake::pose_at(paths[a], s)) else {
                continue;
            };
            let cmd = ArmCommand {
                token,
                sequence: k,
                time_ns: dqdmp_msgs::unix_ns(),
                pose,
                velocity: None,
            };
            if let Err(e) = link.command(arm, &cmd) {
                // The arm cannot follow any more: the others stop on their own at once.
                tracing::warn!(id = %input.id, arm = %arm, sequence = k, error = %e, "braked command refused; stopping every arm");
                let mut r = independent(
                    input,
                    link,
                    Some(format!("arm {arm} refused a braked command: {e}")),
                );
                r.kind = "path, then independent".into();
                return Ok(r);
            }
        }
        link.tick();
        rec.take(link);
        k += 1;
    }
    let reference = |k: u64| {
        let s = b.position(k.min(end));
        Some(relative(
            &brake::pose_at(paths[0], s)?,
            &brake::pose_at(paths[1], s)?,
        ))
    };
    // A link that streams ahead has the arms still running what was sent.
    rec.follow(
        link,
        Some(end),
        Duration::from_secs_f64(1.0 + input.lead as f64 * DT),
    );
    // At rest on the path's end: the leases end (nothing buffered is left to drop).
    for (a, (arm, token)) in input.arms.iter().zip(input.tokens).enumerate() {
        let Some(token) = token else { continue };
        match link.stop(arm, token) {
            Ok(what) => {
                tracing::info!(id = %input.id, arm = %arm, %what, "arm at rest on its path; lease ended");
                messages[a] = format!("{}; then: {what}", messages[a]);
            }
            Err(e) => tracing::warn!(id = %input.id, arm = %arm, error = %e, "arm stop refused"),
        }
    }
    let two = paths.len() == 2;
    Ok(rec.report("path", None, Some(ticks), messages, &|k| {
        if two { reference(k) } else { None }
    }))
}

/// One arm's states while stopping.
#[derive(Default)]
struct Track {
    /// The newest state's tick key and counter.
    last: Option<(u64, u64)>,
    states: Vec<(u64, Udq, [f64; 7])>,
    rest_run: usize,
    rest_at: Option<u64>,
}

/// The arms' states while stopping, and the figures of [`StopReport`].
///
/// Each state gets a tick key: along the path, the command sequence its tick ran (the arms
/// stream until they rest); for independent stops, `from` plus the state's count since the
/// first state after the stop (each arm publishes one state a tick, so the two arms' keys
/// name the same tick; a state answered to a query in between shifts one arm's count by one).
struct Recorder<'a> {
    input: &'a StopInput<'a>,
    tracks: Vec<Track>,
    from: u64,
    by_stream: bool,
}

impl<'a> Recorder<'a> {
    fn new(input: &'a StopInput<'a>, link: &dyn ArmLink, from: u64, by_stream: bool) -> Self {
        let mut r = Self {
            input,
            tracks: (0..input.arms.len()).map(|_| Track::default()).collect(),
            from,
            by_stream,
        };
        if by_stream {
            for (a, st) in input.last.iter().enumerate() {
                if let Some(st) = st {
                    r.push(a, st);
                }
            }
            r.take(link);
        } else {
            // Whatever came before the stop is not the stop's.
            for arm in input.arms {
                drop(link.take_states(arm));
            }
        }
        r
    }

    fn push(&mut self, a: usize, st: &ArmState) {
        let t = &mut self.tracks[a];
        let key = match (self.by_stream, st.stream_sequence, t.last) {
            (true, Some(q), _) => q,
            (_, _, Some((k, c))) => k + st.sequence.saturating_sub(c),
            (false, _, None) => self.from,
            // Along the path, counting starts at a stream's state.
            (true, None, None) => return,
        };
        t.last = Some((key, st.sequence));
        if t.states.last().is_some_and(|(k, _, _)| *k >= key) {
            return;
        }
        // At rest: the TCP stands still (the joints may still drift in the null space).
        let resting = t.states.last().is_some_and(|(k, p, _)| {
            let (dp, dr) = pose_error(&st.pose, p);
            let ticks = key.saturating_sub(*k).max(1) as f64;
            dp / (ticks * DT) < REST_M_S && dr / (ticks * DT) < REST_RAD_S
        });
        t.rest_run = if resting { t.rest_run + 1 } else { 0 };
        if t.rest_run >= REST_STATES && t.rest_at.is_none() && key >= self.from {
            t.rest_at = Some(key + 1 - REST_STATES as u64);
        }
        if t.rest_run < REST_STATES {
            t.rest_at = None;
        }
        // Bounded: a stop lasts at most a few seconds of 1 kHz states.
        if t.states.len() < 20_000 {
            t.states.push((key, st.pose, st.dq));
        }
    }

    fn take(&mut self, link: &dyn ArmLink) {
        for a in 0..self.input.arms.len() {
            for st in link.take_states(&self.input.arms[a]) {
                self.push(a, &st);
            }
        }
    }

    fn rested(&self, after: Option<u64>) -> bool {
        // Only the arms this execution still leases: another owner's arm may move on.
        self.tracks
            .iter()
            .zip(self.input.tokens)
            .filter(|(_, token)| token.is_some())
            .all(|(t, _)| {
                t.rest_at.is_some()
                    && after.is_none_or(|e| t.states.last().is_some_and(|(k, _, _)| *k >= e))
            })
    }

    /// Follows the arms until every one rests (after sequence `after`, if given) or `limit`
    /// passed.
    fn follow(&mut self, link: &dyn ArmLink, after: Option<u64>, limit: Duration) {
        let started = Instant::now();
        let realtime = link.realtime();
        // The in-process arms step only when told; 1 ms of arm time per step.
        let max_steps = (limit.as_secs_f64() / DT) as u64;
        let mut steps = 0;
        while !self.rested(after) {
            if realtime {
                if started.elapsed() > limit {
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            } else {
                if steps >= max_steps {
                    break;
                }
                link.tick();
                steps += 1;
            }
            self.take(link);
        }
    }

    /// The figures; `reference(k)` is the plan's relative pose for tick key `k`.
    fn report(
        &self,
        kind: &str,
        why: Option<String>,
        brake_ticks: Option<u64>,
        messages: Vec<String>,
        reference: &dyn Fn(u64) -> Option<Udq>,
    ) -> StopReport {
        let from = self.from;
        let mut arms = BTreeMap::new();
        for ((arm, t), message) in self.input.arms.iter().zip(&self.tracks).zip(messages) {
            let mut r = ArmStopReport {
                message,
                rested: t.rest_at.is_some(),
                ..ArmStopReport::default()
            };
            let end = t.rest_at.unwrap_or(u64::MAX);
            let mut prev: Option<&(u64, Udq, [f64; 7])> = None;
            for s in t.states.iter().filter(|s| s.0 + 1 >= from && s.0 <= end) {
                if let Some(p) = prev {
                    r.travel_m += (s.1.translation() - p.1.translation()).norm();
                    let ticks = (s.0 - p.0).max(1) as f64;
                    let step =
                        s.2.iter()
                            .zip(&p.2)
                            .map(|(a, b)| (a - b).abs())
                            .fold(0.0, f64::max);
                    r.max_joint_acceleration_rad_s2 =
                        r.max_joint_acceleration_rad_s2.max(step / (ticks * DT));
                }
                prev = Some(s);
            }
            r.ticks_to_rest = t
                .rest_at
                .or(t.states.last().map(|s| s.0))
                .unwrap_or(from)
                .saturating_sub(from);
            arms.insert(arm.clone(), r);
        }
        let (mut dev_m, mut dev_rad) = (None, None);
        if let [t0, t1] = &self.tracks[..] {
            let right: BTreeMap<u64, &Udq> = t1.states.iter().map(|s| (s.0, &s.1)).collect();
            let end = t0.rest_at.max(t1.rest_at).unwrap_or(u64::MAX);
            for s in t0.states.iter().filter(|s| s.0 >= from && s.0 <= end) {
                let (Some(p1), Some(want)) = (right.get(&s.0), reference(s.0)) else {
                    continue;
                };
                let (dp, dr) = pose_error(&relative(&s.1, p1), &want);
                dev_m = Some(dev_m.map_or(dp, |m: f64| m.max(dp)));
                dev_rad = Some(dev_rad.map_or(dr, |m: f64| m.max(dr)));
            }
        }
        StopReport {
            kind: kind.to_owned(),
            why_independent: why,
            from_sequence: from,
            brake_ticks,
            arms,
            max_relative_deviation_m: dev_m,
            max_relative_deviation_rad: dev_rad,
        }
    }
}
