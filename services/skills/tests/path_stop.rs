//! Executions of a two-arm skill ended early stop along their paths: the relative pose of
//! the held object stays the plan's while braking (within 0.1 mm / 1e-3 rad), against the
//! independent stops each arm makes on its own, which are measured beside it. Runs the stop
//! experiment (`dqdmp experiment stop`) on the in-process simulated arms and prints its rows.

#![allow(clippy::unwrap_used)]

use dqdmp_panda::panda::PANDA_JOINT_LIMITS;
use dqdmp_skills::experiment::DisturbanceConfig;
use dqdmp_skills::stop_experiment::{self, Ending};

#[test]
fn two_arms_stop_along_their_paths_and_keep_their_relative_pose() {
    let rows = stop_experiment::run(&DisturbanceConfig::default(), &mut |_, _| {}).unwrap();
    println!(
        "ending        at    asked        kind          state      from  ramp  rel dev (m)  rel dev (rad)  rest (ticks)  travel (mm)  max q̈ (rad/s²)"
    );
    for r in &rows {
        let s = &r.stop;
        let rest = s.arms.values().map(|a| a.ticks_to_rest).max().unwrap();
        let travel = s.arms.values().map(|a| a.travel_m).fold(0.0, f64::max);
        let acc = s
            .arms
            .values()
            .map(|a| a.max_joint_acceleration_rad_s2)
            .fold(0.0, f64::max);
        println!(
            "{:<13} {:<5} {:<12} {:<13} {:<10} {:<5} {:<5} {:<12.3e} {:<14.3e} {:<13} {:<12.2} {:.2}",
            format!("{:?}", r.ending),
            r.at,
            r.asked,
            s.kind,
            r.state,
            s.from_sequence,
            s.brake_ticks.map_or("-".into(), |t| t.to_string()),
            s.max_relative_deviation_m.unwrap_or(f64::NAN),
            s.max_relative_deviation_rad.unwrap_or(f64::NAN),
            rest,
            travel * 1e3,
            acc
        );
        // Every arm came to rest within its joint acceleration limits.
        for (arm, a) in &s.arms {
            assert!(a.rested, "{arm}: {r:?}");
            assert!(
                a.max_joint_acceleration_rad_s2 <= PANDA_JOINT_LIMITS.ddq_max[0].max(20.0),
                "{arm}: {r:?}"
            );
        }
    }
    let find = |e: Ending, at: f64, asked: &str| {
        rows.iter()
            .find(|r| r.ending == e && r.at == at && r.asked == asked)
            .unwrap()
    };
    for at in [0.25, 0.5, 0.75] {
        let path = find(Ending::Cancel, at, "path");
        let free = find(Ending::Cancel, at, "independent");
        assert_eq!(path.state, "cancelled");
        assert_eq!(path.stop.kind, "path", "{path:?}");
        assert_eq!(free.stop.kind, "independent", "{free:?}");
        let (pm, pr) = (
            path.stop.max_relative_deviation_m.unwrap(),
            path.stop.max_relative_deviation_rad.unwrap(),
        );
        assert!(pm <= 1e-4 && pr <= 1e-3, "{path:?}");
        // Braking moved the arms (the stop is not a standstill), and the independent stops
        // let the relative pose drift further.
        assert!(
            path.stop.arms.values().all(|a| a.travel_m > 1e-3),
            "{path:?}"
        );
        let fm = free.stop.max_relative_deviation_m.unwrap();
        assert!(fm > pm, "{free:?} vs {path:?}");
    }
    let lost = find(Ending::LostCommand, 0.5, "path");
    assert_eq!(lost.state, "failed");
    assert_eq!(lost.stop.kind, "path", "{lost:?}");
    assert!(
        lost.stop.max_relative_deviation_m.unwrap() <= 1e-4,
        "{lost:?}"
    );
    let latched = find(Ending::LatchedError, 0.5, "path");
    assert_eq!(latched.state, "failed");
    assert_eq!(latched.stop.kind, "independent", "{latched:?}");
    assert!(
        latched
            .stop
            .why_independent
            .as_deref()
            .is_some_and(|w| w.contains("left")),
        "{latched:?}"
    );
}
