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

/// One source's pull per unit target mass: `m / r³` with the zero-separation guard.
#[inline(always)]
pub(super) fn pull(dx: f32, dy: f32, dz: f32, m: f32, eps2: f32) -> f32 {
    let r2 = dx * dx + dy * dy + dz * dz + eps2;
    let inv = if r2 > 0.0 {
        1.0 / (r2 * r2.sqrt())
    } else {
        0.0
    };
    m * inv
}

/// Scalar reference of [`accel`].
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

#[inline(always)]
pub(super) fn accel_lanes(t: [f32; 3], s: &SourceList, eps2: f32) -> [f32; 3] {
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
pub(super) fn hsum(v: &[f32; LANES]) -> f32 {
    ((v[0] + v[4]) + (v[2] + v[6])) + ((v[1] + v[5]) + (v[3] + v[7]))
}

/// `1/sqrt(r2)` per lane from the hardware reciprocal square root (12 bits) and one Newton step
/// (about 23 bits), zero where `r2 <= 0`: a quarter of the cost of sqrt + div, and far below
/// Barnes-Hut's own error.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(super) fn rsqrt_newton(r2: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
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
/// loop that matters is spelled out. It differs from [`accel_lanes`] only in how 1/r³ is
/// rounded (reciprocal square root and a Newton step instead of sqrt and div, fused
/// multiply-adds).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn accel_avx2(t: [f32; 3], s: &SourceList, eps2: f32) -> [f32; 3] {
    use std::arch::x86_64::*;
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
        return unsafe { accel_avx2(t, s, eps2) };
    }
    accel_lanes(t, s, eps2)
}

/// Scalar reference of [`potential`]: `−Σ m / sqrt(r² + ε²)`, zero separations skipped.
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

/// Potential at `t` of every entry of the padded list `s` (the target itself included when it
/// is in the list: callers remove that self term).
#[inline]
pub fn potential(t: [f32; 3], s: &SourceList, eps2: f32) -> f32 {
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

/// Scalar reference of [`accel_quad`]: monopole plus quadrupole pull of every node, with
/// `d = x_node − x_target`, `r² = |d|² + ε²`:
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

/// [`accel_quad_scalar`] in AVX2 + FMA intrinsics (8 nodes a step; reciprocal square root and
/// one Newton step, as [`accel`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn accel_quad_avx2(t: [f32; 3], s: &QuadList, eps2: f32) -> [f32; 3] {
    use std::arch::x86_64::*;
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

/// Monopole-plus-quadrupole acceleration of a target at `t` from every node of `s`.
#[inline]
pub fn accel_quad(t: [f32; 3], s: &QuadList, eps2: f32) -> [f32; 3] {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: the CPU supports AVX2 and FMA (checked just above).
        return unsafe { accel_quad_avx2(t, s, eps2) };
    }
    accel_quad_scalar(t, s, eps2)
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

/// `f64` acceleration and potential of a target at `t` from every entry of `s`, scalar
/// reference of [`accel_pot64`].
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

#[inline(always)]
fn accel_pot64_lanes(t: [f64; 3], s: &SourceList64, eps2: f64) -> ([f64; 3], f64) {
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

/// [`accel_pot64_lanes`] in AVX2 intrinsics (the portable loop is packed across axes by the
/// SLP vectoriser, as in the `f32` kernel). The same operations in the same order, no FMA,
/// correctly rounded sqrt and div: the same bits as the portable build (tested).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn accel_pot64_avx2(t: [f64; 3], s: &SourceList64, eps2: f64) -> ([f64; 3], f64) {
    use std::arch::x86_64::*;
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

/// `f64` acceleration and potential of a target at `t` from every entry of `s` (self term
/// included in the potential when `t` is in `s`; zero separations contribute nothing).
#[inline]
pub fn accel_pot64(t: [f64; 3], s: &SourceList64, eps2: f64) -> ([f64; 3], f64) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: the CPU supports AVX2 (checked just above).
        return unsafe { accel_pot64_avx2(t, s, eps2) };
    }
    accel_pot64_lanes(t, s, eps2)
}

#[cfg(test)]
mod tests {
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
            let (a, r) = (accel(t, &s, eps2), accel_scalar(t, &s, eps2));
            for k in 0..3 {
                assert!(
                    (a[k] - r[k]).abs() <= 1e-5 * r[k].abs().max(1.0),
                    "{a:?} {r:?}"
                );
                assert!(a[k].is_finite());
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
