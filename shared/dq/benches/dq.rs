//! Criterion benchmarks of the UDQ hot paths, with nalgebra's own product and `try_sclerp`
//! measured in the same run as the baseline.

use criterion::{Criterion, criterion_group, criterion_main};
use dqdmp_dq::Udq;
use nalgebra::{UnitDualQuaternion, UnitQuaternion, Vector3};
use std::hint::black_box;

fn poses() -> (Udq, Udq) {
    let ra = UnitQuaternion::from_euler_angles(0.3, -0.2, 0.9);
    let rb = UnitQuaternion::from_euler_angles(-0.4, 0.5, 0.1);
    (
        Udq::from_rt(&ra, &Vector3::new(0.4, -0.1, 0.7)),
        Udq::from_rt(&rb, &Vector3::new(-0.2, 0.3, 0.5)),
    )
}

fn bench(c: &mut Criterion) {
    let (a, b) = poses();
    let na: UnitDualQuaternion<f64> = a.into();
    let nb: UnitDualQuaternion<f64> = b.into();
    let l = a.log();
    let mut g = c.benchmark_group("udq");
    g.bench_function("product", |bn| bn.iter(|| black_box(a) * black_box(b)));
    g.bench_function("nalgebra_product", |bn| {
        bn.iter(|| black_box(na) * black_box(nb))
    });
    g.bench_function("log", |bn| bn.iter(|| black_box(a).log()));
    g.bench_function("exp", |bn| bn.iter(|| Udq::exp(black_box(&l))));
    g.bench_function("sclerp", |bn| {
        bn.iter(|| black_box(a).sclerp(black_box(&b), black_box(0.37)))
    });
    g.bench_function("nalgebra_try_sclerp", |bn| {
        bn.iter(|| black_box(na).try_sclerp(black_box(&nb), black_box(0.37), 1e-12))
    });
    g.bench_function("error_twist", |bn| {
        bn.iter(|| black_box(a).error_twist(black_box(&b)))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
