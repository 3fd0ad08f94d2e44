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
//!   [`crate::scene::NbodyScene::near_field`]; for the galaxy [`default_factor`] of its star
//!   count). A source of mass `m` at distance `D` leaves a residual of order `m·R²/D⁴` over the
//!   cluster, so `f` sets the error left to the linearised far field.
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

mod grid;
mod kernels;

use grid::Grid;
use kernels::{centre_tidal, member_pairs, member_pairs2, PAIR_LANES};

/// The near-field radius factor `f` of a galaxy of 10,000 stars or fewer: perturbers within `f`
/// cluster radii.
pub const NEAR_FACTOR: f64 = 3.0;

/// The default near-field radius factor for a galaxy of `stars` stars: [`NEAR_FACTOR`] up to
/// 10,000 stars, then falling as `sqrt(10⁴ / stars)` (as the galaxy's breadth does) to 1 from
/// 90,000 stars on. Measured (`slod compare galaxy`, linear k = 64, lock-step means, speed-up
/// over Barnes-Hut θ = 0.5 at density error; 2-core Xeon, 2026-12-17): at 10,000 stars
/// (4 time units) f = 3 gave 1.03–1.10× at 0.034, f = 1.5 1.22× at 0.048 and f = 0.5 1.37× at
/// 0.138, so f stays 3 there; at 100,000 stars (1 time unit) f = 3 gave 1.35× at 0.001, f = 1.5
/// 1.96× at 0.002 and f = 1 2.19× at 0.002 (Barnes-Hut θ = 0.5: 0.002). With more stars each
/// heavy star is lighter (the mass spectrum is fixed), so fewer of them need exact pairs for
/// the same error. Between the two measured counts the curve is an interpolation.
pub fn default_factor(stars: usize) -> f64 {
    (NEAR_FACTOR * (1e4 / stars.max(1) as f64).sqrt()).clamp(1.0, NEAR_FACTOR)
}

/// The near field's tolerance: a source within the radius acts exactly only if its residual
/// over the cluster, about `m·R²/D⁴`, is at least this fraction of the pull at the centre
/// (tested in the perturber grid's pass over the sources, so it costs no extra read).
/// `slod compare galaxy --stars 10000 --seconds 4` (2-core Xeon, 2026-12-17, linear, speed-up
/// over Barnes-Hut θ = 0.5 and density error; two runs at 0 and 1e-4, one at the others):
///
/// | tolerance | k = 16 | k = 32 | k = 64 |
/// |---|---|---|---|
/// | 0 | 0.68–0.71× at 0.034 | 0.82–0.85× at 0.037 | 0.95× at 0.034 |
/// | 1e-4 | 0.75–0.76× at 0.035 | 0.90× at 0.038 | 1.03× at 0.034 |
/// | 3e-4 | 0.83× at 0.040 | 0.99× at 0.044 | |
/// | 1e-3 | 0.92× at 0.055 | 1.10× at 0.056 | |
///
/// 1e-4 drops a fifth of the pairs (`slod run galaxy --stars 10000 --seconds 1 --model linear
/// --max-cluster 16`: 5.81 → 5.08 M interactions a step, the walk's 1.94 M included) for a
/// thousandth of density error (energy drift at t = 1 1.94e-4 → 1.97e-4); 1e-3 crosses the 0.05 and is dominated by Barnes-Hut θ = 0.7
/// (1.19× at 0.053). Before the test moved into the grid's pass, 1e-3 bought nothing: the
/// search read every candidate's position again and cost what the pairs saved.
pub const NEAR_TOLERANCE: f64 = 1e-4;

/// The heavy bodies that may perturb: cluster slots, positions and masses.
pub(crate) struct Sources<'a> {
    /// Cluster slot of each source.
    pub slots: &'a [u32],
    /// Positions per axis.
    pub pos: [&'a [f64]; 3],
    /// Masses.
    pub mass: &'a [f64],
}

/// What one fixed run of target clusters gives (runs are fixed by the target count, not the
/// thread count, and summed in order: results do not depend on the threads).
struct Part {
    /// The sources its clusters' members perturbed, each with the extra acceleration they give
    /// it (summed in cluster order).
    reactions: Vec<(u32, [f64; 3])>,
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

/// Most runs the targets are cut into.
const PARTS: usize = 32;

/// A run's reactions, summed densely by source in a buffer its thread keeps from step to step,
/// and handed back sparse: a run touches a few of the sources, and a dense array per run was
/// zeroed and merged whole (32 × 11,800 sources a step at 100,000 stars).
#[derive(Default)]
struct Reactions {
    sum: Vec<[f64; 3]>,
    /// The run that last touched each source: `sum` holds this run's value only where it is
    /// `run`.
    stamp: Vec<u32>,
    run: u32,
    touched: Vec<u32>,
}

impl Reactions {
    /// Starts a run over `n` sources.
    fn begin(&mut self, n: usize) {
        if self.sum.len() < n {
            self.sum.resize(n, [0.0; 3]);
            self.stamp.resize(n, 0);
        }
        self.run = self.run.wrapping_add(1);
        if self.run == 0 {
            self.stamp.fill(0);
            self.run = 1;
        }
        self.touched.clear();
    }

    #[inline]
    fn add(&mut self, src: u32, v: [f32; 3]) {
        let k = src as usize;
        if self.stamp[k] != self.run {
            self.stamp[k] = self.run;
            self.sum[k] = [0.0; 3];
            self.touched.push(src);
        }
        for (to, v) in self.sum[k].iter_mut().zip(v) {
            *to += f64::from(v);
        }
    }

    /// The run's reactions, by source in the order first touched.
    fn finish(&self) -> Vec<(u32, [f64; 3])> {
        self.touched
            .iter()
            .map(|&k| (k, self.sum[k as usize]))
            .collect()
    }
}

thread_local! {
    static REACTIONS: std::cell::RefCell<Reactions> = std::cell::RefCell::default();
}

/// The near field of this step (see the module docs).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct NearField {
    /// Per store slot: the member's residual acceleration (read only for the members of
    /// `clusters`; other slots hold whatever an earlier evaluation left).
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
        let targets: Vec<u32> = (0..cl.slots() as u32)
            .filter(|&c| cl.alive[c as usize] && cl.size(c) >= 2 && target(c))
            .filter(|&c| radius2.get(c as usize).is_some_and(|&r| r > 0.0))
            .collect();
        if targets.is_empty() || sources.slots.is_empty() {
            return;
        }
        if self.residual.len() < store.slots() {
            self.residual.resize(store.slots(), [0.0; 3]);
        }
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
        let grid = Grid::new(sources.pos, sources.mass, 0.5 * factor * typical);
        let run = targets.len().div_ceil(PARTS).max(16);
        let tolerance = NEAR_TOLERANCE;
        let acc_walk: &[Vec<f64>; 3] = acc;
        let n_src = sources.slots.len();
        let parts: Vec<Part> = targets
            .par_chunks(run)
            .map(|run| {
                let mut part = Part {
                    reactions: Vec::new(),
                    clusters: Vec::new(),
                    residual: Vec::new(),
                    pairs: 0,
                };
                let mut scratch = Scratch::default();
                // No rayon call below, so no other run can start on this thread while the
                // buffer is borrowed.
                REACTIONS.with_borrow_mut(|reactions| {
                    reactions.begin(n_src);
                    for &c in run {
                        let near = &mut scratch.near;
                        near.clear();
                        let r = factor * radius2[c as usize].sqrt();
                        let i = c as usize;
                        // Keep a source whose residual over the cluster, ~m·R²/D⁴, is at least
                        // the tolerance of the pull at the centre: m ≥ (tolerance·|a|/R²)·D⁴,
                        // tested in the grid's pass (without another read of the sources).
                        let a2 = (0..3).map(|a| acc_walk[a][i].powi(2)).sum::<f64>();
                        let w = (tolerance * a2.sqrt() / radius2[i]) as f32;
                        grid.query(cl.centre_of(c), r, w, near);
                        near.retain(|&p| sources.slots[p as usize] != c);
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
                                reactions,
                                &mut part,
                            );
                        }
                    }
                    part.reactions = reactions.finish();
                });
                part
            })
            .collect();
        for part in parts {
            for &(k, extra) in &part.reactions {
                let s = sources.slots[k as usize] as usize;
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
        cl.kick_members(store, &self.clusters, |s| self.residual[s].map(|r| h * r));
    }
}

/// The near field of cluster `c` (squared radius `h2`) against the perturbers in
/// `scratch.near`: its members' residuals and mean into `part`, and the perturbers' reactions
/// added to the run's `reactions` (which hand them to `part.reactions` when the run ends).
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
    reactions: &mut Reactions,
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
    let phi = cl.phi_once(c);
    let mut residual = |mi: f64, dx: [f64; 3], pull: [f64; 3]| {
        let mut r = [0.0; 3];
        for a in 0..3 {
            r[a] = pull[a] - (g[a] + t[a][0] * dx[0] + t[a][1] * dx[1] + t[a][2] * dx[2]);
            sum[a] += mi * r[a];
        }
        mass += mi;
        part.residual.push(r);
    };
    let member = |s: usize| {
        let x = cl.member_position_by(phi.as_ref(), store, c, s);
        let dx: [f64; 3] = std::array::from_fn(|a| x[a] - centre[a]);
        (f64::from(store.mass[s]), dx)
    };
    // Two members a pass over the perturbers (the same bits as one after the other).
    let (start, end) = (cl.members(c).start, cl.members(c).end);
    let mut s = start;
    let [rx, ry, rz] = react;
    while s + 2 <= end {
        let (a, b) = (member(s), member(s + 1));
        let q = [a.1.map(|v| v as f32), b.1.map(|v| v as f32)];
        let mi = [a.0 as f32, b.0 as f32];
        let [pa, pb] = member_pairs2(q, mi, eps2_32, pp, pm, [&mut *rx, &mut *ry, &mut *rz]);
        residual(a.0, a.1, pa);
        residual(b.0, b.1, pb);
        s += 2;
    }
    if s < end {
        let (mi, dx) = member(s);
        let q = dx.map(|v| v as f32);
        let pull = member_pairs(
            q,
            mi as f32,
            eps2_32,
            pp,
            pm,
            [&mut *rx, &mut *ry, &mut *rz],
        );
        residual(mi, dx, pull);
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
        reactions.add(src, [react[0][k], react[1][k], react[2][k]]);
    }
    part.pairs += ((part.residual.len() - first) * np) as u64;
    part.clusters.push((c, mean));
}
