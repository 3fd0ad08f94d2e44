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
}

impl Grid {
    /// A grid of cells about `cell` wide over the points `pos` with weights `weight`.
    pub(super) fn new(pos: [&[f64]; 3], weight: &[f64], cell: f64) -> Self {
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
        g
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

    /// Pushes to `out` every point within `r` of `c` (`r²` strictly, in `f32`) whose weight
    /// `m` is at least `w·d⁴`, `d` its distance (`w` = 0: every point within `r`; the near
    /// field's tolerance on `m·R²/D⁴`). Each row of cells along x is one contiguous run of the
    /// sorted positions and weights, tested without a branch.
    pub(super) fn query(&self, c: [f64; 3], r: f64, w: f32, out: &mut Vec<u32>) {
        let lo = [0, 1, 2].map(|a| self.index(a, c[a] - r));
        let hi = [0, 1, 2].map(|a| self.index(a, c[a] + r));
        let q = [0, 1, 2].map(|a| (c[a] - self.origin[a]) as f32);
        let r2 = (r * r) as f32;
        let [xs, ys, zs] = &self.sorted;
        let ms = &self.weight;
        for k in lo[2]..=hi[2] {
            for j in lo[1]..=hi[1] {
                let row = (k * self.dims[1] + j) * self.dims[0];
                let (a, b) = (
                    self.start[row + lo[0]] as usize,
                    self.start[row + hi[0] + 1] as usize,
                );
                let mut n = out.len();
                out.resize(n + (b - a), 0);
                for i in a..b {
                    let (dx, dy, dz) = (xs[i] - q[0], ys[i] - q[1], zs[i] - q[2]);
                    let d2 = dx * dx + dy * dy + dz * dz;
                    out[n] = self.items[i];
                    n += usize::from((d2 < r2) & (ms[i] >= w * d2 * d2));
                }
                out.truncate(n);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_finds_the_points_within_the_radius() {
        let n = 500;
        let pos: [Vec<f64>; 3] = [0, 1, 2].map(|a| {
            (0..n)
                .map(|i| ((i * (7 + 3 * a) + a * 11) % 97) as f64 * 0.1 - 4.0)
                .collect()
        });
        let p = [&pos[0][..], &pos[1][..], &pos[2][..]];
        let mass: Vec<f64> = (0..n).map(|i| 1.0 + (i % 5) as f64).collect();
        let grid = Grid::new(p, &mass, 0.7);
        for (c, r) in [
            ([0.0, 0.0, 0.0], 1.0),
            ([3.9, -4.0, 0.5], 2.5),
            ([50.0, 0.0, 0.0], 3.0),
        ] {
            let mut got = Vec::new();
            grid.query(c, r, 0.0, &mut got);
            got.sort_unstable();
            let within = |i: u32, f: f64| {
                (0..3)
                    .map(|a| (p[a][i as usize] - c[a]).powi(2))
                    .sum::<f64>()
                    < (f * r).powi(2)
            };
            // Everything inside is found, nothing outside (up to f32 rounding at the edge).
            let inside: Vec<u32> = (0..n as u32).filter(|&i| within(i, 1.0 - 1e-5)).collect();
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
            let mut heavy = Vec::new();
            grid.query(c, r, w, &mut heavy);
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
}
