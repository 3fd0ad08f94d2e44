//! The N-body near field: heavy sources close to a linear cluster act on each member exactly,
//! instead of splitting the cluster (issue 18; the fast multipole method's split of near and
//! far field, applied to motion).
//!
//! Under the linear model ([`crate::motion`], `PhiShape::Tidal`) a cluster's members move by
//! the acceleration `a(c)` and tidal tensor `T(c)` at its centre (§4.4 extended to first order).
//! That is right for sources far against the cluster's radius `R`, and wrong for a heavy star
//! passing close: its pull varies across the members by more than `T` says. The engine used to
//! halve such a cluster, step after step, down to ~2 stars; now:
//!
//! * **Perturbers.** The heavy-band bodies within `f·R` of the centre (`f` =
//!   [`crate::scene::NbodyScene::near_field`], [`NEAR_FACTOR`] by default). A source of mass
//!   `m` at distance `D` leaves a residual of order `m·R²/D⁴` over the cluster, so `f` sets
//!   the error left to the linearised far field.
//! * **Residual.** Each member `i` at `x_i` gets `r_i = Σ_p [g_p(x_i) − g_p(c) − T_p(c)·(x_i −
//!   c)]`, with `g_p` the perturber's softened pull and `T_p(c)` its tidal tensor as the walk
//!   took it (smoothed by the cluster's radius, [`crate::dynamics::gravity::tidal`]): what the
//!   walk's `a(c) + T(c)·(x_i − c)` gets wrong about that source, so a member feels its
//!   perturbers exactly and the rest linearised.
//! * **The kick** `Δv_i = h·r_i` (each half kick of the leapfrog) enters the member's stored
//!   offset through `Φ⁻¹`. Φ is a symplectic map (the variational leapfrog's kicks and drifts
//!   are), so `Φ⁻¹ = −J Φᵀ J`: with `Φ = [[I + X, P], [Y, V]]`, `Φ⁻¹·(0, Δv) = (−Pᵀ Δv,
//!   (I + X)ᵀ Δv)`, and nothing is inverted (`Clusters::kick_members`).
//! * **Momentum.** The residuals' mass-weighted mean goes to the centre (its acceleration) and
//!   the members keep `r_i − r̄`, so the centre stays the members' centre of mass; each
//!   perturber feels the members back, `Σ_i m_i (x_i − x_p)/(|x_i − x_p|² + ε²)^{3/2}`, less
//!   the pull of the cluster as a point at its centre that the walk already gave it (unless
//!   heavy bodies bypass the light band). With exact pairwise far forces (direct summation),
//!   momentum is then conserved to rounding (`tests/nbody_linear.rs`).
//! * **Cost.** Members × perturbers pairs a step (about `0.6·f²·size` a member in the
//!   prototype), counted in the step's interactions. The perturbers are found on a uniform
//!   grid over the heavy bodies, built each step.
//!
//! With the near field on, the concentration split rule ([`crate::tree::rules::CONCENTRATION_MAX`])
//! is off: the near field handles the sources it was for. The extent rule stays.

use crate::cluster::Clusters;
use crate::dynamics::gravity::tidal::matrix;
use crate::store::ParticleStore;
use rayon::prelude::*;

/// The default near-field radius factor `f`: perturbers within `f` cluster radii.
pub const NEAR_FACTOR: f64 = 3.0;

/// The near field's tolerance: a source within the radius acts exactly only if its residual
/// over the cluster, about `m·R²/D⁴`, is at least this fraction of the pull at the centre. 0:
/// every source within the radius. Measured on the 10k galaxy (linear, k = 16, t = 1): 1e-3
/// halves the pairs (5.8 → 2.7 M interactions a step) and doubles the energy drift (1.9e-4 →
/// 4.3e-4), 1e-2 drifts 1.8e-3; on this noisy machine neither step time moved beyond ±15 %,
/// the search costing as much as the pairs. Kept at 0 until the search is cheaper.
pub const NEAR_TOLERANCE: f64 = 0.0;

/// Most grid cells along an axis of the perturber search.
const GRID_MAX: usize = 64;

/// The heavy bodies that may perturb: cluster slots, positions and masses.
pub(crate) struct Sources<'a> {
    /// Cluster slot of each source.
    pub slots: &'a [u32],
    /// Positions per axis.
    pub pos: [&'a [f64]; 3],
    /// Masses.
    pub mass: &'a [f64],
}

/// A uniform grid over points: cell `k` holds `items[start[k]..start[k + 1]]`. Points outside
/// the box fall in its border cells, so a query is right anywhere.
struct Grid {
    origin: [f64; 3],
    cell: [f64; 3],
    dims: [usize; 3],
    start: Vec<u32>,
    items: Vec<u32>,
    /// The points' positions less the origin, in `items` order, `f32`: a query's distance
    /// tests stream through them (the selection's edge moves by ~1e-7 of the box's extent).
    sorted: [Vec<f32>; 3],
}

impl Grid {
    fn new(pos: [&[f64]; 3], cell: f64) -> Self {
        let n = pos[0].len();
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for a in 0..3 {
            for &x in pos[a] {
                lo[a] = lo[a].min(x);
                hi[a] = hi[a].max(x);
            }
        }
        let mut dims = [1usize; 3];
        let mut size = [1.0f64; 3];
        for a in 0..3 {
            let extent = (hi[a] - lo[a]).max(0.0);
            dims[a] = ((extent / cell).ceil() as usize).clamp(1, GRID_MAX);
            size[a] = (extent / dims[a] as f64).max(cell.max(f64::MIN_POSITIVE));
        }
        let mut g = Grid {
            origin: lo,
            cell: size,
            dims,
            start: vec![0; dims[0] * dims[1] * dims[2] + 1],
            items: vec![0; n],
            sorted: [Vec::new(), Vec::new(), Vec::new()],
        };
        let keys: Vec<usize> = (0..n)
            .map(|i| g.key([pos[0][i], pos[1][i], pos[2][i]]))
            .collect();
        for &k in &keys {
            g.start[k + 1] += 1;
        }
        for k in 1..g.start.len() {
            g.start[k] += g.start[k - 1];
        }
        let mut fill = g.start.clone();
        for (i, &k) in keys.iter().enumerate() {
            g.items[fill[k] as usize] = i as u32;
            fill[k] += 1;
        }
        for a in 0..3 {
            g.sorted[a] = g
                .items
                .iter()
                .map(|&i| (pos[a][i as usize] - lo[a]) as f32)
                .collect();
        }
        g
    }

    fn index(&self, a: usize, x: f64) -> usize {
        let i = ((x - self.origin[a]) / self.cell[a]).floor();
        if i.is_nan() || i < 0.0 {
            0
        } else {
            (i as usize).min(self.dims[a] - 1)
        }
    }

    fn key(&self, p: [f64; 3]) -> usize {
        let [i, j, k] = [0, 1, 2].map(|a| self.index(a, p[a]));
        (k * self.dims[1] + j) * self.dims[0] + i
    }

    /// Pushes to `out` every point within `r` of `c` (`r²` strictly, in `f32`). Each row of
    /// cells along x is one contiguous run of the sorted positions, tested without a branch.
    fn query(&self, c: [f64; 3], r: f64, out: &mut Vec<u32>) {
        let lo = [0, 1, 2].map(|a| self.index(a, c[a] - r));
        let hi = [0, 1, 2].map(|a| self.index(a, c[a] + r));
        let q = [0, 1, 2].map(|a| (c[a] - self.origin[a]) as f32);
        let r2 = (r * r) as f32;
        let [xs, ys, zs] = &self.sorted;
        for k in lo[2]..=hi[2] {
            for j in lo[1]..=hi[1] {
                let row = (k * self.dims[1] + j) * self.dims[0];
                let (a, b) = (
                    self.start[row + lo[0]] as usize,
                    self.start[row + hi[0] + 1] as usize,
                );
                let mut n = out.len();
                out.resize(n + (b - a), 0);
                for i in a..b {
                    let (dx, dy, dz) = (xs[i] - q[0], ys[i] - q[1], zs[i] - q[2]);
                    out[n] = self.items[i];
                    n += usize::from(dx * dx + dy * dy + dz * dz < r2);
                }
                out.truncate(n);
            }
        }
    }
}

/// What one fixed run of target clusters gives (runs are fixed by the target count, not the
/// thread count, and summed in order: results do not depend on the threads).
struct Part {
    /// Per source: the extra acceleration its perturbed clusters' members give it.
    reactions: Vec<[f64; 3]>,
    /// Per perturbed cluster: its slot and the residuals' mass-weighted mean (the centre's
    /// extra acceleration).
    clusters: Vec<(u32, [f64; 3])>,
    /// The perturbed clusters' members' residuals (less the mean), cluster after cluster, in
    /// member order.
    residual: Vec<[f64; 3]>,
    pairs: u64,
}

/// Reusable buffers of one run of clusters.
#[derive(Default)]
struct Scratch {
    near: Vec<u32>,
    p: [Vec<f32>; 3],
    pm: Vec<f32>,
    react: [Vec<f32>; 3],
}

/// Most runs the targets are cut into (each holds a dense reaction array over the sources).
const PARTS: usize = 32;

/// The near field of this step (see the module docs).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct NearField {
    /// Per store slot: the member's residual acceleration (zero outside `clusters`).
    pub residual: Vec<[f64; 3]>,
    /// The clusters with perturbers, whose members the kicks visit.
    pub clusters: Vec<u32>,
    /// Member–perturber pairs evaluated in the last evaluation.
    pub pairs: u64,
}

impl NearField {
    /// Evaluates the near field of every live cluster of two members or more that `target`
    /// takes, against `sources`: residuals per member, and the centres' and perturbers'
    /// extra accelerations added to `acc` (by slot). `radius2` is each slot's squared radius
    /// (the walk's tidal smoothing), `eps2` the softening², `factor` the radius factor;
    /// `bypassed(c)` says whether the perturbers felt cluster `c` not at all in the walk (a light
    /// cluster under the bypass), else they felt its pull as a point at its centre.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn evaluate(
        &mut self,
        cl: &Clusters,
        store: &ParticleStore,
        radius2: &[f64],
        sources: &Sources,
        eps2: f64,
        factor: f64,
        bypassed: impl Fn(u32) -> bool + Sync,
        target: impl Fn(u32) -> bool + Sync,
        acc: &mut [Vec<f64>; 3],
    ) {
        self.clusters.clear();
        self.pairs = 0;
        self.residual.clear();
        let targets: Vec<u32> = (0..cl.slots() as u32)
            .filter(|&c| cl.alive[c as usize] && cl.size(c) >= 2 && target(c))
            .filter(|&c| radius2.get(c as usize).is_some_and(|&r| r > 0.0))
            .collect();
        if targets.is_empty() || sources.slots.is_empty() {
            return;
        }
        self.residual.resize(store.slots(), [0.0; 3]);
        // Cells of the typical search radius (the median's): a query of a larger cluster
        // visits more cells, and one outlying large cluster does not make every cell coarse.
        let mut radii: Vec<f64> = targets
            .iter()
            .map(|&c| radius2[c as usize].sqrt())
            .collect();
        let mid = radii.len() / 2;
        let typical = *radii.select_nth_unstable_by(mid, f64::total_cmp).1;
        // Cells of half the typical search radius: a query scans 5 × 5 × 5 cells, about 4
        // points for each one it keeps (3 × 3 × 3 cells of the whole radius scan about 6).
        let grid = Grid::new(sources.pos, 0.5 * factor * typical);
        let run = targets.len().div_ceil(PARTS).max(16);
        let tolerance = NEAR_TOLERANCE;
        let acc_walk: &[Vec<f64>; 3] = acc;
        let n_src = sources.slots.len();
        let parts: Vec<Part> = targets
            .par_chunks(run)
            .map(|run| {
                let mut part = Part {
                    reactions: vec![[0.0; 3]; n_src],
                    clusters: Vec::new(),
                    residual: Vec::new(),
                    pairs: 0,
                };
                let mut scratch = Scratch::default();
                for &c in run {
                    let near = &mut scratch.near;
                    near.clear();
                    let r = factor * radius2[c as usize].sqrt();
                    grid.query(cl.centre_of(c), r, near);
                    let i = c as usize;
                    let (r2c, a2) = (
                        radius2[i],
                        (0..3).map(|a| acc_walk[a][i].powi(2)).sum::<f64>(),
                    );
                    // Keep a source whose residual over the cluster, ~m·R²/D⁴, is at least
                    // the tolerance of the pull at the centre.
                    let floor = tolerance * a2.sqrt();
                    let centre = cl.centre_of(c);
                    near.retain(|&p| {
                        let k = p as usize;
                        if tolerance == 0.0 {
                            return sources.slots[k] != c;
                        }
                        let d2: f64 = (0..3)
                            .map(|a| (sources.pos[a][k] - centre[a]).powi(2))
                            .sum();
                        sources.slots[k] != c && sources.mass[k] * r2c >= floor * d2 * d2
                    });
                    if !near.is_empty() {
                        let h2 = radius2[c as usize];
                        one_cluster(
                            cl,
                            store,
                            c,
                            h2,
                            sources,
                            eps2,
                            bypassed(c),
                            &mut scratch,
                            &mut part,
                        );
                    }
                }
                part
            })
            .collect();
        for part in parts {
            for (k, extra) in part.reactions.iter().enumerate() {
                let s = sources.slots[k] as usize;
                for (axis, e) in acc.iter_mut().zip(extra) {
                    axis[s] += e;
                }
            }
            let mut residuals = part.residual.into_iter();
            for (c, mean) in part.clusters {
                for (axis, m) in acc.iter_mut().zip(mean) {
                    axis[c as usize] += m;
                }
                for (s, res) in cl.members(c).zip(residuals.by_ref()) {
                    self.residual[s] = res;
                }
                self.clusters.push(c);
            }
            self.pairs += part.pairs;
        }
    }

    /// One half kick `h` of the residuals: each member's velocity changes by `h·r_i`, through
    /// `Φ⁻¹` into its stored offsets.
    pub(crate) fn kick(&self, cl: &mut Clusters, store: &mut ParticleStore, h: f64) {
        for &c in &self.clusters {
            if cl.alive[c as usize] {
                cl.kick_members(store, c, |s| self.residual[s].map(|r| h * r));
            }
        }
    }
}

/// Lanes of the pair kernel: perturbers are padded to a multiple with massless ones.
const PAIR_LANES: usize = 8;

/// One member against the perturbers, all relative to the cluster's centre, in `f32` (the
/// residual is a difference of pulls at points a few cluster radii from the sources, so single
/// precision costs ~1e-6 of it): returns `Σ_k m_k w_k d_k` (`d_k` from the member at `q` to
/// perturber `k`, `w_k = 1/(|d_k|² + ε²)^{3/2}`) and subtracts `m_i w_k d_k` from perturber
/// `k`'s reaction. Lane accumulators so that the loop packs into SIMD lanes (`vectorised`
/// compiles it for AVX2 where the CPU has it).
/// The scalar reference of the pair kernel (and its fallback off AVX2): see [`member_pairs`].
/// Indexed by lane on purpose: the accumulators mirror the SIMD kernel's lanes.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn member_pairs_scalar(
    q: [f32; 3],
    mi: f32,
    eps2: f32,
    p: [&[f32]; 3],
    pm: &[f32],
    react: [&mut [f32]; 3],
) -> [f64; 3] {
    let n = pm.len();
    debug_assert!(
        n.is_multiple_of(PAIR_LANES),
        "perturbers are padded to whole lanes"
    );
    let (px, py, pz) = (&p[0][..n], &p[1][..n], &p[2][..n]);
    let [rx, ry, rz] = react;
    let (rx, ry, rz) = (&mut rx[..n], &mut ry[..n], &mut rz[..n]);
    let mut acc = [[0.0f32; PAIR_LANES]; 3];
    for k0 in (0..n).step_by(PAIR_LANES) {
        for l in 0..PAIR_LANES {
            let k = k0 + l;
            let (dx, dy, dz) = (px[k] - q[0], py[k] - q[1], pz[k] - q[2]);
            let s = dx * dx + dy * dy + dz * dz + eps2;
            // A source at the member itself (no softening) pulls nothing.
            let w = if s > 0.0 { 1.0 / (s * s.sqrt()) } else { 0.0 };
            let (mw, iw) = (pm[k] * w, mi * w);
            acc[0][l] += mw * dx;
            acc[1][l] += mw * dy;
            acc[2][l] += mw * dz;
            rx[k] -= iw * dx;
            ry[k] -= iw * dy;
            rz[k] -= iw * dz;
        }
    }
    acc.map(|lanes| lanes.iter().map(|&x| f64::from(x)).sum())
}

/// The pair kernel, one member against the padded perturbers: the AVX2 build where the CPU
/// has it (LLVM packs the scalar loop across x, y, z, not across perturbers: measured 7 ns a
/// pair), else [`member_pairs_scalar`].
fn member_pairs(
    q: [f32; 3],
    mi: f32,
    eps2: f32,
    p: [&[f32]; 3],
    pm: &[f32],
    react: [&mut [f32]; 3],
) -> [f64; 3] {
    #[cfg(target_arch = "x86_64")]
    if crate::dynamics::gravity::kernel::has_avx2() {
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        return unsafe { member_pairs_avx2(q, mi, eps2, p, pm, react) };
    }
    member_pairs_scalar(q, mi, eps2, p, pm, react)
}

/// [`member_pairs_scalar`] in AVX2 intrinsics: eight perturbers a lane vector, fused
/// multiply-adds, and `1/s^{3/2}` from the reciprocal square root estimate and a Newton step.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn member_pairs_avx2(
    q: [f32; 3],
    mi: f32,
    eps2: f32,
    p: [&[f32]; 3],
    pm: &[f32],
    react: [&mut [f32]; 3],
) -> [f64; 3] {
    use std::arch::x86_64::*;
    let n = pm
        .len()
        .min(p[0].len())
        .min(p[1].len())
        .min(p[2].len())
        .min(react[0].len())
        .min(react[1].len())
        .min(react[2].len());
    let [rx, ry, rz] = react;
    let (qx, qy, qz) = (
        _mm256_set1_ps(q[0]),
        _mm256_set1_ps(q[1]),
        _mm256_set1_ps(q[2]),
    );
    let (e2, m_i) = (_mm256_set1_ps(eps2), _mm256_set1_ps(mi));
    let (half, three_halves) = (_mm256_set1_ps(0.5), _mm256_set1_ps(1.5));
    let zero = _mm256_setzero_ps();
    let (mut ax, mut ay, mut az) = (zero, zero, zero);
    let mut k = 0;
    while k + PAIR_LANES <= n {
        // SAFETY: k + 8 <= n <= the length of every array read and written.
        unsafe {
            let dx = _mm256_sub_ps(_mm256_loadu_ps(p[0].as_ptr().add(k)), qx);
            let dy = _mm256_sub_ps(_mm256_loadu_ps(p[1].as_ptr().add(k)), qy);
            let dz = _mm256_sub_ps(_mm256_loadu_ps(p[2].as_ptr().add(k)), qz);
            let s = _mm256_fmadd_ps(dz, dz, _mm256_fmadd_ps(dy, dy, _mm256_fmadd_ps(dx, dx, e2)));
            // 1/sqrt(s) from the hardware estimate (12 bits) and one Newton step (~23 bits):
            // a third of sqrt and div's cost, the error ~1e-7 of a residual.
            let y = _mm256_rsqrt_ps(s);
            let y = _mm256_mul_ps(
                y,
                _mm256_fnmadd_ps(_mm256_mul_ps(half, s), _mm256_mul_ps(y, y), three_halves),
            );
            // Zero where s = 0 (a source at the member, no softening): it pulls nothing.
            let w = _mm256_and_ps(
                _mm256_mul_ps(_mm256_mul_ps(y, y), y),
                _mm256_cmp_ps::<_CMP_GT_OQ>(s, zero),
            );
            let mw = _mm256_mul_ps(_mm256_loadu_ps(pm.as_ptr().add(k)), w);
            ax = _mm256_fmadd_ps(mw, dx, ax);
            ay = _mm256_fmadd_ps(mw, dy, ay);
            az = _mm256_fmadd_ps(mw, dz, az);
            let iw = _mm256_mul_ps(m_i, w);
            let (px, py, pz) = (
                rx.as_mut_ptr().add(k),
                ry.as_mut_ptr().add(k),
                rz.as_mut_ptr().add(k),
            );
            _mm256_storeu_ps(px, _mm256_fnmadd_ps(iw, dx, _mm256_loadu_ps(px)));
            _mm256_storeu_ps(py, _mm256_fnmadd_ps(iw, dy, _mm256_loadu_ps(py)));
            _mm256_storeu_ps(pz, _mm256_fnmadd_ps(iw, dz, _mm256_loadu_ps(pz)));
        }
        k += PAIR_LANES;
    }
    let sum = |v: __m256| {
        let mut o = [0.0f32; PAIR_LANES];
        // SAFETY: `o` holds exactly 8 f32.
        unsafe { _mm256_storeu_ps(o.as_mut_ptr(), v) };
        o.iter().map(|&x| f64::from(x)).sum::<f64>()
    };
    [sum(ax), sum(ay), sum(az)]
}

/// The tidal tensor `Σ m (3 d dᵀ / s^{5/2} − I / s^{3/2})`, `s = |d|² + h2` (softening² plus
/// the cluster's smoothing), of the padded perturbers at `p` (relative to the centre): the
/// AVX2 build where the CPU has it, else [`centre_tidal_scalar`]. Components xx, yy, zz, xy,
/// xz, yz.
fn centre_tidal(p: [&[f32]; 3], pm: &[f32], h2: f32) -> [f64; 6] {
    #[cfg(target_arch = "x86_64")]
    if crate::dynamics::gravity::kernel::has_avx2() {
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        return unsafe { centre_tidal_avx2(p, pm, h2) };
    }
    centre_tidal_scalar(p, pm, h2)
}

/// The scalar reference of [`centre_tidal`].
fn centre_tidal_scalar(p: [&[f32]; 3], pm: &[f32], h2: f32) -> [f64; 6] {
    let mut t = [0.0f64; 6];
    for k in 0..pm.len() {
        let d = [p[0][k], p[1][k], p[2][k]];
        let s = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + h2;
        let w3 = pm[k] / (s * s.sqrt());
        let w5 = 3.0 * w3 / s;
        let terms = [
            w5 * d[0] * d[0] - w3,
            w5 * d[1] * d[1] - w3,
            w5 * d[2] * d[2] - w3,
            w5 * d[0] * d[1],
            w5 * d[0] * d[2],
            w5 * d[1] * d[2],
        ];
        for (acc, x) in t.iter_mut().zip(terms) {
            *acc += f64::from(x);
        }
    }
    t
}

/// [`centre_tidal_scalar`] in AVX2 intrinsics, eight perturbers a lane vector.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn centre_tidal_avx2(p: [&[f32]; 3], pm: &[f32], h2: f32) -> [f64; 6] {
    use std::arch::x86_64::*;
    let n = pm.len().min(p[0].len()).min(p[1].len()).min(p[2].len());
    let (e2, three) = (_mm256_set1_ps(h2), _mm256_set1_ps(3.0));
    let mut acc = [_mm256_setzero_ps(); 6];
    let mut k = 0;
    while k + PAIR_LANES <= n {
        // SAFETY: k + 8 <= n <= the length of every array read.
        let (dx, dy, dz, m) = unsafe {
            (
                _mm256_loadu_ps(p[0].as_ptr().add(k)),
                _mm256_loadu_ps(p[1].as_ptr().add(k)),
                _mm256_loadu_ps(p[2].as_ptr().add(k)),
                _mm256_loadu_ps(pm.as_ptr().add(k)),
            )
        };
        let s = _mm256_fmadd_ps(dz, dz, _mm256_fmadd_ps(dy, dy, _mm256_fmadd_ps(dx, dx, e2)));
        let w3 = _mm256_div_ps(m, _mm256_mul_ps(s, _mm256_sqrt_ps(s)));
        let w5 = _mm256_div_ps(_mm256_mul_ps(three, w3), s);
        acc[0] = _mm256_add_ps(acc[0], _mm256_fmsub_ps(_mm256_mul_ps(w5, dx), dx, w3));
        acc[1] = _mm256_add_ps(acc[1], _mm256_fmsub_ps(_mm256_mul_ps(w5, dy), dy, w3));
        acc[2] = _mm256_add_ps(acc[2], _mm256_fmsub_ps(_mm256_mul_ps(w5, dz), dz, w3));
        acc[3] = _mm256_fmadd_ps(_mm256_mul_ps(w5, dx), dy, acc[3]);
        acc[4] = _mm256_fmadd_ps(_mm256_mul_ps(w5, dx), dz, acc[4]);
        acc[5] = _mm256_fmadd_ps(_mm256_mul_ps(w5, dy), dz, acc[5]);
        k += PAIR_LANES;
    }
    acc.map(|v| {
        let mut o = [0.0f32; PAIR_LANES];
        // SAFETY: `o` holds exactly 8 f32.
        unsafe { _mm256_storeu_ps(o.as_mut_ptr(), v) };
        o.iter().map(|&x| f64::from(x)).sum::<f64>()
    })
}

/// The near field of cluster `c` (squared radius `h2`) against the perturbers in
/// `scratch.near`: its members' residuals and mean into `part`, and the perturbers' reactions
/// added to `part.reactions`.
#[allow(clippy::too_many_arguments)]
fn one_cluster(
    cl: &Clusters,
    store: &ParticleStore,
    c: u32,
    h2: f64,
    sources: &Sources,
    eps2: f64,
    bypassed: bool,
    scratch: &mut Scratch,
    part: &mut Part,
) {
    let centre = cl.centre_of(c);
    let Scratch { near, p, pm, react } = scratch;
    let np = near.len();
    // Perturbers relative to the centre, padded with massless ones far away.
    let padded = np.next_multiple_of(PAIR_LANES);
    for a in 0..3 {
        p[a].clear();
        p[a].resize(padded, 1e6);
        react[a].clear();
        react[a].resize(padded, 0.0);
    }
    pm.clear();
    pm.resize(padded, 0.0);
    for (k, &src) in near.iter().enumerate() {
        for a in 0..3 {
            p[a][k] = (sources.pos[a][src as usize] - centre[a]) as f32;
        }
        pm[k] = sources.mass[src as usize] as f32;
    }
    let eps2_32 = eps2 as f32;
    let pp = [&p[0][..], &p[1][..], &p[2][..]];
    // At the centre: the perturbers' pull G, by the members' kernel, whose reaction with the
    // cluster's mass negated takes back the point pull the walk gave each perturber (unless
    // the perturbers bypass the light band); and their tidal tensor, smoothed as the walk
    // took it.
    let g = {
        let m_c = if bypassed { 0.0 } else { -cl.mass_of(c) as f32 };
        let [rx, ry, rz] = react;
        member_pairs([0.0; 3], m_c, eps2_32, pp, pm, [rx, ry, rz])
    };
    let t = matrix(centre_tidal(pp, pm, (eps2 + h2) as f32));
    let first = part.residual.len();
    let (mut sum, mut mass) = ([0.0f64; 3], 0.0f64);
    for s in cl.members(c) {
        let (x, _) = cl.member_state(store, c, s);
        let mi = f64::from(store.mass[s]);
        let dx = [0, 1, 2].map(|a| x[a] - centre[a]);
        let q = dx.map(|v| v as f32);
        let [rx, ry, rz] = react;
        let pull = member_pairs(q, mi as f32, eps2_32, pp, pm, [rx, ry, rz]);
        let mut r = [0.0; 3];
        for a in 0..3 {
            r[a] = pull[a] - (g[a] + t[a][0] * dx[0] + t[a][1] * dx[1] + t[a][2] * dx[2]);
            sum[a] += mi * r[a];
        }
        mass += mi;
        part.residual.push(r);
    }
    let mean = if mass > 0.0 {
        sum.map(|x| x / mass)
    } else {
        [0.0; 3]
    };
    for r in &mut part.residual[first..] {
        for a in 0..3 {
            r[a] -= mean[a];
        }
    }
    for (k, &src) in near.iter().enumerate() {
        let to = &mut part.reactions[src as usize];
        for a in 0..3 {
            to[a] += f64::from(react[a][k]);
        }
    }
    part.pairs += ((part.residual.len() - first) * np) as u64;
    part.clusters.push((c, mean));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pair_kernel_agrees_with_its_scalar_reference() {
        let n = 24;
        let f = |i: usize, a: usize| ((i * (5 + a) + 3 * a) % 17) as f32 * 0.13 - 1.0;
        let p: [Vec<f32>; 3] = [0, 1, 2].map(|a| (0..n).map(|i| f(i, a)).collect());
        let pm: Vec<f32> = (0..n).map(|i| 1e-3 * (1 + i % 5) as f32).collect();
        let q = [0.05, -0.1, 0.02];
        let run = |avx: bool| {
            let mut r: [Vec<f32>; 3] = [0, 1, 2].map(|_| vec![0.5f32; n]);
            let [rx, ry, rz] = &mut r;
            let pp = [&p[0][..], &p[1][..], &p[2][..]];
            let pull = if avx {
                member_pairs(q, 2e-4, 1e-4, pp, &pm, [rx, ry, rz])
            } else {
                member_pairs_scalar(q, 2e-4, 1e-4, pp, &pm, [rx, ry, rz])
            };
            (pull, r)
        };
        let (a, ra) = run(true);
        let (b, rb) = run(false);
        for ax in 0..3 {
            assert!(
                (a[ax] - b[ax]).abs() <= 1e-5 * b[ax].abs().max(1e-3),
                "{a:?} {b:?}"
            );
            for k in 0..n {
                let (x, y) = (ra[ax][k], rb[ax][k]);
                assert!(
                    (x - y).abs() <= 1e-6 * y.abs().max(1e-3),
                    "reaction {k}: {x} {y}"
                );
            }
        }
    }

    #[test]
    fn the_centre_tidal_kernel_agrees_with_its_scalar_reference() {
        let n = 16;
        let f = |i: usize, a: usize| ((i * (5 + a) + 3 * a) % 17) as f32 * 0.13 - 1.0;
        let p: [Vec<f32>; 3] = [0, 1, 2].map(|a| (0..n).map(|i| f(i, a)).collect());
        let pm: Vec<f32> = (0..n).map(|i| 1e-3 * (1 + i % 5) as f32).collect();
        let pp = [&p[0][..], &p[1][..], &p[2][..]];
        let (a, b) = (
            centre_tidal(pp, &pm, 0.01),
            centre_tidal_scalar(pp, &pm, 0.01),
        );
        let scale = b.iter().map(|x| x.abs()).fold(0.0, f64::max);
        for k in 0..6 {
            assert!((a[k] - b[k]).abs() <= 1e-5 * scale, "{a:?} {b:?}");
        }
        // Against the f64 formula for one source.
        let d = [0.3f64, -0.2, 0.1];
        let s = d.iter().map(|x| x * x).sum::<f64>() + 0.01;
        let want_xy = 2e-3 * 3.0 * d[0] * d[1] / s.powf(2.5);
        let one = centre_tidal_scalar([&[0.3], &[-0.2], &[0.1]], &[2e-3], 0.01);
        assert!((one[3] - want_xy).abs() <= 1e-6 * want_xy.abs());
    }

    #[test]
    fn the_grid_finds_the_points_within_the_radius() {
        let n = 500;
        let pos: [Vec<f64>; 3] = [0, 1, 2].map(|a| {
            (0..n)
                .map(|i| ((i * (7 + 3 * a) + a * 11) % 97) as f64 * 0.1 - 4.0)
                .collect()
        });
        let p = [&pos[0][..], &pos[1][..], &pos[2][..]];
        let grid = Grid::new(p, 0.7);
        for (c, r) in [
            ([0.0, 0.0, 0.0], 1.0),
            ([3.9, -4.0, 0.5], 2.5),
            ([50.0, 0.0, 0.0], 3.0),
        ] {
            let mut got = Vec::new();
            grid.query(c, r, &mut got);
            got.sort_unstable();
            let within = |i: u32, f: f64| {
                (0..3)
                    .map(|a| (p[a][i as usize] - c[a]).powi(2))
                    .sum::<f64>()
                    < (f * r).powi(2)
            };
            // Everything inside is found, nothing outside (up to f32 rounding at the edge).
            let inside: Vec<u32> = (0..n as u32).filter(|&i| within(i, 1.0 - 1e-5)).collect();
            assert!(
                inside.iter().all(|i| got.contains(i)),
                "centre {c:?} radius {r}"
            );
            assert!(
                got.iter().all(|&i| within(i, 1.0 + 1e-5)),
                "centre {c:?} radius {r}"
            );
            assert!(!inside.is_empty() || c[0] > 10.0);
        }
    }
}
