//! The portable tidal kernels: the scalar references (`f32` and the `f64` direct sum) and the
//! lane kernel that runs where AVX2 is missing. See the [module docs](super).

use super::super::kernel::{hsum, pull, SourceList, SourceList64, LANES};
use super::{concentration, AccelTidal, TIDAL};

/// Scalar reference of [`accel_tidal`](super::accel_tidal).
pub fn accel_tidal_scalar(t: [f32; 3], s: &SourceList, eps2: f32, h2: f32) -> AccelTidal {
    let (mut a, mut tt, mut w) = ([0.0f32; 3], [0.0f32; TIDAL], 0.0f32);
    let (mut w0, mut wc) = (0.0f32, 0.0f32);
    for j in 0..s.len() {
        let d = [s.x[j] - t[0], s.y[j] - t[1], s.z[j] - t[2]];
        let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + eps2;
        if r2 <= 0.0 {
            continue;
        }
        let y = 1.0 / r2.sqrt();
        let k = s.m[j] * y * y * y;
        for ax in 0..3 {
            a[ax] += k * d[ax];
        }
        let yt = 1.0 / (r2 + h2).sqrt();
        let kt = s.m[j] * yt * yt * yt;
        let q = 3.0 * kt * yt * yt;
        w += kt;
        if r2 > eps2 {
            w0 += k;
            wc += kt;
        }
        add_outer(&mut tt, q, d);
    }
    for c in &mut tt[..3] {
        *c -= w;
    }
    (a, tt, concentration(w0, wc))
}

/// `tt += q·d dᵀ` in storage order (xx, yy, zz, xy, xz, yz).
#[inline(always)]
fn add_outer<T>(tt: &mut [T; TIDAL], q: T, d: [T; 3])
where
    T: Copy + std::ops::Mul<Output = T> + std::ops::AddAssign,
{
    for (c, (i, j)) in [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]
        .into_iter()
        .enumerate()
    {
        tt[c] += q * d[i] * d[j];
    }
}

/// The lane kernel of [`accel_tidal`](super::accel_tidal).
#[inline(always)]
pub(super) fn accel_tidal_lanes(t: [f32; 3], s: &SourceList, eps2: f32, h2: f32) -> AccelTidal {
    debug_assert!(s.len().is_multiple_of(LANES));
    let mut acc = [[0.0f32; LANES]; 3];
    let mut tt = [[0.0f32; LANES]; TIDAL];
    let mut w = [0.0f32; LANES];
    let mut w0 = [0.0f32; LANES];
    let mut wc = [0.0f32; LANES];
    let (x, _) = s.x.as_chunks::<LANES>();
    let (y, _) = s.y.as_chunks::<LANES>();
    let (z, _) = s.z.as_chunks::<LANES>();
    let (m, _) = s.m.as_chunks::<LANES>();
    for j in 0..m.len() {
        let (x, y, z, m) = (&x[j], &y[j], &z[j], &m[j]);
        for l in 0..LANES {
            let d = [x[l] - t[0], y[l] - t[1], z[l] - t[2]];
            // The plain kernel's pull (so the acceleration has its bits); the tensor's weights
            // with the cluster's smoothing.
            let k = pull(d[0], d[1], d[2], m[l], eps2);
            for ax in 0..3 {
                acc[ax][l] += k * d[ax];
            }
            let kt = pull(d[0], d[1], d[2], m[l], eps2 + h2);
            let dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            let r2 = dd + eps2 + h2;
            let q = if r2 > 0.0 { 3.0 * kt / r2 } else { 0.0 };
            w[l] += kt;
            let other = if dd > 0.0 { 1.0 } else { 0.0 };
            w0[l] += other * k;
            wc[l] += other * kt;
            tt[0][l] += q * d[0] * d[0];
            tt[1][l] += q * d[1] * d[1];
            tt[2][l] += q * d[2] * d[2];
            tt[3][l] += q * d[0] * d[1];
            tt[4][l] += q * d[0] * d[2];
            tt[5][l] += q * d[1] * d[2];
        }
    }
    let w = hsum(&w);
    let mut out = tt.map(|v| hsum(&v));
    for c in &mut out[..3] {
        *c -= w;
    }
    (
        acc.map(|v| hsum(&v)),
        out,
        concentration(hsum(&w0), hsum(&wc)),
    )
}

/// `f64` tidal tensor at `t` from every entry of `s` with softening² `eps2` and smoothing
/// `h2`, and the concentration (direct summation; zero separations contribute nothing).
/// Scalar: direct summation serves small systems and tests.
pub fn tidal64(t: [f64; 3], s: &SourceList64, eps2: f64, h2: f64) -> ([f64; TIDAL], f64) {
    let (mut tt, mut w, mut w0, mut wc) = ([0.0f64; TIDAL], 0.0f64, 0.0f64, 0.0f64);
    for j in 0..s.m.len() {
        let d = [s.x[j] - t[0], s.y[j] - t[1], s.z[j] - t[2]];
        let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + eps2;
        if r2 <= 0.0 || s.m[j] == 0.0 {
            continue;
        }
        let y = 1.0 / (r2 + h2).sqrt();
        let k = s.m[j] * y * y * y;
        let q = 3.0 * k * y * y;
        w += k;
        if r2 > eps2 {
            w0 += s.m[j] / (r2 * r2.sqrt());
            wc += k;
        }
        add_outer(&mut tt, q, d);
    }
    for c in &mut tt[..3] {
        *c -= w;
    }
    (tt, if wc > 0.0 { w0 / wc } else { 1.0 })
}
