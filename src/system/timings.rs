//! What a step cost and what it did: phase timings of the field and N-body engines, and the
//! counts of items each phase handled (the denominators of its cost per item, which the
//! governor reads).

use serde::Serialize;
use std::time::Instant;

/// Wall time of one step's phases, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct StepTimings {
    /// Emission and insertion of new particles.
    pub spawn_ms: f64,
    /// Force evaluation and integration.
    pub dynamics_ms: f64,
    /// Removal of dead particles.
    pub cull_ms: f64,
    /// SLOD-tree maintenance (zero for the baseline).
    pub relocation_ms: f64,
    /// The rest of the step's wall time as its caller sees it: the hand-off to the thread
    /// pool and back where the step ran on a pool worker
    /// ([`crate::dynamics::hand_off::run_step`]), and the step's own bookkeeping.
    #[serde(default)]
    pub other_ms: f64,
}

/// Phase timings that add up to a step's wall time.
pub trait PhaseTimings {
    /// The whole step, ms.
    fn step_ms(&self) -> f64;
}

impl PhaseTimings for StepTimings {
    fn step_ms(&self) -> f64 {
        self.total()
    }
}

impl PhaseTimings for NbodyTimings {
    fn step_ms(&self) -> f64 {
        self.total()
    }
}

impl StepTimings {
    /// The whole step.
    pub fn total(&self) -> f64 {
        self.phases() + self.other_ms
    }

    /// The four phases' sum.
    pub fn phases(&self) -> f64 {
        self.spawn_ms + self.dynamics_ms + self.cull_ms + self.relocation_ms
    }

    /// Sets [`StepTimings::other_ms`] from the step's wall time.
    pub fn set_wall(&mut self, wall: std::time::Duration) {
        self.other_ms = rest_ms(wall, self.phases());
    }
}

/// What one step did, counted: the denominators of its cost per item.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct StepCounts {
    /// Particles born.
    pub births: u64,
    /// Particles that died.
    pub deaths: u64,
    /// Clusters placed again after crossing a cell boundary (0 without SLOD).
    pub relocations: u64,
    /// Bodies integrated: clusters, or particles without SLOD.
    pub bodies: u64,
    /// Pairwise interactions of the force evaluation (N-body systems; 0 for field systems).
    pub interactions: u64,
}

impl StepCounts {
    /// Nanoseconds per item of each phase: (per body of dynamics, per birth of spawn, per
    /// death of cull, per relocation of relocation); `None` where the count is zero.
    pub fn ns_per_item(&self, t: &StepTimings) -> [Option<f64>; 4] {
        let per = |ms: f64, n: u64| (n > 0).then(|| ms * 1e6 / n as f64);
        [
            per(t.dynamics_ms, self.bodies),
            per(t.spawn_ms, self.births),
            per(t.cull_ms, self.deaths),
            per(t.relocation_ms, self.relocations),
        ]
    }
}

/// Milliseconds since `t`.
pub(crate) fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Wall time of one N-body step's phases, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct NbodyTimings {
    /// Tree build (zero for direct summation).
    pub build_ms: f64,
    /// Force evaluation.
    pub force_ms: f64,
    /// The two kicks and the drift.
    pub integrate_ms: f64,
    /// SLOD-tree maintenance (zero without SLOD).
    pub relocate_ms: f64,
    /// The near field's residuals, reactions and kicks (zero without it).
    pub near_ms: f64,
    /// The rest of the step's wall time as its caller sees it (as
    /// [`StepTimings::other_ms`]).
    #[serde(default)]
    pub other_ms: f64,
}

impl NbodyTimings {
    /// The whole step.
    pub fn total(&self) -> f64 {
        self.phases() + self.other_ms
    }

    /// The five parts' sum.
    pub fn phases(&self) -> f64 {
        self.build_ms + self.force_ms + self.integrate_ms + self.relocate_ms + self.near_ms
    }

    /// Sets [`NbodyTimings::other_ms`] from the step's wall time.
    pub fn set_wall(&mut self, wall: std::time::Duration) {
        self.other_ms = rest_ms(wall, self.phases());
    }
}

/// A step's wall time less its timed parts, ms (never below zero).
fn rest_ms(wall: std::time::Duration, parts: f64) -> f64 {
    (wall.as_secs_f64() * 1e3 - parts).max(0.0)
}
