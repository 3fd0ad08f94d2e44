//! One cluster's state-transition matrix Φ in `f64` (the linear motion model, beyond the
//! paper; see [`crate::motion`]): `Φ·δ` for a member's deviation, its rows, and the bounds of
//! `Φ·δ` over a box of deviations.

/// One cluster's Φ in `f64`: `[[I + X, P], [Y, V]]` (under the field forces only the height
/// columns of `X` and `Y` are non-zero; under gravity all of it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phi {
    /// Position–position block less the identity, row-major.
    pub x: [[f64; 3]; 3],
    /// Velocity–position block.
    pub y: [[f64; 3]; 3],
    /// Position–velocity block.
    pub p: [[f64; 3]; 3],
    /// Velocity–velocity block.
    pub v: [[f64; 3]; 3],
    /// `X` and `Y` may be non-zero outside their height columns (self-gravity); when `false`
    /// [`Phi::apply`] skips the products that are zero (the same bits, a third fewer
    /// multiplications: members are rebased through it on every membership change).
    pub full: bool,
}

const I3: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

impl Phi {
    /// The identity: rigid motion.
    pub const IDENTITY: Phi = Phi {
        x: [[0.0; 3]; 3],
        y: [[0.0; 3]; 3],
        p: [[0.0; 3]; 3],
        v: I3,
        full: false,
    };

    /// Free flight for time τ: `[[I, τI], [0, I]]`.
    pub fn drift(tau: f64) -> Phi {
        Phi {
            p: [[tau, 0.0, 0.0], [0.0, tau, 0.0], [0.0, 0.0, tau]],
            ..Phi::IDENTITY
        }
    }

    /// `Φ·δ` for a deviation `δ = (position, velocity)`.
    #[inline]
    pub fn apply(&self, d: [f64; 6]) -> [f64; 6] {
        let mut out = [0.0; 6];
        if !self.full {
            for a in 0..3 {
                let (p, v) = (self.p[a], self.v[a]);
                out[a] = d[a] + self.x[a][1] * d[1] + p[0] * d[3] + p[1] * d[4] + p[2] * d[5];
                out[3 + a] = self.y[a][1] * d[1] + v[0] * d[3] + v[1] * d[4] + v[2] * d[5];
            }
            return out;
        }
        for a in 0..3 {
            let (x, y, p, v) = (self.x[a], self.y[a], self.p[a], self.v[a]);
            out[a] = d[a]
                + x[0] * d[0]
                + x[1] * d[1]
                + x[2] * d[2]
                + p[0] * d[3]
                + p[1] * d[4]
                + p[2] * d[5];
            out[3 + a] =
                y[0] * d[0] + y[1] * d[1] + y[2] * d[2] + v[0] * d[3] + v[1] * d[4] + v[2] * d[5];
        }
        out
    }

    /// [`Phi::apply`] over `N` deviations at once, one per lane of `d` (position xyz, velocity
    /// xyz), into `out`: each lane takes the same operations in the same order, so the same
    /// bits, and the loops over lanes vectorise (a dissolve's members, one at a time, were ~70
    /// ns each).
    #[inline(always)]
    pub fn apply_lanes<const N: usize>(&self, d: &[[f64; N]; 6], out: &mut [[f64; N]; 6]) {
        let [d0, d1, d2, d3, d4, d5] = d;
        for a in 0..3 {
            let (x, y, p, v) = (self.x[a], self.y[a], self.p[a], self.v[a]);
            let da = &d[a];
            let (lo, hi) = out.split_at_mut(3);
            let (pos, vel) = (&mut lo[a], &mut hi[a]);
            if self.full {
                for l in 0..N {
                    pos[l] = da[l]
                        + x[0] * d0[l]
                        + x[1] * d1[l]
                        + x[2] * d2[l]
                        + p[0] * d3[l]
                        + p[1] * d4[l]
                        + p[2] * d5[l];
                    vel[l] = y[0] * d0[l]
                        + y[1] * d1[l]
                        + y[2] * d2[l]
                        + v[0] * d3[l]
                        + v[1] * d4[l]
                        + v[2] * d5[l];
                }
            } else {
                for l in 0..N {
                    pos[l] = da[l] + x[1] * d1[l] + p[0] * d3[l] + p[1] * d4[l] + p[2] * d5[l];
                    vel[l] = y[1] * d1[l] + v[0] * d3[l] + v[1] * d4[l] + v[2] * d5[l];
                }
            }
        }
    }

    /// The position rows of [`Phi::apply`] alone (the same operations, so the same bits): a
    /// loop that needs members' positions only skips half the products.
    #[inline]
    pub fn apply_position(&self, d: [f64; 6]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for a in 0..3 {
            let (x, p) = (self.x[a], self.p[a]);
            out[a] = if self.full {
                d[a] + x[0] * d[0]
                    + x[1] * d[1]
                    + x[2] * d[2]
                    + p[0] * d[3]
                    + p[1] * d[4]
                    + p[2] * d[5]
            } else {
                d[a] + x[1] * d[1] + p[0] * d[3] + p[1] * d[4] + p[2] * d[5]
            };
        }
        out
    }

    /// Row `r` of Φ as a dense 6-vector.
    #[inline]
    pub fn row(&self, r: usize) -> [f64; 6] {
        let (a, pos) = (r % 3, r < 3);
        let mut row = [0.0; 6];
        if pos {
            row[..3].copy_from_slice(&self.x[a]);
            row[a] += 1.0;
            row[3..].copy_from_slice(&self.p[a]);
        } else {
            row[..3].copy_from_slice(&self.y[a]);
            row[3..].copy_from_slice(&self.v[a]);
        }
        row
    }

    /// The smallest and largest of the position rows of `Φ·δ` over the box `lo ≤ δ ≤ hi`
    /// (interval arithmetic, exact for a box: each row is linear, so its extremes are at
    /// corners chosen per term).
    pub fn bound(&self, lo: [f64; 6], hi: [f64; 6]) -> ([f64; 3], [f64; 3]) {
        position_bounds(|r| self.row(r), lo, hi)
    }
}

/// [`Phi::bound`] from the position rows `row(0..3)` alone, for a caller that reads them
/// without gathering the whole Φ ([`crate::cluster::Clusters::position_bounds`]).
#[inline]
pub fn position_bounds(
    row: impl Fn(usize) -> [f64; 6],
    lo: [f64; 6],
    hi: [f64; 6],
) -> ([f64; 3], [f64; 3]) {
    let mut out = ([0.0; 3], [0.0; 3]);
    for r in 0..3 {
        (out.0[r], out.1[r]) = row_range(row(r), lo, hi);
    }
    out
}

/// The smallest and largest of `row · δ` over the box `lo ≤ δ ≤ hi` (interval arithmetic,
/// exact for a box: the row is linear, so its extremes are at corners chosen per term).
#[inline]
pub fn row_range(row: [f64; 6], lo: [f64; 6], hi: [f64; 6]) -> (f64, f64) {
    let (mut low, mut high) = (0.0, 0.0);
    for j in 0..6 {
        let (a, b) = (row[j] * lo[j], row[j] * hi[j]);
        low += a.min(b);
        high += a.max(b);
    }
    (low, high)
}

#[cfg(test)]
mod tests {
    use super::Phi;

    /// `apply_lanes` is `apply` lane by lane, to the bit, with and without the full blocks.
    #[test]
    fn lanes_apply_as_one_at_a_time() {
        // A deterministic spread of entries and deviations, of mixed signs and magnitudes.
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 4.0 - 2.0
        };
        for full in [false, true] {
            let mut block = || std::array::from_fn(|_| std::array::from_fn(|_| next()));
            let phi = Phi {
                x: block(),
                y: block(),
                p: block(),
                v: block(),
                full,
            };
            let d: [[f64; 5]; 6] = std::array::from_fn(|_| std::array::from_fn(|_| next()));
            let mut out = [[0.0; 5]; 6];
            phi.apply_lanes(&d, &mut out);
            for l in 0..5 {
                let one = phi.apply(std::array::from_fn(|j| d[j][l]));
                for j in 0..6 {
                    assert_eq!(out[j][l].to_bits(), one[j].to_bits(), "lane {l}, row {j}");
                }
            }
        }
    }
}
