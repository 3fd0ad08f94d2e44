//! SLOD against its oracles: the no-SLOD baseline (every cluster one particle), the paper's eager
//! Δp/Δv scheme (lazy deltas), and itself across thread counts and runs.

mod common;

use common::{fountain_at, fountain_with, positions_by_id, snapshot};
use slod::metrics::position_error;
use slod::motion::MotionModel;
use slod::prelude::*;

#[test]
fn max_cluster_one_matches_the_baseline_after_300_steps() {
    let scene = fountain_at(1, 3);
    let mut slod = common::fixed(&scene);
    let mut base = BaselineSim::new(&scene).unwrap();
    for _ in 0..300 {
        slod.advance().unwrap();
        base.advance().unwrap();
    }
    assert_eq!(slod.particles(), base.particles(), "same particles alive");
    assert_eq!(
        slod.clusters(),
        slod.particles(),
        "every cluster is one particle"
    );
    let (a, b) = (positions_by_id(&slod), positions_by_id(&base));
    assert!(
        a.iter().map(|e| e.0).eq(b.iter().map(|e| e.0)),
        "same ids alive"
    );
    // Bit for bit, and in the same order: a max-cluster-1 ROI keeps its particles loose,
    // stepped by the baseline's own kernel over the same flat f32 array (DESIGN "singletons are
    // not clusters"), with the same births and the same swap-removals.
    let (pa, pb) = (snapshot(&slod), snapshot(&base));
    assert_eq!(pa.pos, pb.pos, "positions bit for bit, in one order");
    assert_eq!(pa.id, pb.id, "ids in one order");
    assert_eq!(
        slod.loose_particles(),
        slod.particles(),
        "every particle loose"
    );
    assert_eq!(slod.cluster_set().live(), 0, "no cluster formed");
}

#[test]
fn lazy_deltas_equal_applying_deltas_to_every_member() {
    // The paper's (rigid) model is the one that applies Δp and Δv to every member.
    let scene = fountain_with(16, 5, MotionModel::Rigid);
    let mut sim = common::fixed(&scene);
    sim.track_eager();
    let mut worst = 0.0f64;
    for step in 0..300 {
        sim.advance().unwrap();
        if step % 50 == 49 {
            let eager = sim.eager_states().unwrap();
            let lazy = positions_by_id(&sim);
            assert_eq!(
                lazy.len(),
                eager.len(),
                "eager and lazy track the same particles"
            );
            for (id, p) in &lazy {
                let e = eager[&id.raw()];
                for a in 0..3 {
                    worst = worst.max((f64::from(p[a]) - e[a]).abs());
                }
            }
        }
    }
    assert!(
        sim.clusters() * 4 < sim.particles(),
        "the run really clusters"
    );
    // Lazy positions are an f64 frame rounded to f32 plus an f32 offset: f32 rounding of
    // coordinates of a few metres is about 5e-7 m.
    println!("largest |lazy - eager| over 300 steps: {worst:.3e} m");
    assert!(worst < 2e-5, "lazy and eager deltas differ by {worst:e} m");
}

fn run_with_threads(threads: usize, seed: u64) -> (Vec<(ParticleId, [f32; 3])>, usize) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut sim = common::fixed(&fountain_at(16, seed));
        let mut base = BaselineSim::new(&fountain_at(16, seed)).unwrap();
        for _ in 0..400 {
            sim.advance().unwrap();
            base.advance().unwrap();
        }
        let mut all = positions_by_id(&sim);
        all.extend(positions_by_id(&base));
        (all, sim.clusters())
    })
}

#[test]
fn results_are_identical_with_one_and_two_threads() {
    let one = run_with_threads(1, 11);
    let two = run_with_threads(2, 11);
    assert_eq!(one.1, two.1);
    assert!(
        one.0.len() == two.0.len()
            && one
                .0
                .iter()
                .zip(&two.0)
                .all(|(a, b)| a.0 == b.0 && a.1.map(f32::to_bits) == b.1.map(f32::to_bits))
    );
}

#[test]
fn runs_with_one_seed_are_identical_and_seeds_differ() {
    let a = run_with_threads(2, 21);
    let b = run_with_threads(2, 21);
    let c = run_with_threads(2, 22);
    assert!(a
        .0
        .iter()
        .zip(&b.0)
        .all(|(x, y)| x.1.map(f32::to_bits) == y.1.map(f32::to_bits)));
    assert_ne!(a.0, c.0);
}

#[test]
fn a_variable_step_keeps_max_cluster_one_on_the_baseline() {
    // An engine's frame times: 60, 30, 144 and 90 Hz in turn.
    let dts = [1.0 / 60.0, 1.0 / 30.0, 1.0 / 144.0, 1.0 / 90.0];
    let scene = fountain_at(1, 4);
    let mut slod = common::fixed(&scene);
    let mut base = BaselineSim::new(&scene).unwrap();
    for k in 0..240 {
        let dt = dts[k % dts.len()];
        slod.step(dt).unwrap();
        base.step(dt).unwrap();
    }
    assert_eq!(slod.dt(), f64::from(dts[3] as f32));
    assert!((slod.time() - base.time()).abs() < 1e-9);
    assert_eq!(slod.particles(), base.particles(), "same particles alive");
    let (pa, pb) = (snapshot(&slod), snapshot(&base));
    let err = position_error(pb.snapshot(), pa.snapshot()).unwrap();
    assert!(err <= 1e-5, "relative position error {err:e}");
    // A bad step is refused and changes nothing.
    let (time, alive) = (slod.time(), slod.particles());
    for bad in [0.0, -1.0 / 60.0, f64::NAN, f64::INFINITY, 1e-50, 1e300] {
        assert!(slod.step(bad).is_err(), "dt {bad}");
        assert!(base.step(bad).is_err(), "dt {bad}");
    }
    assert_eq!(slod.dt(), f64::from(dts[3] as f32));
    assert_eq!((slod.time(), slod.particles()), (time, alive));
    // The outputs agree with each other.
    let (mut v, mut i) = (Vec::new(), Vec::new());
    slod.positions(&mut v);
    slod.positions_interleaved(&mut i);
    assert_eq!(v.len(), slod.particles());
    assert!(v.iter().zip(&i).all(|(a, b)| a.to_array() == *b));
}

#[test]
fn gpu_composition_data_reproduce_the_extracted_positions() {
    use slod::system::Composition;
    // The third case makes the first ROI (the emitter's) loose: its particles come as one
    // identity frame with their absolute states as offsets.
    for (model, loose) in [
        (MotionModel::Rigid, false),
        (MotionModel::Linear, false),
        (MotionModel::Linear, true),
    ] {
        let mut sim = common::fixed(&fountain_with(16, 2, model));
        if loose {
            let p = RoiParams {
                max_cluster: 1,
                ..sim.roi_params(0).unwrap()
            };
            sim.set_roi_params(0, p).unwrap();
        }
        for _ in 0..200 {
            sim.advance().unwrap();
        }
        // Without the loose ROI particles may be loose too (survivors of clusters dissolved at
        // the floor); the identity frame is there exactly when some are.
        if loose {
            assert!(sim.loose_particles() > 0);
        }
        let mut comp = Composition::default();
        sim.composition(&mut comp);
        let mut pos = [Vec::new(), Vec::new(), Vec::new()];
        sim.positions_axes(&mut pos);
        assert_eq!(comp.offsets.len(), pos[0].len());
        let frames = sim.cluster_set().live() + usize::from(sim.loose_particles() > 0);
        assert_eq!(comp.frames.len(), frames);
        for (i, (d, &c)) in comp.offsets.iter().zip(&comp.cluster).enumerate() {
            // p = b + R·d, as a vertex shader would compose it.
            let f = &comp.frames[c as usize];
            for a in 0..3 {
                let row = &f[3 + 6 * a..9 + 6 * a];
                let p = row.iter().zip(d).fold(f[a], |acc, (r, x)| acc + r * x);
                let want = pos[a][i];
                assert!(
                    (p - want).abs() <= 1e-5 * want.abs().max(1.0),
                    "{model}: member {i} axis {a}: {p} against {want}"
                );
            }
        }
    }
}

#[test]
fn changing_forces_and_emitters_keeps_every_member_where_it_is() {
    use slod::dynamics::field::{FieldForces, Wind};
    let mut sim = common::fixed(&fountain_with(16, 8, MotionModel::Linear));
    for _ in 0..120 {
        sim.advance().unwrap();
    }
    // Drag and wind off (Φ becomes pure drift), then back on with shear (Φ stores 24 numbers):
    // each change of Φ's shape rebases, and no member moves.
    for forces in [
        FieldForces::new(glam::Vec3::new(0.0, -9.81, 0.0), None, None).unwrap(),
        FieldForces::new(
            glam::Vec3::new(0.0, -9.81, 0.0),
            Some(0.05),
            Some(Wind {
                base: glam::Vec3::X,
                shear: glam::Vec3::new(0.2, 0.0, 0.0),
            }),
        )
        .unwrap(),
    ] {
        let before = positions_by_id(&sim);
        sim.set_forces(forces).unwrap();
        let after = positions_by_id(&sim);
        assert_eq!(after.len(), before.len());
        // The rebase writes each deviation into an f32 offset: rounding, no more.
        let worst = before
            .iter()
            .zip(&after)
            .map(|(a, b)| {
                assert_eq!(a.0, b.0);
                (0..3)
                    .map(|k| (a.1[k] - b.1[k]).abs())
                    .fold(0.0f32, f32::max)
            })
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "a member moved by {worst} m");
        sim.check_invariants().unwrap();
        for _ in 0..30 {
            sim.advance().unwrap();
        }
    }
    // A bad force is refused; the nozzle moves and its ROI (ROI 0) follows.
    assert!(sim
        .set_forces(FieldForces {
            drag: Some(-1.0),
            ..sim.forces()
        })
        .is_err());
    let roi_before = sim.tree().rois()[0].roi.region.grid_box();
    let mut spec = sim.emitters()[0].spec();
    spec.position += glam::Vec3::new(1.0, 0.0, 0.5);
    sim.set_emitter(0, spec, Some(0)).unwrap();
    let roi_after = sim.tree().rois()[0].roi.region.grid_box();
    assert_eq!(
        roi_after.min - roi_before.min,
        glam::Vec3::new(1.0, 0.0, 0.5)
    );
    spec.rate = -1.0;
    assert!(sim.set_emitter(0, spec, Some(0)).is_err());
    assert!(sim.set_emitter(9, spec, None).is_err());
    for _ in 0..30 {
        sim.advance().unwrap();
    }
    sim.check_invariants().unwrap();
}

#[test]
fn a_saved_and_loaded_fountain_resumes_bit_for_bit() {
    for model in [MotionModel::Rigid, MotionModel::Linear] {
        let scene = fountain_with(16, 9, model);
        let mut straight = common::fixed(&scene);
        let mut first = common::fixed(&scene);
        for _ in 0..100 {
            straight.advance().unwrap();
            first.advance().unwrap();
        }
        let mut bytes = Vec::new();
        first.save(&mut bytes).unwrap();
        drop(first);
        let mut resumed = SlodSim::load(&bytes[..]).unwrap();
        for _ in 0..100 {
            straight.advance().unwrap();
            resumed.advance().unwrap();
        }
        assert_eq!(resumed.time(), straight.time());
        assert_eq!(resumed.clusters(), straight.clusters(), "{model}");
        assert!(
            positions_by_id(&resumed) == positions_by_id(&straight),
            "{model}: 100 + save + load + 100 differs from 200"
        );
    }
    // Not a snapshot: a typed error.
    assert!(matches!(
        SlodSim::load(&b"not a snapshot"[..]),
        Err(SlodError::Snapshot(_))
    ));
}
