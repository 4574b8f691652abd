//! What both filters share: input validation, ordering, the control clock and the timeout.

use super::{FilterConfig, FilterStats, Rejected};
use dqdmp_dq::{DqError, Udq};

/// How an admitted sample is to be used.
#[derive(Clone, Copy, Debug)]
pub(super) enum Admit {
    /// The first sample: place the filter at rest here.
    First,
    /// Start a segment that lasts at least `min_segment_s` (1/f_h, eq. 15).
    Segment { min_segment_s: f64 },
}

/// Clock, sample bookkeeping and counters.
#[derive(Clone, Copy, Debug)]
pub(super) struct Core {
    pub dt: f64,
    /// Time of step 0 (the first sample's time).
    t0: f64,
    /// Steps taken since `t0`; time is `t0 + steps dt`, never accumulated, so it cannot drift.
    steps: u64,
    /// Time of the last accepted sample, once there is one.
    last_sample: Option<f64>,
    /// The reference is stopped after a timeout.
    pub holding: bool,
    pub stats: FilterStats,
    timeout: f64,
    sample_period: Option<f64>,
    tolerance: f64,
}

impl Core {
    pub fn new(cfg: &FilterConfig) -> Self {
        Self {
            dt: cfg.dt(),
            t0: 0.0,
            steps: 0,
            last_sample: None,
            holding: false,
            stats: FilterStats::default(),
            timeout: cfg.timeout_s,
            sample_period: cfg.sample_rate_hz.map(|r| 1.0 / r),
            tolerance: cfg.unit_tolerance,
        }
    }

    /// The time of the last output (or of the first sample before any step).
    pub fn now(&self) -> Option<f64> {
        self.last_sample
            .map(|_| self.t0 + self.steps as f64 * self.dt)
    }

    /// Steps taken since the first sample.
    pub fn step_index(&self) -> u64 {
        self.steps
    }

    /// Checks a raw array, then [`Core::admit`].
    pub fn admit_array(&mut self, t: f64, a: [f64; 8]) -> Result<(Admit, Udq), Rejected> {
        let pose = Udq::try_from_array_tol(a, self.tolerance).map_err(|e| self.invalid(e))?;
        Ok((self.admit(t, &pose)?, pose))
    }

    /// Checks a quaternion + translation, then [`Core::admit`].
    pub fn admit_pose(
        &mut self,
        t: f64,
        q: [f64; 4],
        p: [f64; 3],
    ) -> Result<(Admit, Udq), Rejected> {
        let pose = Udq::try_from_pose(q, p, self.tolerance).map_err(|e| self.invalid(e))?;
        Ok((self.admit(t, &pose)?, pose))
    }

    fn invalid(&mut self, e: DqError) -> Rejected {
        self.stats.invalid += 1;
        match e {
            DqError::NonFinite => Rejected::NonFinite,
            other => Rejected::NotUnit(other),
        }
    }

    /// Validates the time and pose of a sample and updates the bookkeeping if it is used.
    pub fn admit(&mut self, t: f64, pose: &Udq) -> Result<Admit, Rejected> {
        if !t.is_finite() || !pose.is_finite() {
            self.stats.invalid += 1;
            return Err(Rejected::NonFinite);
        }
        // A `Udq` is unit by construction, but one built with unchecked nalgebra parts may not be.
        let norm = pose.real().norm();
        if !((norm - 1.0).abs() <= self.tolerance) {
            return Err(self.invalid(DqError::NonUnitReal {
                norm,
                tolerance: self.tolerance,
            }));
        }
        let Some(last) = self.last_sample else {
            self.t0 = t;
            self.steps = 0;
            self.last_sample = Some(t);
            self.stats.accepted += 1;
            return Ok(Admit::First);
        };
        if !(t > last) {
            self.stats.out_of_order += 1;
            return Err(Rejected::OutOfOrder { t, last });
        }
        let now = self.t0 + self.steps as f64 * self.dt;
        let age = now - t;
        if age > self.timeout {
            self.stats.stale += 1;
            return Err(Rejected::Stale {
                t,
                age,
                timeout: self.timeout,
            });
        }
        if -age > self.timeout {
            self.stats.future += 1;
            return Err(Rejected::Future {
                t,
                ahead: -age,
                timeout: self.timeout,
            });
        }
        // After a hold the interval since the last sample says nothing about the tracker rate.
        let measured = if self.holding {
            0.0
        } else {
            (t - last).min(self.timeout)
        };
        self.last_sample = Some(t);
        self.holding = false;
        self.stats.accepted += 1;
        Ok(Admit::Segment {
            min_segment_s: self.sample_period.unwrap_or(measured),
        })
    }

    /// Advances the clock by one step. Returns the new time and whether the timeout has just
    /// expired (the caller stops its reference).
    pub fn advance(&mut self) -> (f64, bool) {
        self.steps += 1;
        let t = self.t0 + self.steps as f64 * self.dt;
        let expired = match self.last_sample {
            Some(last) if !self.holding && t - last > self.timeout => {
                self.holding = true;
                self.stats.holds += 1;
                // The hand stopped or the recording ended: expected, and counted in `holds`.
                tracing::info!(
                    t,
                    last_sample = last,
                    "no sample within the timeout: holding"
                );
                true
            }
            _ => false,
        };
        (t, expired)
    }

    /// Records a projection that removed `ratio − 1` of excess.
    pub fn projected(&mut self, ratio: f64) {
        self.stats.projections += 1;
        self.stats.max_excess = self.stats.max_excess.max(ratio - 1.0);
    }
}

/// Fraction `u ∈ [0, 1]` of a segment that started at step `k0` and lasts `len` seconds, at
/// step `k`. Counted in steps, not from absolute times: tracker clocks are often epoch seconds
/// (1.3e9 s), whose ulp of 2.4e-7 s would be a 2e-4 relative error on a 1 ms step.
pub(super) fn fraction(k: u64, k0: u64, dt: f64, len: f64) -> f64 {
    if len > 0.0 {
        ((k.saturating_sub(k0)) as f64 * dt / len).min(1.0)
    } else {
        1.0
    }
}

/// The sample side of a filter and its bookkeeping, the same for both methods: validation and
/// ordering live in [`Core`], and each filter only says how an admitted sample starts its
/// segment (its `apply`). Expects fields `cfg: FilterConfig`, `core: Core` and
/// `fn apply(&mut self, Admit, &Udq) -> Accepted`.
macro_rules! sample_api {
    ($ty:ident, $method:literal) => {
        impl $ty {
            /// The configuration.
            pub fn config(&self) -> &FilterConfig {
                &self.cfg
            }

            /// Counters.
            pub fn stats(&self) -> FilterStats {
                self.core.stats
            }

            /// Time of the last output, `None` before the first sample.
            pub fn now(&self) -> Option<f64> {
                self.core.now()
            }

            #[doc = concat!("A new tracker sample `x_d` taken at `t` (seconds, same clock as the ",
                $method, " filter). The first accepted sample places the filter at rest there and ",
                "starts its clock at `t`; later ones start a segment from the current reference ",
                "pose at the filter's current time.")]
            pub fn push_sample(&mut self, t: f64, pose: &Udq) -> Result<Accepted, Rejected> {
                let admit = self.core.admit(t, pose)?;
                Ok(self.apply(admit, &pose.renormalize()))
            }

            /// As `push_sample` from `[rw rx ry rz dw dx dy dz]`, checked.
            pub fn push_array(&mut self, t: f64, a: [f64; 8]) -> Result<Accepted, Rejected> {
                let (admit, pose) = self.core.admit_array(t, a)?;
                Ok(self.apply(admit, &pose))
            }

            /// As `push_sample` from a quaternion `[w x y z]` and a translation.
            pub fn push_pose(
                &mut self,
                t: f64,
                q_wxyz: [f64; 4],
                p: [f64; 3],
            ) -> Result<Accepted, Rejected> {
                let (admit, pose) = self.core.admit_pose(t, q_wxyz, p)?;
                Ok(self.apply(admit, &pose))
            }
        }
    };
}
pub(super) use sample_api;
