//! Merge and split rules (§4.1) and the merge error bounds of §6.2.
//!
//! Two clusters in one cell merge when the result stays within the maximum cluster size, their
//! velocities are within angle θ and their speeds within ratio λ, and the merged box of member
//! offsets stays within twice the maximum breadth (breadth is a goal, not a hard cap: §4.1).
//! A cluster over the maximum size is split until every piece fits.
//!
//! Every merge and split decision of the tree, of the field simulation's batched births and
//! split rules and of the N-body engine's split rules goes through one ROI's [`Limits`], built
//! from its [`RoiParams`]; the tree keeps one per ROI (`RoiTree::limits`).
//!
//! The paper bounds cluster α's change on absorbing β (weight `w = β/(α+β)`) by
//! `Δsp ≤ w·|v_α|·(λ−1)` and `Δdir ≤ w·θ`. Both are first-order: the merged velocity is
//! `v = (1−w)·v_α + w·v_β`, and the exact worst cases over every `v_β` the limits allow are:
//!
//! * speed: `|v| − |v_α|` is largest at `φ = 0, |v_β| = λ|v_α|`, which gives the paper's
//!   `w·|v_α|·(λ−1)`; but the speed can also *fall*, by up to
//!   `|v_α|·(1 − min_{r∈[1/λ,λ]} |(1−w) + w·r·e^{iθ}|)`, which exceeds the paper's figure when
//!   θ is large (θ = π, λ = 1: the paper says 0, the truth is `2w|v_α|`).
//! * direction: the angle of `(1−w) + w·r·e^{iφ}` grows with `r`, so the worst case is
//!   `r = λ`, at `φ = θ` or, if the circle of radius `wλ` is inside `1−w`, at the tangent
//!   `cos φ = −wλ/(1−w)` when that is below θ. This exceeds `w·θ` whenever `w > 1/2` or `λ > 1`.
//!
//! [`exact_bounds`] computes these; the tests check every merge of a long run against them.
//!
//! **Error control of the linear motion model** ([`linear_error`]). A linear cluster's members
//! follow `x_c + Φ·δ`, exact to first order in the deviation δ. What it neglects is the force's
//! second-order term. For quadratic drag `a = −k|u|u` with `u = v − w(p)`, the second
//! derivatives in `u` are bounded by `k` per component pair (`∂²(|u|u)/∂u²` has entries
//! `(u_i δ_jk + u_j δ_ik + u_k δ_ij)/|u| − u_i u_j u_k/|u|³`, each of magnitude at most 3, and
//! a quadratic form of it over δu is at most `|δu|²` times a constant close to 1 along the
//! stream), so the neglected acceleration of a member is about `k·|δu|²`. Its relative air
//! velocity deviates by `δu = δv − shear·δy`, bounded by `Δv + |shear|·(Δy + τ·Δv)` where
//! `Δv`, `Δy` bound the members' velocity and height deviations at the rebase and τ is the
//! time since. A constant acceleration error gives a position error `½·e·τ²`, so
//!
//! `error ≈ ½·k·(Δv + |shear|·(Δy + τ·Δv))²·τ²`.
//!
//! Uniform gravity has no second derivative (the estimate is 0: a ballistic cluster never
//! splits, and it is exact). A cluster whose estimate passes its ROI's tolerance is split in
//! two by the k-D rule; each half restarts Φ with about half the spread.
//!
//! **In a turbulent wind** ([`turbulent_error`], [`crate::dynamics::turbulence`]) the wind
//! varies along every axis and curves: over a cluster of radius `R` (its members' current
//! positions from the centre) the wind departs from its linearisation by `½·κ·R²`, `κ` the
//! wind's curvature: the estimate takes its RMS over the field
//! ([`crate::dynamics::turbulence::Turbulence::curvature_rms`]), a fifth of its bound (with
//! the bound, measured: 15,000 splits a second in the large storm at k = 32, each undone by a
//! merge within a step or two, 4–5 ms of a 15–18 ms step, and no cluster of the
//! k = 32 row lived its life whole).
//! That wind error enters the acceleration through the drag's Jacobian, of norm about the
//! relaxation rate `r = 2k|u|`, and a constant acceleration error `e` opposed by relaxation
//! at rate `r` moves a member by at most `e·min(τ²/2, τ/r)` in time τ (its velocity error
//! `(e/r)(1 − e^{−rτ})` is below both `e·τ` and `e/r`). So the wind's part is at most
//! `r·½κR²·min(τ²/2, τ/r) ≤ ½·κ·R²·τ` whatever `r` is: the tracer limit, where a member
//! simply follows the wind, is the worst case. The drag's own second-order term is the one
//! above, `k·|δu|²`, but in a member's *slip* `δu` (its velocity relative to the air, less
//! the centre's), which the drag relaxes at `r` as it forms: from `Δv` at the rebase it decays
//! as `e^{−rτ}`, so the neglected acceleration as `e^{−2rτ}`, and the position error it makes
//! saturates at `k·Δv²/(2r²)` (rising as `k·Δv²·τ²/2` before). With `r = 2·√(k·|g|)`, the
//! relaxation at the terminal slip speed `√(|g|/k)` a falling member has (`r = 0` without
//! gravity: no saturation). Hence
//!
//! `error ≈ ½·κ·R²·τ + k·Δv²·min(τ²/2, 1/(2r²))`.
//!
//! (Measured: with the unsaturated `k·Δv²·τ²/2`, the large storm at k = 32 split 4,700 clusters
//! a second, most undone by a merge, with `Δv` the members' velocity spread, which in a gust is
//! the wind's own variation across the cluster that Φ carries, not slip.)
//!
//! And the linearisation holds only within one gust: the linear term `|∂w/∂p|·R` and the
//! neglected one `½κR²` are alike once `R` is a fraction of the finest octave's length
//! (`2·K₂/K₃·L/4`, module docs of [`crate::dynamics::turbulence`]), so a cluster wider than the
//! finest octave's length is split whatever its estimate ([`wider_than_gusts`]). Merges are
//! held to the same bound ([`gust_reach`], over the ROI's own reach), so that no merge builds
//! a cluster that test would split again.
//!
//! The alternative rule ([`crate::motion::SplitRule::Extent`], [`overstretched`]) splits on
//! extent alone: when the members' current box is wider than twice the breadth (the merge
//! reach), as a rigid cluster's can never be.
//!
//! **Under self-gravity** linear clusters always split on extent. The neglected term is
//! `½·∇T : δx δx`, the tidal tensor's gradient over the members' spread; the Barnes-Hut walk
//! gives `T` at the centre but not `∇T`, which near a star of mass `m` at distance `r` is
//! about `9m/r⁴` and changes by orders of magnitude between neighbouring clusters. And an
//! N-body cluster is also a *source*: the others feel it as one point mass, whose error grows
//! with (extent / distance)², so its extent must stay bounded whatever its own motion's error.
//! The breadth bounds both. And where a source sits *inside* a cluster's radius the field is
//! not linear across it at all: the walk's concentration ([`crate::dynamics::gravity::tidal`])
//! measures that, and a cluster whose concentration passes [`CONCENTRATION_MAX`] is halved,
//! step after step while it stays concentrated, so a star passing through a swarm meets its
//! members one by one.

use crate::roi::RoiParams;

/// Speeds below this (m/s) count as "at rest": the angle is undefined, only rest merges rest.
pub const REST_SPEED: f64 = 1e-6;

/// One ROI's merge and split limits, read once from its [`RoiParams`] in the form the tests
/// compare against: sizes as `usize`, the merge reach (twice the breadth), cos θ, λ and the
/// linear model's tolerance in `f64`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Limits {
    max_cluster: usize,
    reach: f64,
    cos_theta: f64,
    lambda: f64,
    tolerance: f64,
}

impl Limits {
    /// The limits of an ROI with parameters `params`.
    ///
    /// ```
    /// use slod::roi::RoiParams;
    /// use slod::tree::rules::Limits;
    /// let limits = Limits::new(&RoiParams::new(4, 0.5, 0.3, 1.2).unwrap());
    /// assert!(limits.can_hold(4) && limits.too_big(5));
    /// assert_eq!(limits.room(1), 3);
    /// ```
    pub fn new(params: &RoiParams) -> Self {
        Self {
            max_cluster: params.max_cluster as usize,
            reach: 2.0 * f64::from(params.max_breadth),
            cos_theta: f64::from(params.theta).cos(),
            lambda: f64::from(params.lambda),
            tolerance: f64::from(params.tolerance),
        }
    }

    /// These limits with the merge reach at most `cap` (a union box's extent on any axis):
    /// what a turbulent wind's finest octave bounds ([`gust_reach`]).
    pub fn capped(mut self, cap: Option<f64>) -> Self {
        if let Some(c) = cap {
            self.reach = self.reach.min(c);
        }
        self
    }

    /// The maximum cluster size.
    #[inline]
    pub fn max_cluster(&self) -> usize {
        self.max_cluster
    }

    /// May a cluster have `size` members?
    #[inline]
    pub fn can_hold(&self, size: usize) -> bool {
        size <= self.max_cluster
    }

    /// Is a cluster of `size` members too big, so that it must be split?
    #[inline]
    pub fn too_big(&self, size: usize) -> bool {
        size > self.max_cluster
    }

    /// Is a cluster of `size` members full, so that nothing may join it?
    #[inline]
    pub fn is_full(&self, size: usize) -> bool {
        size >= self.max_cluster
    }

    /// Members a cluster of `size` may still take (`size` must not be [`Self::too_big`]).
    #[inline]
    pub fn room(&self, size: usize) -> usize {
        self.max_cluster - size
    }

    /// Are velocities `a` and `b` within the ROI's θ and λ ([`velocities_compatible`])?
    #[inline(always)]
    pub fn velocities_compatible(&self, a: [f64; 3], b: [f64; 3]) -> bool {
        velocities_compatible(a, b, self.cos_theta, self.lambda)
    }

    /// Does the union of boxes `lo_a..hi_a` and `lo_b..hi_b` stay within the merge reach
    /// (twice the maximum breadth) on every axis?
    #[inline]
    pub fn within_reach(
        &self,
        (lo_a, hi_a): ([f64; 3], [f64; 3]),
        (lo_b, hi_b): ([f64; 3], [f64; 3]),
    ) -> bool {
        (0..3).all(|ax| hi_a[ax].max(hi_b[ax]) - lo_a[ax].min(lo_b[ax]) <= self.reach)
    }

    /// Is a run of particles spanning at most `extent` on every axis within the merge reach?
    #[inline]
    pub fn spans_within(&self, extent: f64) -> bool {
        extent <= self.reach
    }

    /// The extent rule ([`overstretched`]) with this ROI's breadth.
    #[inline]
    pub fn overstretched(&self, lo: [f64; 3], hi: [f64; 3]) -> bool {
        wider_than(lo, hi, self.reach)
    }

    /// The linear model's error rule: is the estimated position error `error`
    /// ([`linear_error`]) past the ROI's tolerance?
    #[inline]
    pub fn past_tolerance(&self, error: f64) -> bool {
        error > self.tolerance
    }
}

/// Whether velocities `a` and `b` satisfy the θ/λ limits (`cos_theta = cos θ`): both at rest,
/// or speeds within a factor λ and directions within θ. Branch-free (`&`, `|`), so that a
/// loop of tests runs in lanes (a new run of births is tested whole, `spawn_phase`).
#[inline(always)]
pub fn velocities_compatible(a: [f64; 3], b: [f64; 3], cos_theta: f64, lambda: f64) -> bool {
    let sa2 = a[0] * a[0] + a[1] * a[1] + a[2] * a[2];
    let sb2 = b[0] * b[0] + b[1] * b[1] + b[2] * b[2];
    let (sa, sb) = (sa2.sqrt(), sb2.sqrt());
    let at_rest = (sa < REST_SPEED) & (sb < REST_SPEED);
    let (lo, hi) = if sa < sb { (sa, sb) } else { (sb, sa) };
    let ratio_past = hi > lambda * lo;
    let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    at_rest | (!ratio_past & (dot >= cos_theta * sa * sb))
}

/// The paper's first-order bounds (speed change, direction change in radians) for a cluster of
/// speed `speed_a` absorbing weight fraction `w`.
pub fn paper_bounds(w: f64, speed_a: f64, theta: f64, lambda: f64) -> (f64, f64) {
    (w * speed_a * (lambda - 1.0), w * theta)
}

/// The exact bounds (largest |speed change|, largest direction change) over every partner
/// velocity that the θ/λ limits allow, for weight fraction `w` of the partner.
pub fn exact_bounds(w: f64, speed_a: f64, theta: f64, lambda: f64) -> (f64, f64) {
    let u = 1.0 - w;
    // |u + w r e^{iθ}|² is a parabola in r; its minimum over [1/λ, λ].
    let norm2 = |r: f64, phi: f64| u * u + w * w * r * r + 2.0 * u * w * r * phi.cos();
    let r_star = if w > 0.0 { -u * theta.cos() / w } else { 1.0 };
    let r_min = r_star.clamp(1.0 / lambda, lambda);
    let min_norm = norm2(r_min, theta)
        .min(norm2(1.0 / lambda, theta))
        .max(0.0)
        .sqrt();
    let rise = w * (lambda - 1.0);
    let fall = 1.0 - min_norm;
    let speed = speed_a * rise.max(fall);
    let angle_at = |phi: f64| (w * lambda * phi.sin()).atan2(u + w * lambda * phi.cos());
    let mut dir = angle_at(theta);
    if w * lambda < u {
        let tangent = (-(w * lambda) / u).acos();
        if tangent < theta {
            dir = dir.max(angle_at(tangent));
        }
    }
    (speed, dir)
}

/// Speed change and direction change (radians) of `v_a` becoming `v`.
pub fn measured_change(v_a: [f64; 3], v: [f64; 3]) -> (f64, f64) {
    let na = (v_a[0] * v_a[0] + v_a[1] * v_a[1] + v_a[2] * v_a[2]).sqrt();
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let dot = v_a[0] * v[0] + v_a[1] * v[1] + v_a[2] * v[2];
    let cross = [
        v_a[1] * v[2] - v_a[2] * v[1],
        v_a[2] * v[0] - v_a[0] * v[2],
        v_a[0] * v[1] - v_a[1] * v[0],
    ];
    let cn = (cross[0] * cross[0] + cross[1] * cross[1] + cross[2] * cross[2]).sqrt();
    ((n - na).abs(), cn.atan2(dot))
}

/// The linear model's estimate of the position error its neglected second-order term has
/// made (see the module docs): drag `k`, wind shear magnitude `shear`, the members' velocity
/// and height deviation bounds `dv`, `dy` at the rebase, `tau` since.
#[inline]
pub fn linear_error(k: f64, shear: f64, dv: f64, dy: f64, tau: f64) -> f64 {
    let du = dv + shear * (dy + tau * dv);
    0.5 * k * du * du * tau * tau
}

/// The linear model's error estimate in a turbulent wind (see the module docs): wind
/// curvature `kappa` (its RMS over the field), members' current radius `radius` about the centre, drag `k`,
/// relaxation rate `relax` (`2·√(k·|g|)`, 0 for none), velocity deviation bound `dv` at the
/// rebase, `tau` since.
#[inline]
pub fn turbulent_error(kappa: f64, radius: f64, k: f64, relax: f64, dv: f64, tau: f64) -> f64 {
    let settle = if relax > 0.0 {
        (0.5 * tau * tau).min(0.5 / (relax * relax))
    } else {
        0.5 * tau * tau
    };
    0.5 * kappa * radius * radius * tau + k * dv * dv * settle
}

/// What the turbulent split test needs of the field (see [`turbulent_error`]): the wind's
/// RMS curvature, its finest octave's length, the drag and the relaxation rate.
#[derive(Debug, Clone, Copy)]
pub struct GustRule {
    /// RMS curvature of the wind, 1/(m·s).
    pub kappa: f64,
    /// Length of the finest octave, m.
    pub finest: f64,
    /// Quadratic drag per unit mass, 1/m.
    pub k: f64,
    /// Relaxation rate at the terminal slip speed (`2·√(k·|g|)`), 1/s.
    pub relax: f64,
}

impl GustRule {
    /// `L` clusters' radii about their centres and their error estimates
    /// ([`turbulent_error`]), lane by lane: each deviation box `lo..hi` at its rebase
    /// (position xyz, velocity xyz) through Φ's position rows `rows` gives the members'
    /// position bounds about the centre `centre`, `tau` after the rebase. One function for
    /// the error control's scalar test (`L = 1`) and the probe in Φ's pass (`L` = the lane
    /// count, vectorised), so that the two agree to the bit: every lane's arithmetic is the
    /// same operations in the same order.
    #[inline(always)]
    pub fn measures<const L: usize>(
        &self,
        rows: &[[[f64; L]; 6]; 3],
        (lo, hi): (&[[f64; L]; 6], &[[f64; L]; 6]),
        centre: &[[f64; L]; 3],
        tau: &[f64; L],
    ) -> ([f64; L], [f64; L]) {
        let mut r2 = [0.0; L];
        for a in 0..3 {
            // `row_range` of row `a` over the box, lane by lane.
            let (mut low, mut high) = ([0.0; L], [0.0; L]);
            for j in 0..6 {
                for l in 0..L {
                    let (p, q) = (rows[a][j][l] * lo[j][l], rows[a][j][l] * hi[j][l]);
                    low[l] += p.min(q);
                    high[l] += p.max(q);
                }
            }
            for l in 0..L {
                let c = centre[a][l];
                let (bottom, top) = (c + low[l], c + high[l]);
                r2[l] += (top - c).max(c - bottom).powi(2);
            }
        }
        let (mut radius, mut err) = ([0.0; L], [0.0; L]);
        for l in 0..L {
            let dv = velocity_deviation(|j| lo[j][l].abs().max(hi[j][l].abs()));
            radius[l] = r2[l].sqrt();
            err[l] = turbulent_error(self.kappa, radius[l], self.k, self.relax, dv, tau[l]);
        }
        (radius, err)
    }

    /// Does a cluster of these [`GustRule::measures`] split, under `limits`?
    #[inline]
    pub fn splits(&self, (radius, err): (f64, f64), limits: &Limits) -> bool {
        wider_than_gusts(radius, self.finest) || limits.past_tolerance(err)
    }
}

/// The bound on the members' velocity deviation from `dev(j)`, the largest magnitude of the
/// deviation box's axis `j` (velocity axes 3, 4 and 5): both error estimates' `dv`.
#[inline(always)]
pub fn velocity_deviation(dev: impl Fn(usize) -> f64) -> f64 {
    (dev(3).powi(2) + dev(4).powi(2) + dev(5).powi(2)).sqrt()
}

/// The widest merge (a union box's extent on every axis) whose cluster [`wider_than_gusts`]
/// does not split at once: a box of extent `e` a side has a half-diagonal `(√3/2)·e`, which
/// stays within half the finest octave `finest` while `e ≤ finest/√3`. Merges are held to it
/// in a turbulent wind, so that a merge is never undone by the next split test.
pub fn gust_reach(finest: f64) -> f64 {
    finest / 3f64.sqrt()
}

/// Is a cluster of radius `radius` wider than the finest octave `finest` of a turbulent
/// wind, so that it is not in one linear piece of the flow (see the module docs)?
#[inline]
pub fn wider_than_gusts(radius: f64, finest: f64) -> bool {
    2.0 * radius > finest
}

/// Largest tidal concentration (unsmoothed over smoothed tidal weight) a linear N-body
/// cluster keeps: above it, over half the tidal weight comes from sources within about the
/// cluster's radius.
pub const CONCENTRATION_MAX: f64 = 2.0;

/// The extent rule: a cluster whose members' current positions span `lo..hi` is split when
/// any side is wider than twice the ROI's maximum breadth.
#[inline]
pub fn overstretched(lo: [f64; 3], hi: [f64; 3], max_breadth: f32) -> bool {
    wider_than(lo, hi, 2.0 * f64::from(max_breadth))
}

/// Is any side of the box `lo..hi` wider than `reach`?
#[inline]
fn wider_than(lo: [f64; 3], hi: [f64; 3], reach: f64) -> bool {
    (0..3).any(|a| hi[a] - lo[a] > reach)
}
