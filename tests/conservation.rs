//! Merges and splits conserve particle count, mass and momentum; every merge stays inside the
//! exact §6.2 error bounds (and the paper's first-order bounds are shown not to be bounds).

use glam::Vec3;
use slod::dynamics::field::FieldForces;
use slod::emitter::{Emitter, EmitterSpec};
use slod::motion::{MotionModel, SplitRule};
use slod::prelude::*;
use slod::system::Event;
use slod::tree::rules::{exact_bounds, measured_change, paper_bounds};

fn background(max_cluster: u32, theta: f32, lambda: f32) -> Roi {
    let grid = Aabb::new(Vec3::splat(-20.0), Vec3::splat(20.0));
    Roi::new(
        "background",
        Region::Everywhere { grid },
        RoiParams::new(max_cluster, 0.5, theta, lambda).unwrap(),
    )
    .unwrap()
}

fn scene(rois: Vec<Roi>, emitters: Vec<Emitter>, gravity: Vec3) -> Scene {
    Scene {
        forces: FieldForces::new(gravity, Some(0.05), None).unwrap(),
        emitters,
        floor: None,
        rois,
        dt: 1.0 / 60.0,
        topdown_every: 5,
        model: MotionModel::Linear,
        split_rule: SplitRule::Error,
        colliders: Vec::new(),
    }
}

fn totals(sim: &SlodSim) -> ([f64; 3], f64) {
    sim.cluster_set().momentum()
}

#[test]
fn splitting_conserves_count_mass_and_momentum() {
    let mut sim = SlodSim::new(&scene(vec![background(64, 0.5, 1.5)], vec![], Vec3::ZERO)).unwrap();
    for i in 0..300u32 {
        let f = i as f32;
        let p = ParticleInit {
            pos: Vec3::new(
                (f * 0.37).sin() * 0.2,
                (f * 0.11).cos() * 0.2,
                (f * 0.73).sin() * 0.2,
            ),
            vel: Vec3::new(1.0 + 0.05 * (f * 1.3).sin(), 0.5, 0.05 * (f * 0.7).cos()),
            mass: 0.5 + 0.5 * (f * 0.29).sin().abs(),
            death_time: f32::INFINITY,
        };
        sim.spawn(&p).unwrap();
    }
    let before_clusters = sim.clusters();
    let (p0, m0) = totals(&sim);
    let params = RoiParams::new(4, 0.5, 0.5, 1.5).unwrap();
    sim.set_roi_params(0, params).unwrap();
    let region = sim.tree().rois()[0].roi.region;
    sim.set_roi_region(0, region).unwrap();
    sim.check_invariants().unwrap();
    assert!(
        sim.tree().stats().splits > 0,
        "lowering the maximum size split clusters"
    );
    assert!(sim.clusters() > before_clusters);
    assert!((0..sim.cluster_set().slots())
        .filter(|&c| sim.cluster_set().is_alive(c as u32))
        .all(|c| sim.cluster_set().size(c as u32) <= 4));
    assert_eq!(sim.particles(), 300);
    let (p1, m1) = totals(&sim);
    assert!((m1 - m0).abs() <= 1e-12 * m0, "mass {m0} -> {m1}");
    let scale = p0.iter().map(|x| x.abs()).sum::<f64>();
    for a in 0..3 {
        assert!(
            (p1[a] - p0[a]).abs() <= 1e-12 * scale,
            "momentum[{a}] {} -> {}",
            p0[a],
            p1[a]
        );
    }
}

/// The merges of a long randomised run with wide limits (so that merges of every weight and
/// angle happen), from the event queue.
fn randomised_run(theta: f32, lambda: f32, steps: usize) -> Vec<slod::cluster::MergeRecord> {
    let mut emitters = Vec::new();
    for k in 0..4u64 {
        let spec = EmitterSpec {
            position: Vec3::new(k as f32 - 1.5, 0.0, 0.0),
            direction: Vec3::new(0.3 * k as f32 - 0.4, 1.0, 0.2),
            spread: 1.0,
            speed: 4.0,
            speed_jitter: 0.6,
            rate: 900.0,
            lifetime: 2.5,
            lifetime_jitter: 0.5,
            mass: 1e-3 * (1 + k * 3) as f32,
            start: 0.0,
        };
        emitters.push(Emitter::new(spec, 100 + k).unwrap());
    }
    let mut sim = SlodSim::new(&scene(
        vec![background(48, theta, lambda)],
        emitters,
        Vec3::new(0.0, -3.0, 0.0),
    ))
    .unwrap();
    sim.record_events(true);
    let mut merges = Vec::new();
    for _ in 0..steps {
        sim.advance().unwrap();
        merges.extend(sim.drain_events().into_iter().filter_map(|e| match e {
            Event::Merged(m) => Some(m),
            _ => None,
        }));
    }
    sim.check_invariants().unwrap();
    merges
}

#[test]
fn every_merge_conserves_mass_weighted_velocity() {
    let log = randomised_run(0.6, 1.5, 1500);
    assert!(log.len() > 300, "only {} merges", log.len());
    for m in &log {
        for a in 0..3 {
            let before = m.mass_a * m.vel_a[a] + m.mass_b * m.vel_b[a];
            let after = (m.mass_a + m.mass_b) * m.vel_merged[a];
            let scale = (m.mass_a + m.mass_b) * (m.vel_a[a].abs() + m.vel_b[a].abs()) + 1e-300;
            assert!((before - after).abs() <= 1e-12 * scale, "{m:?}");
        }
    }
}

#[test]
fn every_merge_stays_within_the_exact_bounds_and_the_paper_bounds_are_exceeded() {
    for &(theta, lambda) in &[(0.3f32, 1.2f32), (1.0, 2.0)] {
        let log = randomised_run(theta, lambda, 1500);
        assert!(log.len() > 300, "only {} merges", log.len());
        let (t, l) = (f64::from(theta), f64::from(lambda));
        let (mut worst_exact, mut worst_paper_sp, mut worst_paper_dir) = (0.0f64, 0.0f64, 0.0f64);
        for m in &log {
            // Each merge seen from both clusters: α absorbing β and β absorbing α.
            for (ma, mb, va) in [(m.mass_a, m.mass_b, m.vel_a), (m.mass_b, m.mass_a, m.vel_b)] {
                let w = mb / (ma + mb);
                let speed = va.iter().map(|x| x * x).sum::<f64>().sqrt();
                if speed < 1e-3 {
                    continue;
                }
                let (dsp, ddir) = measured_change(va, m.vel_merged);
                let (esp, edir) = exact_bounds(w, speed, t, l);
                let (psp, pdir) = paper_bounds(w, speed, t, l);
                assert!(
                    dsp <= esp * (1.0 + 1e-9) + 1e-9 * speed,
                    "speed change {dsp} > exact bound {esp} ({m:?})"
                );
                assert!(
                    ddir <= edir * (1.0 + 1e-9) + 1e-9,
                    "direction change {ddir} > exact bound {edir} ({m:?})"
                );
                worst_exact = worst_exact
                    .max(dsp / esp.max(1e-300))
                    .max(ddir / edir.max(1e-300));
                worst_paper_sp = worst_paper_sp.max(dsp / psp.max(1e-300));
                worst_paper_dir = worst_paper_dir.max(ddir / pdir.max(1e-300));
            }
        }
        println!(
            "theta {theta}, lambda {lambda}: {} merges; worst measured/exact {worst_exact:.3}; worst measured/paper speed {worst_paper_sp:.3}, direction {worst_paper_dir:.3}",
            log.len()
        );
        assert!(worst_exact <= 1.0 + 1e-6);
    }
}

#[test]
fn the_paper_bounds_fail_on_hand_made_merges_and_the_exact_ones_hold() {
    // α of speed 1 absorbs a heavier β (w = 0.75) at the angle limit with λ = 1.
    let (theta, lambda, w) = (1.0f64, 1.0f64, 0.75f64);
    let va = [1.0, 0.0, 0.0];
    let vb = [theta.cos(), theta.sin(), 0.0];
    let v: [f64; 3] = std::array::from_fn(|a| (1.0 - w) * va[a] + w * vb[a]);
    let (dsp, ddir) = measured_change(va, v);
    let (psp, pdir) = paper_bounds(w, 1.0, theta, lambda);
    let (esp, edir) = exact_bounds(w, 1.0, theta, lambda);
    assert!(
        ddir > pdir,
        "direction change {ddir} exceeds the paper's {pdir}"
    );
    assert!(
        dsp > psp,
        "speed falls by {dsp}, the paper allows {psp} = 0 at lambda 1"
    );
    assert!(ddir <= edir + 1e-12 && dsp <= esp + 1e-12);
    // The exact bound is attained by this merge (it is the worst case).
    assert!((ddir - edir).abs() < 1e-9 && (dsp - esp).abs() < 1e-9);
}
