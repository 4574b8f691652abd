//! One closed-loop control step (`ClosedLoop::step`, 1 ms) of a two-arm skill against the
//! open-loop `Runner::step`: feedback off, phase stopping only, coupling only, both. The left
//! arm is measured 2 cm off its command, so the phase is slowed and the coupling term is
//! computed every step (the dead bands would otherwise skip it).
//!
//! Run: `cargo bench -p dqdmp-dmp --bench feedback -- --warm-up-time 1 --measurement-time 3`

use criterion::{Criterion, criterion_group, criterion_main};
use dqdmp_dmp::feedback::{ClosedLoop, Feedback};
use dqdmp_dmp::skill::{LearnConfig, Method, Skill};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::Vector3;
use std::hint::black_box;

mod common;
use common::demo;

fn benches(c: &mut Criterion) {
    let demos = [demo(5.0, 0.0), demo(5.0, 0.2)];
    let push = Udq::from_translation(&Vector3::new(0.0, 0.02, 0.0));
    for method in [Method::Coupled, Method::Decoupled] {
        let cfg = LearnConfig {
            method,
            basis: 50,
            evaluate: false,
            ..LearnConfig::default()
        };
        let skill = Skill::learn(&demos, &cfg).expect("learn");
        let fresh = skill.runner(1.0).expect("runner");
        let mut runner = fresh.clone();
        c.bench_function(&format!("closed_loop/{method}/2arm/open_runner"), |b| {
            b.iter(|| {
                if runner.time() >= skill.duration {
                    runner = fresh.clone();
                }
                runner.step(black_box(1e-3));
                black_box(runner.poses()[0])
            })
        });
        let modes = [
            ("off", Feedback::default()),
            (
                "phase_stop",
                Feedback {
                    phase_stop: Some(1e7),
                    ..Feedback::default()
                },
            ),
            (
                "relative",
                Feedback {
                    relative: Some(400.0),
                    ..Feedback::default()
                },
            ),
            ("both", Feedback::both(1e7, 400.0)),
        ];
        for (name, fb) in modes {
            let fresh = ClosedLoop::new(&skill, 1.0, None, None, fb).expect("closed loop");
            let mut cl = fresh.clone();
            let mut measured = [Udq::identity(); 2];
            c.bench_function(&format!("closed_loop/{method}/2arm/{name}"), |b| {
                b.iter(|| {
                    // Restart at the end of the plan so every step is inside the movement.
                    if cl.plan_done() || cl.time() >= 2.0 * skill.duration {
                        cl = fresh.clone();
                    }
                    measured.copy_from_slice(cl.commands());
                    measured[0] = push * measured[0];
                    let cmd = cl
                        .step(black_box(&measured), black_box(1e-3))
                        .expect("step");
                    black_box(cmd[0])
                })
            });
        }
    }
}

criterion_group!(feedback, benches);
criterion_main!(feedback);
