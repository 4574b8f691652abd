//! Health: named counters, a liveliness token and a queryable answering a
//! [`HealthSummary`] on `<root>/@health/<service>/<instance>`.

use crate::RuntimeError;
use dqdmp_msgs::{Counter as WireCounter, HealthSummary, Keys, encode, encoding, validate_name};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use zenoh::Wait;

/// One monotonically increasing counter; cheap to clone and to bump from any thread.
#[derive(Debug, Clone, Default)]
pub struct Counter(Arc<AtomicU64>);

impl Counter {
    /// Adds one.
    pub fn inc(&self) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }

    /// Adds `n`.
    pub fn add(&self, n: u64) {
        self.0.fetch_add(n, Ordering::Relaxed);
    }

    /// Sets the value (for gauges such as a maximum lateness).
    pub fn set(&self, v: u64) {
        self.0.store(v, Ordering::Relaxed);
    }

    /// Raises the value to `v` if it is larger (a running maximum).
    pub fn max(&self, v: u64) {
        self.0.fetch_max(v, Ordering::Relaxed);
    }

    /// Current value.
    pub fn get(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

#[derive(Debug)]
struct Inner {
    service: String,
    instance: String,
    started: Instant,
    counters: Mutex<Vec<(String, Counter)>>,
}

/// The counters of one service instance.
#[derive(Debug, Clone)]
pub struct Health(Arc<Inner>);

impl Health {
    /// Counters for `service` / `instance` (both valid key names).
    pub fn new(service: &str, instance: &str) -> Result<Self, RuntimeError> {
        validate_name(service)?;
        validate_name(instance)?;
        Ok(Self(Arc::new(Inner {
            service: service.to_owned(),
            instance: instance.to_owned(),
            started: Instant::now(),
            counters: Mutex::new(Vec::new()),
        })))
    }

    /// The counter `name`, created at zero on first use (same handle on later calls).
    pub fn counter(&self, name: &str) -> Counter {
        let mut list = self
            .0
            .counters
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some((_, c)) = list.iter().find(|(n, _)| n == name) {
            return c.clone();
        }
        let c = Counter::default();
        list.push((name.to_owned(), c.clone()));
        c
    }

    /// Service kind.
    pub fn service(&self) -> &str {
        &self.0.service
    }

    /// Instance name.
    pub fn instance(&self) -> &str {
        &self.0.instance
    }

    /// The current summary.
    pub fn summary(&self) -> HealthSummary {
        let counters = self
            .0
            .counters
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .iter()
            .map(|(n, c)| WireCounter {
                name: n.clone(),
                value: c.get(),
            })
            .collect();
        HealthSummary {
            service: self.0.service.clone(),
            instance: self.0.instance.clone(),
            version: env!("CARGO_PKG_VERSION").to_owned(),
            uptime_s: self.0.started.elapsed().as_secs_f64(),
            counters,
        }
    }

    /// Declares the liveliness token and the health queryable.
    pub async fn declare(
        &self,
        session: &zenoh::Session,
        keys: &Keys,
    ) -> Result<ServiceHandle, RuntimeError> {
        let key = keys.health(&self.0.service, &self.0.instance)?;
        let token = session
            .liveliness()
            .declare_token(key.clone())
            .await
            .map_err(RuntimeError::zenoh)?;
        let health = self.clone();
        let reply_key = key.clone();
        let queryable = session
            .declare_queryable(key.clone())
            .callback(move |query| {
                let summary = health.summary();
                let result = match encode(&summary) {
                    Ok(bytes) => query
                        .reply(reply_key.clone(), bytes)
                        .encoding(encoding::<HealthSummary>())
                        .wait(),
                    Err(e) => {
                        tracing::error!(error = %e, "health summary does not encode");
                        Ok(())
                    }
                };
                if let Err(e) = result {
                    tracing::debug!(error = %e, "health reply failed");
                }
            })
            .await
            .map_err(RuntimeError::zenoh)?;
        tracing::info!(key = %key, "service alive");
        Ok(ServiceHandle {
            _token: token,
            _queryable: queryable,
        })
    }
}

/// Keeps a service's liveliness token and health queryable declared while alive.
#[derive(Debug)]
pub struct ServiceHandle {
    _token: zenoh::liveliness::LivelinessToken,
    _queryable: zenoh::query::Queryable<()>,
}
