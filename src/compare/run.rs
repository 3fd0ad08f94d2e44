//! `slod run`: one scene, one engine, a line about once per simulated second, per-frame
//! records (phase times, counts, cost per item, the governor's decisions), a summary of the
//! step times at the end (mean, median, p95, p99, max: [`Spread`]), and the positions and a
//! snapshot when asked.
//!
//! Memory does not grow with a run's length (issue 20): `--json` records are written to the
//! file as the run goes ([`JsonFrames`]), the field summary reads the frames of the last
//! [`STEADY_S`] seconds ([`Window`]) and running tallies, and the N-body summary's spread
//! of every step comes from [`StepTimes`].

use super::scenes::{gravity, with_quadrupoles};
use super::step_times::StepTimes;
use super::window::Window;
use super::{bar, median, NbodyBox, Spread};
use crate::bandwidth::triad_gbs;
use crate::governor::{FrameCost, Governor, Policy};
use crate::prelude::*;
use crate::scene::NbodyScene;
use crate::system::field_baseline::BYTES_PER_PARTICLE;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Largest background cluster size the governor of `slod run` may set.
pub const GOVERNOR_MAX_CLUSTER: u32 = 512;

/// The field summary's steady state: the last this many simulated seconds (the whole run if
/// shorter).
pub const STEADY_S: f64 = 3.0;

/// One field step as `slod run --json` records it.
#[derive(Debug, Clone, Serialize)]
#[allow(missing_docs)]
pub struct FieldFrame {
    pub time: f64,
    pub particles: usize,
    pub clusters: usize,
    pub mean_cluster_size: f64,
    pub step_ms: f64,
    pub spawn_ms: f64,
    pub dynamics_ms: f64,
    pub cull_ms: f64,
    pub relocation_ms: f64,
    pub extraction_ms: f64,
    /// Particles inside a collider after the step (must stay 0).
    pub penetrations: usize,
    /// This step's births, deaths and relocations.
    pub births: u64,
    pub deaths: u64,
    pub relocations: u64,
    /// Each phase's time over its count (dynamics per body, spawn per birth, cull per death,
    /// relocation per relocation); `null` where the count is zero.
    pub ns_per_cluster: Option<f64>,
    pub ns_per_birth: Option<f64>,
    pub ns_per_death: Option<f64>,
    pub ns_per_relocation: Option<f64>,
    /// Cumulative since the start.
    pub bottom_up_hops: u64,
    pub top_down_searches: u64,
    pub merges: u64,
    pub splits: u64,
    /// The governor's budget (`null` without one).
    pub budget_ms: Option<f64>,
    /// The frame time the governor read: the step's own clock.
    pub frame_ms: f64,
    /// The background ROI's maximum cluster size now (`null` without a governor).
    pub max_cluster: Option<u32>,
    /// Every ROI's maximum cluster size now, precedence order (`null` without a governor).
    pub roi_max_cluster: Option<Vec<u32>>,
}

/// What `slod run fountain|cones` does besides the scene.
#[derive(Debug, Clone, Default)]
pub struct FieldRun {
    /// Every particle simulated by the baseline.
    pub no_slod: bool,
    /// Keep `auto` mode off ([`SlodSim::set_auto`]): the ROIs cluster as configured. A
    /// governor turns it off too (it sets the sizes itself).
    pub no_auto: bool,
    /// Simulated seconds.
    pub seconds: f64,
    /// Hold this frame budget (ms) with a governor of this policy.
    pub budget: Option<(f64, Policy)>,
    /// Write the live particles sorted by id here at the end.
    pub positions_out: Option<PathBuf>,
    /// Save the simulation here at the end.
    pub save: Option<PathBuf>,
    /// Start from a simulation saved here.
    pub load: Option<PathBuf>,
    /// Write the per-frame records here as a JSON array, as the run goes.
    pub json: Option<PathBuf>,
}

fn open(path: &Path) -> Result<std::fs::File> {
    std::fs::File::open(path).map_err(|e| SlodError::io(path, &e))
}

fn create(path: &Path) -> Result<std::io::BufWriter<std::fs::File>> {
    std::fs::File::create(path)
        .map(std::io::BufWriter::new)
        .map_err(|e| SlodError::io(path, &e))
}

/// The snapshot a run with no scene named resumes: `--load` is then required.
fn snapshot_path(load: Option<&Path>) -> Result<&Path> {
    load.ok_or(SlodError::Incompatible {
        option: "no scene",
        why: "give a scene name, --scene FILE or --load SNAPSHOT",
    })
}

/// `slod run --load F` with no scene named: the field SLOD simulation saved in `F` (its
/// snapshot says what it holds, [`crate::snapshot`]) runs on as [`field`] runs a scene.
pub fn field_snapshot(how: &FieldRun) -> Result<()> {
    let path = snapshot_path(how.load.as_deref())?;
    let sim = SlodSim::load(std::io::BufReader::new(open(path)?))?;
    field_with(sim, "snapshot", how)
}

/// `slod run fountain|cones|storm`: runs `scene` as `how` says, printing as it goes and
/// writing the frames to `how.json` if given.
pub fn field(scene: &Scene, name: &str, how: &FieldRun) -> Result<()> {
    if how.no_slod && (how.budget.is_some() || how.save.is_some() || how.load.is_some()) {
        return Err(SlodError::Incompatible {
            option: "--budget-ms, --save or --load with --no-slod",
            why: "the governor and snapshots keep a SLOD simulation",
        });
    }
    if how.no_slod {
        let gbs = triad_gbs(1 << 25, 5);
        println!("memory bandwidth (parallel triad): {gbs:.1} GB/s");
        let mut sim = BaselineSim::new(scene)?;
        let mut none = |_: &mut BaselineSim, _: &FrameCost| Ok(None);
        let colliders = &scene.colliders;
        let mut json = JsonFrames::create(how.json.as_deref())?;
        field_loop(
            &mut sim,
            name,
            how,
            colliders,
            |_| [0; 4],
            &mut none,
            Some(gbs),
            &mut json,
        )?;
        return json.finish();
    }
    // A snapshot named with a scene must have been made from it (its header's scene digest).
    let sim = match &how.load {
        Some(path) => SlodSim::load_for(std::io::BufReader::new(open(path)?), scene)?,
        None => SlodSim::new(scene)?,
    };
    field_with(sim, name, how)
}

/// [`field`] from its engine on: `auto`, the governor, the loop, the save.
fn field_with(mut sim: SlodSim, name: &str, how: &FieldRun) -> Result<()> {
    // Created first, so that a path that cannot be written fails before the run, not after.
    let mut json = JsonFrames::create(how.json.as_deref())?;
    if how.no_auto || how.budget.is_some() {
        sim.set_auto(false);
    }
    let base = (0..sim.tree().rois().len())
        .map(|r| sim.roi_params(r))
        .collect::<Result<Vec<_>>>()?;
    let mut gov = how
        .budget
        .map(|(b, policy)| {
            let sizes = base.iter().map(|p| p.max_cluster).collect();
            Governor::new(b, policy, sizes, GOVERNOR_MAX_CLUSTER)
        })
        .transpose()?;
    let mut govern = |s: &mut SlodSim, c: &FrameCost| -> Result<Governed> {
        let Some(g) = gov.as_mut() else {
            return Ok(None);
        };
        let settings = g.observe(c);
        s.apply_governor(&base, &settings)?;
        Ok(Some((g.budget_ms(), settings.max_cluster)))
    };
    let counters = |s: &SlodSim| {
        let st = s.tree_stats();
        [
            st.bottom_up_hops,
            st.top_down_searches,
            st.merges,
            st.splits,
        ]
    };
    let colliders = sim.colliders().to_vec();
    field_loop(
        &mut sim,
        name,
        how,
        &colliders,
        counters,
        &mut govern,
        None,
        &mut json,
    )?;
    if let Some(path) = &how.save {
        sim.save(&mut create(path)?)?;
        println!(
            "saved the simulation at t = {:.3} s to {}",
            sim.time(),
            path.display()
        );
    }
    json.finish()
}

/// What a governor decided after a frame: its budget and every ROI's size.
type Governed = Option<(f64, Vec<u32>)>;

#[allow(clippy::too_many_arguments)]
fn field_loop<S: Simulation<Timings = StepTimings>>(
    sim: &mut S,
    name: &str,
    how: &FieldRun,
    colliders: &[crate::collider::Collider],
    counters: impl Fn(&S) -> [u64; 4],
    govern: &mut dyn FnMut(&mut S, &FrameCost) -> Result<Governed>,
    bandwidth: Option<f64>,
    json: &mut JsonFrames,
) -> Result<()> {
    let steps = ((how.seconds / sim.dt()).round() as usize).max(1);
    let mut out = [Vec::new(), Vec::new(), Vec::new()];
    // What the summary reads: the last seconds' frames and, for the governor, a tally of
    // the whole run; the frames themselves go to the JSON file as they come.
    let mut recent = Window::new(STEADY_S);
    let mut tally = GovernorTally::default();
    let mut next_print = 1.0;
    let pb = bar(steps, name);
    for _ in 0..steps {
        sim.advance()?;
        pb.inc(1);
        let t = Instant::now();
        sim.positions_axes(&mut out);
        std::hint::black_box(&out);
        let extraction_ms = t.elapsed().as_secs_f64() * 1e3;
        let tm = sim.timings();
        let [bottom_up_hops, top_down_searches, merges, splits] = counters(sim);
        let particles = sim.particles();
        let clusters = sim.clusters();
        let n = sim.counts();
        let [ns_per_cluster, ns_per_birth, ns_per_death, ns_per_relocation] = n.ns_per_item(&tm);
        let governed = govern(sim, &FrameCost::of_step(&tm, &n))?;
        let f = FieldFrame {
            time: sim.time(),
            particles,
            clusters,
            mean_cluster_size: particles as f64 / clusters.max(1) as f64,
            step_ms: tm.total(),
            spawn_ms: tm.spawn_ms,
            dynamics_ms: tm.dynamics_ms,
            cull_ms: tm.cull_ms,
            relocation_ms: tm.relocation_ms,
            extraction_ms,
            births: n.births,
            deaths: n.deaths,
            relocations: n.relocations,
            ns_per_cluster,
            ns_per_birth,
            ns_per_death,
            ns_per_relocation,
            bottom_up_hops,
            top_down_searches,
            merges,
            splits,
            penetrations: crate::collider::penetrations(colliders, &out),
            budget_ms: governed.as_ref().map(|g| g.0),
            frame_ms: tm.total(),
            max_cluster: governed.as_ref().and_then(|g| g.1.last().copied()),
            roi_max_cluster: governed.map(|g| g.1),
        };
        if f.time + 1e-9 >= next_print {
            next_print += 1.0;
            let line = field_line(&f, bandwidth);
            // `suspend`, not `println` on the bar: the latter prints nothing when the bar is
            // hidden (output piped to a file).
            pb.suspend(|| println!("{line}"));
        }
        json.push(&f)?;
        tally.add(&f);
        recent.push(f.time, f);
    }
    pb.finish_and_clear();
    let last: Vec<&FieldFrame> = recent.iter().collect();
    print_steady_state(&last);
    print_governed(&tally, &last);
    if let Some(path) = &how.positions_out {
        let mut p = Particles::default();
        sim.snapshot(&mut p);
        let mut order: Vec<usize> = (0..p.len()).collect();
        order.sort_unstable_by_key(|&i| p.id[i]);
        let pos: [Vec<f32>; 3] =
            std::array::from_fn(|a| order.iter().map(|&i| p.pos[a][i]).collect());
        write_positions(path, &pos)?;
    }
    Ok(())
}

/// The line `slod run` prints about once a simulated second.
fn field_line(f: &FieldFrame, bandwidth: Option<f64>) -> String {
    let mut line = format!(
        "t={:5.2}s particles={:8} clusters={:8} mean size={:6.2}  step {:7.3} ms (spawn {:.3}, dynamics {:.3}, cull {:.3}, relocation {:.3}) extraction {:.3} ms",
        f.time, f.particles, f.clusters, f.mean_cluster_size, f.step_ms, f.spawn_ms, f.dynamics_ms, f.cull_ms, f.relocation_ms, f.extraction_ms
    );
    let ns = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.0}"));
    line += &format!(
        "  births {} ({} ns each), deaths {} ({} ns), relocations {} ({} ns), {} ns a body",
        f.births,
        ns(f.ns_per_birth),
        f.deaths,
        ns(f.ns_per_death),
        f.relocations,
        ns(f.ns_per_relocation),
        ns(f.ns_per_cluster)
    );
    if let (Some(b), Some(k)) = (f.budget_ms, f.max_cluster) {
        line += &format!("  budget {b:.3} ms, max cluster {k}");
    }
    if let Some(gbs) = bandwidth {
        let bytes = (f.particles * BYTES_PER_PARTICLE) as f64;
        line += &format!(
            "  dynamics moves {:.1} MB at {:.1} GB/s ({:.0}% of triad)",
            bytes / 1e6,
            bytes / (f.dynamics_ms * 1e6),
            100.0 * bytes / (f.dynamics_ms * 1e6) / gbs
        );
    }
    line
}

/// Writes positions (already in id order) as little-endian `f32` x, y, z per particle.
pub fn write_positions(path: &Path, pos: &[Vec<f32>; 3]) -> Result<()> {
    let mut bytes = Vec::with_capacity(pos[0].len() * 12);
    for i in 0..pos[0].len() {
        for axis in pos {
            bytes.extend_from_slice(&axis[i].to_le_bytes());
        }
    }
    std::fs::write(path, bytes).map_err(|e| SlodError::io(path, &e))?;
    println!(
        "wrote {} positions (sorted by id, f32 LE x y z) to {}",
        pos[0].len(),
        path.display()
    );
    Ok(())
}

/// A governed run's frames counted as they come: the budget (the first frame's), frames after
/// the first second, and of those the ones within 1.1 budgets.
#[derive(Debug, Clone, Copy, Default)]
struct GovernorTally {
    budget: Option<f64>,
    after: usize,
    within: usize,
}

impl GovernorTally {
    fn add(&mut self, f: &FieldFrame) {
        let Some(b) = self.budget.or(f.budget_ms) else {
            return;
        };
        self.budget = Some(b);
        if f.time > 1.0 {
            self.after += 1;
            self.within += usize::from(f.frame_ms <= 1.1 * b);
        }
    }
}

/// With a governor: how well it held the budget after the first second (frames within
/// 1.1 B, `tally`), and the background size's range over the last 3 s (`last`).
fn print_governed(tally: &GovernorTally, last: &[&FieldFrame]) {
    let Some(b) = tally.budget else {
        return;
    };
    let ks: Vec<u32> = last.iter().filter_map(|f| f.max_cluster).collect();
    let (lo, hi) = (
        ks.iter().min().copied().unwrap_or(0),
        ks.iter().max().copied().unwrap_or(0),
    );
    println!(
        "governor: budget {b:.3} ms; after the first second {} of {} frames ({:.1} %) within 1.1 B; background max cluster {lo}..{hi} over the last 3 s",
        tally.within,
        tally.after,
        100.0 * tally.within as f64 / tally.after.max(1) as f64
    );
}

/// "mean M, median D, p95 P, p99 Q, max X" of some times, ms.
fn spread_line(v: &[f64]) -> String {
    spread_text(&Spread::of(v))
}

/// [`spread_line`] of a spread already taken.
fn spread_text(s: &Spread) -> String {
    format!(
        "mean {:.3}, median {:.3}, p95 {:.3}, p99 {:.3}, max {:.3}",
        s.mean, s.median, s.p95, s.p99, s.max
    )
}

/// Over the last 3 simulated seconds (`last`: [`STEADY_S`], the whole run if shorter): the
/// step and frame (step plus extraction) times' mean, median, p95, p99 and max; then the
/// medians, per phase and per item, of where a step's time goes once the scene is steady (the
/// last line, which scripts read).
fn print_steady_state(last: &[&FieldFrame]) {
    if last.is_empty() {
        return;
    }
    let steps: Vec<f64> = last.iter().map(|f| f.step_ms).collect();
    let with: Vec<f64> = last.iter().map(|f| f.step_ms + f.extraction_ms).collect();
    println!(
        "last {} steps, step ms: {}; step + extraction ms: {}",
        last.len(),
        spread_line(&steps),
        spread_line(&with)
    );
    let med = |g: &dyn Fn(&FieldFrame) -> f64| {
        let v: Vec<f64> = last.iter().map(|f| g(f)).collect();
        median(&v)
    };
    let ns = |g: &dyn Fn(&FieldFrame) -> Option<f64>| {
        let v: Vec<f64> = last.iter().filter_map(|f| g(f)).collect();
        if v.is_empty() {
            "-".to_string()
        } else {
            format!("{:.0}", median(&v))
        }
    };
    println!(
        "median of the last {} steps: step {:.3} ms (spawn {:.3}, dynamics {:.3}, cull {:.3}, relocation {:.3}), extraction {:.3} ms; {:.0} particles in {:.0} bodies; births {:.0} ({} ns each), deaths {:.0} ({} ns), relocations {:.0} ({} ns), {} ns a body",
        last.len(),
        med(&|f| f.step_ms),
        med(&|f| f.spawn_ms),
        med(&|f| f.dynamics_ms),
        med(&|f| f.cull_ms),
        med(&|f| f.relocation_ms),
        med(&|f| f.extraction_ms),
        med(&|f| f.particles as f64),
        med(&|f| f.clusters as f64),
        med(&|f| f.births as f64),
        ns(&|f| f.ns_per_birth),
        med(&|f| f.deaths as f64),
        ns(&|f| f.ns_per_death),
        med(&|f| f.relocations as f64),
        ns(&|f| f.ns_per_relocation),
        ns(&|f| f.ns_per_cluster),
    );
}

/// One N-body step as `slod run --json` records it.
#[derive(Debug, Clone, Serialize)]
#[allow(missing_docs)]
pub struct NbodyFrame {
    pub time: f64,
    pub bodies: usize,
    pub clusters: usize,
    pub interactions: u64,
    pub step_ms: f64,
    pub build_ms: f64,
    pub force_ms: f64,
    pub integrate_ms: f64,
    pub relocate_ms: f64,
    /// The near field's residuals, reactions and kicks, ms (0 without it).
    #[serde(default)]
    pub near_ms: f64,
    pub energy_drift: Option<f64>,
}

/// What `slod run galaxy|plummer` does besides the scene.
#[derive(Debug, Clone, Default)]
pub struct NbodyRun {
    /// Every particle a body of the solver.
    pub no_slod: bool,
    /// Direct summation instead of Barnes-Hut.
    pub direct: bool,
    /// Barnes-Hut opening angle.
    pub theta: f64,
    /// Barnes-Hut with quadrupoles.
    pub quadrupole: bool,
    /// Simulated time units.
    pub seconds: f64,
    /// Energy every this many time units (0: start and end only; default by size).
    pub energy_every: Option<f64>,
    /// Write the live bodies sorted by id here at the end.
    pub positions_out: Option<PathBuf>,
    /// Save the simulation here at the end.
    pub save: Option<PathBuf>,
    /// Start from a simulation saved here.
    pub load: Option<PathBuf>,
    /// Write the per-frame records here as a JSON array, as the run goes.
    pub json: Option<PathBuf>,
}

fn energy(sim: &NbodyBox, softening: f64, st: &mut ParticleStates) -> Result<f64> {
    sim.states(st);
    st.total_energy(softening)
}

/// `|e − e0| / |e0|`, or `None` for a system without energy (one body at rest).
pub fn relative_drift(e: f64, e0: f64) -> Option<f64> {
    (e0 != 0.0).then(|| ((e - e0) / e0).abs())
}

/// `slod run galaxy|plummer`: runs `sc` as `how` says, printing as it goes and writing the
/// frames to `how.json` if given.
pub fn nbody(sc: &NbodyScene, name: &str, how: &NbodyRun) -> Result<()> {
    if how.no_slod && (how.save.is_some() || how.load.is_some()) {
        return Err(SlodError::Incompatible {
            option: "--save or --load with --no-slod",
            why: "snapshots keep a SLOD simulation",
        });
    }
    let g = with_quadrupoles(
        gravity(how.direct, how.theta, sc.softening)?,
        how.quadrupole,
    );
    let json = JsonFrames::create(how.json.as_deref())?;
    let sim: NbodyBox = match (how.no_slod, &how.load) {
        (true, _) => Box::new(NbodyBaseline::new(sc, g)?),
        (false, Some(path)) => Box::new(SlodNbody::load_for(
            std::io::BufReader::new(open(path)?),
            sc,
        )?),
        (false, None) => Box::new(SlodNbody::new(sc, g)?),
    };
    nbody_with(sim, sc.softening, name, how, json)
}

/// `slod run --load F` where `F` holds an N-body SLOD simulation: it runs on by itself, its
/// time step and softening its own (a snapshot says what it holds, so no scene is named).
pub fn nbody_snapshot(how: &NbodyRun) -> Result<()> {
    let path = snapshot_path(how.load.as_deref())?;
    let json = JsonFrames::create(how.json.as_deref())?;
    let sim = SlodNbody::load(std::io::BufReader::new(open(path)?))?;
    let softening = sim.softening();
    nbody_with(Box::new(sim), softening, "snapshot", how, json)
}

/// [`nbody`] from its engine on: the loop, the energy, the summary, the save.
fn nbody_with(
    mut sim: NbodyBox,
    softening: f64,
    name: &str,
    how: &NbodyRun,
    mut json: JsonFrames,
) -> Result<()> {
    let dt = sim.dt();
    let n = sim.particles();
    // Energy needs a full potential evaluation: every simulated time unit up to 200k
    // particles, else only at the start and the end (unless asked).
    let every = how
        .energy_every
        .unwrap_or(if n <= 200_000 { 1.0 } else { 0.0 });
    let mut st = ParticleStates::default();
    let e0 = energy(&sim, softening, &mut st)?;
    println!(
        "{name} {n} stars, {} bodies, {} (theta {}, softening {}), dt {}, initial energy {e0:.6}",
        sim.clusters(),
        if how.no_slod { "no SLOD" } else { "SLOD" },
        how.theta,
        softening,
        dt
    );
    let steps = ((how.seconds / dt).round() as usize).max(1);
    let per_unit = (1.0 / dt).round().max(1.0) as usize;
    let energy_steps = if every > 0.0 {
        ((every / dt).round() as usize).max(1)
    } else {
        usize::MAX
    };
    let mut times = StepTimes::default();
    let pb = bar(steps, name);
    for s in 1..=steps {
        sim.advance()?;
        pb.inc(1);
        let tm = sim.timings();
        let drift = if s % energy_steps == 0 || s == steps {
            relative_drift(energy(&sim, softening, &mut st)?, e0)
        } else {
            None
        };
        let f = NbodyFrame {
            time: sim.time(),
            bodies: n,
            clusters: sim.clusters(),
            interactions: sim.counts().interactions,
            step_ms: tm.total(),
            build_ms: tm.build_ms,
            force_ms: tm.force_ms,
            integrate_ms: tm.integrate_ms,
            relocate_ms: tm.relocate_ms,
            near_ms: tm.near_ms,
            energy_drift: drift,
        };
        if s % per_unit == 0 || s == steps {
            let line = format!(
                "t={:6.2} bodies={} clusters={:8} interactions/step={:.3e}  step {:8.3} ms (build {:.3}, force {:.3}, integrate {:.3}, relocate {:.3}, near field {:.3})  energy drift {}",
                f.time, f.bodies, f.clusters, f.interactions as f64, f.step_ms, f.build_ms, f.force_ms, f.integrate_ms, f.relocate_ms, f.near_ms,
                f.energy_drift.map_or("-".into(), |e| format!("{e:.2e}"))
            );
            pb.suspend(|| println!("{line}"));
        }
        json.push(&f)?;
        times.push(f.step_ms);
    }
    pb.finish_and_clear();
    let spread = times.spread();
    let binned = if times.is_exact() {
        ""
    } else {
        " (percentiles from a histogram, within 0.3 %)"
    };
    println!(
        "all {} steps, step ms: {}{binned}",
        times.len(),
        spread_text(&spread)
    );
    println!(
        "median step {:.3} ms over {} steps",
        spread.median,
        times.len()
    );
    if let Some(path) = &how.save {
        sim.save(&mut create(path)?)?;
        println!(
            "saved the simulation at t = {:.3} to {}",
            sim.time(),
            path.display()
        );
    }
    if let Some(path) = &how.positions_out {
        // N-body positions come in id order already.
        let mut pos = [Vec::new(), Vec::new(), Vec::new()];
        sim.positions_axes(&mut pos);
        write_positions(path, &pos)?;
    }
    json.finish()
}

/// `slod run --scene FILE`: the scene a file describes, for `seconds` (else the file's, else
/// 15), under the file's governor unless `how` has a budget. An N-body file runs on
/// Barnes-Hut at θ = 0.5.
#[cfg(feature = "scene-file")]
pub fn file(path: &Path, seconds: Option<f64>, how: &FieldRun) -> Result<()> {
    use crate::scene::file::{Described, SceneFile};
    let loaded = SceneFile::read(path)?;
    let f = &loaded.file;
    let seconds = seconds.or(f.seconds).unwrap_or(15.0);
    match &loaded.scene {
        Described::Field(scene) => {
            let how = FieldRun {
                seconds,
                budget: how.budget.or(f.governor.map(|g| (g.budget_ms, g.policy))),
                ..how.clone()
            };
            field(scene, &f.name, &how)
        }
        Described::Nbody(scene) => {
            let how = NbodyRun {
                no_slod: how.no_slod,
                theta: 0.5,
                seconds,
                positions_out: how.positions_out.clone(),
                save: how.save.clone(),
                load: how.load.clone(),
                json: how.json.clone(),
                ..NbodyRun::default()
            };
            nbody(scene, &f.name, &how)
        }
    }
}

/// `--json F`: the frames written to `F` as the run makes them, one JSON object a line
/// inside one array (`[`, the records separated by commas, `]`), so that nothing is kept in
/// memory; without a path, nothing. If the run stops on an error, dropping the writer still
/// closes the array, so the file holds the frames until then.
pub struct JsonFrames {
    out: Option<(PathBuf, std::io::BufWriter<std::fs::File>)>,
    written: usize,
}

impl JsonFrames {
    /// Creates (truncates) the file at `path`, when given.
    pub fn create(path: Option<&Path>) -> Result<Self> {
        let out = match path {
            Some(p) => {
                let mut w = create(p)?;
                std::io::Write::write_all(&mut w, b"[").map_err(|e| SlodError::io(p, &e))?;
                Some((p.to_path_buf(), w))
            }
            None => None,
        };
        Ok(Self { out, written: 0 })
    }

    /// Appends one record.
    pub fn push<T: Serialize>(&mut self, record: &T) -> Result<()> {
        let Some((path, w)) = self.out.as_mut() else {
            return Ok(());
        };
        let sep: &[u8] = if self.written == 0 { b"\n" } else { b",\n" };
        std::io::Write::write_all(w, sep).map_err(|e| SlodError::io(path, &e))?;
        serde_json::to_writer(&mut *w, record).map_err(|e| match e.io_error_kind() {
            Some(kind) => SlodError::io(path, &std::io::Error::from(kind)),
            None => SlodError::Report(format!("JSON: {e}")),
        })?;
        self.written += 1;
        Ok(())
    }

    /// Closes the array and flushes the file; says where the frames went.
    pub fn finish(mut self) -> Result<()> {
        if let Some((path, mut w)) = self.out.take() {
            Self::close(&mut w).map_err(|e| SlodError::io(&path, &e))?;
            println!("wrote the frames to {}", path.display());
        }
        Ok(())
    }

    fn close(w: &mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()> {
        std::io::Write::write_all(w, b"\n]\n")?;
        std::io::Write::flush(w)
    }
}

impl Drop for JsonFrames {
    fn drop(&mut self) {
        if let Some((_, w)) = self.out.as_mut() {
            // A run that stopped on an error: its frames so far, still one valid array (an
            // error here has nowhere to go).
            let _ = Self::close(w);
        }
    }
}
