//! The perturber search of the near field: a uniform grid over the heavy bodies, built each
//! step, queried by sphere.

/// Most grid cells along an axis of the perturber search.
const GRID_MAX: usize = 64;

/// A uniform grid over points: cell `k` holds `items[start[k]..start[k + 1]]`. Points outside
/// the box fall in its border cells, so a query is right anywhere.
pub(super) struct Grid {
    origin: [f64; 3],
    cell: [f64; 3],
    dims: [usize; 3],
    start: Vec<u32>,
    items: Vec<u32>,
    /// The points' positions less the origin, in `items` order, `f32`: a query's distance
    /// tests stream through them (the selection's edge moves by ~1e-7 of the box's extent).
    sorted: [Vec<f32>; 3],
    /// The points' weights (masses), in `items` order, `f32`: the query's weight test.
    weight: Vec<f32>,
    /// The points' tags (the sources' cluster slots), in `items` order: a query leaves out
    /// the points tagged as its own.
    tag: Vec<u32>,
}

/// What a query found, one entry a point, in the grid's order: the point's grid index (see
/// [`Grid::point`]), its position relative to the query's centre and its weight, all `f32`,
/// and room for a reaction per point. The columns are longer than `len`: a query leaves
/// [`FOUND_PAD`] massless points far away after the last, so that kernels read whole lanes.
#[derive(Default)]
pub(super) struct Found {
    pub index: Vec<u32>,
    pub d: [Vec<f32>; 3],
    pub weight: Vec<f32>,
    pub react: [Vec<f32>; 3],
    pub len: usize,
}

/// Entries past a query's last found point: massless, far away (a whole SIMD lane vector).
pub(super) const FOUND_PAD: usize = 8;

impl Found {
    /// Empties it.
    pub(super) fn reset(&mut self) {
        self.len = 0;
    }

    /// Room for `extra` more points after the last and the padding: the columns grow by
    /// doubling, so a query's output costs no fill of the whole grid's size (at 100,000 stars
    /// that fill was ~27 MB a step).
    pub(super) fn room(&mut self, extra: usize) {
        let need = self.len + extra + 2 * FOUND_PAD;
        if self.index.len() < need {
            let cap = need.max(2 * self.index.len());
            self.index.resize(cap, 0);
            self.weight.resize(cap, 0.0);
            self.d.iter_mut().for_each(|d| d.resize(cap, 0.0));
            self.react.iter_mut().for_each(|d| d.resize(cap, 0.0));
        }
    }

    /// Writes the padding after the last point.
    pub(super) fn pad(&mut self) {
        self.room(0);
        for k in self.len..self.len + FOUND_PAD {
            self.index[k] = 0;
            self.weight[k] = 0.0;
            for a in 0..3 {
                self.d[a][k] = 1e6;
            }
        }
    }
}

/// For each 8-bit mask, the lanes whose bit is set, packed to the front: the permutation
/// that compacts the kept lanes of a SIMD vector (AVX2 has no compress instruction).
#[cfg(target_arch = "x86_64")]
static COMPACT: [[u32; 8]; 256] = {
    let mut t = [[0u32; 8]; 256];
    let mut m = 0;
    while m < 256 {
        let (mut n, mut lane) = (0, 0);
        while lane < 8 {
            if m & (1 << lane) != 0 {
                t[m][n] = lane as u32;
                n += 1;
            }
            lane += 1;
        }
        m += 1;
    }
    t
};

impl Grid {
    /// A grid of cells about `cell` wide over the points `pos` with weights `weight`.
    pub(super) fn new(pos: [&[f64]; 3], weight: &[f64], tag: &[u32], cell: f64) -> Self {
        let n = pos[0].len();
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for a in 0..3 {
            for &x in pos[a] {
                lo[a] = lo[a].min(x);
                hi[a] = hi[a].max(x);
            }
        }
        let mut dims = [1usize; 3];
        let mut size = [1.0f64; 3];
        for a in 0..3 {
            let extent = (hi[a] - lo[a]).max(0.0);
            dims[a] = ((extent / cell).ceil() as usize).clamp(1, GRID_MAX);
            size[a] = (extent / dims[a] as f64).max(cell.max(f64::MIN_POSITIVE));
        }
        let mut g = Grid {
            origin: lo,
            cell: size,
            dims,
            start: vec![0; dims[0] * dims[1] * dims[2] + 1],
            items: vec![0; n],
            sorted: [Vec::new(), Vec::new(), Vec::new()],
            weight: Vec::new(),
            tag: Vec::new(),
        };
        let keys: Vec<usize> = (0..n)
            .map(|i| g.key([pos[0][i], pos[1][i], pos[2][i]]))
            .collect();
        for &k in &keys {
            g.start[k + 1] += 1;
        }
        for k in 1..g.start.len() {
            g.start[k] += g.start[k - 1];
        }
        let mut fill = g.start.clone();
        for (i, &k) in keys.iter().enumerate() {
            g.items[fill[k] as usize] = i as u32;
            fill[k] += 1;
        }
        for a in 0..3 {
            g.sorted[a] = g
                .items
                .iter()
                .map(|&i| (pos[a][i as usize] - lo[a]) as f32)
                .collect();
        }
        g.weight = g.items.iter().map(|&i| weight[i as usize] as f32).collect();
        g.tag = g.items.iter().map(|&i| tag[i as usize]).collect();
        // A lane vector of padding, so that a scan reads whole lanes past the last point
        // (masked out by index).
        for a in 0..3 {
            g.sorted[a].extend([0.0; FOUND_PAD]);
        }
        g.weight.extend([0.0; FOUND_PAD]);
        g.tag.extend([u32::MAX; FOUND_PAD]);
        g
    }

    /// Points in the grid's order: the point (its index in the arrays `new` was given) at grid
    /// index `k`.
    pub(super) fn point(&self, k: u32) -> u32 {
        self.items[k as usize]
    }

    /// Points the grid holds.
    pub(super) fn len(&self) -> usize {
        self.items.len()
    }

    fn index(&self, a: usize, x: f64) -> usize {
        let i = ((x - self.origin[a]) / self.cell[a]).floor();
        if i.is_nan() || i < 0.0 {
            0
        } else {
            (i as usize).min(self.dims[a] - 1)
        }
    }

    fn key(&self, p: [f64; 3]) -> usize {
        let [i, j, k] = [0, 1, 2].map(|a| self.index(a, p[a]));
        (k * self.dims[1] + j) * self.dims[0] + i
    }

    /// Writes to `near` and `far` every point within `r` of `c` (`r²` strictly, in `f32`)
    /// whose weight `m` is at least `w·d⁴`, `d` its distance (`w` = 0: every point within
    /// `r`; the near field's tolerance on `m·R²/D⁴`), and whose tag is not `own`: to `near`
    /// those with `d² < split2`, to `far` the others. Each row of cells along x is one
    /// contiguous run of the sorted positions and weights, clipped to the sphere's chord
    /// through the row, and tested and compacted without a branch.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn query(
        &self,
        c: [f64; 3],
        r: f64,
        w: f32,
        own: u32,
        split2: f32,
        near: &mut Found,
        far: &mut Found,
    ) {
        near.reset();
        far.reset();
        let lo = [0, 1, 2].map(|a| self.index(a, c[a] - r));
        let hi = [0, 1, 2].map(|a| self.index(a, c[a] + r));
        let test = Test {
            q: [0, 1, 2].map(|a| (c[a] - self.origin[a]) as f32),
            r2: (r * r) as f32,
            w,
            own,
            split2,
        };
        // The distance along axis `a` from the centre to the slab of cells `j` (the border
        // cells reach to infinity: points outside the box fall in them).
        let gap = |a: usize, j: usize| {
            let x = c[a] - self.origin[a];
            let below = if j == 0 {
                f64::NEG_INFINITY
            } else {
                j as f64 * self.cell[a]
            };
            let above = if j + 1 == self.dims[a] {
                f64::INFINITY
            } else {
                (j + 1) as f64 * self.cell[a]
            };
            (below - x).max(x - above).max(0.0)
        };
        for k in lo[2]..=hi[2] {
            let gz = gap(2, k);
            for j in lo[1]..=hi[1] {
                let rest = r * r - gz * gz - gap(1, j).powi(2);
                if rest < 0.0 {
                    continue;
                }
                let half = rest.sqrt();
                let (x0, x1) = (self.index(0, c[0] - half), self.index(0, c[0] + half));
                let row = (k * self.dims[1] + j) * self.dims[0];
                let (a, b) = (
                    self.start[row + x0] as usize,
                    self.start[row + x1 + 1] as usize,
                );
                self.scan(a, b, &test, [&mut *near, &mut *far]);
            }
        }
        near.pad();
        far.pad();
    }

    /// The points at grid indices `a..b` that pass `test`, appended to `out[0]` (near) or
    /// `out[1]` (far): the AVX2 build where the CPU has it, else [`Grid::scan_scalar`].
    fn scan(&self, a: usize, b: usize, test: &Test, mut out: [&mut Found; 2]) {
        for o in &mut out {
            o.room(b - a);
        }
        #[cfg(target_arch = "x86_64")]
        if crate::dynamics::gravity::kernel::has_avx2() {
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            return unsafe { self.scan_avx2(a, b, test, out) };
        }
        self.scan_scalar(a, b, test, out);
    }

    /// The scalar reference of [`Grid::scan`]: each point's entries written to both outputs,
    /// then the count of the one it belongs to moved past them if it is kept.
    fn scan_scalar(&self, a: usize, b: usize, test: &Test, mut out: [&mut Found; 2]) {
        let [xs, ys, zs] = &self.sorted;
        let (ms, tags) = (&self.weight, &self.tag);
        let q = test.q;
        for i in a..b {
            let (dx, dy, dz) = (xs[i] - q[0], ys[i] - q[1], zs[i] - q[2]);
            let d2 = dx * dx + dy * dy + dz * dz;
            let keep = (d2 < test.r2) & (ms[i] >= test.w * d2 * d2) & (tags[i] != test.own);
            let near = d2 < test.split2;
            for (o, side) in out.iter_mut().zip([near, !near]) {
                let n = o.len;
                o.index[n] = i as u32;
                (o.d[0][n], o.d[1][n], o.d[2][n]) = (dx, dy, dz);
                o.weight[n] = ms[i];
                o.len += usize::from(keep & side);
            }
        }
    }

    /// [`Grid::scan_scalar`] in AVX2 intrinsics: eight points a lane vector, each output's
    /// kept lanes packed to the front by a permutation from [`COMPACT`] and stored whole (the
    /// columns have room: [`Found::room`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn scan_avx2(&self, a: usize, b: usize, test: &Test, out: [&mut Found; 2]) {
        use std::arch::x86_64::*;
        let [xs, ys, zs] = &self.sorted;
        let (ms, tags) = (&self.weight, &self.tag);
        // Every column is padded by a lane vector past the last point, and each output has
        // room for every point and a lane vector more.
        assert!(b <= self.len());
        for o in &out {
            assert!(o.index.len() >= o.len + (b - a) + FOUND_PAD);
        }
        let (qx, qy, qz) = (
            _mm256_set1_ps(test.q[0]),
            _mm256_set1_ps(test.q[1]),
            _mm256_set1_ps(test.q[2]),
        );
        let (rr, ww, split) = (
            _mm256_set1_ps(test.r2),
            _mm256_set1_ps(test.w),
            _mm256_set1_ps(test.split2),
        );
        let own = _mm256_set1_epi32(test.own as i32);
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let end = _mm256_set1_epi32(b as i32);
        let [near, far] = out;
        let mut i = a;
        while i < b {
            // SAFETY: i < b <= len, and the columns hold len + 8 entries; each output has
            // room for a whole lane vector past its count (asserted above: the count grows by
            // at most the points scanned).
            unsafe {
                let dx = _mm256_sub_ps(_mm256_loadu_ps(xs.as_ptr().add(i)), qx);
                let dy = _mm256_sub_ps(_mm256_loadu_ps(ys.as_ptr().add(i)), qy);
                let dz = _mm256_sub_ps(_mm256_loadu_ps(zs.as_ptr().add(i)), qz);
                let m = _mm256_loadu_ps(ms.as_ptr().add(i));
                let tag = _mm256_loadu_si256(tags.as_ptr().add(i) as *const __m256i);
                let d2 = _mm256_fmadd_ps(dz, dz, _mm256_fmadd_ps(dy, dy, _mm256_mul_ps(dx, dx)));
                let idx = _mm256_add_epi32(_mm256_set1_epi32(i as i32), lanes);
                let inside = _mm256_cmp_ps::<_CMP_LT_OQ>(d2, rr);
                let heavy =
                    _mm256_cmp_ps::<_CMP_GE_OQ>(m, _mm256_mul_ps(ww, _mm256_mul_ps(d2, d2)));
                let other = _mm256_castsi256_ps(_mm256_xor_si256(
                    _mm256_cmpeq_epi32(tag, own),
                    _mm256_set1_epi32(-1),
                ));
                let valid = _mm256_castsi256_ps(_mm256_cmpgt_epi32(end, idx));
                let keep = _mm256_and_ps(_mm256_and_ps(inside, heavy), _mm256_and_ps(other, valid));
                let close = _mm256_cmp_ps::<_CMP_LT_OQ>(d2, split);
                let masks = [
                    _mm256_movemask_ps(_mm256_and_ps(keep, close)) as usize,
                    _mm256_movemask_ps(_mm256_andnot_ps(close, keep)) as usize,
                ];
                for (o, mask) in [&mut *near, &mut *far].into_iter().zip(masks) {
                    if mask == 0 {
                        continue;
                    }
                    let perm = _mm256_loadu_si256(COMPACT[mask].as_ptr() as *const __m256i);
                    let n = o.len;
                    let put = |col: &mut Vec<f32>, v: __m256| {
                        _mm256_storeu_ps(col.as_mut_ptr().add(n), _mm256_permutevar8x32_ps(v, perm))
                    };
                    put(&mut o.d[0], dx);
                    put(&mut o.d[1], dy);
                    put(&mut o.d[2], dz);
                    put(&mut o.weight, m);
                    _mm256_storeu_si256(
                        o.index.as_mut_ptr().add(n) as *mut __m256i,
                        _mm256_permutevar8x32_epi32(idx, perm),
                    );
                    o.len = n + mask.count_ones() as usize;
                }
            }
            i += FOUND_PAD;
        }
    }
}

/// A query's tests: the centre less the grid's origin, the squared radius, the weight floor's
/// factor, the tag left out, and the squared distance below which a point is near.
struct Test {
    q: [f32; 3],
    r2: f32,
    w: f32,
    own: u32,
    split2: f32,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` points on a lattice-like pattern over `[−40, 56]·spread` per axis, and
    /// masses 1–5.
    fn points(n: usize, spread: f64) -> ([Vec<f64>; 3], Vec<f64>) {
        let pos = [0, 1, 2].map(|a| {
            (0..n)
                .map(|i| ((i * (7 + 3 * a) + a * 11) % 97) as f64 * spread - 40.0 * spread)
                .collect()
        });
        (pos, (0..n).map(|i| 1.0 + (i % 5) as f64).collect())
    }

    #[test]
    fn the_grid_finds_the_points_within_the_radius() {
        let n = 500;
        let (pos, mass) = points(n, 0.1);
        let p = [&pos[0][..], &pos[1][..], &pos[2][..]];
        // Point 3 is tagged as the queries' own: never found.
        let tag: Vec<u32> = (0..n as u32).map(|i| if i == 3 { 7 } else { 0 }).collect();
        let grid = Grid::new(p, &mass, &tag, 0.7);
        let found = |c: [f64; 3], r: f64, w: f32| {
            // Split at half the radius: the near ones within it, the far ones beyond.
            let split2 = (0.25 * r * r) as f32;
            let (mut near, mut far) = (Found::default(), Found::default());
            grid.query(c, r, w, 7, split2, &mut near, &mut far);
            let mut all = Vec::new();
            for (out, is_near) in [(&near, true), (&far, false)] {
                for (k, &g) in out.index[..out.len].iter().enumerate() {
                    let i = grid.point(g) as usize;
                    let mut d2 = 0.0;
                    for a in 0..3 {
                        let d = p[a][i] - c[a];
                        assert!((f64::from(out.d[a][k]) - d).abs() < 1e-4);
                        d2 += d * d;
                    }
                    assert_eq!(out.weight[k], mass[i] as f32);
                    let margin = (d2 - f64::from(split2)).abs();
                    assert!(margin < 1e-4 || (d2 < f64::from(split2)) == is_near);
                    all.push(grid.point(g));
                }
            }
            all
        };
        for (c, r) in [
            ([0.0, 0.0, 0.0], 1.0),
            ([3.9, -4.0, 0.5], 2.5),
            ([50.0, 0.0, 0.0], 3.0),
        ] {
            let mut got = found(c, r, 0.0);
            got.sort_unstable();
            assert!(!got.contains(&3));
            let within = |i: u32, f: f64| {
                (0..3)
                    .map(|a| (p[a][i as usize] - c[a]).powi(2))
                    .sum::<f64>()
                    < (f * r).powi(2)
            };
            // Everything inside is found, nothing outside (up to f32 rounding at the edge).
            let inside: Vec<u32> = (0..n as u32)
                .filter(|&i| i != 3 && within(i, 1.0 - 1e-5))
                .collect();
            assert!(
                inside.iter().all(|i| got.contains(i)),
                "centre {c:?} radius {r}"
            );
            assert!(
                got.iter().all(|&i| within(i, 1.0 + 1e-5)),
                "centre {c:?} radius {r}"
            );
            assert!(!inside.is_empty() || c[0] > 10.0);
            // With a weight floor: exactly those within r whose mass is at least w·d⁴.
            let w = 0.5f32;
            let heavy = found(c, r, w);
            let d2 = |i: u32| {
                (0..3)
                    .map(|a| (p[a][i as usize] - c[a]).powi(2))
                    .sum::<f64>()
            };
            for &i in &got {
                let keeps = mass[i as usize] >= f64::from(w) * d2(i).powi(2);
                let margin = (mass[i as usize] - f64::from(w) * d2(i).powi(2)).abs();
                assert!(
                    heavy.contains(&i) == keeps || margin < 1e-4,
                    "centre {c:?}: point {i}"
                );
            }
            assert!(heavy.iter().all(|i| got.contains(i)));
        }
    }

    #[test]
    fn the_scan_kernel_agrees_with_its_scalar_reference() {
        let n = 301;
        let (pos, mass) = points(n, 0.05);
        let p = [&pos[0][..], &pos[1][..], &pos[2][..]];
        let tag: Vec<u32> = (0..n as u32).map(|i| i % 7).collect();
        let grid = Grid::new(p, &mass, &tag, 0.9);
        let test = Test {
            q: [2.0, 2.1, 1.9],
            r2: 2.0,
            w: 0.3,
            own: 3,
            split2: 0.6,
        };
        let run = |avx: bool| {
            let (mut near, mut far) = (Found::default(), Found::default());
            near.room(n);
            far.room(n);
            // Three uneven runs of the grid's order, as a query's rows are.
            for (a, b) in [(0, 37), (37, 38), (38, n)] {
                if avx {
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: only where the CPU has AVX2 and FMA.
                    unsafe {
                        grid.scan_avx2(a, b, &test, [&mut near, &mut far])
                    };
                } else {
                    grid.scan_scalar(a, b, &test, [&mut near, &mut far]);
                }
            }
            let cols = |f: &Found| {
                let k = f.len;
                (
                    f.index[..k].to_vec(),
                    f.weight[..k].to_vec(),
                    f.d.iter().map(|d| d[..k].to_vec()).collect::<Vec<_>>(),
                )
            };
            (cols(&near), cols(&far))
        };
        if !crate::dynamics::gravity::kernel::has_avx2() {
            return;
        }
        let (a, b) = (run(true), run(false));
        assert!(
            !b.0 .0.is_empty() && !b.1 .0.is_empty(),
            "both sides are found"
        );
        assert_eq!(a, b);
    }
}
