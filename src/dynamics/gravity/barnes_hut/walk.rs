//! One target group's walk of a Barnes-Hut tree (the paper's reference \[1\], §3): a single
//! forward loop over the preorder nodes and their skip links, with the opening criterion
//! (see the parent module's docs), building the group's interaction list.

use super::build::Tree;
use crate::dynamics::gravity::kernel::{QuadList, SourceList};

/// Appends what a group with bounding box `lo..hi` feels of `tree`: opened leaves' bodies to
/// `list`, accepted nodes to `quads` (with their quadrupoles) or, without it, as monopoles to
/// `list`.
pub(super) fn gather(
    tree: &Tree,
    lo: [f32; 3],
    hi: [f32; 3],
    list: &mut SourceList,
    mut quads: Option<&mut QuadList>,
) {
    let nodes = tree.nodes;
    let mut i = 0;
    while i < nodes.len() {
        let nd = &nodes[i];
        if nd.mass <= 0.0 {
            i = nd.skip as usize;
            continue;
        }
        let mut d2 = 0.0f32;
        let mut touches = true;
        for a in 0..3 {
            let d = (lo[a] - nd.com[a]).max(nd.com[a] - hi[a]).max(0.0);
            d2 += d * d;
            touches &= lo[a] <= nd.centre[a] + nd.half && hi[a] >= nd.centre[a] - nd.half;
        }
        if !touches && d2 > nd.open2 {
            match quads.as_deref_mut() {
                Some(q) => q.push(nd.com, nd.mass, nd.quad),
                None => list.push(nd.com[0], nd.com[1], nd.com[2], nd.mass),
            }
            i = nd.skip as usize;
        } else if nd.leaf {
            let (a, z) = (nd.start as usize, (nd.start + nd.count) as usize);
            list.extend(&tree.x[a..z], &tree.y[a..z], &tree.z[a..z], &tree.m[a..z]);
            i = nd.skip as usize;
        } else {
            i += 1;
        }
    }
}
