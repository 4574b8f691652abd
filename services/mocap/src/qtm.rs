//! A Qualisys Track Manager RT protocol client for 6DOF bodies (protocol 1.25 down to 1.8, TCP,
//! the little-endian port 22223), and [`FakeQtm`], a minimal server speaking the same subset.
//!
//! Session: read the welcome, `Version 1.25` (stepping down a minor version at a time to 1.8
//! while QTM answers `Version NOT supported`: the 6D and 6DRes layouts read here are the same
//! in all of them), `GetParameters 6D` (XML with the body names in stream order),
//! `StreamFrames AllFrames 6DRes` (or `6D` when residuals are not wanted); then data packets.
//! Every packet is `<u32 size incl. header><u32 type>` little-endian; commands are
//! NUL-terminated ASCII. A 6D(Res) component holds per body 3 f32 position (mm) and 9 f32
//! rotation (column-major), plus an f32 residual (mm) for 6DRes; a body QTM lost comes as NaN
//! and becomes a gap.
//!
//! Faults: a malformed data packet is counted and skipped. A broken connection, a framing
//! error, or a QTM that stays silent longer than [`QtmOptions::silence`] while it streams (a
//! frozen host keeps the connection open) ends the session; the first reconnect after a
//! session that streamed is immediate, later ones wait [`QtmOptions::retry`]. TCP keepalive
//! ([`QtmOptions::keepalive`]) notices a host that is gone while QTM sends nothing (no capture
//! running). A header that only makes sense big-endian says so ([`QtmError::ByteOrder`]).

use crate::{BodyObservation, MocapCounters, SourceFrame, pose_from_rt};
use dqdmp_dq::Udq;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use thiserror::Error;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// Packet types.
pub mod kind {
    /// Error string.
    pub const ERROR: u32 = 0;
    /// Command string (and command replies).
    pub const COMMAND: u32 = 1;
    /// XML string.
    pub const XML: u32 = 2;
    /// Data frame.
    pub const DATA: u32 = 3;
    /// No more data.
    pub const NO_MORE_DATA: u32 = 4;
    /// Event (one byte).
    pub const EVENT: u32 = 6;
}

/// Component types this client reads.
pub mod component {
    /// 6DOF: position + rotation matrix.
    pub const SIX_D: u32 = 5;
    /// 6DOF with residual.
    pub const SIX_D_RES: u32 = 11;
}

/// Largest packet accepted; QTM frames with a few dozen bodies are a few kB.
pub const MAX_PACKET: usize = 4 * 1024 * 1024;

/// Orthonormality tolerance for f32 rotation matrices.
pub const ROTATION_TOLERANCE: f64 = 1e-3;

/// The newest protocol minor version asked for (1.25).
pub const NEWEST_MINOR: u32 = 25;

/// The oldest protocol minor version accepted (1.8): the first with the 6D/6DRes layouts and
/// the `GetParameters 6D` XML this client reads.
pub const OLDEST_MINOR: u32 = 8;

/// QTM's big-endian RT port (the little-endian one is 22223).
pub const BIG_ENDIAN_PORT: u16 = 22224;

/// A protocol violation.
#[derive(Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum QtmError {
    /// A size field that cannot be right.
    #[error("bad packet size {0}")]
    Size(u32),
    /// A header that is wrong little-endian but a valid packet big-endian: the client is
    /// talking to QTM's big-endian port.
    #[error(
        "bad packet size {size} (read little-endian); big-endian it is a {} byte packet of type {}: \
         this looks like QTM's big-endian port ({BIG_ENDIAN_PORT}), use the little-endian port 22223",
        .size.swap_bytes(),
        .kind.swap_bytes()
    )]
    ByteOrder {
        /// The size field as read (little-endian).
        size: u32,
        /// The type field as read (little-endian).
        kind: u32,
    },
    /// Nothing arrived for longer than the silence timeout.
    #[error("QTM silent for {0:?}")]
    Silent(Duration),
    /// QTM answered `Version NOT supported` to every version from 1.25 down to 1.8.
    #[error("QTM supports no protocol version from 1.{NEWEST_MINOR} down to 1.{OLDEST_MINOR}")]
    NoVersion,
    /// The data ended inside a structure.
    #[error("truncated {0}")]
    Truncated(&'static str),
    /// The server answered with an error packet.
    #[error("server error: {0}")]
    Server(String),
    /// An unexpected reply.
    #[error("unexpected reply to {command:?}: {reply:?}")]
    Unexpected {
        /// The command sent.
        command: String,
        /// What came back.
        reply: String,
    },
    /// Socket error.
    #[error("io: {0}")]
    Io(String),
    /// The `GetParameters 6D` reply is not the XML it should be.
    #[error("6D parameters: {0}")]
    Parameters(String),
}

impl From<std::io::Error> for QtmError {
    fn from(e: std::io::Error) -> Self {
        Self::Io(e.to_string())
    }
}

/// A packet: header + body.
pub fn packet(kind: u32, body: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(8 + body.len());
    out.extend_from_slice(&((8 + body.len()) as u32).to_le_bytes());
    out.extend_from_slice(&kind.to_le_bytes());
    out.extend_from_slice(body);
    out
}

/// A NUL-terminated string packet (commands and replies).
pub fn string_packet(kind: u32, s: &str) -> Vec<u8> {
    let mut b = s.as_bytes().to_vec();
    b.push(0);
    packet(kind, &b)
}

/// Reads one packet: `(type, body)`.
pub async fn read_packet(s: &mut TcpStream) -> Result<(u32, Vec<u8>), QtmError> {
    let mut h = [0u8; 8];
    s.read_exact(&mut h).await?;
    let size = u32::from_le_bytes([h[0], h[1], h[2], h[3]]);
    let kind = u32::from_le_bytes([h[4], h[5], h[6], h[7]]);
    let len = size as usize;
    if !(8..=MAX_PACKET).contains(&len) {
        return Err(if looks_big_endian(size, kind) {
            QtmError::ByteOrder { size, kind }
        } else {
            QtmError::Size(size)
        });
    }
    let mut body = vec![0u8; len - 8];
    s.read_exact(&mut body).await?;
    Ok((kind, body))
}

/// Whether a header that is invalid little-endian is a plausible packet big-endian: a size in
/// range and a known packet type.
pub fn looks_big_endian(size: u32, kind: u32) -> bool {
    (8..=MAX_PACKET).contains(&(size.swap_bytes() as usize)) && kind.swap_bytes() <= 10
}

/// Reads one packet, failing with [`QtmError::Silent`] when nothing complete arrives within
/// `limit` (`None`: wait forever).
async fn read_within(
    s: &mut TcpStream,
    limit: Option<Duration>,
) -> Result<(u32, Vec<u8>), QtmError> {
    match limit {
        Some(d) => tokio::time::timeout(d, read_packet(s))
            .await
            .map_err(|_| QtmError::Silent(d))?,
        None => read_packet(s).await,
    }
}

/// The text of a string packet (up to the first NUL).
pub fn packet_text(body: &[u8]) -> String {
    let end = body.iter().position(|&b| b == 0).unwrap_or(body.len());
    String::from_utf8_lossy(&body[..end]).into_owned()
}

/// The body names of a `GetParameters 6D` reply, in stream order: the `Name` of each `Body`
/// of the `The_6D` element. Parsed as XML, so entities, comments, CDATA and attributes are what
/// XML says they are.
pub fn body_names(xml: &str) -> Result<Vec<String>, QtmError> {
    let doc = roxmltree::Document::parse(xml).map_err(|e| QtmError::Parameters(e.to_string()))?;
    let six_d = doc
        .descendants()
        .find(|n| n.has_tag_name("The_6D"))
        .ok_or_else(|| QtmError::Parameters("no The_6D element".into()))?;
    Ok(six_d
        .children()
        .filter(|n| n.has_tag_name("Body"))
        .map(|body| {
            body.children()
                .find(|n| n.has_tag_name("Name"))
                .map(|name| {
                    // Text and CDATA children together: `text()` would stop at a comment.
                    let text: String = name
                        .descendants()
                        .filter(roxmltree::Node::is_text)
                        .filter_map(|t| t.text())
                        .collect();
                    text.trim().to_owned()
                })
                .unwrap_or_default()
        })
        .collect())
}

/// One body of a data frame.
#[derive(Debug, Clone, PartialEq)]
pub struct QtmBody {
    /// Pose in metres, `None` if lost (NaN) or not a rotation.
    pub pose: Option<Udq>,
    /// Residual, m.
    pub residual: Option<f64>,
    /// The body was present but its rotation matrix was not orthonormal.
    pub invalid: bool,
}

/// The 6D content of a data packet.
#[derive(Debug, Clone, PartialEq)]
pub struct QtmFrame {
    /// Microseconds from the start of the capture.
    pub timestamp_us: i64,
    /// Frame number.
    pub frame: u32,
    /// Bodies in stream order (empty if the packet had no 6D component).
    pub bodies: Vec<QtmBody>,
}

struct Cursor<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], QtmError> {
        let end = self.at.checked_add(n).ok_or(QtmError::Truncated(what))?;
        let s = self.b.get(self.at..end).ok_or(QtmError::Truncated(what))?;
        self.at = end;
        Ok(s)
    }
    fn u32(&mut self, what: &'static str) -> Result<u32, QtmError> {
        let s = self.take(4, what)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn f32(&mut self, what: &'static str) -> Result<f32, QtmError> {
        Ok(f32::from_bits(self.u32(what)?))
    }
}

/// Parses the body of a data packet (type 3). Components other than 6D/6DRes are skipped.
pub fn parse_data(body: &[u8]) -> Result<QtmFrame, QtmError> {
    let mut c = Cursor { b: body, at: 0 };
    let ts = c.take(8, "frame header")?;
    let timestamp_us = i64::from_le_bytes([ts[0], ts[1], ts[2], ts[3], ts[4], ts[5], ts[6], ts[7]]);
    let frame = c.u32("frame header")?;
    let count = c.u32("frame header")?;
    let mut bodies = Vec::new();
    for _ in 0..count {
        let size = c.u32("component header")?;
        let ctype = c.u32("component header")?;
        let len = (size as usize).checked_sub(8).ok_or(QtmError::Size(size))?;
        let data = c.take(len, "component")?;
        if ctype == component::SIX_D || ctype == component::SIX_D_RES {
            bodies = parse_6d(data, ctype == component::SIX_D_RES)?;
        }
    }
    Ok(QtmFrame {
        timestamp_us,
        frame,
        bodies,
    })
}

fn parse_6d(data: &[u8], with_residual: bool) -> Result<Vec<QtmBody>, QtmError> {
    let mut c = Cursor { b: data, at: 0 };
    let n = c.u32("6D body count")?;
    c.take(4, "6D rates")?;
    let per = if with_residual { 13 } else { 12 } * 4;
    if (n as usize).saturating_mul(per) > data.len() {
        return Err(QtmError::Truncated("6D bodies"));
    }
    let mut out = Vec::with_capacity(n as usize);
    for _ in 0..n {
        let mut v = [0f64; 13];
        for x in v.iter_mut().take(per / 4) {
            *x = f64::from(c.f32("6D body")?);
        }
        let t = [v[0] / 1000.0, v[1] / 1000.0, v[2] / 1000.0];
        let m: [f64; 9] = [v[3], v[4], v[5], v[6], v[7], v[8], v[9], v[10], v[11]];
        let lost = v[..12].iter().any(|x| x.is_nan());
        let pose = if lost {
            None
        } else {
            pose_from_rt(&m, t, ROTATION_TOLERANCE)
        };
        let residual = (with_residual && v[12].is_finite() && v[12] >= 0.0).then(|| v[12] / 1000.0);
        out.push(QtmBody {
            invalid: !lost && pose.is_none(),
            pose,
            residual: if pose.is_some() { residual } else { None },
        });
    }
    Ok(out)
}

async fn command(s: &mut TcpStream, cmd: &str, limit: Duration) -> Result<(u32, String), QtmError> {
    s.write_all(&string_packet(kind::COMMAND, cmd)).await?;
    loop {
        let (k, body) = read_within(s, Some(limit)).await?;
        match k {
            kind::EVENT => continue,
            kind::ERROR => return Err(QtmError::Server(packet_text(&body))),
            _ => return Ok((k, packet_text(&body))),
        }
    }
}

/// The streaming command: `StreamFrames AllFrames 6DRes`, or `... 6D` without residuals.
pub fn stream_command(residuals: bool) -> &'static str {
    if residuals {
        "StreamFrames AllFrames 6DRes"
    } else {
        "StreamFrames AllFrames 6D"
    }
}

/// How the client talks to QTM.
#[derive(Debug, Clone, PartialEq)]
pub struct QtmOptions {
    /// Ask for residuals (`6DRes`) rather than plain `6D`.
    pub residuals: bool,
    /// Wait before a reconnect after a failure that followed another failure (or a session
    /// that never streamed); the first reconnect after a session that streamed is immediate.
    pub retry: Duration,
    /// Longest silence accepted while QTM streams, and for a connect or a handshake reply.
    pub silence: Duration,
    /// TCP keepalive idle time (probes then every second, three lost probes end the
    /// connection); `None` leaves keepalive off.
    pub keepalive: Option<Duration>,
}

impl Default for QtmOptions {
    fn default() -> Self {
        Self {
            residuals: true,
            retry: Duration::from_secs(1),
            silence: Duration::from_secs(1),
            keepalive: Some(Duration::from_secs(2)),
        }
    }
}

/// Connects to QTM with `TCP_NODELAY` and the keepalive of `opts`, within `opts.silence`.
pub async fn connect(addr: &str, opts: &QtmOptions) -> Result<TcpStream, QtmError> {
    let s = tokio::time::timeout(opts.silence, TcpStream::connect(addr))
        .await
        .map_err(|_| QtmError::Silent(opts.silence))??;
    s.set_nodelay(true)?;
    if let Some(idle) = opts.keepalive {
        let ka = socket2::TcpKeepalive::new()
            .with_time(idle)
            .with_interval(Duration::from_secs(1))
            .with_retries(3);
        socket2::SockRef::from(&s).set_tcp_keepalive(&ka)?;
    }
    Ok(s)
}

/// Whether a reply says QTM does not speak the version asked for.
fn not_supported(reply: &str) -> bool {
    reply.to_ascii_lowercase().contains("not supported")
}

/// Asks for protocol 1.25, then each older minor version down to 1.8 while QTM answers
/// `Version NOT supported` (as a command reply or an error packet); returns the minor version
/// QTM accepted.
pub async fn negotiate_version(s: &mut TcpStream, limit: Duration) -> Result<u32, QtmError> {
    for minor in (OLDEST_MINOR..=NEWEST_MINOR).rev() {
        let cmd = format!("Version 1.{minor}");
        match command(s, &cmd, limit).await {
            Ok((_, reply)) if reply.starts_with("Version set to") => return Ok(minor),
            Ok((_, reply)) if not_supported(&reply) => {}
            Err(QtmError::Server(reply)) if not_supported(&reply) => {}
            Ok((_, reply)) => {
                return Err(QtmError::Unexpected {
                    command: cmd,
                    reply,
                });
            }
            Err(e) => return Err(e),
        }
        tracing::debug!(
            minor,
            "QTM does not support protocol 1.{minor}; trying older"
        );
    }
    Err(QtmError::NoVersion)
}

async fn session(
    addr: &str,
    opts: &QtmOptions,
    tx: &mpsc::Sender<SourceFrame>,
    counters: &MocapCounters,
    streamed: &AtomicBool,
) -> Result<(), QtmError> {
    let mut s = connect(addr, opts).await?;
    let (k, welcome) = read_within(&mut s, Some(opts.silence)).await?;
    if k != kind::COMMAND || !welcome.starts_with(b"QTM RT Interface connected") {
        return Err(QtmError::Unexpected {
            command: "<connect>".into(),
            reply: packet_text(&welcome),
        });
    }
    let minor = negotiate_version(&mut s, opts.silence).await?;
    let (k, xml) = command(&mut s, "GetParameters 6D", opts.silence).await?;
    if k != kind::XML {
        return Err(QtmError::Unexpected {
            command: "GetParameters 6D".into(),
            reply: xml,
        });
    }
    let names = body_names(&xml)?;
    tracing::info!(addr, protocol = %format!("1.{minor}"), bodies = ?names, "connected to QTM");
    counters.connects.inc();
    s.write_all(&string_packet(
        kind::COMMAND,
        stream_command(opts.residuals),
    ))
    .await?;
    // The silence timeout runs only while frames flow: before the first frame and after "no
    // more data" QTM may rightly say nothing for hours (no capture running); keepalive covers
    // a host that is gone then.
    let mut flowing = false;
    loop {
        let (k, body) = read_within(&mut s, flowing.then_some(opts.silence)).await?;
        match k {
            kind::DATA => match parse_data(&body) {
                Ok(f) => {
                    flowing = true;
                    streamed.store(true, Ordering::Relaxed);
                    let mut bodies = Vec::with_capacity(f.bodies.len());
                    for (i, b) in f.bodies.into_iter().enumerate() {
                        if b.invalid {
                            counters.invalid.inc();
                        }
                        let name = names
                            .get(i)
                            .filter(|n| !n.is_empty())
                            .cloned()
                            .unwrap_or_else(|| format!("body{i}"));
                        bodies.push(BodyObservation {
                            body: name,
                            pose: b.pose,
                            residual: b.residual,
                        });
                    }
                    let frame = SourceFrame {
                        time: f.timestamp_us as f64 * 1e-6,
                        bodies,
                    };
                    if tx.send(frame).await.is_err() {
                        return Ok(());
                    }
                }
                Err(e) => {
                    counters.invalid.inc();
                    tracing::warn!(error = %e, "bad QTM data packet skipped");
                }
            },
            kind::ERROR => tracing::warn!(msg = packet_text(&body), "QTM error"),
            kind::NO_MORE_DATA => {
                flowing = false;
                tracing::info!("QTM: no more data");
            }
            _ => {}
        }
    }
}

/// The wait before the next connection attempt: none after a session that streamed (a
/// framing error or a frozen host costs one reconnect, not a retry interval), `retry` after
/// a session that failed before streaming (QTM down, refusing, or speaking another protocol).
pub fn reconnect_delay(session_streamed: bool, retry: Duration) -> Duration {
    if session_streamed {
        Duration::ZERO
    } else {
        retry
    }
}

/// Streams from QTM at `host:port` into `tx`, reconnecting as [`reconnect_delay`] says, until
/// shutdown or the receiver is gone.
pub async fn stream(
    host: &str,
    port: u16,
    opts: QtmOptions,
    tx: mpsc::Sender<SourceFrame>,
    shutdown: CancellationToken,
    counters: MocapCounters,
) {
    let addr = format!("{host}:{port}");
    while !tx.is_closed() {
        let streamed = AtomicBool::new(false);
        let wait = tokio::select! {
            () = shutdown.cancelled() => return,
            r = session(&addr, &opts, &tx, &counters, &streamed) => match r {
                Ok(()) => return,
                Err(e) => {
                    let wait = reconnect_delay(streamed.load(Ordering::Relaxed), opts.retry);
                    tracing::warn!(addr, error = %e, ?wait, "QTM connection lost; reconnecting");
                    wait
                }
            },
        };
        if wait.is_zero() {
            continue;
        }
        tokio::select! {
            () = shutdown.cancelled() => return,
            () = tokio::time::sleep(wait) => {}
        }
    }
}

/// One body of a fake frame: position (mm) + column-major rotation + residual (mm), or lost.
pub type FakeBody = Option<([f32; 3], [f32; 9], f32)>;

/// Encodes a data packet with one 6DRes component.
pub fn data_packet(timestamp_us: i64, frame: u32, bodies: &[FakeBody]) -> Vec<u8> {
    data_packet_with(timestamp_us, frame, bodies, true)
}

/// Encodes a data packet with one 6DRes (`residuals`) or 6D component.
pub fn data_packet_with(
    timestamp_us: i64,
    frame: u32,
    bodies: &[FakeBody],
    residuals: bool,
) -> Vec<u8> {
    let n = if residuals { 13 } else { 12 };
    let mut comp = Vec::new();
    comp.extend_from_slice(&(bodies.len() as u32).to_le_bytes());
    comp.extend_from_slice(&[0u8; 4]);
    for b in bodies {
        let vals: Vec<f32> = match b {
            Some((p, r, res)) => p
                .iter()
                .chain(r.iter())
                .copied()
                .chain([*res])
                .take(n)
                .collect(),
            None => vec![f32::NAN; n],
        };
        for v in vals {
            comp.extend_from_slice(&v.to_le_bytes());
        }
    }
    let mut body = Vec::new();
    body.extend_from_slice(&timestamp_us.to_le_bytes());
    body.extend_from_slice(&frame.to_le_bytes());
    body.extend_from_slice(&1u32.to_le_bytes());
    body.extend_from_slice(&((comp.len() + 8) as u32).to_le_bytes());
    let ctype = if residuals {
        component::SIX_D_RES
    } else {
        component::SIX_D
    };
    body.extend_from_slice(&ctype.to_le_bytes());
    body.extend_from_slice(&comp);
    packet(kind::DATA, &body)
}

/// A minimal QTM RT server for tests and demos: answers the handshake, then streams the given
/// frames at `rate_hz` (timestamps `k / rate_hz`) to each client, then goes quiet. Raw bytes in
/// `garbage_after` are written once after that many frames, to test the client's recovery.
#[derive(Debug, Clone)]
pub struct FakeQtm {
    /// Body names, in stream order.
    pub names: Vec<String>,
    /// Frames to stream.
    pub frames: Vec<Vec<FakeBody>>,
    /// Streaming rate.
    pub rate_hz: f64,
    /// Optional `(after n frames, bytes)` to send once.
    pub garbage_after: Option<(usize, Vec<u8>)>,
}

/// Faults a [`FakeQtm`] injects on its **first** connection only (later connections are
/// served cleanly, so a client that recovers gets the whole stream again).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FakeFaults {
    /// After this many frames, send nothing more but keep the connection open (a frozen QTM
    /// host).
    pub freeze_after: Option<usize>,
    /// After this many frames, write a header whose size is below the header's own (a framing
    /// error: the stream cannot be resynchronised), then keep streaming.
    pub break_framing_after: Option<usize>,
}

/// How a [`FakeQtm`] differs from a current QTM on every connection.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FakeServer {
    /// The newest protocol minor version it speaks (`Version 1.x` above it: `Version NOT
    /// supported`); `None`: every version.
    pub newest_minor: Option<u32>,
    /// Writes every packet header big-endian (QTM's port 22224).
    pub big_endian: bool,
    /// Faults of the first connection.
    pub faults: FakeFaults,
}

/// What a running [`FakeQtm`] saw.
#[derive(Debug, Clone)]
pub struct FakeHandle {
    /// The bound port on 127.0.0.1.
    pub port: u16,
    /// Every command received, in order, over all connections.
    pub commands: Arc<Mutex<Vec<String>>>,
    /// Connections accepted.
    pub connections: Arc<AtomicUsize>,
}

impl FakeHandle {
    /// A copy of the commands received so far.
    pub fn commands(&self) -> Vec<String> {
        self.commands
            .lock()
            .map(|c| c.clone())
            .unwrap_or_else(|e| e.into_inner().clone())
    }

    /// Connections accepted so far.
    pub fn connections(&self) -> usize {
        self.connections.load(Ordering::Relaxed)
    }
}

impl FakeQtm {
    /// Binds `127.0.0.1:0` and serves until `shutdown`; returns the bound port.
    pub async fn spawn(self, shutdown: CancellationToken) -> std::io::Result<u16> {
        Ok(self.spawn_with(FakeServer::default(), shutdown).await?.port)
    }

    /// As [`FakeQtm::spawn`], behaving as `server` says; returns what it sees.
    pub async fn spawn_with(
        self,
        server: FakeServer,
        shutdown: CancellationToken,
    ) -> std::io::Result<FakeHandle> {
        let listener = TcpListener::bind("127.0.0.1:0").await?;
        let handle = FakeHandle {
            port: listener.local_addr()?.port(),
            commands: Arc::default(),
            connections: Arc::default(),
        };
        let seen = handle.clone();
        tokio::spawn(async move {
            loop {
                let conn = tokio::select! {
                    () = shutdown.cancelled() => return,
                    c = listener.accept() => c,
                };
                let Ok((sock, _)) = conn else { continue };
                let first = seen.connections.fetch_add(1, Ordering::Relaxed) == 0;
                let me = self.clone();
                let mut server = server.clone();
                if !first {
                    server.faults = FakeFaults::default();
                }
                let stop = shutdown.clone();
                let seen = seen.clone();
                tokio::spawn(async move {
                    tokio::select! {
                        () = stop.cancelled() => {}
                        r = me.serve(sock, &server, &seen) => if let Err(e) = r {
                            tracing::debug!(error = %e, "fake QTM client gone");
                        },
                    }
                });
            }
        });
        Ok(handle)
    }

    async fn serve(
        &self,
        mut s: TcpStream,
        server: &FakeServer,
        seen: &FakeHandle,
    ) -> Result<(), QtmError> {
        s.set_nodelay(true)?;
        let order = |mut p: Vec<u8>| {
            if server.big_endian {
                p[0..4].reverse();
                p[4..8].reverse();
            }
            p
        };
        s.write_all(&order(string_packet(
            kind::COMMAND,
            "QTM RT Interface connected",
        )))
        .await?;
        loop {
            let (_, body) = read_packet(&mut s).await?;
            let cmd = packet_text(&body);
            if let Ok(mut c) = seen.commands.lock() {
                c.push(cmd.clone());
            }
            if let Some(v) = cmd.strip_prefix("Version ") {
                let minor = v
                    .strip_prefix("1.")
                    .and_then(|m| m.parse::<u32>().ok())
                    .unwrap_or(u32::MAX);
                let reply = if server.newest_minor.is_some_and(|n| minor > n) {
                    "Version NOT supported".to_owned()
                } else {
                    format!("Version set to {v}")
                };
                s.write_all(&order(string_packet(kind::COMMAND, &reply)))
                    .await?;
            } else if cmd == "GetParameters 6D" {
                let bodies: String = self
                    .names
                    .iter()
                    .map(|n| format!("<Body><Name>{n}</Name><RGBColor>255</RGBColor></Body>"))
                    .collect();
                let xml = format!(
                    "<QTM_Parameters_Ver_1.25><The_6D><Bodies>{}</Bodies>{bodies}</The_6D></QTM_Parameters_Ver_1.25>",
                    self.names.len()
                );
                s.write_all(&order(string_packet(kind::XML, &xml))).await?;
            } else if cmd.starts_with("StreamFrames") {
                // Answer in the component the client asked for (6DRes or 6D).
                let residuals = cmd.split_whitespace().any(|w| w == "6DRes");
                let start = tokio::time::Instant::now();
                for (k, f) in self.frames.iter().enumerate() {
                    if server.faults.freeze_after == Some(k) {
                        // Frozen: the connection stays open, nothing more comes; wait for the
                        // client to give up (its close ends the read).
                        while read_packet(&mut s).await.is_ok() {}
                        return Ok(());
                    }
                    if server.faults.break_framing_after == Some(k) {
                        s.write_all(&[3, 0, 0, 0, 3, 0, 0, 0]).await?;
                    }
                    let due = Duration::from_secs_f64(k as f64 / self.rate_hz);
                    tokio::time::sleep_until(start + due).await;
                    let ts = (k as f64 / self.rate_hz * 1e6) as i64;
                    s.write_all(&order(data_packet_with(ts, k as u32, f, residuals)))
                        .await?;
                    if let Some((n, g)) = &self.garbage_after
                        && *n == k + 1
                    {
                        s.write_all(g).await?;
                    }
                }
                s.write_all(&order(packet(kind::NO_MORE_DATA, &[]))).await?;
            } else {
                s.write_all(&order(string_packet(kind::ERROR, "Parse error")))
                    .await?;
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};

    fn rot_cm(q: &UnitQuaternion<f64>) -> [f32; 9] {
        let m = q.to_rotation_matrix();
        let mut out = [0f32; 9];
        for (o, v) in out.iter_mut().zip(m.matrix().iter()) {
            *o = *v as f32;
        }
        out
    }

    #[test]
    fn data_packet_round_trips_through_the_parser() {
        let q = UnitQuaternion::from_euler_angles(0.2, 0.1, -0.4);
        let bodies = vec![Some(([100.0, -250.0, 1200.0], rot_cm(&q), 0.8)), None];
        let p = data_packet(123_456, 42, &bodies);
        assert_eq!(
            u32::from_le_bytes(p[0..4].try_into().unwrap()) as usize,
            p.len()
        );
        let f = parse_data(&p[8..]).unwrap();
        assert_eq!((f.timestamp_us, f.frame, f.bodies.len()), (123_456, 42, 2));
        let b0 = f.bodies[0].pose.unwrap();
        assert!((b0.translation() - Vector3::new(0.1, -0.25, 1.2)).norm() < 1e-6);
        assert!(b0.rotation().angle_to(&q) < 1e-6);
        assert!((f.bodies[0].residual.unwrap() - 0.0008).abs() < 1e-9);
        assert_eq!(f.bodies[1].pose, None);
        assert!(!f.bodies[1].invalid);
    }

    #[test]
    fn truncated_and_lying_packets_are_errors_not_panics() {
        let p = data_packet(
            1,
            1,
            &[Some(([0.0; 3], rot_cm(&UnitQuaternion::identity()), 0.0))],
        );
        for cut in 8..p.len() {
            assert!(parse_data(&p[8..cut]).is_err(), "cut {cut}");
        }
        // A body count far beyond the data.
        let mut lie = p.clone();
        lie[8 + 16 + 8..8 + 16 + 12].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(parse_data(&lie[8..]).is_err());
        // A component size below its header.
        let mut small = p;
        small[8 + 16..8 + 20].copy_from_slice(&3u32.to_le_bytes());
        assert!(parse_data(&small[8..]).is_err());
    }

    #[test]
    fn plain_6d_packets_have_no_residual() {
        let q = UnitQuaternion::from_euler_angles(-0.3, 0.5, 0.1);
        let p = data_packet_with(5, 6, &[Some(([1.0, 2.0, 3.0], rot_cm(&q), 9.0))], false);
        let f = parse_data(&p[8..]).unwrap();
        let b = &f.bodies[0];
        assert!((b.pose.unwrap().translation() - Vector3::new(0.001, 0.002, 0.003)).norm() < 1e-9);
        assert_eq!(b.residual, None);
        assert_eq!(stream_command(false), "StreamFrames AllFrames 6D");
    }

    #[test]
    fn body_names_come_in_stream_order() {
        let xml = "<The_6D><Bodies>2</Bodies><Body><Name>R&amp;H</Name><Point><X>1</X></Point></Body>\
                   <Body><Name> tool </Name></Body></The_6D>";
        assert_eq!(body_names(xml).unwrap(), vec!["R&H", "tool"]);
    }

    #[test]
    fn body_names_read_xml_as_xml() {
        // What QTM versions and hand-edited projects put there: a declaration, comments (one
        // holding a fake body), CDATA, attributes, a nested `Name` of a marker, a body without
        // a name (its slot is kept, so the stream order stays right).
        let xml = r#"<?xml version="1.0" encoding="UTF-8"?>
<QTM_Parameters_Ver_1.25>
  <The_6D>
    <!-- <Body><Name>commented-out</Name></Body> -->
    <Bodies>3</Bodies>
    <Body id="1"><Name><![CDATA[wrist <L>]]></Name><Points><Point><Name>m1</Name></Point></Points></Body>
    <Body><Color R="1" G="0" B="0"/></Body>
    <Body><Name>tool<!-- v2 -->0</Name></Body>
  </The_6D>
</QTM_Parameters_Ver_1.25>"#;
        assert_eq!(body_names(xml).unwrap(), vec!["wrist <L>", "", "tool0"]);
        assert!(matches!(
            body_names("<The_6D><Body>"),
            Err(QtmError::Parameters(_))
        ));
        assert!(matches!(
            body_names("<General/>"),
            Err(QtmError::Parameters(_))
        ));
    }

    proptest::proptest! {
        #[test]
        fn random_bytes_never_panic(b in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..300)) {
            let _ = parse_data(&b);
        }
    }
}
