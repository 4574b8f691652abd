use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Screw parameters of a rigid displacement (Chasles): a rotation by `theta` about the line
/// with unit direction `l` and Plücker moment `m = p × l`, and a translation `d` along it.
///
/// `theta` is principal (in `[0, π]`, from the `w ≥ 0` representative). A pure translation has
/// `theta = 0`, `l = t/|t|`, `d = |t|`, `m = 0` and no pitch; the identity has `l = None`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScrewParams {
    /// Rotation angle in `[0, π]`.
    pub theta: f64,
    /// Translation along the axis.
    pub d: f64,
    /// Unit axis direction; `None` only for the identity.
    pub l: Option<Vector3<f64>>,
    /// Plücker moment `p × l` of the axis.
    pub m: Vector3<f64>,
    /// The point on the axis closest to the origin, `l × m`.
    pub point: Vector3<f64>,
    /// `d / θ`; `None` when θ = 0 (infinite pitch, pure translation or identity).
    pub pitch: Option<f64>,
}

impl ScrewParams {
    /// θ = 0: a pure translation or the identity.
    pub fn is_pure_translation(&self) -> bool {
        self.theta == 0.0
    }

    /// No motion at all.
    pub fn is_identity(&self) -> bool {
        self.l.is_none()
    }
}
