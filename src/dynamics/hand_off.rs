//! Whether a pass goes to the thread pool or stays on the calling thread, chosen by measuring
//! both on the machine it runs on.
//!
//! A rayon call from outside the pool queues a job and parks the caller until the workers
//! wake and finish. How long that takes is the machine's: a few µs on bare metal, but on the
//! shared 2-core VM these numbers come from, a trivial parallel pass over 40,000 floats after
//! 1 ms of serial work took 112 µs against 21 µs on the calling thread (workers asleep, woken
//! through the hypervisor). The pass then also leaves half its arrays in the other core's
//! cache for the serial work that follows. The loose particles that the large fountain's
//! floor leaves (~37,000, [`crate::system::field`]) took 0.34 ms a step in parallel and
//! 0.18 ms on the calling thread, so a fixed element count cannot say which is faster: it
//! depends on the machine, the pool's state and the kernel's cost.
//!
//! So [`HandOff`] keeps a running mean of each side's cost per element, runs the cheaper, and
//! tries the other every [`HandOff::EXPLORE_EVERY`]-th call to keep its figure current. Both
//! sides cut the work into the same chunks, so the results do not depend on the choice: only
//! the time does.
//!
//! [`run_step`] makes the same choice for a whole step: on a pool worker, every parallel pass
//! inside it starts at once on the worker that runs the step (the other worker steals its
//! half), so the step pays one hand-off and one wake of its caller instead of one per pass.

use std::time::{Duration, Instant};

/// The measured choice between the pool and the calling thread for one pass (see the module
/// docs).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct HandOff {
    /// Running means of ns per element: on the calling thread, on the pool (`None` until
    /// measured).
    ns: [Option<f64>; 2],
    /// Calls decided.
    calls: u64,
}

impl HandOff {
    /// Every this many calls the side not chosen runs once.
    pub const EXPLORE_EVERY: u64 = 32;
    /// Weight of the newest measurement in a running mean.
    const WEIGHT: f64 = 0.25;

    /// Should a pass over `n` elements run on the pool? Never below `par_min` elements (too
    /// little work to be worth the question); above it, an unmeasured side first, then the
    /// cheaper, except on exploring calls.
    pub fn parallel(&mut self, n: usize, par_min: usize) -> bool {
        if n < par_min {
            return false;
        }
        self.calls += 1;
        match self.ns {
            [None, _] => false,
            [_, None] => true,
            [Some(serial), Some(pool)] => {
                let cheaper = pool < serial;
                cheaper ^ self.calls.is_multiple_of(Self::EXPLORE_EVERY)
            }
        }
    }

    /// Records a pass over `n` elements that took `elapsed`, on the pool or not.
    pub fn record(&mut self, parallel: bool, n: usize, elapsed: Duration) {
        if n == 0 {
            return;
        }
        let ns = elapsed.as_secs_f64() * 1e9 / n as f64;
        let mean = &mut self.ns[usize::from(parallel)];
        *mean = Some(mean.map_or(ns, |m| m + Self::WEIGHT * (ns - m)));
    }

    /// Runs `pass` over `n` elements (its argument: on the pool?), chosen and timed as above.
    pub fn run<R>(&mut self, n: usize, par_min: usize, pass: impl FnOnce(bool) -> R) -> R {
        if n < par_min {
            return pass(false);
        }
        let parallel = self.parallel(n, par_min);
        let start = Instant::now();
        let out = pass(parallel);
        self.record(parallel, n, start.elapsed());
        out
    }

    /// The running means, ns per element: (calling thread, pool).
    pub fn ns_per_element(&self) -> (Option<f64>, Option<f64>) {
        (self.ns[0], self.ns[1])
    }
}

/// Runs `step` (a whole engine step over `n` particles or bodies) on a pool worker or on the
/// calling thread, whichever `choice` has measured cheaper (see the module docs; always on the
/// calling thread below `par_min`), and returns its result and its wall time as the caller
/// sees it, the hand-off to the pool and back included. Called from a pool worker, the step
/// runs where it is.
pub fn run_step<R: Send>(
    choice: &mut HandOff,
    (n, par_min): (usize, usize),
    step: impl FnOnce() -> R + Send,
) -> (R, Duration) {
    let start = Instant::now();
    let out = if rayon::current_thread_index().is_some() {
        step()
    } else {
        choice.run(n, par_min, |on_pool| {
            if on_pool {
                rayon::scope(|_| step())
            } else {
                step()
            }
        })
    };
    (out, start.elapsed())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn us(x: u64) -> Duration {
        Duration::from_micros(x)
    }

    #[test]
    fn small_passes_stay_on_the_calling_thread() {
        let mut h = HandOff::default();
        for _ in 0..100 {
            assert!(!h.parallel(1000, 16_384));
        }
        assert_eq!(h.ns_per_element(), (None, None));
    }

    #[test]
    fn the_cheaper_side_runs_and_the_other_is_tried_now_and_then() {
        let mut h = HandOff::default();
        let n = 40_000;
        // The pool is slower here: after measuring both, the calling thread runs, except one
        // call in EXPLORE_EVERY.
        let (mut on_pool, calls) = (0, 320);
        for _ in 0..calls {
            let par = h.parallel(n, 16_384);
            h.record(par, n, if par { us(340) } else { us(180) });
            on_pool += usize::from(par);
        }
        let want = calls as usize / HandOff::EXPLORE_EVERY as usize;
        assert!(
            (want..=want + 2).contains(&on_pool),
            "{on_pool} pool calls of {calls}"
        );
        // The machine changes: the pool becomes faster, and the exploring calls find it.
        let mut late = 0;
        for k in 0..320 {
            let par = h.parallel(n, 16_384);
            h.record(par, n, if par { us(60) } else { us(180) });
            if k >= 160 {
                late += usize::from(par);
            }
        }
        assert!(late >= 150, "{late} of the last 160 calls on the pool");
    }

    /// Below `par_min` a step runs where it is called; above, both sides are measured first
    /// (the calling thread, then a pool worker), and the step's result comes back either way.
    #[test]
    fn a_step_runs_here_below_its_minimum_and_is_tried_on_the_pool_above() {
        let where_run = || rayon::current_thread_index().is_some();
        let mut h = HandOff::default();
        for _ in 0..3 {
            let (on_pool, _) = run_step(&mut h, (10, 1_000), where_run);
            assert!(!on_pool);
        }
        let sides: Vec<bool> = (0..2)
            .map(|_| run_step(&mut h, (10_000, 1_000), where_run).0)
            .collect();
        assert_eq!(sides, [false, true]);
        let (a, b) = h.ns_per_element();
        assert!(a.is_some() && b.is_some());
        // From a worker the step stays on it, whatever was measured.
        let nested = rayon::scope(|_| run_step(&mut h, (10_000, 1_000), where_run).0);
        assert!(nested);
    }
}
