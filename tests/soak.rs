//! The soak (issue 20): long random sequences of operations through [`Simulation`] on both
//! field engines (the SLOD engine under both motion models, `auto` mode on for part of the
//! run, and the baseline): steps with random `dt`, spawns, kills, sets and gets, ROI moves and
//! parameter changes, `set_forces`, `set_emitter`, camera moves, `auto` on and off, and save
//! and load, bad inputs among them. After every operation the bookkeeping holds and every
//! particle alive is accounted for by id against an independent model: none lost, none
//! duplicated, none appearing from nowhere. Births are the fresh ids a step or a spawn hands
//! out; a particle gone after a step must have been due (its death time or lifetime passed)
//! or near the floor; gone after a kill, only the one killed; after anything else, none. The
//! SLOD engine's event queue must report exactly those births and deaths.
//!
//! `SLOD_SOAK=N` runs N operations per engine, the SLOD engine's split between its two models
//! (default 100,000: the CI size, about 35 s in release on a loaded 2-core machine; the full
//! soak, `SLOD_SOAK=1000000 cargo test --release --test soak`, took 4 min 2 s there, both
//! tests side by side), `SLOD_SOAK_SEED=S` another seed (default 20). A failure names the
//! engine, the seed, the operation's index and the operation. Runs repeat from their seed
//! except where `auto` mode is on: after its probe it decides on measured frame times.

use glam::Vec3;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;
use slod::collider::{Collider, Shape};
use slod::dynamics::field::{FieldForces, Wind};
use slod::dynamics::turbulence::Turbulence;
use slod::emitter::{EmissionVolume, Emitter, EmitterSpec};
use slod::motion::{MotionModel, SplitRule};
use slod::prelude::*;
use slod::system::auto::AutoPhase;
use slod::system::Event;
use slod::view::Camera;
use std::collections::{BTreeMap, BTreeSet};

const FLOOR: f32 = -2.5;
/// The shortest life an emitted particle can have: the lifetimes and jitters drawn below
/// (at least 0.2 s, jitter under 0.5).
const MIN_LIFE: f64 = 0.1;
/// Above this many particles alive, spawns turn into kills (the soak's population stays a
/// few thousand, so that every check stays cheap).
const CROWD: usize = 3_000;

/// One operation, with everything random already drawn (so that a failure prints it whole).
#[derive(Debug, Clone)]
enum Op {
    Step(f64),
    Spawn(ParticleInit),
    /// Kill the `k`-th live particle (mod the count), or, with `dead`, an id not alive.
    Kill {
        k: usize,
        dead: bool,
    },
    Set {
        k: usize,
        pos: Vec3,
        vel: Vec3,
    },
    Get {
        k: usize,
        dead: bool,
    },
    MoveRoi(usize, Region),
    RoiParams {
        r: usize,
        max_cluster: u32,
        cell_scale: f32,
    },
    Forces(FieldForces),
    /// A possibly invalid set of forces (NaN gravity), which must be refused.
    BadForces,
    Emitter {
        e: usize,
        spec: EmitterSpec,
        follow: Option<usize>,
    },
    Camera {
        first: usize,
        eye: Vec3,
        target: Vec3,
        fov: f32,
        far: f32,
    },
    Auto(bool),
    SaveLoad,
}

/// What the soak needs of an engine beyond [`Simulation`]: `None` where it has no such call.
trait Soaked: Simulation + Sized {
    const NAME: &'static str;
    fn spawn_one(&mut self, p: &ParticleInit) -> slod::Result<ParticleId>;
    fn forces(&mut self, f: FieldForces) -> slod::Result<()>;
    fn reload(&self) -> Self;
    fn check(&self) -> slod::Result<()>;
    fn events(&mut self) -> Option<Vec<Event>>;
    fn params(&mut self, _r: usize, _k: u32, _cell_scale: f32) -> Option<slod::Result<()>> {
        None
    }
    fn emitter(&mut self, _: usize, _: EmitterSpec, _: Option<usize>) -> Option<slod::Result<()>> {
        None
    }
    fn camera(&mut self, _first: usize, _cam: &Camera) -> Option<slod::Result<()>> {
        None
    }
    fn auto(&mut self, _on: bool) -> Option<()> {
        None
    }
    fn auto_phase(&self) -> Option<AutoPhase> {
        None
    }
}

impl Soaked for SlodSim {
    const NAME: &'static str = "SlodSim";
    fn spawn_one(&mut self, p: &ParticleInit) -> slod::Result<ParticleId> {
        self.spawn(p)
    }
    fn forces(&mut self, f: FieldForces) -> slod::Result<()> {
        self.set_forces(f)
    }
    fn reload(&self) -> Self {
        let mut bytes = Vec::new();
        self.save(&mut bytes).unwrap();
        let mut s = SlodSim::load(&bytes[..]).unwrap();
        // Recorded events are not saved: recording goes on in the loaded engine.
        s.record_events(true);
        s
    }
    fn check(&self) -> slod::Result<()> {
        self.check_invariants()
    }
    fn events(&mut self) -> Option<Vec<Event>> {
        Some(self.drain_events())
    }
    fn params(&mut self, r: usize, k: u32, cell_scale: f32) -> Option<slod::Result<()>> {
        Some(self.roi_params(r).and_then(|p| {
            let p = RoiParams {
                max_cluster: k,
                cell_size: p.cell_size * cell_scale,
                ..p
            };
            self.set_roi_params(r, p)
        }))
    }
    fn emitter(
        &mut self,
        e: usize,
        spec: EmitterSpec,
        f: Option<usize>,
    ) -> Option<slod::Result<()>> {
        Some(self.set_emitter(e, spec, f))
    }
    fn camera(&mut self, first: usize, cam: &Camera) -> Option<slod::Result<()>> {
        Some(self.set_camera(first, cam))
    }
    fn auto(&mut self, on: bool) -> Option<()> {
        self.set_auto(on);
        Some(())
    }
    fn auto_phase(&self) -> Option<AutoPhase> {
        self.auto().map(|a| a.phase())
    }
}

impl Soaked for BaselineSim {
    const NAME: &'static str = "BaselineSim";
    fn spawn_one(&mut self, p: &ParticleInit) -> slod::Result<ParticleId> {
        self.spawn(p)
    }
    fn forces(&mut self, f: FieldForces) -> slod::Result<()> {
        self.set_forces(f)
    }
    fn reload(&self) -> Self {
        let mut bytes = Vec::new();
        self.save(&mut bytes).unwrap();
        BaselineSim::load(&bytes[..]).unwrap()
    }
    fn check(&self) -> slod::Result<()> {
        Ok(())
    }
    fn events(&mut self) -> Option<Vec<Event>> {
        None
    }
}

/// The grid box of the background, which the camera's ROIs are clipped to.
fn world() -> Aabb {
    Aabb::new(Vec3::splat(-6.0), Vec3::splat(6.0))
}

fn spec(position: Vec3, direction: Vec3, rate: f32, lifetime: f32) -> EmitterSpec {
    EmitterSpec {
        position,
        direction,
        spread: 0.4,
        speed: 4.0,
        speed_jitter: 0.2,
        rate,
        lifetime,
        lifetime_jitter: 0.3,
        mass: 0.5,
        start: 0.0,
    }
}

/// Two view ROIs (the camera's), a fine ROI round the first nozzle, a speed-banded one, the
/// background; two emitters (one over a volume), a floor and a ball to bounce off.
fn scene(model: MotionModel) -> Scene {
    let cam = Camera::new(Vec3::new(0.0, 1.0, 8.0), Vec3::ZERO, 0.8, 1.5, 0.1, 20.0).unwrap();
    let [centre, view] = cam
        .rois(
            world(),
            RoiParams::new(2, 0.1, 0.3, 1.2).unwrap(),
            RoiParams::new(8, 0.3, 0.4, 1.4).unwrap(),
        )
        .unwrap();
    let fine = Roi::new(
        "fine",
        Region::Box(Aabb::around(Vec3::ZERO, 0.8)),
        RoiParams::new(4, 0.2, 0.4, 1.3).unwrap(),
    )
    .unwrap();
    let speedy = Roi::new(
        "speed-banded",
        Region::Box(Aabb::around(Vec3::new(2.0, 0.0, 0.0), 1.5)),
        RoiParams::new(12, 0.5, 0.6, 1.5).unwrap(),
    )
    .unwrap()
    .with_axis(PhysicalAxis::new(Quantity::Speed, vec![1.0, 3.0]).unwrap());
    let bg = Roi::new(
        "background",
        Region::Everywhere { grid: world() },
        RoiParams::new(16, 0.7, 0.8, 2.0).unwrap(),
    )
    .unwrap();
    let e0 = Emitter::new(spec(Vec3::ZERO, Vec3::Y, 600.0, 0.8), 3).unwrap();
    let e1 = Emitter::new(spec(Vec3::new(-2.0, 1.0, 0.0), Vec3::X, 400.0, 1.2), 4)
        .unwrap()
        .with_volume(EmissionVolume::new(Vec3::new(0.3, 0.1, 0.3), 8).unwrap())
        .unwrap();
    let ball = Shape::Sphere {
        centre: Vec3::new(1.0, -1.0, 0.0),
        radius: 0.5,
    };
    Scene {
        forces: FieldForces::new(Vec3::new(0.0, -9.81, 0.0), Some(0.05), None).unwrap(),
        emitters: vec![e0, e1],
        floor: Some(FLOOR),
        rois: vec![centre, view, fine, speedy, bg],
        dt: 1.0 / 60.0,
        topdown_every: 3,
        model,
        split_rule: SplitRule::default(),
        colliders: vec![Collider::new(ball, 0.5, 0.1).unwrap()],
    }
}

fn v3(rng: &mut Pcg64, r: f32) -> Vec3 {
    Vec3::new(
        rng.random_range(-r..r),
        rng.random_range(-r..r),
        rng.random_range(-r..r),
    )
}

/// One random operation at simulated time `now`; `rois` ROIs, `emitters` emitters.
fn draw(rng: &mut Pcg64, now: f64, rois: usize, emitters: usize) -> Op {
    let k = rng.random::<u32>() as usize;
    let bad = rng.random_bool(0.04);
    match rng.random_range(0..100) {
        0..32 => Op::Step(if bad {
            [0.0, -0.01, f64::NAN, f64::INFINITY, 1e-60, 2.0][k % 6]
        } else {
            rng.random_range(0.002..0.05)
        }),
        32..44 => Op::Spawn(ParticleInit {
            pos: if bad { Vec3::NAN } else { v3(rng, 3.0) },
            vel: v3(rng, 3.0),
            mass: if bad && k.is_multiple_of(2) {
                -1.0
            } else {
                rng.random_range(0.0..2.0)
            },
            death_time: if rng.random_bool(0.3) {
                f32::INFINITY
            } else {
                (now + rng.random_range(0.0..3.0)) as f32
            },
        }),
        44..54 => Op::Kill { k, dead: bad },
        54..62 => Op::Set {
            k,
            pos: if bad {
                Vec3::new(0.0, f32::NAN, 0.0)
            } else {
                v3(rng, 3.0)
            },
            vel: v3(rng, 4.0),
        },
        62..66 => Op::Get { k, dead: bad },
        66..72 => {
            let r = k % (rois + 1);
            let region = if r + 1 == rois && !bad {
                Region::Everywhere {
                    grid: Aabb::around(v3(rng, 1.0), rng.random_range(3.0..8.0)),
                }
            } else if bad {
                Region::Box(Aabb::new(Vec3::ONE, Vec3::ZERO))
            } else {
                Region::Box(Aabb::around(v3(rng, 2.5), rng.random_range(0.2..2.5)))
            };
            Op::MoveRoi(r, region)
        }
        72..77 => Op::RoiParams {
            r: k % (rois + 1),
            max_cluster: [0, 1, 2, 4, 8, 16, 32, 64][k % 8],
            cell_scale: if rng.random_bool(0.3) {
                rng.random_range(0.5..2.0)
            } else {
                1.0
            },
        },
        77..81 => {
            if bad {
                return Op::BadForces;
            }
            let g = Vec3::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-12.0..1.0),
                rng.random_range(-2.0..2.0),
            );
            let drag = rng.random_bool(0.7).then(|| rng.random_range(0.0..0.3));
            let wind = (drag.is_some() && rng.random_bool(0.5)).then(|| Wind {
                base: v3(rng, 3.0),
                shear: v3(rng, 0.5),
            });
            let mut f = FieldForces::new(g, drag, wind).unwrap();
            if drag.is_some() && rng.random_bool(0.2) {
                let t =
                    Turbulence::new(v3(rng, 2.0), rng.random_range(0.0..2.0), 2.0, 0.5, k as u32)
                        .unwrap();
                f = f.with_turbulence(t).unwrap();
            }
            Op::Forces(f)
        }
        81..86 => {
            let mut s = spec(
                Vec3::new(
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-1.5..2.0),
                    rng.random_range(-2.0..2.0),
                ),
                v3(rng, 1.0) + Vec3::Y * 0.1,
                rng.random_range(0.0..900.0),
                rng.random_range(0.2..1.5),
            );
            s.start = now + rng.random_range(-1.0..1.0);
            if bad {
                s.rate = -1.0;
            }
            Op::Emitter {
                e: k % (emitters + 1),
                spec: s,
                follow: rng.random_bool(0.3).then_some(2),
            }
        }
        86..97 => Op::Camera {
            first: if bad { rois } else { 0 },
            eye: v3(rng, 10.0),
            target: v3(rng, 2.0),
            fov: rng.random_range(0.2..2.0),
            far: rng.random_range(1.0..30.0),
        },
        97 => Op::Auto(rng.random_bool(0.5)),
        _ => Op::SaveLoad,
    }
}

/// What the model knows of a live particle: a spawned one's death time, or when an emitted
/// one was born (the start of its step).
#[derive(Debug, Clone, Copy)]
enum Known {
    Spawned { death: f32 },
    Emitted { born: f64 },
}

/// The live particles' ids as the engine holds them, sorted, with their heights and vertical
/// speeds; an error if an id is held twice or the count disagrees.
fn held<S: Simulation>(sim: &S) -> std::result::Result<BTreeMap<u64, (f32, f32)>, String> {
    let mut p = Particles::default();
    sim.snapshot(&mut p);
    let mut vel = [Vec::new(), Vec::new(), Vec::new()];
    sim.velocities_axes(&mut vel);
    if p.len() != sim.particles() || vel[1].len() != p.len() {
        return Err(format!(
            "{} ids, {} velocities, particles() says {}",
            p.len(),
            vel[1].len(),
            sim.particles()
        ));
    }
    let mut out = BTreeMap::new();
    for ((id, &y), &vy) in p.id.iter().zip(&p.pos[1]).zip(&vel[1]) {
        if out.insert(id.raw(), (y, vy)).is_some() {
            return Err(format!("particle {} is held twice", id.raw()));
        }
    }
    Ok(out)
}

/// The soak of one engine: `ops` operations from `seed`, the first `auto_from` of them
/// leaving `auto` mode as it is (operations that would switch it step instead), the rest
/// switching it at random. Returns the `auto` phases seen.
fn soak<S: Soaked>(
    mut sim: S,
    seed: u64,
    ops: usize,
    auto_from: usize,
    label: &str,
) -> Vec<AutoPhase> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let rois = 5;
    let emitters = 2;
    let mut model: BTreeMap<u64, Known> = BTreeMap::new();
    let mut steps = 0usize;
    let mut stats = [0usize; 3]; // births, deaths, refused operations
    let mut phases = Vec::new();
    let (mut alive, mut bodies) = (0usize, 0usize);
    for i in 0..ops {
        let mut op = draw(&mut rng, sim.time(), rois, emitters);
        if matches!(op, Op::Spawn(_)) && model.len() > CROWD {
            op = Op::Kill { k: i, dead: false };
        }
        if matches!(op, Op::Auto(_)) && i < auto_from {
            op = Op::Step(1.0 / 60.0);
        }
        if let Err(e) = apply(&mut sim, &op, &mut model, &mut stats) {
            panic!(
                "soak of {} ({label}), seed {seed}, operation {i} of {ops} ({steps} steps, t = {:.3} s): {op:?}: {e}",
                S::NAME,
                sim.time()
            );
        }
        steps += usize::from(matches!(op, Op::Step(_)));
        alive += sim.particles();
        bodies += sim.clusters();
        if let Some(p) = sim.auto_phase().filter(|p| !phases.contains(p)) {
            phases.push(p);
        }
    }
    println!(
        "soak of {} ({label}): {ops} operations, {steps} steps to t = {:.1} s, {:.0} particles in {:.0} bodies on average, {} births, {} deaths, {} refused, {} alive at the end",
        S::NAME,
        sim.time(),
        alive as f64 / ops as f64,
        bodies as f64 / ops as f64,
        stats[0],
        stats[1],
        stats[2],
        model.len()
    );
    assert!(stats[0] > 0 && stats[1] > 0 && stats[2] > 0, "{stats:?}");
    phases
}

/// Applies `op`, then checks the bookkeeping and the accounting.
fn apply<S: Soaked>(
    sim: &mut S,
    op: &Op,
    model: &mut BTreeMap<u64, Known>,
    stats: &mut [usize; 3],
) -> std::result::Result<(), String> {
    let before_next = sim.next_id().raw();
    let t0 = sim.time();
    let pick = |k: usize| model.keys().nth(k % model.len().max(1)).copied();
    // Heights and speeds before a step: a particle gone after it must have been near the floor
    // unless it was due.
    let pre = if matches!(op, Op::Step(_)) {
        Some(held(sim)?)
    } else {
        None
    };
    let mut spawned = None;
    let mut killed = None;
    let refused = |r: slod::Result<()>, stats: &mut [usize; 3]| {
        if r.is_err() {
            stats[2] += 1;
        }
    };
    match op {
        Op::Step(dt) => {
            let ok = dt.is_finite()
                && *dt > 0.0
                && (*dt as f32) > 0.0
                && *dt <= slod::system::MAX_FIELD_DT;
            let r = sim.step(*dt);
            if r.is_ok() != ok {
                return Err(format!("step({dt}) gave {r:?}"));
            }
            if r.is_err() && sim.time() != t0 {
                return Err("a refused step moved the clock".into());
            }
            refused(r, stats);
        }
        Op::Spawn(p) => match sim.spawn_one(p) {
            Ok(id) => {
                if id.raw() != before_next {
                    return Err(format!(
                        "spawn gave id {}, next was {before_next}",
                        id.raw()
                    ));
                }
                spawned = Some(id.raw());
                model.insert(
                    id.raw(),
                    Known::Spawned {
                        death: p.death_time,
                    },
                );
            }
            Err(_) if p.validate().is_err() => stats[2] += 1,
            Err(e) => return Err(format!("a valid spawn was refused: {e}")),
        },
        Op::Kill { k, dead } => {
            if *dead {
                let id = ParticleId::from_raw(before_next + *k as u64 % 5);
                if sim.kill(id).is_ok() {
                    return Err(format!("killing {} (never born) worked", id.raw()));
                }
                stats[2] += 1;
            } else if let Some(id) = pick(*k) {
                sim.kill(ParticleId::from_raw(id))
                    .map_err(|e| format!("killing live {id}: {e}"))?;
                killed = Some(id);
            }
        }
        Op::Set { k, pos, vel } => {
            if let Some(id) = pick(*k) {
                let id = ParticleId::from_raw(id);
                match sim.set(id, *pos, *vel) {
                    Ok(()) => {
                        let (q, w) = sim.get(id).map_err(|e| format!("get after set: {e}"))?;
                        let near = |a: Vec3, b: Vec3| (a - b).length() <= 1e-4 * (1.0 + b.length());
                        if !near(q, *pos) || !near(w, *vel) {
                            return Err(format!("set {pos} {vel}, got {q} {w}"));
                        }
                    }
                    Err(_) if !pos.is_finite() => stats[2] += 1,
                    Err(e) => return Err(format!("a valid set was refused: {e}")),
                }
            }
        }
        Op::Get { k, dead } => {
            if *dead {
                if sim.get(ParticleId::from_raw(before_next + 1)).is_ok() {
                    return Err("an unborn particle has a state".into());
                }
                stats[2] += 1;
            } else if let Some(id) = pick(*k) {
                let (p, v) = sim
                    .get(ParticleId::from_raw(id))
                    .map_err(|e| format!("get({id}) of a live particle: {e}"))?;
                if !(p.is_finite() && v.is_finite()) {
                    return Err(format!("particle {id} is at {p} with velocity {v}"));
                }
            }
        }
        Op::MoveRoi(r, region) => refused(sim.set_roi_region(*r, *region), stats),
        Op::RoiParams {
            r,
            max_cluster,
            cell_scale,
        } => {
            if let Some(r) = sim.params(*r, *max_cluster, *cell_scale) {
                refused(r, stats);
            }
        }
        Op::Forces(f) => sim
            .forces(*f)
            .map_err(|e| format!("valid forces refused: {e}"))?,
        Op::BadForces => {
            let bad = FieldForces {
                gravity: Vec3::new(0.0, f32::NAN, 0.0),
                drag: None,
                wind: None,
                turbulence: None,
            };
            if sim.forces(bad).is_ok() {
                return Err("NaN gravity was taken".into());
            }
            stats[2] += 1;
        }
        Op::Emitter { e, spec, follow } => {
            if let Some(r) = sim.emitter(*e, *spec, *follow) {
                refused(r, stats);
            }
        }
        Op::Camera {
            first,
            eye,
            target,
            fov,
            far,
        } => {
            if let Ok(cam) = Camera::new(*eye, *target, *fov, 1.5, 0.1, *far) {
                if let Some(r) = sim.camera(*first, &cam) {
                    refused(r, stats);
                }
            }
        }
        Op::Auto(on) => {
            sim.auto(*on);
        }
        Op::SaveLoad => {
            let loaded = sim.reload();
            let (a, b) = (held(sim)?, held(&loaded)?);
            let mut pa = [Vec::new(), Vec::new(), Vec::new()];
            let mut pb = [Vec::new(), Vec::new(), Vec::new()];
            sim.positions_axes(&mut pa);
            loaded.positions_axes(&mut pb);
            let bits = |p: &[Vec<f32>; 3]| -> Vec<u32> {
                p.iter().flatten().map(|x| x.to_bits()).collect()
            };
            if a.keys().ne(b.keys())
                || bits(&pa) != bits(&pb)
                || loaded.time() != sim.time()
                || loaded.next_id() != sim.next_id()
            {
                return Err("the loaded simulation differs from the saved one".into());
            }
            *sim = loaded;
        }
    }
    sim.check()
        .map_err(|e| format!("bookkeeping after the operation: {e}"))?;
    let now = held(sim)?;
    // Births: exactly the fresh ids handed out, all alive (lifetimes outlast a step, nozzles
    // stay above the floor).
    let next = sim.next_id().raw();
    let mut born = BTreeSet::new();
    for id in before_next..next {
        if Some(id) == spawned {
            continue;
        }
        if !matches!(op, Op::Step(_)) {
            return Err(format!("id {id} was handed out outside a step or spawn"));
        }
        if !now.contains_key(&id) {
            return Err(format!(
                "particle {id} was born and is gone in the same step"
            ));
        }
        model.insert(id, Known::Emitted { born: t0 });
        born.insert(id);
    }
    stats[0] += born.len() + usize::from(spawned.is_some());
    if let Some(&id) = now.keys().find(|id| !model.contains_key(id)) {
        return Err(format!(
            "particle {id} is alive but was never born or already died"
        ));
    }
    // Deaths: what the model holds and the engine does not.
    let gone: Vec<u64> = model
        .keys()
        .filter(|id| !now.contains_key(id))
        .copied()
        .collect();
    stats[1] += gone.len();
    match (op, &pre) {
        (Op::Step(dt), Some(pre)) => {
            let t = sim.time();
            for id in &gone {
                let due = match model[id] {
                    Known::Spawned { death } => f64::from(death) <= t + 1e-3 + 1e-6 * t,
                    Known::Emitted { born } => t >= born + MIN_LIFE - 1e-3,
                };
                let (y, vy) = pre[id];
                let near_floor = y - FLOOR <= (vy.abs() + 30.0) * *dt as f32 + 0.05;
                if !(due || near_floor) {
                    return Err(format!(
                        "particle {id} ({:?}) vanished at t = {t:.4}: not due, and at y = {y} (vy {vy}) before the step",
                        model[id]
                    ));
                }
            }
        }
        _ => {
            let expected: Vec<u64> = killed.into_iter().collect();
            if gone != expected {
                return Err(format!("{gone:?} gone, {expected:?} killed"));
            }
        }
    }
    for id in &gone {
        model.remove(id);
    }
    // The event queue reports the same births and deaths.
    if let Some(events) = sim.events() {
        let (mut eb, mut ed) = (BTreeSet::new(), BTreeSet::new());
        for e in events {
            match e {
                Event::Born { first, count } => {
                    eb.extend(first.raw()..first.raw() + count);
                }
                Event::Died { id } => {
                    if !ed.insert(id.raw()) {
                        return Err(format!("{} reported dead twice", id.raw()));
                    }
                }
                Event::Merged(_) | Event::Split { .. } => {}
            }
        }
        born.extend(spawned);
        let gone: BTreeSet<u64> = gone.into_iter().collect();
        if eb != born || ed != gone {
            return Err(format!(
                "events: born {eb:?}, died {ed:?}; the ids say born {born:?}, died {gone:?}"
            ));
        }
    }
    if model.len() != now.len() {
        return Err(format!(
            "{} alive, the model has {}",
            now.len(),
            model.len()
        ));
    }
    Ok(())
}

fn settings() -> (usize, u64) {
    let var = |name: &str, default: u64| {
        std::env::var(name)
            .ok()
            .map(|v| {
                v.parse::<u64>()
                    .unwrap_or_else(|_| panic!("{name}={v} is not a number"))
            })
            .unwrap_or(default)
    };
    (
        var("SLOD_SOAK", 100_000) as usize,
        var("SLOD_SOAK_SEED", 20),
    )
}

#[test]
fn the_slod_engine_accounts_for_every_particle_through_a_long_random_soak() {
    let (ops, seed) = settings();
    for (model, seed) in [(MotionModel::Rigid, seed), (MotionModel::Linear, seed + 1)] {
        let mut sim = SlodSim::new(&scene(model)).unwrap();
        sim.record_events(true);
        // `auto` is on by default and stays on through the first quarter: its warm-up, probe and
        // decision run, their switches moving particles between the tree and the loose
        // store; then operations turn it off and on at random.
        let phases = soak(sim, seed, ops / 2, ops / 8, &format!("{model}"));
        assert!(
            phases.contains(&AutoPhase::Probe)
                && (phases.contains(&AutoPhase::Clustered) || phases.contains(&AutoPhase::Loose)),
            "{model}: auto went through {phases:?}"
        );
    }
}

#[test]
fn the_baseline_accounts_for_every_particle_through_a_long_random_soak() {
    let (ops, seed) = settings();
    let sim = BaselineSim::new(&scene(MotionModel::Rigid)).unwrap();
    soak(sim, seed + 2, ops, 0, "baseline");
}
