//! Repeats one DMP operation on the bench's 5001-sample demonstration, for instruction counts
//! under callgrind or CPU time with `/usr/bin/time`, which a loaded machine does not distort
//! the way it distorts wall-clock benchmarks:
//!
//! ```sh
//! cargo build --release -p dqdmp-dmp --example dmp_instructions
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null \
//!     target/release/examples/dmp_instructions learn coupled 1 10
//! /usr/bin/time -f %U target/release/examples/dmp_instructions rollout coupled 1 300
//! ```
//! Arguments: `setup|learn|rollout|step|closed`, `coupled|decoupled`, arms (1 or 2),
//! repetitions (steps for `step` and `closed`). Subtract the `setup` run and divide by the
//! repetitions. `closed` is one `ClosedLoop::step` with both feedback terms on (phase stopping
//! only for one arm) and the first arm measured 2 cm off its command, so both terms act.

use dqdmp_dmp::feedback::{ClosedLoop, Feedback};
use dqdmp_dmp::skill::{LearnConfig, Method, RolloutOptions, Skill};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::Vector3;
use std::hint::black_box;

#[path = "../benches/common/mod.rs"]
mod common;
use common::demo;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage =
        "usage: dmp_instructions setup|learn|rollout|step|closed coupled|decoupled ARMS REPS";
    let [op, method, arms, reps] = args.as_slice() else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    let method = match method.as_str() {
        "coupled" => Method::Coupled,
        "decoupled" => Method::Decoupled,
        _ => {
            eprintln!("{usage}");
            std::process::exit(2);
        }
    };
    let (Ok(arms @ 1..=2), Ok(reps)) = (arms.parse::<usize>(), reps.parse::<usize>()) else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    let demos = [demo(5.0, 0.0), demo(5.0, 0.2)];
    let d = &demos[..arms];
    let cfg = LearnConfig {
        method,
        basis: 50,
        evaluate: false,
        ..LearnConfig::default()
    };
    let skill = Skill::learn(d, &cfg).expect("learn");
    let mut acc = 0.0;
    match op.as_str() {
        "setup" => {}
        "learn" => {
            for _ in 0..reps {
                acc += Skill::learn(black_box(d), &cfg).expect("learn").duration;
            }
        }
        "rollout" => {
            let opts = RolloutOptions::default();
            for _ in 0..reps {
                black_box(skill.rollout(black_box(&opts)).expect("rollout"));
            }
        }
        "step" => {
            let fresh = skill.runner(1.0).expect("runner");
            let mut runner = fresh.clone();
            for _ in 0..reps {
                if runner.time() >= skill.duration {
                    runner = fresh.clone();
                }
                runner.step(black_box(1e-3));
                acc += runner.poses()[0].real().w;
            }
        }
        "closed" => {
            let fb = Feedback {
                relative: (arms == 2).then_some(400.0),
                ..Feedback::both(1e7, 400.0)
            };
            let fresh = ClosedLoop::new(&skill, 1.0, None, None, fb).expect("closed loop");
            let mut cl = fresh.clone();
            let push = Udq::from_translation(&Vector3::new(0.0, 0.02, 0.0));
            let mut measured = [Udq::identity(); 2];
            for _ in 0..reps {
                if cl.plan_done() || cl.time() >= 2.0 * skill.duration {
                    cl = fresh.clone();
                }
                measured[..arms].copy_from_slice(cl.commands());
                measured[0] = push * measured[0];
                let cmd = cl.step(black_box(&measured[..arms]), 1e-3).expect("step");
                acc += cmd[0].real().w;
            }
        }
        _ => {
            eprintln!("{usage}");
            std::process::exit(2);
        }
    }
    println!("{acc}");
}
