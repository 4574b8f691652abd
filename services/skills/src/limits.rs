//! The request limits ([`dqdmp_skills_api::limits`], shared with every client) and what only
//! the service needs on top: the check of a sample list and the bounded sets of concurrent
//! jobs ([`Slots`]).

pub use dqdmp_skills_api::limits::*;

use dqdmp_skills_api::ApiError;

/// [`check_demo`] of a sample list.
pub fn check_samples(arm: &str, samples: &[dqdmp_dmp::io::Sample]) -> Result<(), ApiError> {
    let span = match (samples.first(), samples.last()) {
        (Some(a), Some(b)) => b.t - a.t,
        _ => 0.0,
    };
    check_demo(arm, samples.len(), span)
}

/// A slot in a bounded set of concurrent jobs: taken with [`Slots::take`], freed on drop.
#[derive(Debug)]
pub struct Slots {
    used: std::sync::atomic::AtomicUsize,
    max: usize,
    name: &'static str,
}

/// A taken [`Slots`] slot (it can move to the thread doing the work).
#[derive(Debug)]
pub struct Slot(std::sync::Arc<Slots>);

impl Slots {
    /// `max` slots; `name` is the limit's name in the refusal.
    pub const fn new(max: usize, name: &'static str) -> Self {
        Self {
            used: std::sync::atomic::AtomicUsize::new(0),
            max,
            name,
        }
    }

    /// A slot, or a refusal naming the limit when all are taken.
    pub fn take(self: &std::sync::Arc<Self>, what: &str) -> Result<Slot, ApiError> {
        use std::sync::atomic::Ordering;
        self.used
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |u| {
                (u < self.max).then_some(u + 1)
            })
            .map(|_| Slot(self.clone()))
            .map_err(|_| {
                exceeded(format!(
                    "{} = {} {what} are already running; try again when one has finished",
                    self.name, self.max
                ))
            })
    }

    /// Slots in use.
    pub fn used(&self) -> usize {
        self.used.load(std::sync::atomic::Ordering::SeqCst)
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.0
            .used
            .fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn slots_are_freed_on_drop() {
        let s = std::sync::Arc::new(Slots::new(2, "max_concurrent_learns"));
        let a = s.take("learns").unwrap();
        let _b = s.take("learns").unwrap();
        let e = s.take("learns").unwrap_err();
        assert!(
            e.message.contains("max_concurrent_learns = 2"),
            "{}",
            e.message
        );
        drop(a);
        assert_eq!(s.used(), 1);
        assert!(s.take("learns").is_ok());
    }
}
