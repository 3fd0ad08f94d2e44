//! The machine's memory bandwidth, measured by a STREAM-style triad `a = b + s·c` over arrays
//! far larger than the caches, in parallel: the ceiling the no-SLOD baseline is judged against.

use rayon::prelude::*;
use std::time::Instant;

/// Best triad bandwidth over `repeats` runs on arrays of `n` f32s each, GB/s (10⁹ bytes), with
/// 12 bytes counted per element (two reads, one write; write-allocate traffic not counted,
/// as STREAM does).
pub fn triad_gbs(n: usize, repeats: usize) -> f64 {
    let b = vec![1.0f32; n];
    let c = vec![2.0f32; n];
    let mut a = vec![0.0f32; n];
    let mut best = f64::INFINITY;
    for r in 0..repeats.max(1) {
        let s = 0.5 + r as f32;
        let t = Instant::now();
        a.par_chunks_mut(1 << 16)
            .zip(b.par_chunks(1 << 16))
            .zip(c.par_chunks(1 << 16))
            .for_each(|((a, b), c)| {
                for ((a, b), c) in a.iter_mut().zip(b).zip(c) {
                    *a = b + s * c;
                }
            });
        best = best.min(t.elapsed().as_secs_f64());
        std::hint::black_box(&a);
    }
    (12 * n) as f64 / best / 1e9
}
