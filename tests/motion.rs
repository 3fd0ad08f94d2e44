//! The linear motion model against its oracles: Φ against finite differences of the integrator
//! itself, a ballistic spray clustered at any size against the unclustered one, the fountain
//! with drag and wind against the baseline (and against the rigid model), and the hard cases
//! (stiff drag, a scene far from the origin).

mod common;

use common::{fountain_with, snapshot};
use glam::Vec3;
use slod::dynamics::field::{FieldForces, Wind};
use slod::metrics::position_error;
use slod::motion::{flow, MotionModel};
use slod::prelude::*;

/// The fountain's forces: gravity, quadratic drag, a wind that grows with height.
fn fountain_forces(drag: f32) -> FieldForces {
    FieldForces::new(
        Vec3::new(0.0, -9.81, 0.0),
        Some(drag),
        Some(Wind {
            base: Vec3::new(0.4, 0.0, 0.15),
            shear: Vec3::new(0.12, 0.0, 0.0),
        }),
    )
    .unwrap()
}

/// The state after `steps` steps of the baseline's integrator (in f64).
fn integrate(forces: &FieldForces, p: [f64; 3], v: [f64; 3], dt: f64, steps: usize) -> [f64; 6] {
    let k = forces.kernel::<f64>();
    let (mut p, mut v) = (p, v);
    for _ in 0..steps {
        match forces.shape() {
            (true, true) => k.advance::<true, true>(&mut p, &mut v, dt),
            (true, false) => k.advance::<true, false>(&mut p, &mut v, dt),
            _ => k.advance::<false, false>(&mut p, &mut v, dt),
        }
    }
    [p[0], p[1], p[2], v[0], v[1], v[2]]
}

/// Largest |Φ − finite-difference Jacobian| over all 36 entries, and the largest entry.
fn phi_against_finite_differences(forces: &FieldForces, steps: usize) -> (f64, f64) {
    let (p, v, dt) = ([0.3, 2.0, -0.1], [2.0, 8.0, 0.5], 1.0 / 60.0);
    let phi = flow(forces, p, v, dt, steps);
    let x0 = integrate(forces, p, v, dt, steps);
    let eps = 1e-6;
    let (mut worst, mut largest) = (0.0f64, 0.0f64);
    for j in 0..6 {
        let (mut pe, mut ve) = (p, v);
        if j < 3 {
            pe[j] += eps;
        } else {
            ve[j - 3] += eps;
        }
        let xe = integrate(forces, pe, ve, dt, steps);
        for r in 0..6 {
            let fd = (xe[r] - x0[r]) / eps;
            let entry = phi.row(r)[j];
            worst = worst.max((fd - entry).abs());
            largest = largest.max(entry.abs());
        }
    }
    (worst, largest)
}

#[test]
fn phi_agrees_with_finite_differences_of_the_integrator() {
    // Two seconds of the fountain's forces: Φ is accumulated in f32 from f32 Jacobians, the
    // finite differences are f64 with a 1e-6 step, so they agree to about 1e-5 of the
    // largest entry (which is ~2, the velocity-to-position block after 2 s).
    for (forces, what) in [
        (fountain_forces(0.03), "drag and wind shear"),
        (
            FieldForces::new(Vec3::new(0.0, -9.81, 0.0), Some(0.03), None).unwrap(),
            "drag",
        ),
        (
            FieldForces::new(Vec3::new(0.0, -9.81, 0.0), None, None).unwrap(),
            "gravity",
        ),
    ] {
        let (worst, largest) = phi_against_finite_differences(&forces, 120);
        println!(
            "{what}: largest |Φ - finite differences| {worst:.2e} (largest entry {largest:.2})"
        );
        assert!(worst < 1e-4 * largest.max(1.0), "{what}: {worst:e}");
    }
}

#[test]
fn stiff_drag_keeps_phi_finite_and_contracting() {
    // k·|u|·dt ≈ 1 at the launch speed: the linearly implicit step stays stable, and so
    // does its Jacobian (velocity deviations can only shrink towards the wind's).
    let forces = fountain_forces(6.0);
    let (worst, largest) = phi_against_finite_differences(&forces, 120);
    println!(
        "stiff drag: largest |Φ - finite differences| {worst:.2e} (largest entry {largest:.2})"
    );
    assert!(worst.is_finite() && largest.is_finite());
    assert!(worst < 1e-4 * largest.max(1.0), "{worst:e}");
    let phi = flow(&forces, [0.0; 3], [2.0, 8.0, 0.5], 1.0 / 60.0, 120);
    let vv: f64 = phi.v.iter().flatten().map(|x| x.abs()).fold(0.0, f64::max);
    assert!(vv <= 1.0 + 1e-6, "velocity deviations grew: {vv}");
}

/// SLOD's and the baseline's positions after `steps`, as a relative position error.
fn slod_against_baseline(scene: &Scene, steps: usize) -> (f64, usize, usize) {
    let mut slod = common::fixed(scene);
    let mut base = BaselineSim::new(scene).unwrap();
    for _ in 0..steps {
        slod.advance().unwrap();
        base.advance().unwrap();
    }
    slod.check_invariants().unwrap();
    let (a, b) = (snapshot(&slod), snapshot(&base));
    let err = position_error(b.snapshot(), a.snapshot()).unwrap();
    (err, slod.clusters(), slod.particles())
}

#[test]
fn a_ballistic_spray_clustered_at_any_size_equals_the_unclustered_one() {
    for k in [1, 8, 64] {
        let mut scene = fountain_with(k, 3, MotionModel::Linear);
        scene.forces = FieldForces::new(Vec3::new(0.0, -9.81, 0.0), None, None).unwrap();
        let (err, bodies, particles) = slod_against_baseline(&scene, 240);
        println!("ballistic, max cluster {k}: {bodies} clusters for {particles} particles, relative position error {err:.2e}");
        assert!(k == 1 || bodies * 4 < particles, "the run clusters");
        // Rounding only: SLOD's centres are f64 and its offsets f32, the baseline's states f32.
        assert!(err < 1e-6, "max cluster {k}: {err:e}");
    }
}

#[test]
fn linear_clusters_follow_drag_and_wind_where_rigid_ones_do_not() {
    let linear = slod_against_baseline(&fountain_with(32, 4, MotionModel::Linear), 600);
    let rigid = slod_against_baseline(&fountain_with(32, 4, MotionModel::Rigid), 600);
    println!(
        "fountain, max cluster 32, 10 s: relative position error linear {:.2e} ({} clusters), rigid {:.2e} ({} clusters)",
        linear.0, linear.1, rigid.0, rigid.1
    );
    assert!(linear.1 * 4 < linear.2, "the linear run clusters");
    assert!(linear.0 < 1e-3, "linear: {:e}", linear.0);
    assert!(
        linear.0 * 20.0 < rigid.0,
        "linear {:e}, rigid {:e}",
        linear.0,
        rigid.0
    );
}

/// The fountain moved by `shift`: emitters, ROI boxes and the background grid.
fn shifted(mut scene: Scene, shift: Vec3) -> Scene {
    for e in &mut scene.emitters {
        let mut spec = e.spec();
        spec.position += shift;
        e.set_spec(spec).unwrap();
    }
    for r in &mut scene.rois {
        r.region = r.region.translated(shift);
    }
    scene
}

#[test]
fn a_fountain_a_million_metres_away_moves_as_the_one_at_the_origin() {
    let near = fountain_with(16, 6, MotionModel::Linear);
    let far = shifted(near.clone(), Vec3::new(1e6, 0.0, 0.0));
    let (mut a, mut b) = (common::fixed(&near), common::fixed(&far));
    for _ in 0..300 {
        a.advance().unwrap();
        b.advance().unwrap();
    }
    b.check_invariants().unwrap();
    // Member states in f64 (f32 extraction 10^6 m out has a 6 cm resolution): centres are
    // f64, offsets small, so far away the model keeps its accuracy.
    let states = |s: &SlodSim, dx: f64| {
        let mut st = ParticleStates::default();
        s.states(&mut st);
        let ids = common::snapshot(s).id;
        let mut v: Vec<(ParticleId, [f64; 3])> = (0..ids.len())
            .map(|i| {
                let p = [st.pos[0][i], st.pos[1][i], st.pos[2][i]];
                assert!(p.iter().all(|x| x.is_finite()));
                (ids[i], [p[0] - dx, p[1], p[2]])
            })
            .collect();
        v.sort_by_key(|e| e.0);
        v
    };
    let (pa, pb) = (states(&a, 0.0), states(&b, 1e6));
    let shared: Vec<f64> = pa
        .iter()
        .filter_map(|(id, p)| {
            let j = pb.binary_search_by_key(id, |e| e.0).ok()?;
            Some((0..3).map(|k| (p[k] - pb[j].1[k]).powi(2)).sum::<f64>())
        })
        .collect();
    assert!(
        shared.len() * 10 > pa.len() * 9,
        "most particles alive in both"
    );
    let rms = (shared.iter().sum::<f64>() / shared.len() as f64).sqrt();
    println!(
        "10^6 m out against the origin: RMS position difference {rms:.2e} m over {} particles",
        shared.len()
    );
    // Clustering decisions may differ (the grid is f32), so this is the model's error
    // (millimetres over a 14 m scene), not rounding; a blow-up would be metres.
    assert!(rms < 0.02, "{rms} m");
}
