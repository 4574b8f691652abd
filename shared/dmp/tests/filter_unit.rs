//! Online filter: closed-form responses and input robustness.

use dqdmp_dmp::filter::{
    CoupledFilter, Filter, FilterConfig, FilterOutput, Method, Rejected, TwistLimit,
};
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};
use dqdmp_dq::{Twist, Udq};

fn pose(axis: [f64; 3], angle: f64, t: [f64; 3]) -> Udq {
    let r = UnitQuaternion::from_scaled_axis(Vector3::from(axis).normalize() * angle);
    Udq::from_rt(&r, &Vector3::from(t))
}

/// Feeds `samples` at their times (each at the first step at or after it) and steps until
/// `until` seconds after the first sample.
fn run(f: &mut Filter, samples: &[(f64, Udq)], until: f64) -> Vec<FilterOutput> {
    let dt = f.config().dt();
    let t0 = samples[0].0;
    let mut out = Vec::new();
    let mut next = 0;
    loop {
        let now = f.now().unwrap_or(t0);
        while next < samples.len() && samples[next].0 <= now + 0.5 * dt {
            f.push_sample(samples[next].0, &samples[next].1)
                .expect("sample accepted");
            next += 1;
        }
        if now - t0 >= until {
            return out;
        }
        out.push(f.step().expect("initialised"));
    }
}

/// Screw displacement size `|ω| + |v|` between two poses.
fn dist(a: &Udq, b: &Udq) -> f64 {
    let e = a.error_twist(b);
    e.w.norm() + e.v.norm()
}

#[test]
fn constant_twist_input_reproduces_a_screw_motion() {
    let x0 = pose([1.0, 2.0, 3.0], 0.4, [0.3, -0.2, 0.5]);
    // Body twist of a screw about an axis through (0.4, 0.1, 0) with pitch 0.2 m/rad.
    let w = Vector3::new(0.2, -0.5, 1.0).normalize() * 0.3;
    let p = Vector3::new(0.4, 0.1, 0.0);
    let xi = Twist::new(w, p.cross(&w) + w * 0.2);
    let rate = 50.0;
    let samples: Vec<(f64, Udq)> = (0..=300)
        .map(|i| {
            let t = i as f64 / rate;
            (t, x0 * Udq::from_twist(&(xi * t)))
        })
        .collect();
    let cfg = FilterConfig {
        sample_rate_hz: Some(rate),
        ..Default::default()
    };
    let out = run(
        &mut Filter::new(Method::Coupled, cfg).expect("ok"),
        &samples,
        6.0,
    );
    let delay = 1.0 / rate; // A sample starts its segment when it arrives.
    let lag = 2.0 / cfg.stiffness.sqrt(); // Type-1 lag D/K of the critically damped follower.
    let mut checked = 0;
    for (k, o) in out.iter().enumerate() {
        if o.t > delay && o.t <= 6.0 {
            let want = x0 * Udq::from_twist(&(xi * (o.t - delay)));
            assert!(dist(&o.reference, &want) < 1e-9, "reference at {}", o.t);
            let dv = o.reference_vel - xi;
            assert!(
                dv.w.norm() + dv.v.norm() < 1e-9,
                "reference twist at {}",
                o.t
            );
            // The frame origin moves on a helix at constant speed |v|: chord speed over a
            // 1 ms step differs from the arc speed by (ω dt)²/24 only.
            if k > 0 && out[k - 1].t > delay {
                let chord = (o.reference.translation() - out[k - 1].reference.translation()).norm()
                    / cfg.dt();
                assert!((chord - xi.v.norm()).abs() < 1e-6 * xi.v.norm());
            }
            checked += 1;
        }
        if o.t > 4.0 && o.t <= 6.0 {
            // Steady state: the same screw at the same speed, lagging by D/K.
            let d = o.vel - xi;
            assert!(d.w.norm() + d.v.norm() < 1e-6, "filtered twist at {}", o.t);
            let want = x0 * Udq::from_twist(&(xi * (o.t - delay - lag)));
            assert!(dist(&o.pose, &want) < 2.0 * cfg.dt() * (xi.w.norm() + xi.v.norm()));
        }
    }
    assert!(checked > 5000);
}

/// Position along the screw of `x1 = x0 exp(ξ/2)`: `x = x0 exp(s ξ/2)` ⇒ `2 ln(x* x1) = (1−s) ξ`.
fn screw_fraction(x: &Udq, x1: &Udq, xi: &Twist) -> (f64, f64) {
    let e = x.error_twist(x1).to_vector6();
    let xv = xi.to_vector6();
    let along = e.dot(&xv) / xv.norm_squared();
    (1.0 - along, (e - xv * along).norm())
}

#[test]
fn step_input_gives_the_critically_damped_response_without_overshoot() {
    let x0 = pose([0.0, 1.0, 1.0], 0.3, [0.1, 0.2, 0.3]);
    let xi = Twist::new(Vector3::new(0.3, -0.6, 0.4), Vector3::new(0.2, 0.1, -0.15));
    let x1 = x0 * Udq::from_twist(&xi);
    let cfg = FilterConfig {
        // Limits far away and f_h = f_c: the reference jumps in one step.
        limit: TwistLimit::norm(1e4, 1e4),
        sample_rate_hz: Some(1000.0),
        timeout_s: 100.0,
        ..Default::default()
    };
    let mut f = Filter::new(Method::Coupled, cfg).expect("ok");
    let out = run(&mut f, &[(0.0, x0), (0.001, x1)], 3.0);
    let w = cfg.stiffness.sqrt();
    let mut prev_s = 0.0;
    for o in &out {
        let (s, off_screw) = screw_fraction(&o.pose, &x1, &xi);
        // Stays on the screw of the step, moves forward only, never past the goal.
        assert!(off_screw < 1e-9, "left the screw by {off_screw}");
        assert!(
            s >= prev_s - 1e-12 && s <= 1.0 + 1e-12,
            "s = {s} after {prev_s}"
        );
        assert!(o.vel.to_vector6().dot(&xi.to_vector6()) >= -1e-12);
        prev_s = s;
        // Closed form from rest: s(t) = 1 − (1 + ωt) e^{−ωt}, the step taking effect at 2 ms.
        let t = (o.t - 0.0015).max(0.0);
        let exact = 1.0 - (1.0 + w * t) * (-w * t).exp();
        assert!(
            (s - exact).abs() < 2e-3,
            "t {}: s {s} closed form {exact}",
            o.t
        );
    }
    assert!(prev_s > 1.0 - 1e-6);
}

#[test]
fn a_speed_limited_ramp_is_followed_without_velocity_overshoot() {
    for method in [Method::Coupled, Method::Decoupled] {
        let x0 = pose([1.0, 0.0, 0.0], 0.2, [0.0, 0.0, 0.0]);
        // Pure translation for the decoupled filter, whose path is then the same screw.
        let xi = match method {
            Method::Coupled => Twist::new(Vector3::new(0.0, 0.0, 1.0), Vector3::new(0.3, 0.7, 0.0)),
            Method::Decoupled => Twist::new(Vector3::zeros(), Vector3::new(0.6, 1.4, 0.0)),
        };
        let x1 = x0 * Udq::from_twist(&xi);
        let cfg = FilterConfig {
            sample_rate_hz: Some(100.0),
            timeout_s: 100.0,
            ..Default::default()
        };
        let mut f = Filter::new(method, cfg).expect("ok");
        let out = run(&mut f, &[(0.0, x0), (0.01, x1)], 7.0);
        let lim = cfg.limit;
        let ref_ratio = out
            .iter()
            .map(|o| lim.ratio(&o.reference_vel))
            .fold(0.0, f64::max);
        assert!(
            (ref_ratio - 1.0).abs() < 1e-9,
            "{method:?}: the ramp runs at the limit"
        );
        let mut peak: f64 = 0.0;
        let mut prev_s = 0.0;
        for o in &out {
            let r = lim.ratio(&method.limited_twist(&o.pose, &o.vel));
            assert!(
                r <= 1.0 + 1e-9,
                "{method:?}: speed above the ramp's at {}",
                o.t
            );
            peak = peak.max(r);
            let (s, _) = screw_fraction(&o.pose, &x1, &xi);
            assert!(s >= prev_s - 1e-12 && s <= 1.0 + 1e-12);
            prev_s = s;
        }
        // It does reach the ramp speed (the ramp lasts 2 s, many time constants).
        assert!(peak > 1.0 - 1e-4, "{method:?}: peak {peak}");
        assert!(
            f.stats().projections == 0,
            "{method:?}: linear case needs no projection"
        );
        let last = out.last().expect("ok");
        assert!(last.vel.w.norm() + last.vel.v.norm() < 1e-6);
        assert!(dist(&last.pose, &x1) < 1e-6);
    }
}

#[test]
fn a_timeout_stops_the_reference_and_brings_the_output_to_rest_smoothly() {
    let x0 = Udq::identity();
    let x1 = Udq::from_translation(&Vector3::new(2.0, 0.0, 0.0)); // 4 s at 0.5 m/s
    let cfg = FilterConfig {
        sample_rate_hz: Some(100.0),
        timeout_s: 0.5,
        ..Default::default()
    };
    let mut f = Filter::new(Method::Coupled, cfg).expect("ok");
    let out = run(&mut f, &[(0.0, x0), (0.01, x1)], 4.0);
    assert_eq!(f.stats().holds, 1);
    let first_hold = out.iter().position(|o| o.holding).expect("holds");
    // Last sample at 0.01 s, timeout 0.5 s.
    assert!(
        (out[first_hold].t - 0.511).abs() < 1.5e-3,
        "hold at {}",
        out[first_hold].t
    );
    let frozen = out[first_hold].reference.translation().x;
    assert!(
        frozen > 0.2 && frozen < 0.26,
        "reference stopped at {frozen}"
    );
    let mut max_dv: f64 = 0.0;
    for w in out.windows(2) {
        max_dv = max_dv.max((w[1].vel.v - w[0].vel.v).norm());
        assert!(w[1].vel.v.x >= -1e-12, "no reversal");
        assert!(
            w[1].pose.translation().x <= frozen + 1e-12,
            "no overshoot past the stop"
        );
    }
    // Continuous: the per-step change is the DMP's, not the reference's 0.5 m/s stop.
    assert!(max_dv < 0.005, "{max_dv}");
    let last = out.last().expect("ok");
    assert!(last.vel.v.norm() < 1e-6 && (last.pose.translation().x - frozen).abs() < 1e-6);
    // A new sample resumes.
    let t = f.now().expect("ok");
    f.push_sample(t, &x1).expect("accepted after the hold");
    let o = f.step().expect("ok");
    assert!(!o.holding && o.reference_vel.v.x > 0.49);
}

#[test]
fn sign_flipped_samples_give_the_same_output() {
    for method in [Method::Coupled, Method::Decoupled] {
        let samples: Vec<(f64, Udq)> = (0..12)
            .map(|i| {
                let a = i as f64;
                let t = 0.07 * a + 0.03 * (a * 1.7).sin().abs();
                (
                    t,
                    pose(
                        [a.sin(), 1.0, a.cos()],
                        0.5 + 0.4 * (a * 0.9).sin(),
                        [0.1 * a.cos(), 0.05 * a, 0.2],
                    ),
                )
            })
            .collect();
        let flipped: Vec<(f64, Udq)> = samples
            .iter()
            .enumerate()
            .map(|(i, (t, x))| (*t, if i % 2 == 1 { x.negated() } else { *x }))
            .collect();
        let cfg = FilterConfig::default();
        let a = run(&mut Filter::new(method, cfg).expect("ok"), &samples, 3.0);
        let b = run(&mut Filter::new(method, cfg).expect("ok"), &flipped, 3.0);
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert!(x.pose.dist_up_to_sign(&y.pose) < 1e-12);
            assert!(x.reference.dist_up_to_sign(&y.reference) < 1e-12);
            let d = x.vel - y.vel;
            assert!(d.w.norm() + d.v.norm() < 1e-12);
        }
        // Never the long way: the angle turned equals the sum of the short angles between
        // samples (a long-way turn would add 2π − 2θ for one of them).
        let turned: f64 = a
            .windows(2)
            .map(|w| w[0].reference.error_twist(&w[1].reference).w.norm())
            .sum();
        let short: f64 = samples
            .windows(2)
            .map(|w| w[0].1.error_twist(&w[1].1).w.norm())
            .sum();
        assert!(
            turned <= short + 1e-9,
            "{method:?}: turned {turned}, short path {short}"
        );
    }
}

#[test]
fn bad_samples_are_rejected_with_a_reason_and_change_nothing() {
    let cfg = FilterConfig::default();
    let mut f = CoupledFilter::new(cfg).expect("ok");
    let mut clean = CoupledFilter::new(cfg).expect("ok");
    assert!(f.step().is_none(), "no output before the first sample");
    let x0 = pose([0.0, 0.0, 1.0], 0.1, [0.0, 0.0, 0.0]);
    let x1 = pose([0.0, 0.0, 1.0], 0.3, [0.1, 0.0, 0.0]);
    for g in [&mut f, &mut clean] {
        assert!(g.push_sample(1.0, &x0).expect("ok").initialised);
        g.push_sample(1.01, &x1).expect("ok");
    }
    let mut nan = x1.to_array();
    nan[5] = f64::NAN;
    assert_eq!(f.push_array(1.02, nan), Err(Rejected::NonFinite));
    assert_eq!(f.push_sample(f64::NAN, &x1), Err(Rejected::NonFinite));
    assert_eq!(
        f.push_pose(1.02, [1.0, 0.0, 0.0, 0.0], [f64::INFINITY, 0.0, 0.0]),
        Err(Rejected::NonFinite)
    );
    assert!(matches!(
        f.push_pose(1.02, [1.01, 0.0, 0.0, 0.0], [0.0; 3]),
        Err(Rejected::NotUnit(_))
    ));
    let mut off = x1.to_array();
    off[0] *= 1.01;
    assert!(matches!(f.push_array(1.02, off), Err(Rejected::NotUnit(_))));
    assert!(matches!(
        f.push_sample(1.005, &x0),
        Err(Rejected::OutOfOrder { .. })
    ));
    assert!(matches!(
        f.push_sample(1.01, &x0),
        Err(Rejected::OutOfOrder { .. })
    ));
    let s = f.stats();
    assert_eq!(
        (s.invalid, s.out_of_order, s.accepted, s.rejected()),
        (5, 2, 2, 7)
    );
    for _ in 0..2000 {
        let (a, b) = (f.step().expect("ok"), clean.step().expect("ok"));
        assert_eq!(a, b, "rejected samples must not change the output");
    }
    // Older than the timeout behind the clock (now 3.0 s, timeout 1 s): stale.
    assert!(matches!(
        f.push_sample(1.5, &x0),
        Err(Rejected::Stale { .. })
    ));
    assert_eq!(f.stats().stale, 1);
    // A tracker clock jump ahead is refused too, or every later sample would be "old".
    assert!(matches!(
        f.push_sample(4.5, &x0),
        Err(Rejected::Future { .. })
    ));
    assert_eq!(f.stats().future, 1);
    assert!("sideways".parse::<Method>().is_err());
    assert_eq!("decoupled".parse::<Method>(), Ok(Method::Decoupled));
    // Within 1e-3 of unit: renormalised and used.
    let mut near = x1.to_array();
    for c in &mut near {
        *c *= 1.0005;
    }
    assert!(f.push_array(2.9, near).is_ok());
    // Bad configurations are errors, not panics.
    for bad in [
        FilterConfig {
            stiffness: -1.0,
            ..cfg
        },
        FilterConfig {
            control_rate_hz: 5.0,
            ..cfg
        },
        FilterConfig {
            limit: TwistLimit::norm(0.5, f64::NAN),
            ..cfg
        },
        FilterConfig {
            sample_rate_hz: Some(0.0),
            ..cfg
        },
    ] {
        assert!(CoupledFilter::new(bad).is_err());
    }
}

#[test]
fn config_reads_from_json_with_defaults_and_rejects_unknown_fields() {
    let cfg: FilterConfig = serde_json::from_str(
        r#"{"limit": {"mode": "per_component", "max": [1, 1, 1, 0.2, 0.2, 0.2]}, "stiffness": 80}"#,
    )
    .expect("valid config");
    assert_eq!(
        cfg.limit,
        TwistLimit::PerComponent {
            max: [1.0, 1.0, 1.0, 0.2, 0.2, 0.2]
        }
    );
    assert_eq!(
        (cfg.stiffness, cfg.tau, cfg.control_rate_hz),
        (80.0, 1.0, 1000.0)
    );
    let back: FilterConfig =
        serde_json::from_str(&serde_json::to_string(&cfg).expect("ser")).expect("de");
    assert_eq!(back, cfg);
    assert!(serde_json::from_str::<FilterConfig>(r#"{"stifness": 80}"#).is_err());
}

#[test]
fn sclerp_moves_on_a_screw_arc_and_the_decoupled_interpolation_on_a_line() {
    // Fig. 5: a rotation of 1 rad about a vertical axis 0.3 m from the start, plus a rise.
    let x0 = Udq::from_translation(&Vector3::new(0.3, 0.0, 0.0));
    let w = Vector3::new(0.0, 0.0, 1.0);
    let xi = Twist::new(w, Vector3::new(0.3, 0.0, 0.0).cross(&w) * -1.0 + w * 0.1);
    let x1 = x0 * Udq::from_twist(&xi);
    let cfg = FilterConfig {
        timeout_s: 10.0,
        ..Default::default()
    };
    for method in [Method::Coupled, Method::Decoupled] {
        let mut f = Filter::new(method, cfg).expect("ok");
        let out = run(&mut f, &[(0.0, x0), (0.001, x1)], 3.0);
        let t0 = x0.translation();
        let t1 = x1.translation();
        let mut max_off_line: f64 = 0.0;
        for o in &out {
            let p = o.reference.translation();
            let d = t1 - t0;
            let u = (p - t0).dot(&d) / d.norm_squared();
            max_off_line = max_off_line.max((p - t0 - d * u).norm());
            if method == Method::Coupled {
                // On the screw: x0 exp(s ξ/2) for the fraction s of the way.
                let (s, off) = screw_fraction(&o.reference, &x1, &xi);
                assert!(off < 1e-9 && (-1e-12..=1.0 + 1e-12).contains(&s));
                // The origin stays 0.3 m from the axis (a helix).
                let axis_dist = (p - Vector3::new(0.0, 0.0, p.z)).norm();
                assert!((axis_dist - 0.3).abs() < 1e-9, "{axis_dist}");
            }
        }
        match method {
            // The chord of a 1 rad arc of radius 0.3 m bulges 0.3 (1 − cos 0.5) = 3.6 cm.
            Method::Coupled => assert!((max_off_line - 0.3 * (1.0 - 0.5f64.cos())).abs() < 1e-3),
            Method::Decoupled => assert!(max_off_line < 1e-12, "{max_off_line}"),
        }
    }
}
