//! What happened in a step, for an application that mirrors particles (spawns sprites, plays
//! sounds on deaths): [`Event`]s, recorded by [`crate::system::SlodSim::record_events`] and
//! drained by [`crate::system::SlodSim::drain_events`].

use crate::store::ParticleId;

/// Something that happened to particles or clusters in a step ([`crate::system::SlodSim::record_events`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// Particles with ids `first..first + count` were born.
    Born {
        /// The first id.
        first: ParticleId,
        /// How many, with consecutive ids.
        count: u64,
    },
    /// The particle `id` died (its lifetime ended, it passed the floor, or it was killed).
    Died {
        /// Its id.
        id: ParticleId,
    },
    /// Two clusters merged (their masses and velocities, and the merged velocity).
    Merged(crate::cluster::MergeRecord),
    /// Clusters split this step (by the k-D rule or the linear model's rules).
    Split {
        /// How many splits.
        count: u64,
    },
}
