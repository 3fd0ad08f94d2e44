//! Extraction: absolute positions and velocities of the members from their clusters' frames
//! and stored offsets (one streaming pass over contiguous blocks), and the data a renderer
//! needs to do the same on the GPU ([`Composition`]).

use crate::cluster::Clusters;
use crate::dynamics::{prefetch, vectorised, CHUNK, CLUSTER_PAR_MIN, PAR_MIN};
use crate::motion::{PhiShape, LANES};
use crate::store::{ParticleId, ParticleStore};
use crate::system::Particles;
use rayon::prelude::*;

/// Masses, ids and owners of every live particle, in extraction order.
pub(crate) fn snapshot_data(
    store: &ParticleStore,
    cl: &Clusters,
    buffers: &SharedBuffers,
    out: &mut Particles,
) {
    out.mass.clear();
    out.id.clear();
    out.owner.clear();
    with_order(cl, buffers, |order| {
        for c in order {
            let r = cl.members(c);
            out.mass.extend_from_slice(&store.mass[r.clone()]);
            out.id
                .extend(store.id[r.clone()].iter().map(|&i| ParticleId::from_raw(i)));
            out.owner.extend(std::iter::repeat_n(c, r.len()));
        }
    });
}

/// `out_a[j] = base[a] + rows[a] · (offsets of member j)` for the three axes: one pass over the
/// six offset streams. Separate slice parameters (each `noalias` to LLVM) and one length, so
/// the loop has no bounds checks and no reloads, and packs into SIMD lanes.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn apply_rows(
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
///
/// The field shapes read Φ's lanes directly, in the operation order of [`Phi::apply`] and
/// [`Phi::row`], so the frames are bit for bit those of the whole `f64` Φ, without building it
/// (which cost ~60 ns a cluster: a floor dissolve takes two frames, extraction one a slot).
///
/// [`Phi::apply`]: crate::motion::Phi::apply
/// [`Phi::row`]: crate::motion::Phi::row
#[inline]
pub(crate) fn frame_rows(clusters: &Clusters, c: u32, base: usize) -> ([f32; 3], [[f32; 6]; 3]) {
    let c = c as usize;
    let vel = base == 3;
    let centre = if vel {
        &clusters.velocity
    } else {
        &clusters.centre
    };
    let bias = clusters.bias[c];
    let mut frame = ([0.0f32; 3], [[0.0f32; 6]; 3]);
    let f = &mut frame;
    match clusters.shape {
        PhiShape::Identity => {
            for a in 0..3 {
                f.0[a] = (centre[a][c] + bias[base + a]) as f32;
                f.1[a] = [0.0; 6];
                f.1[a][base + a] = 1.0;
            }
        }
        PhiShape::Drag | PhiShape::DragShear => {
            let (blk, l) = (&clusters.phi.blocks[c / LANES], c % LANES);
            let shear = clusters.shape == PhiShape::DragShear;
            for a in 0..3 {
                let col = if vel { &blk.y } else { &blk.x };
                let m = if vel { &blk.v } else { &blk.p };
                let h = if shear { f64::from(col[a][l]) } else { 0.0 };
                let r = [3 * a, 3 * a + 1, 3 * a + 2].map(|e| f64::from(m[e][l]));
                // Φ·bias, row `base + a`, as `Phi::apply` sums it.
                let dev = if vel {
                    h * bias[1] + r[0] * bias[3] + r[1] * bias[4] + r[2] * bias[5]
                } else {
                    bias[a] + h * bias[1] + r[0] * bias[3] + r[1] * bias[4] + r[2] * bias[5]
                };
                f.0[a] = (centre[a][c] + dev) as f32;
                let mut row = [0.0f64; 6];
                row[1] = h;
                if !vel {
                    row[a] += 1.0;
                }
                row[3..].copy_from_slice(&r);
                f.1[a] = row.map(|x| x as f32);
            }
        }
        PhiShape::DragTurbulent => {
            // Every entry of Φ varies: rows of the full X, P (or Y, V), read from the
            // lanes in `Phi::apply`'s order.
            let (blk, l) = (&clusters.phi.blocks[c / LANES], c % LANES);
            let tb = &clusters.phi.tidal[c / LANES];
            let (left, right) = if vel {
                (&tb.y, &blk.v)
            } else {
                (&tb.x, &blk.p)
            };
            for a in 0..3 {
                let x = [3 * a, 3 * a + 1, 3 * a + 2].map(|e| f64::from(left[e][l]));
                let r = [3 * a, 3 * a + 1, 3 * a + 2].map(|e| f64::from(right[e][l]));
                // Φ·bias, row `base + a`, summed as `Phi::apply` sums it.
                let dev = if vel {
                    x[0] * bias[0]
                        + x[1] * bias[1]
                        + x[2] * bias[2]
                        + r[0] * bias[3]
                        + r[1] * bias[4]
                        + r[2] * bias[5]
                } else {
                    bias[a]
                        + x[0] * bias[0]
                        + x[1] * bias[1]
                        + x[2] * bias[2]
                        + r[0] * bias[3]
                        + r[1] * bias[4]
                        + r[2] * bias[5]
                };
                f.0[a] = (centre[a][c] + dev) as f32;
                let mut row = [0.0f64; 6];
                row[..3].copy_from_slice(&x);
                if !vel {
                    row[a] += 1.0;
                }
                row[3..].copy_from_slice(&r);
                f.1[a] = row.map(|x| x as f32);
            }
        }
        PhiShape::Drift | PhiShape::Tidal => {
            let phi = clusters.phi_of(c as u32);
            let dev = phi.apply(bias);
            let centre = if vel {
                clusters.velocity_of(c as u32)
            } else {
                clusters.centre_of(c as u32)
            };
            f.1 = std::array::from_fn(|ax| phi.row(base + ax).map(|x| x as f32));
            f.0 = std::array::from_fn(|ax| (centre[ax] + dev[base + ax]) as f32);
        }
    }
    frame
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
/// small `frames` buffer each frame and the large ones when [`crate::system::StepCounts`] say members moved
/// (the clusters come in the store order of their blocks, which a compaction of the store
/// changes too; a compaction follows only a step that allocated blocks, by a birth, a merge
/// or a split, so re-upload after any step with births, relocations or split events). Loose
/// particles ([`crate::system::loose`]) come last, as members of one identity frame at the
/// origin whose offsets are their absolute states: they change every step, so a renderer
/// uploads that tail of `offsets` each frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Composition {
    /// Per live cluster: `b` then `R` row-major, 21 floats.
    pub frames: Vec<[f32; 21]>,
    /// Per live member, in the order of [`crate::system::Simulation::positions`]: its six offsets.
    pub offsets: Vec<[f32; 6]>,
    /// Per live member: its cluster's index into `frames`.
    pub cluster: Vec<u32>,
}

/// How many clusters ahead the member pass asks for a frame.
const PREFETCH: usize = 4;

/// One cluster as the member pass reads it: its frame (`p = b + R·d`) and its block.
/// 96 bytes, aligned to 32 so that each spans two cache lines (the two the pass prefetches),
/// never three.
#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(32))]
struct Run {
    frame: ([f32; 3], [[f32; 6]; 3]),
    start: u32,
    len: u32,
    /// The block's capacity, `2^class`: slots past `len` may be read (their stale values
    /// give results that the next cluster's overwrite).
    cap: u32,
}

/// Reusable buffers of an extraction, kept by the engine between calls, so that a frame does
/// not allocate its large buffers again.
#[derive(Debug, Default)]
pub(crate) struct ExtractBuffers {
    /// Live clusters as `start << 32 | slot`, sorted: the order every output is written in.
    keys: Vec<u64>,
    /// Radix-sort scratch.
    tmp: Vec<u64>,
    /// Per cluster slot: its frame, for positions or velocities, and its block.
    runs: Vec<Run>,
    /// Time spent extracting since [`SharedBuffers::take_extract_ms`] last read it, ms (what
    /// `auto` mode adds to a step to price a frame).
    extract_ms: f64,
}

/// A cluster engine's [`ExtractBuffers`] behind a lock, so that extraction can take `&self`.
/// Cloning or deserialising gives fresh, empty buffers.
#[derive(Debug, Default)]
pub(crate) struct SharedBuffers(std::sync::Mutex<ExtractBuffers>);

impl Clone for SharedBuffers {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl SharedBuffers {
    fn lock(&self) -> std::sync::MutexGuard<'_, ExtractBuffers> {
        // A panic while extracting leaves only scratch behind: reuse it.
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The time spent extracting since the last call, ms.
    pub(crate) fn take_extract_ms(&self) -> f64 {
        std::mem::take(&mut self.lock().extract_ms)
    }

    /// Adds an extraction's time, ms.
    pub(crate) fn add_extract_ms(&self, ms: f64) {
        self.lock().extract_ms += ms;
    }
}

/// The live clusters in the order of their blocks in the store, as sorted `start << 32 | slot`
/// keys: built in one sequential pass over the slots, then an LSD radix sort on the start
/// (11 bits a pass: two passes up to 4M store slots).
///
/// Every output goes in this order, so the pass over the members streams through the store.
/// Slot order, which the free lists scramble, made extraction latency-bound: each cluster
/// jumped to a random block and read its frame from scattered cluster arrays, ~14 ns a
/// particle on the large fountain under the linear model.
fn store_order(clusters: &Clusters, keys: &mut Vec<u64>, tmp: &mut Vec<u64>) {
    keys.clear();
    keys.extend(
        (0..clusters.slots())
            .filter(|&c| clusters.alive[c])
            .map(|c| u64::from(clusters.start[c]) << 32 | c as u64),
    );
    let max = keys.iter().map(|&k| k >> 32).max().unwrap_or(0);
    const BITS: u32 = 11;
    let mut shift = 32;
    while shift == 32 || (shift < 64 && max >> (shift - 32) != 0) {
        let digit = |k: u64| ((k >> shift) & ((1 << BITS) - 1)) as usize;
        let mut count = [0u32; 1 << BITS];
        for &k in keys.iter() {
            count[digit(k)] += 1;
        }
        let mut sum = 0;
        for n in count.iter_mut() {
            (*n, sum) = (sum, sum + *n);
        }
        tmp.resize(keys.len(), 0);
        for &k in keys.iter() {
            let d = digit(k);
            tmp[count[d] as usize] = k;
            count[d] += 1;
        }
        std::mem::swap(keys, tmp);
        shift += BITS;
    }
}

/// Every cluster slot's frame for positions (`base` 0) or velocities (`base` 3), in one pass
/// over the cluster arrays in slot order (in parallel above [`CLUSTER_PAR_MIN`] slots). Free slots get
/// a meaningless frame, which no run reads.
fn fill_frames(clusters: &Clusters, base: usize, frames: &mut Vec<Run>) {
    let slots = clusters.slots();
    frames.resize(slots, Run::default());
    let fill = |(k, chunk): (usize, &mut [Run])| {
        for (j, run) in chunk.iter_mut().enumerate() {
            let c = k * CHUNK + j;
            (run.start, run.len) = (clusters.start[c], clusters.count[c]);
            run.cap = 1 << clusters.class[c];
            run.frame = frame_rows(clusters, c as u32, base);
        }
    };
    if slots < CLUSTER_PAR_MIN {
        frames.chunks_mut(CHUNK).enumerate().for_each(fill);
    } else {
        frames.par_chunks_mut(CHUNK).enumerate().for_each(fill);
    }
}

/// The live clusters in store order, into `buffers` (`keys`), and hands `f` their slots.
/// Outputs that do not go through [`extract_into`] (ids, masses, composition, `f64` states)
/// use it, so that every output lists the particles in the same order.
pub(crate) fn with_order<R>(
    clusters: &Clusters,
    buffers: &SharedBuffers,
    f: impl FnOnce(&mut dyn Iterator<Item = u32>) -> R,
) -> R {
    let mut guard = buffers.lock();
    let b = &mut *guard;
    store_order(clusters, &mut b.keys, &mut b.tmp);
    f(&mut b.keys.iter().map(|&k| k as u32))
}

/// Absolute positions (`base` 0) or velocities (`base` 3) of every live particle, cluster by
/// cluster in store order ([`store_order`]), from the clusters' frames and the stored offsets.
///
/// Three passes: the order (one pass over the slots and a radix sort), the frames (one pass
/// in slot order, [`fill_frames`]), then the members, one pass through the store: per cluster
/// its frame, read by slot (the one read out of sequence, prefetched [`PREFETCH`] clusters
/// ahead), and `b + R·d` over its block. The frames go in parallel above [`CLUSTER_PAR_MIN`]
/// slots, the members above [`PAR_MIN`] particles. Under the rigid model `R` is `[I | 0]` and the pass reads only the three
/// matching offsets.
pub(crate) fn extract_into(
    store: &ParticleStore,
    clusters: &Clusters,
    base: usize,
    buffers: &SharedBuffers,
    out: &mut [Vec<f32>; 3],
) {
    let n = store.len();
    let mut guard = buffers.lock();
    let ExtractBuffers {
        keys, tmp, runs, ..
    } = &mut *guard;
    store_order(clusters, keys, tmp);
    fill_frames(clusters, base, runs);
    let src = if base == 0 { &store.pos } else { &store.vel };
    // Work items: runs of clusters holding about CHUNK particles, each with its own slice of
    // the output (prefix sums of member counts), so the pass is parallel and each item
    // streams.
    let mut items: Vec<(usize, usize, usize)> = Vec::new();
    let (mut first, mut held) = (0usize, 0usize);
    for (j, &key) in keys.iter().enumerate() {
        held += clusters.count[key as u32 as usize] as usize;
        if held >= CHUNK || j + 1 == keys.len() {
            items.push((first, j + 1, held));
            (first, held) = (j + 1, 0);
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
        work.push((&keys[a..b], [hx, hy, hz]));
    }
    let rigid = clusters.shape == PhiShape::Identity;
    let runs = &runs[..];
    let pass = |(keys, mut o): (&[u64], [&mut [f32]; 3])| {
        vectorised(
            #[inline(always)]
            || {
                let mut k = 0;
                for (j, &key) in keys.iter().enumerate() {
                    // The frames are the one read out of sequence: ask for one a few
                    // clusters ahead, so its latency hides behind the streams.
                    if let Some(&ahead) = keys.get(j + PREFETCH) {
                        prefetch(&runs[ahead as u32 as usize], 2);
                    }
                    let r = &runs[key as u32 as usize];
                    let (s, len) = (r.start as usize, r.len as usize);
                    // Whole vectors: run over the block's spare slots too while the output
                    // has room (the next cluster overwrites what lands past `len`).
                    let wide = len.next_multiple_of(8);
                    let len = if wide <= r.cap as usize && k + wide <= o[0].len() {
                        wide
                    } else {
                        len
                    };
                    let m = s..s + len;
                    let (b, rows) = &r.frame;
                    if rigid {
                        // Rigid: the frame plus the stored offset.
                        for (ax, oa) in o.iter_mut().enumerate() {
                            let fa = b[ax];
                            for (x, &d) in oa[k..k + len].iter_mut().zip(&src[ax][m.clone()]) {
                                *x = fa + d;
                            }
                        }
                    } else {
                        let [o0, o1, o2] = &mut o;
                        let [px, py, pz, vx, vy, vz] = store.offsets(m.clone());
                        apply_rows(
                            &mut o0[k..k + len],
                            &mut o1[k..k + len],
                            &mut o2[k..k + len],
                            px,
                            py,
                            pz,
                            vx,
                            vy,
                            vz,
                            rows,
                            b,
                        );
                    }
                    k += r.len as usize;
                }
            },
        );
    };
    if n < PAR_MIN {
        work.into_iter().for_each(pass);
    } else {
        work.into_par_iter().for_each(pass);
    }
}
