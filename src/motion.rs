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

use crate::dynamics::field::{FieldForces, Kernel};
use crate::dynamics::noise::Lane;
use crate::dynamics::turbulence::TurbulenceKernel;
use crate::dynamics::{vectorised, PAR_MIN, TURBULENT_PAR_MIN};
use crate::error::SlodError;
use rayon::prelude::*;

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

/// One cluster's Φ in `f64`: `[[I + X, P], [Y, V]]` (under the field forces only the height
/// columns of `X` and `Y` are non-zero; under gravity all of it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phi {
    /// Position–position block less the identity, row-major.
    pub x: [[f64; 3]; 3],
    /// Velocity–position block.
    pub y: [[f64; 3]; 3],
    /// Position–velocity block.
    pub p: [[f64; 3]; 3],
    /// Velocity–velocity block.
    pub v: [[f64; 3]; 3],
    /// `X` and `Y` may be non-zero outside their height columns (self-gravity); when `false`
    /// [`Phi::apply`] skips the products that are zero (the same bits, a third fewer
    /// multiplications: members are rebased through it on every membership change).
    pub full: bool,
}

const I3: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

impl Phi {
    /// The identity: rigid motion.
    pub const IDENTITY: Phi = Phi {
        x: [[0.0; 3]; 3],
        y: [[0.0; 3]; 3],
        p: [[0.0; 3]; 3],
        v: I3,
        full: false,
    };

    /// Free flight for time τ: `[[I, τI], [0, I]]`.
    pub fn drift(tau: f64) -> Phi {
        Phi {
            p: [[tau, 0.0, 0.0], [0.0, tau, 0.0], [0.0, 0.0, tau]],
            ..Phi::IDENTITY
        }
    }

    /// `Φ·δ` for a deviation `δ = (position, velocity)`.
    #[inline]
    pub fn apply(&self, d: [f64; 6]) -> [f64; 6] {
        let mut out = [0.0; 6];
        if !self.full {
            for a in 0..3 {
                let (p, v) = (self.p[a], self.v[a]);
                out[a] = d[a] + self.x[a][1] * d[1] + p[0] * d[3] + p[1] * d[4] + p[2] * d[5];
                out[3 + a] = self.y[a][1] * d[1] + v[0] * d[3] + v[1] * d[4] + v[2] * d[5];
            }
            return out;
        }
        for a in 0..3 {
            let (x, y, p, v) = (self.x[a], self.y[a], self.p[a], self.v[a]);
            out[a] = d[a]
                + x[0] * d[0]
                + x[1] * d[1]
                + x[2] * d[2]
                + p[0] * d[3]
                + p[1] * d[4]
                + p[2] * d[5];
            out[3 + a] =
                y[0] * d[0] + y[1] * d[1] + y[2] * d[2] + v[0] * d[3] + v[1] * d[4] + v[2] * d[5];
        }
        out
    }

    /// Row `r` of Φ as a dense 6-vector.
    #[inline]
    pub fn row(&self, r: usize) -> [f64; 6] {
        let (a, pos) = (r % 3, r < 3);
        let mut row = [0.0; 6];
        if pos {
            row[..3].copy_from_slice(&self.x[a]);
            row[a] += 1.0;
            row[3..].copy_from_slice(&self.p[a]);
        } else {
            row[..3].copy_from_slice(&self.y[a]);
            row[3..].copy_from_slice(&self.v[a]);
        }
        row
    }

    /// The smallest and largest of the position rows of `Φ·δ` over the box `lo ≤ δ ≤ hi`
    /// (interval arithmetic, exact for a box: each row is linear, so its extremes are at
    /// corners chosen per term).
    pub fn bound(&self, lo: [f64; 6], hi: [f64; 6]) -> ([f64; 3], [f64; 3]) {
        let mut out_lo = [0.0; 3];
        let mut out_hi = [0.0; 3];
        for r in 0..3 {
            let row = self.row(r);
            for j in 0..6 {
                let (a, b) = (row[j] * lo[j], row[j] * hi[j]);
                out_lo[r] += a.min(b);
                out_hi[r] += a.max(b);
            }
        }
        (out_lo, out_hi)
    }
}

/// Φ of [`LANES`] consecutive cluster slots, each entry a lane array: one contiguous block,
/// so the update streams (one memory stream instead of 24 columns) and splits across
/// threads by blocks.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PhiBlock {
    /// Height column of the position–position block, less the identity (field forces).
    pub x: [Lanes; 3],
    /// Height column of the velocity–position block (field forces).
    pub y: [Lanes; 3],
    /// Position–velocity block, row-major.
    pub p: [Lanes; 9],
    /// Velocity–velocity block, row-major.
    pub v: [Lanes; 9],
}

impl PhiBlock {
    const IDENTITY: PhiBlock = PhiBlock {
        x: [[0.0; LANES]; 3],
        y: [[0.0; LANES]; 3],
        p: [[0.0; LANES]; 9],
        v: [
            [1.0; LANES],
            [0.0; LANES],
            [0.0; LANES],
            [0.0; LANES],
            [1.0; LANES],
            [0.0; LANES],
            [0.0; LANES],
            [0.0; LANES],
            [1.0; LANES],
        ],
    };
}

/// The full position–position and velocity–position blocks of [`LANES`] slots under
/// self-gravity ([`PhiShape::Tidal`]) or turbulence ([`PhiShape::DragTurbulent`]), kept apart from [`PhiBlock`] so that the field shapes'
/// blocks stay 24 lane arrays (measured: with all 36 in one block the large fountain's cull
/// phase, which reads Φ of every cluster, was 11 % slower).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TidalBlock {
    /// Position–position block less the identity, row-major.
    pub x: [Lanes; 9],
    /// Velocity–position block, row-major.
    pub y: [Lanes; 9],
}

impl TidalBlock {
    const ZERO: TidalBlock = TidalBlock {
        x: [[0.0; LANES]; 9],
        y: [[0.0; LANES]; 9],
    };
}

/// Φ of every cluster slot, in `f32` blocks of [`LANES`] slots (see the module docs); empty
/// unless the shape stores Φ.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct PhiStore {
    /// Slot `c` is lane `c % LANES` of block `c / LANES`.
    pub blocks: Vec<PhiBlock>,
    /// Under [`PhiShape::Tidal`] and [`PhiShape::DragTurbulent`], the same slots' full `X` and
    /// `Y` (empty otherwise).
    pub tidal: Vec<TidalBlock>,
}

impl PhiStore {
    /// Adds a slot (slot number `slot`) holding the identity.
    pub(crate) fn push(&mut self, shape: PhiShape, slot: usize) {
        if shape.stored() && slot.is_multiple_of(LANES) {
            self.blocks.push(PhiBlock::IDENTITY);
            if shape.full() {
                self.tidal.push(TidalBlock::ZERO);
            }
        }
    }

    /// Resets slot `c` to the identity.
    #[inline]
    pub(crate) fn reset(&mut self, shape: PhiShape, c: usize) {
        if !shape.stored() {
            return;
        }
        let (b, l) = (&mut self.blocks[c / LANES], c % LANES);
        for k in 0..9 {
            b.p[k][l] = 0.0;
            b.v[k][l] = if k % 4 == 0 { 1.0 } else { 0.0 };
        }
        for a in 0..3 {
            b.x[a][l] = 0.0;
            b.y[a][l] = 0.0;
        }
        if shape.full() {
            let t = &mut self.tidal[c / LANES];
            for k in 0..9 {
                t.x[k][l] = 0.0;
                t.y[k][l] = 0.0;
            }
        }
    }

    /// Φ of slot `c`, `tau` after its rebase.
    #[inline]
    pub fn get(&self, shape: PhiShape, c: usize, tau: f64) -> Phi {
        match shape {
            PhiShape::Identity => Phi::IDENTITY,
            PhiShape::Drift => Phi::drift(tau),
            PhiShape::Drag | PhiShape::DragShear | PhiShape::DragTurbulent | PhiShape::Tidal => {
                let (b, l) = (&self.blocks[c / LANES], c % LANES);
                let m = |e: &[Lanes; 9]| -> [[f64; 3]; 3] {
                    std::array::from_fn(|r| std::array::from_fn(|k| f64::from(e[3 * r + k][l])))
                };
                let mut phi = Phi {
                    p: m(&b.p),
                    v: m(&b.v),
                    ..Phi::IDENTITY
                };
                match shape {
                    // Only the height column is ever non-zero: read those three entries.
                    PhiShape::DragShear => {
                        for r in 0..3 {
                            phi.x[r][1] = f64::from(b.x[r][l]);
                            phi.y[r][1] = f64::from(b.y[r][l]);
                        }
                    }
                    PhiShape::Tidal | PhiShape::DragTurbulent => {
                        let t = &self.tidal[c / LANES];
                        phi.x = m(&t.x);
                        phi.y = m(&t.y);
                        phi.full = true;
                    }
                    _ => {}
                }
                phi
            }
        }
    }

    /// Advances every slot's Φ by the Jacobian of one integrator step at its centre's state
    /// *before* the step (`centre`, `velocity`). Blocks are independent: in parallel above
    /// [`PAR_MIN`] slots, each block's update a handful of whole-lane vector operations.
    pub(crate) fn advance(
        &mut self,
        shape: PhiShape,
        kernel: &Kernel<f32>,
        centre: &[Vec<f64>; 3],
        velocity: &[Vec<f64>; 3],
        dt: f64,
    ) {
        let dt = dt as f32;
        let n = centre[0].len();
        let run = |(k, b): (usize, &mut PhiBlock)| {
            let start = k * LANES;
            let m = LANES.min(n - start);
            match shape {
                PhiShape::Drag => vectorised(
                    #[inline(always)]
                    || advance_block::<false>(b, kernel, centre, velocity, start, m, dt),
                ),
                PhiShape::DragShear => vectorised(
                    #[inline(always)]
                    || advance_block::<true>(b, kernel, centre, velocity, start, m, dt),
                ),
                PhiShape::Identity
                | PhiShape::Drift
                | PhiShape::DragTurbulent
                | PhiShape::Tidal => {}
            }
        };
        if !matches!(shape, PhiShape::Drag | PhiShape::DragShear) {
            return;
        }
        if n < PAR_MIN {
            self.blocks.iter_mut().enumerate().for_each(run);
        } else {
            self.blocks.par_iter_mut().enumerate().for_each(run);
        }
    }
    /// Under turbulence ([`PhiShape::DragTurbulent`]): advances every slot's Φ as
    /// [`PhiStore::advance`] does and then the centres themselves, with the wind that Φ's
    /// update evaluated at each centre (the noise is most of a cluster-step's cost: evaluated
    /// once, not again by the centres' kernel). The wind is evaluated at the centre rounded to
    /// `f32`, as the particles' kernel evaluates it; the centre's step is in `f64`. Blocks are
    /// independent: in parallel above [`TURBULENT_PAR_MIN`] slots.
    pub(crate) fn advance_turbulent(
        &mut self,
        kernel: &Kernel<f32>,
        centre_kernel: &Kernel<f64>,
        centre: &mut [Vec<f64>; 3],
        velocity: &mut [Vec<f64>; 3],
        dt: f64,
    ) {
        let Some(tk) = kernel.turbulence.as_ref() else {
            return;
        };
        let n = centre[0].len();
        let [cx, cy, cz] = centre;
        let [vx, vy, vz] = velocity;
        // One work item per Φ block: its eight slots' centre and velocity lanes.
        let slots = cx
            .chunks_mut(LANES)
            .zip(cy.chunks_mut(LANES))
            .zip(cz.chunks_mut(LANES))
            .zip(vx.chunks_mut(LANES))
            .zip(vy.chunks_mut(LANES))
            .zip(vz.chunks_mut(LANES))
            .map(|(((((x, y), z), u), v), w)| [x, y, z, u, v, w]);
        let run = |((b, t), s): ((&mut PhiBlock, &mut TidalBlock), [&mut [f64]; 6])| {
            vectorised(
                #[inline(always)]
                || advance_block_turbulent(b, t, kernel, centre_kernel, tk, s, dt),
            )
        };
        let items: Vec<_> = self
            .blocks
            .iter_mut()
            .zip(self.tidal.iter_mut())
            .zip(slots)
            .collect();
        if n < TURBULENT_PAR_MIN {
            items.into_iter().for_each(run);
        } else {
            items.into_par_iter().for_each(run);
        }
    }

    /// The variational half-kick of [`PhiShape::Tidal`]: with each slot's tidal tensor `T`
    /// (components xx, yy, zz, xy, xz, yz per slot, [`crate::dynamics::gravity::tidal`]),
    /// `Y += h·T·(I + X)` and `V += h·T·P`, the derivative of `v += h·a(x)`.
    pub(crate) fn kick(&mut self, tidal: &[Vec<f64>; 6], h: f64) {
        let n = tidal[0].len();
        let h = h as f32;
        let run = |(k, (b, t)): (usize, (&mut PhiBlock, &mut TidalBlock))| {
            let start = k * LANES;
            let m = LANES.min(n.saturating_sub(start));
            vectorised(
                #[inline(always)]
                || kick_block(b, t, tidal, start, m, h),
            )
        };
        if n < PAR_MIN {
            self.blocks
                .iter_mut()
                .zip(self.tidal.iter_mut())
                .enumerate()
                .for_each(run);
        } else {
            self.blocks
                .par_iter_mut()
                .zip(self.tidal.par_iter_mut())
                .enumerate()
                .for_each(run);
        }
    }

    /// The variational drift of [`PhiShape::Tidal`]: `X += dt·Y`, `P += dt·V`, the derivative
    /// of `x += dt·v`.
    pub(crate) fn drift(&mut self, dt: f64) {
        let dt = dt as f32;
        let run = |(b, t): (&mut PhiBlock, &mut TidalBlock)| {
            vectorised(
                #[inline(always)]
                || {
                    for k in 0..9 {
                        t.x[k] = add(t.x[k], scale(dt, t.y[k]));
                        b.p[k] = add(b.p[k], scale(dt, b.v[k]));
                    }
                },
            )
        };
        if self.blocks.len() * LANES < PAR_MIN {
            self.blocks
                .iter_mut()
                .zip(self.tidal.iter_mut())
                .for_each(run);
        } else {
            self.blocks
                .par_iter_mut()
                .zip(self.tidal.par_iter_mut())
                .for_each(run);
        }
    }
}

/// [`PhiStore::kick`] on one block (tail lanes past `m` get `T = 0`: unchanged).
#[inline(always)]
fn kick_block(
    b: &mut PhiBlock,
    tb: &mut TidalBlock,
    tidal: &[Vec<f64>; 6],
    start: usize,
    m: usize,
    h: f32,
) {
    let mut t = [[0.0f32; LANES]; 6];
    if m == 0 {
        return;
    }
    for (c, tc) in t.iter_mut().enumerate() {
        for (l, v) in tidal[c][start..start + m].iter().enumerate() {
            tc[l] = h * *v as f32;
        }
    }
    // h·T as a row-major 3×3 of lane arrays.
    let ht = [t[0], t[3], t[4], t[3], t[1], t[5], t[4], t[5], t[2]];
    let (xm, pm) = (tb.x, b.p);
    for row in 0..3 {
        for k in 0..3 {
            // (h·T·(I + X))[row][k] = h·T[row][k] + Σ_j h·T[row][j]·X[j][k].
            let mut dy = splat(0.0);
            let mut dv = splat(0.0);
            for j in 0..3 {
                dy = add(dy, mul(ht[3 * row + j], xm[3 * j + k]));
                dv = add(dv, mul(ht[3 * row + j], pm[3 * j + k]));
            }
            dy = add(dy, ht[3 * row + k]);
            tb.y[3 * row + k] = add(tb.y[3 * row + k], dy);
            b.v[3 * row + k] = add(b.v[3 * row + k], dv);
        }
    }
}

/// Advances one block of Φ: lanes `0..m` are slots `start..start + m` (the tail lanes of the
/// last block advance too, from a state at rest: harmless, and no branch).
#[inline(always)]
fn advance_block<const SHEAR: bool>(
    b: &mut PhiBlock,
    kernel: &Kernel<f32>,
    centre: &[Vec<f64>; 3],
    velocity: &[Vec<f64>; 3],
    start: usize,
    m: usize,
    dt: f32,
) {
    let mut pos = [[0.0f32; LANES]; 3];
    let mut vel = [[0.0f32; LANES]; 3];
    for a in 0..3 {
        let (c, v) = (&centre[a][start..start + m], &velocity[a][start..start + m]);
        for l in 0..m {
            pos[a][l] = c[l] as f32;
            vel[a][l] = v[l] as f32;
        }
    }
    let (a, c) = jacobian_lanes::<SHEAR>(kernel, &pos, &vel, dt);
    // V' = c ⊗ P[y,:] + A·V, P' = P + dt·V'; y' = (1 + x_y)·c + A·y, x' = x + dt·y'.
    // Every operation is on whole lane arrays: one vector instruction each.
    let (pm, vm) = (b.p, b.v);
    for row in 0..3 {
        for k in 0..3 {
            let mut s = add(
                add(mul(a[row][0], vm[k]), mul(a[row][1], vm[3 + k])),
                mul(a[row][2], vm[6 + k]),
            );
            if SHEAR {
                s = add(s, mul(c[row], pm[3 + k]));
            }
            b.v[3 * row + k] = s;
            b.p[3 * row + k] = add(pm[3 * row + k], scale(dt, s));
        }
    }
    if SHEAR {
        let (xs, ys) = (b.x, b.y);
        let one_x = add(splat(1.0), xs[1]);
        for row in 0..3 {
            let y = add(
                mul(one_x, c[row]),
                add(
                    add(mul(a[row][0], ys[0]), mul(a[row][1], ys[1])),
                    mul(a[row][2], ys[2]),
                ),
            );
            b.y[row] = y;
            b.x[row] = add(xs[row], scale(dt, y));
        }
    }
}

/// [`PhiStore::advance_turbulent`] on one block: lanes `0..m` are the slots of `s` (centre
/// xyz, velocity xyz; the tail lanes of the last block advance from the origin at rest,
/// harmless and branch-free). The wind and its Jacobian `W` at each lane's centre (the noise
/// with Hessians, SIMD across the lanes), then `A`, `C = (I − A)·W` and `J·Φ` as whole-lane
/// operations, then the centres' `f64` step toward that wind. [`Kernel::jacobian_turbulent`]
/// is the scalar reference (`tests/turbulence.rs`).
#[inline(always)]
fn advance_block_turbulent(
    b: &mut PhiBlock,
    tb: &mut TidalBlock,
    kernel: &Kernel<f32>,
    centre_kernel: &Kernel<f64>,
    tk: &TurbulenceKernel<f32>,
    s: [&mut [f64]; 6],
    dt64: f64,
) {
    let dt = dt64 as f32;
    let m = s[0].len();
    let mut pos = [[0.0f32; LANES]; 3];
    let mut vel = [[0.0f32; LANES]; 3];
    for a in 0..3 {
        for l in 0..m {
            pos[a][l] = s[a][l] as f32;
            vel[a][l] = s[3 + a][l] as f32;
        }
    }
    let (wl, wjl) = kernel.turbulent_air::<true>(tk, &pos.map(Lane));
    let w = wl.map(|x| x.0);
    let wj = wjl.map(|r| r.map(|x| x.0));
    // The centres' step (the kernel's drag step, in f64) toward the wind just evaluated.
    let [px, py, pz, vx, vy, vz] = s;
    for l in 0..m {
        let mut p = [px[l], py[l], pz[l]];
        let mut v = [vx[l], vy[l], vz[l]];
        let wind = [w[0][l], w[1][l], w[2][l]].map(f64::from);
        centre_kernel.drag_step_toward(wind, &mut p, &mut v, dt64);
        (px[l], py[l], pz[l]) = (p[0], p[1], p[2]);
        (vx[l], vy[l], vz[l]) = (v[0], v[1], v[2]);
    }
    let u: [Lanes; 3] = std::array::from_fn(|a| sub(vel[a], w[a]));
    let a = slip_jacobian_lanes(kernel, u, dt);
    // C = W − A·W.
    let c: [[Lanes; 3]; 3] = std::array::from_fn(|r| {
        std::array::from_fn(|k| {
            let mut x = wj[r][k];
            for j in 0..3 {
                x = sub(x, mul(a[r][j], wj[j][k]));
            }
            x
        })
    });
    // Y' = C·(I + X) + A·Y, V' = C·P + A·V, X' = X + dt·Y', P' = P + dt·V'.
    let (xm, ym, pm, vm) = (tb.x, tb.y, b.p, b.v);
    for row in 0..3 {
        for k in 0..3 {
            let mut y = c[row][k];
            let mut v = splat(0.0);
            for j in 0..3 {
                y = add(y, mul(c[row][j], xm[3 * j + k]));
                y = add(y, mul(a[row][j], ym[3 * j + k]));
                v = add(v, mul(c[row][j], pm[3 * j + k]));
                v = add(v, mul(a[row][j], vm[3 * j + k]));
            }
            tb.y[3 * row + k] = y;
            b.v[3 * row + k] = v;
            tb.x[3 * row + k] = add(xm[3 * row + k], scale(dt, y));
            b.p[3 * row + k] = add(pm[3 * row + k], scale(dt, v));
        }
    }
}

/// Slots advanced together by [`PhiStore`]'s update: eight `f32` lanes (one AVX2 register).
pub const LANES: usize = 8;

type Lanes = [f32; LANES];

#[inline(always)]
fn splat(x: f32) -> Lanes {
    [x; LANES]
}

#[inline(always)]
fn add(a: Lanes, b: Lanes) -> Lanes {
    std::array::from_fn(|l| a[l] + b[l])
}

#[inline(always)]
fn sub(a: Lanes, b: Lanes) -> Lanes {
    std::array::from_fn(|l| a[l] - b[l])
}

#[inline(always)]
fn mul(a: Lanes, b: Lanes) -> Lanes {
    std::array::from_fn(|l| a[l] * b[l])
}

#[inline(always)]
fn scale(x: f32, a: Lanes) -> Lanes {
    std::array::from_fn(|l| x * a[l])
}

/// `A = ∂v'/∂v` of one drag step per lane, from the slip `u` (velocity less the air's): the
/// lane twin of `Kernel::slip_jacobian`, shared by the drag-and-shear and turbulent Φ updates.
#[inline(always)]
fn slip_jacobian_lanes(kernel: &Kernel<f32>, u: [Lanes; 3], dt: f32) -> [[Lanes; 3]; 3] {
    let s: Lanes =
        std::array::from_fn(|l| (u[0][l] * u[0][l] + u[1][l] * u[1][l] + u[2][l] * u[2][l]).sqrt());
    let kdt = kernel.k * dt;
    let inv: Lanes = std::array::from_fn(|l| 1.0 / (1.0 + kdt * s[l]));
    let f: Lanes = std::array::from_fn(|l| if s[l] > 0.0 { inv[l] * kdt / s[l] } else { 0.0 });
    let q: [Lanes; 3] = std::array::from_fn(|a| add(u[a], splat(kernel.g[a] * dt)));
    std::array::from_fn(|r| {
        std::array::from_fn(|k| {
            let id = if r == k { 1.0 } else { 0.0 };
            std::array::from_fn(|l| inv[l] * (id - f[l] * q[r][l] * u[k][l]))
        })
    })
}

/// [`Kernel::jacobian`] on [`LANES`] states at once, as whole-lane operations (the scalar
/// version is the reference; `tests/motion.rs` checks that they agree).
#[inline(always)]
fn jacobian_lanes<const SHEAR: bool>(
    kernel: &Kernel<f32>,
    pos: &[Lanes; 3],
    vel: &[Lanes; 3],
    dt: f32,
) -> ([[Lanes; 3]; 3], [Lanes; 3]) {
    let w: [Lanes; 3] = std::array::from_fn(|a| {
        add(
            splat(kernel.wind_base[a]),
            scale(kernel.wind_shear[a], pos[1]),
        )
    });
    let u: [Lanes; 3] = std::array::from_fn(|a| sub(vel[a], w[a]));
    let a = slip_jacobian_lanes(kernel, u, dt);
    let c: [Lanes; 3] = if SHEAR {
        std::array::from_fn(|r| {
            let mut s = splat(kernel.wind_shear[r]);
            for (&wk, &ark) in kernel.wind_shear.iter().zip(&a[r]) {
                s = sub(s, scale(wk, ark));
            }
            s
        })
    } else {
        [splat(0.0); 3]
    };
    (a, c)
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
            store.advance_turbulent(&k32, &k64, &mut centre, &mut velocity, dt);
            continue;
        }
        store.advance(shape, &k32, &centre, &velocity, dt);
        let [cx, cy, cz] = &mut centre;
        let [vx, vy, vz] = &mut velocity;
        k64.advance_all_portable(drag, [cx, cy, cz, vx, vy, vz], dt);
    }
    store.get(shape, 0, dt * steps as f64)
}
