//! The near field's SIMD kernels: members against a cluster's padded perturbers, two a pass
//! (pulls and reactions), and the perturbers' tidal tensor at the centre. Each has a scalar
//! reference beside its AVX2 build, dispatched at run time, and a test that they agree.

/// Lanes of the pair kernel: perturbers are padded to a multiple with massless ones.
pub(super) const PAIR_LANES: usize = 8;

/// One member against the perturbers, all relative to the cluster's centre, in `f32` (the
/// residual is a difference of pulls at points a few cluster radii from the sources, so single
/// precision costs ~1e-6 of it): returns `Σ_k m_k w_k d_k` (`d_k` from the member at `q` to
/// perturber `k`, `w_k = 1/(|d_k|² + ε²)^{3/2}`) and subtracts `m_i w_k d_k` from perturber
/// `k`'s reaction. Lane accumulators so that the loop packs into SIMD lanes (`vectorised`
/// compiles it for AVX2 where the CPU has it).
/// The scalar reference of the pair kernel (and its fallback off AVX2): see [`member_pairs2`].
/// Indexed by lane on purpose: the accumulators mirror the SIMD kernel's lanes.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn member_pairs_scalar(
    q: [f32; 3],
    mi: f32,
    eps2: f32,
    p: [&[f32]; 3],
    pm: &[f32],
    react: [&mut [f32]; 3],
) -> [f64; 3] {
    let n = pm.len();
    debug_assert!(
        n.is_multiple_of(PAIR_LANES),
        "perturbers are padded to whole lanes"
    );
    let (px, py, pz) = (&p[0][..n], &p[1][..n], &p[2][..n]);
    let [rx, ry, rz] = react;
    let (rx, ry, rz) = (&mut rx[..n], &mut ry[..n], &mut rz[..n]);
    let mut acc = [[0.0f32; PAIR_LANES]; 3];
    for k0 in (0..n).step_by(PAIR_LANES) {
        for l in 0..PAIR_LANES {
            let k = k0 + l;
            let (dx, dy, dz) = (px[k] - q[0], py[k] - q[1], pz[k] - q[2]);
            let s = dx * dx + dy * dy + dz * dz + eps2;
            // A source at the member itself (no softening) pulls nothing.
            let w = if s > 0.0 { 1.0 / (s * s.sqrt()) } else { 0.0 };
            let (mw, iw) = (pm[k] * w, mi * w);
            acc[0][l] += mw * dx;
            acc[1][l] += mw * dy;
            acc[2][l] += mw * dz;
            rx[k] -= iw * dx;
            ry[k] -= iw * dy;
            rz[k] -= iw * dz;
        }
    }
    acc.map(|lanes| lanes.iter().map(|&x| f64::from(x)).sum())
}

/// The pair kernel, one member against the padded perturbers: with AVX2, [`member_pairs2`]
/// with a massless second member at the same place, whose reactions are zero (`r − 0·w·d` is
/// `r` wherever the member's own weight `w` is finite; where it is not, the member's own
/// reaction already is not), so that one SIMD kernel serves both (LLVM packs the scalar loop
/// across x, y, z, not across perturbers: measured 7 ns a pair, so the lanes are written by
/// hand); else [`member_pairs_scalar`].
pub(super) fn member_pairs(
    q: [f32; 3],
    mi: f32,
    eps2: f32,
    p: [&[f32]; 3],
    pm: &[f32],
    react: [&mut [f32]; 3],
) -> [f64; 3] {
    #[cfg(target_arch = "x86_64")]
    if crate::dynamics::gravity::kernel::has_avx2() {
        return member_pairs2([q, q], [mi, 0.0], eps2, p, pm, react)[0];
    }
    member_pairs_scalar(q, mi, eps2, p, pm, react)
}

/// Two members against the perturbers: [`member_pairs_scalar`]'s sums for `q[0]` then for
/// `q[1]` (each member's lanes summed as alone, and each perturber's reaction taking the first
/// member's term, then the second's, so a pair gives what one member after the other gives,
/// bit for bit), in one pass over the perturbers: each perturber loaded once for both, two
/// independent accumulator chains (one member a pass was bound by the chain's latency and the
/// call's fixed cost, with ~50–100 perturbers a member). The AVX2 build where the CPU has it,
/// else the scalar reference twice.
pub(super) fn member_pairs2(
    q: [[f32; 3]; 2],
    mi: [f32; 2],
    eps2: f32,
    p: [&[f32]; 3],
    pm: &[f32],
    react: [&mut [f32]; 3],
) -> [[f64; 3]; 2] {
    #[cfg(target_arch = "x86_64")]
    if crate::dynamics::gravity::kernel::has_avx2() {
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        return unsafe { member_pairs2_avx2(q, mi, eps2, p, pm, react) };
    }
    let [rx, ry, rz] = react;
    let a = member_pairs_scalar(q[0], mi[0], eps2, p, pm, [&mut *rx, &mut *ry, &mut *rz]);
    let b = member_pairs_scalar(q[1], mi[1], eps2, p, pm, [rx, ry, rz]);
    [a, b]
}

/// [`member_pairs2`] in AVX2 intrinsics: eight perturbers a lane vector, fused multiply-adds,
/// and `1/s^{3/2}` from the reciprocal square root estimate and a Newton step (12 bits, then
/// ~23: a third of sqrt and div's cost, the error ~1e-7 of a residual); zero where `s = 0` (a
/// source at the member, no softening: it pulls nothing).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn member_pairs2_avx2(
    q: [[f32; 3]; 2],
    mi: [f32; 2],
    eps2: f32,
    p: [&[f32]; 3],
    pm: &[f32],
    react: [&mut [f32]; 3],
) -> [[f64; 3]; 2] {
    use std::arch::x86_64::*;
    let n = pm
        .len()
        .min(p[0].len())
        .min(p[1].len())
        .min(p[2].len())
        .min(react[0].len())
        .min(react[1].len())
        .min(react[2].len());
    let [rx, ry, rz] = react;
    let qv = q.map(|q| q.map(|x| _mm256_set1_ps(x)));
    let m_i = mi.map(|m| _mm256_set1_ps(m));
    let (e2, half, three_halves) = (
        _mm256_set1_ps(eps2),
        _mm256_set1_ps(0.5),
        _mm256_set1_ps(1.5),
    );
    let zero = _mm256_setzero_ps();
    let mut acc = [[zero; 3]; 2];
    let mut k = 0;
    while k + PAIR_LANES <= n {
        // SAFETY: k + 8 <= n <= the length of every array read and written.
        unsafe {
            let src = [
                _mm256_loadu_ps(p[0].as_ptr().add(k)),
                _mm256_loadu_ps(p[1].as_ptr().add(k)),
                _mm256_loadu_ps(p[2].as_ptr().add(k)),
            ];
            let m = _mm256_loadu_ps(pm.as_ptr().add(k));
            let ptr = [
                rx.as_mut_ptr().add(k),
                ry.as_mut_ptr().add(k),
                rz.as_mut_ptr().add(k),
            ];
            let mut r = ptr.map(|p| _mm256_loadu_ps(p));
            for j in 0..2 {
                let d = [0, 1, 2].map(|a| _mm256_sub_ps(src[a], qv[j][a]));
                let s = _mm256_fmadd_ps(
                    d[2],
                    d[2],
                    _mm256_fmadd_ps(d[1], d[1], _mm256_fmadd_ps(d[0], d[0], e2)),
                );
                let y = _mm256_rsqrt_ps(s);
                let y = _mm256_mul_ps(
                    y,
                    _mm256_fnmadd_ps(_mm256_mul_ps(half, s), _mm256_mul_ps(y, y), three_halves),
                );
                let w = _mm256_and_ps(
                    _mm256_mul_ps(_mm256_mul_ps(y, y), y),
                    _mm256_cmp_ps::<_CMP_GT_OQ>(s, zero),
                );
                let mw = _mm256_mul_ps(m, w);
                let iw = _mm256_mul_ps(m_i[j], w);
                for a in 0..3 {
                    acc[j][a] = _mm256_fmadd_ps(mw, d[a], acc[j][a]);
                    r[a] = _mm256_fnmadd_ps(iw, d[a], r[a]);
                }
            }
            for a in 0..3 {
                _mm256_storeu_ps(ptr[a], r[a]);
            }
        }
        k += PAIR_LANES;
    }
    let sum = |v: __m256| {
        let mut o = [0.0f32; PAIR_LANES];
        // SAFETY: `o` holds exactly 8 f32.
        unsafe { _mm256_storeu_ps(o.as_mut_ptr(), v) };
        o.iter().map(|&x| f64::from(x)).sum::<f64>()
    };
    acc.map(|a| a.map(sum))
}

/// The tidal tensor `Σ m (3 d dᵀ / s^{5/2} − I / s^{3/2})`, `s = |d|² + h2` (softening² plus
/// the cluster's smoothing), of the padded perturbers at `p` (relative to the centre): the
/// AVX2 build where the CPU has it, else [`centre_tidal_scalar`]. Components xx, yy, zz, xy,
/// xz, yz.
pub(super) fn centre_tidal(p: [&[f32]; 3], pm: &[f32], h2: f32) -> [f64; 6] {
    #[cfg(target_arch = "x86_64")]
    if crate::dynamics::gravity::kernel::has_avx2() {
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        return unsafe { centre_tidal_avx2(p, pm, h2) };
    }
    centre_tidal_scalar(p, pm, h2)
}

/// The scalar reference of [`centre_tidal`].
fn centre_tidal_scalar(p: [&[f32]; 3], pm: &[f32], h2: f32) -> [f64; 6] {
    let mut t = [0.0f64; 6];
    for k in 0..pm.len() {
        let d = [p[0][k], p[1][k], p[2][k]];
        let s = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + h2;
        let w3 = pm[k] / (s * s.sqrt());
        let w5 = 3.0 * w3 / s;
        let terms = [
            w5 * d[0] * d[0] - w3,
            w5 * d[1] * d[1] - w3,
            w5 * d[2] * d[2] - w3,
            w5 * d[0] * d[1],
            w5 * d[0] * d[2],
            w5 * d[1] * d[2],
        ];
        for (acc, x) in t.iter_mut().zip(terms) {
            *acc += f64::from(x);
        }
    }
    t
}

/// [`centre_tidal_scalar`] in AVX2 intrinsics, eight perturbers a lane vector.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn centre_tidal_avx2(p: [&[f32]; 3], pm: &[f32], h2: f32) -> [f64; 6] {
    use std::arch::x86_64::*;
    let n = pm.len().min(p[0].len()).min(p[1].len()).min(p[2].len());
    let (e2, three) = (_mm256_set1_ps(h2), _mm256_set1_ps(3.0));
    let mut acc = [_mm256_setzero_ps(); 6];
    let mut k = 0;
    while k + PAIR_LANES <= n {
        // SAFETY: k + 8 <= n <= the length of every array read.
        let (dx, dy, dz, m) = unsafe {
            (
                _mm256_loadu_ps(p[0].as_ptr().add(k)),
                _mm256_loadu_ps(p[1].as_ptr().add(k)),
                _mm256_loadu_ps(p[2].as_ptr().add(k)),
                _mm256_loadu_ps(pm.as_ptr().add(k)),
            )
        };
        let s = _mm256_fmadd_ps(dz, dz, _mm256_fmadd_ps(dy, dy, _mm256_fmadd_ps(dx, dx, e2)));
        let w3 = _mm256_div_ps(m, _mm256_mul_ps(s, _mm256_sqrt_ps(s)));
        let w5 = _mm256_div_ps(_mm256_mul_ps(three, w3), s);
        acc[0] = _mm256_add_ps(acc[0], _mm256_fmsub_ps(_mm256_mul_ps(w5, dx), dx, w3));
        acc[1] = _mm256_add_ps(acc[1], _mm256_fmsub_ps(_mm256_mul_ps(w5, dy), dy, w3));
        acc[2] = _mm256_add_ps(acc[2], _mm256_fmsub_ps(_mm256_mul_ps(w5, dz), dz, w3));
        acc[3] = _mm256_fmadd_ps(_mm256_mul_ps(w5, dx), dy, acc[3]);
        acc[4] = _mm256_fmadd_ps(_mm256_mul_ps(w5, dx), dz, acc[4]);
        acc[5] = _mm256_fmadd_ps(_mm256_mul_ps(w5, dy), dz, acc[5]);
        k += PAIR_LANES;
    }
    acc.map(|v| {
        let mut o = [0.0f32; PAIR_LANES];
        // SAFETY: `o` holds exactly 8 f32.
        unsafe { _mm256_storeu_ps(o.as_mut_ptr(), v) };
        o.iter().map(|&x| f64::from(x)).sum::<f64>()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pair_kernel_agrees_with_its_scalar_reference() {
        let n = 24;
        let f = |i: usize, a: usize| ((i * (5 + a) + 3 * a) % 17) as f32 * 0.13 - 1.0;
        let p: [Vec<f32>; 3] = [0, 1, 2].map(|a| (0..n).map(|i| f(i, a)).collect());
        let pm: Vec<f32> = (0..n).map(|i| 1e-3 * (1 + i % 5) as f32).collect();
        let q = [0.05, -0.1, 0.02];
        let run = |avx: bool| {
            let mut r: [Vec<f32>; 3] = [0, 1, 2].map(|_| vec![0.5f32; n]);
            let [rx, ry, rz] = &mut r;
            let pp = [&p[0][..], &p[1][..], &p[2][..]];
            let pull = if avx {
                member_pairs(q, 2e-4, 1e-4, pp, &pm, [rx, ry, rz])
            } else {
                member_pairs_scalar(q, 2e-4, 1e-4, pp, &pm, [rx, ry, rz])
            };
            (pull, r)
        };
        let (a, ra) = run(true);
        let (b, rb) = run(false);
        for ax in 0..3 {
            assert!(
                (a[ax] - b[ax]).abs() <= 1e-5 * b[ax].abs().max(1e-3),
                "{a:?} {b:?}"
            );
            for k in 0..n {
                let (x, y) = (ra[ax][k], rb[ax][k]);
                assert!(
                    (x - y).abs() <= 1e-6 * y.abs().max(1e-3),
                    "reaction {k}: {x} {y}"
                );
            }
        }
    }

    #[test]
    fn two_members_at_once_give_what_one_after_the_other_gives_bit_for_bit() {
        let n = 40;
        let f = |i: usize, a: usize| ((i * (5 + a) + 3 * a) % 17) as f32 * 0.13 - 1.0;
        let p: [Vec<f32>; 3] = [0, 1, 2].map(|a| (0..n).map(|i| f(i, a)).collect());
        let pm: Vec<f32> = (0..n).map(|i| 1e-3 * (1 + i % 5) as f32).collect();
        let pp = [&p[0][..], &p[1][..], &p[2][..]];
        let (q, mi) = ([[0.05, -0.1, 0.02], [-0.3, 0.2, 0.1]], [2e-4, 3e-4]);
        // The second member sits on a perturber: no softening, so that lane pulls nothing.
        for (eps2, q) in [(1e-4, q), (0.0, [q[0], [p[0][7], p[1][7], p[2][7]]])] {
            let mut one: [Vec<f32>; 3] = [0, 1, 2].map(|_| vec![0.5f32; n]);
            let mut two = one.clone();
            let seq = {
                let [rx, ry, rz] = &mut one;
                let a = member_pairs(q[0], mi[0], eps2, pp, &pm, [&mut *rx, &mut *ry, &mut *rz]);
                [a, member_pairs(q[1], mi[1], eps2, pp, &pm, [rx, ry, rz])]
            };
            let [rx, ry, rz] = &mut two;
            let both = member_pairs2(q, mi, eps2, pp, &pm, [rx, ry, rz]);
            assert_eq!(seq, both);
            assert_eq!(one, two);
            assert!(both.iter().flatten().all(|x| x.is_finite()));
        }
    }

    #[test]
    fn the_centre_tidal_kernel_agrees_with_its_scalar_reference() {
        let n = 16;
        let f = |i: usize, a: usize| ((i * (5 + a) + 3 * a) % 17) as f32 * 0.13 - 1.0;
        let p: [Vec<f32>; 3] = [0, 1, 2].map(|a| (0..n).map(|i| f(i, a)).collect());
        let pm: Vec<f32> = (0..n).map(|i| 1e-3 * (1 + i % 5) as f32).collect();
        let pp = [&p[0][..], &p[1][..], &p[2][..]];
        let (a, b) = (
            centre_tidal(pp, &pm, 0.01),
            centre_tidal_scalar(pp, &pm, 0.01),
        );
        let scale = b.iter().map(|x| x.abs()).fold(0.0, f64::max);
        for k in 0..6 {
            assert!((a[k] - b[k]).abs() <= 1e-5 * scale, "{a:?} {b:?}");
        }
        // Against the f64 formula for one source.
        let d = [0.3f64, -0.2, 0.1];
        let s = d.iter().map(|x| x * x).sum::<f64>() + 0.01;
        let want_xy = 2e-3 * 3.0 * d[0] * d[1] / s.powf(2.5);
        let one = centre_tidal_scalar([&[0.3], &[-0.2], &[0.1]], &[2e-3], 0.01);
        assert!((one[3] - want_xy).abs() <= 1e-6 * want_xy.abs());
    }
}
