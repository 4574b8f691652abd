//! Runs one UDQ operation 100 000 times, for instruction counting under callgrind, which is
//! repeatable on a loaded machine where wall-clock benchmarks are not:
//!
//! ```sh
//! cargo build --release -p dqdmp-dq --example dq_instructions
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null \
//!     target/release/examples/dq_instructions sclerp
//! ```
//! Subtract the `none` run and divide by 100 000 for instructions per call.

use dqdmp_dq::Udq;
use nalgebra::{UnitDualQuaternion, UnitQuaternion, Vector3};
use std::hint::black_box;

const OPS: &[&str] = &[
    "none",
    "product",
    "nalgebra_product",
    "log",
    "exp",
    "sclerp",
    "nalgebra_try_sclerp",
    "error_twist",
];

fn main() {
    let Some(op) = std::env::args()
        .nth(1)
        .filter(|o| OPS.contains(&o.as_str()))
    else {
        eprintln!("usage: dq_instructions <{}>", OPS.join("|"));
        std::process::exit(2);
    };
    let a = Udq::from_rt(
        &UnitQuaternion::from_euler_angles(0.3, -0.2, 0.9),
        &Vector3::new(0.4, -0.1, 0.7),
    );
    let b = Udq::from_rt(
        &UnitQuaternion::from_euler_angles(-0.4, 0.5, 0.1),
        &Vector3::new(-0.2, 0.3, 0.5),
    );
    let (na, nb): (UnitDualQuaternion<f64>, UnitDualQuaternion<f64>) = (a.into(), b.into());
    let l = a.log();
    let mut acc = 0.0;
    for i in 0..100_000 {
        // A parameter that changes every call, so nothing is hoisted out of the loop.
        let u = black_box(0.37 + f64::from(i) * 1e-9);
        acc += match op.as_str() {
            "product" => (black_box(a) * black_box(b)).real().w,
            "nalgebra_product" => (black_box(na) * black_box(nb)).dual_quaternion().real.w,
            "log" => black_box(a).log().a.x,
            "exp" => Udq::exp(&black_box(l)).real().w,
            "sclerp" => black_box(a).sclerp(&black_box(b), u).real().w,
            "nalgebra_try_sclerp" => black_box(na)
                .try_sclerp(&black_box(nb), u, 1e-12)
                .map_or(0.0, |x| x.dual_quaternion().real.w),
            "error_twist" => black_box(a).error_twist(&black_box(b)).w.x,
            _ => u,
        };
    }
    println!("{acc}");
}
