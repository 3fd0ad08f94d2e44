//! The SLOD N-body engine against the no-SLOD run, the mass partition's bypass and
//! bookkeeping (thread-count determinism: tests/threads.rs).

use slod::dynamics::gravity::{BarnesHut, Gravity};
use slod::motion::MotionModel;
use slod::scene::galaxy::{galaxy, GalaxyConfig};
use slod::system::{
    NbodyBaseline, NbodyTimings, ParticleId, ParticleStates, Particles, Simulation, SlodNbody,
};

fn bh() -> Gravity {
    Gravity::BarnesHut(BarnesHut::new(0.5, 0.05).unwrap())
}

fn states(sim: &dyn Simulation<Timings = NbodyTimings>) -> ParticleStates {
    let mut s = ParticleStates::default();
    sim.states(&mut s);
    s
}

#[test]
fn with_every_cluster_one_particle_slod_equals_the_no_slod_galaxy() {
    let scene = galaxy(&GalaxyConfig {
        stars: 3_000,
        max_cluster: 1,
        heavy_max_cluster: 1,
        partition: false,
        ..Default::default()
    })
    .unwrap();
    let mut slod = SlodNbody::new(&scene, bh()).unwrap();
    let mut base = NbodyBaseline::new(&scene, bh()).unwrap();
    for _ in 0..100 {
        slod.advance().unwrap();
        base.advance().unwrap();
    }
    assert_eq!(slod.clusters(), 3_000);
    let (a, b) = (states(&slod), states(&base));
    let mut worst = 0.0f64;
    for ax in 0..3 {
        for i in 0..3_000 {
            worst = worst
                .max((a.pos[ax][i] - b.pos[ax][i]).abs())
                .max((a.vel[ax][i] - b.vel[ax][i]).abs());
        }
    }
    println!("max cluster 1 against no-SLOD after 100 steps: worst state difference {worst:.1e}");
    assert_eq!(worst, 0.0, "bit for bit");
    slod.check_invariants().unwrap();
}

/// Heavy clusters' accelerations keyed by their smallest member id.
fn heavy_accelerations(sim: &SlodNbody) -> Vec<(ParticleId, [f64; 3])> {
    let acc = sim.cluster_accelerations();
    let cl = sim.cluster_set();
    let mut snap = Particles::default();
    sim.snapshot(&mut snap);
    let mut first = std::collections::BTreeMap::new();
    for (&c, &id) in snap.owner.iter().zip(&snap.id) {
        let e = first.entry(c).or_insert(id);
        *e = (*e).min(id);
    }
    let mut out: Vec<(ParticleId, [f64; 3])> = cl
        .live_slots()
        .filter(|&c| cl.roi_of(c) < sim.heavy_rois())
        .map(|c| {
            let i = c as usize;
            (first[&c], [acc[0][i], acc[1][i], acc[2][i]])
        })
        .collect();
    out.sort_by_key(|e| e.0);
    out
}

#[test]
fn heavy_clusters_do_not_feel_the_light_stars() {
    let cfg = GalaxyConfig {
        stars: 4_000,
        max_cluster: 16,
        heavy_max_cluster: 2,
        bypass: true,
        ..Default::default()
    };
    let scene = galaxy(&cfg).unwrap();
    let (_, threshold) = cfg.masses();
    let mut moved = scene.clone();
    let mut light = 0;
    for (k, b) in moved.bodies.iter_mut().enumerate() {
        if b.mass < threshold {
            // Shift every light star: a different light tree, different light clusters.
            b.pos.x += 0.3 * ((k as f32) * 0.7).sin() as f64;
            b.pos.y -= 0.2;
            light += 1;
        }
    }
    assert!(light > 3_000);
    let a = SlodNbody::new(&scene, bh()).unwrap();
    let b = SlodNbody::new(&moved, bh()).unwrap();
    let (ha, hb) = (heavy_accelerations(&a), heavy_accelerations(&b));
    assert!(ha.len() > 100);
    assert_eq!(
        ha, hb,
        "heavy accelerations changed when only light stars moved"
    );
    // The light stars do feel the change (so the comparison above could have failed).
    let la: f64 = a.cluster_accelerations()[0].iter().map(|v| v.abs()).sum();
    let lb: f64 = b.cluster_accelerations()[0].iter().map(|v| v.abs()).sum();
    assert!((la - lb).abs() > 1e-6 * la);

    // Without the bypass, heavy clusters do feel them.
    let nb = |s: &slod::scene::NbodyScene| {
        SlodNbody::new(
            &slod::scene::NbodyScene {
                bypass: false,
                ..s.clone()
            },
            bh(),
        )
        .unwrap()
    };
    assert_ne!(
        heavy_accelerations(&nb(&scene)),
        heavy_accelerations(&nb(&moved))
    );
}

#[test]
fn slod_galaxy_keeps_every_star_and_its_mass_through_relocation() {
    for model in [MotionModel::Rigid, MotionModel::Linear] {
        let scene = galaxy(&GalaxyConfig {
            stars: 6_000,
            max_cluster: 64,
            heavy_max_cluster: 8,
            // Narrow clusters, so that shear stretches some past twice the breadth in a
            // time unit.
            breadth: Some(0.3),
            model,
            ..Default::default()
        })
        .unwrap();
        let m0: f64 = scene.bodies.iter().map(|b| b.mass).sum();
        let mut sim = SlodNbody::new(&scene, bh()).unwrap();
        let mut splits = 0;
        for _ in 0..100 {
            sim.advance().unwrap();
            splits += sim.splits();
        }
        sim.check_invariants().unwrap();
        let cl = sim.cluster_set();
        let m1: f64 = cl.live_slots().map(|c| cl.mass_of(c)).sum();
        assert!((m1 - m0).abs() <= 1e-9 * m0, "{model}");
        assert!(
            sim.tree().stats().relocations > 0,
            "{model}: clusters crossed cells"
        );
        // Linear clusters shear apart along their orbits and the extent rule halves them.
        assert_eq!(
            splits > 0,
            model == MotionModel::Linear,
            "{model}: {splits} splits"
        );
        let s = states(&sim);
        assert!(s.pos.iter().flatten().all(|v| v.is_finite()), "{model}");
        assert_eq!(s.mass.len(), 6_000);
    }
}

#[test]
fn a_saved_and_loaded_galaxy_resumes_bit_for_bit() {
    for model in [MotionModel::Rigid, MotionModel::Linear] {
        let scene = galaxy(&GalaxyConfig {
            stars: 3_000,
            max_cluster: 16,
            model,
            ..Default::default()
        })
        .unwrap();
        let mut straight = SlodNbody::new(&scene, bh()).unwrap();
        let mut first = SlodNbody::new(&scene, bh()).unwrap();
        for _ in 0..40 {
            straight.advance().unwrap();
            first.advance().unwrap();
        }
        let mut bytes = Vec::new();
        first.save(&mut bytes).unwrap();
        let mut resumed = SlodNbody::load(&bytes[..]).unwrap();
        for _ in 0..40 {
            straight.advance().unwrap();
            resumed.advance().unwrap();
        }
        let (a, b) = (states(&straight), states(&resumed));
        assert!(
            a.pos == b.pos && a.vel == b.vel,
            "{model}: 80 steps against 40 + save + load + 40"
        );
    }
}
