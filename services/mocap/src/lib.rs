//! dqdmp-mocap: the mocap ingestion service. Rigid-body poses come in from a source and go
//! out as [`PoseSample`]s on `<root>/mocap/<body>/pose`, in the robot frame.
//!
//! Sources (one per service, chosen by [`SourceConfig`]):
//! - [`replay`]: a QTM 6D TSV, TUM or CSV file (parsed by `dqdmp_dmp::io`) at its recorded
//!   speed or scaled, once or looping (source time keeps increasing across loops);
//! - [`qtm`]: a live Qualisys Track Manager over the RT protocol (TCP, little-endian port
//!   22223), with a minimal fake server ([`qtm::FakeQtm`]) for tests and demos;
//! - [`synth`]: the scissors and a pick-and-place-like motion of two hands, with optional
//!   Gaussian noise.
//!
//! Each body gets a configured name on the wire, an optional arm (the body-to-arm map the
//! filter reads) and the transform `world ← mocap` (left) and `marker → tool` (right) applied
//! before publishing. A frame in which the source lost a body is published with `pose: None`
//! and counted as a gap: gaps are reported, never filled in.
//!
//! It is *not* a filter (that is `dqdmp-filter`) and it never smooths, resamples or predicts.

pub mod qtm;
pub mod replay;
pub mod synth;

use dqdmp_dmp::io::{self, Format, IoError};
use dqdmp_dq::Udq;
use dqdmp_dq::nalgebra::{Quaternion, UnitQuaternion, Vector3};
use dqdmp_msgs::{Keys, PoseSample, encode, encoding, unix_ns, validate_name};
use dqdmp_runtime::{Counter, ServiceContext};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use thiserror::Error;
use tokio::sync::mpsc;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

/// Why the mocap service cannot start or had to stop.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum MocapError {
    /// The configuration is inconsistent.
    #[error("invalid mocap config: {0}")]
    Config(String),
    /// The replay file cannot be read.
    #[error(transparent)]
    Io(#[from] IoError),
    /// A key could not be built.
    #[error(transparent)]
    Key(#[from] dqdmp_msgs::KeyError),
    /// Zenoh refused a declaration.
    #[error("zenoh: {0}")]
    Zenoh(String),
}

/// A rigid transform in config files: translation in metres, rotation `[w, x, y, z]`.
pub use dqdmp_msgs::RigidTransform as Transform;

/// `t` as a UDQ, or a config error naming it.
fn transform_udq(t: &Transform) -> Result<Udq, MocapError> {
    t.to_udq()
        .map_err(|e| MocapError::Config(format!("transform {t:?}: {e}")))
}

/// Per-body settings (`[mocap.bodies.<source body name>]`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyConfig {
    /// Name on the wire (`<root>/mocap/<name>/pose`); default: the source name made a valid
    /// key chunk (characters outside `[A-Za-z0-9_.-]` become `_`).
    pub name: Option<String>,
    /// The arm this body drives (read by the filter service).
    pub arm: Option<String>,
    /// `world ← mocap` for this body (default: the service-wide `transform`).
    pub transform: Option<Transform>,
    /// `marker → tool` offset applied on the right (default identity).
    pub offset: Option<Transform>,
}

/// The synthetic motions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Motion {
    /// Two hands opening and closing a pair of scissors about a common pivot.
    Scissors,
    /// Each hand picks an object, carries it on an arc, turns it 90° and places it.
    PickAndPlace,
}

/// Where poses come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SourceConfig {
    /// Replay a file.
    File {
        /// The file (relative paths: against the config file's directory).
        path: PathBuf,
        /// `tum`, `csv` or `qtm`; guessed from the content when absent.
        format: Option<Format>,
        /// Playback speed factor (> 0; 2 = twice as fast).
        #[serde(default = "one")]
        speed: f64,
        /// Start again at the end (source time keeps increasing).
        #[serde(default, rename = "loop")]
        looping: bool,
        /// Source name of the single track of a TUM/CSV file (default `body`).
        body: Option<String>,
    },
    /// A live Qualisys Track Manager.
    Qtm {
        /// QTM host.
        #[serde(default = "localhost")]
        host: String,
        /// RT port (22223: little-endian protocol).
        #[serde(default = "qtm_port")]
        port: u16,
        /// Wait between reconnection attempts, ms. The first reconnect after a session that
        /// streamed (a framing error, a frozen host) is immediate; repeated failures wait this.
        #[serde(default = "reconnect_ms")]
        reconnect_ms: u64,
        /// Ask for residuals (`6DRes`, the tracking quality) rather than plain `6D`.
        #[serde(default = "yes")]
        residuals: bool,
        /// Longest silence accepted while QTM streams (and for a connect or a handshake
        /// reply), ms (> 0): a frozen QTM host that keeps the connection open is dropped and
        /// reconnected after this.
        #[serde(default = "silence_ms")]
        silence_ms: u64,
        /// TCP keepalive idle time, ms (0: off): probes every second after it, three lost
        /// probes end the connection, so a host that is gone while QTM sends nothing (no
        /// capture running) is noticed.
        #[serde(default = "keepalive_ms")]
        keepalive_ms: u64,
    },
    /// A generated motion of two bodies, `left` and `right`.
    Synthetic {
        /// Which motion.
        motion: Motion,
        /// Sample rate, Hz.
        #[serde(default = "synth_rate")]
        rate_hz: f64,
        /// One cycle of the motion, s.
        #[serde(default = "synth_cycle")]
        cycle_s: f64,
        /// Position noise σ per axis, m.
        #[serde(default)]
        noise_m: f64,
        /// Rotation noise σ per axis, rad.
        #[serde(default)]
        noise_rad: f64,
        /// Noise seed (same seed, same noise).
        #[serde(default = "one_u64")]
        seed: u64,
        /// Stop after this long (default: run until shutdown).
        duration_s: Option<f64>,
    },
}

fn one() -> f64 {
    1.0
}
fn one_u64() -> u64 {
    1
}
fn localhost() -> String {
    "127.0.0.1".into()
}
fn qtm_port() -> u16 {
    22223
}
fn yes() -> bool {
    true
}
fn reconnect_ms() -> u64 {
    1000
}
fn silence_ms() -> u64 {
    1000
}
fn keepalive_ms() -> u64 {
    2000
}
fn synth_rate() -> f64 {
    100.0
}
fn synth_cycle() -> f64 {
    4.0
}
fn world() -> String {
    "world".into()
}

impl Default for SourceConfig {
    fn default() -> Self {
        Self::Synthetic {
            motion: Motion::PickAndPlace,
            rate_hz: synth_rate(),
            cycle_s: synth_cycle(),
            noise_m: 0.0,
            noise_rad: 0.0,
            seed: 1,
            duration_s: None,
        }
    }
}

/// The `[mocap]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MocapConfig {
    /// Frame name the published poses are in (after the transforms).
    #[serde(default = "world")]
    pub frame: String,
    /// The source.
    #[serde(default)]
    pub source: SourceConfig,
    /// Default `world ← mocap` transform.
    #[serde(default)]
    pub transform: Transform,
    /// Per-body settings, by source body name. Default: `left` → arm `left`, `right` → arm
    /// `right` (the synthetic bodies).
    #[serde(default = "default_bodies")]
    pub bodies: BTreeMap<String, BodyConfig>,
}

fn default_bodies() -> BTreeMap<String, BodyConfig> {
    ["left", "right"]
        .into_iter()
        .map(|n| {
            (
                n.to_owned(),
                BodyConfig {
                    arm: Some(n.to_owned()),
                    ..Default::default()
                },
            )
        })
        .collect()
}

impl Default for MocapConfig {
    fn default() -> Self {
        Self {
            frame: world(),
            source: SourceConfig::default(),
            transform: Transform::default(),
            bodies: default_bodies(),
        }
    }
}

/// A source body name made a valid key chunk.
pub fn sanitize_name(s: &str) -> String {
    let out: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.') {
                c
            } else {
                '_'
            }
        })
        .take(dqdmp_msgs::keys::MAX_NAME_LEN)
        .collect();
    if out.is_empty() { "_".into() } else { out }
}

impl MocapConfig {
    /// Checks names and transforms; resolves a relative file path against `base`.
    pub fn validate(&mut self, base: Option<&Path>) -> Result<(), MocapError> {
        validate_name(&self.frame).map_err(|e| MocapError::Config(format!("frame: {e}")))?;
        transform_udq(&self.transform)?;
        for (src, b) in &self.bodies {
            if let Some(n) = &b.name {
                validate_name(n).map_err(|e| MocapError::Config(format!("body {src}: {e}")))?;
            }
            if let Some(a) = &b.arm {
                validate_name(a).map_err(|e| MocapError::Config(format!("body {src}: {e}")))?;
            }
            for t in b.transform.iter().chain(b.offset.iter()) {
                transform_udq(t)?;
            }
        }
        let mut arms = BTreeMap::new();
        for (src, b) in &self.bodies {
            if let Some(a) = &b.arm
                && let Some(other) = arms.insert(a.clone(), src.clone())
            {
                return Err(MocapError::Config(format!(
                    "arm {a} is mapped to two bodies ({other}, {src})"
                )));
            }
        }
        match &mut self.source {
            SourceConfig::File { path, speed, .. } => {
                if !(speed.is_finite() && *speed > 0.0) {
                    return Err(MocapError::Config(format!("speed {speed} must be > 0")));
                }
                if let Some(base) = base
                    && path.is_relative()
                {
                    *path = base.join(&*path);
                }
            }
            SourceConfig::Synthetic {
                rate_hz,
                cycle_s,
                noise_m,
                noise_rad,
                ..
            } => {
                let ok = rate_hz.is_finite()
                    && *rate_hz > 0.0
                    && *rate_hz <= 10_000.0
                    && cycle_s.is_finite()
                    && *cycle_s > 0.0
                    && *noise_m >= 0.0
                    && *noise_rad >= 0.0;
                if !ok {
                    return Err(MocapError::Config(
                        "synthetic: need 0 < rate_hz <= 10000, cycle_s > 0, noise >= 0".into(),
                    ));
                }
            }
            SourceConfig::Qtm {
                host, silence_ms, ..
            } => {
                if host.is_empty() {
                    return Err(MocapError::Config("qtm: empty host".into()));
                }
                if *silence_ms == 0 {
                    return Err(MocapError::Config("qtm: silence_ms must be > 0".into()));
                }
            }
        }
        Ok(())
    }

    /// The wire name of a source body.
    pub fn wire_name(&self, source_body: &str) -> String {
        self.bodies
            .get(source_body)
            .and_then(|b| b.name.clone())
            .unwrap_or_else(|| sanitize_name(source_body))
    }

    /// The body-to-arm map as `arm → wire body name`: what the filter subscribes to.
    pub fn arm_map(&self) -> BTreeMap<String, String> {
        self.bodies
            .iter()
            .filter_map(|(src, b)| Some((b.arm.clone()?, self.wire_name(src))))
            .collect()
    }

    /// `(world ← mocap, marker → tool)` of a source body.
    pub fn transforms(&self, source_body: &str) -> Result<(Udq, Udq), MocapError> {
        let b = self.bodies.get(source_body);
        let left = transform_udq(&b.and_then(|b| b.transform).unwrap_or(self.transform))?;
        let right = transform_udq(&b.and_then(|b| b.offset).unwrap_or_default())?;
        Ok((left, right))
    }
}

/// One body in one source frame.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyObservation {
    /// Source body name.
    pub body: String,
    /// Pose in the mocap frame; `None` when not tracked in this frame.
    pub pose: Option<Udq>,
    /// Fit residual, m.
    pub residual: Option<f64>,
}

/// Everything a source saw at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceFrame {
    /// Source time, s.
    pub time: f64,
    /// The bodies.
    pub bodies: Vec<BodyObservation>,
}

/// Counters shared by sources and the publisher.
#[derive(Debug, Clone)]
pub struct MocapCounters {
    /// Frames received from the source.
    pub frames: Counter,
    /// Pose samples published (gaps included).
    pub published: Counter,
    /// Body-frames without a pose.
    pub gaps: Counter,
    /// Source data that could not be parsed (bad QTM packets, bad rotation matrices).
    pub invalid: Counter,
    /// Publications that failed.
    pub publish_errors: Counter,
    /// Connections (re)established to a live source.
    pub connects: Counter,
}

impl MocapCounters {
    /// The counters, registered in `h`.
    pub fn new(h: &dqdmp_runtime::Health) -> Self {
        Self {
            frames: h.counter("frames"),
            published: h.counter("published"),
            gaps: h.counter("gaps"),
            invalid: h.counter("invalid"),
            publish_errors: h.counter("publish_errors"),
            connects: h.counter("connects"),
        }
    }
}

struct BodyOut {
    publisher: zenoh::pubsub::Publisher<'static>,
    sequence: u64,
    left: Udq,
    right: Udq,
}

struct Publisher {
    session: zenoh::Session,
    keys: Keys,
    cfg: MocapConfig,
    bodies: HashMap<String, BodyOut>,
    counters: MocapCounters,
}

impl Publisher {
    async fn body(&mut self, source: &str) -> Result<&mut BodyOut, MocapError> {
        if !self.bodies.contains_key(source) {
            let wire = self.cfg.wire_name(source);
            let key = self.keys.mocap_pose(&wire)?;
            let (left, right) = self.cfg.transforms(source)?;
            let publisher = self
                .session
                .declare_publisher(key.clone())
                .encoding(encoding::<PoseSample>())
                .congestion_control(CongestionControl::Block)
                .priority(Priority::RealTime)
                .express(true)
                .await
                .map_err(|e| MocapError::Zenoh(e.to_string()))?;
            tracing::info!(source, key = %key, "publishing body");
            self.bodies.insert(
                source.to_owned(),
                BodyOut {
                    publisher,
                    sequence: 0,
                    left,
                    right,
                },
            );
        }
        self.bodies
            .get_mut(source)
            .ok_or_else(|| MocapError::Config("body vanished".into()))
    }

    async fn publish(&mut self, frame: SourceFrame) -> Result<(), MocapError> {
        self.counters.frames.inc();
        let world = self.cfg.frame.clone();
        let counters = self.counters.clone();
        for obs in frame.bodies {
            let out = self.body(&obs.body).await?;
            let pose = obs.pose.map(|p| (out.left * p * out.right).renormalize());
            if pose.is_none() {
                counters.gaps.inc();
            }
            let sample = PoseSample {
                sequence: out.sequence,
                source_time: frame.time,
                publish_time_ns: unix_ns(),
                frame: world.clone(),
                pose,
                residual: obs.residual.filter(|r| r.is_finite() && *r >= 0.0),
            };
            out.sequence += 1;
            match encode(&sample) {
                Ok(bytes) => match out.publisher.put(bytes).wait() {
                    Ok(()) => counters.published.inc(),
                    Err(e) => {
                        counters.publish_errors.inc();
                        tracing::warn!(error = %e, "publish failed");
                    }
                },
                Err(e) => {
                    counters.invalid.inc();
                    tracing::warn!(error = %e, body = obs.body, "sample does not encode");
                }
            }
        }
        Ok(())
    }
}

/// Runs the service until the source ends (a file played once) or shutdown is requested.
pub async fn run(mut cfg: MocapConfig, ctx: ServiceContext) -> Result<(), MocapError> {
    cfg.validate(None)?;
    let counters = MocapCounters::new(&ctx.health);
    let (tx, mut rx) = mpsc::channel::<SourceFrame>(256);
    let shutdown = ctx.shutdown.clone();
    let source_cfg = cfg.source.clone();
    let source_counters = counters.clone();
    let source = tokio::spawn(async move {
        match source_cfg {
            SourceConfig::File {
                path,
                format,
                speed,
                looping,
                body,
            } => {
                let rec = load(&path, format)?;
                let rec = replay::rename_single(rec, body.as_deref());
                replay::play(&rec, speed, looping, tx, shutdown).await;
                Ok(())
            }
            SourceConfig::Qtm {
                host,
                port,
                reconnect_ms,
                residuals,
                silence_ms,
                keepalive_ms,
            } => {
                let ms = std::time::Duration::from_millis;
                let opts = qtm::QtmOptions {
                    residuals,
                    retry: ms(reconnect_ms),
                    silence: ms(silence_ms),
                    keepalive: (keepalive_ms > 0).then(|| ms(keepalive_ms)),
                };
                qtm::stream(&host, port, opts, tx, shutdown, source_counters).await;
                Ok(())
            }
            SourceConfig::Synthetic {
                motion,
                rate_hz,
                cycle_s,
                noise_m,
                noise_rad,
                seed,
                duration_s,
            } => {
                let generator = synth::Generator::new(motion, cycle_s, noise_m, noise_rad, seed);
                synth::play(generator, rate_hz, duration_s, tx, shutdown).await;
                Ok::<(), MocapError>(())
            }
        }
    });
    let mut publisher = Publisher {
        session: ctx.session.clone(),
        keys: ctx.keys.clone(),
        cfg,
        bodies: HashMap::new(),
        counters,
    };
    while let Some(frame) = rx.recv().await {
        publisher.publish(frame).await?;
    }
    match source.await {
        Ok(r) => r?,
        Err(e) => return Err(MocapError::Config(format!("source task failed: {e}"))),
    }
    for (_, b) in publisher.bodies.drain() {
        let _ = b.publisher.undeclare().await;
    }
    tracing::info!(counters = ?ctx.health.summary().counters, "mocap stopped");
    Ok(())
}

/// Reads a file, guessing its format from the content when `format` is `None`.
pub fn load(path: &Path, format: Option<Format>) -> Result<io::Recording, MocapError> {
    match format {
        Some(f) => Ok(io::read(path, f)?),
        None => {
            let text = std::fs::read_to_string(path).map_err(|source| IoError::Read {
                path: path.display().to_string(),
                source,
            })?;
            let f = io::sniff(&text).ok_or_else(|| {
                MocapError::Config(format!(
                    "{}: cannot tell the format (tum, csv or qtm); pass it",
                    path.display()
                ))
            })?;
            Ok(io::parse(&text, f)?)
        }
    }
}

/// The first tracked pose of a file (`dqdmp mocap inspect`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FirstPose {
    /// Body.
    pub body: String,
    /// Time, s.
    pub t: f64,
    /// Metres.
    pub translation: [f64; 3],
    /// `[w, x, y, z]`.
    pub rotation: [f64; 4],
}

/// What a file holds (`dqdmp mocap inspect FILE --json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Inspection {
    /// `tum`, `csv` or `qtm`.
    pub format: Format,
    /// Body names in file order.
    pub bodies: Vec<String>,
    /// Frames (rows).
    pub frames: usize,
    /// Declared rate, else 1 / median interval.
    pub rate_hz: Option<f64>,
    /// Last minus first frame time, s.
    pub duration_s: f64,
    /// Body-frames without a pose, over all bodies.
    pub gaps: usize,
    /// The earliest tracked pose (first body in file order on ties).
    pub first: Option<FirstPose>,
}

/// Inspects a parsed recording.
pub fn inspect(rec: &io::Recording) -> Inspection {
    let mut first: Option<FirstPose> = None;
    for track in &rec.tracks {
        if let Some(f) = track.frames.iter().find(|f| f.pose.is_some())
            && let Some(p) = f.pose
            && first.as_ref().is_none_or(|b| f.t < b.t)
        {
            let x = Transform::from_udq(&p);
            first = Some(FirstPose {
                body: track.body.clone(),
                t: f.t,
                translation: x.translation,
                rotation: x.rotation,
            });
        }
    }
    Inspection {
        format: rec.format,
        bodies: rec.tracks.iter().map(|t| t.body.clone()).collect(),
        frames: rec.frames(),
        rate_hz: rec.rate_hz(),
        duration_s: rec.duration_s(),
        gaps: rec.gaps(),
        first,
    }
}

/// A rotation from a column-major 3x3 matrix (QTM `Rot[]` / RT 6D), accepted when it is
/// orthonormal within `tol` and re-orthonormalised.
pub fn rotation_from_column_major(m: &[f64; 9], tol: f64) -> Option<UnitQuaternion<f64>> {
    use dqdmp_dq::nalgebra::{Matrix3, Rotation3};
    if m.iter().any(|c| !c.is_finite()) {
        return None;
    }
    let r = Matrix3::from_column_slice(m);
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if !(err <= tol) || r.determinant() <= 0.0 {
        return None;
    }
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
    let q: Quaternion<f64> = *q.quaternion();
    Some(UnitQuaternion::from_quaternion(q))
}

/// `Udq` from a column-major rotation and a translation in metres.
pub fn pose_from_rt(m: &[f64; 9], t: [f64; 3], tol: f64) -> Option<Udq> {
    if t.iter().any(|c| !c.is_finite()) {
        return None;
    }
    let q = rotation_from_column_major(m, tol)?;
    Some(Udq::from_rt(&q, &Vector3::from(t)))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn config_parses_with_defaults_and_rejects_typos() {
        let cfg: MocapConfig = toml::from_str(
            "frame = \"world\"\n[source]\nkind = \"file\"\npath = \"x.tsv\"\nspeed = 2.0\nloop = true\n\
             [bodies.\"Right Hand\"]\narm = \"right\"\nname = \"rh\"\n\
             [bodies.\"Right Hand\".transform]\ntranslation = [0.0, 0.0, 1.0]\n",
        )
        .expect("parses");
        assert_eq!(cfg.arm_map().get("right").map(String::as_str), Some("rh"));
        assert_eq!(cfg.wire_name("Left Hand"), "Left_Hand");
        let mut c = cfg.clone();
        c.validate(Some(Path::new("/etc/dqdmp"))).unwrap();
        match c.source {
            SourceConfig::File { path, looping, .. } => {
                assert_eq!(path, PathBuf::from("/etc/dqdmp/x.tsv"));
                assert!(looping);
            }
            other => panic!("{other:?}"),
        }
        assert!(
            toml::from_str::<MocapConfig>("[source]\nkind = \"file\"\npaht = \"x\"\n").is_err()
        );
        assert!(toml::from_str::<MocapConfig>("frmae = \"w\"\n").is_err());
        let mut two = MocapConfig::default();
        two.bodies.get_mut("left").unwrap().arm = Some("right".into());
        assert!(two.validate(None).is_err());
    }

    #[test]
    fn transforms_compose_world_body_offset() {
        let mut cfg = MocapConfig {
            transform: Transform {
                translation: [1.0, 0.0, 0.0],
                rotation: [0.0, 0.0, 0.0, 1.0], // 180° about z
            },
            ..Default::default()
        };
        cfg.bodies.get_mut("left").unwrap().offset = Some(Transform {
            translation: [0.0, 0.0, 0.1],
            ..Transform::default()
        });
        let (l, r) = cfg.transforms("left").unwrap();
        let body = Udq::from_translation(&Vector3::new(0.2, 0.3, 0.0));
        let out = l * body * r;
        // Rz(π) maps (0.2, 0.3, 0.1) to (−0.2, −0.3, 0.1), then +1 in x.
        let t = out.translation();
        assert!((t - Vector3::new(0.8, -0.3, 0.1)).norm() < 1e-12, "{t}");
    }

    #[test]
    fn inspect_reports_the_documented_fields_and_skips_gaps_for_first() {
        let csv = "t,x,y,z,qw,qx,qy,qz\n\
                   0.00,nan,nan,nan,nan,nan,nan,nan\n\
                   0.01,0.1,0.2,0.3,0,0,0,1\n\
                   0.02,0.1,0.2,0.4,0,0,0,1\n";
        let rec = io::parse(csv, Format::Csv).unwrap();
        let v = serde_json::to_value(inspect(&rec)).unwrap();
        assert_eq!(v["format"], "csv");
        assert_eq!(v["bodies"], serde_json::json!(["body"]));
        assert_eq!(v["frames"], 3);
        assert_eq!(v["gaps"], 1);
        assert!((v["rate_hz"].as_f64().unwrap() - 100.0).abs() < 1e-6);
        assert!((v["duration_s"].as_f64().unwrap() - 0.02).abs() < 1e-12);
        let first = &v["first"];
        assert_eq!(first["body"], "body");
        assert!((first["t"].as_f64().unwrap() - 0.01).abs() < 1e-12);
        let t: Vec<f64> = serde_json::from_value(first["translation"].clone()).unwrap();
        let r: Vec<f64> = serde_json::from_value(first["rotation"].clone()).unwrap();
        for (a, b) in t.iter().zip([0.1, 0.2, 0.3]) {
            assert!((a - b).abs() < 1e-12);
        }
        // 180° about z, [w, x, y, z] with w first.
        for (a, b) in r.iter().zip([0.0, 0.0, 0.0, 1.0]) {
            assert!((a.abs() - b).abs() < 1e-12, "{r:?}");
        }
    }

    #[test]
    fn column_major_rotation_matches_nalgebra() {
        let q = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        let m = q.to_rotation_matrix();
        let cm: Vec<f64> = m.matrix().iter().copied().collect(); // nalgebra is column-major
        let arr: [f64; 9] = cm.try_into().unwrap();
        let back = rotation_from_column_major(&arr, 1e-6).unwrap();
        assert!(back.angle_to(&q) < 1e-12);
        let mut bad = arr;
        bad[0] *= 1.1;
        assert!(rotation_from_column_major(&bad, 1e-3).is_none());
        assert!(rotation_from_column_major(&[f64::NAN; 9], 1e-3).is_none());
    }
}
