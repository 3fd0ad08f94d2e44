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
//! Two policies ([`Policy`]):
//!
//! * `paper` (§5.2): the mean of the last three frame times against the budget; one step of ±1
//!   on the background's maximum cluster size per frame (up when over the budget, down when
//!   under 90 % of it: the dead band keeps it from hunting), then escalation when the size is
//!   at its cap and the frames are still over: the breadth and the grid cell grow by a quarter
//!   every [`ESCALATE_AFTER`] frames, up to 4× (the paper warns that changing the partition
//!   makes clusters reinsert: a breadth change costs nothing until clusters next merge, a cell
//!   change relays the ROI's grid and reinserts its clusters, so `SlodSim::apply_governor`
//!   relays one ROI a frame).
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
//!   scale with the clusters and births do not depend on k. It solves for the size whose predicted frame is
//!   [`MODEL_TARGET`] of the budget and moves half way there each frame, at most 1.5× up or down,
//!   not at all inside a ±5 % dead band, and never against the mean of the last three frames
//!   (the model sets how far to go, the measured frames which way).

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
    /// §5.2: mean of the last 3 frames, ±1 a frame, then escalation.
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
    recent: VecDeque<f64>,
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
            recent: VecDeque::with_capacity(3),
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
        if self.recent.len() == 3 {
            self.recent.pop_front();
        }
        self.recent.push_back(c.frame_ms);
        let mean = self.recent.iter().sum::<f64>() / self.recent.len() as f64;
        match self.policy {
            Policy::Paper => self.paper(mean),
            Policy::Model => self.model(c, mean),
        }
        self.escalate(mean);
        self.settings()
    }

    fn paper(&mut self, mean: f64) {
        if mean > self.budget_ms {
            self.k = (self.k.round() + 1.0).min(self.k_max);
        } else if mean < PAPER_LOW * self.budget_ms {
            self.k = (self.k.round() - 1.0).max(1.0);
        }
    }

    fn model(&mut self, c: &FrameCost, mean: f64) {
        let k_now = self.k.round().max(1.0);
        let target = MODEL_TARGET * self.budget_ms;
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
        if (predicted - target).abs() <= DEAD_BAND * target || variable <= 0.0 {
            return;
        }
        let room = target - fixed;
        let wanted = if room <= 0.0 {
            self.k_max
        } else {
            k_now * (variable / room).powf(1.0 / GAMMA)
        };
        let mut step = (0.5 * (wanted - self.k)).clamp(-self.k / 3.0, self.k / 2.0);
        // The model only sets how far to go: the direction must agree with the measured frames
        // (where clusters do not answer the size as the model says, e.g. a few streams at
        // small scale, it would otherwise shrink sizes while over the budget).
        if mean > target * (1.0 + DEAD_BAND) {
            step = step.max(0.0);
        } else if mean < target * (1.0 - DEAD_BAND) {
            step = step.min(0.0);
        }
        self.k = (self.k + step).clamp(1.0, self.k_max);
    }

    fn escalate(&mut self, mean: f64) {
        if self.k.round() >= self.k_max && mean > self.budget_ms {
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

    /// Median of the recent fixed parts.
    fn fixed(&self) -> f64 {
        let mut v: Vec<f64> = self.fixed.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(0.0)
    }
}
