//! Bad parameters give a typed error naming the bad value, never a panic or a silent NaN.

use glam::Vec3;
use slod::dynamics::field::FieldForces;
use slod::motion::{MotionModel, SplitRule};
use slod::prelude::*;

fn params() -> RoiParams {
    RoiParams::new(8, 0.5, 0.3, 1.2).unwrap()
}

fn sim() -> SlodSim {
    let grid = Aabb::new(Vec3::splat(-1.0), Vec3::splat(1.0));
    let scene = Scene {
        forces: FieldForces::new(Vec3::ZERO, None, None).unwrap(),
        emitters: vec![],
        floor: None,
        rois: vec![Roi::new("bg", Region::Everywhere { grid }, params()).unwrap()],
        dt: 0.01,
        topdown_every: 1,
        model: MotionModel::Linear,
        split_rule: SplitRule::Error,
        colliders: Vec::new(),
    };
    SlodSim::new(&scene).unwrap()
}

fn particle() -> ParticleInit {
    ParticleInit {
        pos: Vec3::ZERO,
        vel: Vec3::X,
        mass: 1.0,
        death_time: f32::INFINITY,
    }
}

#[test]
fn non_finite_positions_and_velocities_are_refused_by_name() {
    let mut s = sim();
    for (p, what, comp) in [
        (
            ParticleInit {
                pos: Vec3::new(f32::NAN, 0.0, 0.0),
                ..particle()
            },
            "particle position",
            "x",
        ),
        (
            ParticleInit {
                pos: Vec3::new(0.0, f32::INFINITY, 0.0),
                ..particle()
            },
            "particle position",
            "y",
        ),
        (
            ParticleInit {
                vel: Vec3::new(0.0, 0.0, f32::NEG_INFINITY),
                ..particle()
            },
            "particle velocity",
            "z",
        ),
    ] {
        match s.spawn(&p) {
            Err(SlodError::NonFinite {
                what: w,
                component: c,
                ..
            }) => assert_eq!((w, c), (what, comp)),
            other => panic!("expected NonFinite, got {other:?}"),
        }
    }
    assert_eq!(s.particles(), 0, "nothing was half-spawned");
}

#[test]
fn negative_mass_is_refused_with_its_value() {
    let err = sim()
        .spawn(&ParticleInit {
            mass: -2.0,
            ..particle()
        })
        .unwrap_err();
    assert_eq!(err, SlodError::NegativeMass(-2.0));
    assert!(err.to_string().contains("-2"));
}

#[test]
fn roi_parameters_out_of_domain_are_refused_by_name() {
    assert_eq!(
        RoiParams::new(0, 0.5, 0.3, 1.2).unwrap_err(),
        SlodError::ZeroMaxCluster(0)
    );
    assert_eq!(
        RoiParams::new(8, 0.0, 0.3, 1.2).unwrap_err(),
        SlodError::BadBreadth(0.0)
    );
    assert_eq!(
        RoiParams::new(8, -1.0, 0.3, 1.2).unwrap_err(),
        SlodError::BadBreadth(-1.0)
    );
    assert!(matches!(
        RoiParams::new(8, f32::NAN, 0.3, 1.2),
        Err(SlodError::BadBreadth(_))
    ));
    assert_eq!(
        RoiParams::new(8, 0.5, 0.0, 1.2).unwrap_err(),
        SlodError::ThetaOutOfRange(0.0)
    );
    assert_eq!(
        RoiParams::new(8, 0.5, 3.5, 1.2).unwrap_err(),
        SlodError::ThetaOutOfRange(3.5)
    );
    assert!(
        RoiParams::new(8, 0.5, std::f32::consts::PI, 1.2).is_ok(),
        "θ = π is allowed"
    );
    assert_eq!(
        RoiParams::new(8, 0.5, 0.3, 0.9).unwrap_err(),
        SlodError::LambdaBelowOne(0.9)
    );
    assert!(RoiParams::new(8, 0.5, 0.3, 1.0).is_ok(), "λ = 1 is allowed");
}

#[test]
fn empty_or_inverted_regions_are_refused() {
    for (min, max) in [
        (Vec3::ONE, Vec3::ONE),
        (Vec3::ONE, Vec3::ZERO),
        (Vec3::ZERO, Vec3::new(1.0, 1.0, f32::NAN)),
    ] {
        match Roi::new("r", Region::Box(Aabb::new(min, max)), params()) {
            Err(SlodError::EmptyRegion { name, .. }) => assert_eq!(name, "r"),
            other => panic!("expected EmptyRegion, got {other:?}"),
        }
    }
}

#[test]
fn bad_changes_to_a_running_tree_are_refused_and_change_nothing() {
    let mut s = sim();
    s.spawn(&particle()).unwrap();
    let bad = RoiParams {
        max_cluster: 0,
        ..params()
    };
    assert_eq!(
        s.set_roi_params(0, bad).unwrap_err(),
        SlodError::ZeroMaxCluster(0)
    );
    assert_eq!(
        s.set_roi_params(5, params()).unwrap_err(),
        SlodError::NoSuchRoi(5)
    );
    let empty = Region::Box(Aabb::new(Vec3::ONE, Vec3::ONE));
    assert_eq!(
        s.set_roi_region(0, empty).unwrap_err(),
        SlodError::NoBackground
    );
    s.check_invariants().unwrap();
    assert_eq!(s.particles(), 1);
}

#[test]
fn a_tree_without_background_and_a_huge_grid_are_refused() {
    let boxed = Roi::new("box", Region::Box(Aabb::around(Vec3::ZERO, 1.0)), params()).unwrap();
    assert_eq!(
        slod::tree::SlodTree::new(vec![boxed]).unwrap_err(),
        SlodError::NoBackground
    );
    let tiny = RoiParams::new(8, 1e-4, 0.3, 1.2).unwrap();
    let grid = Aabb::new(Vec3::splat(-10.0), Vec3::splat(10.0));
    // Refused where the ROI is made, before any tree (a scene file names its line).
    assert!(matches!(
        Roi::new("huge", Region::Everywhere { grid }, tiny),
        Err(SlodError::GridTooLarge { .. })
    ));
}

#[test]
fn bad_forces_and_scene_settings_are_refused() {
    assert!(matches!(
        FieldForces::new(Vec3::new(0.0, f32::NAN, 0.0), None, None),
        Err(SlodError::NonFinite {
            what: "gravity",
            ..
        })
    ));
    assert!(matches!(
        FieldForces::new(Vec3::ZERO, Some(-1.0), None),
        Err(SlodError::BadParameter { name: "drag", .. })
    ));
    let cfg = FountainConfig {
        max_cluster: 0,
        ..FountainConfig::default()
    };
    assert!(matches!(fountain(&cfg), Err(SlodError::ZeroMaxCluster(0))));
    let cfg = FountainConfig {
        theta: -0.1,
        ..FountainConfig::default()
    };
    assert!(matches!(fountain(&cfg), Err(SlodError::ThetaOutOfRange(_))));
    let cfg = FountainConfig {
        dt: 0.0,
        ..FountainConfig::default()
    };
    assert!(matches!(
        fountain(&cfg),
        Err(SlodError::BadParameter { name: "dt", .. })
    ));
    // A scene built by hand with a bad step: both engines refuse it.
    for dt in [0.0, -0.01, f32::NAN, f32::INFINITY] {
        let mut scene = fountain(&FountainConfig::default()).unwrap();
        scene.dt = dt;
        assert!(matches!(
            SlodSim::new(&scene),
            Err(SlodError::BadParameter { name: "dt", .. })
        ));
        assert!(matches!(
            BaselineSim::new(&scene),
            Err(SlodError::BadParameter { name: "dt", .. })
        ));
    }
    // Absurd body counts are refused by name before anything is allocated.
    let huge = slod::scene::galaxy::GalaxyConfig {
        stars: 99_999_999_999_999,
        ..Default::default()
    };
    assert!(matches!(
        slod::scene::galaxy::galaxy(&huge),
        Err(SlodError::BadParameter { name: "stars", .. })
    ));
    let huge = slod::scene::plummer::PlummerConfig {
        bodies: usize::MAX,
        ..Default::default()
    };
    assert!(matches!(
        slod::scene::plummer::plummer(&huge),
        Err(SlodError::BadParameter { name: "bodies", .. })
    ));
}

#[test]
fn hard_cases_stay_finite() {
    // Coincident particles, zero-mass tracers, a far-away particle, huge speeds.
    let mut s = sim();
    for _ in 0..200 {
        s.spawn(&ParticleInit {
            pos: Vec3::splat(0.5),
            vel: Vec3::Y,
            mass: 1.0,
            death_time: f32::INFINITY,
        })
        .unwrap();
    }
    for _ in 0..50 {
        s.spawn(&ParticleInit {
            pos: Vec3::splat(0.5),
            vel: Vec3::Y,
            mass: 0.0,
            death_time: f32::INFINITY,
        })
        .unwrap();
    }
    s.spawn(&ParticleInit {
        pos: Vec3::splat(1e6),
        vel: Vec3::X * 1e4,
        mass: 1.0,
        death_time: f32::INFINITY,
    })
    .unwrap();
    let p = RoiParams {
        max_cluster: 3,
        ..params()
    };
    s.set_roi_params(0, p).unwrap();
    let region = s.tree().rois()[0].roi.region;
    s.set_roi_region(0, region).unwrap();
    for _ in 0..100 {
        s.advance().unwrap();
    }
    s.check_invariants().unwrap();
    let mut out = [Vec::new(), Vec::new(), Vec::new()];
    s.positions_axes(&mut out);
    assert!(out.iter().flatten().all(|x| x.is_finite()));
    assert_eq!(s.particles(), 251);
    assert!((0..s.cluster_set().slots())
        .filter(|&c| s.cluster_set().is_alive(c as u32))
        .all(|c| s.cluster_set().size(c as u32) <= 3));
}

#[test]
fn particles_are_read_and_moved_by_id_and_unknown_ids_are_errors() {
    let mut s = sim();
    let ids: Vec<ParticleId> = (0..20)
        .map(|k| {
            s.spawn(&ParticleInit {
                pos: Vec3::new(0.01 * k as f32, 0.0, 0.0),
                ..particle()
            })
            .unwrap()
        })
        .collect();
    s.advance().unwrap();
    let n = s.particles();
    let (p, v) = s.get(ids[3]).unwrap();
    assert!(p.is_finite() && v.is_finite());
    s.set(ids[3], Vec3::new(1.5, 0.5, -0.5), Vec3::new(0.0, 2.0, 0.0))
        .unwrap();
    let (p, v) = s.get(ids[3]).unwrap();
    assert!((p - Vec3::new(1.5, 0.5, -0.5)).length() < 1e-6, "{p}");
    assert!((v - Vec3::new(0.0, 2.0, 0.0)).length() < 1e-6, "{v}");
    assert_eq!(s.particles(), n, "moved, not added or lost");
    s.check_invariants().unwrap();
    let gone = ParticleId::from_raw(999_999);
    assert_eq!(s.get(gone), Err(SlodError::NoSuchParticle(gone)));
    assert_eq!(
        s.set(gone, Vec3::ZERO, Vec3::ZERO),
        Err(SlodError::NoSuchParticle(gone))
    );
    assert!(s
        .set(ids[4], Vec3::new(f32::NAN, 0.0, 0.0), Vec3::ZERO)
        .is_err());
    assert!(s
        .set(ids[4], Vec3::ZERO, Vec3::splat(f32::INFINITY))
        .is_err());
    s.kill(ids[5]).unwrap();
    assert!(s.get(ids[5]).is_err(), "a killed particle is gone");
    s.check_invariants().unwrap();
}

#[test]
fn the_baseline_reads_moves_and_kills_by_id_too() {
    let scene = fountain(&FountainConfig::default()).unwrap();
    let mut b = BaselineSim::new(&scene).unwrap();
    let id = b.spawn(&particle()).unwrap();
    b.set(id, Vec3::new(0.5, 1.0, 0.0), Vec3::Y).unwrap();
    assert_eq!(b.get(id).unwrap(), (Vec3::new(0.5, 1.0, 0.0), Vec3::Y));
    assert!(b.set(id, Vec3::splat(f32::NAN), Vec3::Y).is_err());
    b.kill(id).unwrap();
    assert!(matches!(b.get(id), Err(SlodError::NoSuchParticle(_))));
    assert!(b.kill(id).is_err());
}
