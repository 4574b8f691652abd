//! The filter's control loop allocates nothing: a counting global allocator watches 20 s of
//! 1 kHz steps with 100 Hz samples pushed in between, for both methods.
//!
//! A binary of its own without the test harness (`harness = false`): the allocator is
//! process-wide, so anything else running in the process would be counted too, a second test
//! or the harness's own threads (the note it prints when a test runs long on a busy machine).

use dqdmp_dmp::filter::{Filter, FilterConfig, Method};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};
use stats_alloc::{INSTRUMENTED_SYSTEM, Region, StatsAlloc};
use std::alloc::System;

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

fn main() {
    push_and_step_do_not_allocate();
    println!("filter_alloc: push_and_step_do_not_allocate ... ok");
}

fn push_and_step_do_not_allocate() {
    let cfg = FilterConfig {
        sample_rate_hz: Some(100.0),
        ..FilterConfig::default()
    };
    let track: Vec<Udq> = (0..2000)
        .map(|i| {
            let t = i as f64 * 0.01;
            let r = UnitQuaternion::from_euler_angles(0.5 * t.sin(), 0.3 * t, 0.2);
            Udq::from_rt(&r, &Vector3::new(0.4 * t.cos(), 0.4 * t.sin(), 0.1 * t))
        })
        .collect();
    let mut filters = [
        Filter::new(Method::Coupled, cfg).expect("config"),
        Filter::new(Method::Decoupled, cfg).expect("config"),
    ];
    for f in &mut filters {
        f.push_sample(0.0, &track[0]).expect("first");
    }
    let mut nan = track[1].to_array();
    nan[0] = f64::NAN;
    let mut checksum = 0.0;
    let region = Region::new(GLOBAL);
    for f in &mut filters {
        for k in 1..20_000 {
            if k % 10 == 0 {
                let t = k as f64 * 1e-3;
                let _ = f.push_sample(t, &track[k / 10]);
                // Rejections build their reason without allocating either.
                let _ = f.push_array(t + 1e-4, nan);
                let _ = f.push_sample(t - 0.5, &track[0]);
            }
            if let Some(o) = f.step() {
                checksum += o.vel.v.norm();
            }
        }
    }
    let stats = region.change();
    assert!(checksum > 0.0);
    assert_eq!(
        (stats.allocations, stats.reallocations),
        (0, 0),
        "the control loop allocated: {stats:?}"
    );
}
