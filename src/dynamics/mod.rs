//! Dynamics: forces evaluated once per cluster at its weighted centre of mass (§4.4), or once
//! per particle in the no-SLOD baseline, with the same kernel.

pub mod field;
pub mod gravity;
pub mod leapfrog;

use rayon::prelude::*;

/// Elements per parallel work item: large enough to amortise rayon's scheduling (a few µs of
/// work), small enough that both cores stay busy on a 10k-element array.
pub const CHUNK: usize = 4096;

/// Runs `f(first_index, chunks)` in parallel over aligned chunks of six equally long slices.
/// Each chunk is independent, so the result does not depend on the thread count.
pub fn par_chunks6<T: Send>(
    arrays: [&mut [T]; 6],
    chunk: usize,
    f: impl Fn(usize, [&mut [T]; 6]) + Sync + Send,
) {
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
    work.into_par_iter().for_each(|(i, c)| f(i, c));
}
