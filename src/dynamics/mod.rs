//! Dynamics: forces evaluated once per cluster at its weighted centre of mass (§4.4), or once
//! per particle in the no-SLOD baseline, with the same kernel.

pub mod descent;
pub mod field;
pub mod gravity;
pub mod hand_off;
pub mod leapfrog;
pub mod noise;
pub mod turbulence;

use rayon::prelude::*;

/// Elements per parallel work item: large enough to amortise rayon's scheduling (a few µs of
/// work), small enough that both cores stay busy on a 10k-element array.
pub const CHUNK: usize = 4096;

/// Below this many elements a pass runs on the calling thread. A rayon call from outside the
/// pool queues a job and parks the caller (several µs), which is the whole step at the paper's
/// scale (~5,000 particles, ~10 µs a step).
pub const PAR_MIN: usize = 16_384;

/// [`PAR_MIN`] for passes over cluster slots that cost several particle-steps a slot: Φ's
/// drag update ([`crate::motion::PhiStore`], ~7 ns a slot on one thread) and extraction's
/// frames (~13 ns). The same work pays for the pool at a quarter of the elements: at
/// [`PAR_MIN`] the large fountain's ~13,800 clusters at linear k = 64 stayed on one thread in
/// both (Φ 0.094 ms a step). In-process A/B there, two engines stepped and extracted
/// alternately (AMD EPYC, 2 cores): step 0.775 / 0.780 -> 0.757 / 0.770 ms, extraction 1.830 /
/// 1.558 -> 1.750 / 1.508 ms.
pub const CLUSTER_PAR_MIN: usize = 4_096;

/// Below this many bodies an N-body step stays on the calling thread
/// ([`hand_off::run_step`]): a Barnes-Hut step over ~1,000 bodies takes a few hundred µs here
/// (4.6 ms at 10,000), several hand-offs to the pool.
pub const NBODY_STEP_PAR_MIN: usize = 1_024;

/// [`PAR_MIN`] for the turbulent wind's kernel, whose element costs 20–50 times a plain field
/// step's (three octaves of noise with derivatives): a few hundred µs of work pays for the
/// hand-off to the pool at a tenth of the elements.
pub const TURBULENT_PAR_MIN: usize = 2_048;

/// [`CHUNK`] for the turbulent wind's kernel: as much work a chunk at a tenth of the elements.
pub const TURBULENT_CHUNK: usize = 512;

/// Runs `f` compiled for AVX2 where the CPU has it (checked at run time), else for the
/// build's baseline (SSE2 on x86-64). For loops that LLVM vectorises by itself (the field
/// kernel, the relocation and cull tests): `f` is inlined into a function with the feature
/// enabled, so the same elementwise code gets 256-bit lanes. IEEE operations give the same
/// bits either way; nothing here fuses a multiply and an add. What `f` calls must be inlined
/// into it too (`#[inline(always)]`): a function, or a `std::array::from_fn` closure, left out
/// of line is compiled for the baseline and runs scalar (`docs/design.md`).
#[inline(always)]
pub fn vectorised<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    if gravity::kernel::has_avx2() {
        // SAFETY: the CPU has AVX2 (checked above).
        return unsafe { with_avx2(f) };
    }
    f()
}

/// At most [`noise::LANES`] values of a column as lanes, each through `of` (lanes past the
/// slice at their default, zero). A whole group is a fixed-length loop, a few vector moves
/// (or packed conversions); over a length the compiler cannot see, a copy was a `memcpy` call
/// (the turbulent kernel's twelve a group were 4.3 % of the no-SLOD storm's samples) and a
/// conversion stayed scalar. The tail group goes lane by lane.
#[inline(always)]
pub(crate) fn lanes_of<S: Copy, T: Copy + Default>(
    x: &[S],
    of: impl Fn(S) -> T,
) -> [T; noise::LANES] {
    let mut out = [T::default(); noise::LANES];
    if let Ok(x) = <&[S; noise::LANES]>::try_from(x) {
        for l in 0..noise::LANES {
            out[l] = of(x[l]);
        }
    } else {
        for (o, &v) in out.iter_mut().zip(x) {
            *o = of(v);
        }
    }
    out
}

/// A group of at most [`noise::LANES`] `f64` values as `f32` lanes ([`lanes_of`] rounded to
/// `f32`). With AVX a whole group is two packed conversions joined in a register: through
/// `lanes_of` they were stored as two 16-byte halves and read back as one 32-byte vector, a
/// store-to-load forwarding failure for each of a Φ block's six centre and velocity columns.
#[inline(always)]
pub(crate) fn f32_lanes(x: &[f64]) -> [f32; noise::LANES] {
    #[cfg(target_arch = "x86_64")]
    if let (Ok(whole), true) = (
        <&[f64; noise::LANES]>::try_from(x),
        gravity::kernel::has_avx2(),
    ) {
        // SAFETY: the CPU has AVX2, so AVX (checked above).
        return unsafe { f32_lanes_avx(whole) };
    }
    lanes_of(x, |v| v as f32)
}

/// [`f32_lanes`] of a whole group with AVX.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn f32_lanes_avx(x: &[f64; noise::LANES]) -> [f32; noise::LANES] {
    use std::arch::x86_64::*;
    const { assert!(noise::LANES == 8) };
    // SAFETY: `x` holds eight f64 (two unaligned loads of four).
    let (lo, hi) = unsafe {
        (
            _mm256_loadu_pd(x.as_ptr()),
            _mm256_loadu_pd(x.as_ptr().add(4)),
        )
    };
    let v = _mm256_set_m128(_mm256_cvtpd_ps(hi), _mm256_cvtpd_ps(lo));
    // SAFETY: a __m256 is eight f32.
    unsafe { std::mem::transmute::<__m256, [f32; noise::LANES]>(v) }
}

/// Writes lanes back to a group of at most [`noise::LANES`] values of a column
/// ([`lanes_of`]'s reverse, a fixed-length copy for a whole group).
#[inline(always)]
pub(crate) fn store_lanes<T: Copy>(dst: &mut [T], src: &[T; noise::LANES]) {
    let m = dst.len();
    match <&mut [T; noise::LANES]>::try_from(&mut *dst) {
        Ok(whole) => *whole = *src,
        Err(_) => dst.copy_from_slice(&src[..m]),
    }
}

/// The least and greatest of `x` (finite values; `(+inf, -inf)` for none). Min and max of
/// finite values are exact, so any order gives the sequential loop's answer (up to the sign
/// of a zero). With AVX, eight lanes of `vminps`/`vmaxps` by intrinsics: the compiler keeps a
/// compare-and-select reduction scalar (floating-point min and max are not reassociated),
/// and eight lanes written out as arrays came out as a chain of shuffles through every
/// iteration, 5–9 ns a member for a new cluster's six offset columns.
#[inline(always)]
pub(crate) fn range_of(x: &[f32]) -> (f32, f32) {
    #[cfg(target_arch = "x86_64")]
    if gravity::kernel::has_avx2() {
        // SAFETY: the CPU has AVX2, so AVX (checked above).
        return unsafe { range_avx(x) };
    }
    x.iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
            (if v < lo { v } else { lo }, if v > hi { v } else { hi })
        })
}

/// [`range_of`] in AVX lanes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn range_avx(x: &[f32]) -> (f32, f32) {
    use std::arch::x86_64::*;
    let mut groups = x.chunks_exact(8);
    let (mut lo, mut hi) = (
        _mm256_set1_ps(f32::INFINITY),
        _mm256_set1_ps(f32::NEG_INFINITY),
    );
    for g in &mut groups {
        // SAFETY: `g` holds eight f32 (an unaligned load).
        let v = unsafe { _mm256_loadu_ps(g.as_ptr()) };
        lo = _mm256_min_ps(lo, v);
        hi = _mm256_max_ps(hi, v);
    }
    let (mut l, mut h) = ([0.0f32; 8], [0.0f32; 8]);
    // SAFETY: the arrays hold eight f32 each.
    unsafe {
        _mm256_storeu_ps(l.as_mut_ptr(), lo);
        _mm256_storeu_ps(h.as_mut_ptr(), hi);
    }
    let rest = groups.remainder().iter();
    let lo = l
        .iter()
        .chain(rest.clone())
        .fold(f32::INFINITY, |m, &v| if v < m { v } else { m });
    let hi = h
        .iter()
        .chain(rest)
        .fold(f32::NEG_INFINITY, |m, &v| if v > m { v } else { m });
    (lo, hi)
}

/// Σ w_i·x_i in `f64` (Σ x_i without weights), in four lanes reduced in a fixed order at the
/// end: a sequential sum cannot run in lanes (floating-point addition is not reassociated),
/// and a new cluster's centre, seven such sums over its members, had cost 4–8 ns a member.
/// The lanes round differently from the sequential sum, by an ulp or so of the total.
#[inline(always)]
pub(crate) fn weighted_sum(x: &[f32], w: Option<&[f32]>) -> f64 {
    const L: usize = 4;
    let mut acc = [0.0f64; L];
    let weight = |k: usize| w.map_or(1.0, |w| f64::from(w[k]));
    let whole = x.len() / L * L;
    if let Some(w) = w {
        assert_eq!(w.len(), x.len(), "one weight a value");
        for (g, h) in x[..whole].chunks_exact(L).zip(w.chunks_exact(L)) {
            for l in 0..L {
                acc[l] += f64::from(h[l]) * f64::from(g[l]);
            }
        }
    } else {
        for g in x[..whole].chunks_exact(L) {
            for l in 0..L {
                acc[l] += f64::from(g[l]);
            }
        }
    }
    for k in whole..x.len() {
        acc[k - whole] += weight(k) * f64::from(x[k]);
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// Asks the CPU to bring the `lines` cache lines from `x` on into cache: a hint for a read
/// the code will make soon at an address it cannot predict (a cluster's block, its frame),
/// so that the latency of several such reads overlaps. Does nothing off x86-64.
#[inline(always)]
pub fn prefetch<T>(x: &T, lines: usize) {
    prefetch_at(std::ptr::from_ref(x).addr(), lines);
}

/// [`prefetch`] by address: for data the caller may not borrow (another work item's rows,
/// mutably borrowed elsewhere); an address is only a hint, so any is sound.
#[inline(always)]
pub fn prefetch_at(address: usize, lines: usize) {
    #[cfg(target_arch = "x86_64")]
    for k in 0..lines {
        let p = std::ptr::without_provenance::<i8>(address.wrapping_add(64 * k));
        // SAFETY: a prefetch is a hint; it never faults and reads nothing architecturally.
        unsafe { std::arch::x86_64::_mm_prefetch(p, std::arch::x86_64::_MM_HINT_T0) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (address, lines);
}

/// Appends to `out` the indices of the bytes of `mask` (each 0 or 1) that are 1, ascending:
/// eight bytes at a time as one word, each set byte found by its bit. Against the filter over
/// every byte it replaced, on 36,000 slots a tenth of them set (the large storm's cull at
/// k = 32; a timing loop kept out of git, 2-core Xeon): 16-18 -> ~6 us. (The cull's and the
/// collision phase's due clusters, relocation's movers.)
pub(crate) fn set_bytes(mask: &[u8], out: &mut Vec<u32>) {
    const LOW_BITS: u64 = 0x0101_0101_0101_0101;
    let words = mask.chunks_exact(8);
    let tail = words.remainder();
    for (w, bytes) in words.enumerate() {
        // A byte's low bit: the mask's bytes are 0 or 1.
        let mut bits = u64::from_le_bytes(bytes.try_into().expect("eight bytes")) & LOW_BITS;
        let base = 8 * w as u32;
        while bits != 0 {
            out.push(base + bits.trailing_zeros() / 8);
            bits &= bits - 1;
        }
    }
    let base = (mask.len() - tail.len()) as u32;
    out.extend(
        (0..tail.len() as u32)
            .filter(|&k| tail[k as usize] != 0)
            .map(|k| base + k),
    );
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn with_avx2<R>(f: impl FnOnce() -> R) -> R {
    f()
}

/// Runs `f(first_index, chunks)` in parallel over aligned chunks of six equally long slices
/// and returns its results in chunk order. Each chunk is independent, so the result does not
/// depend on the thread count; below [`PAR_MIN`] elements it runs on the calling thread.
pub fn par_chunks6<T: Send, R: Send>(
    arrays: [&mut [T]; 6],
    chunk: usize,
    f: impl Fn(usize, [&mut [T]; 6]) -> R + Sync + Send,
) -> Vec<R> {
    par_chunks6_above(arrays, chunk, PAR_MIN, f)
}

/// [`par_chunks6`] in parallel from `par_min` elements on (a costlier element pays for the
/// hand-off to the pool sooner: [`TURBULENT_PAR_MIN`]).
pub fn par_chunks6_above<T: Send, R: Send>(
    arrays: [&mut [T]; 6],
    chunk: usize,
    par_min: usize,
    f: impl Fn(usize, [&mut [T]; 6]) -> R + Sync + Send,
) -> Vec<R> {
    let len = arrays[0].len();
    debug_assert!(arrays.iter().all(|a| a.len() == len));
    let mut rest = arrays;
    let mut work = Vec::with_capacity(len.div_ceil(chunk.max(1)));
    let mut start = 0;
    while start < len {
        let n = chunk.min(len - start);
        let mut heads: [&mut [T]; 6] = Default::default();
        for (k, slot) in rest.iter_mut().enumerate() {
            let (h, t) = std::mem::take(slot).split_at_mut(n);
            heads[k] = h;
            *slot = t;
        }
        work.push((start, heads));
        start += n;
    }
    // Same chunks either way, so results do not depend on the path taken.
    if len < par_min {
        work.into_iter().map(|(i, c)| f(i, c)).collect()
    } else {
        work.into_par_iter().map(|(i, c)| f(i, c)).collect()
    }
}

#[cfg(test)]
mod tests {
    /// `set_bytes` finds what a filter over every byte finds, for lengths around the word.
    #[test]
    fn set_bytes_are_the_non_zero_bytes() {
        for n in [0usize, 1, 7, 8, 9, 16, 17, 100] {
            for every in [1usize, 2, 5, 9, 1000] {
                let mask: Vec<u8> = (0..n).map(|i| u8::from(i % every == every / 2)).collect();
                let want: Vec<u32> = (0..n as u32).filter(|&i| mask[i as usize] != 0).collect();
                let mut got = vec![7];
                super::set_bytes(&mask, &mut got);
                assert_eq!(got[1..], want[..], "n = {n}, every = {every}");
            }
        }
    }

    /// `f32_lanes` rounds a group as `lanes_of` does, whole or short, inside `vectorised` and
    /// out.
    #[test]
    fn f32_lanes_are_the_rounded_lanes() {
        let x: Vec<f64> = (0..8)
            .map(|i| 1.0 / 3.0 + f64::from(i) * 1e-9 - 4.0)
            .collect();
        for n in 0..=8 {
            let want = super::lanes_of(&x[..n], |v| v as f32);
            assert_eq!(super::f32_lanes(&x[..n]), want, "n = {n}");
            assert_eq!(
                super::vectorised(|| super::f32_lanes(&x[..n])),
                want,
                "n = {n}"
            );
        }
    }

    /// `range_of` is the sequential min and max, and `weighted_sum` the sequential sum to
    /// rounding, for lengths around the lanes, inside `vectorised` and out.
    #[test]
    fn lane_reductions_are_the_sequential_ones() {
        for n in [0usize, 1, 3, 4, 7, 8, 9, 17, 64, 100] {
            let x: Vec<f32> = (0..n).map(|i| ((i * 37 % 11) as f32 - 5.3) * 0.7).collect();
            let w: Vec<f32> = (0..n).map(|i| 0.5 + (i % 3) as f32).collect();
            let lo = x.iter().copied().fold(f32::INFINITY, f32::min);
            let hi = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            assert_eq!(super::range_of(&x), (lo, hi), "n = {n}");
            assert_eq!(
                super::vectorised(|| super::range_of(&x)),
                (lo, hi),
                "n = {n}"
            );
            let plain: f64 = x.iter().map(|&v| f64::from(v)).sum();
            let weighted: f64 = x
                .iter()
                .zip(&w)
                .map(|(&v, &m)| f64::from(m) * f64::from(v))
                .sum();
            for (got, want) in [
                (super::weighted_sum(&x, None), plain),
                (super::weighted_sum(&x, Some(&w)), weighted),
            ] {
                assert!(
                    (got - want).abs() <= 1e-12 * (1.0 + want.abs()),
                    "n = {n}: {got} against {want}"
                );
            }
        }
    }
}
