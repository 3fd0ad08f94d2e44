//! Barnes-Hut gravity (the paper's reference \[1\], §3: the N-body force model of the galaxy):
//! an octree over the bodies, rebuilt every step, monopole moments, opening angle θ, Plummer
//! softening ε.
//!
//! # Memory layout, and why
//!
//! * **Bodies sorted by Morton key.** Each body gets a 63-bit key (21 bits an axis, interleaved)
//!   in the root cube; the keys are sorted in parallel. Every octree node then covers one
//!   contiguous run of sorted bodies, so a leaf is a slice and copying a leaf's bodies into an
//!   interaction list is four `memcpy`s. Sorting also puts spatial neighbours next to each
//!   other in memory, which is what the target groups below need.
//! * **Nodes in preorder in one flat array, with skip links.** A node's subtree is the run of
//!   nodes after it, up to `skip`. Traversal is a single forward loop with no stack: opening a
//!   node steps to `i + 1`, accepting or finishing it jumps to `skip`. Every node read is a
//!   forward read of one 76-byte node.
//! * **One `bumpalo` arena per step.** Keys, sorted copies, nodes and groups are allocated from
//!   arenas owned by the solver and reset at the start of each evaluation (the few per-call
//!   `Vec`s left are O(N) output staging: sorted accelerations, ranks, group slices). The build is parallel: the 64 depth-2 subtrees are built at once, each
//!   into its own arena, and then stitched below the two top levels into the main arena.
//! * **Group traversal.** Targets are walked in groups (the topmost nodes of at most [`GROUP`]
//!   bodies, or slices of that size of a larger leaf). A group walks the tree once, building one list of point
//!   masses (accepted nodes' monopoles and opened leaves' bodies, f32 structure of arrays), then
//!   every target of the group runs the lane kernel ([`super::kernel`]) over that list. The
//!   tree walk is amortised over the group and the force loop is pure streaming SIMD.
//!
//! # Opening criterion
//!
//! A node of side `s` whose centre of mass is `δ` from its cell centre is accepted as a point
//! mass by a group when the group's bounding box is farther than `s/θ + δ` from the centre of
//! mass (Barnes' `b_max` form, which stays safe when the mass sits in a corner), and the box
//! does not touch the node's cell. θ = 0 opens everything: the tree then equals direct
//! summation (in `f32`).
//!
//! # Hard cases
//!
//! Keys have 21 levels; a node at depth 21 (all its bodies share a key, e.g. coincident
//! bodies) is a leaf of any size, so the build always terminates and no body is ever dropped.
//! Zero-mass bodies are targets like any other and pull nothing; zero-mass nodes are skipped.
//!
//! # Files
//!
//! * `build.rs`: the tree build (Morton keys, the sort, nodes in preorder, moments, groups);
//! * `walk.rs`: one target group's walk of a tree (the opening criterion);
//! * `evaluate.rs`: the evaluation (every group's walk and kernels, outputs in input order).

mod build;
mod evaluate;
mod walk;

use super::tidal::TidalOut;
use super::{check_bodies, check_smoothing, check_softening, Bodies};
use crate::error::{Result, SlodError};
use crate::system::timings::ms;
use build::{build, Tree};
use bumpalo::Bump;
use evaluate::{evaluate, Kind};
use serde::Serialize;
use std::time::Instant;

/// A node with at most this many bodies is a leaf.
pub const LEAF_SIZE: usize = 16;
/// Most targets walked together (a larger leaf is cut into groups of this size).
pub const GROUP: usize = 64;
/// Levels of the Morton key.
const KEY_LEVELS: u32 = 21;
/// Depth at which subtrees are built in parallel (8² = 64 of them).
const SPLIT_DEPTH: u32 = 2;
/// Below this many bodies the build runs on one thread: rayon's hand-offs cost more than the
/// work (measured: 0.6 ms to build over 1,400 cluster centres in parallel).
const PARALLEL_BUILD: usize = 16_384;
/// Elements per parallel work item in the build's streaming passes.
const MIN_LEN: usize = 4_096;

/// What the last build made (for tests and reports).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct BuildStats {
    /// Bodies given.
    pub bodies: usize,
    /// Nodes built.
    pub nodes: usize,
    /// Leaves built.
    pub leaves: usize,
    /// Bodies found in the leaves (always equal to `bodies`).
    pub bodies_in_leaves: usize,
    /// Deepest node.
    pub max_depth: u32,
    /// Largest leaf.
    pub max_leaf: usize,
    /// Mass at the root (equals the bodies' total up to rounding).
    pub root_mass: f64,
}

/// Timing and work of one evaluation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ForceStats {
    /// Target–source interactions evaluated (list entries × targets, padding excluded).
    pub interactions: u64,
    /// Tree build (keys, sort, nodes), ms.
    pub build_ms: f64,
    /// Traversal and kernels, ms.
    pub force_ms: f64,
}

/// Parallel Barnes-Hut gravity (G = 1). A snapshot keeps its parameters; the arenas are
/// made afresh on load.
#[derive(Debug, Serialize, serde::Deserialize)]
pub struct BarnesHut {
    theta: f64,
    softening: f64,
    quadrupole: bool,
    #[serde(skip)]
    main: Bump,
    #[serde(skip, default = "fresh_pools")]
    pools: Vec<Bump>,
    /// What the last build made.
    pub last_build: BuildStats,
}

/// One arena per subtree of the parallel build.
fn fresh_pools() -> Vec<Bump> {
    (0..1 << (3 * SPLIT_DEPTH)).map(|_| Bump::new()).collect()
}

impl Clone for BarnesHut {
    fn clone(&self) -> Self {
        Self::new(self.theta, self.softening)
            .expect("parameters were checked")
            .with_quadrupoles(self.quadrupole)
    }
}

impl BarnesHut {
    /// A solver with opening angle `theta` (≥ 0; 0 is exact) and softening `softening`.
    ///
    /// ```
    /// use slod::dynamics::gravity::{BarnesHut, Bodies};
    /// let mut bh = BarnesHut::new(0.5, 0.01).unwrap();
    /// let (x, y, z, m) = ([0.0, 1.0, 5.0], [0.0; 3], [0.0; 3], [1.0; 3]);
    /// let mut acc = [vec![], vec![], vec![]];
    /// let stats = bh.accelerations(Bodies::new([&x, &y, &z], &m), &mut acc).unwrap();
    /// assert!(acc[0][0] > 0.0 && acc[0][2] < 0.0);
    /// assert!(stats.interactions > 0);
    /// assert_eq!(bh.last_build.bodies_in_leaves, 3);
    /// assert!(BarnesHut::new(-1.0, 0.01).is_err());
    /// ```
    pub fn new(theta: f64, softening: f64) -> Result<Self> {
        if !(theta.is_finite() && theta >= 0.0) {
            return Err(SlodError::BadParameter {
                name: "theta",
                value: theta,
                why: "the opening angle must be finite and >= 0",
            });
        }
        check_softening(softening)?;
        Ok(Self {
            theta,
            softening,
            quadrupole: false,
            main: Bump::new(),
            pools: fresh_pools(),
            last_build: BuildStats::default(),
        })
    }

    /// Accepted nodes pull with their quadrupole moments as well as their monopoles.
    pub fn with_quadrupoles(mut self, on: bool) -> Self {
        self.quadrupole = on;
        self
    }

    /// The opening angle θ.
    pub fn theta(&self) -> f64 {
        self.theta
    }

    /// The softening length ε.
    pub fn softening(&self) -> f64 {
        self.softening
    }

    /// Accelerations of every body from every body, into `acc` (resized).
    pub fn accelerations(&mut self, bodies: Bodies, acc: &mut [Vec<f64>; 3]) -> Result<ForceStats> {
        self.accelerations_tidal(bodies, acc, None)
    }

    /// [`Self::accelerations`], and the tidal tensors ([`super::tidal`]) into `tidal` when
    /// given, from the same walk.
    pub fn accelerations_tidal(
        &mut self,
        bodies: Bodies,
        acc: &mut [Vec<f64>; 3],
        tidal: Option<TidalOut>,
    ) -> Result<ForceStats> {
        check_bodies(&bodies)?;
        check_smoothing(tidal.as_ref(), bodies.len())?;
        self.reset();
        let t0 = Instant::now();
        let (theta, pools) = (self.theta, &mut self.pools);
        let tree = build(&self.main, pools, &bodies, theta);
        self.last_build = tree.stats();
        let build_ms = ms(t0);
        let t1 = Instant::now();
        let eps2 = (self.softening * self.softening) as f32;
        let kind = self.kind(tidal.is_some());
        let interactions = evaluate(&tree, &[&tree], eps2, kind, acc, tidal);
        Ok(ForceStats {
            interactions,
            build_ms,
            force_ms: ms(t1),
        })
    }

    fn kind(&self, tidal: bool) -> Kind {
        if tidal {
            Kind::Tidal(self.quadrupole)
        } else {
            Kind::Accel(self.quadrupole)
        }
    }

    /// Mass-partitioned evaluation (§6.1): one tree over the heavy bodies and one over the
    /// light. Heavy bodies feel the heavy tree only when `bypass` is set ("clusters can simply
    /// bypass the lighter subtree"), both otherwise; light bodies always feel both.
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

    /// [`Self::accelerations_partitioned`], and the tidal tensors of the heavy and the light
    /// bodies when given.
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
        check_bodies(&heavy)?;
        check_bodies(&light)?;
        if let Some((h, l)) = &tidal {
            check_smoothing(Some(h), heavy.len())?;
            check_smoothing(Some(l), light.len())?;
        }
        self.reset();
        let t0 = Instant::now();
        let (theta, pools) = (self.theta, &mut self.pools);
        let th = build(&self.main, pools, &heavy, theta);
        let tl = build(&self.main, pools, &light, theta);
        let (sh, sl) = (th.stats(), tl.stats());
        self.last_build = BuildStats {
            bodies: sh.bodies + sl.bodies,
            nodes: sh.nodes + sl.nodes,
            leaves: sh.leaves + sl.leaves,
            bodies_in_leaves: sh.bodies_in_leaves + sl.bodies_in_leaves,
            max_depth: sh.max_depth.max(sl.max_depth),
            max_leaf: sh.max_leaf.max(sl.max_leaf),
            root_mass: sh.root_mass + sl.root_mass,
        };
        let build_ms = ms(t0);
        let t1 = Instant::now();
        let eps2 = (self.softening * self.softening) as f32;
        let heavy_sources: &[&Tree] = if bypass { &[&th] } else { &[&th, &tl] };
        let kind = self.kind(tidal.is_some());
        let (tidal_heavy, tidal_light) = match tidal {
            Some((h, l)) => (Some(h), Some(l)),
            None => (None, None),
        };
        let mut interactions = evaluate(&th, heavy_sources, eps2, kind, acc_heavy, tidal_heavy);
        interactions += evaluate(&tl, &[&th, &tl], eps2, kind, acc_light, tidal_light);
        Ok(ForceStats {
            interactions,
            build_ms,
            force_ms: ms(t1),
        })
    }

    /// Potential energy `−½ Σ_i Σ_{j≠i} m_i m_j / sqrt(r² + ε²)` with tree potentials.
    pub fn potential_energy(&mut self, bodies: Bodies) -> Result<f64> {
        check_bodies(&bodies)?;
        self.reset();
        let (theta, pools) = (self.theta, &mut self.pools);
        let tree = build(&self.main, pools, &bodies, theta);
        let eps2 = (self.softening * self.softening) as f32;
        let mut pot = [Vec::new(), Vec::new(), Vec::new()];
        evaluate(&tree, &[&tree], eps2, Kind::Potential, &mut pot, None);
        // Every body meets itself in its own leaf (r = 0, so −m/ε when ε > 0): remove it as
        // the kernel computed it, one f32 product. (Its presence in the f32 lane sum costs a
        // few bits when m/ε is large against the potential: about 1e-6 of the energy.)
        let inv_eps = if eps2 > 0.0 { 1.0 / eps2.sqrt() } else { 0.0 };
        Ok(0.5
            * pot[0]
                .iter()
                .zip(bodies.mass)
                .map(|(&p, &m)| m * (p + f64::from(m as f32 * inv_eps)))
                .sum::<f64>())
    }

    fn reset(&mut self) {
        self.main.reset();
        for p in &mut self.pools {
            p.reset();
        }
    }
}
