//! `dqdmp arm check-fk`: compare the kinematics with a file of the schema of
//! `panda_fk_vectors.json` (see `tests/data/README.md`).
//!
//! The dual-quaternion quantities are compared up to the q/−q sign: the representative whose
//! `vec8` is closest to the file's is chosen, and the 8x7 Jacobian is compared with that same
//! sign (the file negates both together when it flips `r.w` to be ≥ 0).

use crate::panda::{self, DOF, Vec7};
use dqdmp_dq::Udq;
use serde::Deserialize;

/// Tolerance on poses (matrix entries, positions, quaternions, vec8) and the TCP.
pub const TOL_POSE: f64 = 1e-12;
/// Tolerance on both Jacobians.
pub const TOL_JACOBIAN: f64 = 1e-9;

/// Errors reading a vector file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum VectorsError {
    /// Not JSON of the expected schema.
    #[error("malformed vector file: {0}")]
    Json(#[from] serde_json::Error),
    /// A case has a field of the wrong shape.
    #[error("case {case}: {what}")]
    Shape {
        /// Index of the case in `cases`.
        case: usize,
        /// What is wrong.
        what: String,
    },
    /// The file has no cases, so nothing would be checked.
    #[error("the file has no cases")]
    Empty,
}

#[derive(Debug, Deserialize)]
struct File {
    cases: Vec<Case>,
}

#[derive(Debug, Deserialize)]
struct Case {
    q: Vec<f64>,
    #[serde(rename = "T_base_flange")]
    t_base_flange: Vec<Vec<f64>>,
    position: Option<Vec<f64>>,
    quat_wxyz: Option<Vec<f64>>,
    dq_vec8: Vec<f64>,
    #[serde(rename = "T_base_hand_tcp")]
    t_base_hand_tcp: Vec<Vec<f64>>,
    jacobian_base_6x7: Vec<Vec<f64>>,
    dq_pose_jacobian_8x7: Vec<Vec<f64>>,
}

/// Result of a check: the largest absolute error of each quantity over all cases.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct FkReport {
    /// Number of cases.
    pub cases: usize,
    /// Flange pose: matrix entries, position, quaternion and vec8 (sign-matched).
    pub max_err_pose: f64,
    /// Hand TCP matrix entries.
    pub max_err_tcp: f64,
    /// Geometric Jacobian entries.
    pub max_err_jacobian: f64,
    /// Dual-quaternion pose Jacobian entries (sign-matched with vec8).
    pub max_err_dq_jacobian: f64,
    /// Every error within its tolerance ([`TOL_POSE`], [`TOL_JACOBIAN`]).
    pub pass: bool,
}

/// `max` that keeps NaN: a NaN error must fail the check, not vanish.
fn worse(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

fn matrix_err(
    case: usize,
    name: &str,
    want: &[Vec<f64>],
    got: impl Fn(usize, usize) -> f64,
    rows: usize,
    cols: usize,
) -> Result<f64, VectorsError> {
    if want.len() != rows || want.iter().any(|r| r.len() != cols) {
        return Err(VectorsError::Shape {
            case,
            what: format!("{name} must be {rows}x{cols}"),
        });
    }
    let mut e = 0.0_f64;
    for (i, row) in want.iter().enumerate() {
        for (j, w) in row.iter().enumerate() {
            e = worse(e, (got(i, j) - w).abs());
        }
    }
    Ok(e)
}

fn vec_err(case: usize, name: &str, want: &[f64], got: &[f64]) -> Result<f64, VectorsError> {
    if want.len() != got.len() {
        return Err(VectorsError::Shape {
            case,
            what: format!("{name} must have {} entries", got.len()),
        });
    }
    Ok(want
        .iter()
        .zip(got)
        .fold(0.0, |e, (w, g)| worse(e, (g - w).abs())))
}

/// Check the kinematics against the JSON text of a vector file.
pub fn check_str(json: &str) -> Result<FkReport, VectorsError> {
    let file: File = serde_json::from_str(json)?;
    if file.cases.is_empty() {
        return Err(VectorsError::Empty);
    }
    let tcp = panda::hand_tcp();
    let (mut ep, mut et, mut ej, mut ed) = (0.0_f64, 0.0_f64, 0.0_f64, 0.0_f64);
    for (c, case) in file.cases.iter().enumerate() {
        if case.q.len() != DOF {
            return Err(VectorsError::Shape {
                case: c,
                what: format!("q must have {DOF} entries"),
            });
        }
        let q = Vec7::from_column_slice(&case.q);
        let f = panda::frames(&q);
        let m = f.flange.to_matrix();
        ep = worse(
            ep,
            matrix_err(
                c,
                "T_base_flange",
                &case.t_base_flange,
                |i, j| m[(i, j)],
                4,
                4,
            )?,
        );
        if let Some(p) = &case.position {
            ep = worse(ep, vec_err(c, "position", p, f.flange_pos.as_slice())?);
        }
        let (x, jdq) = panda::pose_jacobian_at(&f, &Udq::identity());
        let mine = x.to_array();
        // The representative closest to the file's: ±x are the same pose.
        let dot: f64 = mine.iter().zip(&case.dq_vec8).map(|(a, b)| a * b).sum();
        let sign = if dot < 0.0 { -1.0 } else { 1.0 };
        let signed: Vec<f64> = mine.iter().map(|v| v * sign).collect();
        ep = worse(ep, vec_err(c, "dq_vec8", &case.dq_vec8, &signed)?);
        if let Some(qw) = &case.quat_wxyz {
            let r = x.real();
            let rq = [r.w, r.i, r.j, r.k];
            let qdot: f64 = rq.iter().zip(qw).map(|(a, b)| a * b).sum();
            let qs = if qdot < 0.0 { -1.0 } else { 1.0 };
            let rq: Vec<f64> = rq.iter().map(|v| v * qs).collect();
            ep = worse(ep, vec_err(c, "quat_wxyz", qw, &rq)?);
        }
        let mt = (f.flange * tcp).to_matrix();
        et = worse(
            et,
            matrix_err(
                c,
                "T_base_hand_tcp",
                &case.t_base_hand_tcp,
                |i, j| mt[(i, j)],
                4,
                4,
            )?,
        );
        let jg = panda::geometric_jacobian_at(&f, &f.flange_pos);
        ej = worse(
            ej,
            matrix_err(
                c,
                "jacobian_base_6x7",
                &case.jacobian_base_6x7,
                |i, j| jg[(i, j)],
                6,
                7,
            )?,
        );
        ed = worse(
            ed,
            matrix_err(
                c,
                "dq_pose_jacobian_8x7",
                &case.dq_pose_jacobian_8x7,
                |i, j| sign * jdq[(i, j)],
                8,
                7,
            )?,
        );
    }
    // `<=` is false for NaN, so a NaN error fails.
    let pass = ep <= TOL_POSE && et <= TOL_POSE && ej <= TOL_JACOBIAN && ed <= TOL_JACOBIAN;
    Ok(FkReport {
        cases: file.cases.len(),
        max_err_pose: ep,
        max_err_tcp: et,
        max_err_jacobian: ej,
        max_err_dq_jacobian: ed,
        pass,
    })
}
