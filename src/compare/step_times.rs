//! The spread of every step time of a run in bounded memory: what `slod run`'s N-body
//! summary ("all N steps, step ms: mean, median, p95, p99, max") reads, however long the run
//! (issue 20).

use super::Spread;

/// Step times kept exactly up to this many (32 KB; `slod run`'s N-body runs of up to 40
/// time units at the scenes' dt); beyond, the percentiles come from a histogram.
pub const EXACT_MAX: usize = 1 << 12;
/// Histogram bins per octave: a bin is 2^(1/128) ≈ 0.54 % wide, so a percentile read from
/// its bin's middle is within 0.27 % of the exact one.
pub const BINS_PER_OCTAVE: usize = 128;
/// The histogram covers 2^−24 ms to 2^24 ms (60 fs to 4.7 hours); times outside fall in the
/// end bins.
const OCTAVES: i32 = 48;
const BINS: usize = OCTAVES as usize * BINS_PER_OCTAVE;

/// Every step time of a run: count, sum, min and max exactly; the values themselves up to
/// [`EXACT_MAX`] of them, then a log-spaced histogram (fixed size), so that the memory does
/// not grow with the run's length.
///
/// ```
/// use slod::compare::step_times::StepTimes;
/// let mut t = StepTimes::default();
/// for ms in [3.0, 1.0, 2.0] {
///     t.push(ms);
/// }
/// let s = t.spread();
/// assert_eq!((t.len(), s.median, s.max, s.mean), (3, 2.0, 3.0, 2.0));
/// assert!(t.is_exact());
/// ```
#[derive(Debug, Clone, Default)]
pub struct StepTimes {
    n: usize,
    sum: f64,
    min: f64,
    max: f64,
    /// The values while there are at most [`EXACT_MAX`]; empty once `bins` holds them.
    exact: Vec<f64>,
    /// Counts per bin, once there are more than [`EXACT_MAX`] values (empty before).
    bins: Vec<u64>,
}

impl StepTimes {
    /// Adds one step time, ms.
    pub fn push(&mut self, ms: f64) {
        if self.n == 0 {
            (self.min, self.max) = (ms, ms);
        }
        self.n += 1;
        self.sum += ms;
        self.min = self.min.min(ms);
        self.max = self.max.max(ms);
        if self.bins.is_empty() && self.exact.len() < EXACT_MAX {
            self.exact.push(ms);
            return;
        }
        if self.bins.is_empty() {
            self.bin_the_exact();
        }
        self.bins[bin_of(ms)] += 1;
    }

    /// Moves the exact values into the histogram (once, past [`EXACT_MAX`]).
    #[inline(never)]
    fn bin_the_exact(&mut self) {
        self.bins = vec![0; BINS];
        for &v in &self.exact {
            self.bins[bin_of(v)] += 1;
        }
        self.exact = Vec::new();
    }

    /// How many step times.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Whether [`StepTimes::spread`] is exact (at most [`EXACT_MAX`] values), or its
    /// percentiles come from the histogram (its mean, min and max stay exact).
    pub fn is_exact(&self) -> bool {
        self.bins.is_empty()
    }

    /// Mean, median, p95, p99, min and max ([`Spread`], nearest rank); NaN for none.
    pub fn spread(&self) -> Spread {
        if self.is_exact() {
            return Spread::of(&self.exact);
        }
        let mut sorted = self.bins.iter().enumerate().filter(|(_, &c)| c > 0);
        let mut q = |p: f64, from: &mut (usize, u64)| {
            // 1-based nearest rank, as `percentile_of_sorted`.
            let rank = ((p * self.n as f64 / 100.0).ceil() as u64).clamp(1, self.n as u64);
            while from.1 < rank {
                let (b, &c) = sorted.next().expect("the counts add up to n");
                *from = (b, from.1 + c);
            }
            middle_of(from.0).clamp(self.min, self.max)
        };
        // The percentiles in increasing order, one walk over the bins.
        let mut at = (0, 0);
        let (median, p95, p99) = (q(50.0, &mut at), q(95.0, &mut at), q(99.0, &mut at));
        Spread {
            mean: self.sum / self.n as f64,
            median,
            p95,
            p99,
            min: self.min,
            max: self.max,
        }
    }
}

/// The bin of a time, ms (non-positive and tiny ones in the first, huge ones in the last).
fn bin_of(ms: f64) -> usize {
    if ms.is_nan() || ms <= 0.0 {
        return 0;
    }
    let b = ((ms.log2() + f64::from(OCTAVES / 2)) * BINS_PER_OCTAVE as f64).floor();
    b.clamp(0.0, (BINS - 1) as f64) as usize
}

/// The geometric middle of bin `b`, ms.
fn middle_of(b: usize) -> f64 {
    ((b as f64 + 0.5) / BINS_PER_OCTAVE as f64 - f64::from(OCTAVES / 2)).exp2()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    #[test]
    fn up_to_the_cap_the_spread_is_the_exact_one() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
        let v: Vec<f64> = (0..EXACT_MAX)
            .map(|_| rng.random_range(0.01..50.0))
            .collect();
        let mut t = StepTimes::default();
        v.iter().for_each(|&x| t.push(x));
        assert!(t.is_exact());
        assert_eq!(t.spread(), Spread::of(&v));
    }

    #[test]
    fn past_the_cap_percentiles_are_within_a_bin_and_memory_stops_growing() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(6);
        // Long-tailed, as step times are: mostly about 1 ms, some spikes to 40 ms.
        let v: Vec<f64> = (0..3 * EXACT_MAX)
            .map(|i| {
                let base = rng.random_range(0.8..1.3);
                if i % 37 == 0 {
                    base * rng.random_range(5.0..40.0)
                } else {
                    base
                }
            })
            .collect();
        let mut t = StepTimes::default();
        v.iter().for_each(|&x| t.push(x));
        assert!(!t.is_exact());
        assert!(t.exact.capacity() == 0 && t.bins.len() == BINS);
        let (got, want) = (t.spread(), Spread::of(&v));
        assert_eq!((got.min, got.max, t.len()), (want.min, want.max, v.len()));
        assert!((got.mean - want.mean).abs() <= 1e-9 * want.mean);
        let tol = 2f64.powf(1.0 / BINS_PER_OCTAVE as f64) - 1.0;
        for (g, w) in [
            (got.median, want.median),
            (got.p95, want.p95),
            (got.p99, want.p99),
        ] {
            assert!((g / w - 1.0).abs() <= tol, "{g} vs {w}");
        }
    }

    #[test]
    fn zero_and_huge_times_fall_in_the_end_bins() {
        assert_eq!(bin_of(0.0), 0);
        assert_eq!(bin_of(-1.0), 0);
        assert_eq!(bin_of(1e300), BINS - 1);
        assert_eq!(bin_of(1.0), BINS / 2);
        let m = middle_of(bin_of(3.7));
        assert!((m / 3.7 - 1.0).abs() < 0.003, "{m}");
    }
}
