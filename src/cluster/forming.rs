//! Forming a cluster from its members (§4.4, §5.1): the centre is their weighted mean, the
//! offsets are written relative to it into a fresh block, the frame starts at the identity.
//! One function keeps the cluster's bookkeeping; its members come from member states (a
//! split's halves, one particle) or, for births, straight from an emitter's batch, whose
//! columns are the store's layout: the offsets are then written a column at a time, in lanes.

use super::*;
use crate::dynamics::{range_of, vectorised, weighted_sum};

/// A new cluster's members as columns (a run of an emitter's batch): absolute positions and
/// velocities, masses, death times, and the first member's id (the rest follow in order).
#[derive(Debug, Clone, Copy)]
pub(crate) struct MemberColumns<'a> {
    /// Positions per axis.
    pub pos: [&'a [f32]; 3],
    /// Velocities per axis.
    pub vel: [&'a [f32]; 3],
    /// Masses.
    pub mass: &'a [f32],
    /// Death times.
    pub death: &'a [f32],
    /// The first member's id.
    pub first_id: u64,
}

/// Where a new cluster's members come from: what [`Clusters::form_from`] reads of them.
pub(crate) trait Members {
    /// How many.
    fn len(&self) -> usize;
    /// Member `k`'s position and velocity, f64.
    fn state(&self, k: usize) -> ([f64; 3], [f64; 3]);
    /// Member `k`'s mass.
    fn mass(&self, k: usize) -> f32;
    /// The members' total mass and their weighted sums of positions and velocities, the
    /// weights their masses (or one each where the total is not positive), with the total
    /// weight: `(mass, Σ w·x, Σ w·v, Σ w)`.
    fn sums(&self) -> (f64, [f64; 3], [f64; 3], f64) {
        let n = self.len();
        let mass: f64 = (0..n).map(|k| f64::from(self.mass(k))).sum();
        let equal = mass <= 0.0;
        let (mut sp, mut sv) = ([0.0f64; 3], [0.0f64; 3]);
        for k in 0..n {
            let (p, v) = self.state(k);
            let wi = if equal { 1.0 } else { f64::from(self.mass(k)) };
            for a in 0..3 {
                sp[a] += wi * p[a];
                sv[a] += wi * v[a];
            }
        }
        (mass, sp, sv, if equal { n as f64 } else { mass })
    }
    /// Writes the members' offsets from `(cp, cv)` (velocities zero with `adopt_first`), masses,
    /// death times and ids into the store's slots `base..`; returns the offsets' box (lo, hi)
    /// and the earliest death.
    fn write(
        &self,
        store: &mut ParticleStore,
        base: usize,
        centre: ([f64; 3], [f64; 3]),
        adopt_first: bool,
    ) -> ([f32; 6], [f32; 6], f32);
}

impl Members for &[MemberState] {
    fn len(&self) -> usize {
        <[MemberState]>::len(self)
    }

    fn state(&self, k: usize) -> ([f64; 3], [f64; 3]) {
        (self[k].pos, self[k].vel)
    }

    fn mass(&self, k: usize) -> f32 {
        self[k].mass
    }

    fn write(
        &self,
        store: &mut ParticleStore,
        base: usize,
        (cp, cv): ([f64; 3], [f64; 3]),
        adopt_first: bool,
    ) -> ([f32; 6], [f32; 6], f32) {
        let (mut lo, mut hi) = ([f32::INFINITY; 6], [f32::NEG_INFINITY; 6]);
        let mut min_death = f32::INFINITY;
        for (k, s) in self.iter().enumerate() {
            let j = base + k;
            for a in 0..3 {
                let off = (s.pos[a] - cp[a]) as f32;
                let voff = if adopt_first {
                    0.0
                } else {
                    (s.vel[a] - cv[a]) as f32
                };
                store.pos[a][j] = off;
                store.vel[a][j] = voff;
                lo[a] = lo[a].min(off);
                hi[a] = hi[a].max(off);
                lo[3 + a] = lo[3 + a].min(voff);
                hi[3 + a] = hi[3 + a].max(voff);
            }
            store.mass[j] = s.mass;
            store.death[j] = s.death;
            store.id[j] = s.id;
            min_death = min_death.min(s.death);
        }
        (lo, hi, min_death)
    }
}

/// One column's offsets from `centre` into `out`, and their range. The same arithmetic as the
/// states' loop a member at a time, in two passes that each vectorise: the offsets, then
/// their range ([`range_of`]). In one loop with a compare-and-select into one accumulator
/// (floating-point min and max are not reassociated) the whole loop had stayed scalar: 9 ns a
/// member for the six columns.
#[inline(always)]
fn offsets_into(out: &mut [f32], column: &[f32], centre: f64) -> (f32, f32) {
    for (o, &x) in out.iter_mut().zip(column) {
        *o = (f64::from(x) - centre) as f32;
    }
    range_of(out)
}

impl Members for MemberColumns<'_> {
    fn len(&self) -> usize {
        self.mass.len()
    }

    fn state(&self, k: usize) -> ([f64; 3], [f64; 3]) {
        (
            std::array::from_fn(|a| f64::from(self.pos[a][k])),
            std::array::from_fn(|a| f64::from(self.vel[a][k])),
        )
    }

    fn mass(&self, k: usize) -> f32 {
        self.mass[k]
    }

    /// Each sum in lanes ([`weighted_sum`]).
    fn sums(&self) -> (f64, [f64; 3], [f64; 3], f64) {
        vectorised(
            #[inline(always)]
            || {
                let mass = weighted_sum(self.mass, None);
                let w = (mass > 0.0).then_some(self.mass);
                // Loops, not `map`: an array's `map` closure is left out of line, so it would
                // run without AVX (see `vectorised`).
                let (mut sp, mut sv) = ([0.0; 3], [0.0; 3]);
                for a in 0..3 {
                    sp[a] = weighted_sum(self.pos[a], w);
                    sv[a] = weighted_sum(self.vel[a], w);
                }
                (
                    mass,
                    sp,
                    sv,
                    if w.is_some() { mass } else { self.len() as f64 },
                )
            },
        )
    }

    fn write(
        &self,
        store: &mut ParticleStore,
        base: usize,
        (cp, cv): ([f64; 3], [f64; 3]),
        adopt_first: bool,
    ) -> ([f32; 6], [f32; 6], f32) {
        let n = self.len();
        let r = base..base + n;
        let (mut lo, mut hi) = ([0.0f32; 6], [0.0f32; 6]);
        let mut min_death = f32::INFINITY;
        vectorised(
            #[inline(always)]
            || {
                for a in 0..3 {
                    (lo[a], hi[a]) = offsets_into(&mut store.pos[a][r.clone()], self.pos[a], cp[a]);
                    let v = &mut store.vel[a][r.clone()];
                    if adopt_first {
                        v.fill(0.0);
                    } else {
                        (lo[3 + a], hi[3 + a]) = offsets_into(v, self.vel[a], cv[a]);
                    }
                }
                store.mass[r.clone()].copy_from_slice(self.mass);
                store.death[r.clone()].copy_from_slice(self.death);
                for (k, id) in store.id[r.clone()].iter_mut().enumerate() {
                    *id = self.first_id + k as u64;
                }
                min_death = range_of(self.death).0;
            },
        );
        (lo, hi, min_death)
    }
}

impl Clusters {
    /// A new cluster from member states (absolute, f64). With `adopt_first` (the emitter rule
    /// of §5.1) every member takes the first one's velocity.
    pub(crate) fn form(
        &mut self,
        store: &mut ParticleStore,
        states: &[MemberState],
        adopt_first: bool,
    ) -> u32 {
        self.form_from(store, states, adopt_first)
    }

    /// A new cluster from `members` (see the module docs).
    pub(crate) fn form_from(
        &mut self,
        store: &mut ParticleStore,
        members: impl Members,
        adopt_first: bool,
    ) -> u32 {
        let n = members.len();
        debug_assert!(n > 0);
        let c = self.alloc();
        let i = c as usize;
        self.start[i] = NONE;
        self.count[i] = 0;
        self.reserve(store, c, n);
        let (mass, mut cp, mut cv, w) = members.sums();
        let (p0, v0) = members.state(0);
        for a in 0..3 {
            cp[a] /= w;
            cv[a] = if adopt_first { v0[a] } else { cv[a] / w };
            if n == 1 {
                // The mean of one state is that state: m·x/m can be an ulp off in f64.
                (cp[a], cv[a]) = (p0[a], v0[a]);
            }
            self.centre[a][i] = cp[a];
            self.velocity[a][i] = cv[a];
        }
        self.bias[i] = [0.0; 6];
        self.phi.reset(self.shape, i);
        self.age[i] = 0.0;
        let base = self.start[i] as usize;
        let (lo, hi, min_death) = members.write(store, base, (cp, cv), adopt_first);
        store.add_live(n);
        self.count[i] = n as u32;
        self.mass[i] = mass;
        self.off_lo[i] = lo;
        self.off_hi[i] = hi;
        self.min_death[i] = min_death;
        self.cull_due[i] = f32::NEG_INFINITY;
        self.collide_due[i] = f32::NEG_INFINITY;
        c
    }
}
