//! Trajectory files: TUM, CSV and Qualisys QTM 6D TSV, read into time-stamped UDQ tracks.
//!
//! All three end up as a [`Recording`]: one [`Track`] per rigid body, each a list of
//! [`Frame`]s in SI units (seconds, metres). A frame whose pose was not tracked (QTM's empty or
//! `NaN` cells, or `nan` in a TUM/CSV line) is a *gap* (`pose: None`): it is reported, never
//! invented. Rows that cannot be a pose at all (an unparsable number, a quaternion whose norm is
//! off by more than [`QUAT_TOLERANCE`], a timestamp that does not increase) are errors with the
//! line number. Quaternions within the tolerance are renormalised and counted.
//!
//! Real exports have quirks, and these are accepted, not refused:
//! - A row whose timestamp does not advance (a duplicate, as in TUM RGB-D `fr2_desk` at
//!   1311868229.5760, or one that goes back) is dropped and counted ([`Recording::dropped`]),
//!   with a warning naming its line; only a file where more than half the rows are dropped
//!   is an error ([`IoError::NonIncreasingTime`]).
//! - `#` comments and blank lines anywhere; header lines anywhere (a TUM line of words only,
//!   a CSV line repeating the header), skipped; CRLF line ends; whitespace around fields.
//! - Columns beyond the ones used (TUM fields after `qw`, CSV columns after `qz`).
//! - Timestamps in nanoseconds: TUM and CSV times are seconds unless the first row's
//!   timestamp is above [`NS_THRESHOLD`] (10¹² s is 31 700 years, while UNIX nanoseconds
//!   today are about 1.7·10¹⁸), then the whole file is read as nanoseconds.
//!
//! Formats:
//! - TUM: `t tx ty tz qx qy qz qw` (scalar last), `#` comments; one track named [`DEFAULT_BODY`].
//! - CSV: header `t,x,y,z,qw,qx,qy,qz` (scalar first, more columns may follow); one track named
//!   [`DEFAULT_BODY`].
//! - QTM 6D TSV: `KEY<TAB>value` header lines (unknown keys accepted), a `Frame<TAB>Time…` title
//!   line, 16 columns per body (`X Y Z` mm, `Roll Pitch Yaw` degrees, `Residual` mm, `Rot[0..9]`
//!   column-major). The rotation comes from `Rot[]` when present, else from
//!   `R = Rx(roll) Ry(pitch) Rz(yaw)`.

use dqdmp_dq::Udq;
use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};
use std::{fmt, io::Write, path::Path, str::FromStr};
use thiserror::Error;

/// A quaternion (or QTM rotation matrix) whose norm (orthonormality) is off by more than this
/// is rejected; within it, it is renormalised.
pub const QUAT_TOLERANCE: f64 = 1e-3;

/// The track name of single-body formats (TUM, CSV).
pub const DEFAULT_BODY: &str = "body";

/// A TUM or CSV file whose first timestamp is above this is in nanoseconds.
pub const NS_THRESHOLD: f64 = 1e12;

/// How many dropped line numbers a [`Recording`] keeps (the count is exact).
const DROPPED_LINES_KEPT: usize = 16;

/// A trajectory file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// TUM RGB-D trajectory: `t tx ty tz qx qy qz qw`.
    Tum,
    /// CSV with header `t,x,y,z,qw,qx,qy,qz`.
    Csv,
    /// Qualisys QTM 6D TSV export.
    Qtm,
}

impl FromStr for Format {
    type Err = IoError;
    fn from_str(s: &str) -> Result<Self, IoError> {
        match s.to_ascii_lowercase().as_str() {
            "tum" => Ok(Self::Tum),
            "csv" => Ok(Self::Csv),
            "qtm" | "tsv" => Ok(Self::Qtm),
            _ => Err(IoError::UnknownFormat(s.to_owned())),
        }
    }
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Tum => "tum",
            Self::Csv => "csv",
            Self::Qtm => "qtm",
        })
    }
}

/// Why a trajectory file could not be read.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum IoError {
    /// The file could not be opened or read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The path.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// A format name other than tum, csv, qtm.
    #[error("unknown format {0:?} (expected tum, csv or qtm)")]
    UnknownFormat(String),
    /// A line that is not a pose row.
    #[error("line {line}: {reason}")]
    Line {
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// A rotation that is not unit within [`QUAT_TOLERANCE`].
    #[error(
        "line {line}: rotation is not unit (norm or orthonormality error {error:.3e} > {QUAT_TOLERANCE:e})"
    )]
    NonUnit {
        /// 1-based line number.
        line: usize,
        /// |q| − 1, or the orthonormality error of a rotation matrix.
        error: f64,
    },
    /// A timestamp not after the previous one.
    #[error("line {line}: timestamp {t} is not after the previous one ({prev})")]
    NonIncreasingTime {
        /// 1-based line number.
        line: usize,
        /// This row's time.
        t: f64,
        /// The previous row's time.
        prev: f64,
    },
    /// The header is missing or wrong.
    #[error("bad header: {0}")]
    Header(String),
    /// No pose rows at all.
    #[error("no frames in the file")]
    Empty,
    /// A track with gaps where a gap-free one is needed.
    #[error("track {body:?} has {gaps} untracked frame(s), the first at t = {first_t} s")]
    Gaps {
        /// The track.
        body: String,
        /// How many frames are gaps.
        gaps: usize,
        /// Time of the first gap.
        first_t: f64,
    },
}

/// One pose of a gap-free trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Seconds (the file's time base).
    pub t: f64,
    /// The pose.
    pub pose: Udq,
}

/// One frame of a track: a pose or a gap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Seconds.
    pub t: f64,
    /// `None` when the body was not tracked in this frame.
    pub pose: Option<Udq>,
    /// Tracking residual in metres where the format has one (QTM).
    pub residual: Option<f64>,
}

/// The frames of one rigid body.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// Body name (QTM `BODY_NAMES`, or [`DEFAULT_BODY`]).
    pub body: String,
    /// Frames in time order.
    pub frames: Vec<Frame>,
}

impl Track {
    /// The tracked frames, gaps skipped.
    pub fn samples(&self) -> Vec<Sample> {
        self.frames
            .iter()
            .filter_map(|f| f.pose.map(|pose| Sample { t: f.t, pose }))
            .collect()
    }

    /// Number of gap frames.
    pub fn gaps(&self) -> usize {
        self.frames.iter().filter(|f| f.pose.is_none()).count()
    }

    /// All frames as samples, or [`IoError::Gaps`] if any frame is a gap (learning needs a
    /// complete demonstration).
    pub fn contiguous(&self) -> Result<Vec<Sample>, IoError> {
        if let Some(first) = self.frames.iter().find(|f| f.pose.is_none()) {
            return Err(IoError::Gaps {
                body: self.body.clone(),
                gaps: self.gaps(),
                first_t: first.t,
            });
        }
        Ok(self.samples())
    }
}

/// A whole file.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// Where it came from.
    pub format: Format,
    /// One track per body, in file order.
    pub tracks: Vec<Track>,
    /// The rate the file declares (QTM `FREQUENCY`), if any.
    pub declared_rate_hz: Option<f64>,
    /// How many rotations were renormalised (within [`QUAT_TOLERANCE`]).
    pub renormalised: usize,
    /// Rows dropped because their timestamp did not advance.
    pub dropped: usize,
    /// The first (up to 16) dropped rows' line numbers.
    pub dropped_lines: Vec<usize>,
    /// Whether the timestamps were read as nanoseconds.
    pub nanoseconds: bool,
}

impl Recording {
    /// The first track (the only one for TUM and CSV).
    pub fn first_track(&self) -> Option<&Track> {
        self.tracks.first()
    }

    /// The track of a body.
    pub fn track(&self, body: &str) -> Option<&Track> {
        self.tracks.iter().find(|t| t.body == body)
    }

    /// Number of frames (rows) in the file.
    pub fn frames(&self) -> usize {
        self.tracks.first().map_or(0, |t| t.frames.len())
    }

    /// Time from the first to the last frame.
    pub fn duration_s(&self) -> f64 {
        self.tracks
            .first()
            .and_then(|t| Some(t.frames.last()?.t - t.frames.first()?.t))
            .unwrap_or(0.0)
    }

    /// The declared rate, else 1 / median frame interval.
    pub fn rate_hz(&self) -> Option<f64> {
        if self.declared_rate_hz.is_some() {
            return self.declared_rate_hz;
        }
        let frames = &self.tracks.first()?.frames;
        let mut dts: Vec<f64> = frames.windows(2).map(|w| w[1].t - w[0].t).collect();
        if dts.is_empty() {
            return None;
        }
        dts.sort_by(f64::total_cmp);
        Some(1.0 / dts[dts.len() / 2])
    }

    /// Gap frames over all tracks.
    pub fn gaps(&self) -> usize {
        self.tracks.iter().map(Track::gaps).sum()
    }
}

/// Reads and parses a file.
pub fn read(path: &Path, format: Format) -> Result<Recording, IoError> {
    let text = std::fs::read_to_string(path).map_err(|source| IoError::Read {
        path: path.display().to_string(),
        source,
    })?;
    parse(&text, format)
}

/// Guesses the format of a file's text: QTM by its header keys, CSV by its header, else TUM.
pub fn sniff(text: &str) -> Option<Format> {
    let first = text
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with('#'))?;
    if first.starts_with("NO_OF_FRAMES") || first.starts_with("Frame\t") {
        Some(Format::Qtm)
    } else if first
        .to_ascii_lowercase()
        .replace(' ', "")
        .starts_with("t,x,y,z")
    {
        Some(Format::Csv)
    } else if first.split_whitespace().count() == 8 {
        Some(Format::Tum)
    } else {
        None
    }
}

/// Parses a file's text.
pub fn parse(text: &str, format: Format) -> Result<Recording, IoError> {
    let rec = match format {
        Format::Tum => parse_tum(text),
        Format::Csv => parse_csv(text),
        Format::Qtm => parse_qtm(text),
    }?;
    if rec.frames() == 0 {
        return Err(IoError::Empty);
    }
    if rec.renormalised > 0 {
        tracing::warn!(
            count = rec.renormalised,
            "renormalised rotations that were off unit by less than {QUAT_TOLERANCE}"
        );
    }
    if rec.dropped > 0 {
        tracing::warn!(
            count = rec.dropped,
            lines = ?rec.dropped_lines,
            "dropped rows whose timestamp does not advance"
        );
    }
    Ok(rec)
}

/// Writes samples as CSV with the header `t,x,y,z,qw,qx,qy,qz` (shortest round-trip floats).
pub fn write_csv(w: &mut impl Write, samples: &[Sample]) -> std::io::Result<()> {
    writeln!(w, "t,x,y,z,qw,qx,qy,qz")?;
    for s in samples {
        let t = s.pose.translation();
        let q = s.pose.real();
        writeln!(
            w,
            "{},{},{},{},{},{},{},{}",
            s.t, t.x, t.y, t.z, q.w, q.i, q.j, q.k
        )?;
    }
    Ok(())
}

fn num(line: usize, s: &str, what: &str) -> Result<f64, IoError> {
    s.trim().parse::<f64>().map_err(|_| IoError::Line {
        line,
        reason: format!("{what}: {s:?} is not a number"),
    })
}

fn finite_time(line: usize, t: f64) -> Result<(), IoError> {
    if t.is_finite() {
        Ok(())
    } else {
        Err(IoError::Line {
            line,
            reason: format!("timestamp {t} is not finite"),
        })
    }
}

/// Time order of a file's rows: a row that does not advance is dropped and counted; a file
/// where more than half of the rows are is refused at the end.
#[derive(Default)]
struct Order {
    prev: Option<f64>,
    rows: usize,
    dropped: usize,
    lines: Vec<usize>,
    first: Option<(usize, f64, f64)>,
}

impl Order {
    /// Whether the row at `line` with time `t` is kept.
    fn keep(&mut self, line: usize, t: f64) -> Result<bool, IoError> {
        finite_time(line, t)?;
        self.rows += 1;
        match self.prev {
            Some(p) if !(t > p) => {
                self.dropped += 1;
                if self.lines.len() < DROPPED_LINES_KEPT {
                    self.lines.push(line);
                }
                self.first.get_or_insert((line, t, p));
                Ok(false)
            }
            _ => {
                self.prev = Some(t);
                Ok(true)
            }
        }
    }

    /// The dropped count and lines, or the error of a mostly unordered file.
    fn finish(self) -> Result<(usize, Vec<usize>), IoError> {
        if let Some((line, t, prev)) = self.first
            && 2 * self.dropped > self.rows
        {
            return Err(IoError::NonIncreasingTime { line, t, prev });
        }
        Ok((self.dropped, self.lines))
    }
}

/// Whether every field of a line is not a number: a header, not a broken row.
fn is_header<'a>(mut fields: impl Iterator<Item = &'a str>) -> bool {
    fields.all(|f| f.trim().parse::<f64>().is_err())
}

/// A pose from a quaternion (w, x, y, z) and translation in metres; NaN anywhere is a gap.
fn pose_from_quat(
    line: usize,
    q: [f64; 4],
    t: [f64; 3],
    renormalised: &mut usize,
) -> Result<Option<Udq>, IoError> {
    if q.iter().chain(&t).any(|c| c.is_nan()) {
        return Ok(None);
    }
    if q.iter().chain(&t).any(|c| !c.is_finite()) {
        return Err(IoError::Line {
            line,
            reason: "infinite value in pose".into(),
        });
    }
    let qq = Quaternion::new(q[0], q[1], q[2], q[3]);
    let err = qq.norm() - 1.0;
    if !(err.abs() <= QUAT_TOLERANCE) {
        return Err(IoError::NonUnit { line, error: err });
    }
    if err.abs() > 1e-9 {
        *renormalised += 1;
    }
    let r = UnitQuaternion::from_quaternion(qq);
    Ok(Some(Udq::from_rt(&r, &Vector3::from(t))))
}

fn parse_tum(text: &str) -> Result<Recording, IoError> {
    let mut rows = SingleBody::default();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let l = raw.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() < 8 {
            if is_header(f.iter().copied()) {
                continue;
            }
            return Err(IoError::Line {
                line,
                reason: format!(
                    "expected 8 fields `t tx ty tz qx qy qz qw`, found {}",
                    f.len()
                ),
            });
        }
        if is_header(f.iter().copied()) {
            continue;
        }
        let mut v = [0.0; 8];
        for (k, s) in f.iter().take(8).enumerate() {
            v[k] = num(line, s, "field")?;
        }
        rows.push(line, v[0], [v[7], v[4], v[5], v[6]], [v[1], v[2], v[3]])?;
    }
    rows.finish(Format::Tum)
}

/// The frames of a single-body file (TUM, CSV), checked row by row as they are read.
#[derive(Default)]
struct SingleBody {
    frames: Vec<Frame>,
    renormalised: usize,
    order: Order,
    nanoseconds: Option<bool>,
}

impl SingleBody {
    /// One row: time (s, or ns when the first row says so), quaternion (w, x, y, z) and
    /// translation in metres.
    fn push(&mut self, line: usize, t: f64, q: [f64; 4], p: [f64; 3]) -> Result<(), IoError> {
        finite_time(line, t)?;
        let ns = *self.nanoseconds.get_or_insert(t.abs() > NS_THRESHOLD);
        let t = if ns { t * 1e-9 } else { t };
        if !self.order.keep(line, t)? {
            return Ok(());
        }
        let pose = pose_from_quat(line, q, p, &mut self.renormalised)?;
        self.frames.push(Frame {
            t,
            pose,
            residual: None,
        });
        Ok(())
    }

    fn finish(self, format: Format) -> Result<Recording, IoError> {
        let (dropped, dropped_lines) = self.order.finish()?;
        Ok(Recording {
            format,
            tracks: vec![Track {
                body: DEFAULT_BODY.to_owned(),
                frames: self.frames,
            }],
            declared_rate_hz: None,
            renormalised: self.renormalised,
            dropped,
            dropped_lines,
            nanoseconds: self.nanoseconds.unwrap_or(false),
        })
    }
}

fn parse_csv(text: &str) -> Result<Recording, IoError> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let (_, header) = lines
        .next()
        .ok_or_else(|| IoError::Header("empty file".into()))?;
    let cols: Vec<String> = header
        .split(',')
        .map(|c| c.trim().to_ascii_lowercase())
        .collect();
    const WANT: [&str; 8] = ["t", "x", "y", "z", "qw", "qx", "qy", "qz"];
    if cols.len() < WANT.len() || cols[..WANT.len()] != WANT {
        return Err(IoError::Header(format!(
            "expected `t,x,y,z,qw,qx,qy,qz` (more columns may follow), found `{}`",
            header.trim()
        )));
    }
    let mut rows = SingleBody::default();
    for (i, raw) in lines {
        let line = i + 1;
        let f: Vec<&str> = raw.split(',').collect();
        if is_header(f.iter().copied()) {
            continue;
        }
        if f.len() < 8 {
            return Err(IoError::Line {
                line,
                reason: format!("expected 8 comma-separated fields, found {}", f.len()),
            });
        }
        let mut v = [0.0; 8];
        for (k, s) in f.iter().take(8).enumerate() {
            v[k] = num(line, s, WANT[k])?;
        }
        rows.push(line, v[0], [v[4], v[5], v[6], v[7]], [v[1], v[2], v[3]])?;
    }
    rows.finish(Format::Csv)
}

/// Column layout of one QTM body group (16 columns, offsets from the group's first column).
const QTM_GROUP: usize = 16;
/// Exports without `Rot[]` columns: X Y Z Roll Pitch Yaw Residual.
const QTM_GROUP_EULER: usize = 7;

fn qtm_cell<'a>(cells: &[&'a str], idx: usize) -> Option<&'a str> {
    cells.get(idx).map(|c| c.trim())
}

fn parse_qtm(text: &str) -> Result<Recording, IoError> {
    let mut bodies: Vec<String> = Vec::new();
    let mut rate = None;
    let mut lines = text.lines().enumerate();
    let mut title: Option<Vec<String>> = None;
    for (i, raw) in lines.by_ref() {
        let l = raw.trim_end_matches(['\r', '\n']);
        if l.trim().is_empty() {
            continue;
        }
        let mut parts = l.split('\t');
        let key = parts.next().unwrap_or("").trim();
        match key {
            "Frame" => {
                title = Some(l.split('\t').map(|c| c.trim().to_owned()).collect());
                break;
            }
            "FREQUENCY" => {
                rate = parts
                    .next()
                    .map(|v| num(i + 1, v, "FREQUENCY"))
                    .transpose()?;
            }
            "BODY_NAMES" => {
                bodies = parts
                    .map(str::trim)
                    .filter(|n| !n.is_empty())
                    .map(str::to_owned)
                    .collect();
            }
            _ => {} // Unknown header keys are allowed (newer QTM versions add some).
        }
    }
    let title = title.ok_or_else(|| IoError::Header("no `Frame\tTime ...` title line".into()))?;
    if title.get(1).map(String::as_str) != Some("Time") {
        return Err(IoError::Header("second column is not `Time`".into()));
    }
    if bodies.is_empty() {
        // Older exports: take the names from the title (`<name> X` columns).
        bodies = title
            .iter()
            .filter_map(|c| c.strip_suffix(" X").map(str::to_owned))
            .collect();
    }
    if bodies.is_empty() {
        return Err(IoError::Header(
            "no BODY_NAMES and no `<name> X` columns".into(),
        ));
    }
    let has_rot = title.iter().any(|c| c == "Rot[0]");
    let mut tracks: Vec<Track> = bodies
        .iter()
        .map(|b| Track {
            body: b.clone(),
            frames: Vec::new(),
        })
        .collect();
    let mut renormalised = 0;
    let mut order = Order::default();
    for (i, raw) in lines {
        let line = i + 1;
        let l = raw.trim_end_matches(['\r', '\n']);
        if l.trim().is_empty() || l.trim_start().starts_with('#') {
            continue;
        }
        let cells: Vec<&str> = l.split('\t').collect();
        if is_header(cells.iter().copied().filter(|c| !c.trim().is_empty())) {
            continue;
        }
        let t = num(line, qtm_cell(&cells, 1).unwrap_or(""), "Time")?;
        if !order.keep(line, t)? {
            continue;
        }
        for (b, track) in tracks.iter_mut().enumerate() {
            let group = if has_rot { QTM_GROUP } else { QTM_GROUP_EULER };
            let base = 2 + b * group;
            let frame = qtm_body(line, &cells, base, has_rot, &mut renormalised)?;
            track.frames.push(Frame {
                t,
                pose: frame.map(|f| f.0),
                residual: frame.and_then(|f| f.1),
            });
        }
    }
    let (dropped, dropped_lines) = order.finish()?;
    Ok(Recording {
        format: Format::Qtm,
        tracks,
        declared_rate_hz: rate.filter(|r| *r > 0.0),
        renormalised,
        dropped,
        dropped_lines,
        nanoseconds: false,
    })
}

/// One body's pose from its 16 cells; `None` is a gap (empty or NaN cells, or a short row).
fn qtm_body(
    line: usize,
    cells: &[&str],
    base: usize,
    has_rot: bool,
    renormalised: &mut usize,
) -> Result<Option<(Udq, Option<f64>)>, IoError> {
    let mut v = [0.0; QTM_GROUP];
    let n = if has_rot { QTM_GROUP } else { QTM_GROUP_EULER };
    for (k, slot) in v.iter_mut().take(n).enumerate() {
        match qtm_cell(cells, base + k) {
            None | Some("") => return Ok(None),
            Some(s) => *slot = num(line, s, "6D cell")?,
        }
    }
    // Residual is informative only; a NaN there does not make the pose a gap.
    let pose_cells = if has_rot { &v[..] } else { &v[..7] };
    if pose_cells
        .iter()
        .enumerate()
        .any(|(k, c)| k != 6 && c.is_nan())
    {
        return Ok(None);
    }
    let t = Vector3::new(v[0], v[1], v[2]) * 1e-3;
    let r = if has_rot {
        // Rot[] is column-major: Rot[0..3] is the first column.
        Matrix3::new(v[7], v[10], v[13], v[8], v[11], v[14], v[9], v[12], v[15])
    } else {
        let (roll, pitch, yaw) = (v[3].to_radians(), v[4].to_radians(), v[5].to_radians());
        (Rotation3::from_axis_angle(&Vector3::x_axis(), roll)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), pitch)
            * Rotation3::from_axis_angle(&Vector3::z_axis(), yaw))
        .into_inner()
    };
    // QTM prints 5 decimals, so Rot[] is orthonormal to about 1e-5 only.
    let ortho = (r.transpose() * r - Matrix3::identity()).abs().max();
    if !(ortho <= QUAT_TOLERANCE) || r.determinant() <= 0.0 {
        return Err(IoError::NonUnit { line, error: ortho });
    }
    if ortho > 1e-9 {
        *renormalised += 1;
    }
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let q = UnitQuaternion::from_quaternion(*q.quaternion());
    let residual = (v[6].is_finite()).then_some(v[6] * 1e-3);
    Ok(Some((Udq::from_rt(&q, &t), residual)))
}

#[cfg(test)]
mod tests {
    use super::*;

    const QTM: &str = "NO_OF_FRAMES\t3\r\nNO_OF_CAMERAS\t4\r\nNO_OF_BODIES\t2\r\nFREQUENCY\t100\r\nFILE_VERSION\t2\r\nDATA_INCLUDED\t6D\r\nBODY_NAMES\tleft\tright\t\r\nFrame\tTime\tleft X\tY\tZ\tRoll\tPitch\tYaw\tResidual\tRot[0]\tRot[1]\tRot[2]\tRot[3]\tRot[4]\tRot[5]\tRot[6]\tRot[7]\tRot[8]\tright X\tY\tZ\tRoll\tPitch\tYaw\tResidual\tRot[0]\tRot[1]\tRot[2]\tRot[3]\tRot[4]\tRot[5]\tRot[6]\tRot[7]\tRot[8]\t\r\n\
1\t0.00000\t100.0\t200.0\t300.0\t0\t0\t90\t1.5\t0.00000\t1.00000\t0.00000\t-1.00000\t0.00000\t0.00000\t0.00000\t0.00000\t1.00000\t0\t0\t0\t0\t0\t0\t0\t1\t0\t0\t0\t1\t0\t0\t0\t1\t\r\n\
2\t0.01000\t\t\t\t\t\t\t\t\t\t\t\t\t\t\t\t\t10\t0\t0\t0\t0\t0\t0\t1\t0\t0\t0\t1\t0\t0\t0\t1\t\r\n\
3\t0.02000\tNaN\tNaN\tNaN\tNaN\tNaN\tNaN\tNaN\tNaN\tNaN\tNaN\tNaN\tNaN\tNaN\tNaN\tNaN\tNaN\t20\t0\t0\t0\t0\t0\t0\t1\t0\t0\t0\t1\t0\t0\t0\t1\t\r\n";

    #[test]
    fn qtm_units_column_major_rotation_and_gaps() {
        let rec = parse(QTM, Format::Qtm).expect("parse");
        assert_eq!(rec.declared_rate_hz, Some(100.0));
        assert_eq!(rec.tracks.len(), 2);
        let left = rec.track("left").expect("left");
        let p = left.frames[0].pose.expect("tracked");
        // mm to m.
        assert!((p.translation() - Vector3::new(0.1, 0.2, 0.3)).norm() < 1e-12);
        // Column-major Rot: first column (0, 1, 0) means x maps to y: Rz(+90°), as Yaw = 90.
        let x = p.transform_vector(&Vector3::x());
        assert!((x - Vector3::y()).norm() < 1e-12, "{x}");
        assert_eq!(left.frames[0].residual, Some(1.5e-3));
        assert_eq!(left.gaps(), 2);
        assert!(matches!(
            left.contiguous(),
            Err(IoError::Gaps { gaps: 2, .. })
        ));
        let right = rec.track("right").expect("right");
        assert_eq!(right.gaps(), 0);
        assert!((right.frames[2].pose.expect("p").translation().x - 0.02).abs() < 1e-15);
    }

    #[test]
    fn qtm_euler_fallback_matches_rot_matrix() {
        // Roll/pitch/yaw only (no Rot[] columns): R = Rx Ry Rz.
        let text = "BODY_NAMES\tb\nFrame\tTime\tb X\tY\tZ\tRoll\tPitch\tYaw\tResidual\n1\t0\t0\t0\t0\t30\t20\t10\t0\n";
        let rec = parse(text, Format::Qtm).expect("parse");
        let p = rec.tracks[0].frames[0].pose.expect("pose");
        let want = Rotation3::from_axis_angle(&Vector3::x_axis(), 30f64.to_radians())
            * Rotation3::from_axis_angle(&Vector3::y_axis(), 20f64.to_radians())
            * Rotation3::from_axis_angle(&Vector3::z_axis(), 10f64.to_radians());
        assert!((p.rotation_matrix() - want.into_inner()).abs().max() < 1e-12);
    }

    #[test]
    fn tum_scalar_last_and_csv_scalar_first_agree() {
        let tum = "# c\n1.0 1 2 3 0 0 0.7071067811865476 0.7071067811865476\n1.5 1 2 3 0 0 0 1\n";
        let csv = "t,x,y,z,qw,qx,qy,qz\n1.0,1,2,3,0.7071067811865476,0,0,0.7071067811865476\n1.5,1,2,3,1,0,0,0\n";
        let a = parse(tum, Format::Tum).expect("tum").tracks[0].samples();
        let b = parse(csv, Format::Csv).expect("csv").tracks[0].samples();
        assert_eq!(a.len(), 2);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.t, y.t);
            assert!(x.pose.dist_up_to_sign(&y.pose) < 1e-15);
        }
        let x = a[0].pose.transform_vector(&Vector3::x());
        assert!((x - Vector3::y()).norm() < 1e-12);
        // Round trip through write_csv.
        let mut out = Vec::new();
        write_csv(&mut out, &a).expect("write");
        let c = parse(std::str::from_utf8(&out).expect("utf8"), Format::Csv).expect("re-read");
        for (x, y) in c.tracks[0].samples().iter().zip(&a) {
            assert_eq!(x.t, y.t);
            assert!(x.pose.dist_up_to_sign(&y.pose) < 1e-15);
        }
    }

    #[test]
    fn bad_rows_are_errors_with_line_numbers() {
        // Mostly out of order: refused, naming the first row that went back.
        let e = parse(
            "1 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n0.4 0 0 0 0 0 0 1\n",
            Format::Tum,
        )
        .unwrap_err();
        assert!(
            matches!(e, IoError::NonIncreasingTime { line: 2, .. }),
            "{e}"
        );
        let e = parse(
            "1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n",
            Format::Tum,
        )
        .unwrap_err();
        assert!(
            matches!(e, IoError::NonIncreasingTime { line: 2, .. }),
            "{e}"
        );
        let e = parse("1 0 0 0 0 0 0 1.01\n", Format::Tum).unwrap_err();
        assert!(matches!(e, IoError::NonUnit { line: 1, .. }), "{e}");
        let e = parse("1 0 0 zero 0 0 0 1\n", Format::Tum).unwrap_err();
        assert!(matches!(e, IoError::Line { line: 1, .. }), "{e}");
        let e = parse("t,x,y\n1,2,3\n", Format::Csv).unwrap_err();
        assert!(matches!(e, IoError::Header(_)), "{e}");
        assert!(matches!(
            parse("# only\n", Format::Tum),
            Err(IoError::Empty)
        ));
        assert!("xyz".parse::<Format>().is_err());
        // Within tolerance: renormalised and counted, not rejected.
        let rec = parse("1 0 0 0 0 0 0 1.0005\n", Format::Tum).expect("ok");
        assert_eq!(rec.renormalised, 1);
        // NaN pose is a gap, NaN time an error.
        let rec = parse("1 nan 0 0 0 0 0 1\n2 0 0 0 0 0 0 1\n", Format::Tum).expect("ok");
        assert_eq!(rec.gaps(), 1);
        assert!(parse("nan 0 0 0 0 0 0 1\n", Format::Tum).is_err());
    }

    #[test]
    fn a_duplicated_timestamp_is_dropped_and_counted() {
        // TUM RGB-D fr2_desk's ground truth: two different poses at 1311868229.5760.
        let text = "1311868229.5660 0.1 0 0 0 0 0 1\n\
                    1311868229.5760 0.2 0 0 0 0 0 1\n\
                    1311868229.5760 0.3 0 0 0 0 0 1\n\
                    1311868229.5860 0.4 0 0 0 0 0 1\n\
                    1311868229.5700 0.5 0 0 0 0 0 1\n\
                    1311868229.5960 0.6 0 0 0 0 0 1\n";
        let rec = parse(text, Format::Tum).expect("parse");
        assert_eq!((rec.dropped, rec.dropped_lines.clone()), (2, vec![3, 5]));
        let s = rec.tracks[0].contiguous().expect("contiguous");
        let x: Vec<f64> = s.iter().map(|s| s.pose.translation().x).collect();
        // The first pose at a time is kept.
        assert_eq!(x.len(), 4);
        for (got, want) in x.iter().zip([0.1, 0.2, 0.4, 0.6]) {
            assert!((got - want).abs() < 1e-12, "{x:?}");
        }
        assert!(s.windows(2).all(|w| w[1].t > w[0].t));
    }

    #[test]
    fn exports_with_headers_crlf_extra_columns_and_nanoseconds_are_read() {
        // TUM: a header of words, comments in the middle, CRLF, trailing blanks, a ninth
        // column, nanosecond stamps.
        let tum = "timestamp tx ty tz qx qy qz qw\r\n\
                   1700000000000000000 1 2 3 0 0 0 1 0.5 \t\r\n\
                   # a comment in the middle\r\n\
                   \r\n\
                   1700000000010000000 1 2 3 0 0 0 1 0.5  \r\n\
                   timestamp tx ty tz qx qy qz qw\r\n\
                   1700000000020000000 1 2 3 0 0 0 1 0.5\r\n";
        let rec = parse(tum, Format::Tum).expect("tum");
        assert!(rec.nanoseconds);
        let s = rec.tracks[0].samples();
        assert_eq!(s.len(), 3);
        assert!((s[0].t - 1.7e9).abs() < 1e-6, "{}", s[0].t);
        assert!((s[2].t - s[0].t - 0.02).abs() < 1e-6, "{}", s[2].t - s[0].t);
        assert_eq!(rec.dropped, 0);
        // Seconds stay seconds (the RGB-D files are in seconds).
        let rec = parse("1311868229.5660 0 0 0 0 0 0 1\n", Format::Tum).expect("s");
        assert!(!rec.nanoseconds);
        assert_eq!(rec.tracks[0].frames[0].t, 1311868229.566);
        // CSV: extra columns, a repeated header, comments, CRLF, spaces.
        let csv = "# exported\r\nt,x,y,z,qw,qx,qy,qz,marker\r\n\
                   0.0, 1,2,3, 1,0,0,0, 7 \r\n\
                   # again\r\nt,x,y,z,qw,qx,qy,qz,marker\r\n\
                   0.01,1,2,3,1,0,0,0,7\r\n\
                   0.01,1,2,4,1,0,0,0,7\r\n\
                   0.02,1,2,3,1,0,0,0,7\r\n";
        let rec = parse(csv, Format::Csv).expect("csv");
        assert_eq!(rec.tracks[0].samples().len(), 3);
        assert_eq!((rec.dropped, rec.dropped_lines.clone()), (1, vec![7]));
        // QTM: a duplicated frame time and a trailing comment.
        let qtm = "BODY_NAMES\tb\nFrame\tTime\tb X\tY\tZ\tRoll\tPitch\tYaw\tResidual\n\
                   1\t0.00\t0\t0\t0\t0\t0\t0\t0\n\
                   2\t0.00\t1\t0\t0\t0\t0\t0\t0\n\
                   3\t0.01\t2\t0\t0\t0\t0\t0\t0\n\
                   # end\n";
        let rec = parse(qtm, Format::Qtm).expect("qtm");
        assert_eq!(rec.frames(), 2);
        assert_eq!(rec.dropped_lines, vec![4]);
    }

    #[test]
    fn malformed_files_are_errors_not_panics() {
        let cases: &[(&str, Format)] = &[
            ("", Format::Tum),
            ("1 2 3\n", Format::Tum),
            ("1 0 0 0 0 0 0 inf\n", Format::Tum),
            ("1e400 0 0 0 0 0 0 1\n", Format::Tum),
            ("1 0 0 0 0 0 0 1e308\n", Format::Tum),
            ("\u{0}\u{1}\u{2}", Format::Tum),
            ("t,x,y,z,qw,qx,qy,qz\n1,2\n", Format::Csv),
            ("t,x,y\n", Format::Csv),
            ("t,x,y,z,qw,qx,qy,qz\n", Format::Csv),
            ("NO_OF_FRAMES\t1\n", Format::Qtm),
            ("Frame\tTime\n1\t0\n", Format::Qtm),
            ("BODY_NAMES\tb\nFrame\tTime\tb X\n1\tx\n", Format::Qtm),
            ("FREQUENCY\tfast\nFrame\tTime\tb X\n", Format::Qtm),
        ];
        for (text, format) in cases {
            assert!(parse(text, *format).is_err(), "{text:?} as {format}");
        }
        // A long line of one number is one bad row, not a long parse.
        let long = format!("{}\n", "9".repeat(100_000));
        assert!(parse(&long, Format::Tum).is_err());
    }

    #[test]
    fn real_tum_recording_reads_at_100_hz() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/freiburg1_xyz-groundtruth.txt"
        );
        let Ok(text) = std::fs::read_to_string(path) else {
            panic!("missing test data {path}");
        };
        assert_eq!(sniff(&text), Some(Format::Tum));
        let rec = parse(&text, Format::Tum).expect("parse");
        assert_eq!(rec.frames(), 3000);
        let rate = rec.rate_hz().expect("rate");
        assert!((rate - 100.0).abs() < 2.0, "{rate}");
        assert!((rec.duration_s() - 30.0).abs() < 1.0);
        let first = rec.tracks[0].frames[0].pose.expect("pose");
        assert!((first.translation() - Vector3::new(1.3563, 0.6305, 1.6380)).norm() < 1e-12);
    }

    #[test]
    fn sniffing() {
        assert_eq!(sniff(QTM), Some(Format::Qtm));
        assert_eq!(sniff("t,x,y,z,qw,qx,qy,qz\n"), Some(Format::Csv));
        assert_eq!(sniff("hello"), None);
    }
}
