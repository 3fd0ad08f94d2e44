//! One gravity force evaluation (G = 1, Plummer softening ε = 0.01) on a Plummer sphere
//! (`plummer_states(n, 1)`, masses 1/n) at N = 10⁴ and 10⁵: ours against the peer crates
//! `particular` 0.7 and `barnes_hut` 1.0.8 (see `notes/peers.md`).
//!
//! * `gravity/<variant>/<n>`: one evaluation of all N accelerations, tree build included for
//!   every tree code (ours rebuilds every call as well). Converting our structure of arrays into
//!   a peer's input types is setup, outside the timing.
//!   - `slod_bh_theta{0.5,0.7,0.8}`: our Barnes-Hut. Our opening test (Barnes' `b_max`, per
//!     target group) is more conservative than the peers' plain `width / d < θ`, so θ = 0.7 and
//!     0.8 show where our error reaches theirs at θ = 0.5.
//!   - `particular_bh_theta0.5`: `particular::parallel::BarnesHutSoftened` (rayon over targets).
//!   - `particular_brute_simd`: `parallel::BruteForceSoftenedSIMD::<4, f64>`, 10⁴ only.
//!   - `barnes_hut_theta0.5`: the `barnes_hut` crate as shipped (θ 0.5, 1 body a node, depth 15),
//!     rayon over targets. O(N²) in practice (`body_ids.contains` per accepted node), so it is
//!     timed at an N only if one evaluation in the error pass took at most
//!     [`BARNES_HUT_MAX_SECS`], and with a short measurement time.
//! * `gravity_threads/slod_bh_theta0.5/<threads>`: ours, θ = 0.5, N = 10⁵, inside a rayon pool
//!   of 1 and of 2 threads.
//!
//! Before anything is timed the bench prints, per N and method, the relative force error
//! against our `f64` direct sum (RMS, 99th percentile, max), and for `barnes_hut` how many
//! bodies each target misses (near neighbours dropped with the target's own node, bodies lost
//! to the depth-limit `break` in `Tree::new`). A peer that panics or yields non-finite values is
//! reported, not fatal; a panicking peer is then left out of the timing.
//!
//! Everything else uses the global rayon pool (all cores), peers included.
//!
//! Flamegraphs: `cargo bench --bench gravity -- --profile-time 5`.

use barnes_hut::{BhConfig, BodyModel, Cube, Tree};
use criterion::{
    criterion_group, criterion_main, BenchmarkGroup, BenchmarkId, Criterion, SamplingMode,
    Throughput,
};
use lin_alg::f64::Vec3;
use particular::math::DVec3;
use particular::prelude::{parallel, ComputeMethod, ParticleSystem, ParticleTree, PointMass};
use pprof::criterion::{Output, PProfProfiler};
use rayon::prelude::*;
use slod::dynamics::gravity::{BarnesHut, Bodies, DirectSum};
use slod::metrics::force_error;
use slod::scene::plummer::plummer_states;
use std::any::Any;
use std::hint::black_box;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::{Duration, Instant};

/// Plummer softening length, ours and the peers'.
const EPS: f64 = 0.01;
/// Seed of the Plummer sphere.
const SEED: u64 = 1;
/// Body counts.
const SIZES: [usize; 2] = [10_000, 100_000];
/// Our opening angles.
const OUR_THETAS: [f64; 3] = [0.5, 0.7, 0.8];
/// The peers' opening angle.
const PEER_THETA: f64 = 0.5;
/// Largest N for particular's O(N²) brute force.
const BRUTE_MAX_N: usize = 10_000;
/// `barnes_hut` is timed at an N only if one evaluation took at most this long (seconds).
const BARNES_HUT_MAX_SECS: f64 = 6.0;
/// N of the thread-count comparison.
const THREADS_N: usize = 100_000;

type Acc = [Vec<f64>; 3];

/// `barnes_hut`'s body type.
struct BhBody {
    p: Vec3,
    m: f64,
}

impl BodyModel for BhBody {
    fn posit(&self) -> Vec3 {
        self.p
    }
    fn mass(&self) -> f64 {
        self.m
    }
}

/// One Plummer sphere in every layout, and its direct-sum reference.
struct Case {
    n: usize,
    pos: [Vec<f64>; 3],
    mass: Vec<f64>,
    pm: Vec<PointMass<DVec3, f64>>,
    bhb: Vec<BhBody>,
    reference: Acc,
}

impl Case {
    fn new(n: usize) -> Self {
        let (p, _) = plummer_states(n, SEED);
        let pos = [0, 1, 2].map(|a| p.iter().map(|q| q[a]).collect::<Vec<f64>>());
        let mass = vec![1.0 / n as f64; n];
        let pm = p
            .iter()
            .zip(&mass)
            .map(|(q, &m)| PointMass::new(DVec3::from(*q), m))
            .collect();
        let bhb = p
            .iter()
            .zip(&mass)
            .map(|(q, &m)| BhBody {
                p: Vec3::new(q[0], q[1], q[2]),
                m,
            })
            .collect();
        let mut case = Self {
            n,
            pos,
            mass,
            pm,
            bhb,
            reference: Acc::default(),
        };
        let t0 = Instant::now();
        let mut reference = Acc::default();
        DirectSum::new(EPS)
            .expect("valid softening")
            .accelerations(case.bodies(), &mut reference)
            .expect("direct sum runs");
        println!(
            "N = {n}: slod DirectSum (f64) reference in {:.2} s",
            t0.elapsed().as_secs_f64()
        );
        case.reference = reference;
        case
    }

    fn bodies(&self) -> Bodies<'_> {
        Bodies::new([&self.pos[0], &self.pos[1], &self.pos[2]], &self.mass)
    }
}

fn slod_bh(theta: f64) -> BarnesHut {
    BarnesHut::new(theta, EPS).expect("valid theta and softening")
}

fn particular_bh(pm: &[PointMass<DVec3, f64>]) -> Vec<DVec3> {
    let tree = ParticleTree::<8, 3, DVec3, f64>::from(pm);
    parallel::BarnesHutSoftened {
        theta: PEER_THETA,
        softening: EPS,
    }
    .compute(ParticleSystem {
        affected: pm,
        massive: &tree,
    })
}

fn particular_brute(pm: &[PointMass<DVec3, f64>]) -> Vec<DVec3> {
    parallel::BruteForceSoftenedSIMD::<4, f64> { softening: EPS }.compute(ParticleSystem {
        affected: pm,
        massive: pm,
    })
}

/// `barnes_hut`'s defaults: θ = 0.5, one body a node, depth 15.
fn bh_config() -> BhConfig {
    // `..Default::default()` supplies θ = 0.5 (= PEER_THETA) without naming the Greek field.
    BhConfig {
        max_bodies_per_node: 1,
        max_tree_depth: 15,
        ..Default::default()
    }
}

/// Plummer-softened attraction for `run_bh`: `dir` is the unit vector to the source, `r` the
/// distance, so `dir * m r / (r² + ε²)^{3/2} = m (x_j − x_i) / (r² + ε²)^{3/2}`.
fn bh_force(dir: Vec3, m: f64, r: f64) -> Vec3 {
    let s = r * r + EPS * EPS;
    dir * (m * r / (s * s.sqrt()))
}

fn bh_tree(bodies: &[BhBody], cfg: &BhConfig) -> Tree {
    let cube = Cube::from_bodies(bodies, 0.0, false).expect("at least one body");
    Tree::new(bodies, &cube, cfg)
}

fn barnes_hut_crate(bodies: &[BhBody], cfg: &BhConfig) -> Vec<Vec3> {
    let tree = bh_tree(bodies, cfg);
    bodies
        .par_iter()
        .enumerate()
        .map(|(i, b)| barnes_hut::run_bh(b.p, i, &tree, cfg, &bh_force))
        .collect()
}

fn from_dvec3(v: &[DVec3]) -> Acc {
    [
        v.iter().map(|a| a.x).collect(),
        v.iter().map(|a| a.y).collect(),
        v.iter().map(|a| a.z).collect(),
    ]
}

fn from_vec3(v: &[Vec3]) -> Acc {
    [
        v.iter().map(|a| a.x).collect(),
        v.iter().map(|a| a.y).collect(),
        v.iter().map(|a| a.z).collect(),
    ]
}

fn panic_message(e: &(dyn Any + Send)) -> String {
    e.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| e.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "non-string panic payload".into())
}

/// Runs `f` once, catching a panic; also returns the wall time in seconds.
fn guarded<T>(f: impl FnOnce() -> T) -> (Result<T, String>, f64) {
    let t0 = Instant::now();
    let r = catch_unwind(AssertUnwindSafe(f)).map_err(|e| panic_message(&*e));
    (r, t0.elapsed().as_secs_f64())
}

/// Prints one error line; returns whether the method ran (no panic).
fn report(case: &Case, name: &str, run: (Result<Acc, String>, f64)) -> bool {
    let (res, secs) = run;
    match res {
        Err(msg) => {
            println!("  {name:<24} PANICKED: {msg}");
            false
        }
        Ok(acc) => {
            let bad = (0..case.n)
                .filter(|&i| !(0..3).all(|a| acc[a][i].is_finite()))
                .count();
            let e = force_error(&acc, &case.reference);
            let note = if bad > 0 {
                format!("  ({bad} bodies non-finite)")
            } else {
                String::new()
            };
            println!(
                "  {name:<24} {:>10.3e} {:>10.3e} {:>10.3e} {secs:>9.3}{note}",
                e.rms, e.p99, e.max
            );
            true
        }
    }
}

/// What `barnes_hut` leaves out, per target, for its default configuration.
fn barnes_hut_undercount(bodies: &[BhBody], cfg: &BhConfig) -> String {
    let n = bodies.len();
    let tree = bh_tree(bodies, cfg);
    // Nodes are sorted by id, so `id` is the index; body_ids holds every body under a node.
    let in_leaves: usize = tree
        .nodes
        .iter()
        .filter(|nd| nd.children.is_empty())
        .map(|nd| nd.body_ids.len())
        .sum();
    let capped = tree
        .nodes
        .iter()
        .filter(|nd| nd.children.is_empty() && nd.body_ids.len() > 1)
        .count();
    let mut path: Vec<Vec<u32>> = vec![Vec::new(); n];
    for nd in &tree.nodes {
        for &b in &nd.body_ids {
            path[b].push(nd.id as u32);
        }
    }
    // Accepted nodes are disjoint; the one holding the target is skipped whole by `run_bh`.
    // Bodies neither in it nor in another accepted node were never built into the tree.
    let per: Vec<(usize, usize)> = bodies
        .par_iter()
        .enumerate()
        .map(|(i, b)| {
            let (mut seen, mut with_self) = (0usize, 0usize);
            for leaf in tree.leaves(b.p, cfg) {
                if path[i].contains(&(leaf.id as u32)) {
                    with_self += leaf.body_ids.len().saturating_sub(1);
                } else {
                    seen += leaf.body_ids.len();
                }
            }
            (with_self, (n - 1).saturating_sub(seen + with_self))
        })
        .collect();
    let stat = |f: fn(&(usize, usize)) -> usize| {
        let hit = per.iter().filter(|p| f(p) > 0).count();
        let total: usize = per.iter().map(f).sum();
        let max = per.iter().map(f).max().unwrap_or(0);
        format!(
            "{hit} targets, mean {:.2}, max {max} bodies a target",
            total as f64 / n as f64
        )
    };
    let any = per.iter().filter(|p| p.0 + p.1 > 0).count();
    format!(
        "    barnes_hut tree: {} nodes; bodies in childless nodes {in_leaves} of {n} ({} never \
         built, depth-limit break); depth-capped leaves (>1 body) {capped}\n    \
         targets missing >= 1 other body: {any} of {n}\n    \
         near neighbours skipped with the target's node: {}\n    \
         lost to the depth-limit break: {}",
        tree.nodes.len(),
        n - in_leaves.min(n),
        stat(|p| p.0),
        stat(|p| p.1),
    )
}

/// Which peers ran in the error pass, and so are timed.
struct Runs {
    particular_bh: bool,
    particular_brute: bool,
    barnes_hut: bool,
    barnes_hut_secs: f64,
}

fn error_pass(case: &Case) -> Runs {
    let n = case.n;
    println!("N = {n}: relative force error vs DirectSum, one-shot wall time (s)");
    println!(
        "  {:<24} {:>10} {:>10} {:>10} {:>9}",
        "method", "rms", "p99", "max", "secs"
    );
    for theta in OUR_THETAS {
        let mut bh = slod_bh(theta);
        let run = guarded(|| {
            let mut acc = Acc::default();
            bh.accelerations(case.bodies(), &mut acc)
                .expect("our Barnes-Hut runs");
            acc
        });
        report(case, &format!("slod_bh_theta{theta}"), run);
    }
    let (r, s) = guarded(|| from_dvec3(&particular_bh(&case.pm)));
    let particular_bh = report(case, "particular_bh_theta0.5", (r, s));
    let particular_brute = if n <= BRUTE_MAX_N {
        let (r, s) = guarded(|| from_dvec3(&particular_brute(&case.pm)));
        report(case, "particular_brute_simd", (r, s))
    } else {
        false
    };
    let cfg = bh_config();
    let (r, barnes_hut_secs) = guarded(|| from_vec3(&barnes_hut_crate(&case.bhb, &cfg)));
    let barnes_hut = report(case, "barnes_hut_theta0.5", (r, barnes_hut_secs));
    if barnes_hut {
        match guarded(|| barnes_hut_undercount(&case.bhb, &cfg)) {
            (Ok(s), _) => println!("{s}"),
            (Err(msg), _) => println!("    barnes_hut undercount check PANICKED: {msg}"),
        }
    }
    Runs {
        particular_bh,
        particular_brute,
        barnes_hut,
        barnes_hut_secs,
    }
}

fn defaults(g: &mut BenchmarkGroup<'_, criterion::measurement::WallTime>) {
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4))
        .sampling_mode(SamplingMode::Flat);
}

fn gravity(c: &mut Criterion) {
    let cases: Vec<Case> = SIZES.into_iter().map(Case::new).collect();
    let runs: Vec<Runs> = cases.iter().map(error_pass).collect();

    let mut g = c.benchmark_group("gravity");
    defaults(&mut g);
    for (case, run) in cases.iter().zip(&runs) {
        let n = case.n;
        g.throughput(Throughput::Elements(n as u64));
        let mut acc = Acc::default();
        for theta in OUR_THETAS {
            let mut bh = slod_bh(theta);
            g.bench_function(BenchmarkId::new(format!("slod_bh_theta{theta}"), n), |b| {
                b.iter(|| bh.accelerations(case.bodies(), &mut acc).unwrap())
            });
        }
        if run.particular_bh {
            g.bench_function(BenchmarkId::new("particular_bh_theta0.5", n), |b| {
                b.iter(|| particular_bh(black_box(&case.pm)))
            });
        } else {
            println!("gravity/particular_bh_theta0.5/{n}: skipped (panicked)");
        }
        if run.particular_brute {
            g.bench_function(BenchmarkId::new("particular_brute_simd", n), |b| {
                b.iter(|| particular_brute(black_box(&case.pm)))
            });
        }
        if !run.barnes_hut {
            println!("gravity/barnes_hut_theta0.5/{n}: skipped (panicked)");
        } else if run.barnes_hut_secs > BARNES_HUT_MAX_SECS {
            println!(
                "gravity/barnes_hut_theta0.5/{n}: skipped, one evaluation took {:.1} s (> {} s)",
                run.barnes_hut_secs, BARNES_HUT_MAX_SECS
            );
        } else {
            let cfg = bh_config();
            g.warm_up_time(Duration::from_millis(500))
                .measurement_time(Duration::from_secs(1));
            g.bench_function(BenchmarkId::new("barnes_hut_theta0.5", n), |b| {
                b.iter(|| barnes_hut_crate(black_box(&case.bhb), &cfg))
            });
            defaults(&mut g);
        }
    }
    g.finish();

    let case = cases
        .iter()
        .find(|c| c.n == THREADS_N)
        .expect("THREADS_N is one of SIZES");
    let mut g = c.benchmark_group("gravity_threads");
    defaults(&mut g);
    g.throughput(Throughput::Elements(case.n as u64));
    let mut acc = Acc::default();
    let mut bh = slod_bh(0.5);
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("rayon pool builds");
        g.bench_function(BenchmarkId::new("slod_bh_theta0.5", threads), |b| {
            b.iter(|| pool.install(|| bh.accelerations(case.bodies(), &mut acc).unwrap()))
        });
    }
    g.finish();
}

/// No plots: criterion's plotters backend can panic on a missing font. The groups set their
/// own sample size (10), warm-up (1 s) and measurement time (4 s; 1 s for `barnes_hut`).
fn config() -> Criterion {
    Criterion::default()
        .without_plots()
        .sample_size(10)
        .with_profiler(PProfProfiler::new(250, Output::Flamegraph(None)))
}

criterion_group! {
    name = benches;
    config = config();
    targets = gravity
}
criterion_main!(benches);
