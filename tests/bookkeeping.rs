//! No particle is ever lost or duplicated: random spawn / step / kill / ROI-change sequences
//! (proptest), checked against an independent set of expected live ids, plus the tree's own
//! invariant check after every operation.

mod common;

use common::snapshot;
use glam::Vec3;
use proptest::prelude::*;
use proptest::test_runner::FileFailurePersistence;
use slod::dynamics::field::FieldForces;
use slod::emitter::{Emitter, EmitterSpec};
use slod::motion::{MotionModel, SplitRule};
use slod::prelude::*;
use std::collections::BTreeSet;

#[derive(Debug, Clone)]
enum Op {
    Spawn {
        pos: [f32; 3],
        vel: [f32; 3],
        mass: f32,
    },
    Step(u8),
    Kill(usize),
    MoveRoi([f32; 3], f32),
    /// ROI (0, the fine one, or 2, the background) and its new maximum cluster size; 1 makes
    /// its particles loose.
    SetMax(usize, u32),
    /// Moves a live particle (chosen as `Kill` chooses) to a new state.
    Set(usize, [f32; 3]),
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        4 => (prop::array::uniform3(-3.0f32..3.0), prop::array::uniform3(-2.0f32..2.0), 0.0f32..2.0)
            .prop_map(|(pos, vel, mass)| Op::Spawn { pos, vel, mass }),
        3 => (1u8..8).prop_map(Op::Step),
        2 => any::<usize>().prop_map(Op::Kill),
        1 => (prop::array::uniform3(-2.0f32..2.0), 0.2f32..2.0).prop_map(|(c, h)| Op::MoveRoi(c, h)),
        2 => (prop_oneof![Just(0usize), Just(2)], prop_oneof![Just(1u32), 1u32..40]).prop_map(|(r, k)| Op::SetMax(r, k)),
        1 => (any::<usize>(), prop::array::uniform3(-3.0f32..3.0)).prop_map(|(k, p)| Op::Set(k, p)),
    ]
}

/// A small emitter inside the fine ROI, so steps also bring batched births and deaths by
/// lifetime.
fn emitter() -> Emitter {
    Emitter::new(
        EmitterSpec {
            position: Vec3::new(0.2, 0.0, 0.0),
            direction: Vec3::Y,
            spread: 0.5,
            speed: 1.0,
            speed_jitter: 0.2,
            rate: 60.0,
            lifetime: 0.6,
            lifetime_jitter: 0.5,
            mass: 0.5,
            start: 0.0,
        },
        3,
    )
    .unwrap()
}

fn scene_with(model: MotionModel) -> Scene {
    Scene {
        model,
        emitters: vec![emitter()],
        ..scene()
    }
}

fn scene() -> Scene {
    let fine = Roi::new(
        "fine",
        Region::Box(Aabb::around(Vec3::ZERO, 1.0)),
        RoiParams::new(2, 0.25, 0.4, 1.3).unwrap(),
    )
    .unwrap();
    let speedy = Roi::new(
        "speed-banded",
        Region::Box(Aabb::around(Vec3::new(1.5, 0.0, 0.0), 1.5)),
        RoiParams::new(6, 0.5, 0.6, 1.5).unwrap(),
    )
    .unwrap()
    .with_axis(PhysicalAxis::new(Quantity::Speed, vec![0.5, 1.5]).unwrap());
    let grid = Aabb::new(Vec3::splat(-4.0), Vec3::splat(4.0));
    let bg = Roi::new(
        "background",
        Region::Everywhere { grid },
        RoiParams::new(16, 0.7, 0.8, 2.0).unwrap(),
    )
    .unwrap();
    Scene {
        forces: FieldForces::new(Vec3::new(0.0, -1.0, 0.0), Some(0.1), None).unwrap(),
        emitters: Vec::new(),
        floor: None,
        rois: vec![fine, speedy, bg],
        dt: 0.05,
        topdown_every: 3,
        model: MotionModel::Rigid,
        split_rule: SplitRule::default(),
        colliders: Vec::new(),
    }
}

proptest! {
    // Failing cases are saved next to this file (tests/*.proptest-regressions, kept in git)
    // and run first from then on.
    #![proptest_config(ProptestConfig {
        cases: 96,
        failure_persistence: Some(Box::new(FileFailurePersistence::WithSource("proptest-regressions"))),
        ..ProptestConfig::default()
    })]

    #[test]
    fn no_particle_is_lost_or_duplicated(ops in prop::collection::vec(op(), 1..120), linear in any::<bool>()) {
        let model = if linear { MotionModel::Linear } else { MotionModel::Rigid };
        let mut sim = SlodSim::new(&scene_with(model)).unwrap();
        let mut expected = BTreeSet::new();
        let mut immortal = BTreeSet::new();
        for op in &ops {
            match *op {
                Op::Spawn { pos, vel, mass } => {
                    let id = sim.spawn(&ParticleInit { pos: pos.into(), vel: vel.into(), mass, death_time: f32::INFINITY }).unwrap();
                    prop_assert!(expected.insert(id), "id {id} given twice");
                    immortal.insert(id);
                }
                Op::Step(n) => {
                    for _ in 0..n {
                        let before = sim.next_id();
                        sim.advance().unwrap();
                        // Births get fresh ids; deaths remove them from the expected set.
                        expected.extend((before.raw()..sim.next_id().raw()).map(ParticleId::from_raw));
                        let alive: BTreeSet<ParticleId> = snapshot(&sim).id.into_iter().collect();
                        // Only emitted particles have a lifetime: a spawned one (immortal,
                        // no floor in this scene) must survive every step.
                        prop_assert!(immortal.is_subset(&alive), "a particle that cannot die died");
                        expected.retain(|id| alive.contains(id));
                    }
                }
                Op::Kill(k) => {
                    // Kill a live particle (chosen among the live ids) and, as often, an id
                    // that is not alive: that must be refused and change nothing.
                    if let Some(&id) = expected.iter().nth(k % expected.len().max(1)) {
                        sim.kill(id).unwrap();
                        expected.remove(&id);
                        immortal.remove(&id);
                    }
                    let dead = ParticleId::from_raw(sim.next_id().raw() + k as u64 % 3);
                    prop_assert!(sim.kill(dead).is_err());
                }
                Op::MoveRoi(c, h) => {
                    let region = Region::Box(Aabb::around(c.into(), h));
                    sim.set_roi_region(0, region).unwrap();
                }
                Op::SetMax(r, k) => {
                    let p = RoiParams { max_cluster: k, ..sim.tree().rois()[r].roi.params };
                    sim.set_roi_params(r, p).unwrap();
                    prop_assert_eq!(sim.is_loose(r), k == 1);
                }
                Op::Set(k, p) => {
                    if let Some(&id) = expected.iter().nth(k % expected.len().max(1)) {
                        let (pos, vel) = (Vec3::from(p), Vec3::new(0.1, 0.2, -0.3));
                        sim.set(id, pos, vel).unwrap();
                        let (q, w) = sim.get(id).unwrap();
                        prop_assert!((q - pos).length() < 1e-4 && (w - vel).length() < 1e-4, "set then get: {q} {w}");
                    }
                }
            }
            if let Err(e) = sim.check_invariants() {
                return Err(TestCaseError::fail(format!("after {op:?}: {e}")));
            }
            let ids = snapshot(&sim).id;
            let live: BTreeSet<ParticleId> = ids.iter().copied().collect();
            prop_assert_eq!(live.len(), ids.len(), "duplicate ids in the store");
            prop_assert_eq!(ids.len(), sim.particles());
            prop_assert_eq!(&live, &expected);
        }
    }
}

#[test]
fn fountain_deaths_keep_every_particle_in_exactly_one_cluster() {
    let scene = fountain(&FountainConfig {
        max_cluster: 24,
        ..FountainConfig::default()
    })
    .unwrap();
    let mut sim = SlodSim::new(&scene).unwrap();
    let mut base = BaselineSim::new(&scene).unwrap();
    for step in 0..900 {
        sim.advance().unwrap();
        base.advance().unwrap();
        if step % 100 == 0 {
            sim.check_invariants().unwrap();
        }
    }
    sim.check_invariants().unwrap();
    let held = snapshot(&sim).id;
    let ids: BTreeSet<ParticleId> = held.iter().copied().collect();
    assert_eq!(ids.len(), held.len());
    assert_eq!(ids.len(), sim.particles());
    // Both runs saw the same births; deaths differ only where clustering moved a particle.
    assert_eq!(sim.next_id(), base.next_id());
    assert!(ids.iter().all(|&id| id < sim.next_id()));
    let ratio = sim.particles() as f64 / base.particles() as f64;
    assert!(
        (0.8..1.25).contains(&ratio),
        "live counts {} vs {}",
        sim.particles(),
        base.particles()
    );
}

#[test]
fn a_speed_axis_keeps_slow_and_fast_particles_apart() {
    let grid = Aabb::new(Vec3::splat(-4.0), Vec3::splat(4.0));
    let roi = Roi::new(
        "bg",
        Region::Everywhere { grid },
        RoiParams::new(64, 1.0, std::f32::consts::PI, 100.0).unwrap(),
    )
    .unwrap()
    .with_axis(PhysicalAxis::new(Quantity::Speed, vec![1.0]).unwrap());
    let mut s = scene();
    s.rois = vec![roi];
    let mut sim = SlodSim::new(&s).unwrap();
    for i in 0..40 {
        let speed = if i % 2 == 0 { 0.5 } else { 3.0 };
        sim.spawn(&ParticleInit {
            pos: Vec3::splat(0.1),
            vel: Vec3::X * speed,
            mass: 1.0,
            death_time: f32::INFINITY,
        })
        .unwrap();
    }
    sim.check_invariants().unwrap();
    // θ = π and λ = 100 would merge everything; only the speed dimension separates them.
    assert_eq!(sim.clusters(), 2);
    let owner = snapshot(&sim).owner;
    let mut vel = [Vec::new(), Vec::new(), Vec::new()];
    sim.velocities_axes(&mut vel);
    for c in sim.cluster_set().live_slots() {
        let speeds: BTreeSet<u32> = (0..owner.len())
            .filter(|&i| owner[i] == c)
            .map(|i| (vel[0][i] * 10.0).round() as u32)
            .collect();
        assert_eq!(speeds.len(), 1, "a cluster mixes speed bands");
    }
}

#[test]
fn auto_mode_measures_both_sides_and_loses_no_particle_through_its_switches() {
    use slod::system::auto::AutoPhase;
    // `auto` is on by default: 3 s clustered, 1 s loose, then the cheaper of the two.
    let scene = fountain(&FountainConfig {
        max_cluster: 16,
        ..FountainConfig::default()
    })
    .unwrap();
    let mut sim = SlodSim::new(&scene).unwrap();
    let mut base = BaselineSim::new(&scene).unwrap();
    let mut pos = [Vec::new(), Vec::new(), Vec::new()];
    let mut loose_seen = false;
    for step in 0..480 {
        sim.advance().unwrap();
        base.advance().unwrap();
        // A frame extracts, so that auto prices extraction too.
        sim.positions_axes(&mut pos);
        assert_eq!(pos[0].len(), sim.particles());
        loose_seen |= sim.loose_particles() == sim.particles() && sim.particles() > 0;
        if step % 20 == 0 {
            sim.check_invariants().unwrap();
        }
    }
    sim.check_invariants().unwrap();
    let auto = sim.auto().expect("on by default");
    let (clustered, loose) = auto.measured_ns();
    assert!(clustered.unwrap() > 0.0 && loose.unwrap() > 0.0, "{auto:?}");
    assert!(loose_seen, "the probe ran every particle loose");
    // The lower bound on the loose frame (timed on a sample in cache) is one: under the
    // probe's measured loose frame, and here (a bandwidth-bound kernel) too low to skip it.
    let floor = auto.loose_floor_ns().expect("timed during the warm-up");
    assert!(floor > 0.0 && floor <= loose.unwrap(), "{auto:?}");
    match auto.phase() {
        AutoPhase::Loose => assert_eq!(sim.loose_particles(), sim.particles()),
        AutoPhase::Clustered => assert!(sim.cluster_set().live() > 0),
        p => panic!("undecided after 8 s: {p:?}"),
    }
    // The same births as the baseline, each held once.
    assert_eq!(sim.next_id(), base.next_id());
    let held = snapshot(&sim).id;
    let ids: BTreeSet<ParticleId> = held.iter().copied().collect();
    assert_eq!(ids.len(), held.len());
    assert_eq!(ids.len(), sim.particles());
    // Turned off, the ROIs cluster as configured again.
    sim.set_auto(false);
    for _ in 0..60 {
        sim.advance().unwrap();
    }
    assert!(sim.cluster_set().live() > 0);
    sim.check_invariants().unwrap();
}

/// The storm's linear clusters dissolve into floor groups at the floor
/// (`src/system/floor_groups.rs`): every particle stays in exactly one place, the tree's
/// invariants hold, and a grouped particle is found, moved and killed by id like any other.
#[test]
fn storm_floor_groups_keep_every_particle_once_and_answer_by_id() {
    let mut sim = common::fixed(&common::storm_with(32, MotionModel::Linear));
    let mut grouped = 0;
    for step in 0..720 {
        sim.advance().unwrap();
        grouped = grouped.max(sim.floor_grouped());
        if step % 60 == 0 {
            sim.check_invariants().unwrap();
        }
    }
    sim.check_invariants().unwrap();
    assert!(grouped > 0, "no floor group formed");
    let p = snapshot(&sim);
    let ids: BTreeSet<ParticleId> = p.id.iter().copied().collect();
    assert_eq!(ids.len(), p.id.len(), "a particle held twice");
    assert_eq!(ids.len(), sim.particles());
    assert_eq!(p.pos[0].len(), sim.particles());
    // Loose particles come last in a snapshot; here they are the floor groups' members.
    assert!(
        sim.floor_grouped() > 2,
        "too few grouped members left to test"
    );
    let loose: Vec<ParticleId> = (0..p.id.len())
        .filter(|&i| p.owner[i] == slod::store::NONE)
        .map(|i| p.id[i])
        .collect();
    assert_eq!(loose.len(), sim.loose_particles());
    let (a, b) = (loose[0], loose[loose.len() - 1]);
    let i = p.id.iter().position(|&x| x == a).unwrap();
    let (pos, _) = sim.get(a).unwrap();
    assert_eq!(pos, Vec3::new(p.pos[0][i], p.pos[1][i], p.pos[2][i]));
    let (to, v) = (Vec3::new(1.0, 9.0, 2.0), Vec3::new(0.5, -0.5, 0.0));
    sim.set(a, to, v).unwrap();
    let (got, _) = sim.get(a).unwrap();
    assert!((got - to).length() < 1e-3, "{got} after setting {to}");
    let n = sim.particles();
    sim.kill(b).unwrap();
    assert_eq!(sim.particles(), n - 1);
    assert!(sim.get(b).is_err());
    sim.check_invariants().unwrap();
    sim.advance().unwrap();
    sim.check_invariants().unwrap();
}
