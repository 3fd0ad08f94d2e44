//! Φ of every cluster slot ([`PhiStore`]), in `f32` blocks of [`LANES`] slots (the linear
//! motion model, beyond the paper; see [`crate::motion`]): adding and resetting slots, reading
//! one slot's Φ, and the passes that advance every block (the field forces' Jacobian, the
//! turbulent update with the centres, and the variational kick and drift under self-gravity),
//! sequential or in parallel by blocks.

use super::advance::{advance_block, advance_block_turbulent, kick_block, Near};
use super::lanes::{add, scale, Lanes, LANES};
use super::{Phi, PhiShape};
use crate::dynamics::field::Kernel;
use crate::dynamics::hand_off::HandOff;
use crate::dynamics::{vectorised, CLUSTER_PAR_MIN, PAR_MIN, TURBULENT_PAR_MIN};
use rayon::prelude::*;

/// Φ of [`LANES`] consecutive cluster slots, each entry a lane array: one contiguous block,
/// so the update streams (one memory stream instead of 24 columns) and splits across
/// threads by blocks.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PhiBlock {
    /// Height column of the position–position block, less the identity (field forces).
    pub x: [Lanes; 3],
    /// Height column of the velocity–position block (field forces).
    pub y: [Lanes; 3],
    /// Position–velocity block, row-major.
    pub p: [Lanes; 9],
    /// Velocity–velocity block, row-major.
    pub v: [Lanes; 9],
}

impl PhiBlock {
    const IDENTITY: PhiBlock = PhiBlock {
        x: [[0.0; LANES]; 3],
        y: [[0.0; LANES]; 3],
        p: [[0.0; LANES]; 9],
        v: [
            [1.0; LANES],
            [0.0; LANES],
            [0.0; LANES],
            [0.0; LANES],
            [1.0; LANES],
            [0.0; LANES],
            [0.0; LANES],
            [0.0; LANES],
            [1.0; LANES],
        ],
    };
}

/// The full position–position and velocity–position blocks of [`LANES`] slots under
/// self-gravity ([`PhiShape::Tidal`]) or turbulence ([`PhiShape::DragTurbulent`]), kept apart from [`PhiBlock`] so that the field shapes'
/// blocks stay 24 lane arrays (measured: with all 36 in one block the large fountain's cull
/// phase, which reads Φ of every cluster, was 11 % slower).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TidalBlock {
    /// Position–position block less the identity, row-major.
    pub x: [Lanes; 9],
    /// Velocity–position block, row-major.
    pub y: [Lanes; 9],
}

impl TidalBlock {
    const ZERO: TidalBlock = TidalBlock {
        x: [[0.0; LANES]; 9],
        y: [[0.0; LANES]; 9],
    };
}

/// The turbulent wind at the centres of [`LANES`] slots as last evaluated, with its Jacobian
/// `W = ∂w/∂p` and rate `∂w/∂t` there ([`PhiShape::DragTurbulent`]). The noise is most of a
/// cluster's step, and the wind changes only as a centre moves through the gusts and the
/// gusts drift, so each block evaluates it every few steps
/// ([`crate::dynamics::field::FieldForces::jacobian_every`]) and in between takes the wind
/// from its first-order expansion about the last evaluation, and reuses `W`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WindJacobianBlock {
    /// `W`, row-major (row `i` is `∇w_i`).
    pub w: [Lanes; 9],
    /// The wind at the last evaluation.
    pub wind: [Lanes; 3],
    /// Where the centres were at the last evaluation.
    pub at: [Lanes; 3],
    /// `∂w/∂t` there then.
    pub rate: [Lanes; 3],
    /// The simulated time of the last evaluation, s.
    pub time: f64,
    /// False until the wind is evaluated, and again once any slot of the block is reset (a
    /// new cluster, or a merge's or split's new centre): the next step evaluates it.
    pub fresh: bool,
}

impl WindJacobianBlock {
    const STALE: WindJacobianBlock = WindJacobianBlock {
        w: [[0.0; LANES]; 9],
        wind: [[0.0; LANES]; 3],
        at: [[0.0; LANES]; 3],
        rate: [[0.0; LANES]; 3],
        time: 0.0,
        fresh: false,
    };
}

/// Row `r` (`0..3` a position, `3..6` a velocity) of lane `l`'s Φ in blocks `b` and `t`
/// (the shapes that store none ignore them), `tau` after its rebase: [`PhiStore::get`]'s row,
/// reading only its six entries: the cull's height bounds ([`PhiStore::axis_rows`]) and the
/// error control's turbulent measures, in Φ's pass and after it.
#[inline]
pub(crate) fn block_row(
    shape: PhiShape,
    b: Option<&PhiBlock>,
    t: Option<&TidalBlock>,
    l: usize,
    tau: f64,
    r: usize,
) -> [f64; 6] {
    let mut row = [0.0; 6];
    row[r] = 1.0;
    let (a, pos) = (r % 3, r < 3);
    match shape {
        PhiShape::Identity => {}
        PhiShape::Drift => {
            if pos {
                row[3 + a] = tau;
            }
        }
        PhiShape::Drag | PhiShape::DragShear | PhiShape::DragTurbulent | PhiShape::Tidal => {
            let b = b.expect("a shape that stores Φ has its block");
            let upper = if pos { &b.p } else { &b.v };
            for k in 0..3 {
                row[3 + k] = f64::from(upper[3 * a + k][l]);
            }
            // The position rows add the identity's 1; the velocity rows' left half is the
            // entries themselves.
            let mut left = |k: usize, x: f32| {
                row[k] = if pos {
                    row[k] + f64::from(x)
                } else {
                    f64::from(x)
                }
            };
            match shape {
                PhiShape::DragShear => left(1, if pos { b.x[a][l] } else { b.y[a][l] }),
                PhiShape::Tidal | PhiShape::DragTurbulent => {
                    let t = t.expect("a full Φ has its X and Y block");
                    let m = if pos { &t.x } else { &t.y };
                    for k in 0..3 {
                        left(k, m[3 * a + k][l]);
                    }
                }
                _ => {}
            }
        }
    }
    row
}

/// A measure of some slots taken in [`PhiStore::advance_turbulent`]'s pass, while each
/// block's new Φ and centres are in cache: `measure(start, rows, centres)` for each block that
/// holds slots of `range`, with `start` the block's first slot, `rows` Φ's three position rows
/// lane by lane ([`block_row`]) and `centres` the lanes' centres after the step, returns two
/// numbers a lane; those of the slots in `range` go to `out[c - range.start]`. (The storm's
/// error control reads Φ of a tenth of the slots a step; read again after the step, each one
/// was a cache miss.)
pub(crate) struct BlockProbe<'a> {
    /// The slots measured.
    pub range: std::ops::Range<usize>,
    /// The measure of one block's lanes.
    pub measure: &'a ProbeMeasure<'a>,
    /// One result a slot of `range`.
    pub out: &'a mut [[f64; 2]],
}

/// [`BlockProbe::measure`]: a block's first slot, Φ's position rows and the centres, lane by
/// lane, to two numbers a lane.
pub(crate) type ProbeMeasure<'a> =
    dyn Fn(usize, &[[[f64; LANES]; 6]; 3], &[[f64; LANES]; 3]) -> [[f64; LANES]; 2] + Sync + 'a;

/// A block's share of a [`BlockProbe`]: its first slot in the range and its results.
type Probed<'a> = Option<(usize, &'a mut [[f64; 2]])>;

/// One work item of [`PhiStore::advance_turbulent`]: a block's Φ, full `X` and `Y`, wind
/// Jacobian, and its slots' centre and velocity lanes.
type Item<'a> = (
    (
        (&'a mut PhiBlock, &'a mut TidalBlock),
        &'a mut WindJacobianBlock,
    ),
    [&'a mut [f64]; 6],
);

/// Φ of every cluster slot, in `f32` blocks of [`LANES`] slots (see the module docs); empty
/// unless the shape stores Φ.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct PhiStore {
    /// Slot `c` is lane `c % LANES` of block `c / LANES`.
    pub blocks: Vec<PhiBlock>,
    /// Under [`PhiShape::Tidal`] and [`PhiShape::DragTurbulent`], the same slots' full `X` and
    /// `Y` (empty otherwise).
    pub tidal: Vec<TidalBlock>,
    /// Under [`PhiShape::DragTurbulent`], the wind's Jacobian at the same slots' centres
    /// (empty otherwise).
    pub wind_jacobian: Vec<WindJacobianBlock>,
    /// Whether [`PhiStore::advance`] runs on the pool, measured.
    #[serde(skip)]
    hand_off: HandOff,
}

/// How many blocks ahead Φ's passes ask for a block's rows ([`BlockRows`]). In-process A/B
/// (two engines of the large storm at linear k = 64 stepped alternately, the order
/// alternated, 600 steps; 2-core AMD EPYC), mean step in ms: 2 blocks ahead 1.390 / 1.281 ->
/// 1.309 / 1.212, 3 ahead 1.444 / 1.425 -> 1.380 / 1.341, 4 ahead 1.182 / 1.135 / 1.297 /
/// 1.447 -> 1.135 / 1.079 / 1.220 / 1.317, 8 ahead 1.294 / 1.186 -> 1.246 / 1.140; at k = 32,
/// 4 ahead, 1.941 / 2.290 -> 1.760 / 1.983. The large fountain's still-air pass (Φ's whole
/// block and the centres), 900 steps: linear k = 16 1.709 / 1.814 -> 1.553 / 1.655 ms, k = 64
/// 0.638 / 0.534 -> 0.625 / 0.526 ms.
const BLOCKS_AHEAD: usize = 4;

/// Where the rows of Φ's passes lie, by address, so that a pass can ask for a block's rows a
/// few blocks before it steps them (it holds only the current block's borrows). A turbulent
/// block's update reads and writes ~1.5 KB in nine places (six centre and velocity lanes, Φ's
/// position and velocity columns, the full `X` and `Y`, the wind's Jacobian), each a stream of
/// its own that the hardware's prefetchers did not keep ahead of: with timers (rdtsc, kept out
/// of git) the first loads of a block, its centres' lanes, took ~275 of its ~1,100 cycles.
struct BlockRows {
    centres: [usize; 6],
    blocks: usize,
    tidal: usize,
    jacobian: usize,
    len: usize,
    turbulent: bool,
}

impl BlockRows {
    fn of(store: &PhiStore, centres: [&[f64]; 6], turbulent: bool) -> Self {
        Self {
            centres: centres.map(|c| c.as_ptr().addr()),
            blocks: store.blocks.as_ptr().addr(),
            tidal: store.tidal.as_ptr().addr(),
            jacobian: store.wind_jacobian.as_ptr().addr(),
            len: store.blocks.len(),
            turbulent,
        }
    }

    /// Asks for block `k`'s rows (none past the last block): under turbulence Φ's position and
    /// velocity columns, the full `X` and `Y` and the wind's Jacobian (Φ's height columns `x`
    /// and `y` are not read there), else Φ's whole block.
    #[inline(always)]
    fn prefetch(&self, k: usize) {
        use crate::dynamics::prefetch_at;
        use std::mem::{offset_of, size_of};
        if k >= self.len {
            return;
        }
        for c in self.centres {
            prefetch_at(c + k * LANES * size_of::<f64>(), 1);
        }
        let block = self.blocks + k * size_of::<PhiBlock>();
        if !self.turbulent {
            prefetch_at(block, size_of::<PhiBlock>().div_ceil(64));
            return;
        }
        let lanes = size_of::<[Lanes; 9]>().div_ceil(64);
        prefetch_at(block + offset_of!(PhiBlock, p), lanes);
        prefetch_at(block + offset_of!(PhiBlock, v), lanes);
        let tidal = size_of::<TidalBlock>();
        prefetch_at(self.tidal + k * tidal, tidal.div_ceil(64));
        let jacobian = size_of::<WindJacobianBlock>();
        prefetch_at(self.jacobian + k * jacobian, jacobian.div_ceil(64));
    }
}

impl PhiStore {
    /// Adds a slot (slot number `slot`) holding the identity.
    pub(crate) fn push(&mut self, shape: PhiShape, slot: usize) {
        if shape.stored() && slot.is_multiple_of(LANES) {
            self.blocks.push(PhiBlock::IDENTITY);
            if shape.full() {
                self.tidal.push(TidalBlock::ZERO);
            }
            if shape == PhiShape::DragTurbulent {
                self.wind_jacobian.push(WindJacobianBlock::STALE);
            }
        }
    }

    /// Resets slot `c` to the identity.
    #[inline]
    pub(crate) fn reset(&mut self, shape: PhiShape, c: usize) {
        if !shape.stored() {
            return;
        }
        let (b, l) = (&mut self.blocks[c / LANES], c % LANES);
        for k in 0..9 {
            b.p[k][l] = 0.0;
            b.v[k][l] = if k % 4 == 0 { 1.0 } else { 0.0 };
        }
        for a in 0..3 {
            b.x[a][l] = 0.0;
            b.y[a][l] = 0.0;
        }
        if shape.full() {
            let t = &mut self.tidal[c / LANES];
            for k in 0..9 {
                t.x[k][l] = 0.0;
                t.y[k][l] = 0.0;
            }
        }
        if let Some(j) = self.wind_jacobian.get_mut(c / LANES) {
            j.fresh = false;
        }
    }

    /// Marks every block's stored wind stale, so that each evaluates it anew at its next
    /// step: the wind it holds, and its expansion, were of the forces before a change.
    pub(crate) fn wind_stale(&mut self) {
        for j in &mut self.wind_jacobian {
            j.fresh = false;
        }
    }

    /// Φ of slot `c`, `tau` after its rebase.
    #[inline]
    pub fn get(&self, shape: PhiShape, c: usize, tau: f64) -> Phi {
        match shape {
            PhiShape::Identity => Phi::IDENTITY,
            PhiShape::Drift => Phi::drift(tau),
            PhiShape::Drag | PhiShape::DragShear | PhiShape::DragTurbulent | PhiShape::Tidal => {
                let (b, l) = (&self.blocks[c / LANES], c % LANES);
                let m = |e: &[Lanes; 9]| -> [[f64; 3]; 3] {
                    std::array::from_fn(|r| std::array::from_fn(|k| f64::from(e[3 * r + k][l])))
                };
                let mut phi = Phi {
                    p: m(&b.p),
                    v: m(&b.v),
                    ..Phi::IDENTITY
                };
                match shape {
                    // Only the height column is ever non-zero: read those three entries.
                    PhiShape::DragShear => {
                        for r in 0..3 {
                            phi.x[r][1] = f64::from(b.x[r][l]);
                            phi.y[r][1] = f64::from(b.y[r][l]);
                        }
                    }
                    PhiShape::Tidal | PhiShape::DragTurbulent => {
                        let t = &self.tidal[c / LANES];
                        phi.x = m(&t.x);
                        phi.y = m(&t.y);
                        phi.full = true;
                    }
                    _ => {}
                }
                phi
            }
        }
    }

    /// Rows `r` and `3 + r` of slot `c`'s Φ, `tau` after its rebase: how position `r` and
    /// velocity `r` of a member depend on its deviation at the rebase. The rows of
    /// [`PhiStore::get`], reading only their 12 entries (the cull's floor test reads the height
    /// rows of many clusters).
    #[inline]
    pub fn axis_rows(&self, shape: PhiShape, c: usize, tau: f64, r: usize) -> ([f64; 6], [f64; 6]) {
        (self.row(shape, c, tau, r), self.row(shape, c, tau, 3 + r))
    }

    /// Row `r` (`0..3` a position, `3..6` a velocity) of slot `c`'s Φ, `tau` after its
    /// rebase: [`PhiStore::get`]'s row, reading only its six entries.
    #[inline]
    pub fn row(&self, shape: PhiShape, c: usize, tau: f64, r: usize) -> [f64; 6] {
        let k = c / LANES;
        block_row(
            shape,
            self.blocks.get(k),
            self.tidal.get(k),
            c % LANES,
            tau,
            r,
        )
    }

    /// Asks for the lines [`PhiStore::axis_rows`] reads of slot `c` (rows `r` and `3 + r`):
    /// the first and last of each run of three lane arrays it reads, not the whole block (the
    /// cull's floor test reads the height rows of thousands of scattered clusters a step).
    #[inline(always)]
    pub(crate) fn prefetch_axis_rows(&self, shape: PhiShape, c: usize, r: usize) {
        use crate::dynamics::prefetch;
        let three = |x: &[Lanes]| {
            prefetch(&x[0], 1);
            prefetch(&x[2], 1);
        };
        let Some(b) = self.blocks.get(c / LANES) else {
            return;
        };
        three(&b.p[3 * r..3 * r + 3]);
        three(&b.v[3 * r..3 * r + 3]);
        match shape {
            PhiShape::DragShear => {
                prefetch(&b.x[r], 1);
                prefetch(&b.y[r], 1);
            }
            PhiShape::Tidal | PhiShape::DragTurbulent => {
                if let Some(t) = self.tidal.get(c / LANES) {
                    three(&t.x[3 * r..3 * r + 3]);
                    three(&t.y[3 * r..3 * r + 3]);
                }
            }
            _ => {}
        }
    }

    /// Advances every slot's Φ by the Jacobian of one integrator step at its centre's state
    /// *before* the step (`centre`, `velocity`). Blocks are independent: on the pool above
    /// [`CLUSTER_PAR_MIN`] slots where that measures cheaper ([`HandOff`]), each block's update a
    /// handful of whole-lane vector operations.
    pub(crate) fn advance(
        &mut self,
        shape: PhiShape,
        kernel: &Kernel<f32>,
        centre: &[Vec<f64>; 3],
        velocity: &[Vec<f64>; 3],
        dt: f64,
    ) {
        let dt = dt as f32;
        let n = centre[0].len();
        let [cx, cy, cz] = centre.each_ref().map(|c| &c[..]);
        let [vx, vy, vz] = velocity.each_ref().map(|c| &c[..]);
        let ahead = BlockRows::of(self, [cx, cy, cz, vx, vy, vz], false);
        let run = |(k, b): (usize, &mut PhiBlock)| {
            ahead.prefetch(k + BLOCKS_AHEAD);
            let start = k * LANES;
            let m = LANES.min(n - start);
            match shape {
                PhiShape::Drag => vectorised(
                    #[inline(always)]
                    || advance_block::<false>(b, kernel, centre, velocity, start, m, dt),
                ),
                PhiShape::DragShear => vectorised(
                    #[inline(always)]
                    || advance_block::<true>(b, kernel, centre, velocity, start, m, dt),
                ),
                PhiShape::Identity
                | PhiShape::Drift
                | PhiShape::DragTurbulent
                | PhiShape::Tidal => {}
            }
        };
        if !matches!(shape, PhiShape::Drag | PhiShape::DragShear) {
            return;
        }
        let blocks = &mut self.blocks;
        self.hand_off.run(n, CLUSTER_PAR_MIN, |parallel| {
            if parallel {
                blocks.par_iter_mut().enumerate().for_each(run);
            } else {
                blocks.iter_mut().enumerate().for_each(run);
            }
        });
    }
    /// Under turbulence ([`PhiShape::DragTurbulent`]): advances every slot's Φ as
    /// [`PhiStore::advance`] does and then the centres themselves, with the wind that Φ's
    /// update evaluated at each centre (the noise is most of a cluster-step's cost: evaluated
    /// once, not again by the centres' kernel). The wind is evaluated at the centre rounded to
    /// `f32`, as the particles' kernel evaluates it; the centre's step is in `f64`. Blocks are
    /// independent: on the pool above [`TURBULENT_PAR_MIN`] slots where that measures cheaper.
    ///
    /// Block `k` evaluates the wind and its Jacobian anew when `(k + step) % every == 0` or
    /// it is not fresh ([`WindJacobianBlock`]): a block's refreshes are `every` steps apart,
    /// and a step refreshes a `1/every` of the blocks. In between, the wind at a centre is the
    /// last one's first-order expansion, `w + W·(x − x₀) + ∂w/∂t·(t − t₀)`, while every centre
    /// of the block is within `reach` of where it was then, else the wind is evaluated (and
    /// `W` still reused). `time` is the simulated time of the step.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn advance_turbulent(
        &mut self,
        kernel: &Kernel<f32>,
        centre_kernel: &Kernel<f64>,
        centre: &mut [Vec<f64>; 3],
        velocity: &mut [Vec<f64>; 3],
        dt: f64,
        (step, time): (u64, f64),
        (every, reach): (u32, f32),
        probe: Option<BlockProbe<'_>>,
    ) {
        let Some(tk) = kernel.turbulence.as_ref() else {
            return;
        };
        let near = Near {
            time,
            reach2: reach * reach,
            drift: tk.mean(),
        };
        let n = centre[0].len();
        let [cx, cy, cz] = centre;
        let [vx, vy, vz] = velocity;
        let every = u64::from(every.max(1));
        let measure = probe.as_ref().map(|p| p.measure);
        let ahead = BlockRows::of(self, [&*cx, &*cy, &*cz, &*vx, &*vy, &*vz], true);
        let run = |(k, ((((b, t), j), mut s), out)): (usize, (Item<'_>, Probed<'_>))| {
            ahead.prefetch(k + BLOCKS_AHEAD);
            let refresh = !j.fresh || (k as u64 + step).is_multiple_of(every);
            vectorised(
                #[inline(always)]
                || {
                    advance_block_turbulent(
                        b,
                        t,
                        j,
                        refresh,
                        near,
                        kernel,
                        centre_kernel,
                        tk,
                        s.each_mut().map(|x| &mut **x),
                        dt,
                    )
                },
            );
            // The probe's slots of this block, while its Φ and centres are in cache.
            if let (Some((first, out)), Some(measure)) = (out, measure) {
                let mut rows = [[[0.0; LANES]; 6]; 3];
                let mut centres = [[0.0; LANES]; 3];
                for (l, _) in s[0].iter().enumerate() {
                    for (a, row) in rows.iter_mut().enumerate() {
                        let r = block_row(PhiShape::DragTurbulent, Some(b), Some(t), l, 0.0, a);
                        for j in 0..6 {
                            row[j][l] = r[j];
                        }
                        centres[a][l] = s[a][l];
                    }
                }
                let [x, y] = measure(k * LANES, &rows, &centres);
                for (j, o) in out.iter_mut().enumerate() {
                    let l = (first + j) % LANES;
                    *o = [x[l], y[l]];
                }
            }
        };
        // Each block's share of the probe's range and output.
        let mut probed: Vec<Probed<'_>> = Vec::with_capacity(self.blocks.len());
        if let Some(BlockProbe { range, out, .. }) = probe {
            let mut rest = out;
            for k in 0..self.blocks.len() {
                let (lo, hi) = (
                    (k * LANES).max(range.start),
                    ((k + 1) * LANES).min(range.end),
                );
                probed.push((lo < hi).then(|| {
                    let (head, tail) = std::mem::take(&mut rest).split_at_mut(hi - lo);
                    rest = tail;
                    (lo, head)
                }));
            }
        }
        probed.resize_with(self.blocks.len(), || None);
        // One work item per Φ block: its Φ, full `X` and `Y`, wind Jacobian, its eight slots'
        // centre and velocity lanes and its share of the probe, zipped as they are used (a
        // `Vec` of the items, ~150 bytes a block, had cost ~3 % of the storm's samples in
        // `from_iter`).
        let (blocks, tidal, jacobian) =
            (&mut self.blocks, &mut self.tidal, &mut self.wind_jacobian);
        let lanes = |(((((x, y), z), u), v), w)| -> [&mut [f64]; 6] { [x, y, z, u, v, w] };
        // Pool or calling thread, as measured (the noise is compute, the blocks memory: which
        // wins depends on the machine and the cluster count). In-process A/B against always
        // on the pool, storm large linear: dynamics 1.72 / 2.18 -> 1.58 / 1.64 ms at k = 64,
        // 5.49 -> 5.68 ms at k = 16.
        self.hand_off.run(n, TURBULENT_PAR_MIN, |parallel| {
            if parallel {
                let slots = (cx.par_chunks_mut(LANES).zip(cy.par_chunks_mut(LANES)))
                    .zip(cz.par_chunks_mut(LANES))
                    .zip(vx.par_chunks_mut(LANES))
                    .zip(vy.par_chunks_mut(LANES))
                    .zip(vz.par_chunks_mut(LANES))
                    .map(lanes);
                (blocks.par_iter_mut().zip(tidal.par_iter_mut()))
                    .zip(jacobian.par_iter_mut())
                    .zip(slots)
                    .zip(probed.into_par_iter())
                    .enumerate()
                    .for_each(run);
            } else {
                let slots = (cx.chunks_mut(LANES).zip(cy.chunks_mut(LANES)))
                    .zip(cz.chunks_mut(LANES))
                    .zip(vx.chunks_mut(LANES))
                    .zip(vy.chunks_mut(LANES))
                    .zip(vz.chunks_mut(LANES))
                    .map(lanes);
                (blocks.iter_mut().zip(tidal.iter_mut()))
                    .zip(jacobian.iter_mut())
                    .zip(slots)
                    .zip(probed)
                    .enumerate()
                    .for_each(run);
            }
        });
    }

    /// The variational half-kick of [`PhiShape::Tidal`]: with each slot's tidal tensor `T`
    /// (components xx, yy, zz, xy, xz, yz per slot, [`crate::dynamics::gravity::tidal`]),
    /// `Y += h·T·(I + X)` and `V += h·T·P`, the derivative of `v += h·a(x)`.
    pub(crate) fn kick(&mut self, tidal: &[Vec<f64>; 6], h: f64) {
        let n = tidal[0].len();
        let h = h as f32;
        let run = |(k, (b, t)): (usize, (&mut PhiBlock, &mut TidalBlock))| {
            let start = k * LANES;
            let m = LANES.min(n.saturating_sub(start));
            vectorised(
                #[inline(always)]
                || kick_block(b, t, tidal, start, m, h),
            )
        };
        if n < PAR_MIN {
            self.blocks
                .iter_mut()
                .zip(self.tidal.iter_mut())
                .enumerate()
                .for_each(run);
        } else {
            self.blocks
                .par_iter_mut()
                .zip(self.tidal.par_iter_mut())
                .enumerate()
                .for_each(run);
        }
    }

    /// The variational drift of [`PhiShape::Tidal`]: `X += dt·Y`, `P += dt·V`, the derivative
    /// of `x += dt·v`.
    pub(crate) fn drift(&mut self, dt: f64) {
        let dt = dt as f32;
        let run = |(b, t): (&mut PhiBlock, &mut TidalBlock)| {
            vectorised(
                #[inline(always)]
                || {
                    for k in 0..9 {
                        t.x[k] = add(t.x[k], scale(dt, t.y[k]));
                        b.p[k] = add(b.p[k], scale(dt, b.v[k]));
                    }
                },
            )
        };
        if self.blocks.len() * LANES < PAR_MIN {
            self.blocks
                .iter_mut()
                .zip(self.tidal.iter_mut())
                .for_each(run);
        } else {
            self.blocks
                .par_iter_mut()
                .zip(self.tidal.par_iter_mut())
                .for_each(run);
        }
    }
}
