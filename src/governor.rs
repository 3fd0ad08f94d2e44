//! The frame-rate governor (§5.2, Fig. 8): holds a frame budget by adjusting each ROI's
//! maximum cluster size from measured frame times.
//!
//! The frame time comes from whoever embeds the engine (render included) or from the step's
//! own clock; the governor never reads a clock itself, so it is deterministic, and the tests
//! drive it with a synthetic one.
//!
//! Every ROI keeps its own maximum cluster size, scaled by one common factor: ROI `i` gets
//! `max(1, round(base_i · s))`, where `base_i` is its size at construction (§5.2: "the same
//! percentage for every ROI"). The background ROI (the last) is the one reported.
//!
//! **What is held at the budget: the 95th percentile of frames**, not their mean (a game
//! budgets its worst frames; a periodic slow step hides in a mean). Both policies read the
//! frames measured since the background's size last changed, the last [`WINDOW`] at most
//! (frames at an older size say little about this one). The held frame is:
//!
//! * with a full window, its [`HOLD_PERCENTILE`]th percentile by nearest rank
//!   ([`percentile`]): of 20 frames the second slowest, so that one stray frame in 20 is let
//!   through and a slow step every tenth is not;
//! * with a shorter one (just after a change, while the frames still fall or rise to the new
//!   size, and before the window has seen the slow ones), its median times the 95th
//!   percentile, over the last [`WINDOW`] frames whatever the size, of how far each frame
//!   stood out above both its neighbours (at least 1). A slow step every tenth frame stands out
//!   by its excess, so it counts while it is out of view; a load step (frames rising) does not
//!   stand out, so it is answered at once.
//!
//! Two policies ([`Policy`]):
//!
//! * `paper` (§5.2, which used the mean of the last three frames): the held frame against
//!   the budget; one step of ±1 on the background's maximum cluster size per
//!   frame (up when over the budget, down when under 90 % of it: the dead band keeps it from
//!   hunting), then escalation when the size is at its cap and the frames are still over: the
//!   breadth and the grid cell grow by a quarter every [`ESCALATE_AFTER`] frames, up to 4× (the
//!   paper warns that changing the partition makes clusters reinsert: a breadth change costs
//!   nothing until clusters next merge, a cell change relays the ROI's grid and reinserts its
//!   clusters, so `SlodSim::apply_governor` relays one ROI a frame).
//! * `model` (the default): an online cost model from the step's own counts and phase times:
//!   ms per cluster (the dynamics phase over the clusters), per relocation (the relocation
//!   phase over the relocations) and per birth, each a running mean over about ten frames, and
//!   the frame's fixed part (everything that does not scale with the clusters: births, deaths,
//!   render) as the median of the last five frames. A least-squares fit of the frame time on
//!   the counts was tried first and rejected: births are constant in steady state and
//!   relocations move with the clusters, so the regressors are collinear, and on this noisy
//!   machine (frame times ±50 %) its coefficients swung negative from one second to the next.
//!   Without phase times (an engine that only reports its frame) the whole frame counts as
//!   variable. The clusters' response to the size is taken as `clusters ∝ k^{−γ}` with [`GAMMA`] = 0.75 (the
//!   large fountain's mean cluster sizes, 6.3 / 10.5 / 18.2 / 29.7 at k = 8 / 16 / 32 / 64; an
//!   online estimate was tried in design and rejected: clusters answer a new size over a
//!   cluster's lifetime, not in the frame, so a same-frame slope reads as γ ≈ 0); relocations
//!   scale with the clusters and births do not depend on k. The model predicts a typical
//!   frame; the held frame over the window's median (at least 1) scales that to the held
//!   percentile (it aims the typical frame that much lower). It solves for the size whose predicted 95th-percentile frame is
//!   [`MODEL_TARGET`] of the budget and moves half way there each frame, at most 1.5× up or down,
//!   not at all inside a ±5 % dead band, and never against the held frame (the model sets how
//!   far to go, the measured frames which way).

use crate::error::{Result, SlodError};
use std::collections::VecDeque;

/// Checks a frame budget, ms: finite and > 0.
pub fn check_budget(budget_ms: f64) -> Result<()> {
    if budget_ms.is_finite() && budget_ms > 0.0 {
        Ok(())
    } else {
        Err(SlodError::BadParameter {
            name: "budget_ms",
            value: budget_ms,
            why: "the frame budget must be finite and > 0",
        })
    }
}

/// How the governor picks sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Policy {
    /// §5.2: the 95th percentile of recent frames, ±1 a frame, then escalation.
    Paper,
    /// An online cost model fitted from the step's counts, damped.
    #[default]
    Model,
}

impl std::str::FromStr for Policy {
    type Err = SlodError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "paper" => Ok(Policy::Paper),
            "model" => Ok(Policy::Model),
            _ => Err(SlodError::BadChoice {
                name: "governor",
                value: s.to_string(),
                choices: "paper, model",
            }),
        }
    }
}

impl std::fmt::Display for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Policy::Paper => "paper",
            Policy::Model => "model",
        })
    }
}

/// What one frame cost, and the counts and phase times the cost model reads.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameCost {
    /// Measured frame time, ms.
    pub frame_ms: f64,
    /// Clusters (bodies) simulated this frame.
    pub clusters: f64,
    /// Relocations this frame.
    pub relocations: f64,
    /// Births this frame.
    pub births: f64,
    /// Time of the phase that scales with the clusters (SLOD's dynamics), ms; 0 if unknown.
    pub cluster_ms: f64,
    /// Time of the relocation phase, ms; 0 if unknown.
    pub relocation_ms: f64,
    /// Time of the birth phase, ms; 0 if unknown.
    pub birth_ms: f64,
}

impl FrameCost {
    /// A field step's cost as its own clock saw it: the step's time as the frame time, the
    /// dynamics phase as the part that scales with the clusters.
    pub fn of_step(t: &crate::system::StepTimings, n: &crate::system::StepCounts) -> Self {
        Self {
            frame_ms: t.total(),
            clusters: n.bodies as f64,
            relocations: n.relocations as f64,
            births: n.births as f64,
            cluster_ms: t.dynamics_ms,
            relocation_ms: t.relocation_ms,
            birth_ms: t.spawn_ms,
        }
    }
}

/// The governor's decision for the next frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Maximum cluster size per ROI, in precedence order.
    pub max_cluster: Vec<u32>,
    /// Every ROI's breadth as a multiple of its breadth at construction (escalation).
    pub breadth_scale: f64,
}

/// The `model` policy's elasticity of the cluster count in the maximum size (see the module
/// docs).
pub const GAMMA: f64 = 0.75;
/// Frames at the size cap, still over the budget, before the breadth grows.
pub const ESCALATE_AFTER: u32 = 30;
/// The fraction of the budget the `model` policy aims at (the rest absorbs frame-time noise).
pub const MODEL_TARGET: f64 = 0.9;
/// Most frames the held percentile is taken over (those since the size last changed).
pub const WINDOW: usize = 20;
/// The percentile of frames both policies hold at the budget.
pub const HOLD_PERCENTILE: f64 = 95.0;
/// The `paper` policy lowers the size only below this fraction of the budget.
const PAPER_LOW: f64 = 0.9;
/// The `model` policy's dead band around its target, relative.
const DEAD_BAND: f64 = 0.05;
/// Largest breadth growth of the escalation.
const BREADTH_SCALE_MAX: f64 = 4.0;

/// Holds a frame budget (see the module docs).
#[derive(Debug, Clone)]
pub struct Governor {
    budget_ms: f64,
    policy: Policy,
    base: Vec<u32>,
    /// The background's size, continuous (the `model` policy moves it by fractions).
    k: f64,
    k_max: f64,
    /// Frame times since the background's size last changed, the last [`WINDOW`] at most.
    recent: VecDeque<f64>,
    /// The last three frame times, whatever the size (a frame and its neighbours).
    last: VecDeque<f64>,
    /// Over the last [`WINDOW`] frames, how far each stood out above both its neighbours (at
    /// least 1).
    spikes: VecDeque<f64>,
    over_at_cap: u32,
    breadth_scale: f64,
    costs: CostModel,
}

impl Governor {
    /// A governor holding `budget_ms` over ROIs whose current maximum cluster sizes are
    /// `base` (precedence order, the background last); the background's size stays within
    /// `1..=k_max`.
    ///
    /// ```
    /// use slod::governor::{FrameCost, Governor, Policy};
    /// let mut g = Governor::new(10.0, Policy::Paper, vec![4, 8], 64).unwrap();
    /// // Three slow frames: the paper policy adds one to the background's size.
    /// let slow = FrameCost { frame_ms: 20.0, ..Default::default() };
    /// let s = g.observe(&slow);
    /// assert_eq!(s.max_cluster, vec![5, 9]);
    /// assert!(Governor::new(0.0, Policy::Model, vec![8], 64).is_err());
    /// ```
    pub fn new(budget_ms: f64, policy: Policy, base: Vec<u32>, k_max: u32) -> Result<Self> {
        check_budget(budget_ms)?;
        let Some(&bg) = base.last() else {
            return Err(SlodError::NoBackground);
        };
        if base.contains(&0) || k_max == 0 {
            return Err(SlodError::BadParameter {
                name: "max_cluster",
                value: 0.0,
                why: "cluster sizes must be >= 1",
            });
        }
        Ok(Self {
            budget_ms,
            policy,
            k: f64::from(bg),
            k_max: f64::from(k_max.max(bg)),
            base,
            recent: VecDeque::with_capacity(WINDOW),
            last: VecDeque::with_capacity(3),
            spikes: VecDeque::with_capacity(WINDOW),
            over_at_cap: 0,
            breadth_scale: 1.0,
            costs: CostModel::default(),
        })
    }

    /// The budget, ms.
    pub fn budget_ms(&self) -> f64 {
        self.budget_ms
    }

    /// Changes the budget (the next frames adapt).
    pub fn set_budget_ms(&mut self, budget_ms: f64) -> Result<()> {
        check_budget(budget_ms)?;
        self.budget_ms = budget_ms;
        Ok(())
    }

    /// The `model` policy's cost model now: the frame's fixed part (ms), and ms per cluster,
    /// per relocation and per birth.
    pub fn cost_model(&self) -> [f64; 4] {
        let c = &self.costs;
        [c.fixed(), c.per_cluster, c.per_relocation, c.per_birth]
    }

    /// The policy.
    pub fn policy(&self) -> Policy {
        self.policy
    }

    /// The sizes and breadth scale now in force.
    pub fn settings(&self) -> Settings {
        let bg = f64::from(*self.base.last().expect("checked at construction"));
        let k = self.k.round().max(1.0);
        let scale = k / bg;
        let max_cluster = self
            .base
            .iter()
            .enumerate()
            .map(|(i, &b)| {
                if i + 1 == self.base.len() {
                    k as u32
                } else {
                    (f64::from(b) * scale).round().max(1.0) as u32
                }
            })
            .collect();
        Settings {
            max_cluster,
            breadth_scale: self.breadth_scale,
        }
    }

    /// Takes one frame's cost and returns the settings for the next frame.
    pub fn observe(&mut self, c: &FrameCost) -> Settings {
        if !(c.frame_ms.is_finite() && c.frame_ms >= 0.0) {
            return self.settings();
        }
        push(&mut self.recent, WINDOW, c.frame_ms);
        push(&mut self.last, 3, c.frame_ms);
        if let [before, frame, after] = self.last.make_contiguous() {
            // How far the frame before this one stands out above both neighbours: a slow
            // frame among fast ones gives its excess, a load step (frames rising) nothing.
            let around = before.max(*after);
            let out = if around > 0.0 { *frame / around } else { 1.0 };
            push(&mut self.spikes, WINDOW, out.max(1.0));
        }
        let (tail, median) = quantiles(&self.recent);
        let spread = |t: f64, m: f64| if m > 0.0 { (t / m).max(1.0) } else { 1.0 };
        let h = if self.recent.len() == WINDOW {
            Held {
                frame: tail,
                ratio: spread(tail, median),
            }
        } else {
            // A short window's top frame is no percentile (and just after a change, the
            // frames still falling or rising to the new size): its median, times how far
            // single frames have stood out lately.
            let ratio = quantiles(&self.spikes).0.max(1.0);
            Held {
                frame: median * ratio,
                ratio,
            }
        };
        let before = self.k.round();
        match self.policy {
            Policy::Paper => self.paper(h.frame),
            Policy::Model => self.model(c, &h),
        }
        self.escalate(h.frame);
        if self.k.round() != before {
            self.recent.clear();
        }
        self.settings()
    }

    fn paper(&mut self, held: f64) {
        if held > self.budget_ms {
            self.k = (self.k.round() + 1.0).min(self.k_max);
        } else if held < PAPER_LOW * self.budget_ms {
            self.k = (self.k.round() - 1.0).max(1.0);
        }
    }

    fn model(&mut self, c: &FrameCost, h: &Held) {
        let k_now = self.k.round().max(1.0);
        let target = MODEL_TARGET * self.budget_ms;
        // The cost model predicts a typical frame: aim it below the target by the held frame's
        // excess over the median, so that the 95th percentile lands on the target.
        let aim = target / h.ratio;
        let known = c.cluster_ms + c.relocation_ms > 0.0;
        let (variable, fixed) = if known {
            self.costs.add(c);
            let per_cluster = self.costs.per_cluster
                + self.costs.per_relocation * self.costs.relocations_per_cluster;
            (per_cluster * c.clusters, self.costs.fixed())
        } else {
            (c.frame_ms, 0.0)
        };
        let predicted = fixed + variable;
        if (predicted - aim).abs() <= DEAD_BAND * aim || variable <= 0.0 {
            return;
        }
        let room = aim - fixed;
        let wanted = if room <= 0.0 {
            self.k_max
        } else {
            k_now * (variable / room).powf(1.0 / GAMMA)
        };
        let mut step = (0.5 * (wanted - self.k)).clamp(-self.k / 3.0, self.k / 2.0);
        // The model only sets how far to go: the direction must agree with the measured frames
        // (where clusters do not answer the size as the model says, e.g. a few streams at
        // small scale, it would otherwise shrink sizes while over the budget).
        if h.frame > target * (1.0 + DEAD_BAND) {
            step = step.max(0.0);
        } else if h.frame < target * (1.0 - DEAD_BAND) {
            step = step.min(0.0);
        }
        self.k = (self.k + step).clamp(1.0, self.k_max);
    }

    fn escalate(&mut self, tail: f64) {
        if self.k.round() >= self.k_max && tail > self.budget_ms {
            self.over_at_cap += 1;
            if self.over_at_cap >= ESCALATE_AFTER && self.breadth_scale < BREADTH_SCALE_MAX {
                self.breadth_scale = (self.breadth_scale * 1.25).min(BREADTH_SCALE_MAX);
                self.over_at_cap = 0;
            }
        } else {
            self.over_at_cap = 0;
        }
    }
}

/// Appends `x` to `w`, keeping the last `n`.
fn push(w: &mut VecDeque<f64>, n: usize, x: f64) {
    if w.len() == n {
        w.pop_front();
    }
    w.push_back(x);
}

/// The [`HOLD_PERCENTILE`]th percentile and the median of some frame times.
fn quantiles(w: &VecDeque<f64>) -> (f64, f64) {
    let mut sorted: Vec<f64> = w.iter().copied().collect();
    sorted.sort_by(f64::total_cmp);
    (
        percentile_of_sorted(&sorted, HOLD_PERCENTILE),
        percentile_of_sorted(&sorted, 50.0),
    )
}

/// What both policies read of the recent frames (see the module docs).
struct Held {
    /// The held frame, ms: the window's [`HOLD_PERCENTILE`]th percentile, or while the window
    /// is not full, its median times the recent spikes' [`HOLD_PERCENTILE`]th percentile.
    frame: f64,
    /// That frame over the window's median, at least 1.
    ratio: f64,
}

/// The `p`th percentile (0–100) of `v` by nearest rank, on a sorted copy: the smallest value
/// with at least `p` % of the values at or below it (`p` = 50 is the median, the lower middle
/// of an even count; 95 of 20 values is the second largest, 99 of 100 the second largest);
/// NaN for no values. The one percentile of the crate: the governor's held frame time, and
/// the means' companions in `slod compare` and `slod run` (`slod::compare::Spread`).
///
/// ```
/// use slod::governor::percentile;
/// let v: Vec<f64> = (1..=20).rev().map(f64::from).collect();
/// assert_eq!(percentile(&v, 95.0), 19.0);
/// assert_eq!(percentile(&v, 50.0), 10.0);
/// assert_eq!(percentile(&v, 100.0), 20.0);
/// assert!(percentile(&[], 50.0).is_nan());
/// ```
pub fn percentile(v: &[f64], p: f64) -> f64 {
    let mut sorted = v.to_vec();
    sorted.sort_by(f64::total_cmp);
    percentile_of_sorted(&sorted, p)
}

/// [`percentile`] of values already sorted ascending (to take several from one sort).
pub fn percentile_of_sorted(sorted: &[f64], p: f64) -> f64 {
    let n = sorted.len();
    if n == 0 {
        return f64::NAN;
    }
    // 1-based nearest rank; p·n/100 is exact for whole p and n.
    let rank = (p * n as f64 / 100.0).ceil() as usize;
    sorted[rank.clamp(1, n) - 1]
}

/// The `model` policy's per-item costs (running means) and recent fixed parts.
#[derive(Debug, Clone, Default)]
struct CostModel {
    per_cluster: f64,
    per_relocation: f64,
    per_birth: f64,
    relocations_per_cluster: f64,
    fixed: VecDeque<f64>,
    frames: u32,
}

/// Weight of a new frame in the running means: about the last ten frames count.
const MEAN_WEIGHT: f64 = 0.1;

impl CostModel {
    fn add(&mut self, c: &FrameCost) {
        // The first frame sets the means; later ones move them by MEAN_WEIGHT.
        let w = if self.frames == 0 { 1.0 } else { MEAN_WEIGHT };
        let mean = |m: &mut f64, x: f64| *m += w * (x - *m);
        if c.clusters > 0.0 {
            mean(&mut self.per_cluster, c.cluster_ms / c.clusters);
            mean(
                &mut self.relocations_per_cluster,
                c.relocations / c.clusters,
            );
        }
        if c.relocations > 0.0 {
            mean(&mut self.per_relocation, c.relocation_ms / c.relocations);
        }
        if c.births > 0.0 {
            mean(&mut self.per_birth, c.birth_ms / c.births);
        }
        if self.fixed.len() == 5 {
            self.fixed.pop_front();
        }
        self.fixed
            .push_back((c.frame_ms - c.cluster_ms - c.relocation_ms).max(0.0));
        self.frames += 1;
    }

    /// Median of the recent fixed parts (0 before any).
    fn fixed(&self) -> f64 {
        let v: Vec<f64> = self.fixed.iter().copied().collect();
        if v.is_empty() {
            0.0
        } else {
            percentile(&v, 50.0)
        }
    }
}
