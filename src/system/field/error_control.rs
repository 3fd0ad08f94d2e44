//! The linear model's error control (DESIGN "first-order clusters"): a cluster whose estimate
//! of the error its neglected second-order term has made passes its ROI's tolerance is halved
//! by the k-D rule (§4.1), and under a turbulent wind so is one wider than the finest octave
//! ([`crate::tree::rules`] derives both tests).
//!
//! The test is spread over steps: each step tests a `topdown_every`-th of the cluster slots.
//! Under a turbulent wind the test needs each cluster's position bounds, through Φ's position
//! rows, and read after the step's other phases each tested slot's Φ was a cache miss (the
//! large storm, linear k = 64: ~1,800 tests a step at ~80–90 ns, 0.15 ms of a ~2 ms step).
//! So the test's measures (radius and error estimate, [`GustRule::measures`]) are taken in
//! Φ's own pass, on the pool, while each block is in cache ([`crate::motion::BlockProbe`]),
//! and the relocation phase reads them. A cluster that the phases between changed (the cull
//! tightened its box or moved its centre; a merge or a join rebased it; the top-down pass
//! moved it to another ROI, whose tolerance is applied when the measures are read) is
//! measured again there, through the same function: the same slots split as when every
//! test ran after the phases.
//!
//! The same was tried for the cull's floor test of the clusters due for it (their lowest
//! height and vertical velocity through Φ's height rows, ~3,500 a step on the large fountain
//! at linear k = 16), with the fountain's centres stepped in Φ's pass so that the measure saw
//! them after the step, and not kept. The tested slots are scattered, so their boxes became
//! cache misses in Φ's pass instead of in the cull, where they are asked for a few ahead: in
//! an in-process A/B (two engines stepped alternately, 2-core Xeon) the fountain's cull went
//! 0.70 -> 0.58 ms and its Φ pass 1.53 -> 1.80 ms at k = 16; on the storm at k = 64 the
//! floor measures took 0.02 ms off the cull.
//! The centres' step in Φ's pass alone was slower too (the large fountain's dynamics phase,
//! builds alternated: 0.33 -> 0.43 ms at linear k = 64, 0.96-1.06 -> 1.10-1.47 ms at k = 16):
//! eight centres a block is too short a run for their kernel.

use super::*;
use crate::motion::LANES;
use crate::tree::rules::GustRule;
use std::ops::Range;

/// The turbulent split test's measures of one step's slots, taken in Φ's pass.
#[derive(Debug, Clone, Default)]
pub(super) struct SplitProbe {
    /// The step count (`SlodSim::steps`) at which the relocation phase reads them.
    step: u64,
    /// The slots measured.
    range: Range<usize>,
    /// `(radius, error estimate)` a slot of `range`; NaN where not measured, or forgotten.
    out: Vec<[f64; 2]>,
}

impl SplitProbe {
    /// The measures of slot `c`, if taken for step `step` and not forgotten since.
    fn get(&self, step: u64, c: usize) -> Option<(f64, f64)> {
        if step != self.step || !self.range.contains(&c) {
            return None;
        }
        let [radius, err] = self.out[c - self.range.start];
        (!radius.is_nan()).then_some((radius, err))
    }

    /// Forgets slot `c`'s measures: something changed it after Φ's pass.
    pub(super) fn forget(&mut self, c: u32) {
        let c = c as usize;
        if self.range.contains(&c) {
            self.out[c - self.range.start] = [f64::NAN; 2];
        }
    }
}

impl SlodSim {
    /// The turbulent split test's field constants, when the wind is turbulent (drag present).
    fn gust_rule(&self) -> Option<GustRule> {
        let k = f64::from(self.forces.drag.unwrap_or(0.0));
        self.forces.turbulence.filter(|_| k > 0.0).map(|t| {
            let g = f64::from(self.forces.gravity.length());
            GustRule {
                kappa: t.curvature_rms(),
                finest: f64::from(t.finest_length()),
                k,
                // The relaxation rate at the terminal slip speed (rules::turbulent_error).
                relax: 2.0 * (k * g).sqrt(),
            }
        })
    }

    /// The slots the error control tests at the step `steps` ends with: the `part`-th of
    /// `parts` equal ranges of the slots.
    fn tested_slots(&self, steps: u64) -> Range<usize> {
        let parts = u64::from(self.topdown_every);
        let (part, parts) = ((steps % parts) as usize, parts as usize);
        let n = self.clusters.slots();
        n * part / parts..n * (part + 1) / parts
    }

    /// What [`SlodSim::advance_turbulent_probed`] needs of the engine for this step: the
    /// split test's field constants (none under the extent rule) and the slots the
    /// relocation phase will test.
    pub(super) fn probe_plan(&self) -> (Option<GustRule>, Range<usize>) {
        let rule = self
            .gust_rule()
            .filter(|_| self.split_rule == SplitRule::Error);
        (rule, self.tested_slots(self.steps + 1))
    }

    /// Φ's turbulent pass (`phases.rs`) with the error control's measures of the slots the
    /// relocation phase will test taken on the way (see the module docs); `plan` is
    /// [`SlodSim::probe_plan`]'s, `(time, dt, steps)` the engine's before the step.
    pub(super) fn advance_turbulent_probed(
        cl: &mut Clusters,
        probe: &mut SplitProbe,
        (forces, kernel): (&FieldForces, &crate::dynamics::field::Kernel<f64>),
        (rule, range): (Option<GustRule>, Range<usize>),
        (time, dt32, steps): (f64, f32, u64),
    ) {
        let k32 = forces.kernel_at::<f32>(time);
        let every = forces.jacobian_every(dt32);
        let reach = forces.wind_reach();
        let dt = f64::from(dt32);
        probe.step = steps + 1;
        probe.range = if rule.is_some() { range } else { 0..0 };
        probe.out.clear();
        probe.out.resize(probe.range.len(), [f64::NAN; 2]);
        let Clusters {
            phi,
            centre,
            velocity,
            bias,
            off_lo,
            off_hi,
            age,
            alive,
            count,
            ..
        } = cl;
        let (bias, off_lo, off_hi, age, alive, count) =
            (&*bias, &*off_lo, &*off_hi, &*age, &*alive, &*count);
        let n = alive.len();
        let measure = move |start: usize, rows: &[[[f64; LANES]; 6]; 3], at: &[[f64; LANES]; 3]| {
            let Some(rule) = rule else {
                return [[f64::NAN; LANES]; 2];
            };
            // The lanes' deviation boxes and ages (lanes past the slots: an empty box).
            let (mut lo, mut hi, mut tau) = ([[0.0; LANES]; 6], [[0.0; LANES]; 6], [0.0; LANES]);
            for l in 0..LANES.min(n.saturating_sub(start)) {
                let c = start + l;
                let (dl, dh) = crate::cluster::deviation_box_of(&bias[c], &off_lo[c], &off_hi[c]);
                for j in 0..6 {
                    (lo[j][l], hi[j][l]) = (dl[j], dh[j]);
                }
                // The age the relocation phase will see: this step's increment follows Φ's
                // pass.
                tau[l] = age[c] + dt;
            }
            let (mut radius, err) = vectorised(
                #[inline(always)]
                || rule.measures(rows, (&lo, &hi), at, &tau),
            );
            for (l, r) in radius.iter_mut().enumerate() {
                let c = start + l;
                if c >= n || !alive[c] || count[c] <= 1 {
                    *r = f64::NAN;
                }
            }
            [radius, err]
        };
        let probe = rule.map(|_| crate::motion::BlockProbe {
            range: probe.range.clone(),
            measure: &measure,
            out: &mut probe.out,
        });
        phi.advance_turbulent(
            &k32,
            kernel,
            centre,
            velocity,
            dt,
            (steps, time),
            (every, reach),
            probe,
        );
    }

    /// Slot `c`'s turbulent split measures (radius, error estimate) from its state now: the
    /// scalar side of [`GustRule::measures`], for the clusters the probe did not measure.
    fn gust_measures_now(&self, rule: &GustRule, c: u32) -> (f64, f64) {
        let (cl, i) = (&self.clusters, c as usize);
        let rows = [0, 1, 2].map(|r| cl.phi.row(cl.shape, i, cl.age[i], r).map(|x| [x]));
        let (lo, hi) = cl.deviation_box(c);
        let (lo, hi) = (lo.map(|x| [x]), hi.map(|x| [x]));
        let at = cl.centre_of(c).map(|x| [x]);
        let (r, e) = rule.measures(&rows, (&lo, &hi), &at, &[cl.age[i]]);
        (r[0], e[0])
    }

    /// The still-air error test ([`rules::linear_error`] of each cluster's velocity and height
    /// deviation bounds) over the slots `range`, eight at a time: the live clusters of more
    /// than one member whose estimate passes their ROI's tolerance go to `out`, ascending.
    /// The same arithmetic as one slot at a time, lane by lane; as one scalar loop it cost
    /// ~30 ns a slot (the large fountain at linear k = 16: 5,500 tests, 0.17 ms a step).
    fn still_air_splits(&self, range: Range<usize>, (k, shear): (f64, f64), out: &mut Vec<u32>) {
        const L: usize = crate::motion::LANES;
        let cl = &self.clusters;
        let rois = self.tree.rois();
        let mut start = range.start;
        while start < range.end {
            let m = L.min(range.end - start);
            let (mut dv, mut dy, mut tau) = ([0.0; L], [0.0; L], [0.0; L]);
            for l in 0..m {
                let c = start + l;
                let (lo, hi) =
                    crate::cluster::deviation_box_of(&cl.bias[c], &cl.off_lo[c], &cl.off_hi[c]);
                let dev = |j: usize| lo[j].abs().max(hi[j].abs());
                dv[l] = rules::velocity_deviation(dev);
                dy[l] = dev(1);
                tau[l] = cl.age[c];
            }
            let err: [f64; L] =
                std::array::from_fn(|l| rules::linear_error(k, shear, dv[l], dy[l], tau[l]));
            for (l, &e) in err.iter().enumerate().take(m) {
                let c = start + l;
                if cl.alive[c]
                    && cl.count[c] > 1
                    && rois[cl.roi[c] as usize].limits().past_tolerance(e)
                {
                    out.push(c as u32);
                }
            }
            start += m;
        }
    }

    /// The linear model's error control: every linear cluster whose split rule fires is halved
    /// ([`crate::tree::rules::linear_error`], [`SplitRule`]). Returns the splits.
    ///
    /// Spread over steps: each step tests the `part`-th of `parts` equal ranges of cluster
    /// slots, so a cluster is tested about once every `parts` steps (`topdown_every`, as when
    /// the whole pass ran with the top-down pass; the ranges follow the slot count, so a
    /// slot near a boundary can wait one more cycle while slots are added) and no step pays
    /// for all the splits at once.
    /// Run every 10th step, the splits of the large fountain took 15-24 ms, the p99 frame.
    pub(super) fn split_linear(&mut self) -> usize {
        let cl = &self.clusters;
        if cl.shape == PhiShape::Identity {
            return 0;
        }
        let k = f64::from(self.forces.drag.unwrap_or(0.0));
        let shear = self
            .forces
            .wind
            .map_or(0.0, |w| f64::from(w.shear.length()));
        let gusts = self.gust_rule();
        let mut split = std::mem::take(&mut self.candidates);
        split.clear();
        let range = self.tested_slots(self.steps);
        let still_air = self.split_rule == SplitRule::Error && k > 0.0 && gusts.is_none();
        if still_air {
            self.still_air_splits(range, (k, shear), &mut split);
        } else {
            for c in (range.start as u32..range.end as u32)
                .filter(|&c| cl.alive[c as usize] && cl.size(c) > 1)
            {
                let i = c as usize;
                let limits = self.tree.rois()[cl.roi[i] as usize].limits();
                let fires = match self.split_rule {
                    SplitRule::Error => {
                        // Still air went eight at a time above; no drag, no estimate.
                        let Some(rule) = &gusts else {
                            continue;
                        };
                        // Taken in Φ's pass unless changed since (rebased: age 0).
                        let measures = match self.split_probe.get(self.steps, i) {
                            Some(m) if cl.age[i] != 0.0 => m,
                            _ => self.gust_measures_now(rule, c),
                        };
                        rule.splits(measures, limits)
                    }
                    SplitRule::Extent => {
                        let (lo, hi) = cl.position_bounds(c);
                        limits.overstretched(lo, hi)
                    }
                };
                if fires {
                    split.push(c);
                }
            }
        }
        for &c in &split {
            if self.clusters.alive[c as usize] {
                self.tree.halve(&mut self.clusters, &mut self.store, c);
            }
        }
        let n = split.len();
        self.candidates = split;
        n
    }
}

#[cfg(test)]
mod tests {
    use crate::scene::fountain::Scale;
    use crate::scene::storm::{storm, StormConfig};

    /// Every measure the probe took in Φ's pass and the relocation phase would use is, to the
    /// bit, the one the scalar test takes at that point, after the collision phase and the
    /// cull (which tightens boxes and moves centres: it must have made the probe forget
    /// those). Fails if the probe measured a state other than the one the test sees (say
    /// the age before this step's increment, or a cull that did not forget).
    #[test]
    fn probe_measures_are_the_scalar_tests() {
        let linear = crate::motion::MotionModel::Linear;
        let (scale, model) = (Scale::Paper, linear);
        let storm = storm(&StormConfig {
            scale,
            max_cluster: 32,
            model,
            ..Default::default()
        });
        let mut sim = super::super::fixed(&storm.expect("valid storm"));
        let rule = sim.gust_rule().expect("a turbulent wind");
        let (mut used, mut forgotten) = (0, 0);
        for _ in 0..600 {
            sim.spawn_phase();
            sim.dynamics_phase();
            sim.collision_phase();
            sim.cull_phase();
            let cl = &sim.clusters;
            for i in sim.tested_slots(sim.steps) {
                if !cl.alive[i] || cl.count[i] <= 1 || cl.age[i] == 0.0 {
                    continue;
                }
                let Some(probed) = sim.split_probe.get(sim.steps, i) else {
                    forgotten += 1;
                    continue;
                };
                let (r, e) = sim.gust_measures_now(&rule, i as u32);
                assert_eq!(
                    (probed.0.to_bits(), probed.1.to_bits()),
                    (r.to_bits(), e.to_bits()),
                    "slot {i} at step {}",
                    sim.steps
                );
                used += 1;
            }
            sim.relocation_phase();
        }
        // The probe did the work, and the cull made it forget some.
        assert!(used > 1_000, "{used} measures used");
        assert!(forgotten > 0, "no measure forgotten");
    }
}
