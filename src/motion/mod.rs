//! How a cluster's members move (DESIGN "two motion models"; beyond the paper).
//!
//! * [`MotionModel::Rigid`] is the paper's (§4.4): Δp and Δv of the centre applied to every
//!   member, so each member keeps its offset from the centre and moves with the centre's
//!   velocity. A stream of clustered droplets stops spreading.
//! * [`MotionModel::Linear`] is exact to first order: each cluster carries the state-transition
//!   matrix Φ of its dynamics, linearised about its centre's trajectory since it was last
//!   rebased (the variational equations, as REBOUND's variational particles). A member's state
//!   is the centre's plus Φ applied to its offset at the rebase. Φ advances by the Jacobian of
//!   the *discrete* integrator step at the centre (so it is the derivative of what the
//!   baseline computes, not of the continuous flow), and membership changes rebase: the
//!   current deviations are written into the offsets and Φ restarts at the identity.
//!
//! **Φ's shape follows the forces present** ("model only what a scene needs"). With the
//! field kernel's forces, `J = [[I + dt·C, dt·A], [C, A]]` where `A = ∂v'/∂v` (drag) and
//! `C = ∂v'/∂p = (I − A)·W`, `W = ∂w/∂p = shear ⊗ e_y` (the wind varies with height only). By
//! induction `Φ = [[I + x⊗e_y, P], [y⊗e_y, V]]`: the position columns are the identity except
//! the height column, so Φ has 24 free numbers, not 36. The update is
//! `y' = (1 + x_y)·c + A·y`, `V' = c⊗P[y,:] + A·V`, `x' = x + dt·y'`, `P' = P + dt·V'`
//! with `c = (I − A)·shear`. Three specialisations ([`PhiShape`]):
//!
//! * `Drift` (gravity only, or no forces): `A = I`, `c = 0`, so `Φ = [[I, τI], [0, I]]` with τ
//!   the time since the rebase: no matrix is stored or advanced, and a ballistic spray is
//!   clustered exactly (members fly apart at their own relative velocity).
//! * `Drag` (drag, no wind shear): `c = 0`, so `x = y = 0`; `P` and `V` (18 numbers).
//! * `DragShear`: all 24.
//! * `DragTurbulent` (drag in a turbulent wind, [`crate::dynamics::turbulence`]): the wind
//!   varies along every axis, `W = ∂w/∂p` is a full (traceless) 3×3 from the noise's Hessians
//!   at the centre, so `C = (I − A)·W` is full and all 36 numbers of Φ vary. The update is
//!   `J·Φ` written out: `Y' = C·(I + X) + A·Y`, `V' = C·P + A·V`, `X' = X + dt·Y'`,
//!   `P' = P + dt·V'`.
//! * `Tidal` (self-gravity, [`crate::system::nbody`]): the Jacobian is the tidal tensor `T = ∂a/∂x`
//!   from the Barnes-Hut walk, different at every cluster and with no velocity dependence, so
//!   all 36 numbers vary. Φ takes the variational leapfrog beside the centre:
//!   `Y += ½dt·T·(I + X)`, `V += ½dt·T·P` per kick, `X += dt·Y`, `P += dt·V` per drift.
//!
//! Φ is stored in `f32` (its entries are O(1); a member's deviation is metres at most, so
//! `f32`'s 6e-8 is far below every other error), in blocks of eight slots with each entry a
//! lane array ([`PhiBlock`]): the update is whole-lane vector operations on one contiguous
//! block at a time, and blocks go to threads independently.
//!
//! # Files
//!
//! * `phi.rs`: [`Phi`], one cluster's Φ in `f64` (applied to a deviation, bounded over a box);
//! * `store.rs`: [`PhiStore`], Φ of every cluster slot in `f32` lane blocks ([`PhiBlock`],
//!   [`TidalBlock`]), and its passes over the blocks;
//! * `advance.rs`: the per-block kernels those passes run (the drag, drag-and-shear and
//!   turbulent updates, the variational kick) and the Jacobians on lanes;
//! * `lanes.rs`: [`LANES`] and whole-lane arithmetic.

mod advance;
mod lanes;
mod phi;
mod store;

pub use lanes::LANES;
pub use phi::{position_bounds, row_range, Phi};
pub(crate) use store::BlockProbe;
pub use store::{PhiBlock, PhiStore, TidalBlock, WindJacobianBlock};

use crate::dynamics::field::FieldForces;
use crate::error::SlodError;

/// Which motion model clusters use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MotionModel {
    /// The paper's: members keep their offsets from the centre (lazy Δp/Δv).
    Rigid,
    /// First order: members follow the centre's linearised flow Φ.
    #[default]
    Linear,
}

impl std::str::FromStr for MotionModel {
    type Err = SlodError;
    fn from_str(s: &str) -> Result<Self, SlodError> {
        match s {
            "rigid" => Ok(MotionModel::Rigid),
            "linear" => Ok(MotionModel::Linear),
            _ => Err(SlodError::BadChoice {
                name: "model",
                value: s.to_string(),
                choices: "rigid, linear",
            }),
        }
    }
}

impl std::fmt::Display for MotionModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            MotionModel::Rigid => "rigid",
            MotionModel::Linear => "linear",
        })
    }
}

/// When a linear cluster splits (see [`crate::tree::rules`]'s module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SplitRule {
    /// When the estimated second-order position error passes the ROI's tolerance.
    #[default]
    Error,
    /// When the members' current extent passes twice the ROI's breadth.
    Extent,
}

impl std::str::FromStr for SplitRule {
    type Err = SlodError;
    fn from_str(s: &str) -> Result<Self, SlodError> {
        match s {
            "error" => Ok(SplitRule::Error),
            "extent" => Ok(SplitRule::Extent),
            _ => Err(SlodError::BadChoice {
                name: "split rule",
                value: s.to_string(),
                choices: "error, extent",
            }),
        }
    }
}

/// Which parts of Φ vary under the forces present (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum PhiShape {
    /// Rigid clusters: Φ is the identity (offsets never change).
    #[default]
    Identity,
    /// Uniform acceleration: `Φ = [[I, τI], [0, I]]`, nothing stored.
    Drift,
    /// Drag without wind shear: `P` and `V` stored.
    Drag,
    /// Drag with a height-dependent wind: the height columns of `X` and `Y`, `P` and `V`
    /// stored.
    DragShear,
    /// Drag in a turbulent wind ([`crate::dynamics::turbulence`]): all of Φ (36 numbers).
    DragTurbulent,
    /// Self-gravity (N-body): all of Φ (36 numbers), advanced by the variational
    /// kick-drift-kick with each centre's tidal tensor (see [`crate::system::nbody`]).
    Tidal,
}

impl PhiShape {
    /// The shape for a model under some field forces.
    pub fn of(model: MotionModel, forces: &FieldForces) -> Self {
        match (model, forces.drag) {
            (MotionModel::Rigid, _) => PhiShape::Identity,
            (MotionModel::Linear, None) => PhiShape::Drift,
            (MotionModel::Linear, Some(_)) if forces.turbulence.is_some() => {
                PhiShape::DragTurbulent
            }
            (MotionModel::Linear, Some(_)) => match forces.wind {
                Some(w) if w.shear != glam::Vec3::ZERO => PhiShape::DragShear,
                _ => PhiShape::Drag,
            },
        }
    }

    /// The shape for a model under self-gravity.
    pub fn of_gravity(model: MotionModel) -> Self {
        match model {
            MotionModel::Rigid => PhiShape::Identity,
            MotionModel::Linear => PhiShape::Tidal,
        }
    }

    /// True when Φ is stored and advanced per cluster.
    pub fn stored(self) -> bool {
        matches!(
            self,
            PhiShape::Drag | PhiShape::DragShear | PhiShape::DragTurbulent | PhiShape::Tidal
        )
    }

    /// True when all 36 numbers of Φ vary, so the full `X` and `Y` are stored too
    /// ([`TidalBlock`]).
    pub fn full(self) -> bool {
        matches!(self, PhiShape::DragTurbulent | PhiShape::Tidal)
    }
}

/// Φ of a cluster whose centre starts at `(p, v)` at time 0 and takes `steps` steps of `dt`
/// under `forces`: the same update the clusters' blocks get, for one cluster (tests compare it with
/// finite differences of the integrator; a user can inspect how a spray spreads).
///
/// ```
/// use slod::dynamics::field::FieldForces;
/// use slod::motion::flow;
/// use glam::Vec3;
/// let gravity = FieldForces::new(Vec3::new(0.0, -9.81, 0.0), None, None).unwrap();
/// let phi = flow(&gravity, [0.0; 3], [1.0, 5.0, 0.0], 0.01, 100);
/// // Free flight: a velocity deviation becomes a position deviation 1 s later.
/// assert!((phi.p[0][0] - 1.0).abs() < 1e-9);
/// ```
pub fn flow(forces: &FieldForces, p: [f64; 3], v: [f64; 3], dt: f64, steps: usize) -> Phi {
    let shape = PhiShape::of(MotionModel::Linear, forces);
    let mut store = PhiStore::default();
    store.push(shape, 0);
    let (mut centre, mut velocity) = (p.map(|x| vec![x]), v.map(|x| vec![x]));
    let drag = forces.shape();
    for step in 0..steps {
        let t = dt * step as f64;
        let (k32, k64) = (forces.kernel_at::<f32>(t), forces.kernel_at::<f64>(t));
        if shape == PhiShape::DragTurbulent {
            // Φ and the centre together, as the clusters advance.
            let every = forces.jacobian_every(dt as f32);
            store.advance_turbulent(
                &k32,
                &k64,
                &mut centre,
                &mut velocity,
                dt,
                (step as u64, t),
                (every, forces.wind_reach()),
                None,
            );
            continue;
        }
        store.advance(shape, &k32, &centre, &velocity, dt);
        let [cx, cy, cz] = &mut centre;
        let [vx, vy, vz] = &mut velocity;
        k64.advance_all_portable(drag, [cx, cy, cz, vx, vy, vz], dt);
    }
    store.get(shape, 0, dt * steps as f64)
}
