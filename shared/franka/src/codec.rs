//! Every byte layout of the protocol. The parts all versions share (the command header and
//! the `Connect` exchange, which has to work before the versions are known) are free
//! functions; everything a server version may change (the state and command datagrams, the
//! request payloads, the command numbering) is behind [`Codec`], one implementation per
//! version. Adding an older server version is adding a `Codec`, not touching the client.
//!
//! The robot's structures are packed (`#pragma pack(1)`) and little-endian.

use crate::error::FciError;
use crate::types::{
    CommandKind, ControllerMode, Errors, MotionGeneratorMode, MoveController, MoveGenerator,
    Request, Response, RobotCommand, RobotMode, RobotState, Status,
};

/// Size of the command header: command, command id, total message size (all `u32`).
pub const HEADER_LEN: usize = 12;

/// The largest message this client accepts on the command port: a URDF is tens of kB, so a
/// larger size is a broken or hostile peer, never a reason to allocate.
pub const MAX_MESSAGE_LEN: usize = 4 << 20;

/// The server versions this client speaks, newest first.
pub const SUPPORTED_VERSIONS: &[u16] = &[10];

/// The wire number of `Connect`, the same in every version.
const CONNECT: u32 = 0;

/// A command header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Header {
    /// The request's wire number.
    pub command: u32,
    /// The request's id; its replies carry it back.
    pub command_id: u32,
    /// Size of the whole message, header included.
    pub size: u32,
}

impl Header {
    /// Reads a header; checks the size against [`HEADER_LEN`] and [`MAX_MESSAGE_LEN`].
    pub fn decode(b: &[u8; HEADER_LEN]) -> Result<Self, FciError> {
        let word = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let h = Self {
            command: word(0),
            command_id: word(4),
            size: word(8),
        };
        let size = usize::try_from(h.size).unwrap_or(usize::MAX);
        if !(HEADER_LEN..=MAX_MESSAGE_LEN).contains(&size) {
            return Err(FciError::Protocol(format!(
                "message size {} outside [{HEADER_LEN}, {MAX_MESSAGE_LEN}]",
                h.size
            )));
        }
        Ok(h)
    }

    fn encode_into(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.command.to_le_bytes());
        out.extend_from_slice(&self.command_id.to_le_bytes());
        out.extend_from_slice(&self.size.to_le_bytes());
    }
}

fn message(command: u32, command_id: u32, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_LEN + payload.len());
    // Request payloads are fixed and small, far below u32::MAX.
    let size = u32::try_from(HEADER_LEN + payload.len()).unwrap_or(u32::MAX);
    Header {
        command,
        command_id,
        size,
    }
    .encode_into(&mut out);
    out.extend_from_slice(payload);
    out
}

/// The `Connect` request: the version the client speaks and the UDP port it receives states on.
pub fn encode_connect(command_id: u32, version: u16, udp_port: u16) -> Vec<u8> {
    let mut p = Vec::with_capacity(4);
    p.extend_from_slice(&version.to_le_bytes());
    p.extend_from_slice(&udp_port.to_le_bytes());
    message(CONNECT, command_id, &p)
}

/// The `Connect` reply: whether the robot accepts, and the version it speaks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConnectReply {
    /// The reply's status.
    pub status: Status,
    /// The robot's server version.
    pub version: u16,
}

/// Reads a `Connect` reply (header included).
pub fn decode_connect_reply(msg: &[u8]) -> Result<(Header, ConnectReply), FciError> {
    let (h, body) = split(msg)?;
    if h.command != CONNECT {
        return Err(FciError::Protocol(format!(
            "expected a Connect reply, got command {}",
            h.command
        )));
    }
    let [code, v0, v1, ..] = *body else {
        return Err(FciError::Protocol(format!(
            "Connect reply of {} bytes, expected 3",
            body.len()
        )));
    };
    Ok((
        h,
        ConnectReply {
            status: Status {
                command: CommandKind::Connect,
                code,
            },
            version: u16::from_le_bytes([v0, v1]),
        },
    ))
}

fn split(msg: &[u8]) -> Result<(Header, &[u8]), FciError> {
    let head: &[u8; HEADER_LEN] = msg
        .get(..HEADER_LEN)
        .and_then(|h| h.try_into().ok())
        .ok_or_else(|| FciError::Protocol(format!("message of {} bytes", msg.len())))?;
    let h = Header::decode(head)?;
    if usize::try_from(h.size).ok() != Some(msg.len()) {
        return Err(FciError::Protocol(format!(
            "header says {} bytes, message has {}",
            h.size,
            msg.len()
        )));
    }
    Ok((h, &msg[HEADER_LEN..]))
}

/// The layouts of one server version.
pub trait Codec: Send + Sync + std::fmt::Debug {
    /// The server version.
    fn version(&self) -> u16;
    /// Size of a state datagram.
    fn state_len(&self) -> usize;
    /// Size of a command datagram.
    fn command_len(&self) -> usize;
    /// Reads a state datagram (exactly [`Codec::state_len`] bytes).
    fn decode_state(&self, b: &[u8]) -> Result<RobotState, FciError>;
    /// Writes a command datagram into `out` (cleared first).
    fn encode_command(&self, c: &RobotCommand, out: &mut Vec<u8>);
    /// A whole request message.
    fn encode_request(&self, command_id: u32, r: &Request) -> Vec<u8>;
    /// Reads a whole reply message (header included), `Connect` excepted.
    fn decode_response(&self, msg: &[u8]) -> Result<Response, FciError>;
}

/// The codec of a server version, if this client speaks it.
pub fn codec(version: u16) -> Option<&'static dyn Codec> {
    match version {
        10 => Some(&V10),
        _ => None,
    }
}

/// Bounds-checked little-endian reads; a short buffer is a protocol error, never a panic.
struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn new(b: &'a [u8]) -> Self {
        Self { b, at: 0 }
    }

    fn take<const N: usize>(&mut self) -> Result<[u8; N], FciError> {
        let s = self
            .b
            .get(self.at..self.at + N)
            .and_then(|s| <[u8; N]>::try_from(s).ok())
            .ok_or_else(|| FciError::Protocol(format!("datagram ends at byte {}", self.b.len())))?;
        self.at += N;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, FciError> {
        Ok(self.take::<1>()?[0])
    }

    fn u64(&mut self) -> Result<u64, FciError> {
        Ok(u64::from_le_bytes(self.take()?))
    }

    fn f32(&mut self) -> Result<f64, FciError> {
        Ok(f64::from(f32::from_le_bytes(self.take()?)))
    }

    fn f32s<const N: usize>(&mut self) -> Result<[f64; N], FciError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f32()?;
        }
        Ok(out)
    }

    fn skip_f32(&mut self, n: usize) -> Result<(), FciError> {
        for _ in 0..n {
            self.take::<4>()?;
        }
        Ok(())
    }

    fn flags(&mut self, n: usize) -> Result<Errors, FciError> {
        let mut bits = 0u64;
        for i in 0..n {
            if self.u8()? != 0 {
                bits |= 1 << i;
            }
        }
        Ok(Errors(bits))
    }
}

fn put_f64s(out: &mut Vec<u8>, v: &[f64]) {
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

/// Robot server version 10 (libfranka 0.18 and later, FR3 system 5.9 and later): states in
/// single precision, accelerometer blocks, 41 error flags, the asynchronous-generator fields
/// in `Move`, `GetRobotModel` with a URDF.
#[derive(Debug)]
pub struct V10;

impl V10 {
    const ERROR_FLAGS: usize = 41;
    /// message id, 320 floats, modes, two flag blocks, robot mode, success rate.
    const STATE_LEN: usize = 8 + 320 * 4 + 2 + 2 * Self::ERROR_FLAGS + 1 + 4;
    /// message id, motion (38 doubles, 2 flags), control (7 doubles, 1 flag).
    const COMMAND_LEN: usize = 8 + 38 * 8 + 2 + 7 * 8 + 1;

    fn number(kind: CommandKind) -> u32 {
        match kind {
            CommandKind::Connect => 0,
            CommandKind::Move => 1,
            CommandKind::StopMove => 2,
            CommandKind::SetCollisionBehavior => 3,
            CommandKind::SetJointImpedance => 4,
            CommandKind::SetCartesianImpedance => 5,
            CommandKind::SetLoad => 9,
            CommandKind::AutomaticErrorRecovery => 10,
            CommandKind::GetRobotModel => 11,
            CommandKind::Other(n) => n,
        }
    }

    fn kind(number: u32) -> CommandKind {
        match number {
            0 => CommandKind::Connect,
            1 => CommandKind::Move,
            2 => CommandKind::StopMove,
            3 => CommandKind::SetCollisionBehavior,
            4 => CommandKind::SetJointImpedance,
            5 => CommandKind::SetCartesianImpedance,
            9 => CommandKind::SetLoad,
            10 => CommandKind::AutomaticErrorRecovery,
            11 => CommandKind::GetRobotModel,
            n => CommandKind::Other(n),
        }
    }
}

fn robot_mode(v: u8) -> RobotMode {
    match v {
        0 => RobotMode::Other,
        1 => RobotMode::Idle,
        2 => RobotMode::Move,
        3 => RobotMode::Guiding,
        4 => RobotMode::Reflex,
        5 => RobotMode::UserStopped,
        6 => RobotMode::AutomaticErrorRecovery,
        n => RobotMode::Unknown(n),
    }
}

fn generator_mode(v: u8) -> MotionGeneratorMode {
    match v {
        0 => MotionGeneratorMode::Idle,
        1 => MotionGeneratorMode::JointPosition,
        2 => MotionGeneratorMode::JointVelocity,
        3 => MotionGeneratorMode::CartesianPosition,
        4 => MotionGeneratorMode::CartesianVelocity,
        5 => MotionGeneratorMode::None,
        n => MotionGeneratorMode::Unknown(n),
    }
}

fn controller_mode(v: u8) -> ControllerMode {
    match v {
        0 => ControllerMode::JointImpedance,
        1 => ControllerMode::CartesianImpedance,
        2 => ControllerMode::ExternalController,
        3 => ControllerMode::Other,
        n => ControllerMode::Unknown(n),
    }
}

impl Codec for V10 {
    fn version(&self) -> u16 {
        10
    }

    fn state_len(&self) -> usize {
        Self::STATE_LEN
    }

    fn command_len(&self) -> usize {
        Self::COMMAND_LEN
    }

    fn decode_state(&self, b: &[u8]) -> Result<RobotState, FciError> {
        if b.len() != Self::STATE_LEN {
            return Err(FciError::Protocol(format!(
                "state datagram of {} bytes, version 10 has {}",
                b.len(),
                Self::STATE_LEN
            )));
        }
        let mut r = Reader::new(b);
        let message_id = r.u64()?;
        let o_t_ee = r.f32s()?;
        let o_t_ee_d = r.f32s()?;
        let f_t_ee = r.f32s()?;
        let ee_t_k = r.f32s()?;
        // F_T_NE, NE_T_EE, m_ee, I_ee, F_x_Cee, m_load, I_load, F_x_Cload.
        r.skip_f32(16 + 16 + 1 + 9 + 3 + 1 + 9 + 3)?;
        let elbow = r.f32s()?;
        r.skip_f32(2)?; // elbow_d
        let tau_j = r.f32s()?;
        r.skip_f32(7 + 7)?; // tau_J_d, dtau_J
        let q = r.f32s()?;
        let q_d = r.f32s()?;
        let dq = r.f32s()?;
        let dq_d = r.f32s()?;
        // ddq_d, joint_contact, cartesian_contact, joint_collision, cartesian_collision.
        r.skip_f32(7 + 7 + 6 + 7 + 6)?;
        let tau_ext_hat_filtered = r.f32s()?;
        // O_F_ext_hat_K, K_F_ext_hat_K, O_dP_EE_d, O_ddP_O, elbow_c, delbow_c, ddelbow_c.
        r.skip_f32(6 + 6 + 6 + 3 + 2 + 2 + 2)?;
        let o_t_ee_c = r.f32s()?;
        let o_dp_ee_c = r.f32s()?;
        // O_ddP_EE_c, theta, dtheta, accelerometer_top, accelerometer_bottom.
        r.skip_f32(6 + 7 + 7 + 18 + 18)?;
        let motion_generator_mode = generator_mode(r.u8()?);
        let controller_mode = controller_mode(r.u8()?);
        let errors = r.flags(Self::ERROR_FLAGS)?;
        let reflex_reason = r.flags(Self::ERROR_FLAGS)?;
        let robot_mode = robot_mode(r.u8()?);
        let control_command_success_rate = r.f32()?;
        Ok(RobotState {
            message_id,
            o_t_ee,
            o_t_ee_d,
            o_t_ee_c,
            f_t_ee,
            ee_t_k,
            elbow,
            q,
            q_d,
            dq,
            dq_d,
            tau_j,
            tau_ext_hat_filtered,
            o_dp_ee_c,
            motion_generator_mode,
            controller_mode,
            errors,
            reflex_reason,
            robot_mode,
            control_command_success_rate,
        })
    }

    fn encode_command(&self, c: &RobotCommand, out: &mut Vec<u8>) {
        out.clear();
        out.extend_from_slice(&c.message_id.to_le_bytes());
        let m = &c.motion;
        put_f64s(out, &m.q_c);
        put_f64s(out, &m.dq_c);
        put_f64s(out, &m.o_t_ee_c);
        put_f64s(out, &m.o_dp_ee_c);
        put_f64s(out, &m.elbow_c);
        out.push(u8::from(m.valid_elbow));
        out.push(u8::from(m.motion_generation_finished));
        put_f64s(out, &c.control.tau_j_d);
        out.push(u8::from(c.control.torque_command_finished));
    }

    fn encode_request(&self, command_id: u32, r: &Request) -> Vec<u8> {
        let mut p = Vec::new();
        match r {
            Request::Move(m) => {
                let controller: u32 = match m.controller {
                    MoveController::JointImpedance => 0,
                    MoveController::CartesianImpedance => 1,
                    MoveController::ExternalController => 2,
                };
                let generator: u32 = match m.generator {
                    MoveGenerator::JointPosition => 0,
                    MoveGenerator::JointVelocity => 1,
                    MoveGenerator::CartesianPosition => 2,
                    MoveGenerator::CartesianVelocity => 3,
                    MoveGenerator::None => 4,
                };
                p.extend_from_slice(&controller.to_le_bytes());
                p.extend_from_slice(&generator.to_le_bytes());
                for d in [m.path_deviation, m.goal_deviation] {
                    put_f64s(&mut p, &[d.translation, d.rotation, d.elbow]);
                }
                // The synchronous generator: no asynchronous flag, no velocity bounds.
                p.push(0);
                put_f64s(&mut p, &[0.0; 7]);
            }
            Request::SetCollisionBehavior(c) => {
                put_f64s(&mut p, &c.lower_torque_acceleration);
                put_f64s(&mut p, &c.upper_torque_acceleration);
                put_f64s(&mut p, &c.lower_torque_nominal);
                put_f64s(&mut p, &c.upper_torque_nominal);
                put_f64s(&mut p, &c.lower_force_acceleration);
                put_f64s(&mut p, &c.upper_force_acceleration);
                put_f64s(&mut p, &c.lower_force_nominal);
                put_f64s(&mut p, &c.upper_force_nominal);
            }
            Request::SetJointImpedance(k) => put_f64s(&mut p, k),
            Request::SetCartesianImpedance(k) => put_f64s(&mut p, k),
            Request::SetLoad(l) => {
                put_f64s(&mut p, &[l.mass]);
                put_f64s(&mut p, &l.center_of_mass);
                put_f64s(&mut p, &l.inertia);
            }
            Request::StopMove | Request::AutomaticErrorRecovery | Request::GetRobotModel => {}
        }
        message(Self::number(r.kind()), command_id, &p)
    }

    fn decode_response(&self, msg: &[u8]) -> Result<Response, FciError> {
        let (h, body) = split(msg)?;
        let command = Self::kind(h.command);
        let Some((&code, rest)) = body.split_first() else {
            return Err(FciError::Protocol(format!(
                "{} reply without a status",
                command.name()
            )));
        };
        // Only GetRobotModel carries data after its status; anything else there is ignored
        // as the robot's own padding, not read.
        let data = if command == CommandKind::GetRobotModel {
            rest.to_vec()
        } else {
            Vec::new()
        };
        Ok(Response {
            command_id: h.command_id,
            status: Status { command, code },
            data,
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::types::{Deviation, MoveRequest};

    /// A state datagram laid out field by field as the version 10 structure declares it, with
    /// each float holding its own index, so a field read from the wrong offset shows.
    fn v10_state(id: u64, q: [f32; 7], mode: u8, errors: &[usize], reflex: &[usize]) -> Vec<u8> {
        let mut b = id.to_le_bytes().to_vec();
        let mut floats: Vec<f32> = (0..320).map(|i| i as f32).collect();
        // q follows 6 frames (96), the inertial block (26), elbow (4) and three torques (21).
        floats[147..154].copy_from_slice(&q);
        for f in floats {
            b.extend_from_slice(&f.to_le_bytes());
        }
        b.push(3); // cartesian position generator
        b.push(0); // joint impedance
        for set in [errors, reflex] {
            for i in 0..41 {
                b.push(u8::from(set.contains(&i)));
            }
        }
        b.push(mode);
        b.extend_from_slice(&0.95_f32.to_le_bytes());
        b
    }

    #[test]
    fn v10_sizes_match_the_structures() {
        // 1377 and 371 bytes: sizeof(RobotState) and sizeof(RobotCommand) of version 10.
        assert_eq!(V10.state_len(), 1377);
        assert_eq!(V10.command_len(), 371);
        let mut out = Vec::new();
        V10.encode_command(&RobotCommand::default(), &mut out);
        assert_eq!(out.len(), 371);
    }

    #[test]
    fn v10_state_fields_come_from_their_offsets() {
        let q = [0.1, -0.7, 0.2, -2.3, 0.05, 1.6, 0.8];
        let b = v10_state(4242, q, 2, &[25], &[18, 29]);
        let s = V10.decode_state(&b).unwrap();
        assert_eq!(s.message_id, 4242);
        assert_eq!(s.q, q.map(f64::from));
        // O_T_EE is floats 0..16, O_T_EE_d 16..32, F_T_EE 32..48, EE_T_K 48..64.
        assert_eq!(s.o_t_ee[0], 0.0);
        assert_eq!(s.o_t_ee[15], 15.0);
        assert_eq!(s.o_t_ee_d[0], 16.0);
        assert_eq!(s.f_t_ee[0], 32.0);
        assert_eq!(s.ee_t_k[0], 48.0);
        // elbow after the 64 + 32 frames and 26 inertial floats.
        assert_eq!(s.elbow, [122.0, 123.0]);
        assert_eq!(s.tau_j[0], 126.0);
        assert_eq!(s.q_d[0], 154.0);
        assert_eq!(s.dq[0], 161.0);
        assert_eq!(s.dq_d[0], 168.0);
        assert_eq!(s.tau_ext_hat_filtered[0], 208.0);
        assert_eq!(s.o_t_ee_c[0], 242.0);
        assert_eq!(s.o_dp_ee_c[0], 258.0);
        assert_eq!(
            s.motion_generator_mode,
            MotionGeneratorMode::CartesianPosition
        );
        assert_eq!(s.controller_mode, ControllerMode::JointImpedance);
        assert_eq!(s.robot_mode, RobotMode::Move);
        assert_eq!(
            s.errors.names().collect::<Vec<_>>(),
            ["communication_constraints_violation"]
        );
        assert_eq!(
            s.reflex_reason.names().collect::<Vec<_>>(),
            [
                "cartesian_motion_generator_velocity_limits_violation",
                "cartesian_motion_generator_joint_velocity_discontinuity"
            ]
        );
        assert!((s.control_command_success_rate - 0.95).abs() < 1e-7);
    }

    #[test]
    fn short_long_or_garbage_datagrams_are_errors_not_panics() {
        let b = v10_state(1, [0.0; 7], 1, &[], &[]);
        for n in [0, 1, 8, 100, 1376] {
            assert!(V10.decode_state(&b[..n]).is_err());
        }
        let mut long = b.clone();
        long.push(0);
        assert!(V10.decode_state(&long).is_err());
        let mut odd = b;
        let n = odd.len();
        odd[n - 5] = 200; // unknown robot mode
        assert_eq!(
            V10.decode_state(&odd).unwrap().robot_mode,
            RobotMode::Unknown(200)
        );
    }

    #[test]
    fn command_datagram_layout() {
        let mut c = RobotCommand {
            message_id: 7,
            ..RobotCommand::default()
        };
        c.motion.q_c[0] = 1.5;
        c.motion.o_t_ee_c[15] = 1.0;
        c.motion.motion_generation_finished = true;
        c.control.tau_j_d[6] = -2.0;
        let mut out = Vec::new();
        V10.encode_command(&c, &mut out);
        let f = |at: usize| f64::from_le_bytes(out[at..at + 8].try_into().unwrap());
        assert_eq!(u64::from_le_bytes(out[..8].try_into().unwrap()), 7);
        assert_eq!(f(8), 1.5);
        // O_T_EE_c starts after q_c and dq_c: 8 + 14 * 8.
        assert_eq!(f(8 + 14 * 8 + 15 * 8), 1.0);
        assert_eq!(out[8 + 38 * 8], 0); // valid_elbow
        assert_eq!(out[8 + 38 * 8 + 1], 1); // motion_generation_finished
        assert_eq!(f(8 + 38 * 8 + 2 + 6 * 8), -2.0);
        assert_eq!(out[370], 0);
    }

    #[test]
    fn requests_carry_their_number_id_and_size() {
        let m = V10.encode_request(
            5,
            &Request::Move(MoveRequest::new(MoveGenerator::CartesianPosition)),
        );
        let h = Header::decode(m[..12].try_into().unwrap()).unwrap();
        assert_eq!((h.command, h.command_id, h.size), (1, 5, 12 + 113));
        assert_eq!(m.len(), 125);
        assert_eq!(u32::from_le_bytes(m[16..20].try_into().unwrap()), 2);
        assert_eq!(
            f64::from_le_bytes(m[20..28].try_into().unwrap()),
            Deviation::DEFAULT.translation
        );
        let s = V10.encode_request(6, &Request::StopMove);
        assert_eq!(s.len(), 12);
        assert_eq!(
            V10.encode_request(1, &Request::GetRobotModel)[..4],
            11u32.to_le_bytes()
        );
        assert_eq!(
            V10.encode_request(1, &Request::AutomaticErrorRecovery)[..4],
            10u32.to_le_bytes()
        );
        let cb = crate::types::CollisionBehavior::uniform(20.0, 40.0, 20.0, 40.0);
        assert_eq!(
            V10.encode_request(1, &Request::SetCollisionBehavior(cb))
                .len(),
            12 + (4 * 7 + 4 * 6) * 8
        );
        assert_eq!(
            V10.encode_request(1, &Request::SetJointImpedance([3000.0; 7]))
                .len(),
            12 + 56
        );
        assert_eq!(
            V10.encode_request(1, &Request::SetCartesianImpedance([3000.0; 6]))
                .len(),
            12 + 48
        );
        let load = crate::types::Load {
            mass: 0.5,
            center_of_mass: [0.0; 3],
            inertia: [0.0; 9],
        };
        assert_eq!(
            V10.encode_request(1, &Request::SetLoad(load)).len(),
            12 + 13 * 8
        );
        assert_eq!(
            encode_connect(0, 10, 4000),
            [0, 0, 0, 0, 0, 0, 0, 0, 16, 0, 0, 0, 10, 0, 0xa0, 0x0f]
        );
    }

    #[test]
    fn replies_decode_with_bounds() {
        let mut model = message(11, 3, &[0]);
        model.extend_from_slice(b"<robot/>");
        let n = model.len() as u32;
        model[8..12].copy_from_slice(&n.to_le_bytes());
        let r = V10.decode_response(&model).unwrap();
        assert_eq!(r.command_id, 3);
        assert!(r.status.is_success());
        assert_eq!(r.data, b"<robot/>");
        let mv = V10.decode_response(&message(1, 4, &[8])).unwrap();
        assert_eq!(mv.status.name(), "reflex_aborted");
        assert!(V10.decode_response(&message(1, 4, &[])).is_err());
        // A header claiming more than the message, or a huge size, is refused.
        let mut lie = message(1, 4, &[0]);
        lie[8..12].copy_from_slice(&100u32.to_le_bytes());
        assert!(V10.decode_response(&lie).is_err());
        let huge = [0, 0, 0, 0, 0, 0, 0, 0, 0xff, 0xff, 0xff, 0xff];
        assert!(Header::decode(&huge).is_err());
        let (_, c) = decode_connect_reply(&message(0, 0, &[1, 10, 0])).unwrap();
        assert_eq!(
            (c.status.name(), c.version),
            ("incompatible_library_version", 10)
        );
        assert!(decode_connect_reply(&message(0, 0, &[0])).is_err());
    }
}
