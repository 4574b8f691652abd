//! `ClosedLoop::step` allocates nothing: a counting global allocator watches whole closed-loop
//! movements of two-arm skills of both methods with both feedback terms on and active (one
//! arm is measured off its command, so the phase is slowed and the coupling acts), with fixed
//! and varying step sizes, and a one-arm skill with phase stopping.
//!
//! A binary of its own without the test harness (`harness = false`): the allocator is
//! process-wide, so anything else running in the process would be counted too, a second test
//! or the harness's own threads (the note it prints when a test runs long on a busy machine).

use dqdmp_dmp::feedback::{ClosedLoop, Feedback, Tuning};
use dqdmp_dmp::skill::{LearnConfig, Method, Skill};
use dqdmp_dmp::{Demonstration, synth::min_jerk};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};
use stats_alloc::{INSTRUMENTED_SYSTEM, Region, StatsAlloc};
use std::alloc::System;

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

fn demo(offset: f64) -> Demonstration {
    Demonstration::new((0..=400).map(|i| {
        let t = i as f64 / 200.0;
        let s = min_jerk(t / 2.0);
        let r = UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.2, 1.0) * s);
        (t, Udq::from_rt(&r, &Vector3::new(0.3 * s, offset, 0.1 * s)))
    }))
    .expect("valid demonstration")
}

fn main() {
    closed_loop_steps_do_not_allocate();
    println!("feedback_alloc: closed_loop_steps_do_not_allocate ... ok");
}

fn closed_loop_steps_do_not_allocate() {
    let demos = [demo(0.0), demo(0.2)];
    let fb = Feedback {
        tuning: Tuning {
            lag_s: 0.02,
            ..Tuning::default()
        },
        ..Feedback::both(1e6, 200.0)
    };
    let mut loops = Vec::new();
    for method in [Method::Coupled, Method::Decoupled] {
        let cfg = LearnConfig {
            method,
            basis: 50,
            ..LearnConfig::default()
        };
        let skill = Skill::learn(&demos, &cfg).expect("learn");
        loops.push(ClosedLoop::new(&skill, 1.0, None, None, fb).expect("closed loop"));
        let one = Skill::learn(&demos[..1], &cfg).expect("learn");
        let phase_only = Feedback {
            relative: None,
            ..fb
        };
        loops.push(ClosedLoop::new(&one, 1.0, None, None, phase_only).expect("closed loop"));
    }
    let push = Udq::from_translation(&Vector3::new(0.0, 0.02, 0.01));
    let mut measured = [Udq::identity(); 2];
    let mut checksum = 0.0;
    let (mut slowed, mut coupled) = (0usize, 0usize);
    let region = Region::new(GLOBAL);
    for cl in &mut loops {
        let arms = cl.commands().len();
        measured[..arms].copy_from_slice(cl.commands());
        for n in 0..3000 {
            let dt = if n < 2000 {
                1e-3
            } else {
                1e-3 * (1.0 + 0.1 * ((n % 7) as f64 - 3.0) / 3.0)
            };
            let cmd = cl.step(&measured[..arms], dt).expect("step");
            checksum += cmd[0].translation().x;
            // The arms lag their commands; the first is pushed off its own.
            measured[..arms].copy_from_slice(cmd);
            measured[0] = push * measured[0];
            slowed += usize::from(cl.info().slowdown > 1.0);
            coupled += usize::from(cl.info().relative_err.v.norm() > 0.0);
        }
    }
    let stats = region.change();
    assert_eq!(stats.allocations, 0, "{stats:?}");
    assert_eq!(stats.reallocations, 0, "{stats:?}");
    assert!(checksum.is_finite());
    // Both terms really ran.
    assert!(slowed > 1000 && coupled > 1000, "{slowed} {coupled}");
}
