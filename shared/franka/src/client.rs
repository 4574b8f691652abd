//! The connection to one robot: the command port (TCP) and the 1 kHz state/command exchange
//! (UDP), blocking, on the caller's thread.

use crate::codec::{self, Codec, HEADER_LEN, Header, SUPPORTED_VERSIONS};
use crate::error::FciError;
use crate::types::{
    CollisionBehavior, CommandKind, Load, MotionCommand, MoveRequest, Request, Response,
    RobotCommand, RobotMode, RobotState,
};
use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{IpAddr, SocketAddr, TcpStream, UdpSocket};
use std::time::{Duration, Instant};

/// The robot's command port.
pub const COMMAND_PORT: u16 = 1337;

/// How to connect.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConnectOptions {
    /// Longest wait for the TCP connection and for a reply on the command port.
    pub tcp_timeout: Duration,
    /// Longest wait for a state datagram.
    pub udp_timeout: Duration,
    /// The server version to ask for (one of [`SUPPORTED_VERSIONS`]).
    pub version: u16,
}

impl Default for ConnectOptions {
    fn default() -> Self {
        Self {
            tcp_timeout: Duration::from_secs(3),
            udp_timeout: Duration::from_secs(1),
            version: SUPPORTED_VERSIONS[0],
        }
    }
}

/// Replies kept for requests nobody has asked about yet; more than this means the caller
/// forgot some, and the oldest are dropped.
const MAX_PENDING_REPLIES: usize = 64;

/// The command port, non-blocking underneath: replies are collected whenever the caller looks,
/// so a 1 kHz loop can poll for a `Move` reply without ever waiting on TCP.
#[derive(Debug)]
struct CommandPort {
    stream: TcpStream,
    inbox: Vec<u8>,
    replies: VecDeque<Vec<u8>>,
    next_id: u32,
    timeout: Duration,
}

impl CommandPort {
    fn send(&mut self, msg: &[u8]) -> Result<(), FciError> {
        // A request is a few hundred bytes: the socket buffer takes it at once, but a
        // non-blocking socket may still report WouldBlock, so write it out in full.
        let deadline = Instant::now() + self.timeout;
        let mut rest = msg;
        while !rest.is_empty() {
            match self.stream.write(rest) {
                Ok(0) => return Err(FciError::Closed),
                Ok(n) => rest = &rest[n..],
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    if Instant::now() > deadline {
                        return Err(FciError::Timeout {
                            what: "room to send a request",
                            timeout: self.timeout,
                        });
                    }
                    std::thread::sleep(Duration::from_micros(200));
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(FciError::io("send a request")(e)),
            }
        }
        Ok(())
    }

    fn id(&mut self) -> u32 {
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1);
        id
    }

    /// Reads what has arrived, splitting it into whole messages. Never blocks.
    fn pump(&mut self) -> Result<(), FciError> {
        let mut chunk = [0u8; 16 * 1024];
        loop {
            match self.stream.read(&mut chunk) {
                Ok(0) => return Err(FciError::Closed),
                Ok(n) => {
                    self.inbox.extend_from_slice(&chunk[..n]);
                    self.split()?;
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => return Ok(()),
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(FciError::io("read a reply")(e)),
            }
        }
    }

    fn split(&mut self) -> Result<(), FciError> {
        while let Some(head) = self.inbox.get(..HEADER_LEN) {
            let head: [u8; HEADER_LEN] = head
                .try_into()
                .map_err(|_| FciError::Protocol("header".into()))?;
            // Checks the size against MAX_MESSAGE_LEN, so the inbox never holds more than one
            // partial message of bounded size plus one read.
            let h = Header::decode(&head)?;
            let size = usize::try_from(h.size).unwrap_or(usize::MAX);
            if self.inbox.len() < size {
                return Ok(());
            }
            let msg: Vec<u8> = self.inbox.drain(..size).collect();
            if self.replies.len() == MAX_PENDING_REPLIES {
                tracing::warn!("FCI: unclaimed replies piling up; dropping the oldest");
                self.replies.pop_front();
            }
            self.replies.push_back(msg);
        }
        Ok(())
    }

    fn take(&mut self, command_id: u32) -> Option<Vec<u8>> {
        let at = self.replies.iter().position(|m| {
            m.get(4..8)
                .is_some_and(|b| b == command_id.to_le_bytes().as_slice())
        })?;
        self.replies.remove(at)
    }

    /// The reply to `command_id`, waiting up to `timeout`.
    fn wait(&mut self, command_id: u32, timeout: Duration) -> Result<Vec<u8>, FciError> {
        let deadline = Instant::now() + timeout;
        loop {
            self.pump()?;
            if let Some(m) = self.take(command_id) {
                return Ok(m);
            }
            if Instant::now() > deadline {
                return Err(FciError::Timeout {
                    what: "reply on the command port",
                    timeout,
                });
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }
}

/// Performs only the `Connect` exchange, asking for `version`: the robot's server version if
/// it accepts, [`FciError::IncompatibleVersion`] naming both versions if it refuses. What a
/// diagnostic (which version does this robot speak?) needs, and nothing moves.
pub fn handshake(addr: SocketAddr, version: u16, timeout: Duration) -> Result<u16, FciError> {
    let (mut port, udp) = open(addr, timeout)?;
    let udp_port = udp
        .local_addr()
        .map_err(FciError::io("read the UDP port"))?
        .port();
    connect_exchange(&mut port, version, udp_port)
}

fn open(addr: SocketAddr, timeout: Duration) -> Result<(CommandPort, UdpSocket), FciError> {
    let stream = TcpStream::connect_timeout(&addr, timeout)
        .map_err(FciError::io("connect to the command port"))?;
    stream
        .set_nodelay(true)
        .map_err(FciError::io("configure the command port"))?;
    // The states come to the interface that reaches the robot: the command connection's own
    // local address.
    let local = stream
        .local_addr()
        .map_err(FciError::io("read the local address"))?;
    stream
        .set_nonblocking(true)
        .map_err(FciError::io("configure the command port"))?;
    let udp = UdpSocket::bind(SocketAddr::new(local.ip(), 0))
        .map_err(FciError::io("bind the state socket"))?;
    Ok((
        CommandPort {
            stream,
            inbox: Vec::new(),
            replies: VecDeque::new(),
            next_id: 0,
            timeout,
        },
        udp,
    ))
}

fn connect_exchange(port: &mut CommandPort, version: u16, udp_port: u16) -> Result<u16, FciError> {
    let id = port.id();
    port.send(&codec::encode_connect(id, version, udp_port))?;
    let timeout = port.timeout;
    let msg = port.wait(id, timeout)?;
    let (_, reply) = codec::decode_connect_reply(&msg)?;
    match reply.status.code {
        // A robot that accepts but reports another version would speak layouts the client
        // does not expect: the same refusal as the robot's own.
        0 if reply.version == version => Ok(reply.version),
        0 | 1 => Err(FciError::IncompatibleVersion {
            robot: reply.version,
            client: version,
            supported: SUPPORTED_VERSIONS,
        }),
        _ => Err(FciError::Rejected {
            command: "Connect",
            status: reply.status.name(),
        }),
    }
}

/// One robot, connected.
#[derive(Debug)]
pub struct Robot {
    port: CommandPort,
    udp: UdpSocket,
    codec: &'static dyn Codec,
    robot_ip: IpAddr,
    /// Where the robot sends its states from: commands go back there.
    robot_udp: Option<SocketAddr>,
    last_id: u64,
    udp_timeout: Duration,
    rx: Vec<u8>,
    tx: Vec<u8>,
    ignored: u64,
}

impl Robot {
    /// Connects and agrees on the protocol version. A version this client has no codec for
    /// is refused before anything is sent; a robot that refuses the version is
    /// [`FciError::IncompatibleVersion`], naming both.
    pub fn connect(addr: SocketAddr, opts: ConnectOptions) -> Result<Self, FciError> {
        if codec::codec(opts.version).is_none() {
            return Err(FciError::UnsupportedVersion {
                version: opts.version,
                supported: SUPPORTED_VERSIONS,
            });
        }
        let (mut port, udp) = open(addr, opts.tcp_timeout)?;
        let udp_port = udp
            .local_addr()
            .map_err(FciError::io("read the UDP port"))?
            .port();
        let version = connect_exchange(&mut port, opts.version, udp_port)?;
        let codec = codec::codec(version).ok_or(FciError::UnsupportedVersion {
            version,
            supported: SUPPORTED_VERSIONS,
        })?;
        udp.set_read_timeout(Some(opts.udp_timeout))
            .map_err(FciError::io("configure the state socket"))?;
        tracing::info!(%addr, version, "FCI connected");
        Ok(Self {
            port,
            udp,
            rx: vec![0; codec.state_len() + 1],
            tx: Vec::with_capacity(codec.command_len()),
            codec,
            robot_ip: addr.ip(),
            robot_udp: None,
            last_id: 0,
            udp_timeout: opts.udp_timeout,
            ignored: 0,
        })
    }

    /// The robot's server version.
    pub fn server_version(&self) -> u16 {
        self.codec.version()
    }

    /// Datagrams ignored so far: from another host, of the wrong size, or older than the
    /// last state read.
    pub fn ignored_datagrams(&self) -> u64 {
        self.ignored
    }

    fn recv_one(&mut self) -> Result<Option<RobotState>, std::io::Error> {
        let (n, from) = self.udp.recv_from(&mut self.rx)?;
        if from.ip() != self.robot_ip || n != self.codec.state_len() {
            self.ignored += 1;
            return Ok(None);
        }
        match self.codec.decode_state(&self.rx[..n]) {
            Ok(s) if s.message_id > self.last_id => {
                self.robot_udp = Some(from);
                Ok(Some(s))
            }
            _ => {
                self.ignored += 1;
                Ok(None)
            }
        }
    }

    /// The newest state newer than the last one read, waiting up to the UDP timeout for it.
    /// Older queued states are skipped, as libfranka does: a command answers the newest.
    pub fn read_state(&mut self) -> Result<RobotState, FciError> {
        let deadline = Instant::now() + self.udp_timeout;
        let mut newest = loop {
            match self.recv_one() {
                Ok(Some(s)) => break s,
                Ok(None) => {}
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    return Err(FciError::Timeout {
                        what: "state",
                        timeout: self.udp_timeout,
                    });
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(FciError::io("receive a state")(e)),
            }
            if Instant::now() > deadline {
                return Err(FciError::Timeout {
                    what: "state",
                    timeout: self.udp_timeout,
                });
            }
        };
        self.udp
            .set_nonblocking(true)
            .map_err(FciError::io("configure the state socket"))?;
        let drained = loop {
            self.last_id = newest.message_id;
            match self.recv_one() {
                Ok(Some(s)) => newest = s,
                Ok(None) => {}
                Err(e) if e.kind() == ErrorKind::WouldBlock => break Ok(()),
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => break Err(FciError::io("receive a state")(e)),
            }
        };
        self.udp
            .set_nonblocking(false)
            .map_err(FciError::io("configure the state socket"))?;
        drained?;
        self.last_id = newest.message_id;
        Ok(newest)
    }

    /// Sends one command; its `message_id` should be that of the state it answers.
    pub fn send(&mut self, cmd: &RobotCommand) -> Result<(), FciError> {
        let to = self.robot_udp.ok_or_else(|| {
            FciError::InvalidRequest("a command before the first state was read".into())
        })?;
        self.codec.encode_command(cmd, &mut self.tx);
        let n = self
            .udp
            .send_to(&self.tx, to)
            .map_err(FciError::io("send a command"))?;
        if n != self.tx.len() {
            return Err(FciError::Protocol(format!(
                "command datagram sent {n} of {} bytes",
                self.tx.len()
            )));
        }
        Ok(())
    }

    /// Sends a request; returns its id (the reply comes with [`Robot::poll_reply`] or
    /// [`Robot::wait_reply`]).
    pub fn request(&mut self, r: &Request) -> Result<u32, FciError> {
        let id = self.port.id();
        let msg = self.codec.encode_request(id, r);
        self.port.send(&msg)?;
        Ok(id)
    }

    /// The reply to request `id` if it has arrived. Never blocks.
    pub fn poll_reply(&mut self, id: u32) -> Result<Option<Response>, FciError> {
        self.port.pump()?;
        self.port
            .take(id)
            .map(|m| self.codec.decode_response(&m))
            .transpose()
    }

    /// The reply to request `id`, waiting up to `timeout`.
    pub fn wait_reply(&mut self, id: u32, timeout: Duration) -> Result<Response, FciError> {
        let m = self.port.wait(id, timeout)?;
        self.codec.decode_response(&m)
    }

    /// A request that succeeds or fails with its reply.
    fn execute(&mut self, r: &Request) -> Result<Response, FciError> {
        let id = self.request(r)?;
        let timeout = self.port.timeout;
        let reply = self.wait_reply(id, timeout)?;
        if reply.status.command != r.kind() {
            return Err(FciError::Protocol(format!(
                "{} answered with a {} reply",
                r.kind().name(),
                reply.status.command.name()
            )));
        }
        if !reply.status.is_success() {
            return Err(FciError::Rejected {
                command: r.kind().name(),
                status: reply.status.name(),
            });
        }
        Ok(reply)
    }

    /// The robot's URDF (`GetRobotModel`).
    pub fn robot_model(&mut self) -> Result<String, FciError> {
        let reply = self.execute(&Request::GetRobotModel)?;
        String::from_utf8(reply.data)
            .map_err(|e| FciError::Protocol(format!("the robot model is not UTF-8: {e}")))
    }

    /// Contact and collision thresholds.
    pub fn set_collision_behavior(&mut self, c: &CollisionBehavior) -> Result<(), FciError> {
        self.execute(&Request::SetCollisionBehavior(*c)).map(drop)
    }

    /// Joint impedance stiffness.
    pub fn set_joint_impedance(&mut self, k: [f64; 7]) -> Result<(), FciError> {
        self.execute(&Request::SetJointImpedance(k)).map(drop)
    }

    /// Cartesian impedance stiffness.
    pub fn set_cartesian_impedance(&mut self, k: [f64; 6]) -> Result<(), FciError> {
        self.execute(&Request::SetCartesianImpedance(k)).map(drop)
    }

    /// The payload.
    pub fn set_load(&mut self, l: &Load) -> Result<(), FciError> {
        self.execute(&Request::SetLoad(*l)).map(drop)
    }

    /// Clears a reflex (`AutomaticErrorRecovery`).
    pub fn automatic_error_recovery(&mut self) -> Result<(), FciError> {
        self.execute(&Request::AutomaticErrorRecovery).map(drop)
    }

    /// Stops the running motion (`StopMove`).
    pub fn stop_move(&mut self) -> Result<(), FciError> {
        self.execute(&Request::StopMove).map(drop)
    }

    /// Starts a motion: sends `Move` and reads states until the robot runs the requested
    /// generator and controller (or says it started). Returns the `Move` request's id, whose
    /// final reply ends the motion, and the first state of the motion.
    pub fn start_motion(&mut self, req: &MoveRequest) -> Result<(u32, RobotState), FciError> {
        let id = self.request(&Request::Move(*req))?;
        let mut started = false;
        loop {
            if let Some(r) = self.poll_reply(id)? {
                if r.status.is_motion_started() {
                    started = true;
                } else {
                    return Err(motion_error(&r, None));
                }
            }
            let s = self.read_state()?;
            // All three: a robot may switch its modes a tick before it reports the motion.
            if s.robot_mode == RobotMode::Move
                && s.motion_generator_mode == req.generator.state_mode()
                && s.controller_mode == req.controller.state_mode()
            {
                return Ok((id, s));
            }
            if started && s.robot_mode != RobotMode::Move {
                // Started and already over without running: its final reply says why.
                let timeout = self.port.timeout;
                let r = self.wait_reply(id, timeout)?;
                return Err(motion_error(&r, Some(&s)));
            }
        }
    }

    /// The end of a motion whose state says it is no longer running: the `Move` reply, as an
    /// error unless it is success.
    pub fn motion_outcome(&mut self, id: u32, last: &RobotState) -> Result<(), FciError> {
        let timeout = self.port.timeout;
        let mut r = self.wait_reply(id, timeout)?;
        if r.status.is_motion_started() {
            // The start was seen in the states first; its reply was still queued.
            r = self.wait_reply(id, timeout)?;
        }
        if r.status.is_success() {
            Ok(())
        } else {
            Err(motion_error(&r, Some(last)))
        }
    }

    /// Runs one motion at the robot's rate: `step` gets each state and returns the command
    /// that answers it; a command with `motion_generation_finished` ends the motion (it is
    /// repeated until the robot stops the generator). Returns the last state. An abort (the
    /// robot left the motion) is [`FciError::MotionAborted`] with the robot's reasons.
    pub fn control(
        &mut self,
        req: &MoveRequest,
        mut step: impl FnMut(&RobotState) -> MotionCommand,
    ) -> Result<RobotState, FciError> {
        let (id, mut s) = self.start_motion(req)?;
        let running = |s: &RobotState| {
            s.robot_mode == RobotMode::Move
                && s.motion_generator_mode == req.generator.state_mode()
                && s.controller_mode == req.controller.state_mode()
        };
        let mut finishing: Option<MotionCommand> = None;
        loop {
            if !running(&s) {
                return self.motion_outcome(id, &s).map(|()| s);
            }
            let motion = match finishing {
                Some(m) => m,
                None => step(&s),
            };
            if motion.motion_generation_finished {
                finishing = Some(motion);
            }
            self.send(&RobotCommand {
                message_id: s.message_id,
                motion,
                control: Default::default(),
            })?;
            s = self.read_state()?;
        }
    }
}

/// The error a `Move` reply stands for, with the state's reflex reasons.
fn motion_error(r: &Response, state: Option<&RobotState>) -> FciError {
    if r.status.command != CommandKind::Move {
        return FciError::Protocol(format!("a {} reply to Move", r.status.command.name()));
    }
    let errors = state
        .map(|s| {
            let mut e: Vec<&'static str> = s.reflex_reason.names().collect();
            if e.is_empty() {
                e = s.errors.names().collect();
            }
            e
        })
        .unwrap_or_default();
    FciError::MotionAborted {
        status: r.status.name(),
        errors,
    }
}
