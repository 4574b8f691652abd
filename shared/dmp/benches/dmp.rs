//! DMP timings: learning, open-loop rollout and one online step, for one and two arms, on a
//! 5 s demonstration at 1 kHz (5001 samples) with N = 50; and learning on 50 s and 500 s
//! demonstrations to show the cost is linear in the number of samples.
//!
//! Run: `cargo bench -p dqdmp-dmp --bench dmp -- --warm-up-time 1 --measurement-time 3`

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use dqdmp_dmp::skill::{LearnConfig, Method, RolloutOptions, Skill};
use std::hint::black_box;

mod common;
use common::demo;

/// Learning proper (fit only); `learn+eval` adds the training-error rollout.
fn config(method: Method) -> LearnConfig {
    LearnConfig {
        method,
        basis: 50,
        evaluate: false,
        ..LearnConfig::default()
    }
}

fn benches(c: &mut Criterion) {
    let demos = [demo(5.0, 0.0), demo(5.0, 0.2)];
    for method in [Method::Coupled, Method::Decoupled] {
        for arms in [1usize, 2] {
            let d = &demos[..arms];
            let cfg = config(method);
            let label = format!("{method}/{arms}arm");
            c.bench_function(&format!("learn/{label}/5001"), |b| {
                b.iter(|| Skill::learn(black_box(d), &cfg).expect("learn"))
            });
            let eval = LearnConfig {
                evaluate: true,
                ..cfg
            };
            c.bench_function(&format!("learn+eval/{label}/5001"), |b| {
                b.iter(|| Skill::learn(black_box(d), &eval).expect("learn"))
            });
            let skill = Skill::learn(d, &cfg).expect("learn");
            let opts = RolloutOptions::default();
            c.bench_function(&format!("rollout/{label}/5001"), |b| {
                b.iter(|| skill.rollout(black_box(&opts)).expect("rollout"))
            });
            // Step through the movement; restart at its end so that every step is a real
            // one (past the end the kernels are all inactive and a step is cheaper).
            let fresh = skill.runner(1.0).expect("runner");
            let mut runner = fresh.clone();
            c.bench_function(&format!("step/{label}"), |b| {
                b.iter(|| {
                    if runner.time() >= skill.duration {
                        runner = fresh.clone();
                    }
                    runner.step(black_box(1e-3));
                    black_box(runner.poses()[0])
                })
            });
        }
    }
    let mut group = c.benchmark_group("learn_long/coupled/1arm");
    group.sample_size(10);
    for duration in [5.0, 50.0, 500.0] {
        let d = [demo(duration, 0.0)];
        group.throughput(Throughput::Elements(d[0].len() as u64));
        let cfg = config(Method::Coupled);
        group.bench_with_input(
            BenchmarkId::from_parameter(format!("{duration}s")),
            &d,
            |b, d| b.iter(|| Skill::learn(black_box(d), &cfg).expect("learn")),
        );
    }
    group.finish();
}

criterion_group!(dmp, benches);
criterion_main!(dmp);
