//! The turbulent wind (`slod::dynamics::turbulence`) and its noise: the vectorised kernel
//! against the scalar reference, every derivative against central differences, the field
//! divergence-free, its amplitude and curvature bound as documented, and the kernel's
//! Jacobian for Φ against central differences of the integrator.

#![allow(clippy::needless_range_loop)]

use glam::Vec3;
use slod::dynamics::field::FieldForces;
use slod::dynamics::noise::{self, Lane, LANES};
use slod::dynamics::turbulence::{Turbulence, OCTAVES};
use slod::motion::flow;

/// A deterministic stream of points in a box of side `side`.
fn points(seed: u64, n: usize, side: f64) -> Vec<[f64; 3]> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..n)
        .map(|_| [next(), next(), next()].map(|u| (u - 0.5) * side))
        .collect()
}

fn storm() -> Turbulence {
    Turbulence::new(Vec3::new(4.0, 0.5, -1.0), 1.5, 40.0, 0.4, 9).unwrap()
}

fn max_abs(a: &[f64]) -> f64 {
    a.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

#[test]
fn vectorised_noise_agrees_with_the_scalar_reference() {
    let ps = points(1, 2_000, 40.0);
    for (k, chunk) in ps.chunks(LANES).enumerate() {
        let seed = k as u32 * 7919;
        let mut q64 = [Lane([0.0f64; LANES]); 3];
        let mut q32 = [Lane([0.0f32; LANES]); 3];
        for (l, q) in chunk.iter().enumerate() {
            for a in 0..3 {
                q64[a].0[l] = q[a];
                q32[a].0[l] = q[a] as f32;
            }
        }
        let fast64 = noise::fields::<f64, true>(&q64, seed);
        let fast32 = noise::fields::<f32, true>(&q32, seed);
        for (l, q) in chunk.iter().enumerate() {
            for f in 0..3 {
                let (_, g, h) = noise::reference(*q, seed, f);
                for a in 0..3 {
                    let g64 = fast64.gradient[f][a].0[l];
                    assert!((g64 - g[a]).abs() < 1e-12, "{q:?} field {f}");
                    // f32 lattice coordinates are rounded at ~2e-6 here: gradients move by
                    // that times the Hessian (~10).
                    assert!((f64::from(fast32.gradient[f][a].0[l]) - g[a]).abs() < 1e-4);
                    for b in 0..3 {
                        assert!((fast64.hessian[f][a][b].0[l] - h[a][b]).abs() < 1e-11);
                        let h32 = f64::from(fast32.hessian[f][a][b].0[l]);
                        assert!((h32 - h[a][b]).abs() < 1e-3);
                    }
                }
            }
        }
    }
}

#[test]
fn noise_derivatives_agree_with_central_differences() {
    let h = 1e-5;
    let mut worst = (0.0f64, 0.0f64);
    for (k, q) in points(2, 2_000, 30.0).into_iter().enumerate() {
        let seed = 11 + k as u32;
        for f in 0..3 {
            let (_, g, hess) = noise::reference(q, seed, f);
            for a in 0..3 {
                let mut qp = q;
                let mut qm = q;
                qp[a] += h;
                qm[a] -= h;
                let (vp, gp, _) = noise::reference(qp, seed, f);
                let (vm, gm, _) = noise::reference(qm, seed, f);
                worst.0 = worst.0.max(((vp - vm) / (2.0 * h) - g[a]).abs());
                for b in 0..3 {
                    worst.1 = worst
                        .1
                        .max(((gp[b] - gm[b]) / (2.0 * h) - hess[b][a]).abs());
                }
            }
        }
    }
    // Truncation error ~h²·(third derivative ~100) and rounding ~1e-16/h: 1e-8 either way.
    assert!(worst.0 < 1e-7 && worst.1 < 1e-6, "{worst:?}");
}

#[test]
fn noise_is_continuous_across_simplex_boundaries() {
    // Points a hair apart on either side of wherever they fall: with the falloff radius² 0.5
    // no corner's kernel is cut off at a simplex boundary, so nothing jumps.
    let mut worst = 0.0f64;
    for q in points(3, 20_000, 20.0) {
        let r = q.map(|x| x + 1e-9);
        for f in 0..3 {
            let (va, ga, _) = noise::reference(q, 5, f);
            let (vb, gb, _) = noise::reference(r, 5, f);
            worst = worst.max((va - vb).abs());
            worst = worst.max(max_abs(&[ga[0] - gb[0], ga[1] - gb[1], ga[2] - gb[2]]) * 1e-2);
        }
    }
    assert!(worst < 1e-7, "{worst}");
}

#[test]
fn turbulent_kernel_agrees_with_the_reference_in_both_precisions() {
    let t = storm();
    for time in [0.0, 3.7, 41.0] {
        let (k64, k32) = (t.kernel_at::<f64>(time), t.kernel_at::<f32>(time));
        for p in points(4, 500, 120.0) {
            let (w, j) = t.reference(p, time);
            let (w64, j64) = k64.wind_at::<true>(p);
            let (w32, j32) = k32.wind_at::<true>(p.map(|x| x as f32));
            for a in 0..3 {
                assert!((w64[a] - w[a]).abs() < 1e-9, "{p:?} t {time}");
                assert!((f64::from(w32[a]) - w[a]).abs() < 2e-3, "{p:?} t {time}");
                for b in 0..3 {
                    assert!((j64[a][b] - j[a][b]).abs() < 1e-9);
                    assert!((f64::from(j32[a][b]) - j[a][b]).abs() < 2e-3);
                }
            }
            // Without the Jacobian the wind is the same.
            assert_eq!(k64.wind_at::<false>(p).0, w64);
        }
    }
}

#[test]
fn wind_jacobian_agrees_with_central_differences_and_is_divergence_free() {
    let t = storm();
    let h = 1e-4;
    let (mut worst, mut trace) = (0.0f64, 0.0f64);
    for p in points(5, 2_000, 200.0) {
        let (_, j) = t.reference(p, 2.5);
        for b in 0..3 {
            let (mut pp, mut pm) = (p, p);
            pp[b] += h;
            pm[b] -= h;
            let (wp, _) = t.reference(pp, 2.5);
            let (wm, _) = t.reference(pm, 2.5);
            for a in 0..3 {
                worst = worst.max(((wp[a] - wm[a]) / (2.0 * h) - j[a][b]).abs());
            }
        }
        trace = trace.max((j[0][0] + j[1][1] + j[2][2]).abs());
    }
    assert!(worst < 1e-6, "Jacobian off by {worst}");
    // ∇·(∇×ψ) = 0: the trace is Hessian entries that cancel to rounding.
    assert!(trace < 1e-12, "divergence {trace}");
}

#[test]
fn amplitude_is_the_rms_of_each_wind_component() {
    let t = Turbulence::new(Vec3::new(3.0, 0.0, 0.0), 2.0, 10.0, 0.0, 123).unwrap();
    let ps = points(6, 100_000, 2_000.0);
    let mut s2 = [0.0f64; 3];
    for p in &ps {
        let (w, _) = t.reference(*p, 0.0);
        let mean = [3.0, 0.0, 0.0];
        for a in 0..3 {
            s2[a] += (w[a] - mean[a]).powi(2);
        }
    }
    for (a, s) in s2.iter().enumerate() {
        let rms = (s / ps.len() as f64).sqrt();
        assert!((rms / 2.0 - 1.0).abs() < 0.03, "component {a}: rms {rms}");
    }
}

#[test]
fn curvature_bound_holds_at_sampled_points() {
    // Another seed and other points than the ones the bound was measured on.
    let t = Turbulence::new(Vec3::ZERO, 1.3, 7.0, 0.0, 4242).unwrap();
    let kappa = t.curvature_bound();
    let h = 1e-3;
    let mut worst = 0.0f64;
    let mut sum2 = 0.0f64;
    for (k, p) in points(7, 100_000, 700.0).into_iter().enumerate() {
        let e = points(k as u64 + 99, 1, 2.0)[0];
        let n = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
        let e = e.map(|x| x / n);
        let at = |s: f64| t.reference(std::array::from_fn(|a| p[a] + s * e[a]), 0.0).0;
        let (wp, w0, wm) = (at(h), at(0.0), at(-h));
        let c: f64 = (0..3)
            .map(|a| ((wp[a] + wm[a] - 2.0 * w0[a]) / (h * h)).powi(2))
            .sum::<f64>()
            .sqrt();
        worst = worst.max(c);
        sum2 += c * c;
    }
    assert!(worst < kappa, "sampled {worst} against the bound {kappa}");
    let rms = (sum2 / 100_000.0).sqrt();
    assert!(
        (rms / t.curvature_rms() - 1.0).abs() < 0.1,
        "sampled RMS {rms} against {}",
        t.curvature_rms()
    );
    // It is a bound, not a typical value, but not a vacuous one either.
    assert!(
        worst > 0.3 * kappa,
        "sampled {worst} against the bound {kappa}"
    );
    assert_eq!(t.finest_length(), 7.0 / (1 << (OCTAVES - 1)) as f32);
}

fn storm_forces() -> FieldForces {
    FieldForces::new(Vec3::new(0.0, -9.81, 0.0), Some(4.0), None)
        .unwrap()
        .with_turbulence(storm())
        .unwrap()
}

#[test]
fn step_jacobian_agrees_with_central_differences_of_the_step() {
    let forces = storm_forces();
    let dt = 1.0 / 60.0;
    let h = 1e-6;
    let mut worst = 0.0f64;
    for (i, p) in points(8, 300, 100.0).into_iter().enumerate() {
        let time = 0.37 * i as f64;
        let k = forces.kernel_at::<f64>(time);
        let tk = forces.turbulence.unwrap().kernel_at::<f64>(time);
        let v = [
            4.0 + (i % 5) as f64 * 0.3,
            -1.5,
            -1.0 + (i % 3) as f64 * 0.4,
        ];
        let step = |p: [f64; 3], v: [f64; 3]| {
            let (mut p, mut v) = (p, v);
            k.advance_turbulent(&tk, &mut p, &mut v, dt);
            v
        };
        let (a, c) = k.jacobian_turbulent(&tk, p, v, dt);
        for b in 0..3 {
            let (mut pp, mut pm, mut vp, mut vm) = (p, p, v, v);
            pp[b] += h;
            pm[b] -= h;
            vp[b] += h;
            vm[b] -= h;
            let (dp_hi, dp_lo) = (step(pp, v), step(pm, v));
            let (dv_hi, dv_lo) = (step(p, vp), step(p, vm));
            for r in 0..3 {
                worst = worst.max(((dp_hi[r] - dp_lo[r]) / (2.0 * h) - c[r][b]).abs());
                worst = worst.max(((dv_hi[r] - dv_lo[r]) / (2.0 * h) - a[r][b]).abs());
            }
        }
    }
    assert!(worst < 1e-7, "{worst}");
}

#[test]
fn phi_under_turbulence_agrees_with_central_differences_of_the_integrator() {
    // Φ (f32 lanes, the clusters' update) over 2 s against central differences of the f64
    // integrator started from perturbed states: with the wind's Jacobian evaluated every step
    // (10 m finest octave), and every 6th (the storm scene's 32 m one).
    let forces = storm_forces();
    assert_eq!(forces.jacobian_every(1.0 / 60.0), 1);
    // Φ is stored and advanced in f32: relative agreement to ~1e-4.
    let (worst, largest) = phi_against_central_differences(forces);
    assert!(worst < 2e-4 * largest, "{worst} (largest entry {largest})");
    // A Jacobian reused for up to 5 steps is off by up to JACOBIAN_STALE_FRACTION of itself
    // (the distance crossed over the finest octave, `FieldForces::jacobian_every`), and so
    // is Φ's growth: within that fraction (measured 6e-3 of the largest entry; 1e-4 with
    // the Jacobian every step, this same case).
    let wide = Turbulence::new(Vec3::new(3.0, 0.0, 0.5), 1.5, 128.0, 0.2, 9).unwrap();
    let scene_like = storm_forces().with_turbulence(wide).unwrap();
    assert_eq!(scene_like.jacobian_every(1.0 / 60.0), 6);
    let (worst, largest) = phi_against_central_differences(scene_like);
    let stale = f64::from(slod::dynamics::field::JACOBIAN_STALE_FRACTION);
    assert!(worst < stale * largest, "{worst} (largest entry {largest})");
}

/// Φ by [`flow`] over 2 s against central differences of the `f64` integrator: the largest
/// difference and the largest entry (at least 1).
fn phi_against_central_differences(forces: FieldForces) -> (f64, f64) {
    let dt = 1.0 / 60.0;
    let steps = 120;
    let (p0, v0) = ([3.0, 12.0, -2.0], [4.2, -1.4, -0.8]);
    let phi = flow(&forces, p0, v0, dt, steps);
    let run = |d: [f64; 6]| -> [f64; 6] {
        let mut p = std::array::from_fn(|a| p0[a] + d[a]);
        let mut v = std::array::from_fn(|a| v0[a] + d[3 + a]);
        for s in 0..steps {
            let time = dt * s as f64;
            let k = forces.kernel_at::<f64>(time);
            let tk = forces.turbulence.unwrap().kernel_at::<f64>(time);
            k.advance_turbulent(&tk, &mut p, &mut v, dt);
        }
        [p[0], p[1], p[2], v[0], v[1], v[2]]
    };
    let h = 1e-5;
    let mut worst = 0.0f64;
    let mut largest = 0.0f64;
    for j in 0..6 {
        let mut dp = [0.0; 6];
        dp[j] = h;
        let mut dm = [0.0; 6];
        dm[j] = -h;
        let (hi, lo) = (run(dp), run(dm));
        for r in 0..6 {
            let fd = (hi[r] - lo[r]) / (2.0 * h);
            let row = phi.row(r);
            worst = worst.max((fd - row[j]).abs());
            largest = largest.max(fd.abs());
        }
    }
    // The position-position block is not the identity: the wind's gradient is in Φ.
    assert!(
        phi.x.iter().flatten().any(|x| x.abs() > 1e-3),
        "{:?}",
        phi.x
    );
    (worst, largest.max(1.0))
}

#[test]
fn vectorised_particle_step_equals_the_scalar_step_bit_for_bit() {
    let forces = storm_forces();
    let dt = 1.0f32 / 60.0;
    let k = forces.kernel_at::<f32>(5.0);
    let tk = forces.turbulence.unwrap().kernel_at::<f32>(5.0);
    let ps = points(9, 1_003, 150.0);
    let mut lanes: [Vec<f32>; 6] = std::array::from_fn(|a| {
        ps.iter()
            .enumerate()
            .map(|(i, p)| {
                if a < 3 {
                    p[a] as f32
                } else {
                    [4.0, -1.5, 0.3][a - 3] + (i % 7) as f32 * 0.1
                }
            })
            .collect()
    });
    let scalar: Vec<([f32; 3], [f32; 3])> = (0..ps.len())
        .map(|i| {
            let mut p = [lanes[0][i], lanes[1][i], lanes[2][i]];
            let mut v = [lanes[3][i], lanes[4][i], lanes[5][i]];
            k.advance_turbulent(&tk, &mut p, &mut v, dt);
            (p, v)
        })
        .collect();
    let [px, py, pz, vx, vy, vz] = &mut lanes;
    k.advance_all(forces.shape(), [px, py, pz, vx, vy, vz], dt);
    for (i, (p, v)) in scalar.iter().enumerate() {
        for a in 0..3 {
            assert_eq!(lanes[a][i].to_bits(), p[a].to_bits(), "particle {i}");
            assert_eq!(lanes[3 + a][i].to_bits(), v[a].to_bits(), "particle {i}");
        }
    }
}

#[test]
fn bad_turbulence_is_a_typed_error_naming_the_value() {
    let g = Vec3::new(0.0, -9.81, 0.0);
    for (t, name) in [
        (Turbulence::new(Vec3::ZERO, -1.0, 10.0, 0.0, 1), "amplitude"),
        (
            Turbulence::new(Vec3::ZERO, 1.0, f32::NAN, 0.0, 1),
            "length_scale",
        ),
        (
            Turbulence::new(Vec3::ZERO, 1.0, -3.0, 0.0, 1),
            "length_scale",
        ),
        (Turbulence::new(Vec3::ZERO, 1.0, 10.0, -0.5, 1), "evolution"),
        (Turbulence::new(Vec3::NAN, 1.0, 10.0, 0.0, 1), "x"),
    ] {
        let e = t.expect_err(name).to_string();
        assert!(e.contains(name), "{e}");
    }
    let ok = Turbulence::new(Vec3::ZERO, 1.0, 10.0, 0.0, 1).unwrap();
    let e = FieldForces::new(g, None, None)
        .unwrap()
        .with_turbulence(ok)
        .expect_err("no drag");
    assert!(e.to_string().contains("turbulence"), "{e}");
}

/// Snow born over a 3 m box in one ROI whose breadth lets a birth cluster span all of it, in
/// a wind whose finest octave is `length_scale / 4`.
fn wide_birth_clusters(length_scale: f32) -> slod::scene::Scene {
    use slod::emitter::{EmissionVolume, Emitter, EmitterSpec};
    use slod::prelude::*;
    let turbulence = Turbulence::new(Vec3::new(1.0, 0.0, 0.0), 0.5, length_scale, 0.0, 3).unwrap();
    let forces = FieldForces::new(Vec3::new(0.0, -9.81, 0.0), Some(4.0), None)
        .unwrap()
        .with_turbulence(turbulence)
        .unwrap();
    let spec = EmitterSpec {
        position: Vec3::new(0.0, 20.0, 0.0),
        direction: Vec3::new(1.0, -1.5, 0.0),
        spread: 0.0,
        speed: 1.8,
        speed_jitter: 0.0,
        rate: 3_000.0,
        lifetime: 30.0,
        lifetime_jitter: 0.0,
        mass: 1e-5,
        start: 0.0,
    };
    let emitter = Emitter::new(spec, 5)
        .unwrap()
        .with_volume(EmissionVolume::new(Vec3::splat(1.5), 1).unwrap())
        .unwrap();
    let world = Aabb::new(Vec3::splat(-50.0), Vec3::splat(50.0));
    let params = RoiParams::new(64, 4.0, 0.5, 1.5).unwrap();
    Scene::builder(1.0 / 60.0, forces)
        .emitter(emitter)
        .roi(Roi::new("background", Region::Everywhere { grid: world }, params).unwrap())
        .floor(0.0)
        .build()
        .unwrap()
}

/// The largest diameter (twice the radius about the centre) of the clusters not rebased for
/// `older` seconds, and how many there are.
fn widest_old_cluster(sim: &slod::prelude::SlodSim, older: f64) -> (f64, usize) {
    let cl = sim.cluster_set();
    let mut widest = 0.0f64;
    let mut n = 0;
    for c in cl.live_slots() {
        if cl.size(c) < 2 || cl.time_since_rebase(c) < older {
            continue;
        }
        let (lo, hi) = cl.position_bounds(c);
        let centre = cl.centre_of(c);
        let r2: f64 = (0..3)
            .map(|a| (hi[a] - centre[a]).max(centre[a] - lo[a]).powi(2))
            .sum();
        widest = widest.max(2.0 * r2.sqrt());
        n += 1;
    }
    (widest, n)
}

#[test]
fn a_cluster_wider_than_the_finest_octave_splits() {
    use slod::emitter::EmitterSpec;
    use slod::prelude::*;
    // One step's births (50 flakes) in a wind whose finest octave is 100 m, so that their
    // 3 m clusters fit its gusts (merges, births included, are held to the finest octave:
    // `merges_stay_within_the_finest_octave`); then the wind changes to one whose finest
    // octave is 2 m, and the clusters are wider than a gust. The emitter stops.
    let mut sim = SlodSim::new(&wide_birth_clusters(400.0)).unwrap();
    sim.set_auto(false);
    sim.step(1.0 / 60.0).unwrap();
    sim.set_forces(wide_birth_clusters(8.0).forces).unwrap();
    let stop = |s: &mut SlodSim| {
        let spec = EmitterSpec {
            rate: 0.0,
            ..s.emitters()[0].spec()
        };
        s.set_emitter(0, spec, None).unwrap();
    };
    stop(&mut sim);
    let (born_wide, born) = widest_old_cluster(&sim, 0.0);
    assert!(
        born > 0 && born_wide > 2.0,
        "births should be clusters wider than a gust"
    );
    // Each cluster is tested once every 10 steps: by then each wide one has been halved.
    for _ in 0..10 {
        sim.step(1.0 / 60.0).unwrap();
    }
    assert!(
        sim.tree_stats().splits >= born as u64,
        "{} splits of {born} clusters {born_wide} m wide",
        sim.tree_stats().splits
    );
    // The rule itself: wider than the finest octave (a diameter past it) is too wide.
    assert!(slod::tree::rules::wider_than_gusts(1.01, 2.0));
    assert!(!slod::tree::rules::wider_than_gusts(0.99, 2.0));
    // The same births in a wind whose finest octave is 100 m: nothing is too wide, and the
    // clusters keep their size.
    let mut calm = SlodSim::new(&wide_birth_clusters(400.0)).unwrap();
    calm.set_auto(false);
    calm.step(1.0 / 60.0).unwrap();
    stop(&mut calm);
    for _ in 0..10 {
        calm.step(1.0 / 60.0).unwrap();
    }
    let (calm_widest, _) = widest_old_cluster(&calm, 0.1);
    assert!(calm_widest > 2.0, "{calm_widest}");
    assert_eq!(calm.tree_stats().splits, 0);
}

/// In a turbulent wind no merge spans more than the finest octave allows
/// (`rules::gust_reach`): a storm whose breadth (1 m, a merge reach of 2 m) is wider than its
/// gusts (length scale 2 m, the finest octave 0.5 m, so a reach of 0.29 m) keeps every cluster
/// within that reach, where the breadth alone would let merges build clusters the error
/// control splits again at its next look. Short steps and the tight error tolerance (the
/// fountain's 0.2 breadths, not the storm's 1.0), so that the members' own spreading after a
/// merge adds little to what the merges built: at 1.0 they spread to 0.35 m here, still inside
/// the finest octave (the rule `wider_than_gusts` splits at 0.5 m).
#[test]
fn merges_stay_within_the_finest_octave() {
    use slod::prelude::*;
    use slod::scene::storm::{storm, StormConfig};
    let cfg = StormConfig {
        length_scale: 2.0,
        dt: 2e-3,
        max_cluster: 16,
        tolerance_breadths: slod::roi::TOLERANCE_BREADTHS,
        ..StormConfig::default()
    };
    let scene = storm(&cfg).unwrap();
    let reach = slod::tree::rules::gust_reach(0.5);
    assert!(reach < 2.0 * f64::from(cfg.breadth));
    let mut sim = SlodSim::new(&scene).unwrap();
    sim.set_auto(false);
    let mut widest = 0.0f64;
    let mut merged = 0;
    for _ in 0..400 {
        sim.advance().unwrap();
        let mut p = Particles::default();
        sim.snapshot(&mut p);
        let mut boxes: std::collections::HashMap<u32, ([f32; 3], [f32; 3], usize)> =
            Default::default();
        for i in 0..p.len() {
            let x = [p.pos[0][i], p.pos[1][i], p.pos[2][i]];
            let b = boxes.entry(p.owner[i]).or_insert((x, x, 0));
            for a in 0..3 {
                b.0[a] = b.0[a].min(x[a]);
                b.1[a] = b.1[a].max(x[a]);
            }
            b.2 += 1;
        }
        for (_, (lo, hi, n)) in boxes {
            if n > 1 {
                merged += 1;
                let e = (0..3).map(|a| f64::from(hi[a] - lo[a])).fold(0.0, f64::max);
                widest = widest.max(e);
            }
        }
    }
    assert!(merged > 0, "no cluster of two or more to test");
    assert!(
        widest <= 1.1 * reach,
        "a cluster spans {widest} m, past the gusts' merge reach {reach} m"
    );
}

/// The kernel's `∂w/∂t` (each octave's pattern drifting at the mean wind plus its slide)
/// agrees with central differences in time of the reference wind, in both precisions' kernel.
#[test]
fn wind_rate_agrees_with_central_differences_in_time() {
    let t = storm();
    let (at, h) = (2.5, 1e-4);
    let k = t.kernel_at::<f64>(at);
    let mut worst = 0.0f64;
    for p in points(8, 1_000, 200.0) {
        let lanes: [Lane<f64>; 3] = std::array::from_fn(|a| Lane([p[a]; LANES]));
        let rate = k.wind::<true>(&lanes).rate.map(|x| x.0[0]);
        let (wp, _) = t.reference(p, at + h);
        let (wm, _) = t.reference(p, at - h);
        for a in 0..3 {
            worst = worst.max(((wp[a] - wm[a]) / (2.0 * h) - rate[a]).abs());
        }
    }
    assert!(worst < 1e-6, "∂w/∂t off by {worst}");
}

/// Between evaluations a cluster's centre takes the wind from the last one's first-order
/// expansion in place and time (`motion::WindJacobianBlock`): over the window the engine
/// allows (`jacobian_every` steps, or until the centre has crossed `wind_reach` of the
/// pattern), the expansion stays within a small fraction of the gusts' amplitude of the wind
/// itself. Paths from random points, at the mean wind plus a gust-sized slip.
#[test]
fn the_expanded_wind_stays_near_the_wind_over_the_window() {
    let t = storm();
    let forces = FieldForces::new(Vec3::new(0.0, -9.81, 0.0), Some(4.0), None)
        .unwrap()
        .with_turbulence(t)
        .unwrap();
    let dt = 1.0 / 60.0;
    let every = forces.jacobian_every(dt as f32);
    let reach = f64::from(forces.wind_reach());
    let mean = t.mean.as_dvec3().to_array();
    let at = 3.0;
    let k0 = t.kernel_at::<f64>(at);
    let mut worst = 0.0f64;
    let mut s = 0x2545_F491_4F6C_DD1Du64;
    let mut r = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    for p in points(9, 500, 300.0) {
        let lanes: [Lane<f64>; 3] = std::array::from_fn(|a| Lane([p[a]; LANES]));
        let air = k0.wind::<true>(&lanes);
        let (w0, rate) = (air.w.map(|x| x.0[0]), air.rate.map(|x| x.0[0]));
        let jac = air.jac.map(|row| row.map(|x| x.0[0]));
        let slip: [f64; 3] = std::array::from_fn(|_| 4.0 * f64::from(t.amplitude) * r());
        for n in 1..=every {
            let tau = f64::from(n) * dt;
            let q: [f64; 3] = std::array::from_fn(|a| p[a] + (mean[a] + slip[a]) * tau);
            let across: f64 = (0..3).map(|a| (slip[a] * tau).powi(2)).sum::<f64>().sqrt();
            if across > reach {
                break;
            }
            let (w, _) = t.reference(q, at + tau);
            for a in 0..3 {
                let d: f64 = (0..3).map(|b| jac[a][b] * (q[b] - p[b])).sum();
                let expanded = w0[a] + d + rate[a] * tau;
                worst = worst.max((expanded - w[a]).abs());
            }
        }
    }
    let amplitude = f64::from(t.amplitude);
    println!(
        "expanded wind: worst {worst:.2e} m/s, {:.2e} of the amplitude",
        worst / amplitude
    );
    assert!(worst < 0.01 * amplitude, "the expansion is {worst} m/s off");
}

/// A change of wind is felt at the next step: the wind each block stored at its centres (and
/// expands between evaluations) is of the old forces, so `set_forces` makes every block
/// evaluate anew. Calmed to the bare mean wind, every cluster whose members did not change
/// in the step takes exactly the drag step toward the mean wind.
#[test]
fn a_new_wind_is_felt_at_the_next_step() {
    use slod::prelude::*;
    use slod::scene::storm::{storm, StormConfig};
    let scene = storm(&StormConfig {
        model: MotionModel::Linear,
        ..StormConfig::default()
    })
    .unwrap();
    let mut sim = SlodSim::new(&scene).unwrap();
    sim.set_auto(false);
    for _ in 0..90 {
        sim.advance().unwrap();
    }
    let old = scene.forces.turbulence.unwrap();
    let calm = Turbulence::new(old.mean, 0.0, old.length_scale, old.evolution, old.seed).unwrap();
    let forces = FieldForces::new(scene.forces.gravity, scene.forces.drag, None)
        .unwrap()
        .with_turbulence(calm)
        .unwrap();
    sim.set_forces(forces).unwrap();
    let cl = sim.cluster_set();
    let before: Vec<(u32, usize, [f64; 3], [f64; 3])> = cl
        .live_slots()
        .map(|c| (c, cl.size(c), cl.centre_of(c), cl.velocity_of(c)))
        .collect();
    let k = forces.kernel_at::<f64>(sim.time());
    sim.advance().unwrap();
    let cl = sim.cluster_set();
    let mean = calm.mean.to_array().map(f64::from);
    let (mut checked, mut worst) = (0, 0.0f64);
    for (c, n, mut p, mut v) in before {
        if !cl.is_alive(c) || cl.size(c) != n {
            continue;
        }
        k.drag_step_toward(mean, &mut p, &mut v, f64::from(scene.dt));
        let got = cl.velocity_of(c);
        for a in 0..3 {
            worst = worst.max((got[a] - v[a]).abs());
        }
        checked += 1;
    }
    assert!(checked > 100, "only {checked} clusters kept their members");
    assert!(
        worst < 1e-9,
        "a centre stepped toward another wind: {worst} m/s off"
    );
}
