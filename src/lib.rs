//! # slod: simulation levels of detail for particle systems
//!
//! An implementation of O'Brien, Fisher and Lin, *Automatic Simplification of Particle System
//! Dynamics*: particles are grouped into clusters by a SLOD-tree, and each cluster is simulated
//! as one particle at its mass-weighted centre (§4.4).
//!
//! **The pipeline.** A field system's step ([`system::field`], `SlodSim`) goes:
//!
//! 1. emitters ([`emitter`]: seeded sources, points or swept volumes) give the step's births,
//!    in runs that are clusters already;
//! 2. the SLOD-tree ([`tree`]) places each new cluster: the master node picks the region of
//!    interest ([`roi`]) by precedence, the ROI's uniform grid ([`tree::grid`]) the cell, the
//!    cell's arena k-D tree ([`tree::kd`]) the leaf, where it merges if the ROI's limits allow
//!    ([`tree::rules`]); ROIs of single particles keep them loose ([`system::loose`]);
//! 3. dynamics at cluster centres: field forces once a cluster, with an unconditionally stable
//!    integrator and its Jacobian ([`dynamics::field`]; the turbulent wind,
//!    [`dynamics::turbulence`]; SIMD picked at run time, [`dynamics`]), and under the linear
//!    motion model the Jacobian flow Φ of each centre ([`motion`]: `rigid`, the paper's, or
//!    `linear`, whose members spread as real particles do); collisions with solids
//!    ([`collider`]);
//! 4. culling: dead members leave their clusters' blocks, or a cluster reaching the floor
//!    dissolves and its survivors finish their fall loose (in a turbulent wind, a linear
//!    cluster's in a floor group stepped by its wind expansion, [`system::floor_groups`])
//!    ([`cluster`]: lazy deltas, so a step
//!    is O(clusters), not O(particles); [`store`]: structure-of-arrays particles with stable
//!    ids, under SLOD a block arena in which each cluster's members are one contiguous range);
//! 5. relocation, merge and split: clusters that left their grid cell move through the tree
//!    ([`tree::relocate`]) and merge or split by the same rules ([`tree::rules`]); `auto` mode
//!    ([`system::auto`]) may make every ROI loose once it has priced both;
//! 6. extraction and composition: each member's position from its cluster's frame and its
//!    offset, or those frames and offsets for a GPU ([`system::extract`]).
//!
//! An N-body step ([`system::nbody::SlodNbody`]) is kick, drift ([`dynamics::leapfrog`]),
//! relocation in the same tree, forces, kick: the forces from Barnes-Hut over cluster centres
//! ([`dynamics::gravity::barnes_hut`]; direct summation, the error reference, is
//! [`dynamics::gravity::direct`]), with tidal tensors for the linear model from
//! [`dynamics::gravity::tidal`], and heavy bodies near a linear cluster acting on each of its
//! members (exactly when close, by a second-order expansion farther out:
//! [`system::near_field`]). The no-SLOD baselines
//! ([`system::field_baseline`], [`system::nbody_baseline`]) step every particle; all four
//! engines share one trait, [`system::Simulation`]. The same pipeline, file by file, is in
//! `docs/design.md`.
//!
//! **Around it.** [`governor`]: the frame-rate governor (§5.2); [`view`]: ROIs that follow a
//! camera (§4); [`metrics`]: position, density, energy and force error against a reference
//! run; [`scene`]: the fountain of §6.1, the cones, the storm (snow in turbulent wind), the
//! galaxy and scene files; [`snapshot`]: saved simulations; `report` and `compare` (feature
//! `report`, on by default): comparison reports and pictures, and the harness of `slod compare`
//! and `slod run`.
//!
//! **Features.** `report` (reports: serde_json, plotters, png) and `cli` (the `slod` program:
//! clap, indicatif) are on by default; an engine embedding the library can turn them off
//! (`default-features = false`) and depend only on glam, rayon, bumpalo, thiserror, rand,
//! rand_pcg and serde. `glam` is re-exported as [`glam`].
//!
//! A game loop (the README's library example is this one made short; `docs/embedding.md` has
//! the whole API, and `examples/game_loop.rs` is the long version):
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
