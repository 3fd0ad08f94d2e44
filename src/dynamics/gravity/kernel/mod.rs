//! Interaction kernels: the sum of Plummer-softened pulls of a list of point masses on one
//! target, `a = Σ m_j (x_j − x) / (|x_j − x|² + ε²)^{3/2}` (G = 1), and the matching potential.
//!
//! Each kernel exists twice, side by side, and a test checks that they agree:
//! * a scalar reference (`*_scalar`), one source at a time;
//! * a lane kernel, sources in chunks of [`LANES`] with one partial sum per lane. Floating-point
//!   addition is not associative, so the compiler will not vectorise a plain reduction; with
//!   one accumulator per lane the lanes are independent and the loop becomes SIMD. The lane
//!   sums are added in a fixed order at the end, so the result depends on the list alone, never
//!   on the thread count or the instruction set.
//!
//! The lane kernels are compiled for the baseline x86-64 target (SSE2) and for AVX2, picked at
//! run time. The `f64` direct-sum kernel is the same code in both builds (Rust never contracts
//! `a * b + c` into an FMA; `sqrt` and `/` are correctly rounded), so both give the same bits.
//! The `f32` tree kernel's AVX2 build is written with intrinsics and uses the hardware
//! reciprocal square root with a Newton step and FMAs; it agrees with the portable build to
//! about 1e-6 relative (tested), and on one machine it is deterministic whatever the thread
//! count.
//!
//! Lists are padded to a multiple of [`LANES`] with zero-mass entries far away; a zero
//! separation (a body's pull on itself, coincident bodies with ε = 0) contributes zero instead
//! of NaN.
//!
//! **Layout.** One file per instruction set, one dispatch point per kernel (as kiddo's
//! `dist/<metric>/{avx2, …}.rs`). This file holds the list types, [`has_avx2`], the
//! dispatchers [`accel`], [`accel_quad`], [`potential`] and [`accel_pot64`], and the tests;
//! `portable.rs` the scalar references and the lane kernels; `avx2.rs` (x86-64 only) the
//! `#[target_feature(enable = "avx2,fma")]` intrinsic kernels and the reciprocal square root
//! with its Newton step that they share with the tidal kernels ([`super::tidal`], split the
//! same way).
//!
//! **No AVX-512 build.** A 16-lane AVX-512 build of the `f32` kernels was tried and reverted:
//! at 0.35 ns an interaction it gained nothing (`cargo run --release --example tidal_cost`,
//! 100k Plummer, θ = 0.5, force time per interaction, three alternated pairs on a 2-core Intel
//! Xeon: 0.385/0.360/0.348 ns with AVX-512 against 0.353/0.351/0.351 with AVX2), and it broke
//! the tidal kernel's accelerations, which must be bit-identical to [`accel`]'s.

#[cfg(target_arch = "x86_64")]
mod avx2;
mod portable;

#[cfg(target_arch = "x86_64")]
pub(super) use avx2::rsqrt_newton;
#[cfg(test)]
pub(super) use portable::accel_lanes;
pub use portable::{accel_pot64_scalar, accel_quad_scalar, accel_scalar, potential_scalar};
pub(super) use portable::{hsum, pull};

/// Sources per lane chunk: 8 f32 lanes fill one AVX2 register.
pub const LANES: usize = 8;

/// Where padding entries sit: zero mass, and far enough that `1/r³` underflows to zero, so a
/// target at a padding entry's position (with ε = 0) cannot make `0 · ∞ = NaN`.
const PAD_AT: f32 = 1e18;
/// [`PAD_AT`] for the `f64` lists.
const PAD_AT64: f64 = 1e150;

/// Point masses in structure of arrays, `f32`, padded to a multiple of [`LANES`].
#[derive(Debug, Clone, Default)]
pub struct SourceList {
    /// Positions per axis.
    pub x: Vec<f32>,
    /// Positions per axis.
    pub y: Vec<f32>,
    /// Positions per axis.
    pub z: Vec<f32>,
    /// Masses.
    pub m: Vec<f32>,
}

impl SourceList {
    /// Empties the list, keeping its storage.
    #[inline]
    pub fn clear(&mut self) {
        self.x.clear();
        self.y.clear();
        self.z.clear();
        self.m.clear();
    }

    /// Entries (padding included once [`Self::pad`] ran).
    #[inline]
    pub fn len(&self) -> usize {
        self.m.len()
    }

    /// No entries.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.m.is_empty()
    }

    /// Appends one point mass.
    #[inline]
    pub fn push(&mut self, x: f32, y: f32, z: f32, m: f32) {
        self.x.push(x);
        self.y.push(y);
        self.z.push(z);
        self.m.push(m);
    }

    /// Appends a run of point masses.
    #[inline]
    pub fn extend(&mut self, x: &[f32], y: &[f32], z: &[f32], m: &[f32]) {
        self.x.extend_from_slice(x);
        self.y.extend_from_slice(y);
        self.z.extend_from_slice(z);
        self.m.extend_from_slice(m);
    }

    /// Pads with zero-mass entries to a multiple of [`LANES`].
    #[inline]
    pub fn pad(&mut self) {
        while !self.m.len().is_multiple_of(LANES) {
            self.push(PAD_AT, PAD_AT, PAD_AT, 0.0);
        }
    }
}

/// Accepted tree nodes with quadrupole moments (traceless, about each node's centre of mass),
/// structure of arrays, padded to a multiple of [`LANES`] with zero-mass, zero-moment entries.
#[derive(Debug, Clone, Default)]
pub struct QuadList {
    /// Centres of mass and masses.
    pub mono: SourceList,
    /// Quadrupole components xx, yy, zz, xy, xz, yz.
    pub q: [Vec<f32>; 6],
}

impl QuadList {
    /// Empties the list, keeping its storage.
    #[inline]
    pub fn clear(&mut self) {
        self.mono.clear();
        self.q.iter_mut().for_each(Vec::clear);
    }

    /// Entries.
    #[inline]
    pub fn len(&self) -> usize {
        self.mono.len()
    }

    /// No entries.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.mono.is_empty()
    }

    /// Appends one node.
    #[inline]
    pub fn push(&mut self, com: [f32; 3], m: f32, q: [f32; 6]) {
        self.mono.push(com[0], com[1], com[2], m);
        for (v, x) in self.q.iter_mut().zip(q) {
            v.push(x);
        }
    }

    /// Pads to a multiple of [`LANES`].
    #[inline]
    pub fn pad(&mut self) {
        while !self.len().is_multiple_of(LANES) {
            self.push([PAD_AT; 3], 0.0, [0.0; 6]);
        }
    }
}

/// `f64` lanes of the direct-sum kernel: 4 fill one AVX2 register.
pub const LANES64: usize = 4;

/// Sources for the `f64` direct sum, padded to a multiple of [`LANES64`].
#[derive(Debug, Clone, Default)]
pub struct SourceList64 {
    /// Positions per axis.
    pub x: Vec<f64>,
    /// Positions per axis.
    pub y: Vec<f64>,
    /// Positions per axis.
    pub z: Vec<f64>,
    /// Masses.
    pub m: Vec<f64>,
}

impl SourceList64 {
    /// The padded list of `pos`/`mass`.
    pub fn new(pos: [&[f64]; 3], mass: &[f64]) -> Self {
        let mut s = Self {
            x: pos[0].to_vec(),
            y: pos[1].to_vec(),
            z: pos[2].to_vec(),
            m: mass.to_vec(),
        };
        while !s.m.len().is_multiple_of(LANES64) {
            s.x.push(PAD_AT64);
            s.y.push(PAD_AT64);
            s.z.push(PAD_AT64);
            s.m.push(0.0);
        }
        s
    }
}

/// Does this CPU run the AVX2 (and FMA) builds? (Checked once; the answer is cached by std.)
#[inline]
pub fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Acceleration of a target at `t` from every entry of the padded list `s`.
#[inline]
pub fn accel(t: [f32; 3], s: &SourceList, eps2: f32) -> [f32; 3] {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: the CPU supports AVX2 (checked just above).
        return unsafe { avx2::accel_avx2(t, s, eps2) };
    }
    portable::accel_lanes(t, s, eps2)
}

/// Monopole-plus-quadrupole acceleration of a target at `t` from every node of `s`.
#[inline]
pub fn accel_quad(t: [f32; 3], s: &QuadList, eps2: f32) -> [f32; 3] {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: the CPU supports AVX2 and FMA (checked just above).
        return unsafe { avx2::accel_quad_avx2(t, s, eps2) };
    }
    portable::accel_quad_scalar(t, s, eps2)
}

/// Potential at `t` of every entry of the padded list `s` (the target itself included when it
/// is in the list: callers remove that self term).
#[inline]
pub fn potential(t: [f32; 3], s: &SourceList, eps2: f32) -> f32 {
    portable::potential_lanes(t, s, eps2)
}

/// `f64` acceleration and potential of a target at `t` from every entry of `s` (self term
/// included in the potential when `t` is in `s`; zero separations contribute nothing).
#[inline]
pub fn accel_pot64(t: [f64; 3], s: &SourceList64, eps2: f64) -> ([f64; 3], f64) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: the CPU supports AVX2 (checked just above).
        return unsafe { avx2::accel_pot64_avx2(t, s, eps2) };
    }
    portable::accel_pot64_lanes(t, s, eps2)
}

#[cfg(test)]
mod tests {
    use super::portable::{accel_lanes, accel_pot64_lanes};
    use super::*;

    fn list(n: usize) -> SourceList {
        let mut s = SourceList::default();
        for j in 0..n {
            let f = j as f32;
            s.push(
                (f * 0.37).sin(),
                (f * 0.11).cos(),
                f * 0.01,
                1.0 + (f * 0.5).sin().abs(),
            );
        }
        s.push(0.2, 0.3, 0.4, 1.0); // the target itself
        s.pad();
        s
    }

    #[test]
    fn lane_kernel_agrees_with_scalar_reference() {
        let s = list(101);
        let t = [0.2, 0.3, 0.4];
        for eps2 in [0.0, 1e-4] {
            let r = accel_scalar(t, &s, eps2);
            // The dispatched build (AVX2 where the CPU has it) and the portable lane kernel,
            // which an AVX2 machine would otherwise never run.
            for a in [accel(t, &s, eps2), accel_lanes(t, &s, eps2)] {
                for k in 0..3 {
                    assert!(
                        (a[k] - r[k]).abs() <= 1e-5 * r[k].abs().max(1.0),
                        "{a:?} {r:?}"
                    );
                    assert!(a[k].is_finite());
                }
            }
            let (p, q) = (potential(t, &s, eps2), potential_scalar(t, &s, eps2));
            assert!((p - q).abs() <= 1e-5 * q.abs());
        }
    }

    #[test]
    fn quadrupole_kernel_agrees_with_its_scalar_reference_and_with_the_bodies() {
        // Two unit masses at ±0.1 on x, seen from 3 units away: as one node with its
        // quadrupole the pull must match the two bodies far better than the monopole alone.
        let (p, q) = ([0.1f32, 0.0, 0.0], [-0.1f32, 0.0, 0.0]);
        let mut bodies = SourceList::default();
        bodies.push(p[0], p[1], p[2], 1.0);
        bodies.push(q[0], q[1], q[2], 1.0);
        bodies.pad();
        // Q = Σ m (3 d dᵀ − |d|² I) about the centre: xx = 2·(3·0.01 − 0.01), yy = zz = −0.02.
        let mut node = QuadList::default();
        node.push([0.0; 3], 2.0, [0.04, -0.02, -0.02, 0.0, 0.0, 0.0]);
        node.pad();
        let mut mono = SourceList::default();
        mono.push(0.0, 0.0, 0.0, 2.0);
        mono.pad();
        for t in [[3.0f32, 0.0, 0.0], [0.0, 3.0, 0.0], [2.0, 2.0, 1.0]] {
            let exact = accel_scalar(t, &bodies, 0.0);
            let (aq, aqs, am) = (
                accel_quad(t, &node, 0.0),
                accel_quad_scalar(t, &node, 0.0),
                accel_scalar(t, &mono, 0.0),
            );
            let err = |a: [f32; 3]| {
                ((0..3).map(|k| (a[k] - exact[k]).powi(2)).sum::<f32>()).sqrt()
                    / ((0..3).map(|k| exact[k].powi(2)).sum::<f32>()).sqrt()
            };
            assert!(
                err(aq) < 0.1 * err(am),
                "{t:?}: quad {} mono {}",
                err(aq),
                err(am)
            );
            assert!(err(aq) < 1e-3);
            for k in 0..3 {
                assert!((aq[k] - aqs[k]).abs() <= 1e-5 * exact[k].abs().max(1e-3));
            }
        }
    }

    #[test]
    fn f64_simd_and_portable_builds_give_the_same_bits() {
        let s = list(77);
        let t = [0.5, -0.1, 0.3];
        let s64 = SourceList64::new(
            [&s.x, &s.y, &s.z]
                .map(|v| v.iter().map(|&x| f64::from(x)).collect::<Vec<_>>())
                .each_ref()
                .map(|v| v.as_slice()),
            &s.m.iter().map(|&m| f64::from(m)).collect::<Vec<_>>(),
        );
        let t64 = t.map(f64::from);
        assert_eq!(
            accel_pot64_lanes(t64, &s64, 1e-3),
            accel_pot64(t64, &s64, 1e-3)
        );
        let (a, p) = accel_pot64(t64, &s64, 1e-3);
        let (b, q) = accel_pot64_scalar(t64, &s64, 1e-3);
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() <= 1e-12 * b[k].abs().max(1.0));
        }
        assert!((p - q).abs() <= 1e-12 * q.abs());
    }
}
