//! File replay: a parsed [`Recording`] played frame by frame at its recorded timing.

use crate::{BodyObservation, SourceFrame};
use dqdmp_dmp::io::{DEFAULT_BODY, Recording};
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

/// Renames the single track of a TUM/CSV file (named [`DEFAULT_BODY`]) to `body`.
pub fn rename_single(mut rec: Recording, body: Option<&str>) -> Recording {
    if let Some(name) = body
        && rec.tracks.len() == 1
        && rec.tracks[0].body == DEFAULT_BODY
    {
        rec.tracks[0].body = name.to_owned();
    }
    rec
}

/// The frames of a recording as source frames (row `i` of every track), in time order.
pub fn frames(rec: &Recording) -> Vec<SourceFrame> {
    let rows = rec.tracks.iter().map(|t| t.frames.len()).min().unwrap_or(0);
    (0..rows)
        .map(|i| SourceFrame {
            time: rec.tracks[0].frames[i].t,
            bodies: rec
                .tracks
                .iter()
                .map(|t| BodyObservation {
                    body: t.body.clone(),
                    pose: t.frames[i].pose,
                    residual: t.frames[i].residual,
                })
                .collect(),
        })
        .collect()
}

/// When frame `i` of loop `lap` is due, relative to the start, and its source time.
///
/// A lap lasts the recording's duration plus one median frame interval, so the first frame
/// of the next lap follows the last one at the usual spacing and source time never repeats.
pub fn schedule(
    rec: &Recording,
    frames: &[SourceFrame],
    speed: f64,
    i: usize,
    lap: u64,
) -> (Duration, f64) {
    let t0 = frames.first().map_or(0.0, |f| f.time);
    let period = rec.rate_hz().map_or(0.0, |r| 1.0 / r);
    let lap_len = rec.duration_s() + period;
    let source_time = frames[i].time + lap as f64 * lap_len;
    let offset = (source_time - t0) / speed;
    (Duration::from_secs_f64(offset.max(0.0)), source_time)
}

/// Plays `rec` into `tx` at `speed`, once or looping, until the end, shutdown, or the
/// receiver is gone.
pub async fn play(
    rec: &Recording,
    speed: f64,
    looping: bool,
    tx: mpsc::Sender<SourceFrame>,
    shutdown: CancellationToken,
) {
    let frames = frames(rec);
    if frames.is_empty() {
        return;
    }
    tracing::info!(
        frames = frames.len(),
        bodies = rec.tracks.len(),
        speed,
        looping,
        "replaying"
    );
    let start = Instant::now();
    let mut lap = 0u64;
    loop {
        for i in 0..frames.len() {
            let (due, source_time) = schedule(rec, &frames, speed, i, lap);
            tokio::select! {
                () = shutdown.cancelled() => return,
                () = tokio::time::sleep_until(start + due) => {}
            }
            let mut f = frames[i].clone();
            f.time = source_time;
            if tx.send(f).await.is_err() {
                return;
            }
        }
        if !looping {
            tracing::info!("replay finished");
            return;
        }
        lap += 1;
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use dqdmp_dmp::io::{Format, parse};

    const TUM: &str = "# t tx ty tz qx qy qz qw\n\
        10.00 0 0 0 0 0 0 1\n\
        10.01 0.001 0 0 0 0 0 1\n\
        10.02 0.002 0 0 0 0 0 1\n";

    #[test]
    fn loops_keep_source_time_increasing_at_the_recorded_spacing() {
        let rec = rename_single(parse(TUM, Format::Tum).unwrap(), Some("wrist"));
        let fr = frames(&rec);
        assert_eq!(fr.len(), 3);
        assert_eq!(fr[0].bodies[0].body, "wrist");
        let (d0, s0) = schedule(&rec, &fr, 2.0, 0, 0);
        let (d2, s2) = schedule(&rec, &fr, 2.0, 2, 0);
        let (d3, s3) = schedule(&rec, &fr, 2.0, 0, 1);
        assert_eq!(d0, Duration::ZERO);
        assert!((s0 - 10.0).abs() < 1e-12);
        // Half speed in wall time at speed 2: 0.02 s of recording in 0.01 s.
        assert!((d2.as_secs_f64() - 0.01).abs() < 1e-9);
        // The next lap starts one interval after the last frame.
        assert!((s3 - s2 - 0.01).abs() < 1e-9, "{s2} {s3}");
        assert!((d3.as_secs_f64() - 0.015).abs() < 1e-9);
    }

    #[tokio::test]
    async fn plays_every_frame_once_in_order() {
        let rec = parse(TUM, Format::Tum).unwrap();
        let (tx, mut rx) = mpsc::channel(16);
        play(&rec, 10.0, false, tx, CancellationToken::new()).await;
        let mut times = Vec::new();
        while let Some(f) = rx.recv().await {
            times.push(f.time);
        }
        assert_eq!(times, vec![10.0, 10.01, 10.02]);
    }
}
