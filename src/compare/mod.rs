//! The comparison harness of `slod compare` and `slod demo`: every setting run side by side
//! from one seed, steps interleaved so that machine noise hits all alike, speed against error
//! (DESIGN "error metrics"), written as report.json, report.csv and PNG pictures
//! ([`crate::report`]). Also the single-scene loop of `slod run` ([`run`]) and the scenes
//! both build from command-line knobs ([`scenes`]).
//!
//! * [`fountain()`]: the field scenes (fountain, cones), with governed and camera rows;
//! * [`nbody()`]: the N-body scenes (galaxy, Plummer), both motion models, against Barnes-Hut
//!   and direct summation.

mod fountain;
mod nbody;
pub mod profile;
pub mod run;
pub mod scenes;
pub mod step_times;
pub mod window;

pub use fountain::{field_from, fountain, storm, FieldSource, STREAK_STEPS};
pub use nbody::{demo_galaxy, nbody, nbody_from, NbodySource};

use crate::metrics::density_error;
use crate::motion::MotionModel;
use crate::report::plot::{self, Panel};
use crate::report::{Report, Row};
use crate::system::{NbodyTimings, Particles, Simulation, StepTimings};
use crate::view::Camera;
use crate::Result;
use std::path::Path;
use std::time::Instant;

/// `slod demo`: [`fountain()`] at paper scale for 15 s, [`storm()`] at paper scale for 10 s
/// and [`nbody()`] on a 10,000-star galaxy for 4 time units, every setting side by side;
/// prints a table per scene and writes the pictures under `out`.
pub fn demo(out: &Path) -> Result<()> {
    let sizes = [8, 16, 32, 64];
    let t = Instant::now();
    println!("slod demo: the fountain (paper scale, 15 s), the storm (paper scale, 10 s) and a 10,000-star galaxy (4 time units), every setting side by side");
    let dir = out.join("fountain");
    let scale = crate::scene::fountain::Scale::Paper;
    let rule = crate::motion::SplitRule::default();
    let f = fountain(false, &sizes, 15.0, scale, 1, rule, None, None, &dir)?;
    print(&f, &dir);
    let dir = out.join("storm");
    let s = storm(&sizes, 10.0, scale, 1, rule, None, None, &dir)?;
    print(&s, &dir);
    let dir = out.join("galaxy");
    let g = nbody(&demo_galaxy(1), &sizes, 4.0, 0, 0.5, None, &dir)?;
    print(&g, &dir);
    println!(
        "\ndemo finished in {:.0} s; pictures in {}/fountain, {}/storm and {}/galaxy",
        t.elapsed().as_secs_f64(),
        out.display(),
        out.display(),
        out.display()
    );
    Ok(())
}

/// A field engine, SLOD or not.
pub(crate) type FieldBox = Box<dyn Simulation<Timings = StepTimings>>;
/// An N-body engine, SLOD or not.
pub(crate) type NbodyBox = Box<dyn Simulation<Timings = NbodyTimings>>;

/// The one percentile helper (nearest rank, on a sorted copy), shared with the governor (which
/// the library has without the `report` feature, so it lives there).
pub use crate::governor::{percentile, percentile_of_sorted};

/// Median of `v`: its 50th [`percentile`] (the lower middle of an even count); NaN for no
/// values.
pub fn median(v: &[f64]) -> f64 {
    percentile(v, 50.0)
}

/// The mean, median, 95th and 99th percentiles (nearest rank, [`percentile`]) and extremes of
/// some times; NaN for no values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    /// Arithmetic mean (what a throughput pays).
    pub mean: f64,
    /// 50th percentile.
    pub median: f64,
    /// 95th percentile.
    pub p95: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

impl Spread {
    /// The spread of `v` (one sort of a copy).
    pub fn of(v: &[f64]) -> Self {
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        let q = |p| percentile_of_sorted(&s, p);
        Self {
            mean: s.iter().sum::<f64>() / s.len() as f64,
            median: q(50.0),
            p95: q(95.0),
            p99: q(99.0),
            min: q(0.0),
            max: q(100.0),
        }
    }
}

/// Largest N for which direct summation runs the whole comparison (the limit up to which
/// energies are computed by direct summation too).
pub(crate) const DIRECT_MAX: usize = crate::system::DIRECT_ENERGY_MAX;
/// Largest N for which the force error is measured against direct summation (once, at the
/// start); above it against Barnes-Hut at θ = 0.2.
pub(crate) const DIRECT_FORCE_MAX: usize = 50_000;

/// A progress bar over a run's steps, drawn on stderr when the `cli` feature is on (and hidden
/// when stderr is not a terminal); without it, nothing.
pub(crate) struct Bar(#[cfg(feature = "cli")] indicatif::ProgressBar);

impl Bar {
    pub(crate) fn inc(&self, n: u64) {
        #[cfg(feature = "cli")]
        self.0.inc(n);
        #[cfg(not(feature = "cli"))]
        let _ = n;
    }

    /// Runs `f` (which prints) with the bar out of the way.
    pub(crate) fn suspend(&self, f: impl FnOnce()) {
        #[cfg(feature = "cli")]
        self.0.suspend(f);
        #[cfg(not(feature = "cli"))]
        f();
    }

    pub(crate) fn finish_and_clear(&self) {
        #[cfg(feature = "cli")]
        self.0.finish_and_clear();
    }
}

/// A progress bar over `steps` steps, labelled `prefix`.
pub(crate) fn bar(steps: usize, prefix: &str) -> Bar {
    #[cfg(feature = "cli")]
    {
        use indicatif::{ProgressBar, ProgressStyle};
        let pb = ProgressBar::new(steps as u64);
        pb.set_style(
            ProgressStyle::with_template(
                "{prefix:>10} [{bar:40}] {pos}/{len} steps, {elapsed} ({eta} left)",
            )
            .expect("the template is valid")
            .progress_chars("=> "),
        );
        pb.set_prefix(prefix.to_string());
        Bar(pb)
    }
    #[cfg(not(feature = "cli"))]
    {
        let _ = (steps, prefix);
        Bar()
    }
}

/// Step and extraction times of one setting.
#[derive(Default, Clone)]
pub(crate) struct Times {
    pub(crate) time: Vec<f64>,
    pub(crate) step: Vec<f64>,
    pub(crate) extract: Vec<f64>,
    pub(crate) size: Vec<f64>,
}

/// Steps every setting `steps` times in lock-step: one step of each in turn, the order rotated
/// every step, so machine noise hits all settings alike. `step` advances one setting once and
/// records into its [`Times`]; a setting for which `active(j, s)` is false sits out step `s`.
pub(crate) fn lockstep<T>(
    items: &mut [T],
    steps: usize,
    label: &str,
    active: impl Fn(usize, usize) -> bool,
    mut step: impl FnMut(usize, &mut T, &mut Times) -> Result<()>,
) -> Result<Vec<Times>> {
    let n = items.len();
    let mut times = vec![Times::default(); n];
    let pb = bar(steps, label);
    for s in 0..steps {
        for j in (0..n).map(|k| (s + k) % n) {
            if active(j, s) {
                step(j, &mut items[j], &mut times[j])?;
            }
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(times)
}

impl Times {
    /// Records the step `sim` just took: its step time, one timed extraction into `out`, the
    /// clock and the mean cluster size.
    pub(crate) fn record<S: Simulation + ?Sized>(&mut self, sim: &S, out: &mut [Vec<f32>; 3]) {
        self.extract
            .push(time_extraction(|o| sim.positions_axes(o), out));
        self.step.push(sim.step_ms());
        self.time.push(sim.time());
        self.size
            .push(sim.particles() as f64 / sim.clusters().max(1) as f64);
    }
}

/// Times one extraction of every particle's position (what a renderer pays each frame).
pub(crate) fn time_extraction(
    extract: impl FnOnce(&mut [Vec<f32>; 3]),
    out: &mut [Vec<f32>; 3],
) -> f64 {
    let t = Instant::now();
    extract(out);
    std::hint::black_box(&*out);
    t.elapsed().as_secs_f64() * 1e3
}

/// The motion models every comparison runs, in report order.
pub(crate) const MODELS: [MotionModel; 2] = [MotionModel::Rigid, MotionModel::Linear];

/// A row of `method` (at size `k`, opening angle `theta`) from its measured times: step,
/// extraction and frame (step plus extraction) statistics; the rest `None` for the caller.
pub(crate) fn row(method: &str, k: Option<u32>, theta: Option<f64>, t: &Times) -> Row {
    let step = Spread::of(&t.step);
    let frames: Vec<f64> = t.step.iter().zip(&t.extract).map(|(s, e)| s + e).collect();
    let frame = Spread::of(&frames);
    let extract = Spread::of(&t.extract);
    Row {
        method: method.into(),
        max_cluster: k,
        theta,
        mean_cluster_size: t.size.iter().sum::<f64>() / t.size.len().max(1) as f64,
        step_ms_mean: step.mean,
        step_ms_median: step.median,
        step_ms_p95: step.p95,
        step_ms_p99: step.p99,
        step_ms_min: step.min,
        step_ms_max: step.max,
        extract_ms_mean: extract.mean,
        extract_ms_median: extract.median,
        frame_ms_mean: frame.mean,
        frame_ms_median: frame.median,
        frame_ms_p95: frame.p95,
        frame_ms_p99: frame.p99,
        frame_ms_max: frame.max,
        ..Row::default()
    }
}

/// The particles `f` keeps, at the positions it gives them (masses and ids kept).
pub(crate) fn mapped(p: &Particles, f: impl Fn(glam::Vec3) -> Option<[f32; 3]>) -> Particles {
    let mut out = Particles::default();
    for i in 0..p.len() {
        if let Some(q) = f(glam::Vec3::new(p.pos[0][i], p.pos[1][i], p.pos[2][i])) {
            for (axis, v) in out.pos.iter_mut().zip(q) {
                axis.push(v);
            }
            out.mass.push(p.mass[i]);
            out.id.push(p.id[i]);
        }
    }
    out
}

/// Every row's speed-ups against row `reference`: `speedup` the ratio of mean step times (of
/// total time over the run), `speedup_median` of median step times, `speedup_with_extraction`
/// of mean frame times (step plus extraction).
pub(crate) fn set_speedups(rows: &mut [Row], reference: usize) {
    let r0 = &rows[reference];
    let (mean, median, frame) = (r0.step_ms_mean, r0.step_ms_median, r0.frame_ms_mean);
    for r in rows.iter_mut() {
        r.speedup = Some(mean / r.step_ms_mean);
        r.speedup_median = Some(median / r.step_ms_median);
        r.speedup_with_extraction = Some(frame / r.frame_ms_mean);
    }
}

pub(crate) fn paper(table: &[(u32, f64)], r: &Row) -> Option<f64> {
    (r.method == "slod")
        .then(|| {
            r.max_cluster
                .and_then(|k| table.iter().find(|p| p.0 == k).map(|p| p.1))
        })
        .flatten()
}

pub(crate) fn write_all(report: &Report, dir: &Path, paper_table: &[(u32, f64)]) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| crate::SlodError::io(dir, &e))?;
    report.write_json(dir)?;
    report.write_csv(dir)?;
    plot::speedup_chart(&dir.join("speedup.png"), report, paper_table)?;
    plot::pareto_chart(&dir.join("pareto.png"), report)?;
    Ok(())
}

/// The middle requested size: the one shown in the snapshot pictures.
pub(crate) fn shown(sizes: &[u32]) -> Option<usize> {
    (!sizes.is_empty()).then(|| (sizes.len() - 1) / 2)
}

/// One SLOD run as a snapshot shows it: (what it is, e.g. "rigid", its clusters, positions,
/// the particles' clusters).
pub(crate) type ShownSlod<'a> = (String, usize, &'a [Vec<f32>; 3], Option<&'a [u32]>);

/// The SLOD runs (one per motion model) and the subsampled run of the same size k, as the
/// snapshots show them: (k, SLOD runs, subsampled positions).
pub(crate) type ShownRuns<'a> = (u32, Vec<ShownSlod<'a>>, &'a [Vec<f32>; 3]);

/// The snapshot panels of every scene: the reference, then SLOD tinted by cluster and
/// subsampling at the shown size. `noun` names a particle of the scene ("star").
pub(crate) fn snapshot_panels<'a>(
    reference: (String, &'a [Vec<f32>; 3]),
    shown: Option<ShownRuns<'a>>,
    noun: &str,
) -> Vec<Panel<'a>> {
    let panel = |title, p: &'a [Vec<f32>; 3], cluster| Panel {
        title,
        x: &p[0],
        y: &p[1],
        cluster,
        trail: None,
    };
    let mut panels = vec![panel(reference.0, reference.1, None)];
    if let Some((k, runs, sub)) = shown {
        for (what, clusters, slod, owners) in runs {
            panels.push(panel(
                format!("SLOD {what}, max cluster {k} ({clusters} clusters), tinted by cluster"),
                slod,
                owners,
            ));
        }
        panels.push(panel(format!("subsample, every {k}th {noun}"), sub, None));
    }
    panels
}

/// Prints a report and where its files are.
pub fn print(report: &Report, dir: &Path) {
    println!(
        "\n{}: {} particles, {} steps ({} simulated), errors against {}, speed-ups against {}",
        report.scene,
        report.particles,
        report.steps,
        report.seconds,
        report.reference,
        report.speed_reference
    );
    print!("{}", report.markdown());
    if let Some(costs) = report.costs_markdown() {
        println!("\nper-item costs (ns, each phase's time over its count, over the whole run) and the most particles inside a collider in any frame:");
        print!("{costs}");
    }
    if report
        .rows
        .iter()
        .any(|r| r.density_error_in_view.is_some())
    {
        println!("\nwith the camera: density error in view, and popping (px of a 1080-line view):");
        for r in &report.rows {
            if let (Some(e), Some(p)) = (r.density_error_in_view, r.popping_px) {
                println!(
                    "  {:<22} step {:.3} ms (mean)  in view {e:.3}  whole scene {:.3}  popping {p:.2} px",
                    r.label(),
                    r.step_ms_mean,
                    r.density_error.unwrap_or(f64::NAN)
                );
            }
        }
    }
    for r in &report.rows {
        if let Some(errors) = &r.collider_error {
            let e: Vec<String> = errors
                .iter()
                .map(|e| format!("{} {:.3}", e.collider, e.density_error))
                .collect();
            println!("  {}: density error near {}", r.label(), e.join(", "));
        }
    }
    for r in report.rows.iter().filter(|r| r.budget_ms.is_some()) {
        println!(
            "  {}: budget {:.3} ms, {:.1} % of frames (steps) after the first second within 1.1 B; step ms p95 {:.3}, p99 {:.3}, mean {:.3}",
            r.label(),
            r.budget_ms.unwrap_or(0.0),
            100.0 * r.within_budget.unwrap_or(0.0),
            r.step_ms_p95,
            r.step_ms_p99,
            r.step_ms_mean
        );
    }
    if !report.evolution.is_empty() {
        println!("\nenergy drift and half-mass radius once a time unit:");
        for e in &report.evolution {
            let drift: Vec<String> = e
                .energy_drift
                .iter()
                .map(|d| d.map_or("-".into(), |d| format!("{d:.1e}")))
                .collect();
            let r50: Vec<String> = e
                .lagrangian_radii
                .iter()
                .map(|r| format!("{:.3}", r[1]))
                .collect();
            println!(
                "  {:<20} drift {}  r50 {}",
                e.label,
                drift.join(" "),
                r50.join(" ")
            );
        }
    }
    println!(
        "wrote {0}/report.json, {0}/report.csv and {0}/{{speedup,pareto,frame_time,snapshots}}.png",
        dir.display()
    );
}

/// The density error (as [`density_error`]) of what `cam` sees: both sets of particles
/// projected into the image, those inside it compared over it.
pub(crate) fn density_error_in_view(reference: &Particles, test: &Particles, cam: &Camera) -> f64 {
    let seen = |p: &Particles| mapped(p, |x| cam.project_visible(x).map(|s| [s[0], s[1], 0.0]));
    let image = crate::roi::Aabb::new(glam::Vec3::new(-1.0, -1.0, -1.0), glam::Vec3::ONE);
    density_error(seen(reference).snapshot(), seen(test).snapshot(), &image)
}

/// The second difference of an image position over three frames (`s` now, `s1` and `s2`
/// before), in pixels of a 1080-line view.
pub(crate) fn jump_px(s: [f32; 2], s1: [f32; 2], s2: [f32; 2]) -> f64 {
    let d = [s[0] - 2.0 * s1[0] + s2[0], s[1] - 2.0 * s1[1] + s2[1]];
    f64::from((d[0] * d[0] + d[1] * d[1]).sqrt()) * f64::from(Camera::pixels_per_unit())
}

/// `slod compare --scene FILE`: the comparison of the scene a file describes, at each size of
/// `sizes` (the background ROI's maximum cluster size; other ROIs keep theirs up to it), for
/// `seconds` (else the file's, else 15 s or 1 time unit), with the file's camera and governor
/// unless given here. The picture box is the file's `view`, else the background's grid.
#[cfg(feature = "scene-file")]
#[allow(clippy::too_many_arguments)]
pub fn file(
    path: &Path,
    sizes: &[u32],
    seconds: Option<f64>,
    direct_steps: usize,
    budget_ms: Option<f64>,
    camera: Option<crate::view::CameraPath>,
    dir: &Path,
) -> Result<Report> {
    use crate::scene::file::{intern, Described, SceneFile};
    let loaded = SceneFile::read(path)?;
    let f = &loaded.file;
    let name = intern(&f.name);
    let camera = camera.or(f.camera);
    match loaded.scene {
        Described::Field(scene) => {
            let view = f.view.unwrap_or_else(|| {
                scene
                    .rois
                    .last()
                    .map_or(scenes::fountain_framing().view, |r| r.region.grid_box())
            });
            let source = FieldSource::of_scene(scene, scenes::Framing { name, view });
            let budget = budget_ms.or(f.governor.map(|g| g.budget_ms));
            let secs = seconds.or(f.seconds).unwrap_or(15.0);
            field_from(&source, sizes, secs, budget, camera, dir)
        }
        Described::Nbody(_) => {
            let (kind, galaxy, plummer) = match (&f.galaxy, &f.plummer) {
                (Some(g), _) => (scenes::Kind::Galaxy, Some(*g.get_ref()), None),
                (_, Some(p)) => (scenes::Kind::Plummer, None, Some(*p.get_ref())),
                _ => unreachable!("an N-body file has a generator"),
            };
            let view = f.view.unwrap_or(scenes::nbody_framing(kind).view);
            let source = NbodySource {
                framing: scenes::Framing { name, view },
                slod_theta: 0.5,
                build: Box::new(move |k, model| match (galaxy, plummer) {
                    (Some(c), _) => {
                        crate::scene::galaxy::galaxy(&crate::scene::galaxy::GalaxyConfig {
                            max_cluster: k,
                            model,
                            ..c
                        })
                    }
                    (_, Some(c)) => {
                        crate::scene::plummer::plummer(&crate::scene::plummer::PlummerConfig {
                            max_cluster: k,
                            model,
                            ..c
                        })
                    }
                    _ => unreachable!("one generator"),
                }),
            };
            let secs = seconds.or(f.seconds).unwrap_or(1.0);
            nbody_from(&source, sizes, secs, direct_steps, camera, dir)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_is_the_nearest_rank_of_a_sorted_copy() {
        // 20 values, shuffled: rank ⌈p·n/100⌉.
        let v: Vec<f64> = (0..20).map(|i| f64::from((i * 7) % 20 + 1)).collect();
        let before = v.clone();
        assert_eq!(percentile(&v, 95.0), 19.0);
        assert_eq!(percentile(&v, 99.0), 20.0);
        assert_eq!(percentile(&v, 50.0), 10.0);
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert_eq!(percentile(&v, 100.0), 20.0);
        assert_eq!(v, before, "the input is not reordered");
        // 100 values: p99 is the second largest, p95 the sixth largest.
        let w: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&w, 99.0), 99.0);
        assert_eq!(percentile(&w, 95.0), 95.0);
        assert_eq!(percentile(&[3.0], 95.0), 3.0);
        assert!(percentile(&[], 50.0).is_nan());
        assert_eq!(median(&[4.0, 1.0, 3.0]), 3.0);
    }

    #[test]
    fn spread_gives_mean_percentiles_and_extremes() {
        // One slow step in ten.
        let v: Vec<f64> = (0..100)
            .map(|i| if i % 10 == 9 { 10.0 } else { 1.0 })
            .collect();
        let s = Spread::of(&v);
        assert!((s.mean - 1.9).abs() < 1e-12, "{s:?}");
        assert_eq!((s.median, s.p95, s.p99), (1.0, 10.0, 10.0));
        assert_eq!((s.min, s.max), (1.0, 10.0));
        assert!(Spread::of(&[]).mean.is_nan());
    }

    /// Times of `steps` steps: `step(i)` ms each, extraction 0.5 ms.
    fn times(steps: usize, step: impl Fn(usize) -> f64) -> Times {
        Times {
            time: (0..steps).map(|i| i as f64).collect(),
            step: (0..steps).map(step).collect(),
            extract: vec![0.5; steps],
            size: vec![1.0; steps],
        }
    }

    #[test]
    fn speedups_are_ratios_of_means_and_the_median_one_is_kept() {
        // The reference takes 2 ms every step; the other 1 ms but 10 ms every tenth step, so its
        // median (1 ms) hides a mean of 1.9 ms.
        let reference = row("no-slod", None, None, &times(100, |_| 2.0));
        let spiky = row(
            "slod",
            Some(16),
            None,
            &times(100, |i| if i % 10 == 9 { 10.0 } else { 1.0 }),
        );
        assert!(spiky.step_ms_mean > spiky.step_ms_median);
        assert_eq!(spiky.step_ms_p99, 10.0);
        assert!((spiky.frame_ms_mean - 2.4).abs() < 1e-12);
        assert_eq!(spiky.frame_ms_median, 1.5);
        let mut rows = vec![reference, spiky];
        set_speedups(&mut rows, 0);
        let r = &rows[1];
        let close = |a: Option<f64>, b: f64| (a.unwrap() - b).abs() < 1e-12;
        assert!(close(r.speedup, 2.0 / 1.9), "{:?}", r.speedup);
        assert!(close(r.speedup_median, 2.0), "{:?}", r.speedup_median);
        assert!(close(r.speedup_with_extraction, 2.5 / 2.4));
        assert!(close(rows[0].speedup, 1.0) && close(rows[0].speedup_median, 1.0));
    }
}
