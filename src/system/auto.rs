//! `auto` mode: SLOD on is never slower than SLOD off (DESIGN "singletons are not clusters").
//!
//! Clustering pays where a particle's share of its cluster's costs (a centre step, a Φ, a
//! relocation test) plus what clustering adds to each particle (births into blocks, deaths
//! tested through the frame, extraction through the frame) is less than the particle loop's
//! cost per particle. Neither side is known in advance: the particle loop is bandwidth-bound,
//! so its cost depends on the scene's size and the machine, and the clusters' on how large
//! they grow. So `auto` measures both, on the scene itself, from the frame times the engine
//! already takes:
//!
//! 1. **Warm-up** (at least [`WARMUP_S`] simulated seconds, and until the population is
//!    steady: deaths are at least half the births, or nothing is born; at most
//!    [`WARMUP_MAX_S`]): the ROIs cluster as configured, and the frame (step plus the
//!    extractions since the last step) per live particle is measured over the next
//!    [`MEASURE_S`]: the least mean of its windows of [`WINDOW_FRAMES`] frames. Deaths must be in it: they are the clustered model's dearest item
//!    (a death is tested through its cluster's frame), and an emitter's particles all live
//!    about as long, so before their lifetime the clustered side looks cheaper than it is.
//! 2. **Probe** ([`PROBE_S`]): every ROI keeps its particles loose, stepped by the baseline's
//!    kernel; the same figure is averaged over its last [`MEASURE_S`] (the first frames pay
//!    for dissolving the clusters and are left out).
//! 3. **Decision**: the ROIs cluster again only if that costs at most [`PAY`] of the loose
//!    frame per particle (loose particles are exact, so a tie goes to them). Particles left
//!    loose by the probe rejoin the tree at most [`crate::system::field::REHOME_MAX`] a step, so the
//!    switch back has no spike.
//!
//! **No probe where clustering plainly pays.** The probe runs a second of frames at the
//! baseline's cost: under the storm's turbulent wind, five times the clustered frame, so a
//! second of dropped frames for a decision the numbers already make. During the warm-up's
//! measurement the engine also times the particles' kernel on a sample of states that fits in
//! cache, one thread, and divides by the pool's threads: the loose frame per particle can be
//! no cheaper than that (a larger array is no faster an element, more threads than the pool
//! has do not run, and births, deaths and extraction only add). Where the clustered frame
//! costs at most [`PAY`] of that lower bound, the decision is taken without the probe. Under a
//! bandwidth-bound kernel (the fountain's, ~1.5 ns a particle at scale and several times less
//! in cache) the bound is far below the real cost and the probe runs as before.
//!
//! The decision is taken once, from the warm-up that [`crate::system::SlodSim::set_auto`]
//! (or the engine's construction) starts; a governor turns `auto` off. It is global, not per ROI: the phases are timed for the whole step, and
//! splitting their time among ROIs would need per-ROI counts of every item; a scene whose
//! ROIs differ in whether clustering pays gets the cheaper of all-clustered and all-loose.
//! ROIs whose maximum cluster size is 1 are loose in every phase.

/// Fewest simulated seconds of clustered running before the first measurement starts.
pub const WARMUP_S: f64 = 1.0;
/// Most simulated seconds the warm-up waits for a steady population.
pub const WARMUP_MAX_S: f64 = 10.0;
/// Simulated seconds of the loose probe.
pub const PROBE_S: f64 = 1.0;
/// Simulated seconds each measurement averages over, at the end of its phase.
pub const MEASURE_S: f64 = 0.5;
/// Clustering must cost at most this fraction of the loose frame per particle.
pub const PAY: f64 = 0.9;
/// Frames in one window of a measurement. A measurement's figure is its least window mean: a
/// slow stretch of the machine (another tenant, a migration) that covers a window is left out
/// instead of deciding, while every window still holds each periodic cost once (the top-down
/// pass runs every 10th step by default, so any 10 consecutive frames hold one). Measured on
/// the demo: one probe's mean over a slow half second kept the paper fountain clustered at
/// 0.38× no-SLOD.
pub const WINDOW_FRAMES: u32 = 10;

/// Fewest live particles for a measurement frame to count (below it both sides are a few
/// microseconds of fixed cost).
pub const MIN_PARTICLES: usize = 256;

/// Where `auto` mode stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum AutoPhase {
    /// Clustering as configured, measuring.
    Warmup,
    /// Every ROI loose, measuring.
    Probe,
    /// Decided: clustering pays.
    Clustered,
    /// Decided: clustering does not pay; every ROI keeps its particles loose.
    Loose,
}

/// `auto` mode's state: the phase, the time spent in it and the two measurements.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AutoMode {
    phase: AutoPhase,
    /// Simulated time spent in the phase.
    elapsed: f64,
    /// Simulated time the current measurement has run (it starts once the phase allows).
    measured: f64,
    /// Sum of frame ns per particle, and frames summed, over the current window of the
    /// measurement ([`WINDOW_FRAMES`]).
    sum: f64,
    frames: u32,
    /// The least window mean of the current measurement, and the windows completed.
    best: f64,
    windows: u32,
    /// The measured frame cost per particle-step, ns: clustered, then loose.
    clustered_ns: Option<f64>,
    loose_ns: Option<f64>,
    /// The least of the warm-up measurement's lower bounds on the loose frame per
    /// particle-step, ns (see the module docs).
    loose_floor_ns: Option<f64>,
}

impl Default for AutoMode {
    fn default() -> Self {
        Self {
            phase: AutoPhase::Warmup,
            elapsed: 0.0,
            measured: 0.0,
            sum: 0.0,
            frames: 0,
            best: f64::INFINITY,
            windows: 0,
            clustered_ns: None,
            loose_ns: None,
            loose_floor_ns: None,
        }
    }
}

impl AutoMode {
    /// The phase now.
    pub fn phase(&self) -> AutoPhase {
        self.phase
    }

    /// Are all ROIs to keep their particles loose now?
    pub fn loose(&self) -> bool {
        matches!(self.phase, AutoPhase::Probe | AutoPhase::Loose)
    }

    /// The measured frame costs per particle-step, ns: clustered and loose (`None` until
    /// measured; the loose one stays `None` when the probe was skipped).
    pub fn measured_ns(&self) -> (Option<f64>, Option<f64>) {
        (self.clustered_ns, self.loose_ns)
    }

    /// The lower bound on the loose frame per particle-step that the warm-up measured, ns
    /// (see the module docs).
    pub fn loose_floor_ns(&self) -> Option<f64> {
        self.loose_floor_ns
    }

    /// Is the warm-up measuring the clustered frame this step? The engine then times its
    /// kernel on a sample and passes the bound to [`AutoMode::observe`].
    pub fn wants_loose_floor(&self, dt: f64, births: u64, deaths: u64) -> bool {
        self.phase == AutoPhase::Warmup && self.warmup_measures(self.elapsed + dt, births, deaths)
    }

    /// Does the warm-up measure a step that ends `elapsed` into it, with `births` and
    /// `deaths`? Once the population is steady (or the warm-up reaches its limit), and from
    /// then on until the measurement ends.
    fn warmup_measures(&self, elapsed: f64, births: u64, deaths: u64) -> bool {
        let steady = births == 0 || 2 * deaths >= births;
        self.measured > 0.0 || (elapsed >= WARMUP_S && steady) || elapsed >= WARMUP_MAX_S
    }

    /// Starts again from the warm-up (the scene's parameters changed).
    pub fn restart(&mut self) {
        *self = Self::default();
    }

    /// Takes one step of `dt` whose frame (step plus extraction) took `frame_ms` with
    /// `particles` alive, `births` born and `deaths` dead in it, and `loose_floor_ns`, a lower
    /// bound on the loose frame per particle-step if one was timed; returns true when
    /// [`AutoMode::loose`] changed.
    pub fn observe(
        &mut self,
        dt: f64,
        frame_ms: f64,
        particles: usize,
        births: u64,
        deaths: u64,
        loose_floor_ns: Option<f64>,
    ) -> bool {
        let before = self.loose();
        self.elapsed += dt;
        let measuring = match self.phase {
            AutoPhase::Warmup => self.warmup_measures(self.elapsed, births, deaths),
            // The first frames loose pay for dissolving the clusters.
            AutoPhase::Probe => self.elapsed > PROBE_S - MEASURE_S,
            AutoPhase::Clustered | AutoPhase::Loose => return false,
        };
        if !measuring {
            return false;
        }
        self.measured += dt;
        if particles >= MIN_PARTICLES && frame_ms.is_finite() {
            self.sum += frame_ms * 1e6 / particles as f64;
            self.frames += 1;
            if self.frames == WINDOW_FRAMES {
                self.best = self.best.min(self.sum / f64::from(self.frames));
                (self.sum, self.frames, self.windows) = (0.0, 0, self.windows + 1);
            }
            if let (AutoPhase::Warmup, Some(f)) = (self.phase, loose_floor_ns) {
                if f.is_finite() && f > 0.0 {
                    self.loose_floor_ns = Some(self.loose_floor_ns.map_or(f, |m| m.min(f)));
                }
            }
        }
        if self.measured >= MEASURE_S - 1e-9 {
            let ns = match (self.windows, self.frames) {
                (0, 0) => {
                    // Too few particles to tell yet: measure again over the next window.
                    self.measured = 0.0;
                    return false;
                }
                // Fewer frames than a window (a long step): their mean.
                (0, f) => self.sum / f64::from(f),
                _ => self.best,
            };
            (self.sum, self.frames, self.elapsed, self.measured) = (0.0, 0, 0.0, 0.0);
            (self.best, self.windows) = (f64::INFINITY, 0);
            self.phase = match self.phase {
                AutoPhase::Warmup => {
                    self.clustered_ns = Some(ns);
                    match self.loose_floor_ns {
                        Some(floor) if ns <= PAY * floor => AutoPhase::Clustered,
                        _ => AutoPhase::Probe,
                    }
                }
                _ => {
                    self.loose_ns = Some(ns);
                    let clustered = self.clustered_ns.unwrap_or(f64::INFINITY);
                    if clustered <= PAY * ns {
                        AutoPhase::Clustered
                    } else {
                        AutoPhase::Loose
                    }
                }
            };
        }
        self.loose() != before
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs `auto` with a clustered and a loose frame cost per particle; returns the phase.
    fn decide(clustered_ns: f64, loose_ns: f64) -> AutoMode {
        let mut a = AutoMode::default();
        let dt = 1.0 / 60.0;
        let n = 10_000;
        for _ in 0..600 {
            let ns = if a.loose() { loose_ns } else { clustered_ns };
            a.observe(dt, ns * n as f64 * 1e-6, n, 10, 10, None);
        }
        a
    }

    #[test]
    fn clustering_stays_only_where_it_pays_by_the_margin() {
        assert_eq!(decide(1.0, 4.0).phase(), AutoPhase::Clustered);
        assert_eq!(decide(4.0, 1.0).phase(), AutoPhase::Loose);
        // A tie, or clustering only 5 % cheaper, goes to the exact loose particles.
        assert_eq!(decide(2.0, 2.0).phase(), AutoPhase::Loose);
        assert_eq!(decide(1.9, 2.0).phase(), AutoPhase::Loose);
        let a = decide(1.0, 4.0);
        let (c, l) = a.measured_ns();
        assert!((c.unwrap() - 1.0).abs() < 1e-9 && (l.unwrap() - 4.0).abs() < 1e-9);
    }

    #[test]
    fn it_waits_for_particles_before_deciding() {
        let mut a = AutoMode::default();
        for _ in 0..1000 {
            a.observe(1.0 / 60.0, 0.01, 10, 10, 10, None);
        }
        assert_eq!(a.phase(), AutoPhase::Warmup);
        assert_eq!(a.measured_ns(), (None, None));
    }

    #[test]
    fn the_warm_up_waits_for_deaths_up_to_its_limit() {
        let mut a = AutoMode::default();
        let dt = 1.0 / 60.0;
        // Births and no deaths yet (an emitter filling the scene): 5 s and still warming up.
        for _ in 0..300 {
            a.observe(dt, 1.0, 10_000, 100, 0, None);
        }
        assert_eq!(a.phase(), AutoPhase::Warmup);
        // Deaths start: half a second of measurement, then the probe.
        for _ in 0..31 {
            a.observe(dt, 1.0, 10_000, 100, 60, None);
        }
        assert_eq!(a.phase(), AutoPhase::Probe);
        // Never a death: the warm-up ends at its limit.
        let mut b = AutoMode::default();
        for _ in 0..(WARMUP_MAX_S / dt) as usize + 40 {
            b.observe(dt, 1.0, 10_000, 100, 0, None);
        }
        assert_eq!(b.phase(), AutoPhase::Probe);
    }

    #[test]
    fn the_probe_is_skipped_only_below_the_loose_floor() {
        let dt = 1.0 / 60.0;
        let n = 10_000;
        // Clustered 1 ns against a loose floor of 4 ns: clustered, and the probe never ran.
        let mut a = AutoMode::default();
        for _ in 0..200 {
            assert!(!a.loose());
            a.observe(dt, 1.0 * n as f64 * 1e-6, n, 10, 10, Some(4.0));
        }
        assert_eq!(a.phase(), AutoPhase::Clustered);
        assert_eq!(a.measured_ns().1, None);
        assert_eq!(a.loose_floor_ns(), Some(4.0));
        // A floor under the clustered cost proves nothing: the probe runs and decides.
        let mut b = AutoMode::default();
        for _ in 0..200 {
            let ns = if b.loose() { 3.0 } else { 1.0 };
            b.observe(dt, ns * n as f64 * 1e-6, n, 10, 10, Some(0.5));
        }
        assert_eq!(b.phase(), AutoPhase::Clustered);
        assert_eq!(b.measured_ns().1, Some(3.0));
    }

    #[test]
    fn a_slow_window_of_the_probe_does_not_decide() {
        // Clustered 6 ns against loose 2 ns (the paper fountain), but one window of the probe's
        // measurement runs 10 times slow (its mean over the measurement would be 8 ns, and
        // clustered would win): the least window mean still says loose.
        let dt = 1.0 / 60.0;
        let n = 10_000;
        let mut a = AutoMode::default();
        let mut probe_frames = 0;
        for _ in 0..300 {
            let ns = if a.loose() {
                probe_frames += 1;
                // The measured half of the probe starts at its 31st frame.
                if (31..41).contains(&probe_frames) {
                    20.0
                } else {
                    2.0
                }
            } else {
                6.0
            };
            a.observe(dt, ns * n as f64 * 1e-6, n, 10, 10, None);
        }
        assert_eq!(a.phase(), AutoPhase::Loose, "{a:?}");
        assert!((a.measured_ns().1.unwrap() - 2.0).abs() < 1e-9);
    }
}
