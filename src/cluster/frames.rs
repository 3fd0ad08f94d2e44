//! Frames and bounds (§4.4 with the linear motion model of DESIGN "first-order clusters"):
//! members' offsets relative to `centre + bias` through Φ, the offset box and the absolute
//! bounds it gives, rebasing (offsets rewritten, Φ the identity), recentring and centre
//! shifts that move no member, and the N-body near field's member kicks through `Φ⁻¹`.

use super::*;
use crate::dynamics::PAR_MIN;
use rayon::prelude::*;

impl Clusters {
    /// Kicks the members of the clusters in `list`: the member at store slot `s` changes
    /// velocity by `dv(s)`, which enters its stored offsets through `Φ⁻¹`. Φ is symplectic (a
    /// product of the variational leapfrog's kicks and drifts), so `Φ⁻¹ = −J Φᵀ J` and, with
    /// `Φ = [[I + X, P], [Y, V]]`, `Φ⁻¹·(0, Δv) = (−Pᵀ Δv, (I + X)ᵀ Δv)`: nothing is inverted.
    /// Each offset box widens to hold the new offsets. (The N-body near field,
    /// [`crate::system::near_field`].)
    ///
    /// From [`PAR_MIN`] members on the clusters run in parallel: their blocks are disjoint, so
    /// taken in store order the offset columns split into one slice per cluster. Each member's
    /// arithmetic is the same either way.
    pub(crate) fn kick_members(
        &mut self,
        store: &mut ParticleStore,
        list: &[u32],
        dv: impl Fn(usize) -> [f64; 3] + Sync,
    ) {
        let mut order: Vec<u32> = list
            .iter()
            .copied()
            .filter(|&c| self.alive[c as usize])
            .collect();
        order.sort_unstable_by_key(|&c| self.start[c as usize]);
        // A cluster listed twice would ask for its block twice, and an empty one has none.
        order.dedup();
        order.retain(|&c| self.size(c) > 0);
        let members: usize = order.iter().map(|&c| self.size(c)).sum();
        // One job a cluster: its Φ, its box, and its block of the six offset columns.
        let mut jobs = Vec::with_capacity(order.len());
        {
            let [px, py, pz] = &mut store.pos;
            let [vx, vy, vz] = &mut store.vel;
            let mut rest: [&mut [f32]; 6] = [px, py, pz, vx, vy, vz];
            let mut at = 0;
            for &c in &order {
                let block = self.members(c);
                let cols = rest.each_mut().map(|col| {
                    let tail = std::mem::take(col).split_at_mut(block.start - at).1;
                    let (head, tail) = tail.split_at_mut(block.len());
                    *col = tail;
                    head
                });
                at = block.end;
                let i = c as usize;
                jobs.push((
                    c,
                    block.start,
                    self.phi_of(c),
                    (self.off_lo[i], self.off_hi[i]),
                    cols,
                ));
            }
        }
        type Job<'a> = (u32, usize, Phi, ([f32; 6], [f32; 6]), [&'a mut [f32]; 6]);
        let kick = |(_, base, phi, (lo, hi), cols): &mut Job| {
            for k in 0..cols[0].len() {
                let v = dv(*base + k);
                for a in 0..3 {
                    let dx = -(phi.p[0][a] * v[0] + phi.p[1][a] * v[1] + phi.p[2][a] * v[2]);
                    let dw = v[a] + phi.x[0][a] * v[0] + phi.x[1][a] * v[1] + phi.x[2][a] * v[2];
                    cols[a][k] += dx as f32;
                    cols[3 + a][k] += dw as f32;
                    // Plain compares, not `f32::min`'s NaN handling (half the loop's time;
                    // offsets are finite).
                    let (x, w) = (cols[a][k], cols[3 + a][k]);
                    lo[a] = if x < lo[a] { x } else { lo[a] };
                    hi[a] = if x > hi[a] { x } else { hi[a] };
                    lo[3 + a] = if w < lo[3 + a] { w } else { lo[3 + a] };
                    hi[3 + a] = if w > hi[3 + a] { w } else { hi[3 + a] };
                }
            }
        };
        if members >= PAR_MIN {
            jobs.par_iter_mut().for_each(kick);
        } else {
            jobs.iter_mut().for_each(kick);
        }
        for (c, _, _, (lo, hi), _) in jobs {
            let i = c as usize;
            (self.off_lo[i], self.off_hi[i]) = (lo, hi);
            // New velocities: the bounds the due times were taken under no longer hold.
            self.cull_due[i] = f32::NEG_INFINITY;
            self.collide_due[i] = f32::NEG_INFINITY;
        }
    }

    /// Makes every live cluster's floor and collider tests due at once (the forces their due
    /// times were bounded under have changed).
    pub(crate) fn bound_tests_due_now(&mut self) {
        for (i, &alive) in self.alive.iter().enumerate() {
            if alive {
                self.cull_due[i] = f32::NEG_INFINITY;
                self.collide_due[i] = f32::NEG_INFINITY;
            }
        }
    }

    /// The lowest height and the lowest vertical velocity of `c`'s members now: Φ's height and
    /// vertical-velocity rows over the offset box (interval arithmetic, as
    /// [`Clusters::position_bounds`]), plus the centre's.
    pub fn height_bounds(&self, c: u32) -> (f64, f64) {
        let i = c as usize;
        let (lo, hi) = self.deviation_box(c);
        let (height, climb) = self.phi.axis_rows(self.shape, i, self.age[i], 1);
        (
            self.centre[1][i] + row_range(height, lo, hi).0,
            self.velocity[1][i] + row_range(climb, lo, hi).0,
        )
    }

    /// The box of `c`'s members' deviations at the last rebase (bias plus offset box): Φ maps
    /// it to their deviations now.
    #[inline]
    pub(crate) fn deviation_box(&self, c: u32) -> ([f64; 6], [f64; 6]) {
        let i = c as usize;
        deviation_box_of(&self.bias[i], &self.off_lo[i], &self.off_hi[i])
    }

    /// Absolute bounds of `c`'s members' positions and velocities now (from the offset box,
    /// through Φ's six rows): `((position lo, hi), (velocity lo, hi))`.
    pub fn state_bounds(&self, c: u32) -> StateBounds {
        let (lo, hi) = self.deviation_box(c);
        let phi = self.phi_once(c);
        let (c3, v3) = (self.centre_of(c), self.velocity_of(c));
        let range = |r: usize| match &phi {
            Some(phi) => row_range(phi.row(r), lo, hi),
            None => (lo[r], hi[r]),
        };
        let mut out = (([0.0; 3], [0.0; 3]), ([0.0; 3], [0.0; 3]));
        for a in 0..3 {
            let (p, v) = (range(a), range(3 + a));
            (out.0 .0[a], out.0 .1[a]) = (c3[a] + p.0, c3[a] + p.1);
            (out.1 .0[a], out.1 .1[a]) = (v3[a] + v.0, v3[a] + v.1);
        }
        out
    }

    /// Absolute bounds of `c`'s members' positions now (from the offset box, through Φ's
    /// position rows alone: the merge tests read many scattered clusters' bounds, and the
    /// whole Φ, velocity rows too, doubled the cache lines each read).
    pub fn position_bounds(&self, c: u32) -> ([f64; 3], [f64; 3]) {
        let (lo, hi) = self.deviation_box(c);
        let (lo, hi) = if self.shape == PhiShape::Identity {
            ([lo[0], lo[1], lo[2]], [hi[0], hi[1], hi[2]])
        } else {
            let i = c as usize;
            let row = |r| self.phi.row(self.shape, i, self.age[i], r);
            crate::motion::position_bounds(row, lo, hi)
        };
        let c3 = self.centre_of(c);
        (
            std::array::from_fn(|a| c3[a] + lo[a]),
            std::array::from_fn(|a| c3[a] + hi[a]),
        )
    }

    /// Rebases `c` (linear model): writes each member's current deviation from the centre
    /// into its offset, with no bias, and restarts Φ at the identity. O(members); a no-op for
    /// rigid clusters and for clusters rebased this step. Every membership change rebases
    /// first, so joins, merges and deaths work on plain offsets.
    pub(crate) fn rebase(&mut self, store: &mut ParticleStore, c: u32) {
        let i = c as usize;
        if self.shape == PhiShape::Identity || self.age[i] == 0.0 {
            return;
        }
        let phi = self.phi_of(c);
        let (mut lo, mut hi) = ([f32::INFINITY; 6], [f32::NEG_INFINITY; 6]);
        for s in self.members(c) {
            let d = phi
                .apply(self.reference_deviation(store, c, s))
                .map(|x| x as f32);
            for a in 0..3 {
                store.pos[a][s] = d[a];
                store.vel[a][s] = d[3 + a];
            }
            for j in 0..6 {
                lo[j] = lo[j].min(d[j]);
                hi[j] = hi[j].max(d[j]);
            }
        }
        self.bias[i] = [0.0; 6];
        self.off_lo[i] = lo;
        self.off_hi[i] = hi;
        self.phi.reset(self.shape, i);
        self.age[i] = 0.0;
    }

    /// Switches every cluster to Φ of `shape`: each live cluster is rebased first (its
    /// members' deviations written into their offsets, Φ the identity), so no member moves.
    pub(crate) fn set_shape(&mut self, store: &mut ParticleStore, shape: PhiShape) {
        for c in 0..self.slots() as u32 {
            if self.alive[c as usize] {
                self.rebase(store, c);
            }
        }
        self.shape = shape;
        self.phi = PhiStore::default();
        for slot in 0..self.slots() {
            self.phi.push(shape, slot);
        }
        self.age.iter_mut().for_each(|a| *a = 0.0);
    }

    /// Recomputes `c`'s centre from its members, keeping the frame (so no offset is rewritten),
    /// and tightens its offset box and death bound. One streaming pass over the block; under
    /// the linear model the centre moves by Φ of the mean shift ([`Clusters::shift_mean`]).
    pub(crate) fn recentre(&mut self, store: &mut ParticleStore, c: u32) {
        let i = c as usize;
        let r = self.members(c);
        let total_mass: f64 = store.mass[r.clone()].iter().map(|&m| f64::from(m)).sum();
        let use_mass = total_mass > 0.0;
        let (mut w, mut sp, mut sv) = (0.0f64, [0.0f64; 3], [0.0f64; 3]);
        let (mut lo, mut hi) = ([f32::INFINITY; 6], [f32::NEG_INFINITY; 6]);
        for s in r.clone() {
            let wi = if use_mass {
                f64::from(store.mass[s])
            } else {
                1.0
            };
            w += wi;
            for a in 0..3 {
                let (x, v) = (store.pos[a][s], store.vel[a][s]);
                sp[a] += wi * f64::from(x);
                sv[a] += wi * f64::from(v);
                lo[a] = lo[a].min(x);
                hi[a] = hi[a].max(x);
                lo[3 + a] = lo[3 + a].min(v);
                hi[3 + a] = hi[3 + a].max(v);
            }
        }
        let min_death = store.death[r].iter().copied().fold(f32::INFINITY, f32::min);
        if w > 0.0 {
            // The members' mean deviation at the rebase is μ = bias + mean offset; the
            // centre moves by Φ·μ and the bias becomes −(mean offset).
            let b = self.bias[i];
            let mu: [f64; 6] =
                std::array::from_fn(|j| b[j] + if j < 3 { sp[j] / w } else { sv[j - 3] / w });
            let phi = self.phi_of(c);
            self.shift_mean(c, &phi, mu);
            self.off_lo[i] = lo;
            self.off_hi[i] = hi;
        }
        self.mass[i] = total_mass;
        self.min_death[i] = min_death;
    }

    /// Moves `c`'s centre to where its members' mean now is, when that mean deviates by `mu`
    /// at the rebase (reference coordinates): the centre moves by Φ·μ and the bias by −μ,
    /// so every member's state is unchanged. (Rigid: Φ = I, the frame stays put.) `phi` is
    /// `c`'s Φ, which the caller has at hand.
    pub(super) fn shift_mean(&mut self, c: u32, phi: &Phi, mu: [f64; 6]) {
        let i = c as usize;
        let d = if self.shape == PhiShape::Identity {
            mu
        } else {
            phi.apply(mu)
        };
        for a in 0..3 {
            self.centre[a][i] += d[a];
            self.velocity[a][i] += d[3 + a];
        }
        for (b, m) in self.bias[i].iter_mut().zip(mu) {
            *b -= m;
        }
    }

    /// Moves `c`'s centre (position and velocity) to `centre`/`velocity` without moving any
    /// member: the bias absorbs the difference. Used to make a split conserve the parent's mass
    /// moments exactly in f64.
    pub(crate) fn shift_centre(&mut self, c: u32, centre: [f64; 3], velocity: [f64; 3]) {
        let i = c as usize;
        for a in 0..3 {
            self.bias[i][a] += self.centre[a][i] - centre[a];
            self.bias[i][3 + a] += self.velocity[a][i] - velocity[a];
            self.centre[a][i] = centre[a];
            self.velocity[a][i] = velocity[a];
        }
    }
}

/// A deviation box from its parts: `bias + lo ..= bias + hi` ([`Clusters::deviation_box`]).
#[inline]
pub(crate) fn deviation_box_of(
    bias: &[f64; 6],
    lo: &[f32; 6],
    hi: &[f32; 6],
) -> ([f64; 6], [f64; 6]) {
    (
        std::array::from_fn(|j| bias[j] + f64::from(lo[j])),
        std::array::from_fn(|j| bias[j] + f64::from(hi[j])),
    )
}
