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
//!   (I + X)ᵀ Δv)`, and nothing is inverted ([`Clusters::kick_members`]).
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

    /// Pushes to `out` every point of `pos` within `r` of `c` (`r²` strictly).
    fn query(&self, pos: [&[f64]; 3], c: [f64; 3], r: f64, out: &mut Vec<u32>) {
        let lo = [0, 1, 2].map(|a| self.index(a, c[a] - r));
        let hi = [0, 1, 2].map(|a| self.index(a, c[a] + r));
        let r2 = r * r;
        for k in lo[2]..=hi[2] {
            for j in lo[1]..=hi[1] {
                let row = (k * self.dims[1] + j) * self.dims[0];
                let (a, b) = (self.start[row + lo[0]], self.start[row + hi[0] + 1]);
                for &p in &self.items[a as usize..b as usize] {
                    let p = p as usize;
                    let d2: f64 = (0..3).map(|a| (pos[a][p] - c[a]).powi(2)).sum();
                    if d2 < r2 {
                        out.push(p as u32);
                    }
                }
            }
        }
    }
}

/// What one cluster's near field gives.
struct ClusterNear {
    c: u32,
    /// The members' residual (less their mean), in member order.
    residual: Vec<[f64; 3]>,
    /// The residuals' mass-weighted mean: the centre's extra acceleration.
    mean: [f64; 3],
    /// Per perturber (index into the sources): its extra acceleration.
    reactions: Vec<(u32, [f64; 3])>,
    pairs: u64,
}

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
    /// with `bypass` the perturbers felt no light cluster in the walk.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn evaluate(
        &mut self,
        cl: &Clusters,
        store: &ParticleStore,
        radius2: &[f64],
        sources: &Sources,
        eps2: f64,
        factor: f64,
        bypass: bool,
        target: impl Fn(u32) -> bool + Sync,
        acc: &mut [Vec<f64>; 3],
    ) {
        self.clusters.clear();
        self.pairs = 0;
        self.residual.clear();
        self.residual.resize(store.slots(), [0.0; 3]);
        let targets: Vec<u32> = (0..cl.slots() as u32)
            .filter(|&c| cl.alive[c as usize] && cl.size(c) >= 2 && target(c))
            .filter(|&c| radius2.get(c as usize).is_some_and(|&r| r > 0.0))
            .collect();
        if targets.is_empty() || sources.slots.is_empty() {
            return;
        }
        let r_max = targets
            .iter()
            .map(|&c| radius2[c as usize].sqrt())
            .fold(0.0, f64::max);
        let grid = Grid::new(sources.pos, factor * r_max);
        let results: Vec<ClusterNear> = targets
            .par_iter()
            .filter_map(|&c| {
                let mut near = Vec::new();
                let centre = cl.centre_of(c);
                let r = factor * radius2[c as usize].sqrt();
                grid.query(sources.pos, centre, r, &mut near);
                near.retain(|&p| sources.slots[p as usize] != c);
                (!near.is_empty()).then(|| {
                    one_cluster(
                        cl,
                        store,
                        c,
                        radius2[c as usize],
                        &near,
                        sources,
                        eps2,
                        bypass,
                    )
                })
            })
            .collect();
        for r in results {
            let c = r.c as usize;
            for (axis, m) in acc.iter_mut().zip(r.mean) {
                axis[c] += m;
            }
            for &(src, extra) in &r.reactions {
                let s = sources.slots[src as usize] as usize;
                for (axis, e) in acc.iter_mut().zip(extra) {
                    axis[s] += e;
                }
            }
            for (s, res) in cl.members(r.c).zip(r.residual) {
                self.residual[s] = res;
            }
            self.clusters.push(r.c);
            self.pairs += r.pairs;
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

/// Softened pull weight `1/s^{3/2}` of `d²`.
#[inline(always)]
fn weight(d2: f64, eps2: f64) -> f64 {
    let s = d2 + eps2;
    1.0 / (s * s.sqrt())
}

#[allow(clippy::too_many_arguments)]
fn one_cluster(
    cl: &Clusters,
    store: &ParticleStore,
    c: u32,
    h2: f64,
    near: &[u32],
    sources: &Sources,
    eps2: f64,
    bypass: bool,
) -> ClusterNear {
    let centre = cl.centre_of(c);
    let np = near.len();
    let px: Vec<[f64; 3]> = near
        .iter()
        .map(|&p| [0, 1, 2].map(|a| sources.pos[a][p as usize]))
        .collect();
    let pm: Vec<f64> = near.iter().map(|&p| sources.mass[p as usize]).collect();
    // At the centre: the perturbers' pull G and tidal tensor TT (smoothed as the walk took it).
    let mut g = [0.0; 3];
    let mut tt = [0.0; 6];
    let mut w_centre = vec![0.0; np];
    for k in 0..np {
        let d = [0, 1, 2].map(|a| px[k][a] - centre[a]);
        let d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        let w = weight(d2, eps2);
        w_centre[k] = w;
        for a in 0..3 {
            g[a] += pm[k] * w * d[a];
        }
        let st = d2 + eps2 + h2;
        let w3 = 1.0 / (st * st.sqrt());
        let w5 = 3.0 * w3 / st;
        let m = pm[k];
        tt[0] += m * (w5 * d[0] * d[0] - w3);
        tt[1] += m * (w5 * d[1] * d[1] - w3);
        tt[2] += m * (w5 * d[2] * d[2] - w3);
        tt[3] += m * w5 * d[0] * d[1];
        tt[4] += m * w5 * d[0] * d[2];
        tt[5] += m * w5 * d[1] * d[2];
    }
    let t = matrix(tt);
    let members: Vec<usize> = cl.members(c).collect();
    let mut residual = Vec::with_capacity(members.len());
    let mut reactions = vec![[0.0f64; 3]; np];
    let (mut sum, mut mass) = ([0.0f64; 3], 0.0f64);
    for &s in &members {
        let (x, _) = cl.member_state(store, c, s);
        let mi = f64::from(store.mass[s]);
        let mut r = [0.0; 3];
        for k in 0..np {
            let d = [0, 1, 2].map(|a| px[k][a] - x[a]);
            let w = weight(d[0] * d[0] + d[1] * d[1] + d[2] * d[2], eps2);
            for a in 0..3 {
                r[a] += pm[k] * w * d[a];
                // The member pulls the perturber back.
                reactions[k][a] -= mi * w * d[a];
            }
        }
        let dx = [0, 1, 2].map(|a| x[a] - centre[a]);
        for a in 0..3 {
            r[a] -= g[a] + t[a][0] * dx[0] + t[a][1] * dx[1] + t[a][2] * dx[2];
            sum[a] += mi * r[a];
        }
        mass += mi;
        residual.push(r);
    }
    let mean = if mass > 0.0 {
        sum.map(|x| x / mass)
    } else {
        [0.0; 3]
    };
    for r in &mut residual {
        for a in 0..3 {
            r[a] -= mean[a];
        }
    }
    if !bypass {
        // The walk gave each perturber the cluster's pull as a point at the centre: take it
        // back, so that it feels the members instead.
        let m_c = cl.mass_of(c);
        for k in 0..np {
            for a in 0..3 {
                reactions[k][a] += m_c * w_centre[k] * (px[k][a] - centre[a]);
            }
        }
    }
    ClusterNear {
        c,
        residual,
        mean,
        reactions: near.iter().copied().zip(reactions).collect(),
        pairs: (members.len() * np) as u64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_finds_exactly_the_points_within_the_radius() {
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
            grid.query(p, c, r, &mut got);
            got.sort_unstable();
            let want: Vec<u32> = (0..n as u32)
                .filter(|&i| {
                    (0..3)
                        .map(|a| (p[a][i as usize] - c[a]).powi(2))
                        .sum::<f64>()
                        < r * r
                })
                .collect();
            assert_eq!(got, want, "centre {c:?} radius {r}");
        }
    }
}
