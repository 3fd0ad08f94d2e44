//! Membership (§4.4, §5): a cluster of one particle (`forming.rs` forms larger ones), joining
//! one particle, absorbing one cluster into another (a merge, §6.2's bounds are logged),
//! removing a member, and dissolving a cluster back into member states. Each keeps the frame fixed and moves
//! the centre to the new mass-weighted centre (the difference goes into `bias`).

use super::*;

impl Clusters {
    /// A new cluster of one particle.
    pub(crate) fn create(&mut self, store: &mut ParticleStore, m: &MemberState) -> u32 {
        self.form(store, std::slice::from_ref(m), false)
    }

    /// Adds particle `m` to `c`. With `adopt_velocity` (the emitter rule of §5.1) the particle
    /// takes the cluster's velocity instead of averaging its own in.
    pub(crate) fn join(
        &mut self,
        store: &mut ParticleStore,
        c: u32,
        m: &MemberState,
        adopt_velocity: bool,
    ) {
        let i = c as usize;
        self.rebase(store, c);
        let n = self.count[i] as usize;
        self.reserve(store, c, n + 1);
        let s = self.start[i] as usize + n;
        let (wc, wp) = weights(self.mass[i], f64::from(m.mass), n, 1);
        let f = self.frame(c);
        for a in 0..3 {
            let x = m.pos[a];
            let old = self.centre[a][i];
            let new = (wc * old + wp * x) / (wc + wp);
            self.centre[a][i] = new;
            self.bias[i][a] += old - new;
            let off = (x - f[a]) as f32;
            store.pos[a][s] = off;
            self.off_lo[i][a] = self.off_lo[i][a].min(off);
            self.off_hi[i][a] = self.off_hi[i][a].max(off);
            let v = m.vel[a];
            let voff = if adopt_velocity {
                // The particle moves with the centre: offset cancels the bias.
                -self.bias[i][3 + a] as f32
            } else {
                let old = self.velocity[a][i];
                let new = (wc * old + wp * v) / (wc + wp);
                self.velocity[a][i] = new;
                self.bias[i][3 + a] += old - new;
                (v - f[3 + a]) as f32
            };
            store.vel[a][s] = voff;
            self.off_lo[i][3 + a] = self.off_lo[i][3 + a].min(voff);
            self.off_hi[i][3 + a] = self.off_hi[i][3 + a].max(voff);
        }
        store.mass[s] = m.mass;
        store.death[s] = m.death;
        store.id[s] = m.id;
        store.add_live(1);
        self.mass[i] += f64::from(m.mass);
        self.min_death[i] = self.min_death[i].min(m.death);
        self.cull_due[i] = f32::NEG_INFINITY;
        self.collide_due[i] = f32::NEG_INFINITY;
        self.count[i] += 1;
    }

    /// Merges `b` into `a` (or `a` into `b`, whichever is smaller is rewritten) and returns the
    /// surviving cluster. The other slot is released. Momentum and mass are conserved exactly in
    /// the centre state (f64); member offsets are rewritten in f32.
    pub(crate) fn absorb(&mut self, store: &mut ParticleStore, a: u32, b: u32) -> u32 {
        let (keep, gone) = if self.size(a) >= self.size(b) {
            (a, b)
        } else {
            (b, a)
        };
        let (k, g) = (keep as usize, gone as usize);
        // Linear clusters are rebased first, then merged as rigid ones. (Keeping the larger
        // one's Φ and mapping the absorbed members through Φ_k⁻¹·Φ_g was measured slower on
        // the large fountain: un-rebased clusters keep old Φs whose bounds through the offset
        // box grow loose, and the cull and merge tests then visit many more clusters.)
        self.rebase(store, keep);
        self.rebase(store, gone);
        let (wk, wg) = weights(self.mass[k], self.mass[g], self.size(keep), self.size(gone));
        let fk = self.frame(keep);
        let fg = self.frame(gone);
        let (vel_keep, vel_gone) = (self.velocity_of(keep), self.velocity_of(gone));
        for ax in 0..3 {
            let old = self.centre[ax][k];
            let new = (wk * old + wg * self.centre[ax][g]) / (wk + wg);
            self.centre[ax][k] = new;
            self.bias[k][ax] += old - new;
            let old = self.velocity[ax][k];
            let new = (wk * old + wg * self.velocity[ax][g]) / (wk + wg);
            self.velocity[ax][k] = new;
            self.bias[k][3 + ax] += old - new;
        }
        // The kept frame did not move; rewrite the absorbed members into it, at the end of
        // the kept block: two streams, one per column.
        let (nk, ng) = (self.size(keep), self.size(gone));
        self.reserve(store, keep, nk + ng);
        let d: [f64; 6] = std::array::from_fn(|j| fg[j] - fk[j]);
        let (src, dst) = (self.start[g] as usize, self.start[k] as usize + nk);
        for ax in 0..3 {
            let (dp, dv) = (d[ax], d[3 + ax]);
            for j in 0..ng {
                store.pos[ax][dst + j] = (f64::from(store.pos[ax][src + j]) + dp) as f32;
                store.vel[ax][dst + j] = (f64::from(store.vel[ax][src + j]) + dv) as f32;
            }
        }
        let (glo, ghi) = (self.off_lo[g], self.off_hi[g]);
        for (ax, shift) in d.iter().enumerate() {
            self.off_lo[k][ax] = self.off_lo[k][ax].min((f64::from(glo[ax]) + shift) as f32);
            self.off_hi[k][ax] = self.off_hi[k][ax].max((f64::from(ghi[ax]) + shift) as f32);
        }
        self.finish_absorb(store, keep, gone, vel_keep, vel_gone);
        keep
    }

    /// What every merge ends with: the absorbed members' ids, masses and deaths follow their
    /// offsets into the kept block, the counts, mass and death bound add up, the merge is
    /// logged (α the kept cluster, β the absorbed one, with their centre velocities before
    /// the merge), and the absorbed slot is released.
    fn finish_absorb(
        &mut self,
        store: &mut ParticleStore,
        keep: u32,
        gone: u32,
        vel_a: [f64; 3],
        vel_b: [f64; 3],
    ) {
        let (k, g) = (keep as usize, gone as usize);
        let (nk, ng) = (self.size(keep), self.size(gone));
        let (src, dst) = (self.start[g] as usize, self.start[k] as usize + nk);
        store.mass.copy_within(src..src + ng, dst);
        store.death.copy_within(src..src + ng, dst);
        store.id.copy_within(src..src + ng, dst);
        self.count[k] += ng as u32;
        self.count[g] = 0;
        let (mk, mg) = (self.mass[k], self.mass[g]);
        if let Some(log) = self.merge_log.as_mut() {
            log.push(MergeRecord {
                mass_a: mk,
                mass_b: mg,
                vel_a,
                vel_b,
                vel_merged: [
                    self.velocity[0][k],
                    self.velocity[1][k],
                    self.velocity[2][k],
                ],
            });
        }
        self.mass[k] += mg;
        self.min_death[k] = self.min_death[k].min(self.min_death[g]);
        self.cull_due[k] = f32::NEG_INFINITY;
        self.collide_due[k] = f32::NEG_INFINITY;
        self.release(gone);
    }

    /// Removes the member at store slot `s` of `c` (it dies): the block's last member moves
    /// into its slot, and the centre moves to the remaining members' centre while the frame
    /// stays. Returns true when `c` is left empty (the caller releases it).
    pub(crate) fn remove_member(&mut self, store: &mut ParticleStore, c: u32, s: usize) -> bool {
        let i = c as usize;
        // The member's deviation at the rebase (bias + offset): the centre moves by Φ of the
        // reference-space shift, the bias by the shift, so no other member is rewritten.
        let d0 = self.reference_deviation(store, c, s);
        let mp = f64::from(store.mass[s]);
        let n = self.count[i] as usize;
        let rest = self.mass[i] - mp;
        let last = self.start[i] as usize + n - 1;
        if s != last {
            store.copy_slot(last, s);
        }
        self.count[i] -= 1;
        store.remove_live(1);
        if n == 1 {
            self.mass[i] = 0.0;
        } else if rest > 1e-9 * self.mass[i] || self.mass[i] == 0.0 {
            // Subtract the member from the weighted mean: O(1), no member rewritten. The
            // remaining members' mean deviation is μ = −w·d0/(W − w).
            let (wc, wp) = if self.mass[i] > 0.0 {
                (self.mass[i], mp)
            } else {
                (n as f64, 1.0)
            };
            let mu = d0.map(|x| -wp * x / (wc - wp));
            let phi = self.phi_of(c);
            self.shift_mean(c, &phi, mu);
            self.mass[i] = rest.max(0.0);
        } else {
            // Only zero-mass members remain: their equal-weight centre, from scratch.
            self.recentre(store, c);
        }
        n == 1
    }

    /// Dissolves `c`: appends its members' absolute states (f64) to `out` and releases the
    /// slot and its block.
    pub(crate) fn dissolve(
        &mut self,
        store: &mut ParticleStore,
        c: u32,
        out: &mut Vec<MemberState>,
    ) {
        // The members a lane chunk at a time: their deviations, Φ over the lanes
        // (`Phi::apply_lanes`, the same bits as `Clusters::member_state_by`), then the states.
        // One member at a time the loop was ~70 ns a member (the large storm's halves, ~4 µs
        // a halve at ~54 members, a third of the error control's time).
        const N: usize = 32;
        let phi = self.phi_once(c);
        let i = c as usize;
        let (b, members) = (self.bias[i], self.members(c));
        let (centre, velocity) = (self.centre_of(c), self.velocity_of(c));
        out.reserve(members.len());
        let mut s = members.start;
        while s < members.end {
            let m = N.min(members.end - s);
            let mut d = [[0.0f64; N]; 6];
            let mut o = [[0.0f64; N]; 6];
            crate::dynamics::vectorised(
                #[inline(always)]
                || {
                    for (j, dj) in d.iter_mut().enumerate() {
                        let col = if j < 3 {
                            &store.pos[j]
                        } else {
                            &store.vel[j - 3]
                        };
                        for (x, &y) in dj[..m].iter_mut().zip(&col[s..s + m]) {
                            *x = b[j] + f64::from(y);
                        }
                    }
                    match &phi {
                        Some(p) => p.apply_lanes(&d, &mut o),
                        None => o = d,
                    }
                },
            );
            for (k, t) in (s..s + m).enumerate() {
                out.push(MemberState {
                    id: store.id[t],
                    pos: std::array::from_fn(|a| centre[a] + o[a][k]),
                    vel: std::array::from_fn(|a| velocity[a] + o[3 + a][k]),
                    mass: store.mass[t],
                    death: store.death[t],
                });
            }
            s += m;
        }
        self.empty_and_release(store, c);
    }

    /// Releases `c` with every member still in its block (the caller took their states):
    /// the store's live count drops by its size.
    pub(crate) fn empty_and_release(&mut self, store: &mut ParticleStore, c: u32) {
        store.remove_live(self.size(c));
        self.count[c as usize] = 0;
        self.release(c);
    }
}
