//! The Barnes-Hut tree build (the paper's reference \[1\], §3): Morton keys and their parallel
//! sort, the octree's nodes in preorder with skip links (the 64 depth-2 subtrees built in
//! parallel, each in its own arena), monopole and quadrupole moments in `f64`, and the target
//! groups. See the parent module's docs for the layout and why.

use super::BuildStats;
use super::{GROUP, KEY_LEVELS, LEAF_SIZE, MIN_LEN, PARALLEL_BUILD, SPLIT_DEPTH};
use crate::dynamics::gravity::Bodies;
use bumpalo::collections::Vec as BVec;
use bumpalo::Bump;
use rayon::prelude::*;

/// One octree node (76 bytes: 73 of fields, padded to 4-byte alignment; a test checks it).
#[derive(Debug, Clone, Copy, Default)]
#[repr(C)]
pub(super) struct Node {
    /// Centre of mass.
    pub(super) com: [f32; 3],
    pub(super) mass: f32,
    /// Geometric cell centre and half side.
    pub(super) centre: [f32; 3],
    pub(super) half: f32,
    /// Squared opening radius `(s/θ + δ)²` (infinite for θ = 0).
    pub(super) open2: f32,
    /// Traceless quadrupole about the centre of mass: xx, yy, zz, xy, xz, yz.
    pub(super) quad: [f32; 6],
    /// First sorted body and count.
    pub(super) start: u32,
    pub(super) count: u32,
    /// Index of the first node after this subtree; a leaf has `skip == self + 1`.
    pub(super) skip: u32,
    pub(super) leaf: bool,
}

/// One built tree, living in the solver's arenas for one evaluation.
pub(super) struct Tree<'b> {
    pub(super) nodes: &'b [Node],
    pub(super) x: &'b [f32],
    pub(super) y: &'b [f32],
    pub(super) z: &'b [f32],
    pub(super) m: &'b [f32],
    /// Sorted position → input index.
    pub(super) order: &'b [u32],
    /// Target groups: (first sorted body, count).
    pub(super) groups: &'b [(u32, u32)],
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

impl Tree<'_> {
    pub(super) fn stats(&self) -> BuildStats {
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

pub(super) fn build<'b>(main: &'b Bump, pools: &mut [Bump], b: &Bodies, theta: f64) -> Tree<'b> {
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

#[cfg(test)]
mod tests {
    #[test]
    fn a_node_is_76_bytes() {
        assert_eq!(std::mem::size_of::<super::Node>(), 76);
    }
}
