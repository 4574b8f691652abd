//! Property tests: identities that hold for every pose, checked on random inputs, plus closed
//! forms that pin the conventions.

use dqdmp_dq::{DqError, DqLog, ScrewParams, Twist, Udq};
use nalgebra::{Isometry3, Matrix4, UnitQuaternion, Vector3};
use proptest::prelude::*;

fn vec3(r: f64) -> impl Strategy<Value = Vector3<f64>> {
    (-r..r, -r..r, -r..r).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

fn unit_quat() -> impl Strategy<Value = UnitQuaternion<f64>> {
    (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64)
        .prop_filter("non-degenerate", |(a, b, c, d)| {
            a * a + b * b + c * c + d * d > 1e-3
        })
        .prop_map(|(w, x, y, z)| {
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
        })
}

fn pose() -> impl Strategy<Value = Udq> {
    (unit_quat(), vec3(3.0)).prop_map(|(r, t)| Udq::from_rt(&r, &t))
}

/// A log with rotation angle θ = 2|a| below π.
fn small_log() -> impl Strategy<Value = DqLog> {
    (
        vec3(1.0),
        vec3(2.0),
        0.0..(std::f64::consts::FRAC_PI_2 - 1e-3),
    )
        .prop_map(|(a, b, half)| {
            let n = a.norm();
            let a = if n > 1e-9 {
                a * (half / n)
            } else {
                Vector3::zeros()
            };
            DqLog { a, b }
        })
}

fn close(a: &Udq, b: &Udq, tol: f64) -> bool {
    a.dist_up_to_sign(b) <= tol
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn exp_of_log_is_identity_up_to_sign(x in pose()) {
        prop_assert!(close(&Udq::exp(&x.log()), &x, 1e-12));
        // The raw log keeps the sign too.
        let raw = x.log_raw().expect("random poses are not -1");
        let back = Udq::exp(&raw);
        let d = back.to_array().iter().zip(x.to_array()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        prop_assert!(d < 1e-11, "raw {d}");
    }

    #[test]
    fn log_dual_part_equals_half_inverse_left_jacobian_times_t(x in pose()) {
        // Second method: b = ½ J_l⁻¹(θ l) t = ½ (t − (θ/2) l×t + (1 − (θ/2) cot(θ/2)) l×(l×t)).
        let c = x.canonical();
        let t = c.translation();
        let (w, v) = (c.real().w, c.real().imag());
        let s = v.norm();
        prop_assume!(s > 1e-3);
        let half = s.atan2(w);
        let l = v / s;
        let want = (t - l.cross(&t) * half + l.cross(&l.cross(&t)) * (1.0 - half * w / s)) * 0.5;
        prop_assert!((x.log().b - want).norm() < 1e-12 * (1.0 + t.norm()));
        prop_assert!((x.log().a - l * half).norm() < 1e-15);
        // And exp's translation is 2 J_l(θ l) b.
        let l2 = x.log();
        let phi = l2.a.norm();
        let ab = l2.a.cross(&l2.b);
        let h = (2.0 * phi - (2.0 * phi).sin()) / (2.0 * phi.powi(3));
        let t2 = (l2.b + ab * (phi.sin() / phi).powi(2) + l2.a.cross(&ab) * h) * 2.0;
        prop_assert!((Udq::exp(&l2).translation() - t2).norm() < 1e-12 * (1.0 + t.norm()));
    }

    #[test]
    fn log_of_exp_is_identity_below_pi(l in small_log()) {
        let back = Udq::exp(&l).log();
        prop_assert!((back.a - l.a).norm() < 1e-12);
        prop_assert!((back.b - l.b).norm() < 1e-11);
    }

    #[test]
    fn powers_add(x in pose(), a in -2.0..2.0f64, b in -2.0..2.0f64) {
        // Along one screw, x^a x^b = x^(a+b) for every a, b.
        prop_assert!(close(&(x.powf(a) * x.powf(b)), &x.powf(a + b), 1e-10));
    }

    #[test]
    fn sclerp_endpoints_and_midpoint(x in pose(), y in pose()) {
        prop_assert!(close(&x.sclerp(&y, 0.0), &x, 1e-12));
        prop_assert!(close(&x.sclerp(&y, 1.0), &y, 1e-11));
        // The midpoint, applied twice from x, lands on y: x m' m' = y with m' = x* mid.
        let mid = x.sclerp(&y, 0.5);
        let half = x.conj() * mid;
        prop_assert!(close(&(x * half * half), &y, 1e-11));
        // And it is the square root of the relative displacement.
        prop_assert!(close(&half, &(x.conj() * y).powf(0.5), 1e-12));
    }

    #[test]
    fn matrix_and_isometry_round_trips(x in pose()) {
        let m = x.to_matrix();
        let back = Udq::try_from_matrix(&m).expect("rigid");
        prop_assert!(close(&back, &x, 1e-12));
        let iso: Isometry3<f64> = x.into();
        prop_assert!(close(&Udq::from(&iso), &x, 1e-15));
        // The product is the matrix product.
        let y = back.powf(0.3);
        prop_assert!(((x * y).to_matrix() - m * y.to_matrix()).abs().max() < 1e-12);
    }

    #[test]
    fn transform_point_matches_matrix(x in pose(), p in vec3(5.0)) {
        let m = x.to_matrix();
        let h = m * nalgebra::Vector4::new(p.x, p.y, p.z, 1.0);
        prop_assert!((x.transform_point(&p) - h.xyz()).norm() < 1e-12);
    }

    #[test]
    fn adjoint_is_conjugation_and_inverts(x in pose(), w in vec3(2.0), v in vec3(2.0)) {
        let xi = Twist::new(w, v);
        let s = x.adjoint(&xi);
        // x exp(ξ) x* = exp(Ad_x ξ): the adjoint moves a displacement between frames.
        let lhs = x * Udq::from_twist(&(xi * 0.1)) * x.conj();
        prop_assert!(close(&lhs, &Udq::from_twist(&(s * 0.1)), 1e-11));
        let back = x.adjoint_inv(&s);
        prop_assert!((back.w - w).norm() < 1e-12 && (back.v - v).norm() < 1e-11);
    }

    #[test]
    fn screw_parameters_round_trip(x in pose()) {
        let sp = x.screw();
        prop_assert!(close(&Udq::from_screw(&sp), &x, 1e-11));
        if let Some(l) = sp.l {
            // The axis point is fixed by the rotation part: R p + t − d l = p.
            let p = sp.point;
            let moved = x.transform_point(&p) - l * sp.d;
            prop_assert!((moved - p).norm() < 1e-9 * (1.0 + p.norm()));
        }
    }

    #[test]
    fn error_twist_takes_the_short_way(x in pose(), y in pose()) {
        let e = x.error_twist(&y);
        prop_assert!(e.w.norm() <= std::f64::consts::PI + 1e-12);
        // Sign flips of either pose change nothing.
        let e2 = x.negated().error_twist(&y);
        let e3 = x.error_twist(&y.negated());
        prop_assert!((e - e2).w.norm() < 1e-12 && (e - e3).v.norm() < 1e-10);
        prop_assert!(close(&(x * Udq::from_twist(&e)), &y, 1e-11));
    }
}

#[test]
fn closed_form_rotation_about_an_offset_axis() {
    // 90° about z through (1, 0, 0): the origin goes to (1, -1, 0); pitch 0.
    let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
    let p = Vector3::new(1.0, 0.0, 0.0);
    let t = p - r * p;
    let x = Udq::from_rt(&r, &t);
    assert!((t - Vector3::new(1.0, -1.0, 0.0)).norm() < 1e-15);
    let sp = x.screw();
    assert!((sp.theta - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
    assert!(sp.d.abs() < 1e-15);
    assert!((sp.point - p).norm() < 1e-15);
    assert_eq!(sp.pitch, Some(0.0));
    // ln x = (θ/2) l + ε (θ/2) m with m = p × l = (0, -1, 0).
    let l = x.log();
    assert!((l.a - Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_4)).norm() < 1e-15);
    assert!((l.b - Vector3::new(0.0, -std::f64::consts::FRAC_PI_4, 0.0)).norm() < 1e-15);
}

#[test]
fn tiny_rotation_keeps_translation_exact() {
    // nalgebra's acos-based ScLERP loses millimetres here; ours must not.
    let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1e-7);
    let a = Udq::identity();
    let b = Udq::from_rt(&r, &Vector3::new(1.0, 0.0, 0.0));
    let mid = a.sclerp(&b, 0.5);
    // Half of a planar rotation by θ about p = ½(e_x + cot(θ/2) e_y) (the screw axis of b):
    // t = (I − R(θ/2)) p, which simplifies to x = ½ and y = ½(−s + c·2sin²(θ/4)/s) with
    // s, c = sin, cos(θ/2): a closed form free of the 1e7-sized axis point.
    let t = mid.translation();
    let (s, c) = (0.5e-7f64).sin_cos();
    let y = 0.5 * (-s + c * 2.0 * (0.25e-7f64).sin().powi(2) / s);
    assert!((t.x - 0.5).abs() < 1e-15, "{t}");
    assert!((t.y - y).abs() < 1e-22, "{} vs {y}", t.y);
    assert!(t.z.abs() < 1e-22);
    let back = mid * mid;
    assert!(back.dist_up_to_sign(&b) < 1e-15);
    // And the moment m is never formed alone: the log is finite and small.
    let l = b.log();
    assert!(l.b.norm() < 1.0 && l.b.iter().all(|c| c.is_finite()));
}

#[test]
fn pure_translation_has_infinite_pitch() {
    let x = Udq::from_translation(&Vector3::new(0.0, 3.0, 4.0));
    let sp = x.screw();
    assert_eq!(sp.theta, 0.0);
    assert_eq!(sp.pitch, None);
    assert_eq!(sp.d, 5.0);
    assert_eq!(sp.l, Some(Vector3::new(0.0, 0.6, 0.8)));
    let l = x.log();
    assert_eq!(l.a, Vector3::zeros());
    assert_eq!(l.b, Vector3::new(0.0, 1.5, 2.0));
    assert!(Udq::identity().screw().is_identity());
    let id = ScrewParams {
        theta: 0.0,
        d: 0.0,
        l: None,
        m: Vector3::zeros(),
        point: Vector3::zeros(),
        pitch: None,
    };
    assert_eq!(Udq::from_screw(&id), Udq::identity());
}

#[test]
fn rotation_by_pi_keeps_the_given_axis_and_two_pi_has_no_raw_log() {
    let x = Udq::try_from_array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]).expect("unit");
    let l = x.log();
    assert!((l.a - Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2)).norm() < 1e-15);
    let ln = x.negated().log();
    assert!((ln.a + l.a).norm() < 1e-15, "−x gives −l");
    let minus_one = Udq::try_from_array([-1.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0]).expect("unit");
    assert_eq!(minus_one.log_raw(), Err(DqError::NoLog));
    assert!((minus_one.log().b - Vector3::new(-0.5, 0.0, 0.0)).norm() < 1e-15);
}

#[test]
fn bad_input_is_a_typed_error() {
    assert_eq!(
        Udq::try_from_array([f64::NAN, 0., 0., 0., 0., 0., 0., 0.]),
        Err(DqError::NonFinite)
    );
    assert!(matches!(
        Udq::try_from_array([1.1, 0., 0., 0., 0., 0., 0., 0.]),
        Err(DqError::NonUnitReal { .. })
    ));
    assert!(matches!(
        Udq::try_from_array([1., 0., 0., 0., 0.5, 0., 0., 0.]),
        Err(DqError::NonOrthogonalDual { .. })
    ));
    assert!(matches!(
        Udq::try_from_array([0.; 8]),
        Err(DqError::NonUnitReal { .. })
    ));
    let mut m = Matrix4::identity();
    m[(0, 0)] = 2.0;
    assert!(matches!(
        Udq::try_from_matrix(&m),
        Err(DqError::NotRigid { .. })
    ));
    m[(0, 0)] = -1.0; // a reflection
    assert!(matches!(
        Udq::try_from_matrix(&m),
        Err(DqError::NotRigid { .. })
    ));
    // serde validates too.
    assert!(serde_json::from_str::<Udq>("[2,0,0,0,0,0,0,0]").is_err());
    let x: Udq = serde_json::from_str("[1,0,0,0,0,0.5,0,0]").expect("valid");
    assert_eq!(x.translation(), Vector3::new(1.0, 0.0, 0.0));
    // Renormalisation within tolerance: unit real part, orthogonal dual part.
    let y = Udq::try_from_array_tol([1.0005, 0., 0., 0., 1e-4, 0.5, 0., 0.], 1e-3).expect("within");
    assert!((y.real().norm() - 1.0).abs() < 1e-15);
    let dot: f64 = y.real().coords.dot(&y.dual().coords);
    assert!(dot.abs() < 1e-15);
}
