//! dqdmp-franka: a client of the Franka Control Interface (FCI) network protocol, written
//! natively in Rust from libfranka's public protocol headers.
//!
//! It *is*: the command port (TCP, default 1337: `Connect` with the protocol version and the
//! client's UDP port, `Move`/`StopMove`, `SetCollisionBehavior`, `SetJointImpedance`,
//! `SetCartesianImpedance`, `SetLoad`, `AutomaticErrorRecovery`, `GetRobotModel`), the 1 kHz
//! state/command exchange over UDP (the robot sends a state, the client answers it with a
//! command of the same message id), robot server protocol **version 10** (libfranka 0.18 and
//! later, FR3 system 5.9 and later), every byte layout in [`codec`] so that another server
//! version is another codec, and the robot's URDF read into its kinematic chain and joint
//! limits ([`urdf`]).
//!
//! It *is not*: libfranka (no dynamics model, no rate limiter, no low-pass filter, no
//! torque control utilities), a realtime loop (it runs on the caller's thread; the caller
//! decides the scheduling), or the gripper's protocol. It never checks a command against the
//! robot's limits: the arm rules in `dqdmp-panda` do that before a command gets here.
//!
//! Everything a peer sends is bounded before it sizes anything: a command-port message
//! larger than [`codec::MAX_MESSAGE_LEN`] is a protocol error, a datagram of the wrong size or
//! from another host is ignored and counted.

mod client;
pub mod codec;
mod error;
pub mod types;
pub mod urdf;

pub use client::{COMMAND_PORT, ConnectOptions, Robot, handshake};
pub use codec::SUPPORTED_VERSIONS;
pub use error::FciError;
pub use types::*;
