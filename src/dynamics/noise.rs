//! 3-D simplex gradient noise with analytic first and second derivatives, for the turbulent
//! wind ([`crate::dynamics::turbulence`]; beyond the paper). Three independent noise fields
//! (the three components of a vector potential) share one lattice walk.
//!
//! **Why our own.** The crates.io candidates were checked (docs/results.md, "Results: the storm"):
//! `noise` 0.9 gives the value and gradient of its simplex noise (`core::simplex::simplex_3d`)
//! but no second derivatives, one point at a time through a permutation table, in `f64`;
//! `fastnoise-lite` 1.1 gives values only. The wind's Jacobian (§ "linear model" in
//! [`crate::motion`]) needs the potential's second derivatives, and the per-particle kernel
//! must vectorise across particles, so the noise here is written for both.
//!
//! **Shape of the code.** [`fields`] evaluates the three fields at [`LANES`] points at once,
//! every operation on whole [`Lane`]s (so it is SIMD across points: 8 `f32` or 2×4 `f64` under
//! AVX2), branch-free and with no table: lattice cell by magic-number rounding
//! ([`Real::round_i32`]; `floor` is a libm call on the baseline instruction set, and Rust's
//! saturating `as` is left scalar by LLVM: measured), simplex corner order by
//! comparisons turned into 0/1 integers, gradients from an integer hash of the corner
//! ([`corner_hashes`]: multiplies, shifts and xors), the radial falloff `max(0.5 − r², 0)⁴`.
//! [`reference()`] is the scalar `f64` reference, one field and point per call, written for
//! clarity; `tests/turbulence.rs` checks that the two agree and that the derivatives agree
//! with central differences.
//!
//! **The noise.** Gustavson's simplex noise (skew `F = 1/3`, unskew `G = 1/6`) with the
//! falloff radius² 0.5, at which each corner's kernel vanishes before the next simplex's
//! corners begin, so the field and its first three derivatives are continuous. A corner with
//! gradient `g` and offset `d` adds `n = t⁴ (g·d)` with `t = max(0.5 − |d|², 0)`:
//!
//! * `∇n = t⁴ g − 8 t³ (g·d) d`;
//! * `∇²n = −8 t³ (g dᵀ + d gᵀ) − 8 t³ (g·d) I + 48 t² (g·d) d dᵀ`.
//!
//! Gradients are three 10-bit fields of the corner's hash mapped to `[−1, 1]` (a random vector
//! in the cube; no table lookup, which would be a gather in SIMD).

// Index loops over axes and lanes are the point here: they unroll into whole-lane vector
// operations, and read as the formulas in the docs.
#![allow(clippy::needless_range_loop)]

use crate::dynamics::field::Real;

/// `[expr; LANES]` with `expr` evaluated for each lane index `l`, as a plain indexed loop:
/// `std::array::from_fn` reaches its closure through calls that LLVM stops inlining once the
/// noise's body is large (measured: the kernel was left calling them), a loop it unrolls and
/// packs into one vector instruction.
macro_rules! by_lane {
    ($init:expr, |$l:ident| $e:expr) => {{
        let mut out = [$init; LANES];
        for $l in 0..LANES {
            out[$l] = $e;
        }
        out
    }};
}

/// `[expr(0), expr(1), expr(2)]`, written out (see [`by_lane`]).
macro_rules! by_axis {
    (|$a:ident| $e:expr) => {
        [
            {
                let $a = 0;
                $e
            },
            {
                let $a = 1;
                $e
            },
            {
                let $a = 2;
                $e
            },
        ]
    };
}
pub(crate) use by_axis;

/// Skew factor of the 3-D simplex lattice.
const F3: f64 = 1.0 / 3.0;
/// Unskew factor.
const G3: f64 = 1.0 / 6.0;
/// Squared falloff radius of a corner's kernel.
const RADIUS2: f64 = 0.5;

/// The three fields' hashes of lattice point `(i, j, k)` under `seed`: one `lowbias32`
/// finaliser of the spatial hash, then two cheaper rounds (one multiply each) for the second
/// and third field. Pure integer arithmetic, the same in every lane and precision.
#[inline(always)]
pub fn corner_hashes(i: i32, j: i32, k: i32, seed: u32) -> [u32; 3] {
    let mut x = (i as u32).wrapping_mul(0x8DA6_B343)
        ^ (j as u32).wrapping_mul(0xD816_3841)
        ^ (k as u32).wrapping_mul(0xCB1A_B31F)
        ^ seed;
    x ^= x >> 16;
    x = x.wrapping_mul(0x7FEB_352D);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846C_A68B);
    x ^= x >> 16;
    let mut y = (x ^ 0x9E37_79B9).wrapping_mul(0x85EB_CA6B);
    y ^= y >> 13;
    let mut z = (y ^ (y >> 16)).wrapping_mul(0xC2B2_AE35);
    z ^= z >> 16;
    [x, y, z]
}

/// The gradient a hash stands for: three 10-bit fields (bits 0–9, 11–20, 22–31) mapped
/// linearly onto `[−1, 1]`.
#[inline(always)]
pub fn gradient<T: Real>(h: u32) -> [T; 3] {
    let scale = T::of_f64(2.0 / 1023.0);
    let one = T::of(1.0);
    [
        T::of_i32((h & 1023) as i32) * scale - one,
        T::of_i32(((h >> 11) & 1023) as i32) * scale - one,
        T::of_i32(((h >> 22) & 1023) as i32) * scale - one,
    ]
}

/// Points evaluated together: eight lanes (one AVX2 register of `f32`, two of `f64`).
pub const LANES: usize = 8;

/// One value per lane: a float lane vector whose operators work lane by lane. Each operator
/// is one loop over [`LANES`] that LLVM turns into a vector instruction (with AVX2 under
/// [`crate::dynamics::vectorised`]), so code written on `Lane`s is SIMD across points; a
/// big per-point loop body is not (measured: LLVM's loop vectoriser left the whole noise
/// scalar, 296 ns a particle-step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lane<T>(pub [T; LANES]);

/// Integer lanes (lattice coordinates, hashes), wrapping arithmetic.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ULane(pub [u32; LANES]);

impl<T: Real> Lane<T> {
    /// Every lane `x`.
    #[inline(always)]
    pub fn splat(x: T) -> Self {
        Lane([x; LANES])
    }

    /// `max(self, 0)` as a select (no NaN rule to honour: inputs are finite).
    #[inline(always)]
    pub fn positive(self) -> Self {
        let zero = T::of(0.0);
        Lane(by_lane!(zero, |l| if self.0[l] > zero {
            self.0[l]
        } else {
            zero
        }))
    }

    /// Square root, lane by lane.
    #[inline(always)]
    pub fn sqrt(self) -> Self {
        Lane(by_lane!(T::of(0.0), |l| self.0[l].sqrt()))
    }

    /// `floor` as integers: the nearest integer ([`Real::round_i32`]) less one where that is
    /// above (exact for |x| < 2²² in `f32`).
    #[inline(always)]
    fn floor(self) -> ULane {
        ULane(by_lane!(0, |l| {
            let i = self.0[l].round_i32();
            (i - i32::from(T::of_i32(i) > self.0[l])) as u32
        }))
    }

    /// Lattice integers as floats.
    #[inline(always)]
    fn of(i: ULane) -> Self {
        Lane(by_lane!(T::of(0.0), |l| T::of_i32(i.0[l] as i32)))
    }

    /// 1 where `self >= other`, else 0.
    #[inline(always)]
    fn ge(self, other: Self) -> ULane {
        ULane(by_lane!(0, |l| u32::from(self.0[l] >= other.0[l])))
    }
}

macro_rules! lane_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl<T: Real> std::ops::$tr for Lane<T> {
            type Output = Self;
            #[inline(always)]
            fn $f(self, o: Self) -> Self {
                Lane(by_lane!(T::of(0.0), |l| self.0[l] $op o.0[l]))
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);

impl<T: Real> std::ops::Mul<Lane<T>> for f64 {
    type Output = Lane<T>;
    #[inline(always)]
    fn mul(self, o: Lane<T>) -> Lane<T> {
        Lane::splat(T::of_f64(self)) * o
    }
}

impl ULane {
    #[inline(always)]
    fn splat(x: u32) -> Self {
        ULane([x; LANES])
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        ULane(by_lane!(0, |l| self.0[l].wrapping_add(o.0[l])))
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        ULane(by_lane!(0, |l| self.0[l].wrapping_sub(o.0[l])))
    }
    #[inline(always)]
    fn mul(self, k: u32) -> Self {
        ULane(by_lane!(0, |l| self.0[l].wrapping_mul(k)))
    }
    #[inline(always)]
    fn xor(self, o: Self) -> Self {
        ULane(by_lane!(0, |l| self.0[l] ^ o.0[l]))
    }
    #[inline(always)]
    fn xor_shr(self, s: u32) -> Self {
        ULane(by_lane!(0, |l| self.0[l] ^ (self.0[l] >> s)))
    }
    #[inline(always)]
    fn field(self, shift: u32) -> Self {
        ULane(by_lane!(0, |l| (self.0[l] >> shift) & 1023))
    }
}

/// [`corner_hashes`] on lanes (the same arithmetic).
#[inline(always)]
fn corner_hashes_lanes(i: ULane, j: ULane, k: ULane, seed: u32) -> [ULane; 3] {
    let x = i
        .mul(0x8DA6_B343)
        .xor(j.mul(0xD816_3841))
        .xor(k.mul(0xCB1A_B31F))
        .xor(ULane::splat(seed));
    let x = x
        .xor_shr(16)
        .mul(0x7FEB_352D)
        .xor_shr(15)
        .mul(0x846C_A68B)
        .xor_shr(16);
    let y = x
        .xor(ULane::splat(0x9E37_79B9))
        .mul(0x85EB_CA6B)
        .xor_shr(13);
    let z = y.xor_shr(16).mul(0xC2B2_AE35).xor_shr(16);
    [x, y, z]
}

/// [`gradient`] on lanes.
#[inline(always)]
fn gradient_lanes<T: Real>(h: ULane) -> [Lane<T>; 3] {
    let (scale, one) = (
        Lane::splat(T::of_f64(2.0 / 1023.0)),
        Lane::splat(T::of(1.0)),
    );
    let shifts = [0, 11, 22];
    by_axis!(|a| Lane::of(h.field(shifts[a])) * scale - one)
}

/// The gradients (and, with `HESSIAN`, the Hessians, row-major with all nine entries) of the
/// three noise fields at [`LANES`] points.
#[derive(Debug, Clone, Copy)]
pub struct Fields<T> {
    /// `∇N_f` for fields `f = 0, 1, 2`.
    pub gradient: [[Lane<T>; 3]; 3],
    /// `∇²N_f` (zero unless asked for).
    pub hessian: [[[Lane<T>; 3]; 3]; 3],
}

/// The three fields at the points `q` (one per lane; see [`Fields`] and the module docs).
/// Branch-free: every operation is on whole lanes.
#[inline(always)]
pub fn fields<T: Real, const HESSIAN: bool>(q: &[Lane<T>; 3], seed: u32) -> Fields<T> {
    let zero = Lane::splat(T::of(0.0));
    let s = F3 * (q[0] + q[1] + q[2]);
    let cell = [(q[0] + s).floor(), (q[1] + s).floor(), (q[2] + s).floor()];
    let t = G3 * Lane::of(cell[0].add(cell[1]).add(cell[2]));
    let d0: [Lane<T>; 3] = by_axis!(|a| q[a] - (Lane::of(cell[a]) - t));
    // Rank of each coordinate among the three (ties broken in a fixed order): the simplex's
    // second corner steps along the largest, the third along the two largest.
    let one = ULane::splat(1);
    let (xy, xz, yz) = (d0[0].ge(d0[1]), d0[0].ge(d0[2]), d0[1].ge(d0[2]));
    let rank = [
        xy.add(xz),
        one.sub(xy).add(yz),
        one.sub(xz).add(one.sub(yz)),
    ];
    let step = |min: u32| -> [ULane; 3] {
        std::array::from_fn(|a| ULane(by_lane!(0, |l| u32::from(rank[a].0[l] >= min))))
    };
    let steps = [[ULane::splat(0); 3], step(2), step(1), [one; 3]];
    let mut out = Fields {
        gradient: [[zero; 3]; 3],
        hessian: [[[zero; 3]; 3]; 3],
    };
    for (c, st) in steps.iter().enumerate() {
        let back = Lane::splat(T::of_f64(c as f64 * G3));
        let d: [Lane<T>; 3] = by_axis!(|a| d0[a] - Lane::of(st[a]) + back);
        let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        // A select, not a branch: corners out of reach add zero.
        let t1 = (Lane::splat(T::of_f64(RADIUS2)) - r2).positive();
        let t2 = t1 * t1;
        let t3 = t2 * t1;
        let t4 = t2 * t2;
        let h = corner_hashes_lanes(
            cell[0].add(st[0]),
            cell[1].add(st[1]),
            cell[2].add(st[2]),
            seed,
        );
        let e = 8.0 * t3;
        for f in 0..3 {
            let g = gradient_lanes::<T>(h[f]);
            let gd = g[0] * d[0] + g[1] * d[1] + g[2] * d[2];
            let m = e * gd;
            for a in 0..3 {
                out.gradient[f][a] = out.gradient[f][a] + t4 * g[a] - m * d[a];
            }
            if HESSIAN {
                let q48 = 48.0 * (t2 * gd);
                for a in 0..3 {
                    for b in a..3 {
                        let mut v = q48 * d[a] * d[b] - e * (g[a] * d[b] + g[b] * d[a]);
                        if a == b {
                            v = v - m;
                        }
                        out.hessian[f][a][b] = out.hessian[f][a][b] + v;
                    }
                }
            }
        }
    }
    if HESSIAN {
        for h in &mut out.hessian {
            for a in 0..3 {
                for b in 0..a {
                    h[a][b] = h[b][a];
                }
            }
        }
    }
    out
}

/// One field's value, gradient and Hessian at `q`, in `f64`, one corner at a time with
/// branches: the reference [`fields`] is checked against (`field` 0, 1 or 2 picks the hash).
pub fn reference(q: [f64; 3], seed: u32, field: usize) -> (f64, [f64; 3], [[f64; 3]; 3]) {
    let s = (q[0] + q[1] + q[2]) * F3;
    let cell = q.map(|x| (x + s).floor() as i32);
    let t = f64::from(cell[0] + cell[1] + cell[2]) * G3;
    let d0: [f64; 3] = std::array::from_fn(|a| q[a] - (f64::from(cell[a]) - t));
    // Corner order: sort the axes by offset, largest first (ties: x before y before z).
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| d0[b].total_cmp(&d0[a]).then(a.cmp(&b)));
    let mut corners = [[0i32; 3]; 4];
    for c in 1..4 {
        corners[c] = corners[c - 1];
        if c < 3 {
            corners[c][order[c - 1]] = 1;
        } else {
            corners[c] = [1; 3];
        }
    }
    let (mut value, mut grad, mut hess) = (0.0, [0.0; 3], [[0.0; 3]; 3]);
    for (c, st) in corners.iter().enumerate() {
        let d: [f64; 3] = std::array::from_fn(|a| d0[a] - f64::from(st[a]) + c as f64 * G3);
        let r2: f64 = d.iter().map(|x| x * x).sum();
        let t = RADIUS2 - r2;
        if t <= 0.0 {
            continue;
        }
        let h = corner_hashes(cell[0] + st[0], cell[1] + st[1], cell[2] + st[2], seed)[field];
        let g: [f64; 3] = gradient(h);
        let gd: f64 = (0..3).map(|a| g[a] * d[a]).sum();
        value += t.powi(4) * gd;
        for a in 0..3 {
            grad[a] += t.powi(4) * g[a] - 8.0 * t.powi(3) * gd * d[a];
            for b in 0..3 {
                let delta = if a == b { 1.0 } else { 0.0 };
                hess[a][b] += -8.0 * t.powi(3) * (g[a] * d[b] + g[b] * d[a])
                    - 8.0 * t.powi(3) * gd * delta
                    + 48.0 * t * t * gd * d[a] * d[b];
            }
        }
    }
    (value, grad, hess)
}
