use std::time::Duration;

/// Why talking to the robot failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FciError {
    /// The socket layer failed (connect refused, reset, unreachable).
    #[error("FCI {what}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The socket error.
        #[source]
        source: std::io::Error,
    },
    /// Nothing came from the robot in time.
    #[error("FCI: no {what} from the robot within {timeout:?}")]
    Timeout {
        /// What was awaited.
        what: &'static str,
        /// How long.
        timeout: Duration,
    },
    /// The robot closed the command connection.
    #[error("FCI: the robot closed the command connection")]
    Closed,
    /// The robot refused the client's protocol version.
    #[error(
        "FCI: the robot speaks server version {robot}, this client asked for version {client} \
         (this client speaks {supported:?})"
    )]
    IncompatibleVersion {
        /// The robot's server version.
        robot: u16,
        /// The version the client asked for.
        client: u16,
        /// The versions this client has a codec for.
        supported: &'static [u16],
    },
    /// A version this client has no codec for.
    #[error("FCI: server version {version} is not spoken by this client (it speaks {supported:?})")]
    UnsupportedVersion {
        /// The version asked for or reported.
        version: u16,
        /// The versions this client has a codec for.
        supported: &'static [u16],
    },
    /// The robot sent something that does not fit the protocol.
    #[error("FCI protocol error: {0}")]
    Protocol(String),
    /// The robot answered a request with a status other than success.
    #[error("FCI: {command} refused by the robot: {status}")]
    Rejected {
        /// The request.
        command: &'static str,
        /// libfranka's name of the status.
        status: &'static str,
    },
    /// A motion ended with an error: the `Move` reply's status and the robot's reflex reasons.
    #[error("FCI: motion aborted ({status}){}", fmt_errors(errors))]
    MotionAborted {
        /// libfranka's name of the `Move` reply status.
        status: &'static str,
        /// The robot's error flags behind it (libfranka's names), possibly empty.
        errors: Vec<&'static str>,
    },
    /// The caller asked for something this client cannot send.
    #[error("FCI: invalid request: {0}")]
    InvalidRequest(String),
}

fn fmt_errors(errors: &[&'static str]) -> String {
    if errors.is_empty() {
        String::new()
    } else {
        format!(": {}", errors.join(", "))
    }
}

impl FciError {
    pub(crate) fn io(what: &'static str) -> impl FnOnce(std::io::Error) -> Self {
        move |source| Self::Io { what, source }
    }
}
