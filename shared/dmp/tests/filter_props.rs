//! Property tests: no output step of either filter ever exceeds the twist limit.

use dqdmp_dmp::filter::{Filter, FilterConfig, FilterOutput, Method, TwistLimit};
use dqdmp_dq::nalgebra::{Matrix3, UnitQuaternion, Vector3};
use dqdmp_dq::{Twist, Udq};
use proptest::prelude::*;

const REL_TOL: f64 = 1e-9;

/// The finite-difference twist of one step, in the method's limit convention: what the robot
/// sees between two set-points, independent of the reported velocity. Written here from the
/// matrix form of SE(3) (rotation log by atan2, t = J(ω) v solved by LU), not with the dual
/// quaternion log under test.
fn fd_twist(method: Method, a: &Udq, b: &Udq, dt: f64) -> Twist {
    let (ra, rb) = (a.rotation(), b.rotation());
    let rel = ra.inverse() * rb;
    let w = rotation_log(&rel);
    match method {
        Method::Coupled => {
            // Exponential coordinates of a⁻¹ b: t = J(ω) v with the left Jacobian of SO(3).
            let t = ra.inverse_transform_vector(&(b.translation() - a.translation()));
            let th = w.norm();
            let k = w.cross_matrix();
            let (c1, c2) = if th < 1e-4 {
                (0.5 - th * th / 24.0, 1.0 / 6.0 - th * th / 120.0)
            } else {
                (
                    (1.0 - th.cos()) / (th * th),
                    (th - th.sin()) / (th * th * th),
                )
            };
            let j = Matrix3::identity() + k * c1 + k * k * c2;
            let v = j.lu().solve(&t).expect("J(ω) is invertible for |ω| < 2π");
            Twist::new(w / dt, v / dt)
        }
        Method::Decoupled => Twist::new(w / dt, (b.translation() - a.translation()) / dt),
    }
}

/// The rotation vector of a unit quaternion, by atan2 on the shorter of q and −q.
fn rotation_log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let (mut w, mut v) = (q.w, q.imag());
    if w < 0.0 {
        (w, v) = (-w, -v);
    }
    let s = v.norm();
    if s < 1e-12 {
        return v * (2.0 / w);
    }
    v * (2.0 * s.atan2(w) / s)
}

fn simulate(
    method: Method,
    cfg: FilterConfig,
    samples: &[(f64, Udq)],
    settle: f64,
) -> (Vec<FilterOutput>, Filter) {
    let mut f = Filter::new(method, cfg).expect("config");
    let dt = cfg.dt();
    let end = samples.last().map_or(0.0, |s| s.0) + settle;
    let mut out = Vec::new();
    let mut next = 0;
    loop {
        let now = f.now().unwrap_or(samples[0].0);
        while next < samples.len() && samples[next].0 <= now + 0.5 * dt {
            f.push_sample(samples[next].0, &samples[next].1)
                .expect("accepted");
            next += 1;
        }
        if now >= end {
            return (out, f);
        }
        out.push(f.step().expect("initialised"));
    }
}

/// Every reported twist (filtered and interpolated) and every finite-difference twist is under
/// the limit; returns the largest ratio seen.
fn check_limit(
    method: Method,
    lim: &TwistLimit,
    out: &[FilterOutput],
    dt: f64,
) -> Result<f64, TestCaseError> {
    let mut worst: f64 = 0.0;
    for (k, o) in out.iter().enumerate() {
        let mut ratios = vec![
            lim.ratio(&method.limited_twist(&o.pose, &o.vel)),
            lim.ratio(&method.limited_twist(&o.reference, &o.reference_vel)),
        ];
        if k > 0 {
            ratios.push(lim.ratio(&fd_twist(method, &out[k - 1].pose, &o.pose, dt)));
            ratios.push(lim.ratio(&fd_twist(method, &out[k - 1].reference, &o.reference, dt)));
        }
        for r in ratios {
            prop_assert!(
                r <= 1.0 + REL_TOL,
                "{method:?} step {k} at t {}: ratio {r}",
                o.t
            );
            worst = worst.max(r);
        }
    }
    Ok(worst)
}

fn arb_pose(max_t: f64, max_angle: f64) -> impl Strategy<Value = Udq> {
    (
        prop::array::uniform3(-1.0f64..1.0),
        0.0..max_angle,
        prop::array::uniform3(-max_t..max_t),
    )
        .prop_map(|(axis, angle, t)| {
            let a = Vector3::from(axis);
            let r = if a.norm() > 1e-3 {
                UnitQuaternion::from_scaled_axis(a.normalize() * angle)
            } else {
                UnitQuaternion::identity()
            };
            Udq::from_rt(&r, &Vector3::from(t))
        })
}

/// Irregular sample times at 2-140 Hz.
fn times(n: usize) -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(1.0 / 140.0..0.5f64, n).prop_map(|dts| {
        let mut t = 100.0;
        dts.iter()
            .map(|dt| {
                t += dt;
                t
            })
            .collect()
    })
}

fn arb_limit() -> impl Strategy<Value = TwistLimit> {
    prop_oneof![
        (0.1..2.0f64, 0.1..2.0f64).prop_map(|(w, v)| TwistLimit::norm(w, v)),
        prop::array::uniform6(0.1..2.0f64).prop_map(|max| TwistLimit::PerComponent { max }),
    ]
}

fn arb_method() -> impl Strategy<Value = Method> {
    prop_oneof![Just(Method::Coupled), Just(Method::Decoupled)]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    /// General inputs (large rotations, jumps, flips of sign) under norm and per-component
    /// limits, any stiffness: the invariant holds at every step.
    #[test]
    fn no_step_exceeds_the_limit(
        method in arb_method(),
        limit in arb_limit(),
        k in 10.0..200.0f64,
        poses in prop::collection::vec(arb_pose(1.0, 3.1), 8),
        flips in prop::collection::vec(any::<bool>(), 8),
        ts in times(8),
    ) {
        let samples: Vec<(f64, Udq)> = ts.iter().zip(&poses).zip(&flips)
            .map(|((t, x), f)| (*t, if *f { x.negated() } else { *x }))
            .collect();
        let cfg = FilterConfig { limit, stiffness: k, ..Default::default() };
        let (out, f) = simulate(method, cfg, &samples, 1.0);
        check_limit(method, &limit, &out, cfg.dt())?;
        // The projection is a guard that trims the small SE(3) coupling excess (measured
        // under 0.5 %, and none at all in norm mode so far), not what shapes the motion.
        prop_assert!(f.stats().max_excess < 0.05, "{:?}", f.stats());
    }

    /// Where the follower is linear (pure translation, or motion along one fixed screw for the
    /// coupled filter) its velocity is a convex combination of the reference's, so the bound
    /// holds by itself: the safety projection never acts.
    #[test]
    fn the_linear_follower_needs_no_projection(
        method in arb_method(),
        w_max in 0.1..2.0f64,
        v_max in 0.1..2.0f64,
        k in 10.0..200.0f64,
        offsets in prop::collection::vec(prop::array::uniform3(-1.0..1.0f64), 8),
        along in prop::collection::vec(-2.0..2.0f64, 8),
        screw in prop::array::uniform6(-1.0..1.0f64),
        ts in times(8),
        on_screw in any::<bool>(),
    ) {
        let x0 = Udq::from_rt(&UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.2, 0.5)), &Vector3::new(0.5, 0.0, 1.0));
        let xi = Twist::from_array(screw);
        let coupled_screw = on_screw && method == Method::Coupled;
        let samples: Vec<(f64, Udq)> = ts.iter().enumerate().map(|(i, t)| {
            let x = if coupled_screw {
                x0 * Udq::from_twist(&(xi * along[i]))
            } else {
                Udq::from_translation(&Vector3::from(offsets[i])) * x0
            };
            (*t, x)
        }).collect();
        let limit = TwistLimit::norm(w_max, v_max);
        let cfg = FilterConfig { limit, stiffness: k, ..Default::default() };
        let (out, f) = simulate(method, cfg, &samples, 1.0);
        check_limit(method, &limit, &out, cfg.dt())?;
        prop_assert_eq!(f.stats().projections, 0);
    }
}
