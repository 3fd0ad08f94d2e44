//! The particle store: one `Vec` per field (structure of arrays), stable ids, spawn and removal
//! that never lose or duplicate a particle.
//!
//! The same store serves both paths. In the no-SLOD baseline `pos`/`vel` are absolute states.
//! Under SLOD (§4.4) they are the particle's *offset* from its cluster's frame, so a cluster step
//! never touches them (lazy deltas); `owner`/`slot` say which cluster holds the particle and where
//! in that cluster's member list it sits, so that a swap-remove can patch the one back-reference
//! it moves in O(1).

use crate::error::{finite, finite3, Result, SlodError};
use glam::Vec3;

/// `u32::MAX`: "no cluster" / "no node".
pub const NONE: u32 = u32::MAX;

/// A particle as the user hands it in (absolute state).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParticleInit {
    /// Position, metres.
    pub pos: Vec3,
    /// Velocity, metres per second.
    pub vel: Vec3,
    /// Mass, kilograms (>= 0).
    pub mass: f32,
    /// Simulated time at which the particle dies (`f32::INFINITY` for never).
    pub death_time: f32,
}

impl ParticleInit {
    /// Checks the state: finite position and velocity, mass >= 0, death time not NaN.
    ///
    /// ```
    /// use slod::store::ParticleInit;
    /// use glam::Vec3;
    /// let p = ParticleInit { pos: Vec3::ZERO, vel: Vec3::X, mass: 1.0, death_time: 2.0 };
    /// assert!(p.validate().is_ok());
    /// let bad = ParticleInit { mass: -1.0, ..p };
    /// assert!(bad.validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<()> {
        finite3("particle position", self.pos)?;
        finite3("particle velocity", self.vel)?;
        finite("particle mass", "m", self.mass)?;
        if self.mass < 0.0 {
            return Err(SlodError::NegativeMass(self.mass));
        }
        if self.death_time.is_nan() {
            return Err(SlodError::NonFinite {
                what: "particle death time",
                component: "t",
                value: self.death_time,
            });
        }
        Ok(())
    }
}

/// Structure-of-arrays particle storage.
#[derive(Debug, Clone, Default)]
pub struct ParticleStore {
    /// Position (absolute, or offset from the owning cluster's frame), per axis.
    pub pos: [Vec<f32>; 3],
    /// Velocity (absolute, or offset from the owning cluster's frame), per axis.
    pub vel: [Vec<f32>; 3],
    /// Mass.
    pub mass: Vec<f32>,
    /// Simulated time of death.
    pub death: Vec<f32>,
    /// Stable id, unique over the store's life, assigned in spawn order.
    pub id: Vec<u64>,
    /// Owning cluster, or [`NONE`].
    pub owner: Vec<u32>,
    /// Index in the owning cluster's member list.
    pub slot: Vec<u32>,
    next_id: u64,
}

impl ParticleStore {
    /// An empty store.
    ///
    /// ```
    /// let s = slod::store::ParticleStore::new();
    /// assert!(s.is_empty());
    /// ```
    pub fn new() -> Self {
        Self::default()
    }

    /// Live particles.
    pub fn len(&self) -> usize {
        self.mass.len()
    }

    /// True when no particle is alive.
    pub fn is_empty(&self) -> bool {
        self.mass.is_empty()
    }

    /// The id the next spawned particle will get (= particles ever spawned).
    pub fn next_id(&self) -> u64 {
        self.next_id
    }

    /// Appends a checked particle, unowned, and returns its index.
    pub fn spawn(&mut self, p: &ParticleInit) -> Result<usize> {
        p.validate()?;
        Ok(self.push_unchecked(p))
    }

    /// Appends a particle already known to be valid (emitters make only valid ones).
    pub(crate) fn push_unchecked(&mut self, p: &ParticleInit) -> usize {
        let i = self.len();
        for a in 0..3 {
            self.pos[a].push(p.pos[a]);
            self.vel[a].push(p.vel[a]);
        }
        self.mass.push(p.mass);
        self.death.push(p.death_time);
        self.id.push(self.next_id);
        self.owner.push(NONE);
        self.slot.push(0);
        self.next_id += 1;
        i
    }

    /// Removes particle `i` by moving the last particle into its place. Returns the index the
    /// moved particle had (`None` if `i` was last), so the caller can patch its back-references.
    pub fn swap_remove(&mut self, i: usize) -> Option<usize> {
        let last = self.len() - 1;
        for a in 0..3 {
            self.pos[a].swap_remove(i);
            self.vel[a].swap_remove(i);
        }
        self.mass.swap_remove(i);
        self.death.swap_remove(i);
        self.id.swap_remove(i);
        self.owner.swap_remove(i);
        self.slot.swap_remove(i);
        (i != last).then_some(last)
    }

    /// Position of particle `i` as stored (absolute only for unowned particles).
    pub fn stored_pos(&self, i: usize) -> Vec3 {
        Vec3::new(self.pos[0][i], self.pos[1][i], self.pos[2][i])
    }

    /// Velocity of particle `i` as stored.
    pub fn stored_vel(&self, i: usize) -> Vec3 {
        Vec3::new(self.vel[0][i], self.vel[1][i], self.vel[2][i])
    }
}
