//! The engine's bookkeeping, checked: no particle lost or held twice, every cluster's block
//! and leaf where the tree says (tests and [`crate::system::SlodSim::check_invariants`] run it).

use crate::cluster::Clusters;
use crate::error::{Result, SlodError};
use crate::store::{ParticleStore, NONE};
use crate::tree::SlodTree;

/// Checks the bookkeeping: every live cluster owns a block of the store that no other block
/// overlaps and that holds its members; member counts add up to the live particles, no id is
/// held twice, cluster masses equal their members' sums, and every live cluster sits in
/// exactly one leaf, which is a leaf of its ROI. `loose` are the ids of the particles held
/// outside clusters ([`crate::system::loose`]): no id is held twice among them and the
/// members either. A violation is [`SlodError::BrokenInvariant`], saying what is wrong.
pub fn check_bookkeeping(
    store: &ParticleStore,
    cl: &Clusters,
    tree: &SlodTree,
    loose: &[u64],
) -> Result<()> {
    bookkeeping(store, cl, tree, loose).map_err(SlodError::BrokenInvariant)
}

fn bookkeeping(
    store: &ParticleStore,
    cl: &Clusters,
    tree: &SlodTree,
    loose: &[u64],
) -> std::result::Result<(), String> {
    let phi = &cl.phi;
    let blocks = cl.slots().div_ceil(crate::motion::LANES);
    let want = |holds: bool| if holds { blocks } else { 0 };
    let shape = cl.shape;
    let lens = [phi.blocks.len(), phi.tidal.len(), phi.wind_jacobian.len()];
    let wanted = [
        want(shape.stored()),
        want(shape.full()),
        want(shape == crate::motion::PhiShape::DragTurbulent),
    ];
    if lens != wanted {
        return Err(format!(
            "Φ's blocks, full blocks and wind Jacobians number {lens:?} for {} slots under {shape:?}, not {wanted:?}",
            cl.slots()
        ));
    }
    let mut used = vec![false; store.slots()];
    let mut ids = Vec::with_capacity(store.len());
    let (mut live, mut lifted) = (0, 0);
    for c in 0..cl.slots() {
        if !cl.alive[c] {
            if cl.count[c] != 0 || cl.start[c] != NONE {
                return Err(format!("free cluster {c} holds a block"));
            }
            continue;
        }
        live += 1;
        let n = cl.count[c] as usize;
        if n == 0 {
            return Err(format!("live cluster {c} is empty"));
        }
        let cap = 1usize << cl.class[c];
        let start = cl.start[c] as usize;
        if n > cap || start + cap > store.slots() {
            return Err(format!(
                "cluster {c}: {n} members in a block of {cap} at {start}, store has {}",
                store.slots()
            ));
        }
        if let Some(k) = (start..start + cap).find(|&s| used[s]) {
            return Err(format!("cluster {c}'s block overlaps another at slot {k}"));
        }
        used[start..start + cap].iter_mut().for_each(|u| *u = true);
        let mut m = 0.0;
        for s in cl.members(c as u32) {
            ids.push(store.id[s]);
            m += f64::from(store.mass[s]);
        }
        if (m - cl.mass[c]).abs() > 1e-9 * m.max(1e-30) + 1e-30 {
            return Err(format!("cluster {c} mass {} != members' {m}", cl.mass[c]));
        }
        let leaf = cl.node[c];
        if leaf == NONE {
            // Lifted out of the k-D tree when it crossed a cell full (`tree::relocate`).
            lifted += 1;
            continue;
        }
        let node = tree
            .arena
            .nodes
            .get(leaf as usize)
            .ok_or(format!("cluster {c} has no leaf"))?;
        if !node.is_leaf() || node.roi != cl.roi[c] {
            return Err(format!(
                "cluster {c} sits in node {leaf}, not a leaf of ROI {}",
                cl.roi[c]
            ));
        }
        let holders = tree.arena.clusters[leaf as usize]
            .iter()
            .filter(|&&x| x as usize == c)
            .count();
        if holders != 1 {
            return Err(format!("cluster {c} is listed {holders} times in its leaf"));
        }
    }
    if live != cl.live() {
        return Err(format!("{live} live clusters, counter says {}", cl.live()));
    }
    let listed: usize = tree.arena.clusters.iter().map(Vec::len).sum();
    if listed + lifted != live {
        return Err(format!(
            "leaves list {listed} clusters and {lifted} are out of the tree, {live} are live"
        ));
    }
    if ids.len() != store.len() {
        return Err(format!(
            "clusters hold {} particles, the store counts {}",
            ids.len(),
            store.len()
        ));
    }
    ids.extend_from_slice(loose);
    ids.sort_unstable();
    if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
        return Err(format!("particle {} is held twice", w[0]));
    }
    if let Some(&id) = ids.last() {
        if id >= store.next_raw() {
            return Err(format!("id {id} was never handed out"));
        }
    }
    Ok(())
}
