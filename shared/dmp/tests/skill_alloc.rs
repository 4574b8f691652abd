//! `Runner::step` allocates nothing: a counting global allocator watches whole movements of
//! one- and two-arm skills of both methods, with fixed and varying step sizes.
//!
//! A binary of its own without the test harness (`harness = false`): the allocator is
//! process-wide, so anything else running in the process would be counted too, a second test
//! or the harness's own threads (the note it prints when a test runs long on a busy machine).

use dqdmp_dmp::Demonstration;
use dqdmp_dmp::skill::{LearnConfig, Method, Skill};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};
use stats_alloc::{INSTRUMENTED_SYSTEM, Region, StatsAlloc};
use std::alloc::System;

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

fn demo(offset: f64) -> Demonstration {
    Demonstration::new((0..=400).map(|i| {
        let t = i as f64 / 200.0;
        let u = t / 2.0;
        let s = u * u * (3.0 - 2.0 * u);
        let r = UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.2, 1.0) * s);
        (t, Udq::from_rt(&r, &Vector3::new(0.3 * s, offset, 0.1 * s)))
    }))
    .expect("valid demonstration")
}

fn main() {
    runner_steps_do_not_allocate();
    println!("skill_alloc: runner_steps_do_not_allocate ... ok");
}

fn runner_steps_do_not_allocate() {
    let demos = [demo(0.0), demo(0.2)];
    let mut runners = Vec::new();
    for method in [Method::Coupled, Method::Decoupled] {
        for arms in [1, 2] {
            let cfg = LearnConfig {
                method,
                basis: 50,
                ..LearnConfig::default()
            };
            let skill = Skill::learn(&demos[..arms], &cfg).expect("learn");
            runners.push(skill.runner(1.0).expect("runner"));
        }
    }
    let mut checksum = 0.0;
    let region = Region::new(GLOBAL);
    for runner in &mut runners {
        for n in 0..3000 {
            // Fixed 1 ms steps, then a jittery clock (new step constants each time).
            let dt = if n < 2000 {
                1e-3
            } else {
                1e-3 * (1.0 + 0.1 * ((n % 7) as f64 - 3.0) / 3.0)
            };
            runner.step(dt);
            checksum += runner.poses()[0].translation().x;
        }
    }
    let stats = region.change();
    assert_eq!(stats.allocations, 0, "{stats:?}");
    assert_eq!(stats.reallocations, 0, "{stats:?}");
    assert!(checksum.is_finite());
}
