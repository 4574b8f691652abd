//! What one request may ask of the service. Every number a client sends that sizes work or
//! memory (basis functions, samples, time spans, τ) is checked here before anything is
//! allocated from it, over HTTP and over Zenoh alike: both reach the skills service, which
//! calls these checks (a client may call them first). A refusal is [`ErrorCode::LimitExceeded`]
//! (HTTP 422) whose message names the limit (`max_basis`, `max_plan_s`, ...).
//!
//! The bounds are far beyond any real demonstration, and small enough that the largest
//! request that passes costs a bounded, known amount: a plan of [`MAX_PLAN_S`] at 1 kHz is
//! 3.6 million poses (230 MB) per arm, learning is O(samples × basis band) with the normal
//! matrix at most [`MAX_BASIS`]² (8 MB).

use crate::api::{ApiError, ErrorCode};

/// Control period of an execution's command stream, s: a plan holds one pose per period.
pub const CONTROL_PERIOD_S: f64 = 1e-3;

/// Most basis functions of a skill (the normal matrix is N² doubles).
pub const MAX_BASIS: u64 = 1000;
/// Stiffness K range.
pub const K_RANGE: (f64, f64) = (1e-3, 1e5);
/// Canonical decay α_s range, 1/s.
pub const ALPHA_S_RANGE: (f64, f64) = (1e-3, 1e3);
/// Most samples per arm of a demonstration (about 16 minutes at 1 kHz).
pub const MAX_DEMO_SAMPLES: usize = 1_000_000;
/// Longest demonstration, first to last sample, s.
pub const MAX_DEMO_SPAN_S: f64 = 3600.0;
/// Shortest demonstration, s: a few control steps.
pub const MIN_DEMO_SPAN_S: f64 = 0.01;
/// Longest planned motion (rollout and settling tail, at the asked τ), s.
pub const MAX_PLAN_S: f64 = 3600.0;
/// Longest approach to the start of a skill, s (a start or goal far outside any workspace).
pub const MAX_APPROACH_S: f64 = 600.0;
/// Longest recording, s: samples after it are not kept (the stop reports it).
pub const MAX_RECORDING_S: f64 = 600.0;
/// Most recordings running at once.
pub const MAX_RECORDINGS: usize = 4;
/// Most learns (and plots, which roll a skill out) running at once.
pub const MAX_CONCURRENT_LEARNS: usize = 2;
/// Most executions being planned or running at once.
pub const MAX_CONCURRENT_EXECUTIONS: usize = 4;

/// Largest translation of a goal or start transform, m: far beyond any workspace, and small
/// enough that no pose arithmetic on it overflows.
pub const MAX_TRANSLATION_M: f64 = 1000.0;

/// A goal pose or start transform within [`MAX_TRANSLATION_M`] of the origin.
pub fn check_translation(what: &str, pose: &dqdmp_dq::Udq) -> Result<(), ApiError> {
    let d = pose.translation().norm();
    if !(d <= MAX_TRANSLATION_M) {
        return Err(exceeded(format!(
            "{what} is {d:e} m from the origin, more than max_translation_m = {MAX_TRANSLATION_M} m"
        )));
    }
    Ok(())
}

/// A [`ErrorCode::LimitExceeded`] refusal.
pub fn exceeded(message: impl Into<String>) -> ApiError {
    ApiError::new(ErrorCode::LimitExceeded, message)
}

/// Basis count: 1 ..= [`MAX_BASIS`].
pub fn check_basis(n: u64) -> Result<(), ApiError> {
    if n == 0 {
        return Err(ApiError::invalid("basis must be at least 1"));
    }
    if n > MAX_BASIS {
        return Err(exceeded(format!(
            "basis {n} is more than max_basis = {MAX_BASIS} basis functions"
        )));
    }
    Ok(())
}

fn check_range(name: &str, v: f64, (lo, hi): (f64, f64)) -> Result<(), ApiError> {
    if !(v.is_finite() && v > 0.0) {
        return Err(ApiError::invalid(format!(
            "{name} must be a positive number"
        )));
    }
    if !(lo..=hi).contains(&v) {
        return Err(exceeded(format!(
            "{name} = {v} is outside {name}_range = [{lo}, {hi}]"
        )));
    }
    Ok(())
}

/// Stiffness within [`K_RANGE`].
pub fn check_k(k: f64) -> Result<(), ApiError> {
    check_range("k", k, K_RANGE)
}

/// α_s within [`ALPHA_S_RANGE`].
pub fn check_alpha_s(a: f64) -> Result<(), ApiError> {
    check_range("alpha_s", a, ALPHA_S_RANGE)
}

/// One arm's samples: `samples` ≤ [`MAX_DEMO_SAMPLES`], `span_s` (first to last) within
/// [`MIN_DEMO_SPAN_S`] ..= [`MAX_DEMO_SPAN_S`].
pub fn check_demo(arm: &str, samples: usize, span_s: f64) -> Result<(), ApiError> {
    if samples > MAX_DEMO_SAMPLES {
        return Err(exceeded(format!(
            "arm {arm}: {samples} samples are more than max_demo_samples = {MAX_DEMO_SAMPLES}"
        )));
    }
    if span_s > MAX_DEMO_SPAN_S {
        return Err(exceeded(format!(
            "arm {arm}: the demonstration spans {span_s} s, more than max_demo_span_s = {MAX_DEMO_SPAN_S} s"
        )));
    }
    if samples >= 2 && span_s < MIN_DEMO_SPAN_S {
        return Err(exceeded(format!(
            "arm {arm}: the demonstration spans {span_s} s, less than min_demo_span_s = {MIN_DEMO_SPAN_S} s"
        )));
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn refusals_name_their_limit() {
        assert_eq!(check_basis(0).unwrap_err().code, ErrorCode::InvalidRequest);
        assert!(check_basis(1000).is_ok());
        let e = check_basis(100_000).unwrap_err();
        assert_eq!(e.code, ErrorCode::LimitExceeded);
        assert!(e.message.contains("max_basis = 1000"), "{}", e.message);
        assert!(check_k(100.0).is_ok());
        assert!(check_k(1e9).unwrap_err().message.contains("k_range"));
        assert_eq!(
            check_k(f64::NAN).unwrap_err().code,
            ErrorCode::InvalidRequest
        );
        assert!(
            check_alpha_s(1e-9)
                .unwrap_err()
                .message
                .contains("alpha_s_range")
        );
        let e = check_demo("right", 3, 2e5).unwrap_err();
        assert!(
            e.message.contains("max_demo_span_s = 3600"),
            "{}",
            e.message
        );
        let e = check_demo("right", 3, 2e-4).unwrap_err();
        assert!(e.message.contains("min_demo_span_s"), "{}", e.message);
        assert!(check_demo("right", 3, 2.0).is_ok());
        let e = check_demo("left", MAX_DEMO_SAMPLES + 1, 100.0).unwrap_err();
        assert!(e.message.contains("max_demo_samples"), "{}", e.message);
    }
}
