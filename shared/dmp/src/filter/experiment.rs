//! The paper's filter experiment (Sec. VII-A, Fig. 5-6) on a recording: down-sample, feed the
//! coupled and decoupled filters at f_c, and measure speed, per-step velocity change and
//! tracking error of the interpolation alone and of interpolation + DMP.

use super::{FilterConfig, FilterOutput, FilterStats, Method, TwistLimit};
use crate::DmpError;
use crate::io::Sample;
use dqdmp_dq::nalgebra::Vector3;
use dqdmp_dq::{Twist, Udq};
use serde::{Deserialize, Serialize};

/// Experiment settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExperimentConfig {
    /// Rate the recording is down-sampled to before filtering, Hz (the paper: 2 Hz).
    pub rate_hz: f64,
    /// Filter settings; `sample_rate_hz` is set to `rate_hz` and the timeout is raised to three
    /// sample periods if it is shorter.
    pub filter: FilterConfig,
    /// Seconds simulated after the last sample, so the outputs come to rest.
    pub settle_s: f64,
    /// Keep every n-th step in the trace (for plots); 0 keeps none.
    pub trace_every: usize,
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        Self {
            rate_hz: 2.0,
            filter: FilterConfig::default(),
            settle_s: 3.0,
            trace_every: 10,
        }
    }
}

/// Interpolation alone or interpolation + DMP.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    /// ScLERP (coupled) or LERP + SLERP (decoupled) alone.
    Sclerp,
    /// Interpolation followed by the DMP filter.
    Filtered,
}

/// One row of the report (the `--json` layout of `dqdmp experiment filter`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// `"coupled"` or `"decoupled"`.
    pub method: Method,
    /// `"sclerp"` or `"filtered"`.
    pub stage: Stage,
    /// Largest linear speed of the frame origin, m/s.
    pub max_lin_speed: f64,
    /// Largest angular speed, rad/s.
    pub max_ang_speed: f64,
    /// Largest change of the (world) linear velocity from one control step to the next, m/s.
    pub max_lin_dv_per_step: f64,
    /// Largest change of the (world) angular velocity from one step to the next, rad/s.
    pub max_ang_dv_per_step: f64,
    /// RMS position error against the full-rate recording at the same time, m.
    pub rms_pos_err_m: f64,
    /// RMS rotation angle error against the full-rate recording, rad.
    pub rms_rot_err_rad: f64,
    /// Samples the filter did not use (out of order, stale, invalid).
    pub samples_rejected: u64,
    /// Samples fed to the filter (after down-sampling).
    pub samples: u64,
}

/// The report: `{"rows": [...], "v_max": .., "w_max": ..}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExperimentReport {
    /// One row per method and stage.
    pub rows: Vec<Row>,
    /// Linear speed limit, m/s.
    pub v_max: f64,
    /// Angular speed limit, rad/s.
    pub w_max: f64,
}

/// A kept step, for plots.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TracePoint {
    /// Time since the first sample, s.
    pub t: f64,
    /// Filtered pose.
    pub pose: Udq,
    /// Interpolated pose.
    pub reference: Udq,
    /// Filtered `(|v|, |ω|)`.
    pub speed: (f64, f64),
    /// Interpolated `(|v|, |ω|)`.
    pub reference_speed: (f64, f64),
}

/// Checks of one method that are not in the report.
#[derive(Clone, Debug, PartialEq)]
pub struct MethodRun {
    /// Coupled or decoupled.
    pub method: Method,
    /// The filter's counters.
    pub stats: FilterStats,
    /// Largest limit ratio (1 = at the limit) of the interpolation, over the reported twists
    /// and the finite-difference twists of consecutive poses.
    pub max_ratio_sclerp: f64,
    /// The same for the filtered output.
    pub max_ratio_filtered: f64,
    /// Largest difference between a filtered step's finite-difference twist and the mean of
    /// the reported twists at its ends (consistency of `vel` with the poses), m/s or rad/s.
    pub max_vel_mismatch: f64,
    /// Filtered speed at the end of the run (after settling), m/s and rad/s.
    pub final_speed: (f64, f64),
    /// Steps simulated.
    pub steps: u64,
    /// Kept steps.
    pub trace: Vec<TracePoint>,
}

/// Everything the experiment produced.
#[derive(Clone, Debug, PartialEq)]
pub struct Experiment {
    /// The JSON report.
    pub report: ExperimentReport,
    /// Per-method checks and traces (coupled first).
    pub runs: Vec<MethodRun>,
    /// The down-sampled input, times relative to the first sample.
    pub sampled: Vec<Sample>,
}

/// Keeps the first sample at or after each multiple of `1/rate_hz` from the first sample.
/// At or above the recording's own rate every sample is kept.
pub fn downsample(samples: &[Sample], rate_hz: f64) -> Vec<Sample> {
    let Some(first) = samples.first() else {
        return Vec::new();
    };
    let period = 1.0 / rate_hz;
    let mut out = Vec::new();
    let mut next = first.t;
    for s in samples {
        // A microsecond of slack: tracker timestamps jitter around the nominal period.
        if s.t >= next - 1e-6 {
            out.push(*s);
            next = (next + period).max(s.t + period * 0.5);
        }
    }
    out
}

/// The recording's pose at `t` (ScLERP between the neighbouring samples), or `None` outside it.
fn original_at(samples: &[Sample], t: f64) -> Option<Udq> {
    let (first, last) = (samples.first()?, samples.last()?);
    if t < first.t || t > last.t {
        return None;
    }
    let i = samples.partition_point(|s| s.t <= t);
    if i == 0 {
        return Some(first.pose);
    }
    if i >= samples.len() {
        return Some(last.pose);
    }
    let (a, b) = (&samples[i - 1], &samples[i]);
    let u = (t - a.t) / (b.t - a.t);
    Some(a.pose.sclerp(&b.pose, u))
}

/// The finite-difference twist from `a` to `b` over `dt` in the method's limit convention.
fn fd_twist(method: Method, a: &Udq, b: &Udq, dt: f64) -> Twist {
    match method {
        Method::Coupled => a.error_twist(b) * (1.0 / dt),
        Method::Decoupled => {
            let w = Udq::from_rotation(&a.rotation())
                .error_twist(&Udq::from_rotation(&b.rotation()))
                .w;
            Twist::new(w / dt, (b.translation() - a.translation()) / dt)
        }
    }
}

#[derive(Default)]
struct Acc {
    max_v: f64,
    max_w: f64,
    max_dv: f64,
    max_dw: f64,
    sum_pos2: f64,
    sum_rot2: f64,
    n_err: u64,
    max_ratio: f64,
    prev: Option<(Vector3<f64>, Vector3<f64>, Udq)>,
}

impl Acc {
    fn add(
        &mut self,
        method: Method,
        lim: &TwistLimit,
        pose: &Udq,
        vel: &Twist,
        original: Option<&Udq>,
        dt: f64,
    ) {
        self.max_v = self.max_v.max(vel.v.norm());
        self.max_w = self.max_w.max(vel.w.norm());
        self.max_ratio = self
            .max_ratio
            .max(lim.ratio(&method.limited_twist(pose, vel)));
        let (wv, ww) = (pose.transform_vector(&vel.v), pose.transform_vector(&vel.w));
        if let Some((pv, pw, pp)) = &self.prev {
            self.max_dv = self.max_dv.max((wv - pv).norm());
            self.max_dw = self.max_dw.max((ww - pw).norm());
            let fd = fd_twist(method, pp, pose, dt);
            self.max_ratio = self.max_ratio.max(lim.ratio(&fd));
        }
        self.prev = Some((wv, ww, *pose));
        if let Some(o) = original {
            self.sum_pos2 += (pose.translation() - o.translation()).norm_squared();
            let e = pose.error_twist(o).w.norm();
            self.sum_rot2 += e * e;
            self.n_err += 1;
        }
    }

    fn row(&self, method: Method, stage: Stage, stats: &FilterStats, samples: u64) -> Row {
        let n = self.n_err.max(1) as f64;
        Row {
            method,
            stage,
            max_lin_speed: self.max_v,
            max_ang_speed: self.max_w,
            max_lin_dv_per_step: self.max_dv,
            max_ang_dv_per_step: self.max_dw,
            rms_pos_err_m: (self.sum_pos2 / n).sqrt(),
            rms_rot_err_rad: (self.sum_rot2 / n).sqrt(),
            samples_rejected: stats.rejected(),
            samples,
        }
    }
}

fn run_method(
    method: Method,
    original: &[Sample],
    sampled: &[Sample],
    cfg: &ExperimentConfig,
    fcfg: FilterConfig,
) -> Result<(Row, Row, MethodRun), DmpError> {
    let mut f = super::Filter::new(method, fcfg)?;
    let lim = fcfg.limit;
    let dt = fcfg.dt();
    let (mut sc, mut fl) = (Acc::default(), Acc::default());
    let mut trace = Vec::new();
    let mut mismatch: f64 = 0.0;
    let mut prev_out: Option<FilterOutput> = None;
    let t_first = sampled.first().map_or(0.0, |s| s.t);
    let t_end = sampled.last().map_or(0.0, |s| s.t) + cfg.settle_s;
    let mut next = 0;
    let mut steps = 0u64;
    let total = ((t_end - t_first) / dt).ceil() as u64;
    loop {
        // Before the first accepted sample the filter has no clock: the next sample is due.
        let now = f
            .now()
            .unwrap_or_else(|| sampled.get(next).map_or(t_end, |s| s.t));
        // Samples "arrive" at the first control step at or after their timestamp.
        while next < sampled.len() && sampled[next].t <= now + 0.5 * dt {
            if let Err(e) = f.push_sample(sampled[next].t, &sampled[next].pose) {
                tracing::debug!(%e, "sample rejected");
            }
            next += 1;
        }
        if now >= t_end {
            break;
        }
        let Some(out) = f.step() else {
            // Not initialised: every sample so far was rejected; the loop tries the next one.
            if next >= sampled.len() {
                break;
            }
            continue;
        };
        steps += 1;
        if steps.is_multiple_of(10_000) {
            tracing::debug!(method = method.as_str(), steps, total, "filter experiment");
        }
        let o = original_at(original, out.t);
        sc.add(
            method,
            &lim,
            &out.reference,
            &out.reference_vel,
            o.as_ref(),
            dt,
        );
        fl.add(method, &lim, &out.pose, &out.vel, o.as_ref(), dt);
        if let Some(p) = &prev_out {
            let fd = fd_twist(method, &p.pose, &out.pose, dt);
            let mean = (method.limited_twist(&p.pose, &p.vel)
                + method.limited_twist(&out.pose, &out.vel))
                * 0.5;
            let d = fd - mean;
            mismatch = mismatch.max(d.w.norm()).max(d.v.norm());
        }
        if cfg.trace_every > 0 && steps.is_multiple_of(cfg.trace_every as u64) {
            trace.push(TracePoint {
                t: out.t - t_first,
                pose: out.pose,
                reference: out.reference,
                speed: (out.vel.v.norm(), out.vel.w.norm()),
                reference_speed: (out.reference_vel.v.norm(), out.reference_vel.w.norm()),
            });
        }
        prev_out = Some(out);
    }
    let stats = f.stats();
    let n = sampled.len() as u64;
    let final_speed = prev_out.map_or((0.0, 0.0), |o| (o.vel.v.norm(), o.vel.w.norm()));
    Ok((
        sc.row(method, Stage::Sclerp, &stats, n),
        fl.row(method, Stage::Filtered, &stats, n),
        MethodRun {
            method,
            stats,
            max_ratio_sclerp: sc.max_ratio,
            max_ratio_filtered: fl.max_ratio,
            max_vel_mismatch: mismatch,
            final_speed,
            steps,
            trace,
        },
    ))
}

/// Runs the experiment on a full-rate recording (gap-free samples in time order).
pub fn run(original: &[Sample], cfg: &ExperimentConfig) -> Result<Experiment, DmpError> {
    if original.len() < 2 {
        return Err(DmpError::TooFewSamples {
            got: original.len(),
            min: 2,
        });
    }
    if !(cfg.rate_hz.is_finite() && cfg.rate_hz > 0.0) {
        return Err(DmpError::InvalidParameter {
            name: "rate",
            value: cfg.rate_hz,
            reason: "must be finite and > 0",
        });
    }
    let mut fcfg = cfg.filter;
    fcfg.sample_rate_hz = Some(cfg.rate_hz);
    fcfg.timeout_s = fcfg.timeout_s.max(3.0 / cfg.rate_hz);
    fcfg.validate()?;
    let sampled = downsample(original, cfg.rate_hz);
    let (v_max, w_max) = (
        fcfg.limit.linear_speed_bound(),
        fcfg.limit.angular_speed_bound(),
    );
    let mut rows = Vec::new();
    let mut runs = Vec::new();
    for method in [Method::Coupled, Method::Decoupled] {
        let (a, b, r) = run_method(method, original, &sampled, cfg, fcfg)?;
        tracing::info!(
            method = method.as_str(),
            steps = r.steps,
            projections = r.stats.projections,
            max_excess = r.stats.max_excess,
            "filter experiment done"
        );
        rows.push(a);
        rows.push(b);
        runs.push(r);
    }
    let t0 = original[0].t;
    Ok(Experiment {
        report: ExperimentReport { rows, v_max, w_max },
        runs,
        sampled: sampled
            .iter()
            .map(|s| Sample {
                t: s.t - t0,
                pose: s.pose,
            })
            .collect(),
    })
}
