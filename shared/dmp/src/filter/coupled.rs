//! ScLERP interpolation + DQ-DMP filter (the paper's coupled method).

use super::core::{Admit, Core, fraction};
use super::{Accepted, FilterConfig, FilterOutput, FilterStats, Rejected};
use crate::DmpError;
use crate::transform::{Gains, TransformationSystem};
use dqdmp_dq::nalgebra::Vector6;
use dqdmp_dq::{Twist, Udq};

/// Rounding margin on `T_m` so that `|ξ| / T_m` cannot land an ulp above the limit.
pub(super) const DURATION_MARGIN: f64 = 1.0 + 1e-12;

/// The coupled online filter of one arm. See the [module docs](super).
#[derive(Clone, Debug)]
pub struct CoupledFilter {
    cfg: FilterConfig,
    core: Core,
    /// ScLERP segment: start pose, full displacement `ξ` (body of the start), start time,
    /// duration `T_q`, and the fraction reached.
    seg_start: Udq,
    seg_disp: Twist,
    seg_k0: u64,
    seg_len: f64,
    seg_u: f64,
    /// `exp(ξ dt / (2 T_q))`: one full step along the segment, so a step inside a segment
    /// costs one product instead of an exponential (re-anchored exactly at the segment end).
    seg_inc: Udq,
    reference: Udq,
    /// `x` = screw displacement of the pose from the goal (recomputed each step), `y` = τ η
    /// with η the body velocity twist.
    ts: TransformationSystem<6>,
    pose: Udq,
}

super::core::sample_api!(CoupledFilter, "coupled");

impl CoupledFilter {
    /// A filter that waits for its first sample.
    pub fn new(config: FilterConfig) -> Result<Self, DmpError> {
        config.validate()?;
        let gains = Gains::critically_damped(config.stiffness)?;
        Ok(Self {
            cfg: config,
            core: Core::new(&config),
            seg_start: Udq::identity(),
            seg_disp: Twist::ZERO,
            seg_k0: 0,
            seg_len: 0.0,
            seg_u: 1.0,
            seg_inc: Udq::identity(),
            reference: Udq::identity(),
            ts: TransformationSystem::at_rest(gains, Vector6::zeros()),
            pose: Udq::identity(),
        })
    }

    /// The current filtered pose.
    pub fn pose(&self) -> Udq {
        self.pose
    }

    /// The current body velocity twist.
    pub fn velocity(&self) -> Twist {
        Twist::from_vector6(&self.ts.velocity(self.cfg.tau))
    }

    fn apply(&mut self, admit: Admit, x_d: &Udq) -> Accepted {
        match admit {
            Admit::First => {
                self.pose = *x_d;
                self.reference = *x_d;
                self.seg_start = *x_d;
                self.seg_disp = Twist::ZERO;
                self.seg_len = 0.0;
                self.seg_u = 1.0;
                self.ts.x = Vector6::zeros();
                self.ts.y = Vector6::zeros();
                Accepted {
                    initialised: true,
                    segment_s: 0.0,
                    speed_limited: false,
                }
            }
            Admit::Segment { min_segment_s } => {
                // eq. 13 (canonical sign: the short way even if the tracker flipped q to −q).
                let disp = self.reference.error_twist(x_d);
                let t_m = self.cfg.limit.ratio(&disp) * DURATION_MARGIN;
                let t_q = t_m.max(min_segment_s);
                self.seg_start = self.reference.renormalize();
                self.seg_disp = disp;
                self.seg_k0 = self.core.step_index();
                self.seg_len = t_q;
                self.seg_u = 0.0;
                self.seg_inc = if t_q > 0.0 {
                    Udq::from_twist(&(disp * (self.core.dt / t_q)))
                } else {
                    Udq::identity()
                };
                Accepted {
                    initialised: false,
                    segment_s: t_q,
                    speed_limited: t_m > min_segment_s,
                }
            }
        }
    }

    /// Advances one control period 1/f_c and returns the set-point; `None` before the first
    /// sample. Allocation-free.
    pub fn step(&mut self) -> Option<FilterOutput> {
        self.core.now()?;
        let dt = self.core.dt;
        let tau = self.cfg.tau;
        let (t, expired) = self.core.advance();
        if expired {
            // Stop the reference where it is; the DMP decelerates the output smoothly.
            self.seg_start = self.reference;
            self.seg_disp = Twist::ZERO;
            self.seg_u = 1.0;
        }

        // ScLERP (eq. 16) to this step's time: the goal of the step.
        let u = fraction(self.core.step_index(), self.seg_k0, dt, self.seg_len);
        let du = u - self.seg_u;
        let reference_vel = if du > 0.0 {
            self.reference = if u < 1.0 {
                self.reference * self.seg_inc
            } else {
                self.seg_start * Udq::from_twist(&self.seg_disp)
            };
            self.seg_u = u;
            self.seg_disp * (du / dt)
        } else {
            Twist::ZERO
        };

        // DQ-DMP without forcing term towards the new reference (eq. 10-12).
        let v0 = self.velocity();
        self.ts.x = -self.pose.error_twist(&self.reference).to_vector6();
        self.ts.step_unforced(&Vector6::zeros(), tau, dt);
        let raw = Twist::from_vector6(&self.ts.velocity(tau));
        let ratio = self.cfg.limit.ratio(&raw);
        let v1 = if ratio > 1.0 {
            self.core.projected(ratio);
            let p = self.cfg.limit.project(&raw);
            self.ts.y = p.to_vector6() * tau;
            p
        } else {
            raw
        };
        // The trapezoidal step moves the displacement by dt times the mean velocity; applying
        // it as a body twist keeps the state velocity the true body twist of the motion.
        let mean = (v0 + v1) * 0.5;
        self.pose = (self.pose * Udq::from_twist(&(mean * dt))).renormalize();

        Some(FilterOutput {
            t,
            pose: self.pose,
            vel: v1,
            acc: (v1 - v0) * (1.0 / dt),
            reference: self.reference,
            reference_vel,
            holding: self.core.holding,
        })
    }
}
