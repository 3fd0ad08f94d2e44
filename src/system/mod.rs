//! The engines, and the one interface an application drives them through.
//!
//! Four engines run the two kinds of particle system of the paper (§3):
//!
//! | | field system (the fountain, §6.1) | N-body system (the galaxy, §6.2) |
//! |---|---|---|
//! | SLOD | [`SlodSim`] ([`field`]) | [`SlodNbody`] ([`nbody`]) |
//! | every particle | [`BaselineSim`] ([`field_baseline`]) | [`NbodyBaseline`] ([`nbody_baseline`]) |
//!
//! All four implement [`Simulation`]: step with a validated `dt`, read positions and
//! velocities in three layouts, get, set and kill particles by [`ParticleId`], move ROIs,
//! save. Code written against the trait switches SLOD on and off by constructing the other
//! engine. What only one engine has (emitters and colliders of the field SLOD engine, the
//! GPU composition data, events) sits on that engine.

pub mod auto;
pub mod births;
pub mod bookkeeping;
mod by_id;
pub mod events;
pub mod extract;
pub mod field;
pub mod field_baseline;
pub mod floor_groups;
pub mod loose;
pub mod nbody;
pub mod nbody_baseline;
pub mod near_field;
pub mod particles;
pub mod timings;

pub use events::Event;
pub use extract::Composition;
pub use field::SlodSim;
pub use field_baseline::BaselineSim;
pub use nbody::SlodNbody;
pub use nbody_baseline::NbodyBaseline;
pub use particles::{ParticleStates, Particles, DIRECT_ENERGY_MAX};
pub use timings::{NbodyTimings, PhaseTimings, StepCounts, StepTimings};

use crate::error::{Result, SlodError};
use crate::roi::Region;
pub use crate::store::ParticleId;
use glam::Vec3;

/// What every engine offers an application, the program, the benchmarks and the metrics.
///
/// Orders: [`Simulation::positions`], the velocities, [`Simulation::snapshot`] and
/// [`Simulation::states`] list the live particles in one order, the same for all of them
/// within a step (cluster by cluster in store order of their blocks under SLOD for field
/// systems, which a compaction changes, store order for the field
/// baseline, id order for N-body systems). Sort by [`Particles::id`] to compare engines.
pub trait Simulation {
    /// The phase timings this engine measures.
    type Timings: Copy + Default + std::fmt::Debug + serde::Serialize + PhaseTimings;

    /// Advances one step of `dt` (finite and > 0, also once rounded to the engine's
    /// precision; otherwise [`SlodError::BadParameter`] naming `dt`, and nothing changes).
    /// `dt` may change from one step to the next: an engine's frame time.
    fn step(&mut self, dt: f64) -> Result<()>;
    /// The step the last [`Simulation::step`] took; before the first, the scene's `dt`.
    fn dt(&self) -> f64;
    /// One step of [`Simulation::dt`]: the fixed-step loop.
    fn advance(&mut self) -> Result<()> {
        self.step(self.dt())
    }
    /// Simulated time.
    fn time(&self) -> f64;
    /// Live particles.
    fn particles(&self) -> usize;
    /// Bodies the dynamics integrates: the clusters under SLOD; without SLOD every particle
    /// is its own, so this equals [`Simulation::particles`].
    fn clusters(&self) -> usize;
    /// The id the next particle born will get (its number counts the particles ever born).
    fn next_id(&self) -> ParticleId;
    /// The last step's phase timings.
    fn timings(&self) -> Self::Timings;
    /// The last step's wall time, ms (the sum of [`Simulation::timings`]).
    fn step_ms(&self) -> f64 {
        self.timings().step_ms()
    }
    /// The last step's counts (births, deaths, relocations, bodies, interactions).
    fn counts(&self) -> StepCounts;

    /// Positions of the live particles per axis into `out` (each resized): the layout the
    /// metrics and per-axis GPU buffers take.
    fn positions_axes(&self, out: &mut [Vec<f32>; 3]);
    /// Velocities of the live particles per axis into `out` (each resized).
    fn velocities_axes(&self, out: &mut [Vec<f32>; 3]);
    /// Positions as `Vec3`s into `out` (resized).
    fn positions(&self, out: &mut Vec<Vec3>) {
        let axes = axes_of(self, true);
        out.clear();
        out.extend((0..axes[0].len()).map(|i| Vec3::new(axes[0][i], axes[1][i], axes[2][i])));
    }
    /// Positions interleaved as `[x, y, z]` into `out` (resized): a vertex buffer's layout.
    fn positions_interleaved(&self, out: &mut Vec<[f32; 3]>) {
        let axes = axes_of(self, true);
        out.clear();
        out.extend((0..axes[0].len()).map(|i| [axes[0][i], axes[1][i], axes[2][i]]));
    }
    /// Velocities as `Vec3`s into `out` (resized).
    fn velocities(&self, out: &mut Vec<Vec3>) {
        let axes = axes_of(self, false);
        out.clear();
        out.extend((0..axes[0].len()).map(|i| Vec3::new(axes[0][i], axes[1][i], axes[2][i])));
    }
    /// Velocities interleaved as `[x, y, z]` into `out` (resized).
    fn velocities_interleaved(&self, out: &mut Vec<[f32; 3]>) {
        let axes = axes_of(self, false);
        out.clear();
        out.extend((0..axes[0].len()).map(|i| [axes[0][i], axes[1][i], axes[2][i]]));
    }
    /// Positions, masses, ids and clusters of all live particles.
    fn snapshot(&self, out: &mut Particles);
    /// Absolute `f64` positions and velocities, and masses, of all live particles.
    fn states(&self, out: &mut ParticleStates);

    /// The position and velocity of the live particle `id` (an unknown or dead id is
    /// [`SlodError::NoSuchParticle`]). O(particles).
    fn get(&self, id: ParticleId) -> Result<(Vec3, Vec3)>;
    /// Puts the live particle `id` at `pos` with velocity `vel` (finite, else an error naming
    /// the component); it keeps its id, mass and death time. O(particles).
    fn set(&mut self, id: ParticleId, pos: Vec3, vel: Vec3) -> Result<()>;
    /// Kills the live particle `id`, as a death in a step would. O(particles).
    fn kill(&mut self, id: ParticleId) -> Result<()>;
    /// Moves or resizes ROI `r` (checked). Without SLOD there are no ROIs: the region is
    /// checked and nothing else happens, so code that moves ROIs runs on both engines.
    fn set_roi_region(&mut self, r: usize, region: Region) -> Result<()>;
    /// Writes the whole simulation to `w` (a checked header, then postcard: [`crate::snapshot`]), so that the engine's `load` resumes it
    /// bit for bit.
    #[cfg(feature = "snapshot")]
    fn save(&self, w: &mut dyn std::io::Write) -> Result<()>;
}

/// Positions (`true`) or velocities of `sim` per axis, in fresh vectors (for the trait's
/// provided methods).
fn axes_of<S: Simulation + ?Sized>(sim: &S, positions: bool) -> [Vec<f32>; 3] {
    let mut axes = [Vec::new(), Vec::new(), Vec::new()];
    if positions {
        sim.positions_axes(&mut axes);
    } else {
        sim.velocities_axes(&mut axes);
    }
    axes
}

/// A step's `dt` in `f64`, checked (finite and > 0).
pub(crate) fn check_dt(dt: f64) -> Result<()> {
    if dt.is_finite() && dt > 0.0 {
        Ok(())
    } else {
        Err(SlodError::BadParameter {
            name: "dt",
            value: dt,
            why: "the time step must be finite and > 0",
        })
    }
}

/// Longest step a field engine takes, s (sixty frames at 60 Hz). Issue 20: `dt = 1e9` asked
/// an emitter for 28 GB of births, and without emitters stepped to NaN; with positions,
/// speeds and accelerations within [`crate::error::MAX_MAGNITUDE`], births within
/// [`crate::emitter::MAX_RATE`] and air gradients within
/// [`crate::dynamics::field::MAX_AIR_GRADIENT`], steps of at most this stay far inside
/// `f32`'s range (the linear model's Φ grows by at most 1 + 10 a step).
pub const MAX_FIELD_DT: f64 = 1.0;

/// A step's `dt` for an `f32` engine: checked before and after rounding (1e-50 rounds to 0,
/// 1e300 to ∞), and at most [`MAX_FIELD_DT`].
pub(crate) fn check_dt32(dt: f64) -> Result<f32> {
    check_dt(dt)?;
    let d = dt as f32;
    check_dt(f64::from(d)).map_err(|_| SlodError::BadParameter {
        name: "dt",
        value: dt,
        why: "the time step rounds to 0 or ∞ in f32",
    })?;
    if dt > MAX_FIELD_DT {
        return Err(SlodError::BadParameter {
            name: "dt",
            value: dt,
            why: "a field engine's step is at most MAX_FIELD_DT (1 s)",
        });
    }
    Ok(d)
}

/// A step's `dt` for an N-body engine: finite, > 0 and at most [`crate::scene::MAX_NBODY_DT`]
/// (issue 20: a step of 10⁴³ through the C ABI left every body at NaN and said Ok).
pub(crate) fn check_nbody_dt(dt: f64) -> Result<()> {
    check_dt(dt)?;
    if dt > crate::scene::MAX_NBODY_DT {
        return Err(SlodError::BadParameter {
            name: "dt",
            value: dt,
            why: "an N-body step is at most MAX_NBODY_DT (1 time unit)",
        });
    }
    Ok(())
}

/// The checks of a region handed to an engine without ROIs.
pub(crate) fn check_region(region: &Region) -> Result<()> {
    region.validate("region")
}
