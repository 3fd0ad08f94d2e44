//! The near field's outer tier: perturbers between `f₁·R` (`f₁` = `NEAR_EXACT`) and `f·R` of a
//! cluster's centre act on its members through their pull's Taylor expansion about the centre
//! to second order, summed once a cluster, instead of one exact pair a member and perturber.
//!
//! For a source of mass `m` at `r` from the centre (Plummer softening `ε`, `s = |r|² + ε²`)
//! the pull at offset `d` is `g(r − d)`, and
//!
//! * its first derivative is the exact tidal tensor `T_ab = m (3 r_a r_b / s^{5/2} − δ_ab /
//!   s^{3/2})`; the walk took the smoothed one (`s + R²`), so the tier adds `ΔT = T − T_R`;
//! * its second derivative gives `q_a(d) = −½ S_abc d_b d_c`, with the symmetric
//!   `S_abc = m [3 (δ_ab r_c + δ_ac r_b + δ_bc r_a) / s^{5/2} − 15 r_a r_b r_c / s^{7/2}]`.
//!
//! So a member's residual from the tier is `ΔT·d + q(d)`, what is left is of order
//! `m |d|³ / D⁵`, and the cost is one pass over the tier's perturbers a cluster (16 sums) and
//! a few dozen flops a member, against `members × perturbers` exact pairs.
//!
//! **Reactions.** The members push back on each perturber by minus their residuals' mass
//! sum, `−(ΔT̂·D₁ − ½ Ŝ : M₂)` as an acceleration (hats: per unit source mass; `D₁ = Σ m_i d_i`,
//! `M₂ = Σ m_i d_i d_iᵀ`), so momentum is kept to rounding, as with the exact pairs.

use super::grid::{Found, FOUND_PAD};
use super::kernels::PAIR_LANES;

/// Independent components of a symmetric 3-tensor, in the order xxx, xxy, xxz, xyy, xyz, xzz,
/// yyy, yyz, yzz, zzz.
const SYM3: usize = 10;

/// The component of `(a, b, c)` (any order) in a [`SYM3`] array.
const SYM3_INDEX: [[[usize; 3]; 3]; 3] = [
    [[0, 1, 2], [1, 3, 4], [2, 4, 5]],
    [[1, 3, 4], [3, 6, 7], [4, 7, 8]],
    [[2, 4, 5], [4, 7, 8], [5, 8, 9]],
];

/// What a cluster's outer-tier perturbers give it: the tidal correction `ΔT` (xx, yy, zz, xy,
/// xz, yz) and the second-order tensor `S` ([`SYM3`] order).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct Expansion {
    pub dt: [f64; 6],
    pub s: [f64; SYM3],
}

impl Expansion {
    /// The tier's residual acceleration at offset `d` from the centre: `ΔT·d − ½ S(d, d)`.
    #[inline]
    pub(super) fn at(&self, d: [f64; 3]) -> [f64; 3] {
        let t = crate::dynamics::gravity::tidal::matrix(self.dt);
        std::array::from_fn(|a| {
            let mut q = 0.0;
            for b in 0..3 {
                for c in 0..3 {
                    q += self.s[SYM3_INDEX[a][b][c]] * d[b] * d[c];
                }
            }
            t[a][0] * d[0] + t[a][1] * d[1] + t[a][2] * d[2] - 0.5 * q
        })
    }
}

/// The members' moments a tier reaction needs: `D₁ = Σ m_i d_i` and `M₂ = Σ m_i d_i d_iᵀ`
/// (xx, yy, zz, xy, xz, yz).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Moments {
    pub d1: [f64; 3],
    pub m2: [f64; 6],
}

impl Moments {
    /// Adds a member of mass `m` at offset `d`.
    #[inline]
    pub(super) fn add(&mut self, m: f64, d: [f64; 3]) {
        for (acc, x) in self.d1.iter_mut().zip(d) {
            *acc += m * x;
        }
        let pairs = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)];
        for (k, (a, b)) in pairs.into_iter().enumerate() {
            self.m2[k] += m * d[a] * d[b];
        }
    }
}

/// The outer tier of a cluster over the perturbers a query put beyond the exact radius
/// (relative to the centre; see [`Found`]), with softening² `eps2` and the walk's smoothing
/// `h2` (the cluster's squared radius): the returned [`Expansion`], and each perturber's
/// reaction acceleration (see the module docs) in `found.react`. The AVX2 build where the CPU
/// has it, else [`outer_tier_scalar`].
pub(super) fn outer_tier(found: &mut Found, eps2: f32, h2: f32, moments: &Moments) -> Expansion {
    #[cfg(target_arch = "x86_64")]
    if crate::dynamics::gravity::kernel::has_avx2() {
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        return unsafe { outer_tier_avx2(found, eps2, h2, moments) };
    }
    outer_tier_scalar(found, eps2, h2, moments)
}

/// One perturber's per-unit-mass terms: `ΔT̂` (6), `Ŝ` (10) and the reaction (3), in `f32`
/// as the SIMD build computes them.
#[inline(always)]
fn one_source(
    r: [f32; 3],
    eps2: f32,
    h2: f32,
    d1: [f32; 3],
    m2: [f32; 6],
) -> ([f32; 6], [f32; SYM3], [f32; 3]) {
    let [x, y, z] = r;
    let s = x * x + y * y + z * z + eps2;
    let i3 = 1.0 / (s * s.sqrt());
    let i5 = i3 / s;
    let i7 = i5 / s;
    let sm = s + h2;
    let j3 = 1.0 / (sm * sm.sqrt());
    let j5 = j3 / sm;
    let (a5, a3) = (3.0 * (i5 - j5), i3 - j3);
    let dt = [
        a5 * x * x - a3,
        a5 * y * y - a3,
        a5 * z * z - a3,
        a5 * x * y,
        a5 * x * z,
        a5 * y * z,
    ];
    let (b5, b7) = (3.0 * i5, 15.0 * i7);
    let s3 = [
        3.0 * b5 * x - b7 * x * x * x,
        b5 * y - b7 * x * x * y,
        b5 * z - b7 * x * x * z,
        b5 * x - b7 * x * y * y,
        -b7 * x * y * z,
        b5 * x - b7 * x * z * z,
        3.0 * b5 * y - b7 * y * y * y,
        b5 * z - b7 * y * y * z,
        b5 * y - b7 * y * z * z,
        3.0 * b5 * z - b7 * z * z * z,
    ];
    // M₂·r, rᵀ M₂ r and tr M₂; r·D₁.
    let mr = [
        m2[0] * x + m2[3] * y + m2[4] * z,
        m2[3] * x + m2[1] * y + m2[5] * z,
        m2[4] * x + m2[5] * y + m2[2] * z,
    ];
    let rmr = x * mr[0] + y * mr[1] + z * mr[2];
    let tr = m2[0] + m2[1] + m2[2];
    let rd = x * d1[0] + y * d1[1] + z * d1[2];
    let react = std::array::from_fn(|a| {
        let dtd = a5 * r[a] * rd - a3 * d1[a];
        let sm2 = b5 * (2.0 * mr[a] + r[a] * tr) - b7 * r[a] * rmr;
        -(dtd - 0.5 * sm2)
    });
    (dt, s3, react)
}

/// The scalar reference of [`outer_tier`] (and its fallback off AVX2).
fn outer_tier_scalar(found: &mut Found, eps2: f32, h2: f32, moments: &Moments) -> Expansion {
    let d1 = moments.d1.map(|x| x as f32);
    let m2 = moments.m2.map(|x| x as f32);
    let mut out = Expansion::default();
    for k in 0..found.len {
        let r = [found.d[0][k], found.d[1][k], found.d[2][k]];
        let m = found.weight[k];
        let (dt, s3, re) = one_source(r, eps2, h2, d1, m2);
        for (acc, v) in out.dt.iter_mut().zip(dt) {
            *acc += f64::from(m * v);
        }
        for (acc, v) in out.s.iter_mut().zip(s3) {
            *acc += f64::from(m * v);
        }
        for (col, r) in found.react.iter_mut().zip(re) {
            col[k] = r;
        }
    }
    out
}

/// [`outer_tier_scalar`] in AVX2 intrinsics, eight perturbers a lane vector (square roots and
/// divisions in full precision: an estimate and a Newton step measured no faster), reading the padding past the last point (massless, far
/// away) and masking it out.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn outer_tier_avx2(found: &mut Found, eps2: f32, h2: f32, moments: &Moments) -> Expansion {
    use std::arch::x86_64::*;
    let n = found.len;
    // The columns hold the padding past the last point.
    assert!(
        found.index.len() >= n + FOUND_PAD
            && found.weight.len() >= n + FOUND_PAD
            && found.d.iter().all(|d| d.len() >= n + FOUND_PAD)
            && found.react.iter().all(|d| d.len() >= n + FOUND_PAD)
    );
    let splat = _mm256_set1_ps;
    let d1 = moments.d1.map(|x| splat(x as f32));
    let m2 = moments.m2.map(|x| splat(x as f32));
    let (e2, hh, one, three, fifteen, half) = (
        splat(eps2),
        splat(h2),
        splat(1.0),
        splat(3.0),
        splat(15.0),
        splat(0.5),
    );
    let (mul, add, sub, fma, fms) = (
        _mm256_mul_ps,
        _mm256_add_ps,
        _mm256_sub_ps,
        _mm256_fmadd_ps,
        _mm256_fmsub_ps,
    );
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let end = _mm256_set1_epi32(n as i32);
    let mut acc_t = [_mm256_setzero_ps(); 6];
    let mut acc_s = [_mm256_setzero_ps(); SYM3];
    let mut k = 0;
    while k < n {
        // SAFETY: k < n, and every column holds n + 8 entries (asserted above).
        unsafe {
            let r = [
                _mm256_loadu_ps(found.d[0].as_ptr().add(k)),
                _mm256_loadu_ps(found.d[1].as_ptr().add(k)),
                _mm256_loadu_ps(found.d[2].as_ptr().add(k)),
            ];
            let [x, y, z] = r;
            let d2 = fma(z, z, fma(y, y, mul(x, x)));
            let valid = _mm256_castsi256_ps(_mm256_cmpgt_epi32(
                end,
                _mm256_add_epi32(_mm256_set1_epi32(k as i32), lanes),
            ));
            let outer = valid;
            let m = _mm256_and_ps(_mm256_loadu_ps(found.weight.as_ptr().add(k)), outer);
            let s = add(d2, e2);
            let i3 = _mm256_div_ps(one, mul(s, _mm256_sqrt_ps(s)));
            let inv_s = _mm256_div_ps(one, s);
            let i5 = mul(i3, inv_s);
            let i7 = mul(i5, inv_s);
            let sm = add(s, hh);
            let j3 = _mm256_div_ps(one, mul(sm, _mm256_sqrt_ps(sm)));
            let j5 = _mm256_div_ps(j3, sm);
            let a5 = mul(three, sub(i5, j5));
            let a3 = sub(i3, j3);
            // ΔT, mass-weighted.
            let ma5 = mul(m, a5);
            let ma3 = mul(m, a3);
            let pairs = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)];
            for (t, (a, b)) in pairs.into_iter().enumerate() {
                let v = mul(mul(ma5, r[a]), r[b]);
                acc_t[t] = if a == b {
                    add(acc_t[t], sub(v, ma3))
                } else {
                    add(acc_t[t], v)
                };
            }
            // S, mass-weighted: b5 (δ_ab r_c + δ_ac r_b + δ_bc r_a) − b7 r_a r_b r_c.
            let b5 = mul(three, i5);
            let b7 = mul(fifteen, i7);
            let (mb5, mb7) = (mul(m, b5), mul(m, b7));
            let triples = [
                (0, 0, 0),
                (0, 0, 1),
                (0, 0, 2),
                (0, 1, 1),
                (0, 1, 2),
                (0, 2, 2),
                (1, 1, 1),
                (1, 1, 2),
                (1, 2, 2),
                (2, 2, 2),
            ];
            for (t, (a, b, c)) in triples.into_iter().enumerate() {
                let cube = mul(mul(mul(mb7, r[a]), r[b]), r[c]);
                // The δ terms: which of a = b, a = c, b = c hold, each giving the third index.
                let mut delta = _mm256_setzero_ps();
                if a == b {
                    delta = add(delta, r[c]);
                }
                if a == c {
                    delta = add(delta, r[b]);
                }
                if b == c {
                    delta = add(delta, r[a]);
                }
                acc_s[t] = add(acc_s[t], fms(mb5, delta, cube));
            }
            // Reactions (per unit source mass), zero off the outer lanes.
            let mr = [
                fma(m2[4], z, fma(m2[3], y, mul(m2[0], x))),
                fma(m2[5], z, fma(m2[1], y, mul(m2[3], x))),
                fma(m2[2], z, fma(m2[5], y, mul(m2[4], x))),
            ];
            let rmr = fma(z, mr[2], fma(y, mr[1], mul(x, mr[0])));
            let tr = add(add(m2[0], m2[1]), m2[2]);
            let rd = fma(z, d1[2], fma(y, d1[1], mul(x, d1[0])));
            for a in 0..3 {
                let dtd = fms(mul(a5, r[a]), rd, mul(a3, d1[a]));
                let sm2 = fms(
                    b5,
                    fma(r[a], tr, add(mr[a], mr[a])),
                    mul(mul(b7, r[a]), rmr),
                );
                let re = _mm256_and_ps(fms(half, sm2, dtd), outer);
                _mm256_storeu_ps(found.react[a].as_mut_ptr().add(k), re);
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
    Expansion {
        dt: acc_t.map(sum),
        s: acc_s.map(sum),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The softened pull of a unit mass at `src` on a point at `x`, in `f64`.
    fn pull(src: [f64; 3], x: [f64; 3], eps2: f64) -> [f64; 3] {
        let d: [f64; 3] = std::array::from_fn(|a| src[a] - x[a]);
        let s = d.iter().map(|v| v * v).sum::<f64>() + eps2;
        d.map(|v| v / (s * s.sqrt()))
    }

    /// Perturbers (relative to the centre) and masses in a query's layout.
    fn found(points: &[([f32; 3], f32)]) -> Found {
        let mut f = Found::default();
        f.room(points.len());
        for (k, &(d, m)) in points.iter().enumerate() {
            f.index[k] = k as u32;
            f.weight[k] = m;
            for (col, x) in f.d.iter_mut().zip(d) {
                col[k] = x;
            }
        }
        f.len = points.len();
        f.pad();
        f
    }

    fn members() -> Vec<(f64, [f64; 3])> {
        (0..9)
            .map(|i| {
                let f = i as f64;
                let d = [(f * 1.7).sin(), (f * 2.3).cos(), (f * 0.9).sin()].map(|x| 0.12 * x);
                (1e-3 * (1.0 + (i % 3) as f64), d)
            })
            .collect()
    }

    #[test]
    fn the_tier_is_the_pulls_second_order_expansion() {
        // One source 3.2 radii from the centre: the tier's ΔT·d + q(d) against the exact pull
        // less the walk's linearisation (smoothed tidal tensor), for members up to 0.6 R out.
        let (eps2, h2) = (1e-4f64, 0.09f64);
        let src = [0.9f64, 0.3, -0.2];
        let m = 2e-2f64;
        let moments = Moments::default();
        let mut f = found(&[(src.map(|x| x as f32), m as f32)]);
        let tier = outer_tier_scalar(&mut f, eps2 as f32, h2 as f32, &moments);
        // The walk's smoothed tensor, in f64.
        let s_r = src.iter().map(|v| v * v).sum::<f64>() + eps2 + h2;
        let t_r = |a: usize, b: usize| {
            let delta = if a == b { 1.0 } else { 0.0 };
            m * (3.0 * src[a] * src[b] / s_r.powf(2.5) - delta / s_r.powf(1.5))
        };
        let d_src = src.iter().map(|v| v * v).sum::<f64>().sqrt();
        for (_, d) in members() {
            let g0 = pull(src, [0.0; 3], eps2);
            let gd = pull(src, d, eps2);
            let truth: [f64; 3] = std::array::from_fn(|a| {
                m * (gd[a] - g0[a]) - (0..3).map(|b| t_r(a, b) * d[b]).sum::<f64>()
            });
            let got = tier.at(d);
            let dn = d.iter().map(|v| v * v).sum::<f64>().sqrt();
            // What is left is third order: ~m |d|³ / D⁵ (times a few).
            let bound = 6.0 * m * dn.powi(3) / d_src.powi(5) + 1e-6 * m / d_src.powi(2);
            for a in 0..3 {
                assert!(
                    (got[a] - truth[a]).abs() <= bound,
                    "axis {a} at {d:?}: tier {} exact {} (bound {bound:e})",
                    got[a],
                    truth[a]
                );
            }
        }
    }

    #[test]
    fn the_members_push_back_on_each_source_by_what_it_gives_them() {
        // Momentum: Σ_i m_i (tier's residual at d_i) + Σ_p m_p (its reaction) = 0, from the
        // moments the reactions use.
        let mut moments = Moments::default();
        let ms = members();
        for &(mi, d) in &ms {
            moments.add(mi, d);
        }
        let sources = [
            ([0.9f32, 0.3, -0.2], 2e-2f32),
            ([-0.5, 0.6, 0.4], 5e-3),
            ([0.1, -0.7, 0.5], 1e-2),
        ];
        let mut f = found(&sources);
        let tier = outer_tier(&mut f, 1e-4, 0.09, &moments);
        let on_members: [f64; 3] =
            std::array::from_fn(|a| ms.iter().map(|&(mi, d)| mi * tier.at(d)[a]).sum::<f64>());
        let on_sources: [f64; 3] = std::array::from_fn(|a| {
            (0..sources.len())
                .map(|k| f64::from(sources[k].1) * f64::from(f.react[a][k]))
                .sum::<f64>()
        });
        let scale = on_members.iter().map(|v| v.abs()).fold(0.0, f64::max);
        assert!(scale > 0.0);
        for a in 0..3 {
            assert!(
                (on_members[a] + on_sources[a]).abs() <= 1e-5 * scale,
                "axis {a}: members {on_members:?}, sources {on_sources:?}"
            );
        }
    }

    #[test]
    fn the_tier_kernel_agrees_with_its_scalar_reference() {
        let n = 21;
        let g = |i: usize, a: usize| ((i * (5 + a) + 3 * a) % 17) as f32 * 0.09 - 0.75;
        let points: Vec<([f32; 3], f32)> = (0..n)
            .map(|i| ([g(i, 0), g(i, 1), g(i, 2)], 1e-3 * (1 + i % 5) as f32))
            .collect();
        let mut moments = Moments::default();
        for &(mi, d) in &members() {
            moments.add(mi, d);
        }
        let (mut a, mut b) = (found(&points), found(&points));
        let ta = outer_tier(&mut a, 1e-4, 0.04, &moments);
        let tb = outer_tier_scalar(&mut b, 1e-4, 0.04, &moments);
        let close = |x: f64, y: f64, scale: f64| (x - y).abs() <= 1e-5 * scale;
        let scale = |v: &[f64]| v.iter().map(|x| x.abs()).fold(0.0, f64::max);
        for k in 0..6 {
            assert!(close(ta.dt[k], tb.dt[k], scale(&tb.dt)), "{ta:?} {tb:?}");
        }
        for k in 0..SYM3 {
            assert!(close(ta.s[k], tb.s[k], scale(&tb.s)), "{ta:?} {tb:?}");
        }
        for ax in 0..3 {
            let s = b.react[ax][..n].iter().map(|x| x.abs()).fold(0.0, f32::max);
            for k in 0..n {
                assert!((a.react[ax][k] - b.react[ax][k]).abs() <= 1e-5 * s);
            }
        }
    }
}
