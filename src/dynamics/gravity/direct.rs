//! Direct summation in `f64`: every target against every source, O(N·M). The exact reference
//! that Barnes-Hut is measured against, and the solver for small N.
//!
//! Parallel over targets (each target's sum is one sequential lane-kernel call over the whole
//! source list, so results do not depend on the thread count).

use super::kernel::{accel_pot64, SourceList64};
use super::tidal::{tidal64, TidalOut};
use super::{check_bodies, Bodies};
use crate::error::Result;
use rayon::prelude::*;

/// Targets per parallel work item: a few hundred µs of work at N = 1,000 sources.
const TARGET_CHUNK: usize = 64;

/// Direct-sum gravity (G = 1, Plummer softening ε).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DirectSum {
    /// Plummer softening length ε.
    pub softening: f64,
}

impl DirectSum {
    /// A direct-sum solver.
    ///
    /// ```
    /// use slod::dynamics::gravity::{Bodies, DirectSum};
    /// let mut solver = DirectSum::new(0.0).unwrap();
    /// let (x, y, z, m) = ([0.0, 1.0], [0.0; 2], [0.0; 2], [1.0, 1.0]);
    /// let mut acc = [vec![], vec![], vec![]];
    /// solver.accelerations(Bodies::new([&x, &y, &z], &m), &mut acc).unwrap();
    /// assert_eq!(acc[0], vec![1.0, -1.0]); // unit masses one unit apart pull with G m / r² = 1
    /// ```
    pub fn new(softening: f64) -> Result<Self> {
        super::check_softening(softening)?;
        Ok(Self { softening })
    }

    /// Accelerations of every body from every body, into `acc` (resized). Returns the number
    /// of pair interactions.
    pub fn accelerations(&mut self, bodies: Bodies, acc: &mut [Vec<f64>; 3]) -> Result<u64> {
        self.accelerations_tidal(bodies, acc, None)
    }

    /// [`Self::accelerations`], and the tidal tensors into `tidal` when given.
    pub fn accelerations_tidal(
        &mut self,
        bodies: Bodies,
        acc: &mut [Vec<f64>; 3],
        tidal: Option<TidalOut>,
    ) -> Result<u64> {
        self.accelerations_from_tidal(bodies.pos, bodies, acc, tidal)
    }

    /// Accelerations of `targets` from `sources` (separate sets), into `acc` (resized).
    pub fn accelerations_from(
        &mut self,
        targets: [&[f64]; 3],
        sources: Bodies,
        acc: &mut [Vec<f64>; 3],
    ) -> Result<u64> {
        self.accelerations_from_tidal(targets, sources, acc, None)
    }

    /// [`Self::accelerations_from`], and the tidal tensors into `tidal` when given.
    pub fn accelerations_from_tidal(
        &mut self,
        targets: [&[f64]; 3],
        sources: Bodies,
        acc: &mut [Vec<f64>; 3],
        tidal: Option<TidalOut>,
    ) -> Result<u64> {
        check_bodies(&sources)?;
        super::check_positions(targets)?;
        super::check_smoothing(tidal.as_ref(), targets[0].len())?;
        let list = SourceList64::new(sources.pos, sources.mass);
        self.sum(targets, &list, acc, None);
        if let Some(tidal) = tidal {
            let eps2 = self.softening * self.softening;
            let n = targets[0].len();
            let (h2, wanted) = (tidal.smoothing2, tidal.wanted);
            let tt: Vec<([f64; 6], f64)> = (0..n)
                .into_par_iter()
                .with_min_len(TARGET_CHUNK)
                .map(|j| {
                    let t = [targets[0][j], targets[1][j], targets[2][j]];
                    if TidalOut::wants(wanted, j) {
                        tidal64(t, &list, eps2, h2[j])
                    } else {
                        ([0.0; 6], 1.0)
                    }
                })
                .collect();
            for (c, o) in tidal.out.iter_mut().enumerate() {
                o.clear();
                o.extend(tt.iter().map(|t| t.0[c]));
            }
            tidal.concentration.clear();
            tidal.concentration.extend(tt.iter().map(|t| t.1));
        }
        Ok((targets[0].len() * sources.len()) as u64)
    }

    /// Potential energy `−½ Σ_i Σ_{j≠i} m_i m_j / sqrt(r² + ε²)` of the bodies.
    pub fn potential_energy(&mut self, bodies: Bodies) -> Result<f64> {
        check_bodies(&bodies)?;
        let sources = SourceList64::new(bodies.pos, bodies.mass);
        let mut acc = [Vec::new(), Vec::new(), Vec::new()];
        let mut pot = Vec::new();
        self.sum(bodies.pos, &sources, &mut acc, Some(&mut pot));
        let eps2 = self.softening * self.softening;
        // The lane kernel includes each body's own term (r = 0, so −m/ε when ε > 0): remove it.
        let self_term = if eps2 > 0.0 { 1.0 / eps2.sqrt() } else { 0.0 };
        Ok(0.5
            * pot
                .iter()
                .zip(bodies.mass)
                .map(|(&p, &m)| m * (p + m * self_term))
                .sum::<f64>())
    }

    fn sum(
        &self,
        targets: [&[f64]; 3],
        sources: &SourceList64,
        acc: &mut [Vec<f64>; 3],
        pot: Option<&mut Vec<f64>>,
    ) {
        let n = targets[0].len();
        let eps2 = self.softening * self.softening;
        let mut out = vec![([0.0f64; 3], 0.0f64); n];
        out.par_chunks_mut(TARGET_CHUNK)
            .enumerate()
            .for_each(|(k, chunk)| {
                for (i, o) in chunk.iter_mut().enumerate() {
                    let j = k * TARGET_CHUNK + i;
                    *o = accel_pot64([targets[0][j], targets[1][j], targets[2][j]], sources, eps2);
                }
            });
        for (a, v) in acc.iter_mut().enumerate() {
            v.clear();
            v.extend(out.iter().map(|o| o.0[a]));
        }
        if let Some(p) = pot {
            p.clear();
            p.extend(out.iter().map(|o| o.1));
        }
    }
}
