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

use super::kernel::{accel, accel_quad, potential, QuadList, SourceList};
use super::tidal::{accel_tidal, TidalOut, TIDAL};
use super::{check_bodies, check_smoothing, check_softening, Bodies};
use crate::error::{Result, SlodError};
use crate::system::timings::ms;
use bumpalo::collections::Vec as BVec;
use bumpalo::Bump;
use rayon::prelude::*;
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

/// One octree node (76 bytes: 73 of fields, padded to 4-byte alignment; a test checks it).
#[derive(Debug, Clone, Copy, Default)]
#[repr(C)]
struct Node {
    /// Centre of mass.
    com: [f32; 3],
    mass: f32,
    /// Geometric cell centre and half side.
    centre: [f32; 3],
    half: f32,
    /// Squared opening radius `(s/θ + δ)²` (infinite for θ = 0).
    open2: f32,
    /// Traceless quadrupole about the centre of mass: xx, yy, zz, xy, xz, yz.
    quad: [f32; 6],
    /// First sorted body and count.
    start: u32,
    count: u32,
    /// Index of the first node after this subtree; a leaf has `skip == self + 1`.
    skip: u32,
    leaf: bool,
}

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

/// One built tree, living in the solver's arenas for one evaluation.
struct Tree<'b> {
    nodes: &'b [Node],
    x: &'b [f32],
    y: &'b [f32],
    z: &'b [f32],
    m: &'b [f32],
    /// Sorted position → input index.
    order: &'b [u32],
    /// Target groups: (first sorted body, count).
    groups: &'b [(u32, u32)],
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

struct Sorted<'b> {
    /// Second moments are taken about this point (the root centre), not the origin, so that
    /// their cancellation in `f64` stays small for small nodes far from the origin.
    origin: [f64; 3],
    keys: &'b [(u64, u32)],
    x64: &'b [f64],
    y64: &'b [f64],
    z64: &'b [f64],
    m64: &'b [f64],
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
        check_smoothing(tidal.as_ref().map(|t| t.smoothing2), bodies.len())?;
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
            check_smoothing(Some(h.smoothing2), heavy.len())?;
            check_smoothing(Some(l.smoothing2), light.len())?;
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

impl Tree<'_> {
    fn stats(&self) -> BuildStats {
        let mut s = BuildStats {
            bodies: self.order.len(),
            nodes: self.nodes.len(),
            root_mass: self.nodes.first().map_or(0.0, |n| f64::from(n.mass)),
            ..BuildStats::default()
        };
        // Depth from the skip links: a stack of open subtree ends.
        let mut ends: Vec<u32> = Vec::new();
        for (i, n) in self.nodes.iter().enumerate() {
            while ends.last().is_some_and(|&e| e as usize <= i) {
                ends.pop();
            }
            s.max_depth = s.max_depth.max(ends.len() as u32);
            if n.leaf {
                s.leaves += 1;
                s.bodies_in_leaves += n.count as usize;
                s.max_leaf = s.max_leaf.max(n.count as usize);
            } else {
                ends.push(n.skip);
            }
        }
        s
    }
}

/// Spreads the low 21 bits of `v` to every third bit.
#[inline]
fn spread(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | x << 32) & 0x001f_0000_0000_ffff;
    x = (x | x << 16) & 0x001f_0000_ff00_00ff;
    x = (x | x << 8) & 0x100f_00f0_0f00_f00f;
    x = (x | x << 4) & 0x10c3_0c30_c30c_30c3;
    x = (x | x << 2) & 0x1249_2492_4924_9249;
    x
}

/// The root cube: centre and half side, from the bodies' bounding box (a cube of side 1
/// around a single point).
fn root_cube(b: &Bodies) -> ([f64; 3], f64) {
    let bounds = |a: usize| {
        b.pos[a]
            .par_iter()
            .with_min_len(MIN_LEN)
            .fold(
                || (f64::INFINITY, f64::NEG_INFINITY),
                |(lo, hi), &x| (lo.min(x), hi.max(x)),
            )
            .reduce(
                || (f64::INFINITY, f64::NEG_INFINITY),
                |p, q| (p.0.min(q.0), p.1.max(q.1)),
            )
    };
    let (bx, by, bz) = (bounds(0), bounds(1), bounds(2));
    let centre = [
        (bx.0 + bx.1) / 2.0,
        (by.0 + by.1) / 2.0,
        (bz.0 + bz.1) / 2.0,
    ];
    let ext = (bx.1 - bx.0).max(by.1 - by.0).max(bz.1 - bz.0);
    let half = if ext > 0.0 {
        ext * 0.5 * (1.0 + 1e-9)
    } else {
        0.5
    };
    (centre, half)
}

fn build<'b>(main: &'b Bump, pools: &mut [Bump], b: &Bodies, theta: f64) -> Tree<'b> {
    let n = b.len();
    let (centre, half) = root_cube(b);
    let scale = f64::from(1u32 << KEY_LEVELS) / (2.0 * half);
    let lo = centre.map(|c| c - half);
    let top = f64::from((1u32 << KEY_LEVELS) - 1);
    let mut keys = BVec::from_iter_in((0..n).map(|_| (0u64, 0u32)), main);
    keys.par_iter_mut()
        .with_min_len(MIN_LEN)
        .enumerate()
        .for_each(|(i, k)| {
            let q = |a: usize| ((b.pos[a][i] - lo[a]) * scale).clamp(0.0, top) as u64;
            *k = (
                spread(q(0)) << 2 | spread(q(1)) << 1 | spread(q(2)),
                i as u32,
            );
        });
    // (key, index) pairs are unique, so the unstable sort is deterministic.
    if n >= PARALLEL_BUILD {
        keys.par_sort_unstable();
    } else {
        keys.sort_unstable();
    }
    let keys = keys.into_bump_slice();
    let gather = |src: &[f64]| {
        let mut v = BVec::from_iter_in((0..n).map(|_| 0.0f64), main);
        v.par_iter_mut()
            .with_min_len(MIN_LEN)
            .zip(keys.par_iter())
            .for_each(|(o, &(_, i))| *o = src[i as usize]);
        v.into_bump_slice()
    };
    let s = Sorted {
        origin: centre,
        keys,
        x64: gather(b.pos[0]),
        y64: gather(b.pos[1]),
        z64: gather(b.pos[2]),
        m64: gather(b.mass),
    };
    let narrow =
        |src: &[f64]| BVec::from_iter_in(src.iter().map(|&v| v as f32), main).into_bump_slice();
    let order = BVec::from_iter_in(keys.iter().map(|k| k.1), main).into_bump_slice();
    let inv_theta = if theta > 0.0 {
        1.0 / theta
    } else {
        f64::INFINITY
    };

    // Depth-2 subtrees in parallel, each into its own arena.
    let parallel = n >= PARALLEL_BUILD;
    let buckets = if parallel {
        1usize << (3 * SPLIT_DEPTH)
    } else {
        0
    };
    let shift = 3 * (KEY_LEVELS - SPLIT_DEPTH);
    let bounds: Vec<(usize, usize)> = (0..buckets)
        .map(|k| {
            let a = keys.partition_point(|e| (e.0 >> shift) < k as u64);
            let z = keys.partition_point(|e| (e.0 >> shift) <= k as u64);
            (a, z)
        })
        .collect();
    let sub: Vec<(&[Node], Moments)> = pools
        .par_iter_mut()
        .zip(bounds.par_iter())
        .enumerate()
        .map(|(k, (pool, &(a, z)))| {
            let pool: &Bump = pool;
            if a == z {
                return (&[][..], Moments::default());
            }
            let (c, h) = cell_of_bucket(k as u64, centre, half);
            let mut out = BVec::new_in(pool);
            let mo = build_range(&mut out, &s, a, z, SPLIT_DEPTH, c, h, inv_theta, None);
            (out.into_bump_slice(), mo)
        })
        .collect();
    let mut nodes = BVec::with_capacity_in(sub.iter().map(|t| t.0.len()).sum::<usize>() + 80, main);
    if n > 0 {
        let sub = parallel.then_some(&sub[..]);
        build_range(&mut nodes, &s, 0, n, 0, centre, half, inv_theta, sub);
    }
    let nodes = nodes.into_bump_slice();
    // Groups: the topmost nodes with at most GROUP bodies (larger leaves cut into GROUP-sized
    // runs), in preorder, so they partition the sorted bodies in order.
    let mut groups = BVec::new_in(main);
    let mut i = 0;
    while i < nodes.len() {
        let nd = &nodes[i];
        if nd.count as usize <= GROUP || nd.leaf {
            let mut st = nd.start;
            let end = nd.start + nd.count;
            while st < end {
                let c = (end - st).min(GROUP as u32);
                groups.push((st, c));
                st += c;
            }
            i = nd.skip as usize;
        } else {
            i += 1;
        }
    }
    Tree {
        nodes,
        x: narrow(s.x64),
        y: narrow(s.y64),
        z: narrow(s.z64),
        m: narrow(s.m64),
        order,
        groups: groups.into_bump_slice(),
    }
}

/// Centre and half side of depth-[`SPLIT_DEPTH`] cell `k` (its key prefix).
fn cell_of_bucket(k: u64, mut centre: [f64; 3], mut half: f64) -> ([f64; 3], f64) {
    for d in (0..SPLIT_DEPTH).rev() {
        let o = (k >> (3 * d)) & 7;
        half *= 0.5;
        for (a, c) in centre.iter_mut().enumerate() {
            let bit = (o >> (2 - a)) & 1;
            *c += if bit == 1 { half } else { -half };
        }
    }
    (centre, half)
}

/// Builds the subtree of sorted bodies `a..z` (a cell at `depth`) in preorder onto `out` and
/// returns (mass, Σ m x). With `sub`, depth-[`SPLIT_DEPTH`] subtrees are copied from it.
#[allow(clippy::too_many_arguments)]
fn build_range(
    out: &mut BVec<Node>,
    s: &Sorted,
    a: usize,
    z: usize,
    depth: u32,
    centre: [f64; 3],
    half: f64,
    inv_theta: f64,
    sub: Option<&[(&[Node], Moments)]>,
) -> Moments {
    let leaf = z - a <= LEAF_SIZE || depth == KEY_LEVELS;
    if let (Some(sub), false, true) = (sub, leaf, depth == SPLIT_DEPTH) {
        // Copy the subtree built in parallel, shifting its skip links.
        let k = (s.keys[a].0 >> (3 * (KEY_LEVELS - SPLIT_DEPTH))) as usize;
        let base = out.len() as u32;
        out.extend(sub[k].0.iter().map(|nd| Node {
            skip: nd.skip + base,
            ..*nd
        }));
        return sub[k].1;
    }
    let me = out.len();
    out.push(Node::default());
    let mo = if leaf {
        moments_of(s, a, z)
    } else {
        let mut mo = Moments::default();
        let shift = 3 * (KEY_LEVELS - 1 - depth);
        let mut st = a;
        for o in 0..8u64 {
            let end = st + s.keys[st..z].partition_point(|e| (e.0 >> shift) & 7 <= o);
            if end > st {
                let h = half * 0.5;
                let c: [f64; 3] = std::array::from_fn(|ax| {
                    centre[ax] + if (o >> (2 - ax)) & 1 == 1 { h } else { -h }
                });
                mo.add(&build_range(
                    out,
                    s,
                    st,
                    end,
                    depth + 1,
                    c,
                    h,
                    inv_theta,
                    sub,
                ));
            }
            st = end;
        }
        mo
    };
    let com = mo.com(centre);
    let delta = ((com[0] - centre[0]).powi(2)
        + (com[1] - centre[1]).powi(2)
        + (com[2] - centre[2]).powi(2))
    .sqrt();
    let open = 2.0 * half * inv_theta + delta;
    out[me] = Node {
        com: com.map(|v| v as f32),
        mass: mo.m as f32,
        centre: centre.map(|v| v as f32),
        half: half as f32,
        open2: (open * open) as f32,
        quad: mo.quadrupole(com, s.origin).map(|v| v as f32),
        start: a as u32,
        count: (z - a) as u32,
        skip: out.len() as u32,
        leaf,
    };
    mo
}

/// Mass moments of a set of bodies in `f64`: mass, first moments (about the origin) and
/// second moments xx, yy, zz, xy, xz, yz (about [`Sorted::origin`]).
#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    m: f64,
    x: [f64; 3],
    xx: [f64; 6],
}

impl Moments {
    fn add(&mut self, o: &Moments) {
        self.m += o.m;
        for k in 0..3 {
            self.x[k] += o.x[k];
        }
        for k in 0..6 {
            self.xx[k] += o.xx[k];
        }
    }

    /// Centre of mass, or `fallback` without mass.
    fn com(&self, fallback: [f64; 3]) -> [f64; 3] {
        if self.m > 0.0 {
            self.x.map(|v| v / self.m)
        } else {
            fallback
        }
    }

    /// Traceless quadrupole `Σ m (3 d dᵀ − |d|² I)` about `com`, from the second moments:
    /// with `c = com − origin`, `Σ m d_i d_j = S_ij − M c_i c_j`.
    fn quadrupole(&self, com: [f64; 3], origin: [f64; 3]) -> [f64; 6] {
        let c = [com[0] - origin[0], com[1] - origin[1], com[2] - origin[2]];
        let pairs = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)];
        let central: [f64; 6] = std::array::from_fn(|k| {
            let (i, j) = pairs[k];
            self.xx[k] - self.m * c[i] * c[j]
        });
        let trace = central[0] + central[1] + central[2];
        std::array::from_fn(|k| 3.0 * central[k] - if k < 3 { trace } else { 0.0 })
    }
}

/// Moments of bodies `a..z`, summed in `f64`.
fn moments_of(s: &Sorted, a: usize, z: usize) -> Moments {
    let mut mo = Moments::default();
    let o = s.origin;
    for i in a..z {
        let m = s.m64[i];
        let (x, y, zz) = (s.x64[i], s.y64[i], s.z64[i]);
        mo.m += m;
        mo.x[0] += m * x;
        mo.x[1] += m * y;
        mo.x[2] += m * zz;
        let d = [x - o[0], y - o[1], zz - o[2]];
        mo.xx[0] += m * d[0] * d[0];
        mo.xx[1] += m * d[1] * d[1];
        mo.xx[2] += m * d[2] * d[2];
        mo.xx[3] += m * d[0] * d[1];
        mo.xx[4] += m * d[0] * d[2];
        mo.xx[5] += m * d[1] * d[2];
    }
    mo
}

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    /// Accelerations; with quadrupoles when `true`.
    Accel(bool),
    /// Accelerations (with quadrupoles when `true`) and monopole tidal tensors.
    Tidal(bool),
    /// Potentials (monopoles only).
    Potential,
}

/// Walks `sources` once per group of `targets` and runs the kernel for each target; writes
/// accelerations (or, for [`Kind::Potential`], potentials into `out[0]`) in the targets' input
/// order, and for [`Kind::Tidal`] the tidal tensors into `tidal`. Returns the interactions.
fn evaluate(
    targets: &Tree,
    sources: &[&Tree],
    eps2: f32,
    kind: Kind,
    out: &mut [Vec<f64>; 3],
    tidal: Option<TidalOut>,
) -> u64 {
    let n = targets.order.len();
    let smoothing = tidal.as_ref().map(|t| t.smoothing2);
    // Per sorted target: acceleration (or potential), and with tidal tensors their components
    // and the concentration (a second buffer, so that plain accelerations move no more bytes).
    let mut sorted = vec![[0.0f32; 3]; n];
    let mut extra = vec![[0.0f32; TIDAL + 1]; if tidal.is_some() { n } else { 0 }];
    // Groups partition the sorted targets in order, so each gets its own output slices.
    let mut slices = Vec::with_capacity(targets.groups.len());
    let (mut rest, mut rest_extra) = (&mut sorted[..], &mut extra[..]);
    for &(_, c) in targets.groups {
        let (h, t) = rest.split_at_mut(c as usize);
        // Without tidal tensors `extra` is empty and every group's part of it too.
        let (he, te) = rest_extra.split_at_mut((c as usize).min(rest_extra.len()));
        slices.push((h, he));
        (rest, rest_extra) = (t, te);
    }
    let quads_on = matches!(kind, Kind::Accel(true) | Kind::Tidal(true));
    let interactions: u64 = slices
        .into_par_iter()
        .zip(targets.groups.par_iter())
        .map_init(
            || (SourceList::default(), QuadList::default()),
            |(list, quads), ((dst, dst_extra), &(st, c))| {
                let (st, c) = (st as usize, c as usize);
                let (tx, ty, tz) = (
                    &targets.x[st..st + c],
                    &targets.y[st..st + c],
                    &targets.z[st..st + c],
                );
                let lo = [min(tx), min(ty), min(tz)];
                let hi = [max(tx), max(ty), max(tz)];
                list.clear();
                quads.clear();
                for src in sources {
                    gather(src, lo, hi, list, quads_on.then_some(&mut *quads));
                }
                let used = (list.len() + quads.len()) as u64;
                list.pad();
                quads.pad();
                let add = |a: [f32; 3], b: [f32; 3]| [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
                for (k, d) in dst.iter_mut().enumerate() {
                    let t = [tx[k], ty[k], tz[k]];
                    let h2 = smoothing.map_or(0.0, |h| h[targets.order[st + k] as usize] as f32);
                    let (a, tt, conc) = match kind {
                        Kind::Accel(false) => (accel(t, list, eps2), [0.0; TIDAL], 1.0),
                        Kind::Accel(true) => (
                            add(accel(t, list, eps2), accel_quad(t, quads, eps2)),
                            [0.0; TIDAL],
                            1.0,
                        ),
                        Kind::Tidal(false) => accel_tidal(t, list, eps2, h2),
                        Kind::Tidal(true) => {
                            // The concentration of the opened part (accepted nodes are far).
                            let (a, t1, c) = accel_tidal(t, list, eps2, h2);
                            let (_, t2, _) = accel_tidal(t, &quads.mono, eps2, h2);
                            (
                                add(a, accel_quad(t, quads, eps2)),
                                std::array::from_fn(|j| t1[j] + t2[j]),
                                c,
                            )
                        }
                        Kind::Potential => {
                            ([potential(t, list, eps2), 0.0, 0.0], [0.0; TIDAL], 1.0)
                        }
                    };
                    *d = a;
                    if let Some(e) = dst_extra.get_mut(k) {
                        e[..TIDAL].copy_from_slice(&tt);
                        e[TIDAL] = conc;
                    }
                }
                used * c as u64
            },
        )
        .sum();
    let mut rank = vec![0u32; n];
    for (s, &i) in targets.order.iter().enumerate() {
        rank[i as usize] = s as u32;
    }
    let axes = if kind == Kind::Potential { 1 } else { 3 };
    let unsort = |o: &mut Vec<f64>, value: &(dyn Fn(usize) -> f32 + Sync)| {
        o.resize(n, 0.0);
        o.par_iter_mut()
            .zip(rank.par_iter())
            .for_each(|(v, &r)| *v = f64::from(value(r as usize)));
    };
    for (a, o) in out.iter_mut().enumerate().take(axes) {
        unsort(o, &|r| sorted[r][a]);
    }
    if let Some(tidal) = tidal {
        for (j, o) in tidal.out.iter_mut().enumerate() {
            unsort(o, &|r| extra[r][j]);
        }
        unsort(tidal.concentration, &|r| extra[r][TIDAL]);
    }
    interactions
}

fn min(v: &[f32]) -> f32 {
    v.iter().copied().fold(f32::INFINITY, f32::min)
}

fn max(v: &[f32]) -> f32 {
    v.iter().copied().fold(f32::NEG_INFINITY, f32::max)
}

/// Appends what a group with bounding box `lo..hi` feels of `tree`: opened leaves' bodies to
/// `list`, accepted nodes to `quads` (with their quadrupoles) or, without it, as monopoles to
/// `list`.
fn gather(
    tree: &Tree,
    lo: [f32; 3],
    hi: [f32; 3],
    list: &mut SourceList,
    mut quads: Option<&mut QuadList>,
) {
    let nodes = tree.nodes;
    let mut i = 0;
    while i < nodes.len() {
        let nd = &nodes[i];
        if nd.mass <= 0.0 {
            i = nd.skip as usize;
            continue;
        }
        let mut d2 = 0.0f32;
        let mut touches = true;
        for a in 0..3 {
            let d = (lo[a] - nd.com[a]).max(nd.com[a] - hi[a]).max(0.0);
            d2 += d * d;
            touches &= lo[a] <= nd.centre[a] + nd.half && hi[a] >= nd.centre[a] - nd.half;
        }
        if !touches && d2 > nd.open2 {
            match quads.as_deref_mut() {
                Some(q) => q.push(nd.com, nd.mass, nd.quad),
                None => list.push(nd.com[0], nd.com[1], nd.com[2], nd.mass),
            }
            i = nd.skip as usize;
        } else if nd.leaf {
            let (a, z) = (nd.start as usize, (nd.start + nd.count) as usize);
            list.extend(&tree.x[a..z], &tree.y[a..z], &tree.z[a..z], &tree.m[a..z]);
            i = nd.skip as usize;
        } else {
            i += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_node_is_76_bytes() {
        assert_eq!(std::mem::size_of::<super::Node>(), 76);
    }
}
