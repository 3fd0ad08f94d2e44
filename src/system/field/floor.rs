//! Clusters that reach the floor (§5.1's kill plane) are dissolved where particles are cheap to
//! step one by one: their members finish the fall loose ([`crate::system::loose`]).
//!
//! Under the linear model a cluster's members fly apart as the particles they stand for do, so
//! a cluster of the large fountain reaches the floor stretched along its stream and dies over
//! about nine steps. While it straddles the floor, each step's cull reads its block, its Φ and
//! its centre to find the few members below it: 0.7–1.2 µs a visit, most of it cache misses,
//! and 1.1 M visits in a 15 s run at k = 32. Dissolved at its first floor test, the cluster's
//! block is read once and its survivors are stepped by the baseline's kernel, a few ns a
//! particle-step over contiguous arrays, until they die a few steps later. Loose particles are
//! exact, so this costs no accuracy.
//!
//! Whether it pays is the ratio of the two costs, a visit (per step, for the cluster) against
//! its members' loose steps. Under the fountain's field (gravity, drag, a light wind) a
//! particle-step is 2–5 ns, so a 60-member cluster loose costs 0.1–0.3 µs a step against a
//! visit's 0.7–1.2 µs; under the storm's turbulent wind it is 40–50 ns (three octaves of noise
//! with derivatives), 2–3 µs a step against a visit's ~1.7 µs. Measured in one process, the two
//! engines stepped alternately (2-core Xeon, 2026-12-17, steady state of the last fifth):
//!
//! | scene, model, k | step ms, clusters culled | dissolved at the floor |
//! |---|---|---|
//! | large fountain, linear, 16 | 3.63 | 3.16 |
//! | large fountain, linear, 64 | 1.46–1.49 | 1.18–1.22 |
//! | large fountain, rigid, 32 | 1.119 | 1.121 (rigid clusters die whole in a step or two) |
//! | large storm, linear, 64 | 2.91–3.22 | 3.71–4.42 |
//! | large storm, linear, 32 / 64, into floor groups (2026-12-18, `slod run`, mean step of the last 180, alternated) | 3.39–4.20 / 2.57–2.78 | 3.10–3.18 / 2.07–2.38 |
//!
//! So the storm's clusters stayed whole at the floor, until the survivors of a linear cluster
//! could keep its wind expansion instead of the full noise: a floor group
//! ([`crate::system::floor_groups`]) steps them one by one at ~5 ns a member (the expansion
//! and the drag, and a death test) plus the group's share of its wind's refresh, against the
//! visits' ~400 ns a cluster-step (last row). Rigid clusters have no expansion to keep (they step with the
//! particles' kernel) and die whole in a step or two, so they stay whole.
//!
//! The rule is by the forces and the model, not measured at run time (a run with `auto` off
//! must repeat bit for bit): under the linear model every field dissolves clusters at the
//! floor (a turbulent one into floor groups), and under the rigid model every field but a
//! turbulent one. The decision is by cluster and step, so either way no particle is lost or
//! counted twice (`tests/` check the bookkeeping every step).

use super::*;

/// A loose particle whose floor test would fall due within this many seconds
/// ([`crate::dynamics::descent::Descent::safe_time`], a lower bound on its time to the floor
/// with [`crate::dynamics::descent::SAFETY`] taken off) does not rejoin the SLOD-tree
/// ([`SlodSim::rehome`]): it was dissolved at the floor, or soon would be, and an insertion
/// costs more than its last few steps loose.
pub const FLOOR_HORIZON_S: f64 = 0.5;

// `safe_time` is capped at MAX_WAIT: a horizon past it would keep every loose particle loose.
const _: () = assert!(FLOOR_HORIZON_S <= crate::dynamics::descent::MAX_WAIT);

impl SlodSim {
    /// Are clusters that reach the floor dissolved (see the module docs)? Yes unless the wind
    /// is turbulent and the clusters rigid: under the linear model a turbulent wind's
    /// survivors keep their cluster's wind expansion in a floor group
    /// ([`crate::system::floor_groups`]).
    pub(super) fn dissolves_at_floor(&self) -> bool {
        self.forces.turbulence.is_none() || self.clusters.shape == PhiShape::DragTurbulent
    }

    /// Dissolves cluster `c`, which reached the floor: every member's state from the cluster's
    /// frames in one pass over its block (what extraction computes), and the members made
    /// loose. In still air they are appended to the flat array whole, their states written
    /// straight into its new tail, and those dead already (death time `t` or earlier, or below
    /// `floor`) are recorded there for this step's [`SlodSim::cull_loose`], which removes and
    /// counts them (and reports their ids) with the loose pass's dead: returns 0. Under a
    /// turbulent wind the survivors go to a floor group and the dead are counted here, their
    /// ids pushed to `dead` when given: returns the deaths.
    ///
    /// The flat path had written the states into scratch columns, listed the survivors and
    /// gathered them into the flat array column by column (nine gathers of the survivors,
    /// about a quarter of the large fountain's cull at linear k = 64).
    pub(super) fn dissolve_at_floor(
        &mut self,
        c: u32,
        t: f32,
        floor: f32,
        dead: Option<&mut Vec<u64>>,
    ) -> usize {
        use crate::system::extract::apply_rows;
        let cl = &self.clusters;
        let r = cl.members(c);
        let (pb, prows) = frame_rows(cl, c, 0);
        let (vb, vrows) = frame_rows(cl, c, 3);
        let [px, py, pz] = self.store.pos.each_ref().map(|col| &col[r.clone()]);
        let [vx, vy, vz] = self.store.vel.each_ref().map(|col| &col[r.clone()]);
        let states = |[o0, o1, o2, o3, o4, o5]: [&mut [f32]; 6]| {
            vectorised(|| apply_rows(o0, o1, o2, px, py, pz, vx, vy, vz, &prows, &pb));
            vectorised(|| apply_rows(o3, o4, o5, px, py, pz, vx, vy, vz, &vrows, &vb));
        };
        let (mass, death, id) = (
            &self.store.mass[r.clone()],
            &self.store.death[r.clone()],
            &self.store.id[r.clone()],
        );
        let deaths = if cl.shape == PhiShape::DragTurbulent {
            // Into a floor group: the states in scratch columns, the dead counted here.
            let n = r.len();
            let st = &mut self.floor_states;
            for col in st.iter_mut() {
                col.clear();
                col.resize(n, 0.0);
            }
            states(st.each_mut().map(|col| &mut col[..]));
            let keep = &mut self.floor_keep;
            keep.clear();
            let (mut deaths, mut dead) = (0, dead);
            for k in 0..n {
                if crate::system::loose::is_dead(st[1][k], death[k], floor, t) {
                    deaths += 1;
                    if let Some(d) = dead.as_deref_mut() {
                        d.push(id[k]);
                    }
                } else {
                    keep.push(k as u32);
                    if let Some(e) = self.eager.as_mut() {
                        // The eager scheme follows the particle loose from the state it got
                        // here.
                        let state = std::array::from_fn(|j| f64::from(st[j][k]));
                        e.insert(id[k], state);
                    }
                }
            }
            self.loose.add_floor_group(st, (mass, death, id), keep);
            deaths
        } else {
            let first = self.loose.flat_len();
            self.loose
                .append_dissolved((mass, death, id), floor, t, states);
            if let Some(e) = self.eager.as_mut() {
                // The eager scheme follows each particle loose from the state it got here (the
                // dead among them leave it with the loose pass's dead).
                for k in first..self.loose.flat_len() {
                    let (p, v) = self.loose.state(crate::system::loose::LooseAt::Flat(k));
                    let state = [p.x, p.y, p.z, v.x, v.y, v.z].map(f64::from);
                    e.insert(self.loose.store.id[k], state);
                }
            }
            0
        };
        self.tree.detach(&mut self.clusters, c);
        self.clusters.empty_and_release(&mut self.store, c);
        deaths
    }
}

#[cfg(test)]
mod tests {
    use crate::motion::{MotionModel, PhiShape};
    use crate::scene::cones::{cones, ConesConfig};
    use crate::scene::fountain::{fountain, FountainConfig};
    use crate::scene::storm::{storm, StormConfig};
    use crate::system::extract::frame_rows;
    use crate::system::Simulation;

    /// The frames a dissolve and extraction read from Φ's lanes are bit for bit those of the
    /// whole `f64` Φ (`Clusters::phi_of`), under every shape a field scene's clusters take.
    #[test]
    fn frames_from_the_lanes_are_the_whole_phis() {
        let linear = MotionModel::Linear;
        let scenes = [
            fountain(&FountainConfig {
                model: MotionModel::Rigid,
                ..Default::default()
            }),
            fountain(&FountainConfig {
                model: linear,
                ..Default::default()
            }),
            cones(&ConesConfig {
                model: linear,
                ..Default::default()
            }),
            storm(&StormConfig {
                model: linear,
                ..Default::default()
            }),
        ];
        let mut shapes = Vec::new();
        for scene in scenes {
            let mut sim = super::super::fixed(&scene.expect("a valid scene"));
            for _ in 0..150 {
                sim.advance().expect("a step");
            }
            let cl = &sim.clusters;
            shapes.push(cl.shape);
            let live: Vec<u32> = (0..cl.slots() as u32)
                .filter(|&c| cl.alive[c as usize])
                .collect();
            assert!(!live.is_empty(), "no cluster under {:?}", cl.shape);
            for c in live {
                let phi = cl.phi_of(c);
                let dev = phi.apply(cl.bias[c as usize]);
                for base in [0, 3] {
                    let centre = if base == 0 {
                        cl.centre_of(c)
                    } else {
                        cl.velocity_of(c)
                    };
                    let b: [f32; 3] = std::array::from_fn(|a| (centre[a] + dev[base + a]) as f32);
                    let rows: [[f32; 6]; 3] =
                        std::array::from_fn(|a| phi.row(base + a).map(|x| x as f32));
                    let (fb, frows) = frame_rows(cl, c, base);
                    let bits = |r: [[f32; 6]; 3]| r.map(|row| row.map(f32::to_bits));
                    assert_eq!(fb.map(f32::to_bits), b.map(f32::to_bits), "slot {c}");
                    assert_eq!(bits(frows), bits(rows), "slot {c}");
                }
            }
        }
        for shape in [
            PhiShape::Identity,
            PhiShape::DragShear,
            PhiShape::Drag,
            PhiShape::DragTurbulent,
        ] {
            assert!(shapes.contains(&shape), "{shape:?} untested: {shapes:?}");
        }
    }
}
