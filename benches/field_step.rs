//! Benchmarks of the fountain scene (§6.1) at paper scale, in steady state.
//!
//! * `field_step`: one full `step()` (spawn, dynamics, cull, relocation) with SLOD at maximum
//!   cluster sizes 8/16/32/64 and for the no-SLOD baseline.
//! * `relocation`: one `SlodTree::relocate_all` pass after one step's worth of cluster motion.
//! * `extraction`: absolute positions of every live particle (`Simulation::positions_axes`).
//! * `phase`: each phase of a SLOD step on its own (`SlodSim::spawn_phase`, `dynamics_phase`,
//!   `cull_phase`, `relocation_phase`), both motion models at maximum cluster size 32, and the
//!   emission that both paths share (`Emitter::emit`): each iteration runs the phases before
//!   the timed one untimed, so the timed phase sees a real step's input.
//!
//! Every benchmark is warmed to steady state first, outside the timed loop: 12 simulated
//! seconds (720 steps at 1/60 s), by which time all three streams (started at 0, 5 and 10 s)
//! are running and the first particles of the last one have reached the floor.
//!
//! Throughput is in live particles, so criterion's elements/s is particles advanced (or
//! relocated, or extracted) per second.
//!
//! Flamegraphs: `cargo bench --bench field_step -- --profile-time 5` writes
//! `target/criterion/<group>/<id>/profile/flamegraph.svg` for each benchmark (see
//! `profiling/README.md`).

use criterion::{criterion_group, criterion_main, BatchSize, BenchmarkId, Criterion, Throughput};
use pprof::criterion::{Output, PProfProfiler};
use slod::motion::MotionModel;
use slod::prelude::*;
use slod::store::ParticleBatch;
use std::hint::black_box;
use std::time::Duration;

/// Steps of warm-up before anything is timed: 12 simulated seconds at dt = 1/60.
const WARMUP_STEPS: usize = 720;

/// Maximum cluster sizes of the background ROI, as in the paper's Fig. 5.
const SIZES: [u32; 4] = [8, 16, 32, 64];

fn scene(max_cluster: u32) -> Scene {
    fountain(&FountainConfig {
        scale: Scale::Paper,
        max_cluster,
        ..Default::default()
    })
    .expect("the fountain scene builds")
}

fn warmed<S: Simulation>(mut sim: S) -> S {
    for _ in 0..WARMUP_STEPS {
        sim.advance().unwrap();
    }
    sim
}

fn warmed_slod(max_cluster: u32) -> SlodSim {
    warmed(SlodSim::new(&scene(max_cluster)).expect("SLOD sim builds"))
}

fn warmed_baseline() -> BaselineSim {
    // The baseline ignores the ROIs; the cluster size only matters for the scene's SLOD side.
    warmed(BaselineSim::new(&scene(16)).expect("baseline sim builds"))
}

fn field_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("field_step");
    // `step()` mutates the simulation, so each iteration times a different step; that is fine
    // because after warm-up the fountain is stationary (emission balances deaths), so every
    // step is a sample of the same steady-state distribution. Criterion's iteration counts
    // advance each sim by at most some thousands of steps (tens of simulated seconds), over
    // which the scene stays stationary.
    for k in SIZES {
        let mut sim = warmed_slod(k);
        g.throughput(Throughput::Elements(sim.particles() as u64));
        g.bench_function(BenchmarkId::new("slod", k), |b| b.iter(|| sim.advance()));
    }
    let mut sim = warmed_baseline();
    g.throughput(Throughput::Elements(sim.particles() as u64));
    g.bench_function(BenchmarkId::new("no-slod", "all"), |b| {
        b.iter(|| sim.advance())
    });
    g.finish();
}

fn relocation(c: &mut Criterion) {
    let mut g = c.benchmark_group("relocation");
    for k in SIZES {
        // A warmed sim, settled: its last step ended with a relocation pass. Each batch gets a
        // fresh clone whose clusters have then moved one step (the dynamics phase only), so
        // every timed pass is one real step's relocation phase (cell crossings, merges, splits,
        // the top-down pass when it is due) on the same state. The clone and the motion are outside the timing.
        let base = warmed_slod(k);
        g.throughput(Throughput::Elements(base.particles() as u64));
        g.bench_function(BenchmarkId::new("slod", k), |b| {
            b.iter_batched(
                || {
                    let mut s = base.clone();
                    s.dynamics_phase();
                    s
                },
                |mut s| {
                    s.relocation_phase();
                    s
                },
                BatchSize::LargeInput,
            )
        });
    }
    g.finish();
}

fn extraction(c: &mut Criterion) {
    let mut g = c.benchmark_group("extraction");
    let mut out = [Vec::new(), Vec::new(), Vec::new()];
    let sim = warmed_slod(16);
    g.throughput(Throughput::Elements(sim.particles() as u64));
    g.bench_function(BenchmarkId::new("slod", 16), |b| {
        b.iter(|| {
            sim.positions_axes(&mut out);
            black_box(&out);
        })
    });
    let sim = warmed_baseline();
    g.throughput(Throughput::Elements(sim.particles() as u64));
    g.bench_function(BenchmarkId::new("no-slod", "all"), |b| {
        b.iter(|| {
            sim.positions_axes(&mut out);
            black_box(&out);
        })
    });
    g.finish();
}

fn phases(c: &mut Criterion) {
    let mut g = c.benchmark_group("phase");
    for model in [MotionModel::Rigid, MotionModel::Linear] {
        let scene = fountain(&FountainConfig {
            scale: Scale::Paper,
            max_cluster: 32,
            model,
            ..Default::default()
        })
        .expect("the fountain scene builds");
        let mut sim = warmed(SlodSim::new(&scene).expect("SLOD sim builds"));
        g.throughput(Throughput::Elements(sim.particles() as u64));
        // Phase k is timed after phases 0..k of the same step have run untimed; the step is
        // then finished, so the next iteration starts from a whole step.
        for (k, name) in ["spawn", "dynamics", "cull", "relocation"]
            .iter()
            .enumerate()
        {
            g.bench_function(BenchmarkId::new(format!("{model}/{name}"), 32), |b| {
                b.iter_custom(|iters| {
                    let mut total = Duration::ZERO;
                    for _ in 0..iters {
                        let run = |p: usize, s: &mut SlodSim| match p {
                            0 => drop(s.spawn_phase()),
                            1 => s.dynamics_phase(),
                            2 => drop(s.cull_phase()),
                            _ => drop(s.relocation_phase()),
                        };
                        for p in 0..k {
                            run(p, &mut sim);
                        }
                        let t = std::time::Instant::now();
                        run(k, &mut sim);
                        total += t.elapsed();
                        for p in k + 1..4 {
                            run(p, &mut sim);
                        }
                    }
                    total
                })
            });
        }
    }
    let mut emitters = scene(16).emitters;
    let mut batch = ParticleBatch::default();
    let mut t = 12.0;
    g.bench_function(BenchmarkId::new("emission", "paper"), |b| {
        b.iter(|| {
            batch.clear();
            for e in &mut emitters {
                e.emit(t, 1.0 / 60.0, &mut batch);
            }
            t += 1.0 / 60.0;
            black_box(&batch);
        })
    });
    g.finish();
}

/// Small samples so the whole suite runs in a few minutes on two cores; command-line flags
/// (`--warm-up-time`, `--measurement-time`, `--sample-size`, `--profile-time`) override these.
/// No plots: criterion's plotters backend can panic on a missing font.
fn config() -> Criterion {
    Criterion::default()
        .without_plots()
        .sample_size(20)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .with_profiler(PProfProfiler::new(250, Output::Flamegraph(None)))
}

criterion_group! {
    name = benches;
    config = config();
    targets = field_step, relocation, extraction, phases
}
criterion_main!(benches);
