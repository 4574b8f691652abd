//! The ROS 2 messages dqdmp publishes and their CDR encoding.
//!
//! rmw_zenoh carries plain CDR (XCDR1, as Fast CDR writes it): a 4-byte encapsulation header
//! `00 01 00 00` (CDR, little-endian), then the fields in IDL order, each primitive aligned to
//! its own size counted from the end of the header. Strings are a `u32` length that includes the
//! terminating NUL, the bytes and the NUL; sequences a `u32` count then the items.

/// The encapsulation header of little-endian plain CDR.
pub const ENCAPSULATION_CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Appends CDR-encoded primitives to a buffer, aligning them after the encapsulation header.
#[derive(Debug)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    /// A buffer holding the little-endian encapsulation header.
    pub fn new() -> Self {
        let mut buf = Vec::with_capacity(256);
        buf.extend_from_slice(&ENCAPSULATION_CDR_LE);
        Self { buf }
    }

    fn align(&mut self, n: usize) {
        // Alignment is relative to the first byte after the header.
        let offset = self.buf.len() - ENCAPSULATION_CDR_LE.len();
        let pad = (n - offset % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// A `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A sequence length. ROS sequences and strings are far below `u32::MAX` items; a longer
    /// one would be a bug upstream, so it saturates rather than wrapping.
    fn len(&mut self, n: usize) {
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    /// A `string`: length with the NUL, bytes, NUL.
    pub fn string(&mut self, s: &str) {
        self.len(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// A `string[]`.
    pub fn strings(&mut self, v: &[String]) {
        self.len(v.len());
        for s in v {
            self.string(s);
        }
    }

    /// A `float64[]`.
    pub fn f64s(&mut self, v: &[f64]) {
        self.len(v.len());
        for &x in v {
            self.f64(x);
        }
    }

    /// The encoded message.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// A ROS 2 message type that dqdmp publishes.
pub trait RosMessage {
    /// The ROS name, e.g. `geometry_msgs/msg/PoseStamped`.
    const TYPE_NAME: &'static str;
    /// Writes the fields after the header.
    fn write(&self, w: &mut CdrWriter);
    /// The full payload: encapsulation header and fields.
    fn to_cdr(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.write(&mut w);
        w.finish()
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Time {
    /// Seconds since the UNIX epoch.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// From UNIX nanoseconds; beyond 2038 the seconds saturate (`int32` is ROS's choice).
    pub fn from_unix_ns(ns: u64) -> Self {
        Self {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: u32::try_from(ns % 1_000_000_000).unwrap_or(0),
        }
    }

    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Header {
    /// Time of the data.
    pub stamp: Time,
    /// Frame the data is expressed in.
    pub frame_id: String,
}

impl Header {
    fn write(&self, w: &mut CdrWriter) {
        self.stamp.write(w);
        w.string(&self.frame_id);
    }
}

/// `geometry_msgs/msg/Pose`: position (m) and orientation quaternion `(x, y, z, w)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// `geometry_msgs/msg/Point` `x y z`.
    pub position: [f64; 3],
    /// `geometry_msgs/msg/Quaternion` `x y z w` (ROS order: w last).
    pub orientation: [f64; 4],
}

impl Default for Pose {
    fn default() -> Self {
        Self {
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        }
    }
}

impl Pose {
    /// From a unit dual quaternion (dqdmp's `[w x y z]` rotation, translation in metres).
    pub fn from_udq(q: &dqdmp_dq::Udq) -> Self {
        let t = q.translation();
        let r = q.real();
        Self {
            position: [t.x, t.y, t.z],
            orientation: [r.i, r.j, r.k, r.w],
        }
    }
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PoseStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}

impl RosMessage for PoseStamped {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/PoseStamped";
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        for &x in &self.pose.position {
            w.f64(x);
        }
        for &x in &self.pose.orientation {
            w.f64(x);
        }
    }
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointState {
    /// Stamp and frame (empty for joint states).
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions, rad.
    pub position: Vec<f64>,
    /// Velocities, rad/s.
    pub velocity: Vec<f64>,
    /// Efforts, N m (empty: not measured).
    pub effort: Vec<f64>,
}

impl RosMessage for JointState {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/JointState";
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.strings(&self.name);
        w.f64s(&self.position);
        w.f64s(&self.velocity);
        w.f64s(&self.effort);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn pose_stamped_bytes_by_hand() {
        let m = PoseStamped {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "ab".into(),
            },
            pose: Pose {
                position: [1.0, 2.0, 3.0],
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
        };
        let b = m.to_cdr();
        let mut want = vec![
            0, 1, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 3, 0, 0, 0, b'a', b'b', 0,
        ];
        // offset 15 after the header: 1 byte of padding to 16 for the first double
        want.push(0);
        for x in [1.0f64, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0] {
            want.extend_from_slice(&x.to_le_bytes());
        }
        assert_eq!(b, want);
        assert_eq!(b.len(), 4 + 16 + 56);
    }

    #[test]
    fn frame_id_length_moves_the_padding() {
        // The doubles start at the next multiple of 8 after the string, whatever its length.
        for n in 0..12 {
            let m = PoseStamped {
                header: Header {
                    stamp: Time::default(),
                    frame_id: "x".repeat(n),
                },
                pose: Pose::default(),
            };
            let body = m.to_cdr().len() - 4;
            let string_end = 8 + 4 + n + 1;
            assert_eq!(body, string_end.div_ceil(8) * 8 + 56, "frame length {n}");
        }
    }

    #[test]
    fn joint_state_layout() {
        let m = JointState {
            header: Header {
                stamp: Time { sec: 7, nanosec: 8 },
                frame_id: String::new(),
            },
            name: vec!["j1".into(), "j22".into()],
            position: vec![0.5, -0.5],
            velocity: vec![1.5, 2.5],
            effort: vec![],
        };
        let b = m.to_cdr();
        let mut want = vec![0, 1, 0, 0];
        want.extend_from_slice(&[7, 0, 0, 0, 8, 0, 0, 0]);
        want.extend_from_slice(&[1, 0, 0, 0, 0]); // "" = length 1, NUL
        want.extend_from_slice(&[0, 0, 0]); // to 16
        want.extend_from_slice(&[2, 0, 0, 0]);
        want.extend_from_slice(&[3, 0, 0, 0, b'j', b'1', 0]);
        want.push(0); // to 28
        want.extend_from_slice(&[4, 0, 0, 0, b'j', b'2', b'2', 0]);
        want.extend_from_slice(&[2, 0, 0, 0]); // offset 36..40
        for x in [0.5f64, -0.5] {
            want.extend_from_slice(&x.to_le_bytes()); // 40 is 8-aligned
        }
        want.extend_from_slice(&[2, 0, 0, 0]);
        want.extend_from_slice(&[0, 0, 0, 0]); // 60 -> 64
        for x in [1.5f64, 2.5] {
            want.extend_from_slice(&x.to_le_bytes());
        }
        want.extend_from_slice(&[0, 0, 0, 0]);
        assert_eq!(b, want);
    }

    #[test]
    fn time_from_unix_ns() {
        assert_eq!(
            Time::from_unix_ns(1_700_000_000_123_456_789),
            Time {
                sec: 1_700_000_000,
                nanosec: 123_456_789
            }
        );
        assert_eq!(Time::from_unix_ns(u64::MAX).sec, i32::MAX);
    }

    #[test]
    fn pose_from_udq() {
        let (h, s) = (0.5f64.cos(), 0.5f64.sin());
        let q = dqdmp_dq::Udq::try_from_pose([h, 0.0, 0.0, s], [0.1, -0.2, 0.3], 1e-9).unwrap();
        let p = Pose::from_udq(&q);
        for (a, b) in p.position.iter().zip([0.1, -0.2, 0.3]) {
            assert!((a - b).abs() < 1e-12);
        }
        assert_eq!(p.orientation[..2], [0.0, 0.0]);
        assert!((p.orientation[2] - s).abs() < 1e-12);
        assert!((p.orientation[3] - h).abs() < 1e-12);
    }
}
