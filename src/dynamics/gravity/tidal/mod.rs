//! Tidal tensors: the Jacobian `T = ∂a/∂x` of the softened acceleration at a target, what the
//! linear motion model ([`crate::motion`], `PhiShape::Tidal`) needs to carry a cluster's
//! members along its centre's orbit (issue 9: "the tidal tensor at each cluster centre comes
//! from the same Barnes-Hut walk that gives its acceleration").
//!
//! With `d = x_j − x`, `s = |d|² + ε²`, one source pulls `a = m d / s^{3/2}`, and
//!
//! `T = Σ m (3 d dᵀ / s^{5/2} − I / s^{3/2})`,
//!
//! symmetric, stored as xx, yy, zz, xy, xz, yz. Its trace is `−3 Σ m ε² / s^{5/2}` (Poisson's
//! equation for the softened density; zero without softening).
//!
//! **Smoothing over the cluster.** A cluster's members sit up to its radius `h` from the
//! centre, and the field is linear over that spread only when every source is farther than
//! `h`. A star passing through a cluster makes `T` at the centre as large as `m/ε³`, and
//! applying that to members `h` away gives them pulls far larger than the star's real one (a
//! test showed a linear galaxy's energy drift 10× the rigid one's until this was added). So
//! the tensor is taken with the softening `s_T = |d|² + ε² + h²` per target: unchanged for
//! sources farther than `h`, and for nearer ones the mean tidal field over a region of size
//! `h`, which is the linear map that fits the force across the members. The acceleration
//! keeps `ε` (it is exact at the centre).
//!
//! **The cluster's own mass.** The target's own body is in the list (zero separation): it
//! pulls nothing, but its smoothed weight adds `−m/(ε² + h²)^{3/2}·I` to `T`, the central tidal
//! field of a Plummer sphere of the cluster's mass and radius. That is kept on purpose: it is
//! the members' mean pull on each other, which neither model has otherwise.
//!
//! **Concentration.** Beside `T` the kernel returns `Σ m/s^{3/2} / Σ m/s_T^{3/2}` over the
//! other sources (the first sum is the acceleration's own weights, so this costs two masked
//! adds): 1 when every source is far against `h`, large when a source sits inside the
//! cluster. There the field is not linear
//! across the members at all, and the linear model splits the cluster
//! ([`crate::tree::rules::CONCENTRATION_MAX`]). Only monopoles contribute: an
//! accepted node's tidal field is its point mass's, also when its quadrupole moves the
//! acceleration (the quadrupole's tidal term is one order smaller again in `size/distance`).
//!
//! Per source the kernel shares the acceleration's `1/sqrt(s)` and adds one product for
//! `3 m / s^{5/2}` and six multiply-adds; the `−I/s^{3/2}` term is the sum of the
//! acceleration's own weights, subtracted from the diagonal once at the end. As in
//! [`super::kernel`], there is a scalar reference, a portable lane kernel and an AVX2 build,
//! and tests check that they agree; the acceleration comes out bit-identical to
//! [`super::kernel::accel`]'s, so switching tidal tensors on does not change the orbits.
//!
//! **Layout**, as the kernel's: this file holds the types, the dispatcher [`accel_tidal`] and
//! the tests; `portable.rs` the scalar references ([`accel_tidal_scalar`], the `f64`
//! [`tidal64`]) and the lane kernel; `avx2.rs` (x86-64 only) the intrinsic kernel.

#[cfg(target_arch = "x86_64")]
mod avx2;
mod portable;

pub use portable::{accel_tidal_scalar, tidal64};

use super::kernel::SourceList;

/// Tidal tensor components in storage order.
pub const TIDAL: usize = 6;

/// The symmetric 3×3 matrix of components xx, yy, zz, xy, xz, yz.
#[inline]
pub fn matrix(t: [f64; TIDAL]) -> [[f64; 3]; 3] {
    [[t[0], t[3], t[4]], [t[3], t[1], t[5]], [t[4], t[5], t[2]]]
}

/// What a tidal kernel returns: acceleration, tensor, concentration.
pub type AccelTidal = ([f32; 3], [f32; TIDAL], f32);

/// `w0 / wt`, 1 where there is no weight.
#[inline(always)]
fn concentration(w0: f32, wt: f32) -> f32 {
    if wt > 0.0 {
        w0 / wt
    } else {
        1.0
    }
}

/// Acceleration (softening² `eps2`) and tidal tensor (smoothed by `h2` more) of a target at
/// `t` from every entry of the padded list `s`.
#[inline]
pub fn accel_tidal(t: [f32; 3], s: &SourceList, eps2: f32, h2: f32) -> AccelTidal {
    #[cfg(target_arch = "x86_64")]
    if super::kernel::has_avx2() {
        // SAFETY: the CPU supports AVX2 and FMA (checked just above).
        return unsafe { avx2::accel_tidal_avx2(t, s, eps2, h2) };
    }
    portable::accel_tidal_lanes(t, s, eps2, h2)
}

/// Where tidal tensors go, and each target's smoothing `h²` (the square of its cluster's
/// radius; zero for a single body), in the targets' order.
#[derive(Debug)]
pub struct TidalOut<'a> {
    /// Components per target, resized.
    pub out: &'a mut [Vec<f64>; TIDAL],
    /// Concentration per target (see the module docs), resized.
    pub concentration: &'a mut Vec<f64>,
    /// `h²` per target.
    pub smoothing2: &'a [f64],
    /// Per target, whether its tensor is wanted (`None`: every target's). A target whose
    /// tensor is not wanted runs the plain acceleration kernel (bit-identical, see above) and
    /// gets a zero tensor and concentration 1. The N-body engine wants none for a single
    /// body: its one member sits at its centre (up to the rounding of its offset) and its Φ
    /// restarts at every join, so the tensor moved nothing but that rounding; on the galaxy
    /// most bodies are single (80 % at k = 64).
    pub wanted: Option<&'a [bool]>,
}

impl TidalOut<'_> {
    /// Is the tensor of target `j` (in input order) wanted?
    #[inline]
    pub fn wants(wanted: Option<&[bool]>, j: usize) -> bool {
        wanted.is_none_or(|w| w[j])
    }
}

#[cfg(test)]
mod tests {
    use super::super::kernel::{accel, SourceList64};
    use super::portable::accel_tidal_lanes;
    use super::*;

    fn list(n: usize) -> SourceList {
        let mut s = SourceList::default();
        for j in 0..n {
            let f = j as f32;
            s.push(
                (f * 0.37).sin() * 3.0,
                (f * 0.91).cos() * 2.0,
                (f * 0.13).sin(),
                0.5 + (j % 5) as f32 * 0.1,
            );
        }
        s.pad();
        s
    }

    #[test]
    fn lane_and_simd_kernels_agree_with_the_scalar_reference() {
        let s = list(203);
        for t in [[0.1f32, 0.2, 0.3], [2.0, -1.0, 0.5], [-3.0, 2.5, -0.2]] {
            let (a0, t0, c0) = accel_tidal_scalar(t, &s, 1e-4, 0.01);
            let (a1, t1, c1) = accel_tidal_lanes(t, &s, 1e-4, 0.01);
            let (a2, t2, c2) = accel_tidal(t, &s, 1e-4, 0.01);
            assert!(c0 > 1.0 && (c0 - c1).abs() < 1e-4 * c0 && (c0 - c2).abs() < 1e-4 * c0);
            // With no smoothing the tensor is the derivative's (checked below in f64), and
            // the concentration is 1.
            let (_, t3, c3) = accel_tidal(t, &s, 1e-4, 0.0);
            assert_ne!(t2, t3);
            assert!((c3 - 1.0).abs() < 1e-5, "{c3}");
            let scale = t0.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            for c in 0..TIDAL {
                assert!((t0[c] - t1[c]).abs() <= 1e-4 * scale, "{c}: {t0:?} {t1:?}");
                assert!((t0[c] - t2[c]).abs() <= 1e-4 * scale, "{c}: {t0:?} {t2:?}");
            }
            for ax in 0..3 {
                assert!((a0[ax] - a1[ax]).abs() <= 1e-4 * a0[ax].abs().max(1e-3));
            }
            // The acceleration is the plain kernel's, bit for bit, in both builds.
            assert_eq!(a2, accel(t, &s, 1e-4));
            assert_eq!(a1, super::super::kernel::accel_lanes(t, &s, 1e-4));
        }
    }

    #[test]
    fn the_tensor_is_the_derivative_of_the_acceleration() {
        // Central differences of the f64 direct acceleration against the f64 tensor.
        let (x, y, z, m) = (
            vec![1.0, -0.5, 0.3, 2.0],
            vec![0.2, 0.8, -1.1, 0.1],
            vec![-0.3, 0.4, 0.9, -0.7],
            vec![1.0, 0.5, 2.0, 0.25],
        );
        let s = SourceList64::new([&x, &y, &z], &m);
        let eps2 = 0.01;
        let at = [0.1, -0.2, 0.05];
        let tt = matrix(tidal64(at, &s, eps2, 0.0).0);
        let h = 1e-5;
        for j in 0..3 {
            let (mut p, mut q) = (at, at);
            p[j] += h;
            q[j] -= h;
            let (ap, _) = super::super::kernel::accel_pot64_scalar(p, &s, eps2);
            let (aq, _) = super::super::kernel::accel_pot64_scalar(q, &s, eps2);
            for i in 0..3 {
                let fd = (ap[i] - aq[i]) / (2.0 * h);
                assert!((fd - tt[i][j]).abs() < 1e-5 * (1.0 + fd.abs()), "{i}{j}");
            }
        }
    }
}
