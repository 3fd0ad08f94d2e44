//! The AVX2 + FMA kernels, written with intrinsics (x86-64 only; the dispatchers in the
//! [parent module](super) call them after checking [`has_avx2`](super::has_avx2)). Each has a
//! portable twin in `portable.rs`, and the tests check that they agree.

use super::portable::hsum;
use super::{QuadList, SourceList, SourceList64, LANES, LANES64};
use std::arch::x86_64::*;

/// `1/sqrt(r2)` per lane from the hardware reciprocal square root (12 bits) and one Newton step
/// (about 23 bits), zero where `r2 <= 0`: a quarter of the cost of sqrt + div, and far below
/// Barnes-Hut's own error.
#[target_feature(enable = "avx2,fma")]
pub(crate) fn rsqrt_newton(r2: __m256) -> __m256 {
    let y = _mm256_rsqrt_ps(r2);
    let y = _mm256_mul_ps(
        y,
        _mm256_fnmadd_ps(
            _mm256_mul_ps(_mm256_set1_ps(0.5), r2),
            _mm256_mul_ps(y, y),
            _mm256_set1_ps(1.5),
        ),
    );
    _mm256_and_ps(y, _mm256_cmp_ps::<_CMP_GT_OQ>(r2, _mm256_setzero_ps()))
}

/// The lane kernel written with AVX2 intrinsics: LLVM's SLP vectoriser packs the portable
/// version across x/y/z instead of across sources (measured: 4 ns an interaction), so the one
/// loop that matters is spelled out. It differs from
/// [`accel_lanes`](super::portable::accel_lanes) only in how 1/r³ is rounded (reciprocal
/// square root and a Newton step instead of sqrt and div, fused multiply-adds).
#[target_feature(enable = "avx2,fma")]
pub(super) fn accel_avx2(t: [f32; 3], s: &SourceList, eps2: f32) -> [f32; 3] {
    debug_assert!(s.len().is_multiple_of(LANES));
    let (tx, ty, tz) = (
        _mm256_set1_ps(t[0]),
        _mm256_set1_ps(t[1]),
        _mm256_set1_ps(t[2]),
    );
    let (e2, zero) = (_mm256_set1_ps(eps2), _mm256_setzero_ps());
    let (mut ax, mut ay, mut az) = (zero, zero, zero);
    let n = s.len().min(s.x.len()).min(s.y.len()).min(s.z.len());
    let mut j = 0;
    while j + LANES <= n {
        // SAFETY: j + 8 <= n <= the length of every list array.
        let (x, y, z, m) = unsafe {
            (
                _mm256_loadu_ps(s.x.as_ptr().add(j)),
                _mm256_loadu_ps(s.y.as_ptr().add(j)),
                _mm256_loadu_ps(s.z.as_ptr().add(j)),
                _mm256_loadu_ps(s.m.as_ptr().add(j)),
            )
        };
        let (dx, dy, dz) = (
            _mm256_sub_ps(x, tx),
            _mm256_sub_ps(y, ty),
            _mm256_sub_ps(z, tz),
        );
        let r2 = _mm256_fmadd_ps(dz, dz, _mm256_fmadd_ps(dy, dy, _mm256_fmadd_ps(dx, dx, e2)));
        let y = rsqrt_newton(r2);
        let inv = _mm256_mul_ps(_mm256_mul_ps(y, y), y);
        let k = _mm256_mul_ps(m, inv);
        ax = _mm256_fmadd_ps(k, dx, ax);
        ay = _mm256_fmadd_ps(k, dy, ay);
        az = _mm256_fmadd_ps(k, dz, az);
        j += LANES;
    }
    let lanes = |v: __m256| {
        let mut o = [0.0f32; LANES];
        // SAFETY: `o` holds exactly 8 f32.
        unsafe { _mm256_storeu_ps(o.as_mut_ptr(), v) };
        o
    };
    [hsum(&lanes(ax)), hsum(&lanes(ay)), hsum(&lanes(az))]
}

/// [`accel_quad_scalar`](super::accel_quad_scalar) in AVX2 + FMA intrinsics (8 nodes a step;
/// reciprocal square root and one Newton step, as [`accel`](super::accel)).
#[target_feature(enable = "avx2,fma")]
pub(super) fn accel_quad_avx2(t: [f32; 3], s: &QuadList, eps2: f32) -> [f32; 3] {
    let (l, q) = (&s.mono, &s.q);
    let (tx, ty, tz) = (
        _mm256_set1_ps(t[0]),
        _mm256_set1_ps(t[1]),
        _mm256_set1_ps(t[2]),
    );
    let (e2, zero) = (_mm256_set1_ps(eps2), _mm256_setzero_ps());
    let five_halves = _mm256_set1_ps(2.5);
    let (mut ax, mut ay, mut az) = (zero, zero, zero);
    let n = q.iter().map(Vec::len).fold(s.len(), usize::min);
    let n = n.min(l.x.len()).min(l.y.len()).min(l.z.len());
    let mut j = 0;
    while j + LANES <= n {
        // SAFETY: j + 8 <= n <= the length of every list array.
        let ld = |v: &Vec<f32>| unsafe { _mm256_loadu_ps(v.as_ptr().add(j)) };
        let (dx, dy, dz) = (
            _mm256_sub_ps(ld(&l.x), tx),
            _mm256_sub_ps(ld(&l.y), ty),
            _mm256_sub_ps(ld(&l.z), tz),
        );
        let r2 = _mm256_fmadd_ps(dz, dz, _mm256_fmadd_ps(dy, dy, _mm256_fmadd_ps(dx, dx, e2)));
        let y = rsqrt_newton(r2);
        let inv2 = _mm256_mul_ps(y, y);
        let inv3 = _mm256_mul_ps(y, inv2);
        let inv5 = _mm256_mul_ps(inv3, inv2);
        let (qxx, qyy, qzz, qxy, qxz, qyz) = (
            ld(&q[0]),
            ld(&q[1]),
            ld(&q[2]),
            ld(&q[3]),
            ld(&q[4]),
            ld(&q[5]),
        );
        let qdx = _mm256_fmadd_ps(qxz, dz, _mm256_fmadd_ps(qxy, dy, _mm256_mul_ps(qxx, dx)));
        let qdy = _mm256_fmadd_ps(qyz, dz, _mm256_fmadd_ps(qyy, dy, _mm256_mul_ps(qxy, dx)));
        let qdz = _mm256_fmadd_ps(qzz, dz, _mm256_fmadd_ps(qyz, dy, _mm256_mul_ps(qxz, dx)));
        let dqd = _mm256_fmadd_ps(dz, qdz, _mm256_fmadd_ps(dy, qdy, _mm256_mul_ps(dx, qdx)));
        let k = _mm256_fmadd_ps(
            _mm256_mul_ps(five_halves, dqd),
            _mm256_mul_ps(inv5, inv2),
            _mm256_mul_ps(ld(&l.m), inv3),
        );
        ax = _mm256_fnmadd_ps(inv5, qdx, _mm256_fmadd_ps(k, dx, ax));
        ay = _mm256_fnmadd_ps(inv5, qdy, _mm256_fmadd_ps(k, dy, ay));
        az = _mm256_fnmadd_ps(inv5, qdz, _mm256_fmadd_ps(k, dz, az));
        j += LANES;
    }
    let lanes = |v: __m256| {
        let mut o = [0.0f32; LANES];
        // SAFETY: `o` holds exactly 8 f32.
        unsafe { _mm256_storeu_ps(o.as_mut_ptr(), v) };
        o
    };
    [hsum(&lanes(ax)), hsum(&lanes(ay)), hsum(&lanes(az))]
}

/// [`accel_pot64_lanes`](super::portable::accel_pot64_lanes) in AVX2 intrinsics (the portable loop
/// is packed across axes by the SLP vectoriser, as in the `f32` kernel). The same operations in the
/// same order, no FMA, correctly rounded sqrt and div: the same bits as the portable build
/// (tested).
#[target_feature(enable = "avx2")]
pub(super) fn accel_pot64_avx2(t: [f64; 3], s: &SourceList64, eps2: f64) -> ([f64; 3], f64) {
    let (tx, ty, tz) = (
        _mm256_set1_pd(t[0]),
        _mm256_set1_pd(t[1]),
        _mm256_set1_pd(t[2]),
    );
    let (e2, one, zero) = (
        _mm256_set1_pd(eps2),
        _mm256_set1_pd(1.0),
        _mm256_setzero_pd(),
    );
    let (mut ax, mut ay, mut az, mut p) = (zero, zero, zero, zero);
    let n = s.m.len().min(s.x.len()).min(s.y.len()).min(s.z.len());
    let mut j = 0;
    while j + LANES64 <= n {
        // SAFETY: j + 4 <= n <= the length of every list array.
        let (x, y, z, m) = unsafe {
            (
                _mm256_loadu_pd(s.x.as_ptr().add(j)),
                _mm256_loadu_pd(s.y.as_ptr().add(j)),
                _mm256_loadu_pd(s.z.as_ptr().add(j)),
                _mm256_loadu_pd(s.m.as_ptr().add(j)),
            )
        };
        let (dx, dy, dz) = (
            _mm256_sub_pd(x, tx),
            _mm256_sub_pd(y, ty),
            _mm256_sub_pd(z, tz),
        );
        let r2 = _mm256_add_pd(
            _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy)),
                _mm256_mul_pd(dz, dz),
            ),
            e2,
        );
        let inv = _mm256_div_pd(one, _mm256_sqrt_pd(r2));
        let inv = _mm256_and_pd(inv, _mm256_cmp_pd::<_CMP_GT_OQ>(r2, zero));
        let mi = _mm256_mul_pd(m, inv);
        let k = _mm256_mul_pd(_mm256_mul_pd(mi, inv), inv);
        ax = _mm256_add_pd(ax, _mm256_mul_pd(k, dx));
        ay = _mm256_add_pd(ay, _mm256_mul_pd(k, dy));
        az = _mm256_add_pd(az, _mm256_mul_pd(k, dz));
        p = _mm256_sub_pd(p, mi);
        j += LANES64;
    }
    let lanes = |v: __m256d| {
        let mut o = [0.0f64; LANES64];
        // SAFETY: `o` holds exactly 4 f64.
        unsafe { _mm256_storeu_pd(o.as_mut_ptr(), v) };
        o
    };
    let h = |v: [f64; 4]| (v[0] + v[2]) + (v[1] + v[3]);
    ([h(lanes(ax)), h(lanes(ay)), h(lanes(az))], h(lanes(p)))
}
