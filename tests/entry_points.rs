//! Every public entry point, called with bad input, on all four engines: each call returns an
//! error whose message names the bad value (or the thing that is wrong), none panics, and a
//! refused call changes nothing (the clock, the particle count and the next id stay).

use glam::{DVec3, Vec3};
use slod::dynamics::field::FieldForces;
use slod::dynamics::gravity::{BarnesHut, DirectSum, Gravity};
use slod::governor::Settings;
use slod::motion::MotionModel;
use slod::prelude::*;
use slod::scene::galaxy::{galaxy, GalaxyConfig};
use slod::scene::plummer::{plummer, PlummerConfig};
use slod::view::Camera;
use std::fmt::Debug;

/// `r` is an error whose message holds every one of `words`.
#[track_caller]
fn refused<T: Debug>(r: slod::Result<T>, words: &[&str]) {
    match r {
        Ok(v) => panic!("accepted {v:?}, expected an error naming {words:?}"),
        Err(e) => {
            let msg = e.to_string();
            for w in words {
                assert!(msg.contains(w), "{msg:?} does not name {w:?}");
            }
        }
    }
}

fn field_scene() -> Scene {
    fountain(&FountainConfig::default()).unwrap()
}

fn nbody_scene() -> NbodyScene {
    plummer(&PlummerConfig {
        bodies: 300,
        ..Default::default()
    })
    .unwrap()
}

fn bh() -> Gravity {
    Gravity::BarnesHut(BarnesHut::new(0.5, 0.01).unwrap())
}

/// The trait's calls with bad input, on any engine that has run a few steps.
/// `cone_roi`: an ROI that may be a cone (not the background), where the engine has one.
fn trait_calls_refuse_bad_input<S: Simulation>(
    sim: &mut S,
    f32_engine: bool,
    cone_roi: Option<usize>,
) {
    for _ in 0..5 {
        sim.advance().unwrap();
    }
    let state = |s: &S| (s.time(), s.particles(), s.next_id());
    let before = state(sim);
    for dt in [0.0, -0.01, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        refused(sim.step(dt), &["dt", &format!("{dt}")]);
    }
    if f32_engine {
        // Fine in f64, 0 or ∞ in the f32 the field engines step in.
        refused(sim.step(1e-50), &["dt", "f32"]);
        refused(sim.step(1e300), &["dt", "f32"]);
    }
    assert_eq!(state(sim), before, "a refused step changes nothing");
    let gone = ParticleId::from_raw(u64::MAX - 1);
    let named = format!("{gone}");
    refused(sim.get(gone), &["no live particle", &named]);
    refused(sim.set(gone, Vec3::ZERO, Vec3::ZERO), &[&named]);
    refused(sim.kill(gone), &[&named]);
    let mut p = Particles::default();
    sim.snapshot(&mut p);
    let live = p.id[0];
    refused(
        sim.set(live, Vec3::new(f32::NAN, 0.0, 0.0), Vec3::ZERO),
        &["position"],
    );
    refused(
        sim.set(live, Vec3::ZERO, Vec3::splat(f32::INFINITY)),
        &["velocity"],
    );
    let empty = Region::Everywhere {
        grid: Aabb::new(Vec3::ONE, Vec3::ZERO),
    };
    refused(sim.set_roi_region(0, empty), &["empty"]);
    let r = cone_roi.unwrap_or(0);
    let nan_cone = Region::Cone {
        apex: Vec3::splat(f32::NAN),
        axis: Vec3::X,
        cos_half: 0.5,
        near: 0.1,
        far: 5.0,
        grid: Aabb::new(Vec3::ZERO, Vec3::ONE),
    };
    if cone_roi.is_some() {
        refused(sim.set_roi_region(r, nan_cone), &["cone apex"]);
    }
    let wide_cone = Region::Cone {
        apex: Vec3::ZERO,
        axis: Vec3::X,
        cos_half: 2.0,
        near: 0.1,
        far: 5.0,
        grid: Aabb::new(Vec3::ZERO, Vec3::ONE),
    };
    if cone_roi.is_some() {
        refused(sim.set_roi_region(r, wide_cone), &["cos_half", "2"]);
    }
    assert_eq!(state(sim), before, "refused calls change nothing");
    sim.advance().unwrap();
}

#[test]
fn the_trait_refuses_bad_input_on_every_engine() {
    let (field, nbody) = (field_scene(), nbody_scene());
    trait_calls_refuse_bad_input(&mut SlodSim::new(&field).unwrap(), true, Some(0));
    trait_calls_refuse_bad_input(&mut BaselineSim::new(&field).unwrap(), true, Some(0));
    // The N-body scene's one ROI is the background: no cone may replace it.
    trait_calls_refuse_bad_input(&mut SlodNbody::new(&nbody, bh()).unwrap(), false, None);
    trait_calls_refuse_bad_input(&mut NbodyBaseline::new(&nbody, bh()).unwrap(), false, None);
}

#[test]
fn slod_engines_refuse_rois_that_do_not_exist_and_a_lost_background() {
    let mut field = SlodSim::new(&field_scene()).unwrap();
    let mut nbody = SlodNbody::new(&nbody_scene(), bh()).unwrap();
    let b = Region::Box(Aabb::around(Vec3::ZERO, 1.0));
    refused(field.set_roi_region(99, b), &["index 99"]);
    refused(nbody.set_roi_region(99, b), &["index 99"]);
    let last = field.tree().rois().len() - 1;
    refused(field.set_roi_region(last, b), &["background"]);
    refused(nbody.set_roi_region(0, b), &["background"]);
}

#[test]
fn field_scenes_with_bad_settings_are_refused_by_both_engines() {
    let bad: Vec<(Scene, &[&str])> = vec![
        (
            Scene {
                dt: 0.0,
                ..field_scene()
            },
            &["dt", "0"],
        ),
        (
            Scene {
                dt: -0.01,
                ..field_scene()
            },
            &["dt", "-0.01"],
        ),
        (
            Scene {
                dt: f32::NAN,
                ..field_scene()
            },
            &["dt", "NaN"],
        ),
        (
            Scene {
                dt: f32::INFINITY,
                ..field_scene()
            },
            &["dt", "inf"],
        ),
        (
            Scene {
                floor: Some(f32::NAN),
                ..field_scene()
            },
            &["floor", "NaN"],
        ),
        (
            Scene {
                topdown_every: 0,
                ..field_scene()
            },
            &["topdown_every"],
        ),
        (
            Scene {
                rois: Vec::new(),
                ..field_scene()
            },
            &["background"],
        ),
        (
            Scene {
                forces: FieldForces {
                    drag: Some(-1.0),
                    ..field_scene().forces
                },
                ..field_scene()
            },
            &["drag", "-1"],
        ),
    ];
    for (scene, words) in &bad {
        refused(SlodSim::new(scene), words);
        refused(BaselineSim::new(scene), words);
    }
    let forces = field_scene().forces;
    refused(Scene::builder(1.0 / 60.0, forces).build(), &["background"]);
    refused(Scene::builder(0.0, forces).build(), &["dt"]);
}

#[test]
fn nbody_scenes_with_bad_settings_or_bodies_are_refused_by_both_engines() {
    let body = |pos: DVec3, mass: f64| Body {
        pos,
        vel: DVec3::ZERO,
        mass,
    };
    let with = |b: Body| {
        let mut s = nbody_scene();
        s.bodies[7] = b;
        s
    };
    let bad: Vec<(NbodyScene, &[&str])> = vec![
        (
            NbodyScene {
                dt: 0.0,
                ..nbody_scene()
            },
            &["dt", "0"],
        ),
        (
            NbodyScene {
                dt: f64::NAN,
                ..nbody_scene()
            },
            &["dt", "NaN"],
        ),
        (
            NbodyScene {
                softening: -1.0,
                ..nbody_scene()
            },
            &["softening", "-1"],
        ),
        (
            NbodyScene {
                near_every: 0,
                ..nbody_scene()
            },
            &["near_every", "0"],
        ),
        (
            with(body(DVec3::new(0.0, f64::NAN, 0.0), 1.0)),
            &["body position", "y"],
        ),
        (with(body(DVec3::ZERO, -1.0)), &["body mass", "-1"]),
        (with(body(DVec3::ZERO, 1e300)), &["body mass"]),
    ];
    for (scene, words) in &bad {
        refused(SlodNbody::new(scene, bh()), words);
        refused(NbodyBaseline::new(scene, bh()), words);
    }
    let partitioned = NbodyScene {
        heavy_rois: 5,
        ..nbody_scene()
    };
    refused(SlodNbody::new(&partitioned, bh()), &["index 5"]);
    refused(BarnesHut::new(f64::NAN, 0.01), &["NaN"]);
    refused(DirectSum::new(-1.0), &["-1"]);
}

#[test]
fn absurd_counts_are_refused_before_allocating_with_the_size_named() {
    let huge = GalaxyConfig {
        stars: 99_999_999_999_999,
        ..Default::default()
    };
    refused(galaxy(&huge), &["stars", "99999999999999"]);
    let huge = PlummerConfig {
        bodies: usize::MAX,
        ..Default::default()
    };
    refused(plummer(&huge), &["bodies", "MAX_BODIES"]);
    refused(
        plummer(&PlummerConfig {
            bodies: 0,
            ..Default::default()
        }),
        &["bodies"],
    );
    refused(
        galaxy(&GalaxyConfig {
            stars: 0,
            ..Default::default()
        }),
        &["stars"],
    );
}

#[test]
fn the_field_slod_engine_refuses_bad_emitters_forces_params_cameras_and_governors() {
    let mut sim = SlodSim::new(&field_scene()).unwrap();
    for _ in 0..5 {
        sim.advance().unwrap();
    }
    let before = (sim.time(), sim.particles(), sim.next_id());
    let spec = sim.emitters()[0].spec();
    refused(sim.set_emitter(9, spec, None), &["emitter", "9"]);
    refused(
        sim.set_emitter(0, EmitterSpec { rate: -1.0, ..spec }, Some(0)),
        &["rate", "-1"],
    );
    refused(sim.set_emitter(0, spec, Some(42)), &["index 42"]);
    refused(
        sim.set_forces(FieldForces {
            drag: Some(f32::NAN),
            ..sim.forces()
        }),
        &["drag"],
    );
    let p = sim.roi_params(0).unwrap();
    refused(sim.roi_params(42), &["index 42"]);
    refused(sim.set_roi_params(42, p), &["index 42"]);
    refused(
        sim.set_roi_params(
            0,
            RoiParams {
                max_cluster: 0,
                ..p
            },
        ),
        &["maximum cluster size", "0"],
    );
    refused(
        sim.set_roi_params(0, RoiParams { lambda: 0.5, ..p }),
        &["lambda", "0.5"],
    );
    let cam = Camera::new(Vec3::new(0.0, 2.0, 10.0), Vec3::ZERO, 0.8, 1.5, 0.1, 30.0).unwrap();
    refused(sim.set_camera(40, &cam), &["index"]);
    let base: Vec<RoiParams> = (0..sim.tree().rois().len())
        .map(|r| sim.roi_params(r).unwrap())
        .collect();
    let settings = Settings {
        max_cluster: vec![0; base.len()],
        breadth_scale: 1.0,
    };
    refused(
        sim.apply_governor(&base, &settings),
        &["maximum cluster size"],
    );
    let settings = Settings {
        max_cluster: vec![8; base.len()],
        breadth_scale: f64::NAN,
    };
    refused(sim.apply_governor(&base, &settings), &["NaN"]);
    refused(
        sim.spawn(&ParticleInit {
            pos: Vec3::ZERO,
            vel: Vec3::ZERO,
            mass: -2.0,
            death_time: 1.0,
        }),
        &["mass", "-2"],
    );
    assert_eq!((sim.time(), sim.particles(), sim.next_id()), before);
    sim.check_invariants().unwrap();
}

#[test]
fn emitters_name_every_bad_field() {
    let ok = field_scene().emitters[0].spec();
    let cases: [(EmitterSpec, &[&str]); 11] = [
        (
            EmitterSpec {
                position: Vec3::splat(f32::NAN),
                ..ok
            },
            &["emitter position"],
        ),
        (
            EmitterSpec {
                direction: Vec3::ZERO,
                ..ok
            },
            &["direction"],
        ),
        (EmitterSpec { spread: 4.0, ..ok }, &["spread", "4"]),
        (EmitterSpec { speed: -1.0, ..ok }, &["speed", "-1"]),
        (
            EmitterSpec {
                speed_jitter: 1.0,
                ..ok
            },
            &["speed_jitter", "1"],
        ),
        (
            EmitterSpec {
                rate: f32::NAN,
                ..ok
            },
            &["rate", "NaN"],
        ),
        (
            EmitterSpec {
                lifetime: 0.0,
                ..ok
            },
            &["lifetime", "0"],
        ),
        (
            EmitterSpec {
                lifetime_jitter: -0.1,
                ..ok
            },
            &["lifetime_jitter", "-0.1"],
        ),
        (EmitterSpec { mass: -1.0, ..ok }, &["mass", "-1"]),
        (
            EmitterSpec {
                mass: f32::INFINITY,
                ..ok
            },
            &["emitter mass"],
        ),
        (
            EmitterSpec {
                start: f64::NAN,
                ..ok
            },
            &["start", "NaN"],
        ),
    ];
    for (spec, words) in cases {
        refused(Emitter::new(spec, 1), words);
        let mut e = Emitter::new(ok, 1).unwrap();
        refused(e.set_spec(spec), words);
        assert_eq!(e.spec(), Emitter::new(ok, 1).unwrap().spec(), "unchanged");
    }
}

#[test]
fn garbage_snapshots_are_errors_on_every_engine() {
    for bytes in [&b""[..], b"not a snapshot at all", &[0xff; 64][..]] {
        refused(SlodSim::load(bytes), &["snapshot"]);
        refused(BaselineSim::load(bytes), &["snapshot"]);
        refused(SlodNbody::load(bytes), &["snapshot"]);
        refused(NbodyBaseline::load(bytes), &["snapshot"]);
    }
    // A field snapshot is not an N-body one.
    let mut buf = Vec::new();
    SlodSim::new(&field_scene())
        .unwrap()
        .save(&mut buf)
        .unwrap();
    refused(SlodNbody::load(&buf[..]), &["snapshot"]);
}

#[test]
fn bad_choices_and_cameras_are_named() {
    refused("huge".parse::<Scale>(), &["huge"]);
    refused("spiral".parse::<CameraPath>(), &["spiral"]);
    refused("fast".parse::<MotionModel>(), &["fast"]);
    refused(
        Camera::new(Vec3::ZERO, Vec3::ZERO, 0.8, 1.5, 0.1, 30.0),
        &["camera"],
    );
    refused(
        Camera::new(Vec3::Z, Vec3::ZERO, 0.0, 1.5, 0.1, 30.0),
        &["fov_y"],
    );
    refused(
        Camera::new(Vec3::Z, Vec3::ZERO, 0.8, f32::NAN, 0.1, 30.0),
        &["aspect"],
    );
}
