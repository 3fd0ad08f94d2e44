//! First touches of a growing store's next pages, taken on an idle core.
//!
//! A store that grows (an effect ramping up: the large storm's population grows by ~1,800
//! particles a step for its first ten seconds) writes fresh pages, and each first write of a
//! page is a page fault: the kernel finds and zeroes a page and maps it. On the 2-core VM these
//! numbers come from, `ParticleStore::grow` took ~70 µs a step of the large storm's ~1.1 ms
//! (35 growths of one block each, ~20 page faults a step, `perf stat -e page-faults`): ~3.5 µs
//! a fault. [`Prefault`] keeps the columns' capacity a margin ahead of their length and asks
//! the kernel, from a pool worker while the step's serial phases run on the other, to map the
//! margin's pages writable (`madvise(MADV_POPULATE_WRITE)`, Linux 5.14 on), so that the
//! growth finds them mapped. The call reads and writes no data: whatever it overlaps
//! (the owner growing into the same pages, or a range freed meanwhile) it only faults pages
//! in. Elsewhere, or where the kernel refuses, nothing happens and the store grows as before.

use super::ParticleStore;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// The most the columns keep ahead of their length, slots: a few steps of the large storm's
/// growth (~2,000 slots a step), so one request covers what the next steps grow into.
pub const MARGIN_SLOTS: usize = 16_384;

/// The margin for a store of `slots` slots: an eighth of it, from 1,024 to [`MARGIN_SLOTS`]
/// (a small effect's engine does not reserve the large storm's margin).
pub fn margin(slots: usize) -> usize {
    (slots / 8).clamp(1024, MARGIN_SLOTS)
}

/// A store's page prefaulting (see the module docs): at most one request in flight.
#[derive(Debug, Default)]
pub struct Prefault {
    busy: Arc<AtomicBool>,
}

impl Clone for Prefault {
    /// A clone starts with nothing in flight (the flag is the original's request's).
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl Prefault {
    /// Keeps `store`'s columns a [`margin`] ahead of their length and, unless a request
    /// is in flight, hands their margins' pages to a pool worker to fault in. Cheap where the
    /// margin is mapped already (the kernel walks the page tables). The capacity grows here
    /// only while nothing is in flight; should a column still move under a request (a step
    /// that grows past the margin), the request faults in pages of a range no longer the
    /// store's, or fails on an unmapped one: no data is touched either way.
    pub fn ahead(&self, store: &mut ParticleStore) {
        if !cfg!(target_os = "linux") || self.busy.load(Ordering::Acquire) {
            return;
        }
        let margin = margin(store.slots());
        store.reserve(margin);
        let spans = store.spare_spans(margin);
        self.busy.store(true, Ordering::Release);
        let busy = Arc::clone(&self.busy);
        rayon::spawn(move || {
            for (start, bytes) in spans {
                populate(start, bytes);
            }
            busy.store(false, Ordering::Release);
        });
    }
}

/// Faults in the whole pages of `bytes` from address `start`, writable.
#[cfg(target_os = "linux")]
fn populate(start: usize, bytes: usize) {
    const PAGE: usize = 4096;
    let (lo, hi) = (start.next_multiple_of(PAGE), (start + bytes) / PAGE * PAGE);
    if hi > lo {
        // SAFETY: MADV_POPULATE_WRITE only faults pages in; it reads and writes no data, and
        // on a range that is not (or no longer) mapped it fails with an error, ignored here.
        unsafe {
            libc::madvise(
                std::ptr::without_provenance_mut(lo),
                hi - lo,
                libc::MADV_POPULATE_WRITE,
            );
        }
    }
}

#[cfg(not(target_os = "linux"))]
fn populate(_start: usize, _bytes: usize) {}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::ParticleInit;
    use glam::Vec3;

    /// Requests in flight while the store grows into (and past) the margin change no
    /// particle, and each request leaves the capacity a margin ahead.
    #[test]
    fn prefaulting_changes_no_particle() {
        let (mut s, p) = (ParticleStore::new(), Prefault::default());
        let init = |k: usize| ParticleInit {
            pos: Vec3::new(k as f32, -(k as f32), 0.5 * k as f32),
            vel: Vec3::splat(k as f32 + 0.25),
            mass: 1.0 + k as f32,
            death_time: 10.0 * k as f32,
        };
        for k in 0..3 * MARGIN_SLOTS {
            if k % 1000 == 0 {
                let was_idle = !p.busy.load(Ordering::Acquire);
                p.ahead(&mut s);
                if was_idle {
                    assert!(s.id.capacity() >= s.id.len() + margin(s.slots()));
                }
            }
            s.spawn(&init(k)).expect("a valid particle");
        }
        while p.busy.load(Ordering::Acquire) {
            std::thread::yield_now();
        }
        for k in 0..3 * MARGIN_SLOTS {
            let q = init(k);
            let got = (
                [s.pos[0][k], s.pos[1][k], s.pos[2][k]],
                [s.vel[0][k], s.vel[1][k], s.vel[2][k]],
                (s.mass[k], s.death[k], s.id[k]),
            );
            assert_eq!(
                got,
                (
                    q.pos.to_array(),
                    q.vel.to_array(),
                    (q.mass, q.death_time, k as u64)
                )
            );
        }
    }
}
