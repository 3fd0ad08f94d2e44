//! Culling (§5.1's deaths by lifetime and by the floor plane) inside a candidate cluster: one
//! branch-free pass over the contiguous block tests every member, and a second removes the
//! dead by swap and moves the centre by the survivors' mean deviation.

use super::*;

/// The test pass of [`Clusters::cull_members`] over the block `r`: `flags[k]` is set where
/// member `r.start + k` is dead (its death time ≤ `t`, or its height offset through the
/// height row `rf` below `lowest`). Returns the deaths and the survivors' offset box and
/// death bound. Slices of one length and selects instead of branches; LLVM still keeps the
/// loop scalar (the byte flags and the count; seen in `perf annotate`), which at the ~10
/// members of a typical candidate costs little beside the candidate's cache misses.
#[inline(always)]
fn test_members(
    store: &ParticleStore,
    r: Range<usize>,
    rf: [f32; 6],
    lowest: f32,
    t: f32,
    flags: &mut [u8],
) -> (usize, [f32; 6], [f32; 6], f32) {
    let n = flags.len();
    let [c0, c1, c2, c3, c4, c5] = store.offsets(r.clone()).map(|c| &c[..n]);
    let death = &store.death[r][..n];
    let (mut lo, mut hi) = ([f32::INFINITY; 6], [f32::NEG_INFINITY; 6]);
    let mut min_death = f32::INFINITY;
    let mut deaths = 0usize;
    for k in 0..n {
        let o = [c0[k], c1[k], c2[k], c3[k], c4[k], c5[k]];
        let dy =
            rf[0] * o[0] + rf[1] * o[1] + rf[2] * o[2] + rf[3] * o[3] + rf[4] * o[4] + rf[5] * o[5];
        let gone = (death[k] <= t) | (dy < lowest);
        flags[k] = u8::from(gone);
        deaths += usize::from(gone);
        for j in 0..6 {
            let (l, h) = if gone {
                (f32::INFINITY, f32::NEG_INFINITY)
            } else {
                (o[j], o[j])
            };
            lo[j] = if l < lo[j] { l } else { lo[j] };
            hi[j] = if h > hi[j] { h } else { hi[j] };
        }
        let d = if gone { f32::INFINITY } else { death[k] };
        min_death = if d < min_death { d } else { min_death };
    }
    (deaths, lo, hi, min_death)
}

impl Clusters {
    /// Removes every member of `c` that is dead at time `t` (death time passed, or below the
    /// `floor` plane). Returns the deaths (their ids go to `dead` when given); an emptied
    /// cluster is left for the caller to release. `flags` is scratch.
    ///
    /// Two passes; only the first reads the survivors:
    /// * **Test** (`f32`, branch-free, over the contiguous block): each member's height through
    ///   Φ's height row and its death time give a dead flag; the survivors' offset box and
    ///   death bound are gathered on the way with branch-free selects, so the cluster's
    ///   candidate test tightens at no extra pass.
    /// * **Remove** (scalar, only where something died): from the end, a dead member's slot
    ///   takes the block's last member (already tested), and the dead members' weighted
    ///   deviations are summed. The centre then moves by Φ of the survivors' mean deviation,
    ///   which is minus the dead ones' sum over the survivors' weight (the members' weighted
    ///   deviations sum to zero about the centre), so no survivor's data is re-read (the pass
    ///   still walks the flags). That sum is zero only to the rounding of the `f32` offsets,
    ///   and the difference divides it by the survivors' weight: where that weight is too
    ///   small for the difference to be exact (only tracers left, or nearly all the mass
    ///   gone), the centre is recomputed from the survivors.
    ///
    /// A linear cluster is not rebased: removing members leaves the others' reference offsets
    /// and Φ valid.
    pub(crate) fn cull_members(
        &mut self,
        store: &mut ParticleStore,
        c: u32,
        t: f32,
        floor: f64,
        flags: &mut Vec<u8>,
        mut dead: Option<&mut Vec<u64>>,
    ) -> usize {
        let i = c as usize;
        let phi = self.phi_of(c);
        let row = phi.row(1);
        let b = self.bias[i];
        let base = self.centre[1][i] + (0..6).map(|j| row[j] * b[j]).sum::<f64>();
        let rf = row.map(|x| x as f32);
        let lowest = (floor - base) as f32;
        let r = self.members(c);
        flags.clear();
        flags.resize(r.len(), 0);
        let (deaths, lo, hi, min_death) = crate::dynamics::vectorised(
            #[inline(always)]
            || test_members(store, r.clone(), rf, lowest, t, flags),
        );
        if deaths == 0 {
            self.off_lo[i] = lo;
            self.off_hi[i] = hi;
            self.min_death[i] = min_death;
            return 0;
        }
        let mut end = r.end;
        // The dead members' weighted and unweighted deviations at the rebase, and mass.
        let (mut wd, mut sd, mut ud) = (0.0f64, [0.0f64; 6], [0.0f64; 6]);
        for s in r.clone().rev() {
            if flags[s - r.start] == 0 {
                continue;
            }
            if let Some(d) = dead.as_deref_mut() {
                d.push(store.id[s]);
            }
            let m = f64::from(store.mass[s]);
            let d0 = self.reference_deviation(store, c, s);
            wd += m;
            for j in 0..6 {
                sd[j] += m * d0[j];
                ud[j] += d0[j];
            }
            end -= 1;
            if s != end {
                store.copy_slot(end, s);
            }
        }
        let left = end - r.start;
        store.remove_live(deaths);
        self.count[i] = left as u32;
        if left == 0 {
            self.mass[i] = 0.0;
            return deaths;
        }
        let rest = self.mass[i] - wd;
        self.off_lo[i] = lo;
        self.off_hi[i] = hi;
        self.min_death[i] = min_death;
        if self.mass[i] == 0.0 {
            // Tracers: equal weights, the survivors' mean is −(Σ dead)/left.
            let mu = ud.map(|x| -x / left as f64);
            self.shift_mean(c, &phi, mu);
        } else if rest > 1e-9 * self.mass[i] {
            let mu = sd.map(|x| -x / rest);
            self.shift_mean(c, &phi, mu);
            self.mass[i] = rest;
        } else {
            // Only (nearly) massless members remain: their centre, from scratch.
            self.recentre(store, c);
        }
        deaths
    }

    /// Asks for what the cull's floor test reads of `c` ([`Clusters::height_bounds`]): its
    /// offset box and bias, height and vertical velocity, death bound and Φ's rows.
    #[inline(always)]
    pub(crate) fn prefetch_floor_test(&self, c: u32) {
        use crate::dynamics::prefetch;
        let i = c as usize;
        prefetch(&self.alive[i], 1);
        prefetch(&self.min_death[i], 1);
        prefetch(&self.bias[i], 1);
        prefetch(&self.off_lo[i], 1);
        prefetch(&self.off_hi[i], 1);
        prefetch(&self.centre[1][i], 1);
        prefetch(&self.velocity[1][i], 1);
        prefetch(&self.age[i], 1);
        self.phi.prefetch_axis_rows(self.shape, i, 1);
    }

    /// Asks for what [`Clusters::cull_members`] or a dissolve at the floor reads of `c`: its
    /// whole block, every column (offsets, death times, masses, ids), and its centre, bias, Φ,
    /// offset box, mass and counts. Candidates are
    /// scattered through the store and the cluster arrays, so a loop over them waits on one
    /// cache miss after another unless it asks a few candidates ahead.
    #[inline(always)]
    pub(crate) fn prefetch_cull(&self, store: &ParticleStore, c: u32) {
        let i = c as usize;
        // The whole block, every column: the test reads every member's offsets and death
        // time, the removal the dead ones' masses and ids (`copy_slot` moves the block's last
        // member into a hole), a dissolve at the floor every member's, anywhere in it. Asking
        // for the first line only left the masses' loads the removal's largest stall (a third
        // of its samples, `perf annotate`, storm k = 64); asking for all took 6–10 % off the
        // cull (in-process A/B: storm k = 32 1.51 -> 1.35 ms, fountain k = 64 0.40 -> 0.36
        // ms), and leaving out the ids where nothing dissolves made the storm's slower (1.48
        // -> 1.57 ms). The count read here is a miss the loop overlaps.
        store.prefetch_block(self.start[i] as usize, self.count[i] as usize);
        self.prefetch_frame_rows(i);
    }

    /// Asks for slot `i`'s frame and bookkeeping rows: centre, velocity, bias, offset box,
    /// mass, count, age, death bound and Φ's block (what a cull, a dissolve or a new
    /// cluster's forming reads or writes of the slot).
    #[inline(always)]
    pub(crate) fn prefetch_frame_rows(&self, i: usize) {
        use crate::dynamics::prefetch;
        for a in 0..3 {
            prefetch(&self.centre[a][i], 1);
            prefetch(&self.velocity[a][i], 1);
        }
        prefetch(&self.bias[i], 1);
        prefetch(&self.off_lo[i], 1);
        prefetch(&self.off_hi[i], 1);
        prefetch(&self.mass[i], 1);
        prefetch(&self.count[i], 1);
        prefetch(&self.age[i], 1);
        prefetch(&self.min_death[i], 1);
        if let Some(b) = self.phi.blocks.get(i / crate::motion::LANES) {
            prefetch(b, std::mem::size_of_val(b).div_ceil(64));
        }
    }
}
