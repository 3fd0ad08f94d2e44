//! Self-gravity for N-body systems (§3: the galaxy's force model), G = 1, Plummer softening:
//! `a_i = Σ_j m_j (x_j − x_i) / (|x_j − x_i|² + ε²)^{3/2}`.
//!
//! Two solvers behind one interface, [`Gravity`]: [`DirectSum`] (`f64`, exact, O(N²)) and
//! [`BarnesHut`] (octree, O(N log N), the paper's reference \[1\]). Both take bodies as
//! [`Bodies`] (`f64` structure of arrays: particles in the no-SLOD run, cluster centres under
//! SLOD) and both support the mass partition of §6.1: heavy bodies may bypass the light ones.

pub mod barnes_hut;
pub mod direct;
pub mod kernel;
pub mod tidal;

pub use barnes_hut::{BarnesHut, BuildStats, ForceStats};
pub use direct::DirectSum;
pub use tidal::{TidalOut, TIDAL};

use crate::error::{Result, SlodError};
use crate::system::timings::ms;
use std::time::Instant;

/// Point masses: positions per axis and masses, all of one length.
#[derive(Debug, Clone, Copy)]
pub struct Bodies<'a> {
    /// Positions per axis.
    pub pos: [&'a [f64]; 3],
    /// Masses (≥ 0).
    pub mass: &'a [f64],
}

impl<'a> Bodies<'a> {
    /// Bodies from positions and masses (checked when a solver runs).
    pub fn new(pos: [&'a [f64]; 3], mass: &'a [f64]) -> Self {
        Self { pos, mass }
    }

    /// Number of bodies.
    pub fn len(&self) -> usize {
        self.mass.len()
    }

    /// No bodies.
    pub fn is_empty(&self) -> bool {
        self.mass.is_empty()
    }
}

pub(crate) fn check_softening(eps: f64) -> Result<()> {
    if eps.is_finite() && eps >= 0.0 {
        Ok(())
    } else {
        Err(SlodError::BadParameter {
            name: "softening",
            value: eps,
            why: "the softening length must be finite and >= 0",
        })
    }
}

pub(crate) fn check_positions(pos: [&[f64]; 3]) -> Result<()> {
    for (a, name) in ["x", "y", "z"].into_iter().enumerate() {
        if pos[a].len() != pos[0].len() {
            return Err(SlodError::BadParameter {
                name: "body positions",
                value: pos[a].len() as f64,
                why: "every axis must have one value per body",
            });
        }
        if let Some(&v) = pos[a].iter().find(|v| !v.is_finite()) {
            return Err(SlodError::NonFinite {
                what: "body position",
                component: name,
                value: v as f32,
            });
        }
    }
    Ok(())
}

/// Tidal outputs: one finite `h² >= 0` per target, and one `wanted` flag per target when
/// given.
pub(crate) fn check_smoothing(t: Option<&TidalOut>, n: usize) -> Result<()> {
    let Some(t) = t else { return Ok(()) };
    if t.smoothing2.len() != n {
        return Err(SlodError::BadParameter {
            name: "tidal smoothing",
            value: t.smoothing2.len() as f64,
            why: "there must be one smoothing length per target",
        });
    }
    if let Some(w) = t.wanted.filter(|w| w.len() != n) {
        return Err(SlodError::BadParameter {
            name: "tidal wanted flags",
            value: w.len() as f64,
            why: "there must be one wanted flag per target",
        });
    }
    match t.smoothing2.iter().find(|h| !(h.is_finite() && **h >= 0.0)) {
        Some(&h) => Err(SlodError::BadParameter {
            name: "tidal smoothing",
            value: h,
            why: "smoothing lengths² must be finite and >= 0",
        }),
        None => Ok(()),
    }
}

pub(crate) fn check_bodies(b: &Bodies) -> Result<()> {
    check_positions(b.pos)?;
    if b.pos[0].len() != b.mass.len() {
        return Err(SlodError::BadParameter {
            name: "body masses",
            value: b.mass.len() as f64,
            why: "there must be one mass per body",
        });
    }
    if let Some(&m) = b.mass.iter().find(|m| !(m.is_finite() && **m >= 0.0)) {
        return Err(SlodError::NegativeMass(m as f32));
    }
    Ok(())
}

/// The stats of a direct-sum evaluation `f` (no tree to build): its interactions and time.
fn timed(f: impl FnOnce() -> Result<u64>) -> Result<ForceStats> {
    let t = Instant::now();
    let interactions = f()?;
    Ok(ForceStats {
        interactions,
        build_ms: 0.0,
        force_ms: ms(t),
    })
}

/// Either solver, for code that lets the user choose.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub enum Gravity {
    /// Direct summation.
    Direct(DirectSum),
    /// Barnes-Hut.
    BarnesHut(BarnesHut),
}

impl Gravity {
    /// Accelerations of every body from every body, into `acc` (resized).
    pub fn accelerations(&mut self, bodies: Bodies, acc: &mut [Vec<f64>; 3]) -> Result<ForceStats> {
        self.accelerations_tidal(bodies, acc, None)
    }

    /// [`Self::accelerations`], and the tidal tensors ([`tidal`]) into `tidal` when given.
    pub fn accelerations_tidal(
        &mut self,
        bodies: Bodies,
        acc: &mut [Vec<f64>; 3],
        tidal: Option<TidalOut>,
    ) -> Result<ForceStats> {
        match self {
            Self::Direct(d) => timed(|| d.accelerations_tidal(bodies, acc, tidal)),
            Self::BarnesHut(b) => b.accelerations_tidal(bodies, acc, tidal),
        }
    }

    /// The mass-partitioned evaluation of §6.1 (see
    /// [`BarnesHut::accelerations_partitioned`]).
    pub fn accelerations_partitioned(
        &mut self,
        heavy: Bodies,
        light: Bodies,
        bypass: bool,
        acc_heavy: &mut [Vec<f64>; 3],
        acc_light: &mut [Vec<f64>; 3],
    ) -> Result<ForceStats> {
        self.accelerations_partitioned_tidal(heavy, light, bypass, acc_heavy, acc_light, None)
    }

    /// [`Self::accelerations_partitioned`], and the heavy and light bodies' tidal tensors
    /// when given.
    #[allow(clippy::too_many_arguments)]
    pub fn accelerations_partitioned_tidal(
        &mut self,
        heavy: Bodies,
        light: Bodies,
        bypass: bool,
        acc_heavy: &mut [Vec<f64>; 3],
        acc_light: &mut [Vec<f64>; 3],
        tidal: Option<(TidalOut, TidalOut)>,
    ) -> Result<ForceStats> {
        match self {
            Self::Direct(d) => timed(|| {
                // Direct sum over the union, built once: heavy bodies first.
                let all: [Vec<f64>; 3] =
                    std::array::from_fn(|a| [heavy.pos[a], light.pos[a]].concat());
                let all_m = [heavy.mass, light.mass].concat();
                let all_b = Bodies::new([&all[0], &all[1], &all[2]], &all_m);
                let (th, tl) = match tidal {
                    Some((h, l)) => (Some(h), Some(l)),
                    None => (None, None),
                };
                let heavy_sources = if bypass { heavy } else { all_b };
                let n = d.accelerations_from_tidal(heavy.pos, heavy_sources, acc_heavy, th)?;
                Ok(n + d.accelerations_from_tidal(light.pos, all_b, acc_light, tl)?)
            }),
            Self::BarnesHut(b) => {
                b.accelerations_partitioned_tidal(heavy, light, bypass, acc_heavy, acc_light, tidal)
            }
        }
    }

    /// Potential energy of the bodies with this solver's approximation.
    pub fn potential_energy(&mut self, bodies: Bodies) -> Result<f64> {
        match self {
            Self::Direct(d) => d.potential_energy(bodies),
            Self::BarnesHut(b) => b.potential_energy(bodies),
        }
    }

    /// Softening length ε.
    pub fn softening(&self) -> f64 {
        match self {
            Self::Direct(d) => d.softening,
            Self::BarnesHut(b) => b.softening(),
        }
    }
}
