//! Comparison of this crate against a file of UDQ test vectors (the schema of
//! `dq_vectors.json`: 50-digit truth rounded to float64, see its README).
//!
//! Used by the oracle tests and by `dqdmp dq check-vectors`, so any file of that schema (other
//! seeds, other cases) can be checked with the same rules:
//! - UDQs are compared up to sign, except the `*_raw` quantities, whose sign is the point;
//! - cases tagged `tiny_rotation`, `near_pi` or `large` are ill-conditioned: tolerance
//!   [`TOL_ILL`], and for `large` the error is divided by the translation's size first;
//! - screw parameters whose size grows without bound (`d`, `m`, `point`, `pitch`) are compared
//!   relative to `max(1, |reference|)`;
//! - cases tagged `ambiguous` (relative rotation π to within rounding) are skipped.

use crate::{DqError, DqLog, Udq};
use nalgebra::{Matrix4, Vector3};
use serde::Serialize;
use serde_json::Value;
use std::collections::BTreeMap;
use thiserror::Error;

/// Tolerance on well-conditioned cases.
pub const TOL_WELL: f64 = 1e-12;
/// Tolerance on ill-conditioned cases (after scaling by |t| for `large`).
pub const TOL_ILL: f64 = 1e-9;

/// The file could not be read as test vectors.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum VectorsError {
    /// Not JSON.
    #[error("not valid JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// JSON, but not of the schema.
    #[error("case {case}: {what}")]
    Schema {
        /// Case id or index.
        case: String,
        /// What is missing or malformed.
        what: String,
    },
}

/// Largest errors of one quantity.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct QuantityStats {
    /// Largest error over well-conditioned cases.
    pub max_err_well: f64,
    /// Largest (scaled) error over ill-conditioned cases.
    pub max_err_ill: f64,
    /// Number of compared values (cases, or cases × parameters for power and sclerp).
    pub n: usize,
    /// Number of those that broke their tolerance.
    pub failures: usize,
}

/// Result of a whole file.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Report {
    /// Cases compared (ambiguous ones excluded).
    pub cases: usize,
    /// Cases skipped as ambiguous.
    pub skipped: usize,
    /// Per quantity.
    pub quantities: BTreeMap<String, QuantityStats>,
    /// Every quantity within tolerance.
    pub pass: bool,
    /// The first few failures, for humans.
    pub failures: Vec<String>,
}

struct Ctx<'a> {
    report: &'a mut Report,
    case: String,
    ill: bool,
    scale: f64,
}

impl Ctx<'_> {
    fn record(&mut self, quantity: &str, err: f64) {
        let err = if err.is_nan() { f64::INFINITY } else { err };
        let scaled = err / self.scale;
        let tol = if self.ill { TOL_ILL } else { TOL_WELL };
        let st = self
            .report
            .quantities
            .entry(quantity.to_owned())
            .or_default();
        st.n += 1;
        if self.ill {
            st.max_err_ill = st.max_err_ill.max(scaled);
        } else {
            st.max_err_well = st.max_err_well.max(scaled);
        }
        if !(scaled <= tol) {
            st.failures += 1;
            if self.report.failures.len() < 20 {
                self.report.failures.push(format!(
                    "case {}: {quantity} error {scaled:e} > {tol:e}",
                    self.case
                ));
            }
        }
    }

    fn schema(&self, what: impl Into<String>) -> VectorsError {
        VectorsError::Schema {
            case: self.case.clone(),
            what: what.into(),
        }
    }
}

fn field<'v>(v: &'v Value, path: &[&str]) -> Option<&'v Value> {
    path.iter().try_fold(v, |v, k| v.get(k))
}

fn floats(ctx: &Ctx, v: &Value, path: &[&str], n: usize) -> Result<Vec<f64>, VectorsError> {
    let arr = field(v, path)
        .and_then(Value::as_array)
        .ok_or_else(|| ctx.schema(format!("missing array {}", path.join("."))))?;
    let out: Option<Vec<f64>> = arr.iter().map(Value::as_f64).collect();
    match out {
        Some(o) if o.len() == n => Ok(o),
        _ => Err(ctx.schema(format!("{} is not {n} numbers", path.join(".")))),
    }
}

fn opt_floats(
    ctx: &Ctx,
    v: &Value,
    path: &[&str],
    n: usize,
) -> Result<Option<Vec<f64>>, VectorsError> {
    match field(v, path) {
        None | Some(Value::Null) => Ok(None),
        Some(_) => floats(ctx, v, path, n).map(Some),
    }
}

fn arr8(v: &[f64]) -> [f64; 8] {
    let mut a = [0.0; 8];
    a.copy_from_slice(&v[..8]);
    a
}

fn max_abs(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn max_abs_rel(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().map(|x| x.abs()).fold(1.0, f64::max);
    max_abs(a, b) / scale
}

/// Input UDQs are float64 and may be off unit by rounding; the truth was computed after the
/// same renormalisation, so do exactly that.
fn input_udq(ctx: &Ctx, v: &[f64]) -> Result<Udq, VectorsError> {
    Udq::try_from_array_tol(arr8(v), 1e-9).map_err(|e| ctx.schema(format!("input: {e}")))
}

fn matrix_of(ctx: &Ctx, v: &Value, path: &[&str]) -> Result<Matrix4<f64>, VectorsError> {
    let rows = field(v, path)
        .and_then(Value::as_array)
        .ok_or_else(|| ctx.schema(format!("missing matrix {}", path.join("."))))?;
    let mut m = Matrix4::zeros();
    if rows.len() != 4 {
        return Err(ctx.schema("matrix is not 4x4"));
    }
    for (i, row) in rows.iter().enumerate() {
        let row = row
            .as_array()
            .filter(|r| r.len() == 4)
            .ok_or_else(|| ctx.schema("matrix is not 4x4"))?;
        for (j, x) in row.iter().enumerate() {
            m[(i, j)] = x.as_f64().ok_or_else(|| ctx.schema("matrix entry"))?;
        }
    }
    Ok(m)
}

/// Compares an optional raw result with an optional reference: both absent is exact agreement,
/// one absent is an infinite error.
fn raw_err(ours: Result<[f64; 8], DqError>, reference: Option<Vec<f64>>) -> f64 {
    match (ours, reference) {
        (Ok(o), Some(r)) => max_abs(&o, &r),
        (Err(_), None) => 0.0,
        _ => f64::INFINITY,
    }
}

fn check_case(report: &mut Report, idx: usize, case: &Value) -> Result<(), VectorsError> {
    let tags: Vec<&str> = case
        .get("tags")
        .and_then(Value::as_array)
        .map(|t| t.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    let id = case
        .get("id")
        .map(|v| v.to_string())
        .unwrap_or_else(|| idx.to_string());
    if tags.contains(&"ambiguous") {
        report.skipped += 1;
        return Ok(());
    }
    report.cases += 1;
    let ill = tags
        .iter()
        .any(|t| matches!(*t, "tiny_rotation" | "near_pi" | "large"));
    let mut ctx = Ctx {
        report,
        case: id,
        ill,
        scale: 1.0,
    };
    let x_in = floats(&ctx, case, &["x", "udq"], 8)?;
    let y_in = floats(&ctx, case, &["y", "udq"], 8)?;
    let x = input_udq(&ctx, &x_in)?;
    let y = input_udq(&ctx, &y_in)?;
    if tags.contains(&"large") {
        ctx.scale = x.translation().norm().max(y.translation().norm()).max(1.0);
    }

    let m_ref = matrix_of(&ctx, case, &["x", "matrix"])?;
    let m_err = (x.to_matrix() - m_ref).abs().max();
    let back = Udq::try_from_matrix(&m_ref).map_or(f64::INFINITY, |b| b.dist_up_to_sign(&x));
    ctx.record("matrix", m_err.max(back));

    // Screw parameters.
    let sp = x.screw();
    let theta = field(case, &["x", "screw", "theta"]).and_then(Value::as_f64);
    let d = field(case, &["x", "screw", "d"]).and_then(Value::as_f64);
    let (Some(theta), Some(d)) = (theta, d) else {
        return Err(ctx.schema("missing x.screw.theta / d"));
    };
    let mut e = (sp.theta - theta).abs();
    e = e.max((sp.d - d).abs() / d.abs().max(1.0));
    let l_ref = opt_floats(&ctx, case, &["x", "screw", "l"], 3)?;
    e = e.max(match (sp.l, l_ref) {
        (Some(l), Some(r)) => max_abs(l.as_slice(), &r),
        (None, None) => 0.0,
        _ => f64::INFINITY,
    });
    let m_ref = floats(&ctx, case, &["x", "screw", "m"], 3)?;
    e = e.max(max_abs_rel(sp.m.as_slice(), &m_ref));
    let p_ref = floats(&ctx, case, &["x", "screw", "point"], 3)?;
    e = e.max(max_abs_rel(sp.point.as_slice(), &p_ref));
    let pitch_ref = field(case, &["x", "screw", "pitch"]).and_then(Value::as_f64);
    e = e.max(match (sp.pitch, pitch_ref) {
        (Some(p), Some(r)) => (p - r).abs() / r.abs().max(1.0),
        (None, None) => 0.0,
        _ => f64::INFINITY,
    });
    // The UDQ of the reference screw parameters must give back x.
    let l3 = l_ref_vec(&ctx, case)?;
    let rebuilt = Udq::from_screw(&crate::ScrewParams {
        theta,
        d,
        l: l3,
        m: Vector3::from_column_slice(&m_ref),
        point: Vector3::from_column_slice(&p_ref),
        pitch: pitch_ref,
    });
    // Rebuilding multiplies m by sin(θ/2): compare relative to the dual part's size.
    e = e.max(rebuilt.dist_up_to_sign(&x) / x.dual().norm().max(1.0));
    ctx.record("screw", e);

    let ec = floats(&ctx, case, &["x", "exp_coords"], 6)?;
    ctx.record("exp_coords", max_abs(&x.to_twist().to_array(), &ec));

    let log_ref = floats(&ctx, case, &["x", "log"], 8)?;
    let log = x.log();
    let mut e = max_abs(&log.to_array(), &log_ref);
    // And back: exp of the reference log is x up to sign.
    e = e.max(Udq::exp(&log_from(&log_ref)).dist_up_to_sign(&x));
    ctx.record("log", e);

    let raw_ref = opt_floats(&ctx, case, &["x", "log_raw"], 8)?;
    ctx.record(
        "log_raw",
        raw_err(x.log_raw().map(|l| l.to_array()), raw_ref),
    );

    let conj_ref = floats(&ctx, case, &["x", "conj"], 8)?;
    ctx.record("conj", max_abs(&x.conj().to_array(), &conj_ref));

    if let Some(powers) = field(case, &["x", "power"]).and_then(Value::as_array) {
        for p in powers {
            let u = p
                .get("u")
                .and_then(Value::as_f64)
                .ok_or_else(|| ctx.schema("power without u"))?;
            let r = floats(&ctx, p, &["udq"], 8)?;
            let r = Udq::try_from_array_tol(arr8(&r), 1e-6)
                .map_err(|e| ctx.schema(format!("power: {e}")))?;
            ctx.record("power", x.powf(u).dist_up_to_sign(&r));
            let raw = opt_floats(&ctx, p, &["udq_raw"], 8)?;
            ctx.record(
                "power_raw",
                raw_err(x.powf_raw(u).map(|q| q.to_array()), raw),
            );
        }
    }

    let prod_ref = floats(&ctx, case, &["product_xy", "udq"], 8)?;
    ctx.record("product", max_abs(&(x * y).to_array(), &prod_ref));

    let diff_ref = floats(&ctx, case, &["diff", "log"], 8)?;
    let diff = x.conj() * y;
    ctx.record("diff.log", max_abs(&diff.log().to_array(), &diff_ref));
    let diff_raw = opt_floats(&ctx, case, &["diff", "log_raw"], 8)?;
    ctx.record(
        "diff.log_raw",
        raw_err(diff.log_raw().map(|l| l.to_array()), diff_raw),
    );

    if let Some(sc) = case.get("sclerp").and_then(Value::as_array) {
        for p in sc {
            let u = p
                .get("u")
                .and_then(Value::as_f64)
                .ok_or_else(|| ctx.schema("sclerp without u"))?;
            let r = floats(&ctx, p, &["udq"], 8)?;
            let r = Udq::try_from_array_tol(arr8(&r), 1e-6)
                .map_err(|e| ctx.schema(format!("sclerp: {e}")))?;
            ctx.record("sclerp", x.sclerp(&y, u).dist_up_to_sign(&r));
            let raw = opt_floats(&ctx, p, &["udq_raw"], 8)?;
            ctx.record(
                "sclerp_raw",
                raw_err(x.sclerp_raw(&y, u).map(|q| q.to_array()), raw),
            );
        }
    }
    Ok(())
}

fn l_ref_vec(ctx: &Ctx, case: &Value) -> Result<Option<Vector3<f64>>, VectorsError> {
    Ok(opt_floats(ctx, case, &["x", "screw", "l"], 3)?.map(|l| Vector3::from_column_slice(&l)))
}

fn log_from(a: &[f64]) -> DqLog {
    DqLog {
        a: Vector3::new(a[1], a[2], a[3]),
        b: Vector3::new(a[5], a[6], a[7]),
    }
}

/// Checks every case of a test-vector file given as JSON text.
pub fn check_str(json: &str) -> Result<Report, VectorsError> {
    let doc: Value = serde_json::from_str(json)?;
    let cases = doc
        .get("cases")
        .and_then(Value::as_array)
        .ok_or_else(|| VectorsError::Schema {
            case: "-".into(),
            what: "no top-level \"cases\" array".into(),
        })?;
    let mut report = Report::default();
    for (i, case) in cases.iter().enumerate() {
        check_case(&mut report, i, case)?;
    }
    report.pass = report.cases > 0 && report.quantities.values().all(|q| q.failures == 0);
    Ok(report)
}
