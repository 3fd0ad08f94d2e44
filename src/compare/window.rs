//! The records of the last few simulated seconds of a run: what `slod run`'s summary reads
//! (the steady state's medians and percentiles), kept in a ring so that a run's memory does
//! not grow with its length (issue 20).

use std::collections::VecDeque;

/// Items stamped with a simulated time, only those of the last `span` seconds: after
/// pushes at non-decreasing times, the ones with `time > last − span`, oldest first.
///
/// ```
/// use slod::compare::window::Window;
/// let mut w = Window::new(3.0);
/// for s in 1..=10 {
///     w.push(f64::from(s), s);
/// }
/// assert_eq!(w.iter().copied().collect::<Vec<_>>(), [8, 9, 10]);
/// ```
#[derive(Debug, Clone)]
pub struct Window<T> {
    span: f64,
    items: VecDeque<(f64, T)>,
}

impl<T> Window<T> {
    /// An empty window over the last `span` simulated seconds.
    pub fn new(span: f64) -> Self {
        Self {
            span,
            items: VecDeque::new(),
        }
    }

    /// Adds `item` at `time` (not before the last push's) and drops what is now older than
    /// the span.
    pub fn push(&mut self, time: f64, item: T) {
        debug_assert!(self.items.back().is_none_or(|b| b.0 <= time));
        self.items.push_back((time, item));
        // What filtering the whole run by `t > end − span` keeps (times only grow).
        while self.items.front().is_some_and(|f| f.0 <= time - self.span) {
            self.items.pop_front();
        }
    }

    /// The items kept, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &T> {
        self.items.iter().map(|(_, x)| x)
    }

    /// How many items are kept.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether nothing is kept.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The window keeps exactly what filtering all items by `t > end − span` keeps, whatever
    /// the step (fractional steps whose sums round).
    #[test]
    fn a_window_keeps_what_filtering_the_whole_run_keeps() {
        for dt in [1.0 / 60.0, 0.01, 0.37, 1.0 / 144.0] {
            let mut w = Window::new(3.0);
            let mut all = Vec::new();
            let mut t = 0.0;
            for i in 0..5_000 {
                t += dt;
                w.push(t, i);
                all.push((t, i));
            }
            let end = all.last().unwrap().0;
            let kept: Vec<i32> = all
                .iter()
                .filter(|(t, _)| *t > end - 3.0)
                .map(|x| x.1)
                .collect();
            assert_eq!(w.iter().copied().collect::<Vec<_>>(), kept, "dt {dt}");
            assert_eq!(w.len(), kept.len());
            assert!(w.len() < 5_000);
        }
    }
}
