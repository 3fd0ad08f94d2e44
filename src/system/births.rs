//! A field step's births, drawn one step ahead on an idle core.
//!
//! An emitter's births depend on nothing but the emitter's own state and the step's time and
//! `dt` ([`Emitter::emit`]: counter-based random numbers, a kinematic nozzle), so the next
//! step's can be drawn while this step's serial work runs: SLOD's cull and relocation
//! phases, the baseline's compaction of the dead. A pool worker draws them from copies of the
//! emitters ([`Births::draw_ahead`]). The next step takes them ([`Births::draw`]) only if that
//! draw has finished and was made from emitters in the very states they are in now, at the
//! same time and `dt`; otherwise it draws them on the spot. Anything that changes an emitter
//! between the steps (a user's [`crate::system::SlodSim::set_emitter`], a loaded snapshot)
//! or the step's `dt` makes the two differ, so the births a step gets are the same bit for
//! bit either way, and so is every emitter's state after it.
//!
//! What it saves is the draw's time on the critical path. Timers round [`Emitter::emit`]
//! (2-core AMD EPYC, 2026-12-18) put it at ~50 µs a step of the large storm's ~1.2–1.5 ms at
//! linear k = 64 (2,900 births over a volume: a space-filling curve's cells and six random
//! numbers each) and ~75 µs of the large fountain's ~1.2–1.9 ms at linear k = 32 (8,400
//! births from three nozzles); the baseline's storm spawn went from 76–95 to 14–16 µs.

use crate::emitter::Emitter;
use crate::store::ParticleBatch;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// Fewest births (the last step's) worth drawing ahead. Handing a job to the pool costs the
/// caller about a microsecond on this VM, what ~50–100 births cost to draw, and a tight loop
/// of steps leaves the job no time to finish. One engine stepped in a loop (paper fountain,
/// 51 births a step, four runs each, alternated, 2-core AMD EPYC): 10.31 µs a step drawn
/// ahead, 10.08 µs with this floor; the cones 27.9 against 26.5 µs. With other engines
/// stepped in between (as `slod compare` and a game's frame give the job time) drawing ahead
/// was the faster, 9.0 against 9.7 µs; the ratio to the baseline, which draws the same way,
/// moved within the runs' noise either way. Small batches are drawn on the spot.
pub const DRAW_AHEAD_MIN: usize = 256;

/// The births of one step, an emitter's batch each, and the draw made ahead for the next.
#[derive(Debug, Default)]
pub struct Births {
    /// This step's batches, one per emitter, in the emitters' order.
    batches: Vec<ParticleBatch>,
    /// Batches free for the next draw ahead (their allocations are kept).
    spare: Vec<ParticleBatch>,
    /// Where the draw ahead puts its result.
    landing: Arc<Mutex<Option<Ahead>>>,
    /// Whether a draw ahead is running (at most one is).
    busy: Arc<AtomicBool>,
}

/// A clone has its own batches and no draw ahead.
impl Clone for Births {
    fn clone(&self) -> Self {
        Births {
            batches: self.batches.clone(),
            ..Default::default()
        }
    }
}

/// A draw of one step's births from copies of the emitters (see the module docs).
#[derive(Debug)]
struct Ahead {
    /// The step's time and `dt` it was drawn for.
    time: f64,
    dt: f32,
    /// The emitters' states it was drawn from, and their states after it.
    from: Vec<Emitter>,
    to: Vec<Emitter>,
    batches: Vec<ParticleBatch>,
}

/// Each emitter's births of the step at `time`, `dt` into its batch.
fn draw_into(emitters: &mut [Emitter], time: f64, dt: f32, batches: &mut Vec<ParticleBatch>) {
    batches.resize_with(emitters.len(), ParticleBatch::default);
    for (e, batch) in emitters.iter_mut().zip(batches.iter_mut()) {
        batch.clear();
        e.emit(time, dt, batch);
    }
}

impl Births {
    /// The step at `time`, `dt`'s batches, one per emitter: the draw made ahead when it has
    /// finished and was made from `emitters` as they are now, for this time and `dt` (the
    /// emitters then take the states it left them in); otherwise drawn now. Either way the
    /// emitters end in the same states and the batches hold the same births.
    pub fn draw(&mut self, emitters: &mut Vec<Emitter>, time: f64, dt: f32) -> &[ParticleBatch] {
        let ready = self
            .landing
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .take();
        match ready {
            Some(a) if a.time == time && a.dt == dt && a.from == *emitters => {
                *emitters = a.to;
                self.spare = std::mem::replace(&mut self.batches, a.batches);
            }
            stale => {
                if let Some(a) = stale {
                    self.spare = a.batches;
                }
                draw_into(emitters, time, dt, &mut self.batches);
            }
        }
        &self.batches
    }

    /// Starts drawing the step at `time`, `dt` from copies of `emitters` on a pool worker,
    /// for the next [`Births::draw`] to take. Nothing starts without emitters, with a pool of
    /// one thread, while the last draw ahead is still running, or when the last draw had
    /// fewer than [`DRAW_AHEAD_MIN`] births.
    pub fn draw_ahead(&mut self, emitters: &[Emitter], time: f64, dt: f32) {
        if emitters.is_empty()
            || self.len() < DRAW_AHEAD_MIN
            || rayon::current_num_threads() < 2
            || self.busy.load(Ordering::Acquire)
        {
            return;
        }
        let mut ahead = Ahead {
            time,
            dt,
            from: emitters.to_vec(),
            to: emitters.to_vec(),
            batches: std::mem::take(&mut self.spare),
        };
        self.busy.store(true, Ordering::Release);
        let (landing, busy) = (Arc::clone(&self.landing), Arc::clone(&self.busy));
        rayon::spawn(move || {
            draw_into(&mut ahead.to, ahead.time, ahead.dt, &mut ahead.batches);
            *landing.lock().unwrap_or_else(|p| p.into_inner()) = Some(ahead);
            busy.store(false, Ordering::Release);
        });
    }

    /// Takes the batches of the last [`Births::draw`] out, to be read while their owner is
    /// borrowed otherwise, and handed back with [`Births::restore`] (their allocations are
    /// kept for the next draw).
    pub fn take_batches(&mut self) -> Vec<ParticleBatch> {
        std::mem::take(&mut self.batches)
    }

    /// Hands back what [`Births::take_batches`] took.
    pub fn restore(&mut self, batches: Vec<ParticleBatch>) {
        self.batches = batches;
    }

    /// Births in the last draw, all emitters.
    pub fn len(&self) -> usize {
        self.batches.iter().map(ParticleBatch::len).sum()
    }

    /// Whether the last draw had no births.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Waits for a draw ahead to finish (tests).
    #[cfg(test)]
    fn settle(&self) {
        while self.busy.load(Ordering::Acquire) {
            std::thread::yield_now();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::fountain::Scale;
    use crate::scene::storm::{storm, StormConfig};

    /// The large storm's emitter: ~2,900 births a step, past [`DRAW_AHEAD_MIN`].
    fn emitters() -> Vec<Emitter> {
        let large = StormConfig {
            scale: Scale::Large,
            ..Default::default()
        };
        storm(&large).unwrap().emitters
    }

    fn columns(b: &[ParticleBatch]) -> Vec<Vec<u32>> {
        b.iter()
            .flat_map(|b| {
                (b.pos.iter().chain(&b.vel).chain([&b.mass, &b.death]))
                    .map(|c| c.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
            })
            .collect()
    }

    /// Drawn ahead or on the spot, a step's births and the emitters' states after them are
    /// the same bit for bit; a draw ahead from other states, or for another `dt`, is not used.
    #[test]
    fn births_drawn_ahead_are_the_births_drawn_now() {
        let dt = 1.0 / 60.0;
        let (mut now, mut early) = (emitters(), emitters());
        let (mut a, mut b) = (Births::default(), Births::default());
        let mut t = 0.0;
        let mut used = 0;
        for step in 0..20 {
            let want = columns(a.draw(&mut now, t, dt));
            b.draw_ahead(&early, t, dt);
            b.settle();
            used += usize::from(b.landing.lock().unwrap().is_some());
            let got = columns(b.draw(&mut early, t, dt));
            assert_eq!(got, want, "step {step}");
            assert!(!b.is_empty());
            assert_eq!(now, early);
            t += f64::from(dt);
        }
        // The pool has two threads at least wherever this runs in CI; with one, nothing is
        // drawn ahead and the test says so.
        assert_eq!(used > 0, rayon::current_num_threads() > 1);
        // Drawn ahead for another dt, or from emitters since changed: drawn again.
        b.draw_ahead(&early, t, 2.0 * dt);
        b.settle();
        let want = columns(a.draw(&mut now, t, dt));
        assert_eq!(columns(b.draw(&mut early, t, dt)), want);
        assert_eq!(now, early);
        t += f64::from(dt);
        b.draw_ahead(&early, t, dt);
        b.settle();
        early[0].rate *= 2.0;
        now[0].rate *= 2.0;
        let want = columns(a.draw(&mut now, t, dt));
        assert_eq!(columns(b.draw(&mut early, t, dt)), want);
        assert_eq!(now, early);
    }
}
