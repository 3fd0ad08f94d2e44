//! The gravity solvers against direct summation, and the leapfrog's conservation: the oracle
//! harness every solver goes through (accuracy, orbits, energy, momentum, threads, hard cases).

use slod::dynamics::gravity::{BarnesHut, Bodies, DirectSum, Gravity};
use slod::metrics::force_error;
use slod::scene::plummer::{plummer, plummer_states, PlummerConfig};
use slod::system::{NbodyBaseline, ParticleStates, Simulation};

struct Set {
    pos: [Vec<f64>; 3],
    mass: Vec<f64>,
}

impl Set {
    fn bodies(&self) -> Bodies<'_> {
        Bodies::new([&self.pos[0], &self.pos[1], &self.pos[2]], &self.mass)
    }
}

fn sphere(n: usize, seed: u64) -> Set {
    let (p, _) = plummer_states(n, seed);
    Set {
        pos: std::array::from_fn(|a| p.iter().map(|q| q[a]).collect()),
        mass: vec![1.0 / n as f64; n],
    }
}

fn acc() -> [Vec<f64>; 3] {
    [Vec::new(), Vec::new(), Vec::new()]
}

#[test]
fn barnes_hut_force_error_is_small_and_falls_with_theta() {
    let s = sphere(10_000, 7);
    let eps = 0.01;
    let mut exact = acc();
    DirectSum::new(eps)
        .unwrap()
        .accelerations(s.bodies(), &mut exact)
        .unwrap();
    let mut last = f64::INFINITY;
    for theta in [0.8, 0.5, 0.3] {
        let mut bh = BarnesHut::new(theta, eps).unwrap();
        let mut a = acc();
        let st = bh.accelerations(s.bodies(), &mut a).unwrap();
        let e = force_error(&a, &exact);
        println!(
            "theta {theta}: rms {:.2e}, p99 {:.2e}, max {:.2e}, {:.0} interactions a body",
            e.rms,
            e.p99,
            e.max,
            st.interactions as f64 / 1e4
        );
        if theta == 0.5 {
            assert!(e.rms <= 1e-2, "rms {} at theta 0.5", e.rms);
        }
        assert!(e.rms < last, "error must fall with theta");
        last = e.rms;
    }
}

#[test]
fn quadrupoles_cut_the_force_error_at_every_theta() {
    let s = sphere(10_000, 9);
    let mut exact = acc();
    DirectSum::new(0.01)
        .unwrap()
        .accelerations(s.bodies(), &mut exact)
        .unwrap();
    for theta in [0.5, 0.9] {
        let err = |quad: bool| {
            let mut a = acc();
            BarnesHut::new(theta, 0.01)
                .unwrap()
                .with_quadrupoles(quad)
                .accelerations(s.bodies(), &mut a)
                .unwrap();
            force_error(&a, &exact).rms
        };
        let (mono, quad) = (err(false), err(true));
        println!("theta {theta}: monopole rms {mono:.2e}, quadrupole rms {quad:.2e}");
        // The truncation error drops by about s/d < θ: by more than 1.5× at θ ≤ 0.9.
        assert!(quad * 1.5 < mono, "{quad} {mono}");
    }
}

/// Barnes-Hut at θ = 0 against direct summation on `s`: checks that they agree to `f32`
/// rounding and that every target met every body; returns the tree and the exact forces.
fn theta_zero_matches_direct(s: &Set, what: &str) -> (BarnesHut, [Vec<f64>; 3]) {
    let n = s.mass.len();
    let mut exact = acc();
    DirectSum::new(0.01)
        .unwrap()
        .accelerations(s.bodies(), &mut exact)
        .unwrap();
    let mut bh = BarnesHut::new(0.0, 0.01).unwrap();
    let mut a = acc();
    let st = bh.accelerations(s.bodies(), &mut a).unwrap();
    let e = force_error(&a, &exact);
    println!(
        "theta 0, {what}: rms {:.2e}, max {:.2e} (f32 kernel)",
        e.rms, e.max
    );
    // The tree's kernel runs in f32: "to rounding" means f32 rounding of an N-term sum.
    assert!(e.max < 1e-4 && e.rms < 1e-5, "{what}: {e:?}");
    assert_eq!(st.interactions, (n * n) as u64, "{what}");
    assert_eq!(bh.last_build.bodies_in_leaves, n, "{what}");
    (bh, exact)
}

#[test]
fn the_parallel_build_at_theta_zero_equals_direct_sum() {
    // 20,000 bodies: above the serial-build limit, so the 64 subtrees are built in parallel
    // and stitched under the top two levels.
    let s = sphere(20_000, 11);
    let (bh, exact) = theta_zero_matches_direct(&s, "20k (parallel build)");
    let total: f64 = s.mass.iter().sum();
    assert!((bh.last_build.root_mass - total).abs() < 1e-6 * total);
    // And at θ = 0.5 its error is that of the serial build's regime.
    let mut b = acc();
    BarnesHut::new(0.5, 0.01)
        .unwrap()
        .accelerations(s.bodies(), &mut b)
        .unwrap();
    assert!(force_error(&b, &exact).rms < 1e-2);
}

#[test]
fn theta_zero_equals_direct_sum_and_keeps_every_body() {
    theta_zero_matches_direct(&sphere(3_000, 3), "3k (serial build)");
}

fn two_body_orbit_error(gravity: Gravity) -> f64 {
    // Equal masses 0.5 at ±0.5 on the x axis: separation 1, total mass 1, circular speed of
    // each about the centre v = sqrt(G M / r) / 2 = 0.5, period 2π. 200 zero-mass tracers
    // around them make the tree deeper than one leaf, so the pair meets through the tree.
    let mut bodies: Vec<slod::store::Body> = [-0.5f64, 0.5]
        .iter()
        .map(|&x| slod::store::Body {
            pos: glam::DVec3::new(x, 0.0, 0.0),
            vel: glam::DVec3::new(0.0, -x, 0.0),
            mass: 0.5,
        })
        .collect();
    for k in 0..200 {
        let f = k as f32;
        bodies.push(slod::store::Body {
            pos: glam::Vec3::new((f * 0.37).sin(), (f * 0.73).cos(), (f * 0.11).sin()).as_dvec3()
                * 3.0,
            vel: glam::DVec3::ZERO,
            mass: 0.0,
        });
    }
    let scene = slod::scene::NbodyScene {
        bodies,
        rois: Vec::new(),
        heavy_rois: 0,
        bypass: false,
        dt: 2.0 * std::f64::consts::PI / 20_000.0,
        softening: 0.0,
        model: Default::default(),
        near_field: None,
        near_every: 1,
    };
    let mut sim = NbodyBaseline::new(&scene, gravity).unwrap();
    for _ in 0..20_000 {
        sim.advance().unwrap();
    }
    let mut st = slod::system::ParticleStates::default();
    sim.states(&mut st);
    let (dx, dy) = (st.pos[0][1] - 0.5, st.pos[1][1]);
    (dx * dx + dy * dy).sqrt() / 0.5
}

#[test]
fn two_body_circular_orbit_closes_after_one_period() {
    let d = two_body_orbit_error(Gravity::Direct(DirectSum::new(0.0).unwrap()));
    let b = two_body_orbit_error(Gravity::BarnesHut(BarnesHut::new(0.5, 0.0).unwrap()));
    println!("two-body closure: direct {d:.2e}, barnes-hut {b:.2e} of the radius");
    assert!(d < 1e-3 && b < 1e-3);
}

fn plummer_run(gravity: Gravity) -> (f64, f64) {
    let scene = plummer(&PlummerConfig {
        bodies: 2_000,
        ..Default::default()
    })
    .unwrap();
    let eps = scene.softening;
    let mut sim = NbodyBaseline::new(&scene, gravity).unwrap();
    let mut st = ParticleStates::default();
    sim.states(&mut st);
    let e0 = st.total_energy(eps).unwrap();
    let (_, scale) = st.momentum();
    for _ in 0..1_000 {
        sim.advance().unwrap();
    }
    sim.states(&mut st);
    let e1 = st.total_energy(eps).unwrap();
    let (p, _) = st.momentum();
    let p = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
    (((e1 - e0) / e0).abs(), p / scale)
}

#[test]
fn plummer_sphere_conserves_energy_and_momentum_with_direct_sum() {
    let (de, dp) = plummer_run(Gravity::Direct(DirectSum::new(0.01).unwrap()));
    println!("plummer 2000, direct, 1000 steps: energy drift {de:.2e}, momentum {dp:.2e}");
    assert!(de <= 1e-5 && dp <= 1e-6, "{de} {dp}");
}

#[test]
fn plummer_sphere_conserves_energy_and_momentum_with_barnes_hut() {
    let (de, dp) = plummer_run(Gravity::BarnesHut(BarnesHut::new(0.5, 0.01).unwrap()));
    println!("plummer 2000, barnes-hut 0.5, 1000 steps: energy drift {de:.2e}, momentum {dp:.2e}");
    assert!(de <= 1e-4 && dp <= 1e-3, "{de} {dp}");
}

#[test]
fn one_and_two_threads_give_identical_forces() {
    let s = sphere(20_000, 5);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut a = acc();
            BarnesHut::new(0.5, 0.01)
                .unwrap()
                .accelerations(s.bodies(), &mut a)
                .unwrap();
            a
        })
    };
    assert_eq!(run(1), run(2));
    assert_eq!(run(1), run(3));
    let small = Set {
        pos: std::array::from_fn(|a| s.pos[a][..2_000].to_vec()),
        mass: s.mass[..2_000].to_vec(),
    };
    let run_small = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                let mut a = acc();
                DirectSum::new(0.01)
                    .unwrap()
                    .accelerations(small.bodies(), &mut a)
                    .unwrap();
                a
            })
    };
    assert_eq!(run_small(1), run_small(2));
}

fn check_hard(name: &str, s: &Set) {
    let n = s.mass.len();
    for theta in [0.0, 0.5] {
        for (eps, quad) in [(0.0, false), (0.01, false), (0.0, true), (0.01, true)] {
            let mut bh = BarnesHut::new(theta, eps).unwrap().with_quadrupoles(quad);
            let mut a = acc();
            let st = bh.accelerations(s.bodies(), &mut a).unwrap();
            assert!(
                a.iter().flatten().all(|v| v.is_finite()),
                "{name}: NaN or inf at theta {theta}, eps {eps}"
            );
            if theta == 0.0 && s.mass.iter().all(|&m| m > 0.0) {
                // Every target met every body: nothing skipped, nothing dropped. (Zero-mass
                // nodes pull nothing and are skipped, so sets with tracers meet fewer.)
                assert_eq!(st.interactions, (n * n) as u64, "{name}");
            }
            assert_eq!(bh.last_build.bodies_in_leaves, n, "{name}: bodies lost");
            let pe = bh.potential_energy(s.bodies()).unwrap();
            assert!(pe.is_finite(), "{name}: potential {pe}");
        }
        let mut d = acc();
        DirectSum::new(0.01)
            .unwrap()
            .accelerations(s.bodies(), &mut d)
            .unwrap();
        assert!(
            d.iter().flatten().all(|v| v.is_finite()),
            "{name}: direct NaN"
        );
    }
}

#[test]
fn hard_cases_neither_panic_nor_give_nan_and_lose_no_body() {
    let mut coincident = sphere(500, 1);
    for a in 0..3 {
        coincident.pos[a].extend(std::iter::repeat_n(0.25, 1_000));
    }
    coincident.mass.extend(std::iter::repeat_n(1e-3, 1_000));
    check_hard("1,000 coincident bodies", &coincident);

    let mut far = sphere(2_000, 2);
    far.pos[0].push(1e6);
    far.pos[1].push(0.0);
    far.pos[2].push(0.0);
    far.mass.push(1e-3);
    check_hard("a body 1e6 away", &far);

    let mut tracers = sphere(1_000, 3);
    let t = sphere(1_000, 4);
    for a in 0..3 {
        tracers.pos[a].extend(&t.pos[a]);
    }
    tracers.mass.extend(std::iter::repeat_n(0.0, 1_000));
    check_hard("zero-mass tracers", &tracers);

    let mut ratio = sphere(1_000, 5);
    ratio.mass[0] = 1e6 * ratio.mass[1];
    check_hard("a 1e6:1 mass ratio", &ratio);

    let only_tracers = Set {
        pos: sphere(100, 6).pos,
        mass: vec![0.0; 100],
    };
    check_hard("only tracers", &only_tracers);
}

#[test]
fn bad_bodies_are_refused_with_an_error() {
    let mut s = sphere(100, 1);
    s.pos[1][7] = f64::NAN;
    assert!(BarnesHut::new(0.5, 0.01)
        .unwrap()
        .accelerations(s.bodies(), &mut acc())
        .is_err());
    assert!(DirectSum::new(0.01)
        .unwrap()
        .accelerations(s.bodies(), &mut acc())
        .is_err());
    let mut s = sphere(100, 1);
    s.mass[3] = -1.0;
    assert!(BarnesHut::new(0.5, 0.01)
        .unwrap()
        .accelerations(s.bodies(), &mut acc())
        .is_err());
    assert!(BarnesHut::new(f64::NAN, 0.01).is_err());
    assert!(DirectSum::new(-1.0).is_err());
}

/// One tidal evaluation: the tensor outputs, and where the accelerations go.
type TidalSolver<'a> =
    dyn FnMut(Option<slod::dynamics::gravity::TidalOut>, &mut [Vec<f64>; 3]) + 'a;

/// Accelerations, tensors and concentrations of one evaluation with `wanted` flags.
type TidalRun = ([Vec<f64>; 3], [Vec<f64>; 6], Vec<f64>);

fn tidal_run(solver: &mut TidalSolver, h2: &[f64], wanted: Option<&[bool]>) -> TidalRun {
    let (mut a, mut t, mut c) = (acc(), <[Vec<f64>; 6]>::default(), Vec::new());
    solver(
        Some(slod::dynamics::gravity::TidalOut {
            out: &mut t,
            concentration: &mut c,
            smoothing2: h2,
            wanted,
        }),
        &mut a,
    );
    (a, t, c)
}

#[test]
fn tidal_tensors_come_only_where_wanted_and_leave_the_accelerations_as_they_are() {
    use slod::dynamics::gravity::TidalOut;
    let s = sphere(3_000, 5);
    let n = s.mass.len();
    let h2: Vec<f64> = (0..n)
        .map(|j| if j % 3 == 0 { 0.0 } else { 1e-3 })
        .collect();
    let wanted: Vec<bool> = (0..n).map(|j| j % 5 != 0).collect();
    let mut barnes_hut = BarnesHut::new(0.5, 0.01).unwrap();
    let mut direct = DirectSum::new(0.01).unwrap();
    let pos = [&s.pos[0][..], &s.pos[1][..], &s.pos[2][..]];
    let mut bh = |t: Option<TidalOut>, a: &mut [Vec<f64>; 3]| {
        barnes_hut.accelerations_tidal(s.bodies(), a, t).unwrap();
    };
    let mut ds = |t: Option<TidalOut>, a: &mut [Vec<f64>; 3]| {
        direct
            .accelerations_from_tidal(pos, s.bodies(), a, t)
            .unwrap();
    };
    let solvers: [(&str, &mut TidalSolver); 2] = [("barnes-hut", &mut bh), ("direct", &mut ds)];
    for (name, solver) in solvers {
        let (a, t, c) = tidal_run(solver, &h2, None);
        let (a2, t2, c2) = tidal_run(solver, &h2, Some(&wanted));
        assert_eq!(
            a, a2,
            "{name}: the accelerations do not depend on which tensors are wanted"
        );
        for j in 0..n {
            if wanted[j] {
                assert!(
                    (0..6).all(|k| t[k][j] == t2[k][j]) && c[j] == c2[j],
                    "{name} {j}"
                );
            } else {
                assert!(
                    (0..6).all(|k| t2[k][j] == 0.0) && c2[j] == 1.0,
                    "{name} {j}"
                );
                assert!(
                    (0..6).any(|k| t[k][j] != 0.0),
                    "{name} {j}: a tensor to drop"
                );
            }
        }
    }
    // A wanted flag for each target, or the call is refused.
    let (mut t, mut c) = (<[Vec<f64>; 6]>::default(), Vec::new());
    let short = TidalOut {
        out: &mut t,
        concentration: &mut c,
        smoothing2: &h2,
        wanted: Some(&wanted[1..]),
    };
    assert!(BarnesHut::new(0.5, 0.01)
        .unwrap()
        .accelerations_tidal(s.bodies(), &mut acc(), Some(short))
        .is_err());
}
