//! The linear motion model under self-gravity (`PhiShape::Tidal`): oracle tests against the
//! no-SLOD run, and the hard cases where a linear model can fail (a close encounter through a
//! cluster, a tight binary inside one, cold collapse through its bounce).

use glam::Vec3;
use slod::dynamics::gravity::{DirectSum, Gravity};
use slod::motion::MotionModel;
use slod::roi::{Aabb, Region, Roi, RoiParams};
use slod::scene::NbodyScene;
use slod::store::Body;
use slod::system::{NbodyBaseline, NbodyTimings, ParticleStates, Simulation, SlodNbody};

fn states(sim: &dyn Simulation<Timings = NbodyTimings>) -> ParticleStates {
    let mut s = ParticleStates::default();
    sim.states(&mut s);
    s
}

fn body(pos: [f32; 3], vel: [f32; 3], mass: f32) -> Body {
    Body {
        pos: Vec3::from(pos).as_dvec3(),
        vel: Vec3::from(vel).as_dvec3(),
        mass: f64::from(mass),
    }
}

/// One ROI over `-4..4`, clusters of up to `k`, breadth `breadth`.
fn scene(bodies: Vec<Body>, k: u32, breadth: f32, dt: f64, model: MotionModel) -> NbodyScene {
    let params = RoiParams {
        cell_size: breadth,
        ..RoiParams::new(k, breadth, 0.5, 1.5).unwrap()
    };
    let grid = Aabb::new(Vec3::splat(-4.0), Vec3::splat(4.0));
    NbodyScene {
        bodies,
        rois: vec![Roi::new("background", Region::Everywhere { grid }, params).unwrap()],
        heavy_rois: 0,
        bypass: false,
        dt,
        softening: 0.0,
        model,
        near_field: None,
        near_every: 1,
    }
}

fn direct() -> Gravity {
    Gravity::Direct(DirectSum::new(0.0).unwrap())
}

/// A unit mass at rest at the origin and a swarm of `n` test particles (mass 1e-12) on nearly
/// circular orbits at radius 1.25 (mid-cell), spread `spread` in position and velocity.
fn swarm(n: usize, spread: f32) -> Vec<Body> {
    let mut b = vec![body([0.0; 3], [0.0; 3], 1.0)];
    let vc = 1.25f32.sqrt().recip();
    for i in 0..n {
        let f = i as f32;
        let o = [(f * 1.7).sin(), (f * 2.3).cos(), (f * 0.9).sin()].map(|x| x * spread);
        let w = [(f * 3.1).cos(), (f * 1.3).sin(), (f * 2.9).cos()].map(|x| x * spread);
        b.push(body(
            [1.25 + o[0], 0.25 + o[1], 0.25 + o[2]],
            [w[0], vc + w[1], w[2]],
            1e-12,
        ));
    }
    b
}

/// Largest position difference between the SLOD and no-SLOD runs after `steps`.
fn worst_after(bodies: Vec<Body>, k: u32, model: MotionModel, steps: usize) -> (f64, usize) {
    let sc = scene(bodies, k, 0.5, 1e-3, model);
    let mut slod = SlodNbody::new(&sc, direct()).unwrap();
    let mut base = NbodyBaseline::new(&sc, direct()).unwrap();
    let clusters = slod.clusters();
    for _ in 0..steps {
        slod.advance().unwrap();
        base.advance().unwrap();
    }
    slod.check_invariants().unwrap();
    let (a, b) = (states(&slod), states(&base));
    let mut worst = 0.0f64;
    for ax in 0..3 {
        for i in 0..a.mass.len() {
            worst = worst.max((a.pos[ax][i] - b.pos[ax][i]).abs());
        }
    }
    (worst, clusters)
}

#[test]
fn a_linear_swarm_follows_its_members_orbits_to_second_order() {
    // A sixth of an orbit. The swarm forms one cluster (plus the central mass); rigid members
    // keep their offsets, linear members follow Φ, whose error is second order in the spread.
    let steps = 1_000;
    let (rigid, cr) = worst_after(swarm(16, 0.01), 32, MotionModel::Rigid, steps);
    let (linear, cl) = worst_after(swarm(16, 0.01), 32, MotionModel::Linear, steps);
    assert!(cr <= 3 && cl <= 3, "the swarm clusters: {cr} {cl}");
    // Rigid: the velocity spread (0.01) alone moves members 0.01 apart in one time unit.
    assert!(rigid > 3e-3, "rigid {rigid}");
    // Linear: second order, (0.01)² scale.
    assert!(linear < 3e-4, "linear {linear} rigid {rigid}");
    // Halving the spread quarters the linear error (second order), not halves it.
    let (half, _) = worst_after(swarm(16, 0.005), 32, MotionModel::Linear, steps);
    eprintln!("worst position error: rigid {rigid:.2e}, linear {linear:.2e}, linear at half the spread {half:.2e}");
    assert!(half < 0.35 * linear, "half {half} full {linear}");
}

/// Runs SLOD and the baseline side by side for `steps`; returns (worst position error against
/// the baseline, largest speed, splits, final relative energy drift of the SLOD run).
fn hard_case(
    sc: &NbodyScene,
    gravity: impl Fn() -> Gravity,
    steps: usize,
) -> (f64, f64, usize, f64) {
    let mut slod = SlodNbody::new(sc, gravity()).unwrap();
    let mut base = NbodyBaseline::new(sc, gravity()).unwrap();
    let e0 = states(&slod).total_energy(sc.softening).unwrap();
    let mut splits = 0;
    for _ in 0..steps {
        slod.advance().unwrap();
        base.advance().unwrap();
        splits += slod.splits();
    }
    slod.check_invariants().unwrap();
    let (a, b) = (states(&slod), states(&base));
    assert!(
        a.pos.iter().chain(&a.vel).flatten().all(|v| v.is_finite()),
        "{:?}: states stay finite",
        sc.model
    );
    let mut worst = 0.0f64;
    let mut vmax = 0.0f64;
    for i in 0..a.mass.len() {
        let d: f64 = (0..3).map(|ax| (a.pos[ax][i] - b.pos[ax][i]).powi(2)).sum();
        worst = worst.max(d.sqrt());
        let v: f64 = (0..3).map(|ax| a.vel[ax][i].powi(2)).sum();
        vmax = vmax.max(v.sqrt());
    }
    let e1 = a.total_energy(sc.softening).unwrap();
    (worst, vmax, splits, ((e1 - e0) / e0).abs())
}

fn soft_direct() -> Gravity {
    Gravity::Direct(DirectSum::new(0.01).unwrap())
}

#[test]
fn a_close_encounter_through_a_cluster_splits_it_and_stays_bounded() {
    // A swarm moving at unit speed along x, and a star of mass 0.05 crossing its path at
    // speed 3 along −y, through the swarm's centre at t ≈ 0.5: the tidal tensor at the centre
    // peaks at m/ε³ = 5·10⁴ for a moment.
    let bodies = swarm_and_star(24, 1e-9);
    let run = |model| {
        let mut sc = scene(bodies.clone(), 32, 0.5, 1e-3, model);
        sc.softening = 0.01;
        hard_case(&sc, soft_direct, 1_000)
    };
    let (rigid, rigid_v, _, _) = run(MotionModel::Rigid);
    let (linear, linear_v, splits, _) = run(MotionModel::Linear);
    eprintln!(
        "close encounter: worst position error rigid {rigid:.3e}, linear {linear:.3e} ({splits} \
         splits), top speed rigid {rigid_v:.2}, linear {linear_v:.2}"
    );
    // Φ grows fast; the extent rule halves the cluster rather than let it blow up, and the
    // members end no farther from the truth than rigid members do, at no wild speed.
    assert!(splits > 0, "the encounter splits the swarm");
    assert!(linear <= rigid, "linear {linear} rigid {rigid}");
    assert!(linear_v < 4.0, "top speed {linear_v}");
}

#[test]
fn a_tight_binary_inside_a_cluster_stays_finite() {
    // Two stars of mass 10⁻⁴, 0.01 apart on a circular mutual orbit (relative speed 0.14),
    // inside a swarm of test particles, all moving at unit speed: they cluster together, and
    // the binary's own pull is lost to the cluster (both models). The tidal tensor the
    // cluster's centre feels from the pair is smoothed over the cluster's radius.
    let mut bodies = swarm_at_rest(16, 0.03);
    let v = (2e-4f32 / 0.01).sqrt() / 2.0;
    bodies.push(body([0.255, 0.25, 0.25], [1.0, v, 0.0], 1e-4));
    bodies.push(body([0.245, 0.25, 0.25], [1.0, -v, 0.0], 1e-4));
    let run = |model| {
        let mut sc = scene(bodies.clone(), 32, 0.5, 1e-3, model);
        sc.softening = 0.001;
        hard_case(
            &sc,
            || Gravity::Direct(DirectSum::new(0.001).unwrap()),
            2_000,
        )
    };
    let (rigid, _, _, _) = run(MotionModel::Rigid);
    let (linear, vmax, splits, _) = run(MotionModel::Linear);
    eprintln!("tight binary: worst position error rigid {rigid:.3e}, linear {linear:.3e} ({splits} splits), top speed {vmax:.2}");
    assert!(
        linear <= 2.0 * rigid + 1e-3,
        "linear {linear} rigid {rigid}"
    );
    assert!(vmax < 2.0, "top speed {vmax}");
}

/// `n` test particles around (0.25, 0.25, 0.25) moving at unit speed along x, spread
/// `spread` in position and a fifth of that in velocity.
fn swarm_at_rest(n: usize, spread: f32) -> Vec<Body> {
    (0..n)
        .map(|i| {
            let f = i as f32;
            let o = [(f * 1.7).sin(), (f * 2.3).cos(), (f * 0.9).sin()].map(|x| x * spread);
            let w = [(f * 3.1).cos(), (f * 1.3).sin(), (f * 2.9).cos()].map(|x| x * spread * 0.2);
            body(
                [0.25 + o[0], 0.25 + o[1], 0.25 + o[2]],
                [1.0 + w[0], w[1], w[2]],
                1e-9,
            )
        })
        .collect()
}

#[test]
fn cold_collapse_of_a_plummer_sphere_passes_its_bounce() {
    // A Plummer sphere at rest collapses in about one time unit and bounces; Φ of clusters
    // near the centre grows fast and the clusters split. Two time units, 2,000 bodies.
    use slod::dynamics::gravity::BarnesHut;
    use slod::scene::plummer::{plummer, PlummerConfig};
    let run = |model| {
        let mut sc = plummer(&PlummerConfig {
            bodies: 2_000,
            max_cluster: 16,
            softening: 0.05,
            dt: 2e-3,
            model,
            ..Default::default()
        })
        .unwrap();
        for b in &mut sc.bodies {
            b.vel = glam::DVec3::ZERO;
        }
        let bh = || Gravity::BarnesHut(BarnesHut::new(0.5, 0.05).unwrap());
        hard_case(&sc, bh, 1_000)
    };
    let (_, _, _, rigid_drift) = run(MotionModel::Rigid);
    let (_, vmax, splits, drift) = run(MotionModel::Linear);
    eprintln!("cold collapse: energy drift rigid {rigid_drift:.3e}, linear {drift:.3e} ({splits} splits), top speed {vmax:.2}");
    assert!(splits > 0, "the collapse splits clusters");
    // Measured: rigid 1.09, linear 0.15 (clusters near the centre split as the density
    // rises, so the bounce is taken star by star where it matters).
    assert!(
        drift < 0.2 && drift < 0.25 * rigid_drift,
        "energy drift {drift}, rigid {rigid_drift}"
    );
    assert!(vmax < 20.0, "top speed {vmax}");
}

/// A heavy ROI (maximum cluster 1, masses above `threshold`) and a light one (clusters of up
/// to 32, breadth 0.5), direct summation with softening 0.01, heavy bodies feeling the light
/// ones (no bypass), the linear model, and the near field at `near`.
fn partitioned(bodies: Vec<Body>, threshold: f32, near: Option<f64>) -> NbodyScene {
    let params = |k| RoiParams {
        cell_size: 0.5,
        ..RoiParams::new(k, 0.5, 0.5, 1.5).unwrap()
    };
    let grid = Aabb::new(Vec3::splat(-4.0), Vec3::splat(4.0));
    let everywhere = Region::Everywhere { grid };
    let heavy = Roi::new("heavy", everywhere, params(1)).unwrap();
    let light = Roi::new("light", everywhere, params(32)).unwrap();
    NbodyScene {
        bodies,
        rois: vec![
            heavy.with_mass_band(threshold, f32::INFINITY).unwrap(),
            light.with_mass_band(0.0, threshold).unwrap(),
        ],
        heavy_rois: 1,
        bypass: false,
        dt: 1e-3,
        softening: 0.01,
        model: MotionModel::Linear,
        near_field: near,
        near_every: 1,
    }
}

/// A swarm of `n` light stars of mass `m` moving at unit speed along x, spread 0.05, and a
/// heavy star of mass 0.05 crossing its path at speed 3 along −y through its centre at t ≈ 0.5.
fn swarm_and_star(n: usize, m: f32) -> Vec<Body> {
    let mut bodies = Vec::new();
    for i in 0..n {
        let f = i as f32;
        let o = [(f * 1.7).sin(), (f * 2.3).cos(), (f * 0.9).sin()].map(|x| x * 0.05);
        let w = [(f * 3.1).cos(), (f * 1.3).sin(), (f * 2.9).cos()].map(|x| x * 0.01);
        bodies.push(body(
            [-0.25 + o[0], 0.25 + o[1], 0.25 + o[2]],
            [1.0 + w[0], w[1], w[2]],
            m,
        ));
    }
    bodies.push(body([0.25, 1.75, 0.25], [0.0, -3.0, 0.0], 0.05));
    bodies
}

/// Runs SLOD and direct summation on every star side by side for `steps`; returns the light
/// stars' RMS position error, the mean live clusters of the light band, and the SLOD run's
/// mean interactions a step.
fn light_error(sc: &NbodyScene, steps: usize) -> (f64, f64, f64) {
    let mut slod = SlodNbody::new(sc, soft_direct()).unwrap();
    let mut base = NbodyBaseline::new(sc, soft_direct()).unwrap();
    let (mut clusters, mut interactions) = (0.0, 0.0);
    for _ in 0..steps {
        slod.advance().unwrap();
        base.advance().unwrap();
        clusters += (slod.clusters() - 1) as f64;
        interactions += slod.counts().interactions as f64;
        slod.check_invariants().unwrap();
    }
    let (a, b) = (states(&slod), states(&base));
    let light: Vec<usize> = (0..a.mass.len()).filter(|&i| a.mass[i] < 0.01).collect();
    let sq: f64 = light
        .iter()
        .map(|&i| {
            (0..3)
                .map(|ax| (a.pos[ax][i] - b.pos[ax][i]).powi(2))
                .sum::<f64>()
        })
        .sum();
    let n = steps as f64;
    (
        (sq / light.len() as f64).sqrt(),
        clusters / n,
        interactions / n,
    )
}

#[test]
fn a_heavy_star_through_a_light_cluster_is_felt_exactly_not_split_on() {
    // The near field against the concentration rule (halve a cluster with a source inside),
    // through the passage and after it.
    let bodies = swarm_and_star(48, 1e-9);
    let (near, near_clusters, near_cost) =
        light_error(&partitioned(bodies.clone(), 1e-3, Some(3.0)), 1_000);
    let (split, split_clusters, split_cost) = light_error(&partitioned(bodies, 1e-3, None), 1_000);
    eprintln!(
        "heavy star through a light cluster: light RMS error near field {near:.3e} ({near_clusters:.1} \
         clusters, {near_cost:.0} interactions a step), splitting {split:.3e} ({split_clusters:.1} \
         clusters, {split_cost:.0})"
    );
    assert!(
        near_clusters < split_clusters,
        "the near field keeps the cluster whole"
    );
    assert!(near < split, "near field {near:e}, splitting {split:e}");
}

#[test]
fn a_near_field_on_a_cadence_stays_close_to_one_every_step() {
    // The same passage with each cluster's near field evaluated up to every 8 steps (the
    // impulse method, the interval chosen from the residual and the nearest perturber): the
    // star would move 0.024 in 8 steps, half the swarm's spread, the hardest case a cadence
    // meets.
    let bodies = swarm_and_star(48, 1e-9);
    let every_step = partitioned(bodies.clone(), 1e-3, Some(3.0));
    let cadence = NbodyScene {
        near_every: 8,
        ..every_step.clone()
    };
    let (each, _, each_cost) = light_error(&every_step, 1_000);
    let (eighth, eighth_clusters, eighth_cost) = light_error(&cadence, 1_000);
    let (split, _, _) = light_error(&partitioned(bodies, 1e-3, None), 1_000);
    eprintln!(
        "near field on a cadence of 8: light RMS error {eighth:.3e} ({eighth_clusters:.1} clusters, \
         {eighth_cost:.0} interactions a step), every step {each:.3e} ({each_cost:.0}), \
         splitting {split:.3e}"
    );
    // Measured: 2.0e-2 against 3.3e-3 every step and 7.4e-2 splitting (with every cluster
    // every 8 steps, 0.32; with the impulse of the steps ahead only, 5.9e-2).
    assert!(eighth_cost < each_cost, "fewer interactions a step");
    assert!(
        eighth < 0.5 * split,
        "well within splitting's error: {eighth:e} {split:e}"
    );
    assert!(
        eighth < 10.0 * each,
        "cadence {eighth:e}, every step {each:e}"
    );
}

#[test]
fn momentum_is_kept_with_perturbers_to_rounding() {
    for every in [1, 8] {
        momentum_is_kept_on_a_cadence(every);
    }
}

fn momentum_is_kept_on_a_cadence(every: u32) {
    // Light stars with real mass (the reactions matter) and the heavy star: with direct
    // summation every far pair is exact and symmetric, so only the near field could leak
    // momentum (on a cadence too: each impulse and its reactions are equal and opposite).
    let bodies = swarm_and_star(48, 2e-4);
    let sc = NbodyScene {
        near_every: every,
        ..partitioned(bodies, 1e-3, Some(3.0))
    };
    let mut slod = SlodNbody::new(&sc, soft_direct()).unwrap();
    let momentum = |s: &ParticleStates| -> ([f64; 3], f64) {
        let mut p = [0.0; 3];
        let mut scale = 0.0;
        for (ax, vel) in s.vel.iter().enumerate() {
            for (m, v) in s.mass.iter().zip(vel) {
                p[ax] += m * v;
                scale += m * v.abs();
            }
        }
        (p, scale)
    };
    let (p0, scale) = momentum(&states(&slod));
    let mut pairs = 0;
    for _ in 0..1_000 {
        slod.advance().unwrap();
        pairs += slod.near_pairs();
    }
    assert!(pairs > 0, "the star perturbs the swarm");
    let (p1, _) = momentum(&states(&slod));
    let drift = (0..3).map(|a| (p1[a] - p0[a]).abs()).fold(0.0, f64::max) / scale;
    eprintln!(
        "momentum drift with perturbers every {every} steps: {drift:.2e} of Σ m|v| ({pairs} \
         member–perturber pairs)"
    );
    // Offsets are f32: each kick rounds at ~1e-7 of a member's deviation.
    assert!(drift < 1e-7, "momentum drift {drift:e}");
}

#[test]
fn at_maximum_cluster_one_the_linear_model_moves_bodies_as_the_rigid_one_does() {
    // No cluster has members to carry: the linear model skips Φ and the near field, and every
    // body moves by its own acceleration, bit for bit as under the rigid model (with the
    // near field and a mass partition on, as in the galaxy).
    let bodies = swarm_and_star(48, 2e-4);
    let run = |model: MotionModel| {
        let mut sc = partitioned(bodies.clone(), 1e-3, Some(3.0));
        sc.model = model;
        for roi in &mut sc.rois {
            roi.params.max_cluster = 1;
        }
        let mut sim = SlodNbody::new(&sc, soft_direct()).unwrap();
        for _ in 0..300 {
            sim.advance().unwrap();
            assert_eq!(sim.clusters(), bodies.len());
        }
        assert_eq!(sim.near_pairs(), 0);
        states(&sim)
    };
    let (linear, rigid) = (run(MotionModel::Linear), run(MotionModel::Rigid));
    assert_eq!(linear.pos, rigid.pos);
    assert_eq!(linear.vel, rigid.vel);
}
