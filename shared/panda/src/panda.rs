//! Franka Emika Panda kinematics and limits.
//!
//! Craig (modified) DH, as in Franka's "Robot and interface specifications":
//! `T_{i-1,i} = RotX(α_{i-1}) TransX(a_{i-1}) RotZ(q_i) TransZ(d_i)`, flange 0.107 m along z7.
//! Frames are chained with quaternions (half-angle products, no matrix re-orthogonalisation),
//! so a pose comes out as a unit dual quaternion without a matrix-to-quaternion conversion.

use dqdmp_dq::Udq;
use nalgebra::{Quaternion, SMatrix, SVector, UnitQuaternion, Vector3, Vector6};
use std::f64::consts::FRAC_PI_2;

/// Number of joints.
pub const DOF: usize = 7;
/// A joint-space vector.
pub type Vec7 = SVector<f64, DOF>;
/// The 6x7 geometric Jacobian, rows `[v; ω]`.
pub type Jacobian6 = SMatrix<f64, 6, DOF>;
/// The 8x7 dual-quaternion pose Jacobian `d vec8(x) / dq`.
pub type Jacobian8 = SMatrix<f64, 8, DOF>;

/// Modified DH rows `(a_{i-1}, d_i, α_{i-1})`, metres and radians.
pub const MDH: [(f64, f64, f64); DOF] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -FRAC_PI_2),
    (0.0, 0.316, FRAC_PI_2),
    (0.0825, 0.0, FRAC_PI_2),
    (-0.0825, 0.384, -FRAC_PI_2),
    (0.0, 0.0, FRAC_PI_2),
    (0.088, 0.0, FRAC_PI_2),
];
/// Flange offset along z7 (panda_link8).
pub const FLANGE_D: f64 = 0.107;
/// Franka Hand TCP offset along the flange z axis.
pub const HAND_TCP_Z: f64 = 0.1034;
/// Franka Hand TCP rotation about the flange z axis.
pub const HAND_TCP_RZ: f64 = -std::f64::consts::FRAC_PI_4;

/// The "ready" configuration `[0, −π/4, 0, −3π/4, 0, π/2, π/4]`.
pub const Q_READY: [f64; DOF] = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];

/// Joint limits of the Panda (Franka documentation, libfranka `rate_limiting.h`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JointLimits {
    /// Lower position limits [rad].
    pub q_min: [f64; DOF],
    /// Upper position limits [rad].
    pub q_max: [f64; DOF],
    /// Velocity limits [rad/s].
    pub dq_max: [f64; DOF],
    /// Acceleration limits [rad/s²].
    pub ddq_max: [f64; DOF],
    /// Jerk limits [rad/s³].
    pub dddq_max: [f64; DOF],
}

/// The Panda's joint limits.
pub const PANDA_JOINT_LIMITS: JointLimits = JointLimits {
    q_min: [
        -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
    ],
    q_max: [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
    dq_max: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61],
    ddq_max: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0],
    dddq_max: [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0],
};

impl JointLimits {
    /// Mid-range position of every joint.
    pub fn mid(&self) -> Vec7 {
        Vec7::from_fn(|i, _| 0.5 * (self.q_min[i] + self.q_max[i]))
    }

    /// Whether every joint is inside its position range (inclusive).
    pub fn contains(&self, q: &Vec7) -> bool {
        (0..DOF).all(|i| q[i] >= self.q_min[i] && q[i] <= self.q_max[i])
    }
}

/// Cartesian limits of the end effector (norms of the base-frame translational and rotational
/// derivatives).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CartesianLimits {
    /// Translational velocity [m/s].
    pub v_trans: f64,
    /// Translational acceleration [m/s²].
    pub a_trans: f64,
    /// Translational jerk [m/s³].
    pub j_trans: f64,
    /// Rotational velocity [rad/s].
    pub v_rot: f64,
    /// Rotational acceleration [rad/s²].
    pub a_rot: f64,
    /// Rotational jerk [rad/s³].
    pub j_rot: f64,
}

/// The Panda's Cartesian limits.
pub const PANDA_CARTESIAN_LIMITS: CartesianLimits = CartesianLimits {
    v_trans: 1.7,
    a_trans: 13.0,
    j_trans: 6500.0,
    v_rot: 2.5,
    a_rot: 25.0,
    j_rot: 12500.0,
};

/// The Franka Research 3's joint limits (Franka's FR3 "Robot and interface specifications").
/// Same kinematics as the Panda; other ranges (joint 6 starts above 0.5 rad), faster wrist
/// joints, lower acceleration and jerk limits.
pub const FR3_JOINT_LIMITS: JointLimits = JointLimits {
    q_min: [-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159],
    q_max: [2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159],
    dq_max: [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26],
    ddq_max: [10.0; DOF],
    dddq_max: [5000.0; DOF],
};

/// The Franka Research 3's Cartesian limits (same source).
pub const FR3_CARTESIAN_LIMITS: CartesianLimits = CartesianLimits {
    v_trans: 3.0,
    a_trans: 9.0,
    j_trans: 4500.0,
    v_rot: 2.5,
    a_rot: 17.0,
    j_rot: 8500.0,
};

/// Which Franka arm: the kinematics are the same, the limits are not.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmModel {
    /// Franka Emika Panda.
    Panda,
    /// Franka Research 3.
    Fr3,
}

impl ArmModel {
    /// The model's joint limits.
    pub fn joint_limits(self) -> JointLimits {
        match self {
            Self::Panda => PANDA_JOINT_LIMITS,
            Self::Fr3 => FR3_JOINT_LIMITS,
        }
    }

    /// The model's Cartesian limits.
    pub fn cartesian_limits(self) -> CartesianLimits {
        match self {
            Self::Panda => PANDA_CARTESIAN_LIMITS,
            Self::Fr3 => FR3_CARTESIAN_LIMITS,
        }
    }

    /// `"panda"` or `"fr3"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Panda => "panda",
            Self::Fr3 => "fr3",
        }
    }
}

/// The 1 kHz control period of the Panda [s].
pub const CONTROL_PERIOD: f64 = 1e-3;

/// Every joint frame of one configuration: what FK and both Jacobians are built from.
#[derive(Clone, Copy, Debug)]
pub struct Frames {
    /// Orientation of frames 1..7 in the base frame.
    pub rot: [UnitQuaternion<f64>; DOF],
    /// Origin of frames 1..7 in the base frame.
    pub origin: [Vector3<f64>; DOF],
    /// Joint axes (z of frames 1..7) in the base frame.
    pub axis: [Vector3<f64>; DOF],
    /// Flange pose in the base frame.
    pub flange: Udq,
    /// Flange origin in the base frame.
    pub flange_pos: Vector3<f64>,
}

fn quat_x(angle: f64) -> Quaternion<f64> {
    let (s, c) = (0.5 * angle).sin_cos();
    Quaternion::new(c, s, 0.0, 0.0)
}

fn quat_z(angle: f64) -> Quaternion<f64> {
    let (s, c) = (0.5 * angle).sin_cos();
    Quaternion::new(c, 0.0, 0.0, s)
}

/// Forward kinematics of every joint frame.
pub fn frames(q: &Vec7) -> Frames {
    let mut rot = [UnitQuaternion::identity(); DOF];
    let mut origin = [Vector3::zeros(); DOF];
    let mut axis = [Vector3::zeros(); DOF];
    let mut r = Quaternion::identity();
    let mut p = Vector3::zeros();
    for (i, &(a, d, alpha)) in MDH.iter().enumerate() {
        // RotX(α) TransX(a) RotZ(q) TransZ(d): the origin moves by a along the old x axis
        // and by d along the new z axis.
        let r_alpha = r * quat_x(alpha);
        let ra = UnitQuaternion::new_unchecked(r_alpha);
        let ri = r_alpha * quat_z(q[i]);
        let ru = UnitQuaternion::new_unchecked(ri);
        let z = ru * Vector3::z();
        p += ra * Vector3::new(a, 0.0, 0.0) + z * d;
        rot[i] = ru;
        origin[i] = p;
        axis[i] = z;
        r = ri;
    }
    let flange_pos = p + axis[DOF - 1] * FLANGE_D;
    let flange = Udq::from_rt(&rot[DOF - 1], &flange_pos);
    Frames {
        rot,
        origin,
        axis,
        flange,
        flange_pos,
    }
}

/// Flange pose `T_base_flange` as a unit dual quaternion.
pub fn fk_flange(q: &Vec7) -> Udq {
    frames(q).flange
}

/// The flange-to-TCP transform of the Franka Hand: `TransZ(0.1034) RotZ(−π/4)`.
pub fn hand_tcp() -> Udq {
    Udq::from_rt(
        &UnitQuaternion::from_axis_angle(&Vector3::z_axis(), HAND_TCP_RZ),
        &Vector3::new(0.0, 0.0, HAND_TCP_Z),
    )
}

/// Pose of an end effector mounted at `flange_t_ee` on the flange.
pub fn fk_ee(q: &Vec7, flange_t_ee: &Udq) -> Udq {
    fk_flange(q) * *flange_t_ee
}

/// Geometric Jacobian, base frame, rows `[v; ω]`, of the point `point` (base coordinates)
/// rigidly attached to the last link. Pass `frames.flange_pos` for the flange Jacobian.
pub fn geometric_jacobian_at(f: &Frames, point: &Vector3<f64>) -> Jacobian6 {
    let mut j = Jacobian6::zeros();
    for i in 0..DOF {
        let z = f.axis[i];
        let v = z.cross(&(point - f.origin[i]));
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
    }
    j
}

/// Geometric Jacobian of the flange origin, base frame, rows `[v; ω]`.
pub fn geometric_jacobian(q: &Vec7) -> Jacobian6 {
    let f = frames(q);
    geometric_jacobian_at(&f, &f.flange_pos)
}

/// The 8x7 pose Jacobian `d vec8(x)/dq` of `x` = pose of the end effector at `flange_t_ee`, in
/// the DQ Robotics convention: column i is `vec8(½ ξ_i x)` with the joint's spatial twist
/// `ξ_i = z_i + ε (p_i × z_i)` as a pure dual quaternion. It belongs to exactly the
/// representative `x` it is returned with (−x has −J).
pub fn pose_jacobian_at(f: &Frames, flange_t_ee: &Udq) -> (Udq, Jacobian8) {
    let x = f.flange * *flange_t_ee;
    let (r, d) = (*x.real(), *x.dual());
    let mut j = Jacobian8::zeros();
    for i in 0..DOF {
        let z = f.axis[i];
        let m = f.origin[i].cross(&z);
        let w = Quaternion::from_imag(z);
        let s = Quaternion::from_imag(m);
        let real = w * r * 0.5;
        let dual = (w * d + s * r) * 0.5;
        let col = [
            real.w, real.i, real.j, real.k, dual.w, dual.i, dual.j, dual.k,
        ];
        for (k, c) in col.iter().enumerate() {
            j[(k, i)] = *c;
        }
    }
    (x, j)
}

/// The flange's 8x7 pose Jacobian with the flange pose it belongs to.
pub fn pose_jacobian(q: &Vec7) -> (Udq, Jacobian8) {
    pose_jacobian_at(&frames(q), &Udq::identity())
}

/// Spatial velocity `[v; ω]` of a base-frame point from joint velocities, for tests and users
/// who want a twist without forming the Jacobian.
pub fn point_velocity(q: &Vec7, dq: &Vec7, point_in_flange: &Vector3<f64>) -> Vector6<f64> {
    let f = frames(q);
    let p = f.flange.transform_point(point_in_flange);
    geometric_jacobian_at(&f, &p) * dq
}
