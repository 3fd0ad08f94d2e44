//! Colliders: no particle is ever inside one after a step, whatever the cluster's size, speed
//! or direction (proptest over the three shapes and both motion models), clusters that hit one
//! dissolve and re-merge after leaving, no particle is lost, and `slod run cones` reports no
//! penetration.

mod common;

use glam::Vec3;
use proptest::prelude::*;
use proptest::test_runner::FileFailurePersistence;
use slod::collider::{penetrations, Collider, Shape};
use slod::dynamics::field::FieldForces;
use slod::motion::{MotionModel, SplitRule};
use slod::prelude::*;
use slod::store::ParticleInit;

fn shape(kind: u8) -> Shape {
    match kind {
        0 => Shape::Plane {
            point: Vec3::new(0.0, -1.0, 0.0),
            normal: Vec3::new(0.2, 1.0, 0.1),
        },
        1 => Shape::Sphere {
            centre: Vec3::ZERO,
            radius: 0.8,
        },
        _ => Shape::Cone {
            apex: Vec3::new(0.0, 0.8, 0.0),
            axis: Vec3::NEG_Y,
            half_angle: 0.6,
            height: 1.6,
        },
    }
}

/// One background ROI of large clusters and one collider; gravity only (drag with the linear
/// model's second shape when `drag`).
fn scene(kind: u8, model: MotionModel, drag: bool) -> Scene {
    let grid = Aabb::new(Vec3::splat(-6.0), Vec3::splat(6.0));
    let params = RoiParams {
        cell_size: 1.0,
        ..RoiParams::new(64, 0.5, 1.0, 2.0).unwrap()
    };
    Scene {
        forces: FieldForces::new(Vec3::new(0.0, -9.81, 0.0), drag.then_some(0.05), None).unwrap(),
        emitters: Vec::new(),
        floor: None,
        rois: vec![Roi::new("background", Region::Everywhere { grid }, params).unwrap()],
        dt: 1.0 / 60.0,
        topdown_every: 4,
        model,
        split_rule: SplitRule::default(),
        colliders: vec![Collider::new(shape(kind), 0.5, 0.2).unwrap()],
    }
}

proptest! {
    // Failing cases are saved next to this file (tests/*.proptest-regressions, kept in git)
    // and run first from then on.
    #![proptest_config(ProptestConfig {
        cases: 48,
        failure_persistence: Some(Box::new(FileFailurePersistence::WithSource("proptest-regressions"))),
        ..ProptestConfig::default()
    })]
    #[test]
    fn no_particle_is_ever_inside_a_collider(
        kind in 0u8..3,
        linear in any::<bool>(),
        from in prop::array::uniform3(-1.0f32..1.0),
        speed in 1.0f32..40.0,
        n in 2usize..40,
        spread in 0.01f32..0.3,
    ) {
        let model = if linear { MotionModel::Linear } else { MotionModel::Rigid };
        let sc = scene(kind, model, linear);
        let mut sim = common::fixed(&sc);
        // A swarm about 2.5 m out along `from` (at a grid cell's centre, so that it starts as
        // one cluster), all moving at `speed` (up to 0.67 m a step, almost the sphere's radius)
        // straight at a point inside the solid, so that fast swarms must cross its surface.
        let dir = Vec3::from(from).try_normalize().unwrap_or(Vec3::Y);
        let centre = (dir * 2.5).floor() + Vec3::splat(0.5);
        let target = if kind == 0 { Vec3::new(0.0, -1.5, 0.0) } else { Vec3::ZERO };
        let dir = (centre - target).normalize();
        for i in 0..n {
            let f = i as f32;
            let o = Vec3::new((f * 1.7).sin(), (f * 2.3).cos(), (f * 0.7).sin()) * spread;
            sim.spawn(&ParticleInit {
                pos: centre + o,
                vel: -dir * speed,
                mass: 1.0,
                death_time: f32::INFINITY,
            }).unwrap();
        }
        prop_assert!(sim.clusters() < n, "the swarm starts clustered");
        let mut pos = [Vec::new(), Vec::new(), Vec::new()];
        let mut hits = 0;
        for step in 0..60 {
            sim.advance().unwrap();
            hits += sim.collisions();
            sim.positions_axes(&mut pos);
            prop_assert_eq!(penetrations(&sc.colliders, &pos), 0, "step {}", step);
            prop_assert_eq!(sim.particles(), n);
        }
        sim.check_invariants().unwrap();
        // Fast swarms reach the collider within the second (slow ones may fall short).
        prop_assert!(speed < 8.0 || hits > 0, "no collision at speed {}", speed);
    }
}

#[test]
fn clusters_dissolve_on_a_collider_and_merge_again_after_leaving() {
    // A swarm falls on the tilted plane, bounces (restitution 0.5) and falls again; between
    // bounces its members merge again.
    let sc = scene(0, MotionModel::Rigid, false);
    let mut sim = common::fixed(&sc);
    for i in 0..32 {
        let f = i as f32;
        sim.spawn(&ParticleInit {
            pos: Vec3::new(
                0.5 + 0.1 * (f * 1.3).sin(),
                1.5 + 0.1 * (f * 0.7).cos(),
                0.5 + 0.1 * f.sin(),
            ),
            vel: Vec3::new(0.5, 0.0, 0.0),
            mass: 1.0,
            death_time: f32::INFINITY,
        })
        .unwrap();
    }
    let start = sim.clusters();
    let (mut dissolved, mut fewest_after) = (0, usize::MAX);
    for _ in 0..120 {
        sim.advance().unwrap();
        dissolved += sim.collisions();
        if dissolved > 0 {
            fewest_after = fewest_after.min(sim.clusters());
        }
    }
    assert!(start < 8, "the swarm starts clustered: {start} clusters");
    assert!(dissolved > 0, "the swarm hit the plane");
    assert!(
        fewest_after < 32,
        "after the bounce some members merged again"
    );
    assert_eq!(sim.particles(), 32);
    sim.check_invariants().unwrap();
}

#[test]
fn bad_colliders_are_errors() {
    let sphere = |r| Shape::Sphere {
        centre: Vec3::ZERO,
        radius: r,
    };
    assert!(Collider::new(sphere(0.0), 0.5, 0.5).is_err());
    assert!(Collider::new(sphere(f32::NAN), 0.5, 0.5).is_err());
    assert!(Collider::new(sphere(1.0), 1.5, 0.5).is_err());
    assert!(Collider::new(sphere(1.0), 0.5, -0.1).is_err());
    let plane = Shape::Plane {
        point: Vec3::ZERO,
        normal: Vec3::ZERO,
    };
    assert!(Collider::new(plane, 0.5, 0.5).is_err());
    let cone = |a| Shape::Cone {
        apex: Vec3::ZERO,
        axis: Vec3::NEG_Y,
        half_angle: a,
        height: 1.0,
    };
    assert!(Collider::new(cone(0.0), 0.5, 0.5).is_err());
    assert!(Collider::new(cone(1.6), 0.5, 0.5).is_err());
    assert!(Collider::new(cone(0.5), 0.5, 0.5).is_ok());
}

#[test]
fn slod_run_cones_reports_no_penetration() {
    let path = std::env::temp_dir().join(format!("slod-cones-{}.json", std::process::id()));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_slod"))
        .args([
            "run",
            "cones",
            "--seconds",
            "4",
            "--max-cluster",
            "16",
            "--model",
            "rigid",
        ])
        .arg("--json")
        .arg(&path)
        .output()
        .expect("the slod program runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let _ = std::fs::remove_file(&path);
    let frames = v.as_array().unwrap();
    assert_eq!(frames.len(), 240);
    assert!(frames.iter().all(|f| f["penetrations"] == 0));
    // The streams reached the cones within the 4 s.
    assert!(frames.last().unwrap()["particles"].as_u64() > Some(1_000));
}

/// In the storm's turbulent wind, linear clusters that reach the floor become floor groups
/// (`src/system/floor_groups.rs`), whose members are resolved against colliders one by one
/// like any loose particle: with solids standing on the floor no particle is ever inside one,
/// and none is lost.
#[test]
fn floor_groups_never_enter_a_collider() {
    let mut scene = common::storm_with(32, MotionModel::Linear);
    // Three spheres half sunk in the floor and a cone, under the snowfall.
    scene.colliders = [-30.0f32, 0.0, 30.0]
        .iter()
        .map(|&x| {
            let shape = Shape::Sphere {
                centre: Vec3::new(x, 0.0, 0.0),
                radius: 2.5,
            };
            Collider::new(shape, 0.2, 0.5).unwrap()
        })
        .chain(std::iter::once(
            Collider::new(
                Shape::Cone {
                    apex: Vec3::new(15.0, 3.0, 2.0),
                    axis: Vec3::NEG_Y,
                    half_angle: 0.7,
                    height: 3.0,
                },
                0.2,
                0.5,
            )
            .unwrap(),
        ))
        .collect();
    let mut sim = common::fixed(&scene);
    let mut pos = [Vec::new(), Vec::new(), Vec::new()];
    let (mut grouped, mut hits) = (0, 0);
    for step in 0..900 {
        sim.advance().unwrap();
        grouped = grouped.max(sim.floor_grouped());
        hits += sim.collisions();
        sim.positions_axes(&mut pos);
        assert_eq!(penetrations(&scene.colliders, &pos), 0, "step {step}");
        assert_eq!(pos[0].len(), sim.particles());
    }
    sim.check_invariants().unwrap();
    assert!(grouped > 0, "no floor group formed");
    assert!(hits > 0, "the snow never reached a collider");
}
