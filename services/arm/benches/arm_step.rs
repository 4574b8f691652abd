//! One 1 kHz control step of both arms: a Cartesian command each (checks) and the IK step.
//! Run with `cargo bench -p dqdmp-arm --bench arm_step`.

use criterion::{Criterion, criterion_group, criterion_main};
use dqdmp_arm::{ArmSide, DualArm, DualArmConfig};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::Vector3;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let cfg = DualArmConfig::default();
    let mut bench = DualArm::simulated(&cfg).expect("default config is valid");
    let starts = ArmSide::BOTH.map(|s| bench.pose_world(s));
    let mut k: u64 = 0;
    c.bench_function("dual_arm_step_1khz", |b| {
        b.iter(|| {
            // A slow periodic motion (5 cm, 0.5 Hz) that starts at rest keeps every command
            // inside the limits for as long as the bench runs.
            k += 1;
            let t = k as f64 * 1e-3;
            let w = std::f64::consts::PI;
            for (i, side) in ArmSide::BOTH.into_iter().enumerate() {
                let off = Vector3::new(
                    0.05 * (1.0 - (w * t).cos()),
                    0.025 * (1.0 - (2.0 * w * t).cos()),
                    0.0,
                );
                let pose = Udq::from_translation(&off) * starts[i];
                let r = bench.command_pose_world(side, &pose.to_array(), 1e-3);
                black_box(r).ok();
            }
            bench.step();
            black_box(bench.arm(ArmSide::Right).q());
        })
    });
    // A refused stream would make the step cheaper and the figure meaningless.
    for side in ArmSide::BOTH {
        let s = bench.arm(side).snapshot();
        assert!(s.error.is_none(), "{side:?} latched {:?}", s.error);
        eprintln!(
            "{side:?}: {:?} after {} ticks, tracking error {:.2e} m",
            s.status, s.tick, s.tracking_error_translation
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
