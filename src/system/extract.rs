//! Extraction: absolute positions and velocities of the members from their clusters' frames
//! and stored offsets (one streaming pass over contiguous blocks), and the data a renderer
//! needs to do the same on the GPU ([`Composition`]).

use crate::cluster::Clusters;
use crate::dynamics::{vectorised, CHUNK, PAR_MIN};
use crate::motion::PhiShape;
use crate::store::{ParticleId, ParticleStore};
use crate::system::Particles;
use rayon::prelude::*;

/// Masses, ids and owners of every live particle, in extraction order.
pub(crate) fn snapshot_data(store: &ParticleStore, cl: &Clusters, out: &mut Particles) {
    out.mass.clear();
    out.id.clear();
    out.owner.clear();
    for c in (0..cl.slots() as u32).filter(|&c| cl.alive[c as usize]) {
        let r = cl.members(c);
        out.mass.extend_from_slice(&store.mass[r.clone()]);
        out.id
            .extend(store.id[r.clone()].iter().map(|&i| ParticleId::from_raw(i)));
        out.owner.extend(std::iter::repeat_n(c, r.len()));
    }
}

/// `out_a[j] = base[a] + rows[a] · (offsets of member j)` for the three axes: one pass over the
/// six offset streams. Separate slice parameters (each `noalias` to LLVM) and one length, so
/// the loop has no bounds checks and no reloads, and packs into SIMD lanes.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn apply_rows(
    o0: &mut [f32],
    o1: &mut [f32],
    o2: &mut [f32],
    px: &[f32],
    py: &[f32],
    pz: &[f32],
    vx: &[f32],
    vy: &[f32],
    vz: &[f32],
    rows: &[[f32; 6]; 3],
    base: &[f32; 3],
) {
    let n = o0.len();
    let (o1, o2) = (&mut o1[..n], &mut o2[..n]);
    let (px, py, pz, vx, vy, vz) = (&px[..n], &py[..n], &pz[..n], &vx[..n], &vy[..n], &vz[..n]);
    for j in 0..n {
        let d = [px[j], py[j], pz[j], vx[j], vy[j], vz[j]];
        let v: [f32; 3] = std::array::from_fn(|a| {
            let r = rows[a];
            base[a]
                + r[0] * d[0]
                + r[1] * d[1]
                + r[2] * d[2]
                + r[3] * d[3]
                + r[4] * d[4]
                + r[5] * d[5]
        });
        o0[j] = v[0];
        o1[j] = v[1];
        o2[j] = v[2];
    }
}

/// Cluster `c`'s frame for positions (`base` 0) or velocities (`base` 3): a member with stored
/// offsets `d` (position then velocity) is at `b + R·d`, with `b` the centre plus Φ applied to
/// the frame bias and `R` rows `base..base + 3` of Φ (rigid: `b` the frame, `R` the identity
/// on the matching three offsets).
pub(crate) fn frame_rows(clusters: &Clusters, c: u32, base: usize) -> ([f32; 3], [[f32; 6]; 3]) {
    let phi = clusters.phi_of(c);
    let dev = phi.apply(clusters.bias[c as usize]);
    let centre = if base == 0 {
        clusters.centre_of(c)
    } else {
        clusters.velocity_of(c)
    };
    let rows: [[f32; 6]; 3] = std::array::from_fn(|ax| phi.row(base + ax).map(|x| x as f32));
    let b: [f32; 3] = std::array::from_fn(|ax| (centre[ax] + dev[base + ax]) as f32);
    (b, rows)
}

/// What a renderer needs to compose particle positions on the GPU instead of reading them
/// back ([`crate::system::SlodSim::composition`]): per cluster a frame, per member its stored offsets and its
/// cluster. Member `i` of cluster `c = cluster[i]` is at
///
/// `p_i = b_c + R_c · d_i`,
///
/// with `b_c = frames[c][0..3]`, `R_c` the 3×6 matrix `frames[c][3..21]` (row-major) and
/// `d_i = offsets[i]` (position offset, then velocity offset). Under the rigid model `R_c` is
/// `[I | 0]`; under the linear one it is the position rows of the cluster's Φ. The frames
/// change every step, the offsets only when membership changes, so a renderer uploads the
/// small `frames` buffer each frame and the large ones when [`crate::system::StepCounts`] say members moved.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Composition {
    /// Per live cluster: `b` then `R` row-major, 21 floats.
    pub frames: Vec<[f32; 21]>,
    /// Per live member, in the order of [`crate::system::Simulation::positions`]: its six offsets.
    pub offsets: Vec<[f32; 6]>,
    /// Per live member: its cluster's index into `frames`.
    pub cluster: Vec<u32>,
}

/// Absolute positions (`base` 0) or velocities (`base` 3) of every live particle, cluster by
/// cluster in slot order, from the clusters' frames and the stored offsets.
pub(crate) fn extract_into(
    store: &ParticleStore,
    clusters: &Clusters,
    base: usize,
    out: &mut [Vec<f32>; 3],
) {
    let n = store.len();
    let src = if base == 0 { &store.pos } else { &store.vel };
    // Work items: runs of clusters holding about CHUNK particles, each with its own slice of
    // the output (prefix sums of member counts), so the pass is parallel and each item
    // streams: per cluster one f32 frame, then a contiguous add over its block.
    let mut items: Vec<(u32, u32, usize)> = Vec::new();
    let (mut first, mut held) = (0u32, 0usize);
    let slots = clusters.slots() as u32;
    for c in 0..slots {
        if clusters.alive[c as usize] {
            held += clusters.size(c);
        }
        if held >= CHUNK || c + 1 == slots {
            items.push((first, c + 1, held));
            (first, held) = (c + 1, 0);
        }
    }
    for o in out.iter_mut() {
        o.resize(n, 0.0);
    }
    let [ox, oy, oz] = out;
    let (mut rx, mut ry, mut rz) = (&mut ox[..], &mut oy[..], &mut oz[..]);
    let mut work = Vec::with_capacity(items.len());
    for &(a, b, len) in &items {
        let (hx, tx) = std::mem::take(&mut rx).split_at_mut(len);
        let (hy, ty) = std::mem::take(&mut ry).split_at_mut(len);
        let (hz, tz) = std::mem::take(&mut rz).split_at_mut(len);
        (rx, ry, rz) = (tx, ty, tz);
        work.push((a, b, [hx, hy, hz]));
    }
    let rigid = clusters.shape == PhiShape::Identity;
    let run = |(a, b, mut o): (u32, u32, [&mut [f32]; 3])| {
        let mut k = 0;
        for c in (a..b).filter(|&c| clusters.alive[c as usize]) {
            let r = clusters.members(c);
            let len = r.len();
            if rigid {
                // Rigid: the frame plus the stored offset.
                let f = clusters.frame(c);
                for (ax, oa) in o.iter_mut().enumerate() {
                    let fa = f[base + ax] as f32;
                    for (x, &d) in oa[k..k + len].iter_mut().zip(&src[ax][r.clone()]) {
                        *x = fa + d;
                    }
                }
            } else {
                // Linear: row `base + ax` of Φ applied to (bias + offset), i.e. a per-cluster
                // constant plus that row over the member's six offsets.
                let (fr, rows) = frame_rows(clusters, c, base);
                let st = &store;
                let (ox, oy, oz) = (
                    &st.pos[0][r.clone()],
                    &st.pos[1][r.clone()],
                    &st.pos[2][r.clone()],
                );
                let (vx, vy, vz) = (
                    &st.vel[0][r.clone()],
                    &st.vel[1][r.clone()],
                    &st.vel[2][r.clone()],
                );
                let [o0, o1, o2] = &mut o;
                let (o0, o1, o2) = (
                    &mut o0[k..k + len],
                    &mut o1[k..k + len],
                    &mut o2[k..k + len],
                );
                vectorised(
                    #[inline(always)]
                    || apply_rows(o0, o1, o2, ox, oy, oz, vx, vy, vz, &rows, &fr),
                );
            }
            k += len;
        }
    };
    if n < PAR_MIN {
        work.into_iter().for_each(run);
    } else {
        work.into_par_iter().for_each(run);
    }
}
