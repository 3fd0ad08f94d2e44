//! The AVX2 + FMA tidal kernel, written with intrinsics (x86-64 only; [`accel_tidal`]
//! calls it after checking [`has_avx2`](super::super::kernel::has_avx2)).
//!
//! [`accel_tidal`]: super::accel_tidal

use super::super::kernel::{hsum, rsqrt_newton, SourceList, LANES};
use super::{concentration, AccelTidal, TIDAL};
use std::arch::x86_64::*;

/// [`accel_tidal_lanes`](super::portable::accel_tidal_lanes) in AVX2 intrinsics, the
/// acceleration's operations exactly as in the plain kernel's AVX2 build (so its bits are the
/// same) and the tensor's after them.
#[target_feature(enable = "avx2,fma")]
pub(super) fn accel_tidal_avx2(t: [f32; 3], s: &SourceList, eps2: f32, h2: f32) -> AccelTidal {
    debug_assert!(s.len().is_multiple_of(LANES));
    let (tx, ty, tz) = (
        _mm256_set1_ps(t[0]),
        _mm256_set1_ps(t[1]),
        _mm256_set1_ps(t[2]),
    );
    let (e2, zero, three, hh) = (
        _mm256_set1_ps(eps2),
        _mm256_setzero_ps(),
        _mm256_set1_ps(3.0),
        _mm256_set1_ps(h2),
    );
    let (mut ax, mut ay, mut az, mut w) = (zero, zero, zero, zero);
    let (mut w0, mut wc) = (zero, zero);
    let mut tt = [zero; TIDAL];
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
        let inv = rsqrt_newton(r2);
        let inv2 = _mm256_mul_ps(inv, inv);
        let k = _mm256_mul_ps(m, _mm256_mul_ps(inv2, inv));
        ax = _mm256_fmadd_ps(k, dx, ax);
        ay = _mm256_fmadd_ps(k, dy, ay);
        az = _mm256_fmadd_ps(k, dz, az);
        let it = rsqrt_newton(_mm256_add_ps(r2, hh));
        let it2 = _mm256_mul_ps(it, it);
        let kt = _mm256_mul_ps(m, _mm256_mul_ps(it2, it));
        w = _mm256_add_ps(w, kt);
        // The concentration leaves out the target itself (zero separation: r2 = ε² exactly).
        let other = _mm256_cmp_ps::<_CMP_GT_OQ>(r2, e2);
        w0 = _mm256_add_ps(w0, _mm256_and_ps(k, other));
        wc = _mm256_add_ps(wc, _mm256_and_ps(kt, other));
        let q = _mm256_mul_ps(_mm256_mul_ps(three, kt), it2);
        let (qx, qy) = (_mm256_mul_ps(q, dx), _mm256_mul_ps(q, dy));
        tt[0] = _mm256_fmadd_ps(qx, dx, tt[0]);
        tt[1] = _mm256_fmadd_ps(qy, dy, tt[1]);
        tt[2] = _mm256_fmadd_ps(_mm256_mul_ps(q, dz), dz, tt[2]);
        tt[3] = _mm256_fmadd_ps(qx, dy, tt[3]);
        tt[4] = _mm256_fmadd_ps(qx, dz, tt[4]);
        tt[5] = _mm256_fmadd_ps(qy, dz, tt[5]);
        j += LANES;
    }
    let lanes = |v: __m256| {
        let mut o = [0.0f32; LANES];
        // SAFETY: `o` holds exactly 8 f32.
        unsafe { _mm256_storeu_ps(o.as_mut_ptr(), v) };
        hsum(&o)
    };
    let wsum = lanes(w);
    let mut out = tt.map(lanes);
    for c in &mut out[..3] {
        *c -= wsum;
    }
    (
        [lanes(ax), lanes(ay), lanes(az)],
        out,
        concentration(lanes(w0), lanes(wc)),
    )
}
