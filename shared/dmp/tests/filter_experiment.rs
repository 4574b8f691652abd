//! The paper's filter experiment (Sec. VII-A, Fig. 5-6) on the real TUM recording
//! (`tests/data/freiburg1_xyz-groundtruth.txt`, CC BY 4.0, see `tests/data/NOTICE.md`).

use dqdmp_dmp::filter::Method;
use dqdmp_dmp::filter::experiment::{self, Experiment, ExperimentConfig, Stage};
use dqdmp_dmp::io;

fn recording() -> Vec<io::Sample> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/freiburg1_xyz-groundtruth.txt"
    );
    let rec = io::read(std::path::Path::new(path), io::Format::Tum).expect("read recording");
    rec.first_track().expect("track").samples()
}

fn run(samples: &[io::Sample], rate_hz: f64) -> Experiment {
    let cfg = ExperimentConfig {
        rate_hz,
        trace_every: 0,
        ..Default::default()
    };
    experiment::run(samples, &cfg).expect("experiment")
}

/// What the experiment must show at any rate: the paper's limits hold and every row is present.
fn check(e: &Experiment, expected_samples: u64) {
    let r = &e.report;
    assert_eq!((r.v_max, r.w_max), (0.5, 0.5));
    assert_eq!(r.rows.len(), 4);
    for row in &r.rows {
        assert!(row.max_lin_speed <= r.v_max * (1.0 + 1e-9), "{row:?}");
        assert!(row.max_ang_speed <= r.w_max * (1.0 + 1e-9), "{row:?}");
        assert_eq!(row.samples, expected_samples);
        assert_eq!(row.samples_rejected, 0);
        assert!(row.rms_pos_err_m.is_finite() && row.rms_rot_err_rad.is_finite());
    }
    for method in [Method::Coupled, Method::Decoupled] {
        let get = |stage| {
            r.rows
                .iter()
                .find(|x| x.method == method && x.stage == stage)
                .expect("row")
        };
        let (sc, fl) = (get(Stage::Sclerp), get(Stage::Filtered));
        // The human moves faster than 0.5 m/s or rad/s somewhere: the limit is active.
        assert!(sc.max_lin_speed > 0.45 || sc.max_ang_speed > 0.45, "{sc:?}");
        // At least 20x smoother per step than the interpolation alone.
        assert!(
            fl.max_lin_dv_per_step * 20.0 <= sc.max_lin_dv_per_step,
            "{method:?} {fl:?} {sc:?}"
        );
        assert!(
            fl.max_ang_dv_per_step * 20.0 <= sc.max_ang_dv_per_step,
            "{method:?} {fl:?} {sc:?}"
        );
        let run = e.runs.iter().find(|x| x.method == method).expect("run");
        // Every step, reported and finite-difference twist, interpolated and filtered.
        assert!(run.max_ratio_sclerp <= 1.0 + 1e-9, "{run:?}");
        assert!(run.max_ratio_filtered <= 1.0 + 1e-9, "{run:?}");
        // The reported velocity is the one the poses move with.
        assert!(run.max_vel_mismatch < 1e-6, "{}", run.max_vel_mismatch);
        // On real data the DMP stays under the limit on its own.
        assert_eq!(run.stats.projections, 0);
        assert!(run.final_speed.0 < 1e-6 && run.final_speed.1 < 1e-6);
    }
}

#[test]
fn two_hz_as_in_the_paper() {
    let samples = recording();
    let e = run(&samples, 2.0);
    // 30 s at 2 Hz: one sample every 0.5 s from the first.
    let want = experiment::downsample(&samples, 2.0).len() as u64;
    assert!((60..=62).contains(&want), "{want}");
    check(&e, want);
    // The interpolation reaches the samples; the filter lags it by about D/K = 0.28 s of
    // motion, so its error is larger but bounded.
    for row in &e.report.rows {
        assert!(
            row.rms_pos_err_m < 0.3 && row.rms_rot_err_rad < 0.3,
            "{row:?}"
        );
    }
}

#[test]
fn fifty_and_hundred_hz() {
    let samples = recording();
    for rate in [50.0, 100.0] {
        let e = run(&samples, rate);
        let want = experiment::downsample(&samples, rate).len() as u64;
        assert!(want as f64 >= 29.9 * rate, "{rate}: {want}");
        check(&e, want);
        // Dense samples: the interpolation follows the recording closely.
        for row in e.report.rows.iter().filter(|r| r.stage == Stage::Sclerp) {
            assert!(row.rms_pos_err_m < 0.05, "{row:?}");
        }
    }
}

#[test]
fn csv_round_trip_and_sign_flips_give_the_same_report() {
    let samples = recording();
    let base = run(&samples, 2.0).report;
    // Through the CSV writer and reader.
    let mut buf = Vec::new();
    io::write_csv(&mut buf, &samples).expect("write");
    let text = String::from_utf8(buf).expect("utf8");
    let csv = io::parse(&text, io::Format::Csv).expect("parse");
    let via_csv = run(&csv.first_track().expect("track").samples(), 2.0).report;
    // Every third pose given as −q, as mocap systems do at random.
    let flipped: Vec<io::Sample> = samples
        .iter()
        .enumerate()
        .map(|(i, s)| io::Sample {
            t: s.t,
            pose: if i % 3 == 1 { s.pose.negated() } else { s.pose },
        })
        .collect();
    let via_flips = run(&flipped, 2.0).report;
    for other in [&via_csv, &via_flips] {
        for (a, b) in base.rows.iter().zip(&other.rows) {
            assert_eq!(
                (a.method, a.stage, a.samples),
                (b.method, b.stage, b.samples)
            );
            for (x, y) in [
                (a.max_lin_speed, b.max_lin_speed),
                (a.max_ang_speed, b.max_ang_speed),
                (a.max_lin_dv_per_step, b.max_lin_dv_per_step),
                (a.max_ang_dv_per_step, b.max_ang_dv_per_step),
                (a.rms_pos_err_m, b.rms_pos_err_m),
                (a.rms_rot_err_rad, b.rms_rot_err_rad),
            ] {
                assert!((x - y).abs() < 1e-9, "{a:?} vs {b:?}");
            }
        }
    }
}

#[test]
fn per_component_limits_hold_on_the_recording() {
    use dqdmp_dmp::filter::{FilterConfig, TwistLimit};
    let samples = recording();
    let cfg = ExperimentConfig {
        rate_hz: 10.0,
        filter: FilterConfig {
            limit: TwistLimit::PerComponent {
                max: [0.3, 0.2, 0.4, 0.15, 0.25, 0.2],
            },
            ..FilterConfig::default()
        },
        trace_every: 0,
        ..Default::default()
    };
    let e = experiment::run(&samples, &cfg).expect("experiment");
    for r in &e.runs {
        // Every component of every step (reported and finite-difference) within its limit.
        assert!(r.max_ratio_sclerp <= 1.0 + 1e-9, "{r:?}");
        assert!(r.max_ratio_filtered <= 1.0 + 1e-9, "{r:?}");
        assert!(r.max_ratio_sclerp > 0.99, "the limit is active");
        assert!(r.final_speed.0 < 1e-6);
    }
}

#[test]
fn a_recording_with_a_duplicated_timestamp_runs_with_the_duplicate_dropped() {
    // As TUM RGB-D fr2_desk: a second, different pose at an existing timestamp, in a CRLF
    // copy with a header line.
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/freiburg1_xyz-groundtruth.txt"
    );
    let text = std::fs::read_to_string(path).expect("recording");
    let mut out = String::from("timestamp tx ty tz qx qy qz qw\r\n");
    let mut rows = 0;
    let mut dup_line = 0;
    for (i, l) in text.lines().enumerate() {
        out.push_str(l);
        out.push_str("\r\n");
        if !l.starts_with('#') {
            rows += 1;
            if rows == 100 {
                let f: Vec<&str> = l.split_whitespace().collect();
                out.push_str(&format!("{} 9 9 9 0 0 0 1\r\n", f[0]));
                dup_line = i + 3;
            }
        }
    }
    let rec = io::parse(&out, io::Format::Tum).expect("parse");
    assert_eq!(
        (rec.dropped, rec.dropped_lines.clone()),
        (1, vec![dup_line])
    );
    let samples = rec.first_track().expect("track").samples();
    assert_eq!(samples.len(), recording().len());
    assert!(samples.iter().all(|s| s.pose.translation().x < 5.0));
    // The same report as the clean file.
    assert_eq!(run(&samples, 2.0).report, run(&recording(), 2.0).report);
}
