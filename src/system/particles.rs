//! What the engines hand out about their particles: [`Particles`] (`f32` positions with masses,
//! ids and clusters, for renderers and the metrics) and [`ParticleStates`] (`f64` positions
//! and velocities, for the N-body energy and momentum).

use crate::dynamics::gravity::{BarnesHut, Bodies, DirectSum};
use crate::error::Result;
use crate::store::ParticleId;

/// Live particles, extracted: absolute positions with masses, ids and clusters, all in one
/// order (cluster by cluster, in store order of their blocks, under SLOD; store order
/// without).
#[derive(Debug, Clone, Default)]
pub struct Particles {
    /// Positions per axis.
    pub pos: [Vec<f32>; 3],
    /// Masses.
    pub mass: Vec<f32>,
    /// Stable ids.
    pub id: Vec<ParticleId>,
    /// Cluster slot of each particle (empty without SLOD).
    pub owner: Vec<u32>,
}

impl Particles {
    /// Live particles held.
    pub fn len(&self) -> usize {
        self.id.len()
    }

    /// True when none is held.
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// The view the metrics read.
    pub fn snapshot(&self) -> crate::metrics::Snapshot<'_> {
        crate::metrics::Snapshot {
            pos: [&self.pos[0], &self.pos[1], &self.pos[2]],
            mass: &self.mass,
            id: &self.id,
        }
    }

    /// Positions keyed by id, sorted by id.
    pub fn by_id(&self) -> Vec<(ParticleId, [f32; 3])> {
        let mut v: Vec<(ParticleId, [f32; 3])> = (0..self.len())
            .map(|i| (self.id[i], [self.pos[0][i], self.pos[1][i], self.pos[2][i]]))
            .collect();
        v.sort_by_key(|e| e.0);
        v
    }
}

/// Absolute `f64` states of every live particle, in the order of
/// [`crate::system::Simulation::snapshot`].
#[derive(Debug, Clone, Default)]
pub struct ParticleStates {
    /// Positions per axis.
    pub pos: [Vec<f64>; 3],
    /// Velocities per axis.
    pub vel: [Vec<f64>; 3],
    /// Masses.
    pub mass: Vec<f64>,
}

impl ParticleStates {
    /// Empties every column.
    pub fn clear(&mut self) {
        self.pos
            .iter_mut()
            .chain(&mut self.vel)
            .for_each(Vec::clear);
        self.mass.clear();
    }

    /// Appends one particle's state and mass.
    pub fn push(&mut self, (pos, vel): ([f64; 3], [f64; 3]), mass: f64) {
        for a in 0..3 {
            self.pos[a].push(pos[a]);
            self.vel[a].push(vel[a]);
        }
        self.mass.push(mass);
    }

    /// The bodies view of these states.
    pub fn bodies(&self) -> Bodies<'_> {
        Bodies::new([&self.pos[0], &self.pos[1], &self.pos[2]], &self.mass)
    }

    /// Kinetic energy `½ Σ m v²`.
    pub fn kinetic_energy(&self) -> f64 {
        0.5 * (0..self.mass.len())
            .map(|i| {
                self.mass[i]
                    * (self.vel[0][i].powi(2) + self.vel[1][i].powi(2) + self.vel[2][i].powi(2))
            })
            .sum::<f64>()
    }

    /// Total momentum and `Σ m |v|` (the scale momentum errors are measured against).
    pub fn momentum(&self) -> ([f64; 3], f64) {
        let mut p = [0.0; 3];
        let mut scale = 0.0;
        for i in 0..self.mass.len() {
            let v = [self.vel[0][i], self.vel[1][i], self.vel[2][i]];
            for a in 0..3 {
                p[a] += self.mass[i] * v[a];
            }
            scale += self.mass[i] * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        }
        (p, scale)
    }

    /// Total energy, kinetic plus potential: the potential by direct `f64` summation up to
    /// [`DIRECT_ENERGY_MAX`] particles, by Barnes-Hut at θ = 0.25 above.
    pub fn total_energy(&self, softening: f64) -> Result<f64> {
        let pot = if self.mass.len() <= DIRECT_ENERGY_MAX {
            DirectSum::new(softening)?.potential_energy(self.bodies())?
        } else {
            BarnesHut::new(0.25, softening)?.potential_energy(self.bodies())?
        };
        Ok(self.kinetic_energy() + pot)
    }
}

/// Largest particle count whose energy is computed by direct summation.
pub const DIRECT_ENERGY_MAX: usize = 20_000;
