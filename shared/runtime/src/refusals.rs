//! Refused input: counted in the health counters and logged at WARN, at most one line per
//! kind and second.
//!
//! Input a service drops (an undecodable sample, a command without the lease, a state for an
//! arm nobody configured) is either a broken client or an attack; an operator must see it, but
//! a flood of it must not flood the log. [`Refusals::refuse`] bumps the counter named by the
//! kind (so `/v1/health` and the Zenoh health reply show it) and logs one line per kind per
//! [`LOG_INTERVAL`], carrying how many were suppressed since the last one.

use crate::health::{Counter, Health};
use std::fmt::Display;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// At most one log line per kind of refusal in this interval.
pub const LOG_INTERVAL: Duration = Duration::from_secs(1);

#[derive(Debug)]
struct Kind {
    name: &'static str,
    counter: Counter,
    last_logged: Option<Instant>,
    suppressed: u64,
}

/// The refusal counters and log limiter of one service; cheap to clone.
#[derive(Debug, Clone)]
pub struct Refusals {
    health: Health,
    /// One entry per kind: the kinds are static names, so this stays as small as the code.
    kinds: Arc<Mutex<Vec<Kind>>>,
}

impl Refusals {
    /// Refusals counted in `health`.
    pub fn new(health: &Health) -> Self {
        Self {
            health: health.clone(),
            kinds: Arc::default(),
        }
    }

    /// One refusal of kind `kind` (also the health counter's name, e.g.
    /// `commands_refused_lease`); `detail` says what and why, and is logged only when the
    /// limiter lets a line through.
    pub fn refuse(&self, kind: &'static str, detail: impl Display) {
        self.refuse_at(kind, detail, Instant::now());
    }

    /// [`Self::refuse`] at a given instant; returns whether a line was logged.
    pub fn refuse_at(&self, kind: &'static str, detail: impl Display, now: Instant) -> bool {
        let mut kinds = self
            .kinds
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let at = match kinds.iter().position(|k| k.name == kind) {
            Some(i) => i,
            None => {
                kinds.push(Kind {
                    name: kind,
                    counter: self.health.counter(kind),
                    last_logged: None,
                    suppressed: 0,
                });
                kinds.len() - 1
            }
        };
        let k = &mut kinds[at];
        k.counter.inc();
        let due = k
            .last_logged
            .is_none_or(|t| now.saturating_duration_since(t) >= LOG_INTERVAL);
        if !due {
            k.suppressed += 1;
            return false;
        }
        let suppressed = std::mem::take(&mut k.suppressed);
        k.last_logged = Some(now);
        let total = k.counter.get();
        drop(kinds);
        tracing::warn!(
            target: "dqdmp::refused",
            kind,
            suppressed,
            total,
            "input refused: {detail}"
        );
        true
    }

    /// How many refusals of `kind` were counted.
    pub fn count(&self, kind: &'static str) -> u64 {
        self.health.counter(kind).get()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn counts_every_refusal_and_logs_one_line_per_kind_and_interval() {
        let h = Health::new("arm", "t").unwrap();
        let r = Refusals::new(&h);
        let t0 = Instant::now();
        assert!(r.refuse_at("commands_refused_lease", "a", t0));
        assert!(!r.refuse_at("commands_refused_lease", "b", t0));
        assert!(!r.refuse_at("commands_refused_lease", "c", t0 + LOG_INTERVAL / 2));
        // Another kind has its own limiter.
        assert!(r.refuse_at("undecodable", "d", t0));
        assert!(r.refuse_at("commands_refused_lease", "e", t0 + LOG_INTERVAL));
        assert_eq!(r.count("commands_refused_lease"), 4);
        assert_eq!(r.count("undecodable"), 1);
        let summary = h.summary();
        let get = |n: &str| {
            summary
                .counters
                .iter()
                .find(|c| c.name == n)
                .map(|c| c.value)
        };
        assert_eq!(get("commands_refused_lease"), Some(4));
        assert_eq!(get("undecodable"), Some(1));
        let kinds = r.kinds.lock().unwrap();
        assert_eq!(kinds.len(), 2);
        assert_eq!(kinds[0].suppressed, 0);
    }
}
