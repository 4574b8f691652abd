//! What the dqdmp tests share (a dev-dependency only, never published): bounded awaits, free
//! loopback ports, a paced sender (1 kHz streams) and a blocking HTTP client.
//!
//! Wall time appears here only as generous timeouts: a test waits *until* something happened
//! (or fails after [`T`]), it never asserts how fast it happened.

use serde_json::Value;
use std::future::IntoFuture;
use std::net::{SocketAddr, TcpListener};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The longest a single await or wait of a test may take before it fails: long enough for a
/// loaded 2-core machine, short enough that a hang is a failure and not a stuck CI run.
pub const T: Duration = Duration::from_secs(15);

/// `f`, or a panic after [`T`].
pub async fn within<F: IntoFuture>(f: F) -> F::Output {
    within_for(T, f).await
}

/// `f`, or a panic after `limit`.
pub async fn within_for<F: IntoFuture>(limit: Duration, f: F) -> F::Output {
    match tokio::time::timeout(limit, f).await {
        Ok(v) => v,
        Err(_) => panic!("timed out after {limit:?}"),
    }
}

/// The longest a test waits for a stream to have produced what it checks (seconds of data at
/// 100 Hz or 1 kHz, on a loaded machine).
pub const LONG: Duration = Duration::from_secs(60);

/// Polls `cond` every 20 ms until it returns `Some`, or panics after [`LONG`] naming `what`.
pub async fn until<R>(what: &str, mut cond: impl FnMut() -> Option<R>) -> R {
    let t0 = Instant::now();
    loop {
        if let Some(r) = cond() {
            return r;
        }
        assert!(t0.elapsed() < LONG, "{what}: not within {LONG:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Polls `cond` every `period` until it returns `Some`, or panics after `limit` naming `what`.
pub fn wait_until<R>(
    what: &str,
    limit: Duration,
    period: Duration,
    mut cond: impl FnMut() -> Option<R>,
) -> R {
    let t0 = Instant::now();
    loop {
        if let Some(r) = cond() {
            return r;
        }
        assert!(t0.elapsed() < limit, "{what}: not within {limit:?}");
        std::thread::sleep(period);
    }
}

/// A TCP port free on loopback now (bound and released: another process could take it, which
/// on a test machine does not happen in the milliseconds before it is used).
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or_else(|e| panic!("no free loopback port: {e}"))
}

/// `127.0.0.1:<free port>`.
pub fn free_addr() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], free_port()))
}

/// A thread calling `step(k)` for k = 0, 1, 2, ... on an absolute schedule of one call per
/// `period` (so a late wake-up is caught up, not accumulated as drift), until `step` returns
/// `false` or [`Paced::stop`] is called. A 1 kHz sender is `Paced::spawn(1 ms, ..)`.
#[derive(Debug)]
pub struct Paced {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<u64>>,
}

impl Paced {
    /// Starts the thread.
    pub fn spawn(period: Duration, mut step: impl FnMut(u64) -> bool + Send + 'static) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let s2 = stop.clone();
        let thread = std::thread::spawn(move || {
            let t0 = Instant::now();
            let mut k = 0u64;
            while !s2.load(Ordering::SeqCst) {
                if !step(k) {
                    return k + 1;
                }
                k += 1;
                let next = t0 + period * u32::try_from(k).unwrap_or(u32::MAX);
                if let Some(d) = next.checked_duration_since(Instant::now()) {
                    std::thread::sleep(d);
                }
            }
            k
        });
        Self {
            stop,
            thread: Some(thread),
        }
    }

    /// Stops the thread and returns how many steps it made.
    pub fn stop(mut self) -> u64 {
        self.finish()
    }

    fn finish(&mut self) -> u64 {
        self.stop.store(true, Ordering::SeqCst);
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(n)) => n,
            Some(Err(e)) => std::panic::resume_unwind(e),
            None => 0,
        }
    }
}

impl Drop for Paced {
    fn drop(&mut self) {
        if self.thread.is_some() && !std::thread::panicking() {
            self.finish();
        }
    }
}

/// Why a request got no answer (connection refused, reset, timed out).
pub type HttpError = ureq::Error;

/// A blocking HTTP/1.1 client for the gateway's JSON API: every status is an answer (not an
/// error), the body is sent exactly as given, and the reply is parsed as JSON.
#[derive(Debug, Clone)]
pub struct Http {
    addr: SocketAddr,
    agent: ureq::Agent,
}

impl Http {
    /// A client of the server at `addr`; a request may take up to 120 s (learning a long
    /// demonstration on a loaded machine).
    pub fn new(addr: SocketAddr) -> Self {
        let agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .allow_non_standard_methods(true)
            .timeout_connect(Some(Duration::from_secs(2)))
            .timeout_global(Some(Duration::from_secs(120)))
            .build()
            .into();
        Self { addr, agent }
    }

    /// One request: the status and the body as JSON (`Null` when it is not JSON). `auth` is
    /// the whole `Authorization` value; `body` is sent as `application/json` whatever it is.
    pub fn request(
        &self,
        method: &str,
        path: &str,
        auth: Option<&str>,
        body: &[u8],
    ) -> Result<(u16, Value), HttpError> {
        let (status, text) = self.request_text(method, path, auth, body)?;
        Ok((status, serde_json::from_str(&text).unwrap_or(Value::Null)))
    }

    /// As [`Http::request`], with the body as text.
    pub fn request_text(
        &self,
        method: &str,
        path: &str,
        auth: Option<&str>,
        body: &[u8],
    ) -> Result<(u16, String), HttpError> {
        let mut req = ureq::http::Request::builder()
            .method(method)
            .uri(format!("http://{}{path}", self.addr))
            .header("content-type", "application/json");
        if let Some(a) = auth {
            req = req.header("authorization", a);
        }
        let req = req.body(body.to_vec())?;
        let mut resp = match self.agent.run(req) {
            Ok(r) => r,
            // A server that refuses a body (413) answers and closes before reading it all, so
            // the client's write fails; the answer was sent all the same.
            Err(ureq::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::BrokenPipe | std::io::ErrorKind::ConnectionReset
                ) =>
            {
                return early_answer(self.addr, method, path, auth, body).map_err(ureq::Error::Io);
            }
            Err(e) => return Err(e),
        };
        let status = resp.status().as_u16();
        // An error answer may be sent before the whole request was read; its body still counts.
        let text = resp
            .body_mut()
            .with_config()
            .limit(64 * 1024 * 1024)
            .read_to_string()
            .unwrap_or_default();
        Ok((status, text))
    }

    /// `GET path`.
    pub fn get(&self, path: &str) -> Result<(u16, Value), HttpError> {
        self.request("GET", path, None, b"")
    }

    /// `POST path` with a JSON body.
    pub fn post(&self, path: &str, body: &Value) -> Result<(u16, Value), HttpError> {
        self.request("POST", path, None, body.to_string().as_bytes())
    }
}

/// The request over a plain socket that keeps reading after its write failed: the answer of
/// a server that closed before taking the whole body.
fn early_answer(
    addr: SocketAddr,
    method: &str,
    path: &str,
    auth: Option<&str>,
    body: &[u8],
) -> std::io::Result<(u16, String)> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect_timeout(&addr, Duration::from_secs(2))?;
    s.set_read_timeout(Some(Duration::from_secs(120)))?;
    let auth = auth
        .map(|a| format!("Authorization: {a}\r\n"))
        .unwrap_or_default();
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n{auth}Content-Type: application/json\r\nContent-Length: {}\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes())?;
    // The write fails once the server has closed: what it answered is still to be read.
    let _ = s.write_all(body);
    let mut resp = Vec::new();
    let _ = s.read_to_end(&mut resp);
    let text = String::from_utf8_lossy(&resp);
    let (head, rest) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| std::io::Error::other(format!("no HTTP answer: {head:?}")))?;
    Ok((status, rest.to_owned()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paced_steps_count_and_stop() {
        let p = Paced::spawn(Duration::from_millis(1), |k| k < 9);
        let t0 = Instant::now();
        while !p.thread.as_ref().is_some_and(JoinHandle::is_finished) {
            assert!(t0.elapsed() < T, "pacer did not finish");
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(p.stop(), 10);
    }

    #[test]
    fn free_ports_bind() {
        let a = free_addr();
        assert!(a.ip().is_loopback());
        assert!(TcpListener::bind(a).is_ok());
    }
}
