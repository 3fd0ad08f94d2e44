//! Particles by id in a clustered store, for both SLOD engines: find a live particle's
//! cluster and slot, read its absolute state, take it out of its cluster. O(particles): the
//! engines keep no id index, because a step would have to maintain it for every member that
//! moves (births, deaths, merges, splits, compaction), and by-id calls are rare.

use crate::cluster::{Clusters, MemberState};
use crate::error::{Result, SlodError};
use crate::store::{ParticleId, ParticleStore};
use crate::tree::SlodTree;
use glam::Vec3;

/// The cluster and store slot of the live particle `id`.
pub(crate) fn locate(store: &ParticleStore, cl: &Clusters, id: ParticleId) -> Result<(u32, usize)> {
    (0..cl.slots() as u32)
        .filter(|&c| cl.alive[c as usize])
        .find_map(|c| {
            cl.members(c)
                .find(|&s| store.id[s] == id.raw())
                .map(|s| (c, s))
        })
        .ok_or(SlodError::NoSuchParticle(id))
}

/// The absolute position and velocity of the particle at cluster `c`, slot `s`, in `f32`.
pub(crate) fn state_f32(store: &ParticleStore, cl: &Clusters, c: u32, s: usize) -> (Vec3, Vec3) {
    let (p, v) = cl.member_state(store, c, s);
    (
        Vec3::from(p.map(|x| x as f32)),
        Vec3::from(v.map(|x| x as f32)),
    )
}

/// Takes the particle at cluster `c`, slot `s` out of its cluster (and the cluster out of the
/// tree when it empties), returning it as a member with its id, mass and death time, at `pos`
/// and `vel` when given (the caller has checked them), else where it was.
pub(crate) fn take_out(
    store: &mut ParticleStore,
    cl: &mut Clusters,
    tree: &mut SlodTree,
    (c, s): (u32, usize),
    moved: Option<(Vec3, Vec3)>,
) -> MemberState {
    let (pos, vel) = match moved {
        Some((p, v)) => (p.as_dvec3().to_array(), v.as_dvec3().to_array()),
        None => cl.member_state(store, c, s),
    };
    let m = MemberState {
        id: store.id[s],
        pos,
        vel,
        mass: store.mass[s],
        death: store.death[s],
    };
    if cl.remove_member(store, c, s) {
        tree.remove_empty(cl, c);
    }
    m
}
