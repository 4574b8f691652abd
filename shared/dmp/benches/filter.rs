//! One online-filter control step (ScLERP or LERP + SLERP, then the DMP) for one arm, with a
//! 100 Hz tracker feeding a smooth motion near the limit (so the interpolator is always
//! active and the DMP always accelerating). Criterion gives the median; the tail is measured
//! separately by timing individual steps (p50 / p99 / max printed), because a 1 kHz loop
//! cares about its worst steps.

use criterion::{Criterion, criterion_group, criterion_main};
use dqdmp_dmp::filter::{Filter, FilterConfig, Method};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};
use std::hint::black_box;
use std::time::Instant;

/// 100 Hz samples of a closed 20 s loop: a circle of 0.5 m radius with a turning wrist,
/// up to about 0.4 m/s and 0.4 rad/s.
fn track() -> Vec<Udq> {
    let w0 = std::f64::consts::TAU / 20.0;
    (0..2000)
        .map(|i| {
            let p = w0 * i as f64 * 0.01;
            let r = UnitQuaternion::from_euler_angles(
                0.6 * p.sin(),
                0.8 * (2.0 * p).sin(),
                0.5 * p.cos(),
            );
            Udq::from_rt(
                &r,
                &Vector3::new(0.5 * p.cos(), 0.5 * p.sin(), 0.1 * (3.0 * p).sin()),
            )
        })
        .collect()
}

/// A filter driven by `track`: every 10th step pushes the next sample (100 Hz in, 1 kHz out).
struct Driver {
    f: Filter,
    track: Vec<Udq>,
    k: usize,
}

impl Driver {
    fn new(method: Method) -> Self {
        let cfg = FilterConfig {
            sample_rate_hz: Some(100.0),
            ..FilterConfig::default()
        };
        let mut f = Filter::new(method, cfg).expect("config");
        let track = track();
        f.push_sample(0.0, &track[0]).expect("first sample");
        let mut d = Self { f, track, k: 0 };
        // Warm into the moving regime.
        for _ in 0..2000 {
            d.step();
        }
        d
    }

    #[inline]
    fn step(&mut self) {
        self.k += 1;
        if self.k.is_multiple_of(10) {
            let i = (self.k / 10) % self.track.len();
            // Stamped with the filter clock, so the loop can run for ever.
            let now = self.f.now().unwrap_or(0.0);
            let _ = self.f.push_sample(now, &self.track[i]);
        }
        black_box(self.f.step());
    }
}

fn tail(method: Method) {
    let mut d = Driver::new(method);
    let n = 200_000;
    let mut ns = Vec::with_capacity(n);
    for _ in 0..n {
        let t = Instant::now();
        d.step();
        ns.push(t.elapsed().as_nanos() as u64);
    }
    ns.sort_unstable();
    let q = |p: f64| ns[((n as f64 * p) as usize).min(n - 1)];
    // Instant::now itself costs a few tens of ns; it is included in these figures.
    println!(
        "filter_step/{} individual steps (n = {n}, incl. timer): p50 {} ns, p99 {} ns, p99.9 {} ns, max {} ns",
        method.as_str(),
        q(0.5),
        q(0.99),
        q(0.999),
        ns[n - 1]
    );
    let mut timer = Vec::with_capacity(10_000);
    for _ in 0..10_000 {
        let t = Instant::now();
        timer.push(t.elapsed().as_nanos() as u64);
    }
    timer.sort_unstable();
    println!("  (empty timed region: p50 {} ns)", timer[5_000]);
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("filter_step");
    for method in [Method::Coupled, Method::Decoupled] {
        let mut d = Driver::new(method);
        g.bench_function(method.as_str(), |b| b.iter(|| d.step()));
    }
    g.finish();
    tail(Method::Coupled);
    tail(Method::Decoupled);
}

criterion_group!(benches, bench);
criterion_main!(benches);
