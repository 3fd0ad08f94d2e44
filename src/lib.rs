//! # slod: simulation levels of detail for particle systems
//!
//! An implementation of O'Brien, Fisher and Lin, *Automatic Simplification of Particle System
//! Dynamics*: particles are grouped into clusters by a SLOD-tree, and each cluster is simulated
//! as one particle at its mass-weighted centre (§4.4).
//!
//! * [`store`]: structure-of-arrays particles with stable ids; under SLOD a block arena in
//!   which each cluster's members are one contiguous range.
//! * [`cluster`]: clusters with lazy deltas (a step is O(clusters), not O(particles)).
//! * [`motion`]: how members move: `rigid` (the paper's) or `linear` (each cluster carries the
//!   Jacobian flow Φ of its centre's dynamics, so members spread as real particles do).
//! * [`tree`]: the SLOD-tree: master node, ROI grids, arena k-D trees, merge/split rules,
//!   incremental relocation (§4.2–4.3).
//! * [`roi`]: regions of interest and their partitioning parameters (§4.1, §5.1).
//! * [`dynamics`]: field forces with an unconditionally stable integrator and its Jacobian, a
//!   turbulent (curl-noise) wind with analytic derivatives, gravity (direct sum, Barnes-Hut),
//!   run-time SIMD dispatch.
//! * [`emitter`], [`scene`]: seeded sources (points or swept volumes), the fountain of §6.1
//!   and the storm (snow in turbulent wind).
//! * [`system`]: the four engines (field and N-body, SLOD and every particle, the no-SLOD
//!   ones vectorised and parallel) behind one trait, [`system::Simulation`].
//! * [`metrics`]: position and density error against a reference run.
//! * [`collider`], [`governor`], [`view`]: colliders (§5.1), the frame-rate governor (§5.2),
//!   ROIs that follow a camera (§4).
//! * `report` and `compare` (feature `report`, on by default): comparison reports and
//!   pictures, and the harness of `slod compare` and `slod run`.
//!
//! **Features.** `report` (reports: serde_json, plotters, png) and `cli` (the `slod` program:
//! clap, indicatif) are on by default; an engine embedding the library can turn them off
//! (`default-features = false`) and depend only on glam, rayon, bumpalo, thiserror, rand,
//! rand_pcg and serde. `glam` is re-exported as [`glam`].
//!
//! A game loop (the README's "Using slod as a library"; `examples/game_loop.rs` is the long
//! version):
//!
//! ```
//! use slod::prelude::*;
//! use slod::system::Event;
//! let scene = fountain(&FountainConfig::default())?;
//! let mut sim = SlodSim::new(&scene)?;
//! sim.record_events(true);
//! let mut vertices: Vec<[f32; 3]> = Vec::new();
//! let mut alive = 0i64;
//! for frame in 0..120 {
//!     let dt = if frame % 2 == 0 { 1.0 / 60.0 } else { 1.0 / 90.0 }; // the engine's frame time
//!     let player = Vec3::new(0.02 * frame as f32, 1.3, 0.0);
//!     sim.set_roi_region(0, Region::Box(Aabb::around(player, 0.4)))?; // a fine ROI follows
//!     sim.step(dt)?;
//!     sim.positions_interleaved(&mut vertices); // upload to a vertex buffer
//!     for e in sim.drain_events() {
//!         match e {
//!             Event::Born { count, .. } => alive += count as i64,
//!             Event::Died { .. } => alive -= 1,
//!             Event::Merged(_) | Event::Split { .. } => {}
//!         }
//!     }
//! }
//! assert_eq!(alive as usize, sim.particles());
//! assert_eq!(vertices.len(), sim.particles());
//! assert!(sim.clusters() < sim.particles()); // fewer clusters than particles
//! # Ok::<(), slod::SlodError>(())
//! ```

#![warn(missing_docs)]

pub mod bandwidth;
pub mod cluster;
pub mod collider;
#[cfg(feature = "report")]
pub mod compare;
pub mod dynamics;
pub mod emitter;
pub mod error;
pub mod governor;
pub mod metrics;
pub mod motion;
#[cfg(feature = "report")]
pub mod report;
pub mod roi;
pub mod scene;
pub mod snapshot;
pub mod store;
pub mod system;
pub mod tree;
pub mod view;
#[cfg(feature = "viewer")]
pub mod viewer;

pub use error::{Result, SlodError};
/// The vector types of the API, re-exported so that an engine on another `glam` version can
/// name ours.
pub use glam;

/// The types most programs need.
pub mod prelude {
    pub use crate::collider::{Collider, Shape};
    pub use crate::dynamics::field::{FieldForces, Wind};
    pub use crate::dynamics::gravity::{BarnesHut, DirectSum, Gravity};
    pub use crate::emitter::{Emitter, EmitterSpec};
    pub use crate::governor::{FrameCost, Governor, Policy};
    pub use crate::motion::{MotionModel, SplitRule};
    pub use crate::roi::{Aabb, PhysicalAxis, Quantity, Region, Roi, RoiParams};
    pub use crate::scene::fountain::{fountain, FountainConfig, Scale};
    pub use crate::scene::NbodyScene;
    pub use crate::scene::{Scene, SceneBuilder};
    pub use crate::store::{Body, ParticleId, ParticleInit};
    pub use crate::system::{
        BaselineSim, Event, NbodyBaseline, NbodyTimings, ParticleStates, Particles, Simulation,
        SlodNbody, SlodSim, StepCounts, StepTimings,
    };
    pub use crate::view::{Camera, CameraPath};
    pub use crate::{Result, SlodError};
    pub use glam::Vec3;
}
