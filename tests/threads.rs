//! Results do not depend on the thread count (issue 20): 1, 2 and 4 threads give bit-identical
//! positions and velocities on both systems (field and N-body), both motion models and both
//! engines of each. The field scene is large enough that every parallel path runs: more than
//! `slod::dynamics::PAR_MIN` particles and cluster slots, and more than the relocation's
//! 32,768 slots (4 threads on 2 cores is fine: identity, not speed, is tested).

mod common;

use glam::Vec3;
use rand::{RngExt, SeedableRng};
use slod::dynamics::field::{FieldForces, Wind};
use slod::dynamics::gravity::{BarnesHut, Gravity};
use slod::dynamics::turbulence::Turbulence;
use slod::emitter::{Emitter, EmitterSpec};
use slod::motion::{MotionModel, SplitRule};
use slod::prelude::*;
use slod::scene::galaxy::{galaxy, GalaxyConfig};
use slod::system::{NbodyBaseline, ParticleStates, SlodNbody};

const THREADS: [usize; 3] = [1, 2, 4];
/// Particles spawned before the first step: half in a smooth flow (they cluster), half with
/// random velocities (mostly singletons, so that the slots pass the relocation's threshold).
const PARTICLES: usize = 72_000;
const STEPS: usize = 24;

/// What a run ends with, bit for bit: ids with their `f64` positions and velocities, sorted by
/// id, and the bodies integrated.
#[derive(Debug, PartialEq, Eq)]
struct Outcome {
    rows: Vec<(u64, [u64; 6])>,
    bodies: usize,
}

fn outcome<S: Simulation>(sim: &S) -> Outcome {
    let mut p = Particles::default();
    sim.snapshot(&mut p);
    let mut s = ParticleStates::default();
    sim.states(&mut s);
    let mut rows: Vec<(u64, [u64; 6])> = (0..p.len())
        .map(|i| {
            let six = [
                s.pos[0][i],
                s.pos[1][i],
                s.pos[2][i],
                s.vel[0][i],
                s.vel[1][i],
                s.vel[2][i],
            ];
            (p.id[i].raw(), six.map(f64::to_bits))
        })
        .collect();
    rows.sort_unstable_by_key(|r| r.0);
    Outcome {
        rows,
        bodies: sim.clusters(),
    }
}

fn on_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

/// A field scene with births (an emitter), deaths (lifetimes and a floor), a fine ROI, a
/// loose ROI and the background; `turbulent` swaps the sheared wind for a turbulent one.
fn field_scene(model: MotionModel, turbulent: bool) -> Scene {
    let grid = Aabb::new(Vec3::splat(-8.0), Vec3::splat(8.0));
    let fine = Roi::new(
        "fine",
        Region::Box(Aabb::around(Vec3::new(-2.0, 0.0, 0.0), 1.5)),
        RoiParams::new(4, 0.1, 0.02, 1.2).unwrap(),
    )
    .unwrap();
    let loose = Roi::new(
        "loose",
        Region::Box(Aabb::around(Vec3::new(3.0, 0.0, 0.0), 1.5)),
        RoiParams::new(1, 0.1, 0.02, 1.2).unwrap(),
    )
    .unwrap();
    let bg = Roi::new(
        "background",
        Region::Everywhere { grid },
        RoiParams::new(16, 0.4, 0.05, 1.5).unwrap(),
    )
    .unwrap();
    let wind = Wind {
        base: Vec3::new(1.0, 0.0, 0.5),
        shear: Vec3::new(0.3, 0.0, 0.0),
    };
    let mut forces = FieldForces::new(Vec3::new(0.0, -9.81, 0.0), Some(0.05), Some(wind)).unwrap();
    if turbulent {
        let t = Turbulence::new(Vec3::new(2.0, 0.0, 0.0), 1.5, 3.0, 0.5, 9).unwrap();
        forces = FieldForces::new(forces.gravity, forces.drag, None)
            .unwrap()
            .with_turbulence(t)
            .unwrap();
    }
    let emitter = Emitter::new(
        EmitterSpec {
            position: Vec3::new(0.0, -2.0, 0.0),
            direction: Vec3::Y,
            spread: 0.4,
            speed: 6.0,
            speed_jitter: 0.2,
            rate: 12_000.0,
            lifetime: 0.25,
            lifetime_jitter: 0.5,
            mass: 1.0,
            start: 0.0,
        },
        5,
    )
    .unwrap();
    Scene {
        forces,
        emitters: vec![emitter],
        floor: Some(-5.0),
        rois: vec![fine, loose, bg],
        dt: 1.0 / 60.0,
        topdown_every: 4,
        model,
        split_rule: SplitRule::default(),
        colliders: Vec::new(),
    }
}

/// The particles spawned before the first step (the same for every run).
fn initial_particles() -> Vec<ParticleInit> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(20);
    (0..PARTICLES)
        .map(|i| {
            let pos = Vec3::from_array(std::array::from_fn(|_| rng.random_range(-6.0..6.0)));
            let vel = if i % 2 == 0 {
                Vec3::new(pos.y.sin(), pos.x.cos(), 0.5)
            } else {
                Vec3::from_array(std::array::from_fn(|_| rng.random_range(-3.0..3.0)))
            };
            ParticleInit {
                pos,
                vel,
                mass: 1.0,
                death_time: f32::INFINITY,
            }
        })
        .collect()
}

fn run_field<S: Simulation>(mut sim: S, spawn: impl Fn(&mut S, &ParticleInit)) -> Outcome {
    for p in &initial_particles() {
        spawn(&mut sim, p);
    }
    for _ in 0..STEPS {
        sim.advance().unwrap();
    }
    outcome(&sim)
}

#[test]
fn field_engines_give_identical_results_on_one_two_and_four_threads() {
    for turbulent in [false, true] {
        for model in [MotionModel::Rigid, MotionModel::Linear] {
            let scene = field_scene(model, turbulent);
            let slod = |threads| {
                on_threads(threads, || {
                    run_field(common::fixed(&scene), |s, p| {
                        s.spawn(p).unwrap();
                    })
                })
            };
            let one = slod(1);
            println!(
                "SLOD {model}, turbulent {turbulent}: {} particles in {} bodies after {STEPS} steps",
                one.rows.len(),
                one.bodies
            );
            // The scene exercises what the thread count could change: many cluster slots
            // (above the relocation's parallel threshold) and particles that died.
            assert!(one.bodies > 32_768, "{model}: {} clusters", one.bodies);
            assert!(
                one.rows.len() < PARTICLES + 12_000 * STEPS / 60,
                "deaths happened"
            );
            for t in &THREADS[1..] {
                assert!(
                    slod(*t) == one,
                    "SLOD {model}, turbulent {turbulent}: 1 and {t} threads differ"
                );
            }
            if model == MotionModel::Rigid {
                let base = |threads| {
                    on_threads(threads, || {
                        run_field(BaselineSim::new(&scene).unwrap(), |s, p| {
                            s.spawn(p).unwrap();
                        })
                    })
                };
                let one = base(1);
                assert!(one.rows.len() > slod::dynamics::PAR_MIN);
                for t in &THREADS[1..] {
                    assert!(
                        base(*t) == one,
                        "baseline, turbulent {turbulent}: 1 and {t} threads differ"
                    );
                }
            }
        }
    }
}

fn bh() -> Gravity {
    Gravity::BarnesHut(BarnesHut::new(0.5, 0.05).unwrap())
}

/// The N-body SLOD engine on `threads` threads for `steps` steps, its bookkeeping checked: the
/// outcome, and the near field's member–perturber pairs of the last evaluation.
fn run_slod_nbody(scene: &slod::scene::NbodyScene, threads: usize, steps: usize) -> (Outcome, u64) {
    on_threads(threads, || {
        let mut sim = SlodNbody::new(scene, bh()).unwrap();
        for _ in 0..steps {
            sim.advance().unwrap();
        }
        sim.check_invariants().unwrap();
        (outcome(&sim), sim.near_pairs())
    })
}

#[test]
fn the_near_fields_parallel_kicks_give_what_one_thread_gives() {
    // 30,000 stars: about 26,000 light stars in linear clusters with perturbers, above the
    // PAR_MIN members from which the near field's kicks split the store across the pool.
    let stars = 30_000;
    assert!(stars * 85 / 100 >= slod::dynamics::PAR_MIN);
    let scene = galaxy(&GalaxyConfig {
        stars,
        max_cluster: 64,
        model: MotionModel::Linear,
        ..Default::default()
    })
    .unwrap();
    let (one, pairs) = run_slod_nbody(&scene, 1, 8);
    assert!(pairs > 0, "the near field ran");
    assert!(one.bodies < stars, "clusters formed");
    assert!(
        run_slod_nbody(&scene, 2, 8).0 == one,
        "the near field's kicks: 1 and 2 threads differ"
    );
}

#[test]
fn nbody_engines_give_identical_results_on_one_two_and_four_threads() {
    for model in [MotionModel::Rigid, MotionModel::Linear] {
        // The linear model runs with the near field (on by default).
        let scene = galaxy(&GalaxyConfig {
            stars: 5_000,
            max_cluster: 32,
            heavy_max_cluster: 4,
            model,
            ..Default::default()
        })
        .unwrap();
        let one = run_slod_nbody(&scene, 1, 40).0;
        assert!(one.bodies < 5_000, "{model}: clusters formed");
        for t in &THREADS[1..] {
            assert!(
                run_slod_nbody(&scene, *t, 40).0 == one,
                "SLOD {model}: 1 and {t} threads differ"
            );
        }
    }
    let scene = galaxy(&GalaxyConfig {
        stars: 5_000,
        ..Default::default()
    })
    .unwrap();
    let run = |threads| {
        on_threads(threads, || {
            let mut sim = NbodyBaseline::new(&scene, bh()).unwrap();
            for _ in 0..20 {
                sim.advance().unwrap();
            }
            outcome(&sim)
        })
    };
    let one = run(1);
    for t in &THREADS[1..] {
        assert!(run(*t) == one, "N-body baseline: 1 and {t} threads differ");
    }
}
