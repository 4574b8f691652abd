//! Graceful shutdown: one token cancelled by Ctrl-C or SIGTERM, and a time limit on draining.

use crate::RuntimeError;
use std::future::Future;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// A token cancelled on the first Ctrl-C or SIGTERM. A second signal exits the process at once
/// (status 130), for a service stuck in its drain. Must be called inside a Tokio runtime.
pub fn shutdown_on_signals() -> CancellationToken {
    let token = CancellationToken::new();
    let t = token.clone();
    tokio::spawn(async move {
        wait_for_signal().await;
        tracing::info!("shutdown requested");
        t.cancel();
        wait_for_signal().await;
        tracing::warn!("second signal: exiting now");
        std::process::exit(130);
    });
    token
}

async fn wait_for_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(e) => {
                tracing::warn!(error = %e, "cannot watch SIGTERM; Ctrl-C only");
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// Runs `work` until it returns; once `token` is cancelled, gives it at most `limit` to finish.
pub async fn run_with_shutdown<F, T>(
    work: F,
    token: &CancellationToken,
    limit: Duration,
) -> Result<T, RuntimeError>
where
    F: Future<Output = T>,
{
    tokio::pin!(work);
    tokio::select! {
        out = &mut work => return Ok(out),
        () = token.cancelled() => {}
    }
    tokio::time::timeout(limit, work)
        .await
        .map_err(|_| RuntimeError::ShutdownTimeout(limit))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn drains_within_the_limit_or_reports_timeout() {
        let token = CancellationToken::new();
        let t = token.clone();
        let quick = async move {
            t.cancelled().await;
            tokio::time::sleep(Duration::from_millis(10)).await;
            7
        };
        token.cancel();
        assert_eq!(
            run_with_shutdown(quick, &token, Duration::from_secs(1))
                .await
                .unwrap(),
            7
        );
        let stuck = std::future::pending::<()>();
        let err = run_with_shutdown(stuck, &token, Duration::from_millis(20)).await;
        assert!(matches!(err, Err(RuntimeError::ShutdownTimeout(_))));
    }
}
