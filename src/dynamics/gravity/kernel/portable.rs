//! The portable kernels: the scalar references (`*_scalar`, one source at a time) and the lane
//! kernels (sources in chunks of [`LANES`], one partial sum per lane) that run where AVX2 is
//! missing (the potential's everywhere). See the [module docs](super) for why the lanes are
//! shaped as they are.

use super::{QuadList, SourceList, SourceList64, LANES, LANES64};

/// One source's pull per unit target mass: `m / r³` with the zero-separation guard.
#[inline(always)]
pub(crate) fn pull(dx: f32, dy: f32, dz: f32, m: f32, eps2: f32) -> f32 {
    let r2 = dx * dx + dy * dy + dz * dz + eps2;
    let inv = if r2 > 0.0 {
        1.0 / (r2 * r2.sqrt())
    } else {
        0.0
    };
    m * inv
}

/// Scalar reference of [`accel`](super::accel).
pub fn accel_scalar(t: [f32; 3], s: &SourceList, eps2: f32) -> [f32; 3] {
    let mut a = [0.0f32; 3];
    for j in 0..s.len() {
        let (dx, dy, dz) = (s.x[j] - t[0], s.y[j] - t[1], s.z[j] - t[2]);
        let k = pull(dx, dy, dz, s.m[j], eps2);
        a[0] += k * dx;
        a[1] += k * dy;
        a[2] += k * dz;
    }
    a
}

/// The lane kernel of [`accel`](super::accel).
#[inline(always)]
pub(crate) fn accel_lanes(t: [f32; 3], s: &SourceList, eps2: f32) -> [f32; 3] {
    debug_assert!(s.len().is_multiple_of(LANES));
    let mut ax = [0.0f32; LANES];
    let mut ay = [0.0f32; LANES];
    let mut az = [0.0f32; LANES];
    // Fixed-size array chunks (the length is in the type), one accumulator per lane: the loop
    // body is straight-line code over 8 lanes, which LLVM turns into one packed op per line
    // (8 sources per sqrt/div pair in a ymm register).
    let (x, _) = s.x.as_chunks::<LANES>();
    let (y, _) = s.y.as_chunks::<LANES>();
    let (z, _) = s.z.as_chunks::<LANES>();
    let (m, _) = s.m.as_chunks::<LANES>();
    for j in 0..m.len() {
        let (x, y, z, m) = (&x[j], &y[j], &z[j], &m[j]);
        for l in 0..LANES {
            let (dx, dy, dz) = (x[l] - t[0], y[l] - t[1], z[l] - t[2]);
            let k = pull(dx, dy, dz, m[l], eps2);
            ax[l] += k * dx;
            ay[l] += k * dy;
            az[l] += k * dz;
        }
    }
    [hsum(&ax), hsum(&ay), hsum(&az)]
}

/// Lane sums added pairwise in a fixed order.
#[inline(always)]
pub(crate) fn hsum(v: &[f32; LANES]) -> f32 {
    ((v[0] + v[4]) + (v[2] + v[6])) + ((v[1] + v[5]) + (v[3] + v[7]))
}

/// Scalar reference of [`potential`](super::potential): `−Σ m / sqrt(r² + ε²)`, zero separations
/// skipped.
pub fn potential_scalar(t: [f32; 3], s: &SourceList, eps2: f32) -> f32 {
    let mut p = 0.0f32;
    for j in 0..s.len() {
        let (dx, dy, dz) = (s.x[j] - t[0], s.y[j] - t[1], s.z[j] - t[2]);
        let r2 = dx * dx + dy * dy + dz * dz + eps2;
        if r2 > 0.0 {
            p -= s.m[j] / r2.sqrt();
        }
    }
    p
}

/// The lane kernel of [`potential`](super::potential): no AVX2 build (it runs once a target
/// per group, outside the hot loop), and `sqrt` and `/` round the same in every build.
#[inline(always)]
pub(super) fn potential_lanes(t: [f32; 3], s: &SourceList, eps2: f32) -> f32 {
    let mut p = [0.0f32; LANES];
    for (((x, y), z), m) in
        s.x.chunks_exact(LANES)
            .zip(s.y.chunks_exact(LANES))
            .zip(s.z.chunks_exact(LANES))
            .zip(s.m.chunks_exact(LANES))
    {
        for l in 0..LANES {
            let (dx, dy, dz) = (x[l] - t[0], y[l] - t[1], z[l] - t[2]);
            let r2 = dx * dx + dy * dy + dz * dz + eps2;
            let inv = if r2 > 0.0 { 1.0 / r2.sqrt() } else { 0.0 };
            p[l] -= m[l] * inv;
        }
    }
    hsum(&p)
}

/// Scalar reference of [`accel_quad`](super::accel_quad): monopole plus quadrupole pull of
/// every node, with `d = x_node − x_target`, `r² = |d|² + ε²`:
/// `a = (m/r³ + 5/2 · dᵀQd / r⁷) d − Q d / r⁵`.
// Ten parallel arrays indexed by one `j` are the clearest form of a reference kernel.
#[allow(clippy::needless_range_loop)]
pub fn accel_quad_scalar(t: [f32; 3], s: &QuadList, eps2: f32) -> [f32; 3] {
    let mut a = [0.0f32; 3];
    let (l, q) = (&s.mono, &s.q);
    for j in 0..s.len() {
        let d = [l.x[j] - t[0], l.y[j] - t[1], l.z[j] - t[2]];
        let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + eps2;
        if r2 <= 0.0 {
            continue;
        }
        let inv = 1.0 / r2.sqrt();
        let inv2 = inv * inv;
        let inv3 = inv * inv2;
        let inv5 = inv3 * inv2;
        let qd = [
            q[0][j] * d[0] + q[3][j] * d[1] + q[4][j] * d[2],
            q[3][j] * d[0] + q[1][j] * d[1] + q[5][j] * d[2],
            q[4][j] * d[0] + q[5][j] * d[1] + q[2][j] * d[2],
        ];
        let dqd = d[0] * qd[0] + d[1] * qd[1] + d[2] * qd[2];
        let k = l.m[j] * inv3 + 2.5 * dqd * inv5 * inv2;
        for ax in 0..3 {
            a[ax] += k * d[ax] - inv5 * qd[ax];
        }
    }
    a
}

/// `f64` acceleration and potential of a target at `t` from every entry of `s`, scalar
/// reference of [`accel_pot64`](super::accel_pot64).
pub fn accel_pot64_scalar(t: [f64; 3], s: &SourceList64, eps2: f64) -> ([f64; 3], f64) {
    let (mut a, mut p) = ([0.0f64; 3], 0.0f64);
    for j in 0..s.m.len() {
        let (dx, dy, dz) = (s.x[j] - t[0], s.y[j] - t[1], s.z[j] - t[2]);
        let r2 = dx * dx + dy * dy + dz * dz + eps2;
        if r2 > 0.0 {
            let inv = 1.0 / r2.sqrt();
            let k = s.m[j] * inv * inv * inv;
            a[0] += k * dx;
            a[1] += k * dy;
            a[2] += k * dz;
            p -= s.m[j] * inv;
        }
    }
    (a, p)
}

/// The lane kernel of [`accel_pot64`](super::accel_pot64).
#[inline(always)]
pub(super) fn accel_pot64_lanes(t: [f64; 3], s: &SourceList64, eps2: f64) -> ([f64; 3], f64) {
    let mut ax = [0.0f64; LANES64];
    let mut ay = [0.0f64; LANES64];
    let mut az = [0.0f64; LANES64];
    let mut p = [0.0f64; LANES64];
    // The same lane shape as the f32 kernel; one sqrt and one division per source, shared by
    // the force and the potential.
    for (((x, y), z), m) in
        s.x.chunks_exact(LANES64)
            .zip(s.y.chunks_exact(LANES64))
            .zip(s.z.chunks_exact(LANES64))
            .zip(s.m.chunks_exact(LANES64))
    {
        for l in 0..LANES64 {
            let (dx, dy, dz) = (x[l] - t[0], y[l] - t[1], z[l] - t[2]);
            let r2 = dx * dx + dy * dy + dz * dz + eps2;
            let inv = if r2 > 0.0 { 1.0 / r2.sqrt() } else { 0.0 };
            let mi = m[l] * inv;
            let k = mi * inv * inv;
            ax[l] += k * dx;
            ay[l] += k * dy;
            az[l] += k * dz;
            p[l] -= mi;
        }
    }
    let h = |v: [f64; 4]| (v[0] + v[2]) + (v[1] + v[3]);
    ([h(ax), h(ay), h(az)], h(p))
}
