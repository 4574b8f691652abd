//! LERP + SLERP interpolation + position and rotation DMPs (the decoupled baseline).

use super::core::{Admit, Core, fraction};
use super::coupled::DURATION_MARGIN;
use super::{Accepted, FilterConfig, FilterOutput, FilterStats, Rejected};
use crate::DmpError;
use crate::transform::{Gains, TransformationSystem};
use dqdmp_dq::nalgebra::Vector3;
use dqdmp_dq::{Twist, Udq};

/// The rotation part of a pose as a rotation-only UDQ (so the crate's atan2 log is used).
fn rot(x: &Udq) -> Udq {
    Udq::from_rotation(&x.rotation())
}

/// `exp(w / 2)` as a rotation-only UDQ.
fn rot_exp(w: &Vector3<f64>) -> Udq {
    Udq::from_twist(&Twist::new(*w, Vector3::zeros()))
}

/// The decoupled online filter of one arm: same interface and output as
/// [`super::CoupledFilter`]; position and orientation are interpolated and filtered on their
/// own. Its limit applies to `(ω_b, ṫ)` (see [`super::TwistLimit`]).
#[derive(Clone, Debug)]
pub struct DecoupledFilter {
    cfg: FilterConfig,
    core: Core,
    seg_k0: u64,
    p_start: Vector3<f64>,
    p_disp: Vector3<f64>,
    p_len: f64,
    p_u: f64,
    /// Rotation-only UDQs; `q_disp` is the body rotation vector of the SLERP.
    q_start: Udq,
    q_disp: Vector3<f64>,
    q_len: f64,
    q_u: f64,
    ref_p: Vector3<f64>,
    ref_q: Udq,
    /// Position DMP: `x = p − g` (world), `y = τ ṫ`.
    pos: TransformationSystem<3>,
    /// Rotation DMP: `x = 2 log(g* q)` (body), `y = τ ω_b`.
    rot: TransformationSystem<3>,
    p: Vector3<f64>,
    q: Udq,
}

super::core::sample_api!(DecoupledFilter, "decoupled");

impl DecoupledFilter {
    /// A filter that waits for its first sample.
    pub fn new(config: FilterConfig) -> Result<Self, DmpError> {
        config.validate()?;
        let gains = Gains::critically_damped(config.stiffness)?;
        let z = Vector3::zeros();
        Ok(Self {
            cfg: config,
            core: Core::new(&config),
            seg_k0: 0,
            p_start: z,
            p_disp: z,
            p_len: 0.0,
            p_u: 1.0,
            q_start: Udq::identity(),
            q_disp: z,
            q_len: 0.0,
            q_u: 1.0,
            ref_p: z,
            ref_q: Udq::identity(),
            pos: TransformationSystem::at_rest(gains, z),
            rot: TransformationSystem::at_rest(gains, z),
            p: z,
            q: Udq::identity(),
        })
    }

    /// The current filtered pose.
    pub fn pose(&self) -> Udq {
        Udq::from_rt(&self.q.rotation(), &self.p)
    }

    fn apply(&mut self, admit: Admit, x_d: &Udq) -> Accepted {
        let target_p = x_d.translation();
        let target_q = rot(x_d);
        match admit {
            Admit::First => {
                self.p = target_p;
                self.q = target_q;
                self.ref_p = target_p;
                self.ref_q = target_q;
                self.p_start = target_p;
                self.q_start = target_q;
                self.p_disp = Vector3::zeros();
                self.q_disp = Vector3::zeros();
                (self.p_len, self.q_len, self.p_u, self.q_u) = (0.0, 0.0, 1.0, 1.0);
                self.pos.y = Vector3::zeros();
                self.rot.y = Vector3::zeros();
                Accepted {
                    initialised: true,
                    segment_s: 0.0,
                    speed_limited: false,
                }
            }
            Admit::Segment { min_segment_s } => {
                let lim = &self.cfg.limit;
                self.p_start = self.ref_p;
                self.p_disp = target_p - self.ref_p;
                // The SLERP's body rotation vector, the short way (canonical sign).
                self.q_start = self.ref_q.renormalize();
                self.q_disp = self.q_start.error_twist(&target_q).w;
                let t_p = lim.linear_ratio(&self.p_disp) * DURATION_MARGIN;
                let t_r = lim.angular_ratio(&self.q_disp) * DURATION_MARGIN;
                self.p_len = t_p.max(min_segment_s);
                self.q_len = t_r.max(min_segment_s);
                (self.p_u, self.q_u) = (0.0, 0.0);
                self.seg_k0 = self.core.step_index();
                Accepted {
                    initialised: false,
                    segment_s: self.p_len.max(self.q_len),
                    speed_limited: t_p.max(t_r) > min_segment_s,
                }
            }
        }
    }

    /// See [`super::CoupledFilter::step`]. Allocation-free.
    pub fn step(&mut self) -> Option<FilterOutput> {
        self.core.now()?;
        let dt = self.core.dt;
        let tau = self.cfg.tau;
        let (t, expired) = self.core.advance();
        if expired {
            self.p_start = self.ref_p;
            self.q_start = self.ref_q;
            self.p_disp = Vector3::zeros();
            self.q_disp = Vector3::zeros();
            (self.p_u, self.q_u) = (1.0, 1.0);
        }

        // LERP and SLERP, each on its own clock fraction.
        let up = fraction(self.core.step_index(), self.seg_k0, dt, self.p_len);
        let uq = fraction(self.core.step_index(), self.seg_k0, dt, self.q_len);
        let mut ref_tdot = Vector3::zeros();
        let mut ref_w = Vector3::zeros();
        if up > self.p_u {
            self.ref_p = self.p_start + self.p_disp * up;
            ref_tdot = self.p_disp * ((up - self.p_u) / dt);
            self.p_u = up;
        }
        if uq > self.q_u {
            self.ref_q = self.q_start * rot_exp(&(self.q_disp * uq));
            ref_w = self.q_disp * ((uq - self.q_u) / dt);
            self.q_u = uq;
        }

        // Position DMP (world) and rotation DMP (body), then the limit on (ω_b, ṫ).
        let w0 = self.rot.velocity(tau);
        let v0 = self.pos.velocity(tau);
        self.pos.x = self.p - self.ref_p;
        self.pos.step_unforced(&Vector3::zeros(), tau, dt);
        self.rot.x = -self.q.error_twist(&self.ref_q).w;
        self.rot.step_unforced(&Vector3::zeros(), tau, dt);
        let raw = Twist::new(self.rot.velocity(tau), self.pos.velocity(tau));
        let ratio = self.cfg.limit.ratio(&raw);
        let lim = if ratio > 1.0 {
            self.core.projected(ratio);
            let p = self.cfg.limit.project(&raw);
            self.rot.y = p.w * tau;
            self.pos.y = p.v * tau;
            p
        } else {
            raw
        };
        let (w1, v1) = (lim.w, lim.v);
        self.p += (v0 + v1) * (0.5 * dt);
        self.q = (self.q * rot_exp(&((w0 + w1) * (0.5 * dt)))).renormalize();

        let pose = Udq::from_rt(&self.q.rotation(), &self.p);
        let body = |w: Vector3<f64>, tdot: Vector3<f64>, x: &Udq| {
            Twist::new(w, x.rotation().inverse_transform_vector(&tdot))
        };
        let vel = body(w1, v1, &self.q);
        let prev = body(w0, v0, &self.q);
        let reference = Udq::from_rt(&self.ref_q.rotation(), &self.ref_p);
        Some(FilterOutput {
            t,
            pose,
            vel,
            acc: (vel - prev) * (1.0 / dt),
            reference,
            reference_vel: body(ref_w, ref_tdot, &self.ref_q),
            holding: self.core.holding,
        })
    }
}
