//! Kick-drift-kick leapfrog, fixed step: `v += a h/2; x += v h; a = F(x); v += a h/2`.
//! Symplectic and time-reversible, second order; one force evaluation a step because the
//! closing kick's acceleration is kept for the next step's opening kick.
//!
//! The two halves are plain streaming loops over `f64` arrays (structure of arrays), split in
//! parallel chunks; every element is independent, so results do not depend on the thread count.

use super::CHUNK;
use rayon::prelude::*;

/// `v += a · h` on every axis.
pub fn kick(vel: &mut [Vec<f64>; 3], acc: &[Vec<f64>; 3], h: f64) {
    for (v, a) in vel.iter_mut().zip(acc) {
        v.par_chunks_mut(CHUNK)
            .zip(a.par_chunks(CHUNK))
            .for_each(|(v, a)| v.iter_mut().zip(a).for_each(|(v, a)| *v += a * h));
    }
}

/// `x += v · dt` on every axis.
pub fn drift(pos: &mut [Vec<f64>; 3], vel: &[Vec<f64>; 3], dt: f64) {
    kick(pos, vel, dt);
}
