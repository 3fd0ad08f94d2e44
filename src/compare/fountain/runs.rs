//! The runs of a field comparison (`slod compare fountain|cones|storm`): a plain sim, a SLOD
//! sim under a governor (§5.2, Fig. 8), or a SLOD sim whose view ROIs follow a camera (§4),
//! stepped alike.

use crate::compare::FieldBox;
use crate::governor::{FrameCost, Governor};
use crate::scene::Scene;
use crate::system::{Simulation, SlodSim, StepTimings};
use crate::view::CameraPath;
use crate::Result;

/// A fountain run of a comparison: a plain sim, or a SLOD sim under a governor or a camera.
pub(super) enum FountainRun {
    Plain(FieldBox),
    Governed(Box<GovernedRun>),
    View(Box<ViewRun>),
}

/// A SLOD sim, the governor holding its budget, the ROI parameters it started from, and the
/// background size after each step.
pub(super) struct GovernedRun {
    pub(super) sim: SlodSim,
    pub(super) governor: Governor,
    pub(super) base: Vec<crate::roi::RoiParams>,
    pub(super) max_cluster: Vec<u32>,
}

impl FountainRun {
    pub(super) fn sim(&self) -> &dyn Simulation<Timings = StepTimings> {
        match self {
            FountainRun::Plain(s) => s.as_ref(),
            FountainRun::Governed(g) => &g.sim,
            FountainRun::View(v) => &v.sim,
        }
    }

    pub(super) fn step(&mut self) -> Result<()> {
        match self {
            FountainRun::Plain(s) => s.advance()?,
            FountainRun::Governed(g) => {
                g.sim.advance()?;
                let (tm, n) = (g.sim.timings(), g.sim.counts());
                let settings = g.governor.observe(&FrameCost::of_step(&tm, &n));
                g.sim.apply_governor(&g.base, &settings)?;
                g.max_cluster
                    .push(settings.max_cluster.last().copied().unwrap_or(0));
            }
            FountainRun::View(v) => {
                // The view ROIs follow the camera, then the step.
                let cam = v.path.at(v.sim.time());
                v.sim.set_camera(v.first, &cam)?;
                v.sim.advance()?;
            }
        }
        Ok(())
    }
}

/// A SLOD sim whose ROIs `first` and `first + 1` follow a camera along `path`.
pub(super) struct ViewRun {
    pub(super) sim: SlodSim,
    pub(super) path: CameraPath,
    pub(super) first: usize,
}

/// The SLOD engine with `auto` mode off: a fixed-size row measures what its size costs, and
/// a governed one sets the sizes itself.
pub(super) fn fixed(scene: &Scene) -> Result<SlodSim> {
    let mut sim = SlodSim::new(scene)?;
    sim.set_auto(false);
    Ok(sim)
}
