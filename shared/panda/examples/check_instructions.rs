//! Repeats the sample-by-sample limit check of a stream ([`RolloutChecker::check`]: the
//! Cartesian checks, the arm's controller and IK, the joint checks) for instruction counts
//! under callgrind, which a loaded machine does not distort:
//!
//! ```sh
//! cargo build --release -p dqdmp-panda --example check_instructions
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null \
//!     target/release/examples/check_instructions check 20000
//! ```
//! Arguments: `setup|check`, samples. `setup` makes the same poses without checking them:
//! subtract it and divide by the samples. The stream is a 0.3 m, 0.5 rad screw motion from
//! the ready pose over the given number of 1 ms samples, within the limits.

use dqdmp_dq::nalgebra::Vector3;
use dqdmp_dq::{Twist, Udq};
use dqdmp_panda::panda::{self, Q_READY, Vec7};
use dqdmp_panda::{ArmConfig, RolloutChecker};
use std::hint::black_box;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: check_instructions setup|check SAMPLES";
    let [op, n] = args.as_slice() else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    let (check, Ok(n @ 2..)) = (op.as_str() == "check", n.parse::<usize>()) else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    if !check && op != "setup" {
        eprintln!("{usage}");
        std::process::exit(2);
    }
    let cfg = ArmConfig::default();
    let base = Udq::from_translation(&Vector3::new(0.0, -0.5, 1.0));
    let x0 = base * panda::fk_ee(&Vec7::from(Q_READY), &cfg.flange_t_ee);
    let xi = Twist::new(Vector3::new(0.0, 0.0, 0.5), Vector3::new(0.3, 0.0, 0.0));
    let mut checker = RolloutChecker::new(&cfg, &Q_READY, &base).expect("config");
    let mut refused = 0usize;
    for k in 0..n {
        let u = k as f64 / (n - 1) as f64;
        let s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
        let pose = black_box(x0 * Udq::from_twist(&(xi * s)));
        if check && checker.check(&pose).is_err() {
            refused += 1;
        }
    }
    println!("{op}: {n} samples, {refused} refused");
}
