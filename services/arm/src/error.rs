use dqdmp_panda::ArmError;

/// Why the service could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServiceError {
    /// The configuration is invalid.
    #[error("invalid arm configuration: {0}")]
    Config(String),
    /// The arms could not be built.
    #[error(transparent)]
    Arm(#[from] ArmError),
    /// A key could not be built.
    #[error(transparent)]
    Key(#[from] dqdmp_msgs::KeyError),
    /// Zenoh refused a declaration.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The control thread panicked.
    #[error("control thread failed")]
    ControlThread,
}
