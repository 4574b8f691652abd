//! The protocol's messages as Rust values, independent of any version's byte layout (the
//! layouts are in [`crate::codec`]). Poses are column-major 4x4 matrices, as on the wire.

/// Joints of the arm.
pub const JOINTS: usize = 7;

/// What the robot is doing (`RobotState::robot_mode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RobotMode {
    /// Anything else (the robot is not ready for the FCI).
    Other,
    /// Ready, no motion running.
    Idle,
    /// A motion is running.
    Move,
    /// Hand guiding.
    Guiding,
    /// A reflex stopped the robot; it needs an error recovery.
    Reflex,
    /// The user stop is pressed.
    UserStopped,
    /// An automatic error recovery is running.
    AutomaticErrorRecovery,
    /// A value this client does not know.
    Unknown(u8),
}

/// The motion generator the robot runs (as the state reports it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MotionGeneratorMode {
    /// None running.
    Idle,
    /// Joint positions.
    JointPosition,
    /// Joint velocities.
    JointVelocity,
    /// Cartesian pose.
    CartesianPosition,
    /// Cartesian velocity.
    CartesianVelocity,
    /// Torque control without a motion generator.
    None,
    /// A value this client does not know.
    Unknown(u8),
}

/// The controller the robot runs (as the state reports it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ControllerMode {
    /// Joint impedance.
    JointImpedance,
    /// Cartesian impedance.
    CartesianImpedance,
    /// The client's torques.
    ExternalController,
    /// Anything else (none).
    Other,
    /// A value this client does not know.
    Unknown(u8),
}

/// The robot's error flags (`errors`, `reflex_reason`): one bit per libfranka error, in the
/// order of [`ERROR_NAMES`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Errors(pub u64);

/// libfranka's name of each error flag, in wire order.
pub const ERROR_NAMES: [&str; 41] = [
    "joint_position_limits_violation",
    "cartesian_position_limits_violation",
    "self_collision_avoidance_violation",
    "joint_velocity_violation",
    "cartesian_velocity_violation",
    "force_control_safety_violation",
    "joint_reflex",
    "cartesian_reflex",
    "max_goal_pose_deviation_violation",
    "max_path_pose_deviation_violation",
    "cartesian_velocity_profile_safety_violation",
    "joint_position_motion_generator_start_pose_invalid",
    "joint_motion_generator_position_limits_violation",
    "joint_motion_generator_velocity_limits_violation",
    "joint_motion_generator_velocity_discontinuity",
    "joint_motion_generator_acceleration_discontinuity",
    "cartesian_position_motion_generator_start_pose_invalid",
    "cartesian_motion_generator_elbow_limit_violation",
    "cartesian_motion_generator_velocity_limits_violation",
    "cartesian_motion_generator_velocity_discontinuity",
    "cartesian_motion_generator_acceleration_discontinuity",
    "cartesian_motion_generator_elbow_sign_inconsistent",
    "cartesian_motion_generator_start_elbow_invalid",
    "force_controller_desired_force_tolerance_violation",
    "start_elbow_sign_inconsistent",
    "communication_constraints_violation",
    "power_limit_violation",
    "cartesian_motion_generator_joint_position_limits_violation",
    "cartesian_motion_generator_joint_velocity_limits_violation",
    "cartesian_motion_generator_joint_velocity_discontinuity",
    "cartesian_motion_generator_joint_acceleration_discontinuity",
    "cartesian_position_motion_generator_invalid_frame_flag",
    "controller_torque_discontinuity",
    "joint_p2p_insufficient_torque_for_planning",
    "tau_J_range_violation",
    "instability_detected",
    "joint_move_in_wrong_direction",
    "cartesian_spline_motion_generator_violation",
    "joint_via_motion_generator_planning_joint_limit_violation",
    "base_acceleration_initialization_timeout",
    "base_acceleration_invalid_reading",
];

impl Errors {
    /// No flag set.
    pub fn is_empty(&self) -> bool {
        self.0 == 0
    }

    /// Whether the flag named `name` is set.
    pub fn contains(&self, name: &str) -> bool {
        self.names().any(|n| n == name)
    }

    /// The names of the flags set, in wire order.
    pub fn names(&self) -> impl Iterator<Item = &'static str> + '_ {
        ERROR_NAMES
            .iter()
            .enumerate()
            .filter(|(i, _)| self.0 & (1 << i) != 0)
            .map(|(_, n)| *n)
    }
}

/// One state datagram, the fields a motion client uses (floats widened to `f64`).
#[derive(Clone, Debug, PartialEq)]
pub struct RobotState {
    /// The robot's 1 kHz counter; a command answers the state of the same id.
    pub message_id: u64,
    /// Measured end-effector pose in the base frame.
    pub o_t_ee: [f64; 16],
    /// Last desired end-effector pose.
    pub o_t_ee_d: [f64; 16],
    /// Last commanded end-effector pose (after the robot's own filtering).
    pub o_t_ee_c: [f64; 16],
    /// End effector in the flange frame.
    pub f_t_ee: [f64; 16],
    /// Stiffness frame in the end-effector frame.
    pub ee_t_k: [f64; 16],
    /// Elbow configuration `[q3, sign(q4)]`.
    pub elbow: [f64; 2],
    /// Measured joint positions [rad].
    pub q: [f64; JOINTS],
    /// Desired joint positions [rad].
    pub q_d: [f64; JOINTS],
    /// Measured joint velocities [rad/s].
    pub dq: [f64; JOINTS],
    /// Desired joint velocities [rad/s].
    pub dq_d: [f64; JOINTS],
    /// Measured link-side joint torques [Nm].
    pub tau_j: [f64; JOINTS],
    /// External torque, filtered [Nm].
    pub tau_ext_hat_filtered: [f64; JOINTS],
    /// Last commanded end-effector twist `[v; ω]`.
    pub o_dp_ee_c: [f64; 6],
    /// The motion generator running.
    pub motion_generator_mode: MotionGeneratorMode,
    /// The controller running.
    pub controller_mode: ControllerMode,
    /// Errors active now.
    pub errors: Errors,
    /// Errors that aborted the last motion.
    pub reflex_reason: Errors,
    /// What the robot is doing.
    pub robot_mode: RobotMode,
    /// Share of the last 100 commands that arrived in time.
    pub control_command_success_rate: f64,
}

/// The motion part of a command.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MotionCommand {
    /// Joint positions (joint position generator).
    pub q_c: [f64; JOINTS],
    /// Joint velocities (joint velocity generator).
    pub dq_c: [f64; JOINTS],
    /// End-effector pose, column-major (Cartesian pose generator).
    pub o_t_ee_c: [f64; 16],
    /// End-effector twist (Cartesian velocity generator).
    pub o_dp_ee_c: [f64; 6],
    /// Elbow, if `valid_elbow`.
    pub elbow_c: [f64; 2],
    /// Whether `elbow_c` is meant.
    pub valid_elbow: bool,
    /// The last command of a motion.
    pub motion_generation_finished: bool,
}

/// The torque part of a command.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ControlCommand {
    /// Desired joint torques [Nm].
    pub tau_j_d: [f64; JOINTS],
    /// The last command of a torque control.
    pub torque_command_finished: bool,
}

/// One command datagram: the answer to the state with the same `message_id`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RobotCommand {
    /// The id of the state this answers.
    pub message_id: u64,
    /// Motion generator input.
    pub motion: MotionCommand,
    /// Controller input.
    pub control: ControlCommand,
}

/// The controller of a motion (`Move` request).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MoveController {
    /// The robot's joint impedance controller (libfranka's default).
    JointImpedance,
    /// The robot's Cartesian impedance controller.
    CartesianImpedance,
    /// The client's torques.
    ExternalController,
}

/// The motion generator of a motion (`Move` request).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MoveGenerator {
    /// Joint positions.
    JointPosition,
    /// Joint velocities.
    JointVelocity,
    /// Cartesian pose.
    CartesianPosition,
    /// Cartesian velocity.
    CartesianVelocity,
    /// No generator (torque control).
    None,
}

impl MoveGenerator {
    /// The mode the state reports while this generator runs.
    pub fn state_mode(self) -> MotionGeneratorMode {
        match self {
            Self::JointPosition => MotionGeneratorMode::JointPosition,
            Self::JointVelocity => MotionGeneratorMode::JointVelocity,
            Self::CartesianPosition => MotionGeneratorMode::CartesianPosition,
            Self::CartesianVelocity => MotionGeneratorMode::CartesianVelocity,
            Self::None => MotionGeneratorMode::None,
        }
    }
}

impl MoveController {
    /// The mode the state reports while this controller runs.
    pub fn state_mode(self) -> ControllerMode {
        match self {
            Self::JointImpedance => ControllerMode::JointImpedance,
            Self::CartesianImpedance => ControllerMode::CartesianImpedance,
            Self::ExternalController => ControllerMode::ExternalController,
        }
    }
}

/// Largest path or goal deviation the robot tolerates before aborting a motion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Deviation {
    /// Translation [m].
    pub translation: f64,
    /// Rotation [rad].
    pub rotation: f64,
    /// Elbow [rad].
    pub elbow: f64,
}

impl Deviation {
    /// libfranka's default for both deviations: effectively unbounded, the generators' own
    /// limits are what stops a bad command.
    pub const DEFAULT: Deviation = Deviation {
        translation: 10.0,
        rotation: 3.12,
        elbow: 2.0 * std::f64::consts::PI,
    };
}

/// A `Move` request.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MoveRequest {
    /// The controller.
    pub controller: MoveController,
    /// The motion generator.
    pub generator: MoveGenerator,
    /// Largest deviation from the path.
    pub path_deviation: Deviation,
    /// Largest deviation from the goal.
    pub goal_deviation: Deviation,
}

impl MoveRequest {
    /// A motion of `generator` under the joint impedance controller with libfranka's
    /// default deviations.
    pub fn new(generator: MoveGenerator) -> Self {
        Self {
            controller: MoveController::JointImpedance,
            generator,
            path_deviation: Deviation::DEFAULT,
            goal_deviation: Deviation::DEFAULT,
        }
    }
}

/// The contact and collision thresholds (`SetCollisionBehavior`): torques [Nm] per joint and
/// forces/torques `[fx fy fz tx ty tz]` at the end effector, while accelerating and nominal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CollisionBehavior {
    /// Contact torque thresholds while accelerating.
    pub lower_torque_acceleration: [f64; JOINTS],
    /// Collision torque thresholds while accelerating.
    pub upper_torque_acceleration: [f64; JOINTS],
    /// Contact torque thresholds, nominal.
    pub lower_torque_nominal: [f64; JOINTS],
    /// Collision torque thresholds, nominal.
    pub upper_torque_nominal: [f64; JOINTS],
    /// Contact force thresholds while accelerating.
    pub lower_force_acceleration: [f64; 6],
    /// Collision force thresholds while accelerating.
    pub upper_force_acceleration: [f64; 6],
    /// Contact force thresholds, nominal.
    pub lower_force_nominal: [f64; 6],
    /// Collision force thresholds, nominal.
    pub upper_force_nominal: [f64; 6],
}

impl CollisionBehavior {
    /// The same contact and collision thresholds for every joint and direction.
    pub fn uniform(
        torque_contact: f64,
        torque_collision: f64,
        force_contact: f64,
        force_collision: f64,
    ) -> Self {
        Self {
            lower_torque_acceleration: [torque_contact; JOINTS],
            upper_torque_acceleration: [torque_collision; JOINTS],
            lower_torque_nominal: [torque_contact; JOINTS],
            upper_torque_nominal: [torque_collision; JOINTS],
            lower_force_acceleration: [force_contact; 6],
            upper_force_acceleration: [force_collision; 6],
            lower_force_nominal: [force_contact; 6],
            upper_force_nominal: [force_collision; 6],
        }
    }
}

/// The payload the arm carries (`SetLoad`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Load {
    /// Mass [kg].
    pub mass: f64,
    /// Centre of mass in the flange frame [m].
    pub center_of_mass: [f64; 3],
    /// Inertia about the centre of mass, column-major [kg m²].
    pub inertia: [f64; 9],
}

/// A request on the command port.
// A request lives for one send, by reference: boxing its largest variant would only add an
// allocation.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Request {
    /// Start a motion.
    Move(MoveRequest),
    /// Stop the running motion.
    StopMove,
    /// Contact and collision thresholds.
    SetCollisionBehavior(CollisionBehavior),
    /// Joint impedance stiffness [Nm/rad].
    SetJointImpedance([f64; JOINTS]),
    /// Cartesian impedance stiffness `[N/m ×3, Nm/rad ×3]`.
    SetCartesianImpedance([f64; 6]),
    /// Payload.
    SetLoad(Load),
    /// Clear a reflex.
    AutomaticErrorRecovery,
    /// The robot's URDF.
    GetRobotModel,
}

/// The requests of the command port, with their wire names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CommandKind {
    /// `Connect`.
    Connect,
    /// `Move`.
    Move,
    /// `StopMove`.
    StopMove,
    /// `SetCollisionBehavior`.
    SetCollisionBehavior,
    /// `SetJointImpedance`.
    SetJointImpedance,
    /// `SetCartesianImpedance`.
    SetCartesianImpedance,
    /// `SetLoad`.
    SetLoad,
    /// `AutomaticErrorRecovery`.
    AutomaticErrorRecovery,
    /// `GetRobotModel`.
    GetRobotModel,
    /// A request this client never sends (guiding mode, frames).
    Other(u32),
}

impl CommandKind {
    /// The request's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Connect => "Connect",
            Self::Move => "Move",
            Self::StopMove => "StopMove",
            Self::SetCollisionBehavior => "SetCollisionBehavior",
            Self::SetJointImpedance => "SetJointImpedance",
            Self::SetCartesianImpedance => "SetCartesianImpedance",
            Self::SetLoad => "SetLoad",
            Self::AutomaticErrorRecovery => "AutomaticErrorRecovery",
            Self::GetRobotModel => "GetRobotModel",
            Self::Other(_) => "unknown command",
        }
    }
}

impl Request {
    /// Which request.
    pub fn kind(&self) -> CommandKind {
        match self {
            Self::Move(_) => CommandKind::Move,
            Self::StopMove => CommandKind::StopMove,
            Self::SetCollisionBehavior(_) => CommandKind::SetCollisionBehavior,
            Self::SetJointImpedance(_) => CommandKind::SetJointImpedance,
            Self::SetCartesianImpedance(_) => CommandKind::SetCartesianImpedance,
            Self::SetLoad(_) => CommandKind::SetLoad,
            Self::AutomaticErrorRecovery => CommandKind::AutomaticErrorRecovery,
            Self::GetRobotModel => CommandKind::GetRobotModel,
        }
    }
}

/// The status of a reply, by request family (each family numbers its statuses itself).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Status {
    /// The request it answers.
    pub command: CommandKind,
    /// The raw status byte; 0 is success for every request.
    pub code: u8,
}

impl Status {
    /// Whether the request succeeded.
    pub fn is_success(&self) -> bool {
        self.code == 0
    }

    /// A `Move` reply saying the motion has started (not yet its end).
    pub fn is_motion_started(&self) -> bool {
        self.command == CommandKind::Move && self.code == 1
    }

    /// libfranka's name of the status.
    pub fn name(&self) -> &'static str {
        const BASE: [&str; 3] = [
            "success",
            "command_not_possible_rejected",
            "command_rejected_due_to_activated_safety_functions",
        ];
        const SETTER: [&str; 4] = [
            "success",
            "command_not_possible_rejected",
            "invalid_argument_rejected",
            "command_rejected_due_to_activated_safety_functions",
        ];
        const MOVE: [&str; 12] = [
            "success",
            "motion_started",
            "preempted",
            "preempted_due_to_activated_safety_functions",
            "command_rejected_due_to_activated_safety_functions",
            "command_not_possible_rejected",
            "start_at_singular_pose_rejected",
            "invalid_argument_rejected",
            "reflex_aborted",
            "emergency_aborted",
            "input_error_aborted",
            "aborted",
        ];
        const STOP: [&str; 6] = [
            "success",
            "command_not_possible_rejected",
            "command_rejected_due_to_activated_safety_functions",
            "emergency_aborted",
            "reflex_aborted",
            "aborted",
        ];
        const RECOVERY: [&str; 7] = [
            "success",
            "command_not_possible_rejected",
            "command_rejected_due_to_activated_safety_functions",
            "manual_error_recovery_required_rejected",
            "reflex_aborted",
            "emergency_aborted",
            "aborted",
        ];
        const CONNECT: [&str; 2] = ["success", "incompatible_library_version"];
        let table: &[&str] = match self.command {
            CommandKind::Connect => &CONNECT,
            CommandKind::Move => &MOVE,
            CommandKind::StopMove => &STOP,
            CommandKind::AutomaticErrorRecovery => &RECOVERY,
            CommandKind::SetCollisionBehavior
            | CommandKind::SetJointImpedance
            | CommandKind::SetCartesianImpedance
            | CommandKind::SetLoad => &SETTER,
            CommandKind::GetRobotModel | CommandKind::Other(_) => &BASE,
        };
        table
            .get(usize::from(self.code))
            .copied()
            .unwrap_or("unknown_status")
    }
}

/// A reply from the command port.
#[derive(Clone, Debug, PartialEq)]
pub struct Response {
    /// The id of the request it answers.
    pub command_id: u32,
    /// Its status.
    pub status: Status,
    /// What follows the status (the URDF of `GetRobotModel`, else empty).
    pub data: Vec<u8>,
}
