//! The turbulent wind's cost a particle-step (docs/results.md, "Results: the storm"), ours
//! against the crates.io noise crates, each doing the same work: the curl of a 3-octave,
//! 3-component simplex-noise potential at every particle, then the drag step toward it.
//!
//! * `slod/1-thread`: the field kernel (`Kernel::advance_all`, AVX2 dispatched at run time)
//!   over SoA `f32` lanes on one thread: the noise's analytic gradients, vectorised across
//!   particles.
//! * `slod/2-threads`: the same through `par_chunks6`, as the baseline runs it.
//! * `slod-wind-jacobian/1-thread`: the wind with its Jacobian (the noise's Hessians), what a
//!   linear cluster's Φ update evaluates at its centre.
//! * `noise-crate/1-thread`: `noise` 0.9's `core::simplex::simplex_3d`, which returns the value
//!   and gradient (no Hessian) one `f64` point at a time through a permutation table.
//! * `fastnoise-lite/1-thread`: `fastnoise-lite` 1.1 OpenSimplex2, values only, so the
//!   gradients by forward differences (3 evaluations a field: 27 a particle).
//! * `fountain-kernel/1-thread`: the fountain's drag-and-shear kernel, for scale.
//!
//! Throughput is in particles, so elements/s is particle-steps per second.

#![allow(clippy::needless_range_loop)]

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use slod::dynamics::field::{FieldForces, Wind};
use slod::dynamics::turbulence::Turbulence;
use slod::dynamics::{par_chunks6, CHUNK};
use std::hint::black_box;
use std::time::Duration;

const N: usize = 65_536;
const DT: f32 = 1.0 / 60.0;

fn storm() -> Turbulence {
    Turbulence::new(glam::Vec3::new(4.0, 0.0, 1.0), 1.5, 64.0, 0.3, 1).unwrap()
}

fn forces() -> FieldForces {
    FieldForces::new(glam::Vec3::new(0.0, -9.81, 0.0), Some(4.0), None)
        .unwrap()
        .with_turbulence(storm())
        .unwrap()
}

/// Particles spread over a 100 × 25 × 16 m storm, moving with the mean wind.
fn lanes(n: usize) -> [Vec<f32>; 6] {
    std::array::from_fn(|a| {
        (0..n)
            .map(|i| {
                let u = ((i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15 + a as u64 * 2) >> 40)
                    as f32
                    / (1u64 << 24) as f32;
                match a {
                    0 => 100.0 * u,
                    1 => 25.0 * u,
                    2 => 16.0 * u,
                    3 => 4.0,
                    4 => -1.5,
                    _ => 1.0,
                }
            })
            .collect()
    })
}

/// The drag step toward wind `w` (the same update as the kernel's), in `f64`.
fn drag_step(p: &mut [f64; 3], v: &mut [f64; 3], w: [f64; 3], k: f64, dt: f64) {
    let u: [f64; 3] = std::array::from_fn(|a| v[a] - w[a]);
    let s = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
    let inv = 1.0 / (1.0 + k * s * dt);
    let g = [0.0, -9.81, 0.0];
    for a in 0..3 {
        v[a] = w[a] + (u[a] + g[a] * dt) * inv;
        p[a] += v[a] * dt;
    }
}

fn bench(c: &mut Criterion) {
    let f = forces();
    let mut group = c.benchmark_group("turbulent_step");
    group.throughput(Throughput::Elements(N as u64));
    group.warm_up_time(Duration::from_secs(1));
    group.measurement_time(Duration::from_secs(3));
    group.sample_size(20);

    let mut s = lanes(N);
    group.bench_function(BenchmarkId::new("slod", "1-thread"), |b| {
        let k = f.kernel_at::<f32>(1.0);
        b.iter(|| {
            let [px, py, pz, vx, vy, vz] = &mut s;
            k.advance_all(f.shape(), [px, py, pz, vx, vy, vz], DT);
        })
    });
    let mut s = lanes(16 * N);
    group.throughput(Throughput::Elements(16 * N as u64));
    group.bench_function(BenchmarkId::new("slod", "2-threads"), |b| {
        let k = f.kernel_at::<f32>(1.0);
        b.iter(|| {
            let [px, py, pz, vx, vy, vz] = &mut s;
            par_chunks6([px, py, pz, vx, vy, vz], CHUNK, |_, c| {
                k.advance_all(f.shape(), c, DT)
            });
        })
    });
    group.throughput(Throughput::Elements(N as u64));

    let s = lanes(N);
    group.bench_function(BenchmarkId::new("slod-wind-jacobian", "1-thread"), |b| {
        let tk = storm().kernel_at::<f32>(1.0);
        b.iter(|| {
            slod::dynamics::vectorised(
                #[inline(always)]
                || {
                    use slod::dynamics::noise::{Lane, LANES};
                    let mut acc = Lane([0.0f32; LANES]);
                    for i in (0..N).step_by(LANES) {
                        let p: [Lane<f32>; 3] =
                            std::array::from_fn(|a| Lane(std::array::from_fn(|l| s[a][i + l])));
                        let wind = tk.wind::<true>(&p);
                        acc = acc + wind.w[0] + wind.jac[0][1] + wind.jac[2][2];
                    }
                    black_box(acc)
                },
            )
        })
    });

    let mut s64: [Vec<f64>; 6] = lanes(N).map(|v| v.into_iter().map(f64::from).collect());
    group.bench_function(BenchmarkId::new("noise-crate", "1-thread"), |b| {
        use noise::core::simplex::simplex_3d;
        use noise::permutationtable::PermutationTable;
        use noise::Vector3;
        let tables: Vec<PermutationTable> = (0..9).map(PermutationTable::new).collect();
        b.iter(|| {
            for i in 0..N {
                let mut p = [s64[0][i], s64[1][i], s64[2][i]];
                let mut v = [s64[3][i], s64[4][i], s64[5][i]];
                let mut w = [4.0, 0.0, 1.0];
                for o in 0..3 {
                    let f = f64::from(1u32 << o) / 64.0;
                    let a = 1.5 * 38.2 / f64::from(1u32 << o);
                    let q = Vector3::new(p[0] * f, p[1] * f, p[2] * f);
                    let g: [[f64; 3]; 3] =
                        std::array::from_fn(|c| simplex_3d(q, &tables[3 * o + c]).1);
                    w[0] += a * (g[2][1] - g[1][2]);
                    w[1] += a * (g[0][2] - g[2][0]);
                    w[2] += a * (g[1][0] - g[0][1]);
                }
                drag_step(&mut p, &mut v, w, 4.0, f64::from(DT));
                for a in 0..3 {
                    s64[a][i] = p[a];
                    s64[3 + a][i] = v[a];
                }
            }
        })
    });

    let mut s = lanes(N);
    group.bench_function(BenchmarkId::new("fastnoise-lite", "1-thread"), |b| {
        use fastnoise_lite::{FastNoiseLite, NoiseType};
        let gens: Vec<FastNoiseLite> = (0..9)
            .map(|k| {
                let mut g = FastNoiseLite::with_seed(k);
                g.set_noise_type(Some(NoiseType::OpenSimplex2));
                g.set_frequency(Some(1.0));
                g
            })
            .collect();
        let h = 1e-3f32;
        b.iter(|| {
            for i in 0..N {
                let (x, y, z) = (s[0][i], s[1][i], s[2][i]);
                let mut w = [4.0f64, 0.0, 1.0];
                for o in 0..3 {
                    let f = (1u32 << o) as f32 / 64.0;
                    let a = 1.5 / f64::from(1u32 << o);
                    let (qx, qy, qz) = (x * f, y * f, z * f);
                    // Forward differences of each field along the two axes its curl terms use.
                    let d = |g: &FastNoiseLite, ax: usize| {
                        let n0 = g.get_noise_3d(qx, qy, qz);
                        let (ex, ey, ez) = [(h, 0.0, 0.0), (0.0, h, 0.0), (0.0, 0.0, h)][ax];
                        f64::from((g.get_noise_3d(qx + ex, qy + ey, qz + ez) - n0) / h)
                    };
                    let gs = &gens[3 * o..3 * o + 3];
                    w[0] += a * (d(&gs[2], 1) - d(&gs[1], 2));
                    w[1] += a * (d(&gs[0], 2) - d(&gs[2], 0));
                    w[2] += a * (d(&gs[1], 0) - d(&gs[0], 1));
                }
                let mut p = [x, y, z].map(f64::from);
                let mut v = [s[3][i], s[4][i], s[5][i]].map(f64::from);
                drag_step(&mut p, &mut v, w, 4.0, f64::from(DT));
                for a in 0..3 {
                    s[a][i] = p[a] as f32;
                    s[3 + a][i] = v[a] as f32;
                }
            }
        })
    });

    let fountain = FieldForces::new(
        glam::Vec3::new(0.0, -9.81, 0.0),
        Some(0.03),
        Some(Wind {
            base: glam::Vec3::new(0.4, 0.0, 0.15),
            shear: glam::Vec3::new(0.12, 0.0, 0.0),
        }),
    )
    .unwrap();
    let mut s = lanes(N);
    group.bench_function(BenchmarkId::new("fountain-kernel", "1-thread"), |b| {
        let k = fountain.kernel::<f32>();
        b.iter(|| {
            let [px, py, pz, vx, vy, vz] = &mut s;
            k.advance_all(fountain.shape(), [px, py, pz, vx, vy, vz], DT);
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
