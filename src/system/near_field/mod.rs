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
//! * **Two tiers.** Only the perturbers within [`NEAR_EXACT`] radii are summed in exact pairs
//!   with every member; those between it and `f·R` enter through their pull's expansion about
//!   the centre to second order, summed once a cluster (`expansion.rs`): one pass over them
//!   instead of one a member.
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
//! * **Cadence** (the impulse method of multiple time-stepping: Grubmüller, Heller, Windemuth
//!   and Schulten 1991; Tuckerman, Berne and Martyna's r-RESPA, 1992). The residuals are a
//!   correction to the walk's linearised pull, and they change as the perturbers move across
//!   the cluster; where they change slowly, a cluster's near field is evaluated every `n`
//!   steps, and each evaluation kicks with the impulse of the steps around it (half those
//!   since the last evaluation and half those until the next: the trapezoid rule over the
//!   evaluations), its centre's and its perturbers' extra accelerations too, equal and
//!   opposite as before (momentum is still kept). `n` is chosen at each evaluation, a power
//!   of two up to [`crate::scene::NbodyScene::near_every`], from the impulse's error
//!   ([`interval`]): a close, fast perturber takes the cluster back to every step. A cluster
//!   with `n` > 1 is due on the steps `≡ c (mod n)` of its slot `c`, so clusters of one `n`
//!   take turns and no step pays the whole near field; a cluster whose members changed since
//!   its evaluation (a join, merge or split rebases it) is due at once.
//! * **Cost.** Members × inner perturbers pairs a step (about `0.6·f²·size` a member in the
//!   prototype, with every perturber exact), plus one expansion term a cluster and outer
//!   perturber, counted in the step's interactions. The perturbers are found on a uniform grid
//!   over the heavy bodies, built each step.
//!
//! With the near field on, the concentration split rule ([`crate::tree::rules::CONCENTRATION_MAX`])
//! is off: the near field handles the sources it was for. The extent rule stays.

use crate::cluster::Clusters;
use crate::dynamics::gravity::tidal::matrix;
use crate::store::ParticleStore;
use rayon::prelude::*;

mod expansion;
mod grid;
mod kernels;

use expansion::{outer_tier, Expansion, Moments};
use grid::{Found, Grid};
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
/// thousandth of density error (energy drift at t = 1 1.94e-4 → 1.97e-4); 1e-3 crosses the issue's 0.05 and is dominated by Barnes-Hut θ = 0.7
/// (1.19× at 0.053). Before the test moved into the grid's pass, 1e-3 bought nothing: the
/// search read every candidate's position again and cost what the pairs saved.
pub const NEAR_TOLERANCE: f64 = 1e-4;

/// Perturbers nearer than this many cluster radii act on each member in exact pairs; those
/// between it and the near-field radius `f·R` through the `expansion.rs` tier (second order
/// about the centre, once a cluster). Below `f` only: at 90,000 stars and more `f` = 1 and
/// every perturber is exact. `slod compare galaxy --stars 10000 --seconds 4 --sizes
/// 1,8,16,32,64` (f = 3; 2-core Xeon, 2026-12-17, one run each before the split query
/// below, lock-step means; linear speed-up over Barnes-Hut θ = 0.5 and density error):
///
/// | exact radius | k = 8 | k = 16 | k = 32 | k = 64 |
/// |---|---|---|---|---|
/// | 3 (no tier) | 0.44× at 0.038 | 0.59× at 0.035 | 0.77× at 0.038 | 0.96× at 0.034 |
/// | 1.5 | 0.53× at 0.040 | 0.70× at 0.038 | 0.91× at 0.040 | 1.13× at 0.035 |
/// | 1 | 0.57× at 0.049 | 0.79× at 0.049 | 1.02× at 0.046 | 1.33× at 0.043 |
///
/// (one-off runs minutes apart on a noisy machine). Alternated with the build before, the
/// tier alone bought ~4 % at k = 64 (1.04 / 1.07× → 1.08 / 1.11×); with the query splitting
/// the sources at this radius (the tier then runs over the outer ones only) 1.12 / 1.14× →
/// 1.27 / 1.19×. After that, 1 and 1.25 measured no faster than 1.5 (1.27× at 0.043, 1.24× at
/// 0.038, against 1.29× at 0.035): a source costs about as much in the tier as in a cluster's
/// exact pairs, so 1.5 stays. The pairs fall from ~4.2 M (~480 a member) to ~1.9 M a step
/// (~210 a member), not to the volumes' 1/8: the tolerance's `m ≥ w·D⁴` keeps the near
/// sources first (docs/results.md, "The near field's outer tier").
pub const NEAR_EXACT: f64 = 1.5;

/// The simulated time between a cluster's near-field evaluations that the galaxy allows at
/// most by default ([`default_every`]): 0.08 time units, 8 steps of the galaxy's `dt` = 0.01.
/// Measured with a fixed cadence (every cluster every `n` steps and kicked with the `n` steps
/// ahead, before [`interval`] chose `n` per cluster and the kicks took the trapezoid rule's
/// weights; `slod compare galaxy --stars 10000 --seconds 4`, linear, lock-step mean
/// speed-up over Barnes-Hut θ = 0.5 at density error and energy drift; 2-core AMD EPYC,
/// 2026-12-18, one run each, a temporary build reading `n` from the environment):
///
/// | n (steps) | k = 16 | k = 64 |
/// |---|---|---|
/// | 1 | | 1.25× at 0.035, drift 6.1e-4 |
/// | 4 | | 2.55× at 0.036, drift 6.2e-4 |
/// | 8 | 2.09× at 0.040, drift 6.7e-4 | 3.13× at 0.040, drift 8.9e-4 |
/// | 16 | 2.53× at 0.044, drift 1.5e-3 | 3.60× at 0.047, drift 2.4e-3 |
///
/// and at 100,000 stars (1 time unit, errors against Barnes-Hut θ = 0.3), linear k = 64:
/// 2.55× at 0.002 every step (the tenth session's table), 4.65× at 0.003 every 8, 5.22× at
/// 0.003 every 16. Past 8 the energy drift grows fastest (the issue's bound is 2e-3), so 8.
/// The fixed cadence failed the hard case, a heavy star through a compact light cluster
/// (`tests/nbody_linear.rs`: light RMS error 0.32 against 3.3e-3 every step): hence
/// [`interval`].
pub const NEAR_INTERVAL: f64 = 0.08;

/// Most steps between a cluster's near-field evaluations for a step `dt`: [`NEAR_INTERVAL`]
/// over `dt`, rounded, at least 1.
///
/// ```
/// use slod::system::near_field::default_every;
/// assert_eq!(default_every(0.01), 8);
/// assert_eq!(default_every(0.1), 1);
/// assert_eq!(default_every(1e-9), 1 << 16);
/// ```
pub fn default_every(dt: f64) -> u32 {
    let steps = (NEAR_INTERVAL / dt).round();
    // NaN (a NaN step) compares false: 1.
    if steps >= 1.0 {
        steps.min(f64::from(MAX_NEAR_EVERY)) as u32
    } else {
        1
    }
}

/// Most steps between a cluster's near-field evaluations a scene may ask for.
pub const MAX_NEAR_EVERY: u32 = 1 << 16;

/// How far, as a fraction of the distance to the nearest perturber, a cluster's near-field
/// interval may leave its members off ([`interval`]). Measured (a build reading it from the
/// environment, 2-core AMD EPYC, 2026-12-18; most steps between evaluations 8): `slod compare
/// galaxy --stars 10000 --seconds 4 --sizes 16,64`, linear k = 64, lock-step mean speed-up over
/// Barnes-Hut θ = 0.5 at density error and energy drift, and the light stars' RMS error in
/// `tests/nbody_linear.rs`'s heavy star through a compact light cluster (3.3e-3 every step,
/// 7.4e-2 splitting instead):
///
/// | tolerance | galaxy, k = 64 | heavy star through a cluster |
/// |---|---|---|
/// | 0.005 | 1.90× at 0.036, drift 6.0e-4 | 3.6e-3 |
/// | 0.02 | 2.63× at 0.038, drift 6.5e-4 | 2.0e-2 |
/// | 0.03 | 2.66× at 0.038, drift 6.3e-4 | 2.3e-2 |
/// | 0.05 | 2.74× at 0.039, drift 7.9e-4 | 7.4e-2 |
///
/// (every cluster every 8 steps instead, each evaluation kicking with the 8 steps ahead,
/// before the trapezoid weights of [`interval`]'s callers: 3.13× at 0.040, drift 8.9e-4, and
/// 0.32 in the hard case; with the weights ahead only, tolerance 0.02 gave 5.9e-2 there).
/// 0.02 is where the galaxy stops gaining and the hard case still beats splitting by more
/// than three times.
pub const NEAR_CADENCE_TOLERANCE: f64 = 0.02;

/// Steps until a cluster's next near-field evaluation, at most `every` (a power of two), from
/// what its evaluation at step `step` measured: `residual`, its members' RMS residual
/// acceleration, and `reach`, how close its nearest perturber comes to a member (its distance
/// less the cluster's radius, at least the softening).
///
/// A residual `r` that changes as its perturber moves at `v` across a distance `D` changes
/// at `|r|·v/D`; an impulse `n·dt·r` for `n` steps is then off by about `½ (n·dt)²·|r|·v/D`
/// in a member's velocity. Against the encounter's speed `v` (an error in its deflection
/// angle), `v` drops out: `n² ≤ 2·tol·D / (dt²·|r|)`, tol = [`NEAR_CADENCE_TOLERANCE`], the
/// impulse's displacement error held to `tol` of the perturber's distance. The largest power
/// of two within that and `every`, at least 1; the cluster `c` is then due next on the first
/// step `≡ c (mod n)` after `step`, and the interval returned is the steps until then (so
/// clusters of one `n` take turns).
///
/// ```
/// use slod::system::near_field::interval;
/// // A weak residual against a far perturber: the longest interval, slot 3's turn of 8
/// // after step 0, then 8 steps.
/// assert_eq!(interval(3, 0, 8, 0.01, 0.01, 1.0), 3);
/// assert_eq!(interval(3, 3, 8, 0.01, 0.01, 1.0), 8);
/// // A strong one against a perturber at a member: every step.
/// assert_eq!(interval(3, 3, 8, 0.01, 50.0, 0.01), 1);
/// // A cadence of 1 is every step whatever was measured.
/// assert_eq!(interval(3, 3, 1, 0.01, 0.0, 1.0), 1);
/// ```
pub fn interval(c: u32, step: u64, every: u32, dt: f64, residual: f64, reach: f64) -> u32 {
    let allowed = 2.0 * NEAR_CADENCE_TOLERANCE * reach / (dt * dt * residual);
    let most = every.max(1);
    // NaN (nothing measured) compares false: the longest.
    let n = if allowed < f64::from(most).powi(2) {
        (allowed.sqrt() as u32).max(1)
    } else {
        most
    };
    let n = 1u64 << n.ilog2();
    let next = step + 1 + (u64::from(c) + n - (step + 1) % n) % n;
    (next - step) as u32
}

/// What [`NearField::evaluate`] needs to choose each cluster's next evaluation.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Cadence {
    /// The step evaluated.
    pub step: u64,
    /// Most steps between evaluations.
    pub every: u32,
    /// The step's length.
    pub dt: f64,
}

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
    /// The sources its clusters' members perturbed (by grid index), each with the extra
    /// acceleration they give it (summed in cluster order).
    reactions: Vec<(u32, [f64; 3])>,
    /// Per perturbed cluster: its slot and the residuals' mass-weighted mean (the centre's
    /// extra acceleration), both as kicked (times the cluster's impulse weight).
    clusters: Vec<(u32, [f64; 3])>,
    /// Every evaluated cluster's slot and the step it is next due.
    next: Vec<(u32, u64)>,
    /// The perturbed clusters' members' residuals (less the mean), cluster after cluster, in
    /// member order.
    residual: Vec<[f64; 3]>,
    pairs: u64,
}

/// Reusable buffers of a thread's runs of clusters (`SCRATCH`).
#[derive(Default)]
struct Scratch {
    /// The perturbers the grid found within the exact radius (exact pairs with each member).
    inner: Found,
    /// Those beyond it (the [`expansion`] tier).
    outer: Found,
    /// The cluster's members: mass and offset from the centre.
    members: Vec<(f64, [f64; 3])>,
}

/// Most runs the targets are cut into.
const PARTS: usize = 32;

/// A run's reactions, summed densely by grid index in a buffer its thread keeps from step to
/// step (all zero between runs), and handed back sparse: a run touches a few of the sources,
/// and a dense array per run was zeroed and merged whole (32 × 11,800 sources a step at
/// 100,000 stars). Adding takes no branch: a source's first touch is recorded by writing it
/// to the end of `touched` and moving the end only if it was not yet `seen` (with a stamp
/// test and its branch instead, ~9 ns a source against ~4.5 ns: instrumented single-thread
/// runs of the 10,000-star galaxy, ~75,000 cluster–source pairs a step).
#[derive(Default)]
struct Reactions {
    sum: Vec<[f64; 3]>,
    seen: Vec<bool>,
    /// The sources touched in this run, first touch first; one slot of room past them.
    touched: Vec<u32>,
    len: usize,
}

impl Reactions {
    /// Starts a run over `n` sources.
    fn begin(&mut self, n: usize) {
        if self.sum.len() < n {
            self.sum.resize(n, [0.0; 3]);
            self.seen.resize(n, false);
            self.touched.resize(n + 1, 0);
        }
        self.len = 0;
    }

    #[inline(always)]
    fn add(&mut self, g: u32, v: [f32; 3]) {
        let k = g as usize;
        for (to, v) in self.sum[k].iter_mut().zip(v) {
            *to += f64::from(v);
        }
        self.touched[self.len] = g;
        self.len += usize::from(!self.seen[k]);
        self.seen[k] = true;
    }

    /// The run's reactions, by grid index in the order first touched, leaving the buffer
    /// zero.
    fn finish(&mut self) -> Vec<(u32, [f64; 3])> {
        let out = self.touched[..self.len]
            .iter()
            .map(|&k| (k, std::mem::take(&mut self.sum[k as usize])))
            .collect();
        for &k in &self.touched[..self.len] {
            self.seen[k as usize] = false;
        }
        self.len = 0;
        out
    }
}

thread_local! {
    static REACTIONS: std::cell::RefCell<Reactions> = std::cell::RefCell::default();
    /// The thread's query and member buffers, kept from run to run (they grow by doubling).
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::default();
}

/// The near field of this step (see the module docs).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct NearField {
    /// Per store slot: the member's residual acceleration (read only for the members of
    /// `clusters`; other slots hold whatever an earlier evaluation left).
    pub residual: Vec<[f64; 3]>,
    /// The clusters with perturbers, whose members the kicks visit.
    pub clusters: Vec<u32>,
    /// Every cluster the last evaluation took, and the step it is next due ([`interval`]).
    pub next: Vec<(u32, u64)>,
    /// Member–perturber pairs evaluated in the last evaluation.
    pub pairs: u64,
}

/// What an evaluation is over, found before it ([`Plan::new`]): the clusters due and the
/// perturbers' grid. It needs only the clusters' radii and the sources' positions, so the
/// engine makes it beside the walk's tree build, which runs on one thread.
pub(crate) struct Plan {
    targets: Vec<u32>,
    grid: Option<Grid>,
}

impl Plan {
    /// The live clusters of two members or more that `target` takes, with a radius, and the
    /// grid over `sources` for their searches (`factor` the radius factor); no grid when there
    /// is nothing to search.
    pub(crate) fn new(
        cl: &Clusters,
        radius2: &[f64],
        sources: &Sources,
        factor: f64,
        target: impl Fn(u32) -> Option<u32>,
    ) -> Self {
        let targets: Vec<u32> = (0..cl.slots() as u32)
            .filter(|&c| cl.alive[c as usize] && cl.size(c) >= 2 && target(c).is_some())
            .filter(|&c| radius2.get(c as usize).is_some_and(|&r| r > 0.0))
            .collect();
        if targets.is_empty() || sources.slots.is_empty() {
            return Self {
                targets,
                grid: None,
            };
        }
        // Cells of the typical search radius (the median's): a query of a larger cluster
        // visits more cells, and one outlying large cluster does not make every cell coarse.
        let mut radii: Vec<f64> = targets
            .iter()
            .map(|&c| radius2[c as usize].sqrt())
            .collect();
        let mid = radii.len() / 2;
        let typical = *radii.select_nth_unstable_by(mid, f64::total_cmp).1;
        // Cells of half the typical search radius: a query scans up to 5 × 5 × 5 cells, each
        // row of them clipped to the sphere's chord (3 × 3 × 3 cells of the whole radius
        // scanned about 6 points for each one kept, before the clipping).
        let grid = Grid::new(
            sources.pos,
            sources.mass,
            sources.slots,
            0.5 * factor * typical,
        );
        Self {
            targets,
            grid: Some(grid),
        }
    }
}

impl NearField {
    /// Evaluates the near field of the clusters `plan` found ([`Plan::new`]; `target` gives
    /// the steps since each one's last evaluation, 1 for a new one), against `sources`, the
    /// sources the plan's grid holds: residuals per member, and the centres' and perturbers'
    /// extra accelerations added to `acc` (by slot). `radius2` is each slot's squared radius
    /// (the walk's tidal smoothing), `eps2` the softening², `factor` the radius factor;
    /// `bypassed(c)` says whether the perturbers felt cluster `c` not at all in the walk (a light
    /// cluster under the bypass), else they felt its pull as a point at its centre. Each
    /// cluster's residuals and extra accelerations are the impulse of the steps around its
    /// evaluation: times half the steps since its last one plus half those until its next,
    /// its [`interval`] (see the module docs; exactly 1 under a cadence of every step), and
    /// [`NearField::next`] says when that is.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn evaluate(
        &mut self,
        plan: Plan,
        cl: &Clusters,
        store: &ParticleStore,
        radius2: &[f64],
        sources: &Sources,
        eps2: f64,
        factor: f64,
        exact: f64,
        bypassed: impl Fn(u32) -> bool + Sync,
        target: impl Fn(u32) -> Option<u32> + Sync,
        cadence: Cadence,
        acc: &mut [Vec<f64>; 3],
    ) {
        self.clusters.clear();
        self.next.clear();
        self.pairs = 0;
        let Plan {
            targets,
            grid: Some(grid),
        } = plan
        else {
            return;
        };
        if self.residual.len() < store.slots() {
            self.residual.resize(store.slots(), [0.0; 3]);
        }
        let run = targets.len().div_ceil(PARTS).max(16);
        let tolerance = NEAR_TOLERANCE;
        let acc_walk: &[Vec<f64>; 3] = acc;
        let n_src = grid.len();
        let parts: Vec<Part> = targets
            .par_chunks(run)
            .map(|run| {
                let mut part = Part {
                    reactions: Vec::new(),
                    clusters: Vec::new(),
                    next: Vec::new(),
                    residual: Vec::new(),
                    pairs: 0,
                };
                // No rayon call below, so no other run can start on this thread while the
                // buffers are borrowed. The scratch is the thread's, not the run's: a fresh
                // one regrew its columns by doubling in every run (in-process A/B, 10k galaxy
                // at linear k = 64: 1.737 / 1.762 / 1.724 -> 1.658 / 1.675 / 1.675 ms a step).
                SCRATCH.with_borrow_mut(|scratch| {
                    REACTIONS.with_borrow_mut(|reactions| {
                        reactions.begin(n_src);
                        for &c in run {
                            let i = c as usize;
                            let r = factor * radius2[i].sqrt();
                            // Keep a source whose residual over the cluster, ~m·R²/D⁴, is at least
                            // the tolerance of the pull at the centre: m ≥ (tolerance·|a|/R²)·D⁴,
                            // tested in the grid's pass (without another read of the sources).
                            let a2 = (0..3).map(|a| acc_walk[a][i].powi(2)).sum::<f64>();
                            let w = (tolerance * a2.sqrt() / radius2[i]) as f32;
                            // Every source to the exact pairs when the perturbers did not feel the
                            // cluster in the walk: the tier's reactions assume they felt its
                            // point pull.
                            let h2 = radius2[i];
                            let bypass = bypassed(c);
                            let split2 = if bypass {
                                f32::INFINITY
                            } else {
                                (exact * exact * h2) as f32
                            };
                            let Scratch { inner, outer, .. } = &mut *scratch;
                            grid.query(cl.centre_of(c), r, w, c, split2, inner, outer);
                            let pace = Pace {
                                cadence,
                                since: target(c).unwrap_or(1),
                            };
                            let n = if inner.len + outer.len > 0 {
                                one_cluster(
                                    cl, store, c, h2, eps2, bypass, pace, scratch, reactions,
                                    &mut part,
                                )
                            } else {
                                // Nothing near: the longest interval.
                                interval(c, cadence.step, cadence.every, cadence.dt, 0.0, 0.0)
                            };
                            part.next.push((c, cadence.step + u64::from(n)));
                        }
                        part.reactions = reactions.finish();
                    })
                });
                part
            })
            .collect();
        for part in parts {
            for &(g, extra) in &part.reactions {
                let s = sources.slots[grid.point(g) as usize] as usize;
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
            self.next.extend(part.next);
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
/// `scratch.inner` (exact pairs with each member) and `scratch.outer` (the [`expansion`]
/// tier): its members' residuals and mean into `part`, and the perturbers' reactions added to
/// the run's `reactions` (which hand them to `part.reactions` when the run ends), each times
/// the cluster's impulse weight; returns its [`interval`].
#[allow(clippy::too_many_arguments)]
fn one_cluster(
    cl: &Clusters,
    store: &ParticleStore,
    c: u32,
    h2: f64,
    eps2: f64,
    bypassed: bool,
    pace: Pace,
    scratch: &mut Scratch,
    reactions: &mut Reactions,
    part: &mut Part,
) -> u32 {
    let centre = cl.centre_of(c);
    let Scratch {
        inner,
        outer,
        members,
    } = scratch;
    // The members' offsets from the centre (one Φ evaluation each) and their moments.
    members.clear();
    let mut moments = Moments::default();
    let phi = cl.phi_once(c);
    for s in cl.members(c) {
        let x = cl.member_position_by(phi.as_ref(), store, c, s);
        let dx: [f64; 3] = std::array::from_fn(|a| x[a] - centre[a]);
        let mi = f64::from(store.mass[s]);
        moments.add(mi, dx);
        members.push((mi, dx));
    }
    let tier = if outer.len > 0 {
        outer_tier(outer, eps2 as f32, h2 as f32, &moments)
    } else {
        Expansion::default()
    };
    // The inner perturbers padded to whole lanes (the query left massless ones far away past
    // the last), their reactions zeroed for the pair kernel to sum into.
    let np = inner.len;
    let pi = np.next_multiple_of(PAIR_LANES);
    inner.react.iter_mut().for_each(|r| r[..pi].fill(0.0));
    let eps2_32 = eps2 as f32;
    // At the centre: the inner perturbers' pull G, by the members' kernel, whose reaction with
    // the cluster's mass negated takes back the point pull the walk gave each perturber
    // (unless the perturbers bypass the light band); and their tidal tensor, smoothed as the
    // walk took it.
    let Found {
        d, weight, react, ..
    } = inner;
    let pp = [&d[0][..pi], &d[1][..pi], &d[2][..pi]];
    let pm = &weight[..pi];
    let (g, t) = if np > 0 {
        let m_c = if bypassed { 0.0 } else { -cl.mass_of(c) as f32 };
        let [rx, ry, rz] = react;
        let g = member_pairs([0.0; 3], m_c, eps2_32, pp, pm, [rx, ry, rz]);
        (g, matrix(centre_tidal(pp, pm, (eps2 + h2) as f32)))
    } else {
        ([0.0; 3], [[0.0; 3]; 3])
    };
    let first = part.residual.len();
    let (mut sum, mut sum2, mut mass) = ([0.0f64; 3], 0.0f64, 0.0f64);
    let mut residual = |mi: f64, dx: [f64; 3], pull: [f64; 3]| {
        let mut r = tier.at(dx);
        for a in 0..3 {
            r[a] += pull[a] - (g[a] + t[a][0] * dx[0] + t[a][1] * dx[1] + t[a][2] * dx[2]);
            sum[a] += mi * r[a];
            sum2 += mi * r[a] * r[a];
        }
        mass += mi;
        part.residual.push(r);
    };
    if np == 0 {
        for &(mi, dx) in members.iter() {
            residual(mi, dx, [0.0; 3]);
        }
    } else {
        // Two members a pass over the perturbers (the same bits as one after the other).
        let [rx, ry, rz] = react;
        let (rx, ry, rz) = (&mut rx[..pi], &mut ry[..pi], &mut rz[..pi]);
        let mut two = members.chunks_exact(2);
        for ab in two.by_ref() {
            let (a, b) = (ab[0], ab[1]);
            let q = [a.1.map(|v| v as f32), b.1.map(|v| v as f32)];
            let mi = [a.0 as f32, b.0 as f32];
            let [pa, pb] = member_pairs2(q, mi, eps2_32, pp, pm, [&mut *rx, &mut *ry, &mut *rz]);
            residual(a.0, a.1, pa);
            residual(b.0, b.1, pb);
        }
        if let [(mi, dx)] = *two.remainder() {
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
    }
    let mean = if mass > 0.0 {
        sum.map(|x| x / mass)
    } else {
        [0.0; 3]
    };
    // The steps until the next evaluation, and the kicks as the impulse of half the steps
    // since the last one and half those until the next (the trapezoid rule over the
    // evaluations, so the scheme stays second order where the interval changes; times 1,
    // exactly, under a cadence of every step).
    let n = pace.interval(c, h2.sqrt(), eps2.sqrt(), (sum2, mass), [&*inner, &*outer]);
    let w = 0.5 * f64::from(pace.since + n);
    for r in &mut part.residual[first..] {
        for a in 0..3 {
            r[a] = w * (r[a] - mean[a]);
        }
    }
    for side in [&*inner, &*outer] {
        for k in 0..side.len {
            let re = [side.react[0][k], side.react[1][k], side.react[2][k]];
            reactions.add(side.index[k], re.map(|x| w as f32 * x));
        }
    }
    // Exact pairs, and one expansion term a cluster and outer perturber.
    part.pairs += ((part.residual.len() - first) * np + outer.len) as u64;
    part.clusters.push((c, mean.map(|m| w * m)));
    n
}

/// What [`one_cluster`] needs for its cluster's [`interval`].
#[derive(Clone, Copy)]
struct Pace {
    cadence: Cadence,
    /// Steps since the cluster's last evaluation (1 for a new one).
    since: u32,
}

impl Pace {
    /// The cluster `c`'s [`interval`] (radius `radius`, softening `eps`) from its residuals'
    /// `(Σ m·|r|², Σ m)` and the perturbers found (their offsets from the centre and grid
    /// indices).
    fn interval(
        &self,
        c: u32,
        radius: f64,
        eps: f64,
        (sum2, mass): (f64, f64),
        sides: [&Found; 2],
    ) -> u32 {
        let Cadence { step, every, dt } = self.cadence;
        if every <= 1 {
            return 1;
        }
        let residual = (sum2 / mass).sqrt();
        // How close a perturber comes to the nearest member: its distance less the radius, at
        // least the softening (or a thousandth of the radius without one).
        let (radius, floor) = (radius as f32, eps.max(1e-3 * radius) as f32);
        let mut reach = f32::INFINITY;
        // The query put the nearer sources inner (all of them under the bypass), so the
        // nearest is an inner one whenever there is one: the outer side only without.
        let sides = if sides[0].len > 0 {
            &sides[..1]
        } else {
            &sides[1..]
        };
        for side in sides {
            for k in 0..side.len {
                let d2 = (0..3).map(|a| side.d[a][k].powi(2)).sum::<f32>();
                reach = reach.min((d2.sqrt() - radius).max(floor));
            }
        }
        interval(c, step, every, dt, residual, f64::from(reach))
    }
}
