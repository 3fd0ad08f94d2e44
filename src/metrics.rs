//! Error metrics against a reference run (`../shared/DESIGN.md`): runs compared share a seed,
//! so the same particles are born with the same ids.
//!
//! * **Position error**: RMS over particles alive in both runs of `|x − x_ref|`, divided by the
//!   diagonal of the reference's bounding box. Dimensionless; 0 for identical states.
//! * **Density error**: both states projected onto a 128×128 grid over the view rectangle (x–y),
//!   mass-weighted, smoothed by a 3×3 box; half the L1 difference of the normalised maps.
//!   0 = same picture, 1 = disjoint. This is the "visual appearance" measure.
//! * **Energy drift** (N-body): `|E(t) − E(0)| / |E(0)|` of the particles' total energy
//!   (kinetic plus softened potential), see [`crate::system::ParticleStates::total_energy`].
//! * **Momentum drift** (N-body): `|P(t) − P(0)| / Σ m|v|(0)`.
//! * **Lagrangian radii error** (N-body): the radii about the centre of mass that enclose 10,
//!   50 and 90 % of the mass; the mean over the three of `|r / r_ref − 1|`.
//! * **Relative force error** (N-body): per body `|a − a_ref| / |a_ref|` against direct `f64`
//!   summation; RMS, 99th percentile and maximum over bodies.

use crate::roi::Aabb;

/// Particles as positions, masses and ids, in any order.
#[derive(Debug, Clone, Copy)]
pub struct Snapshot<'a> {
    /// Positions per axis.
    pub pos: [&'a [f32]; 3],
    /// Masses.
    pub mass: &'a [f32],
    /// Stable ids.
    pub id: &'a [crate::store::ParticleId],
}

/// RMS position error relative to the reference's bounding-box diagonal, over particles alive
/// in both; `None` when no particle is shared.
pub fn position_error(reference: Snapshot, test: Snapshot) -> Option<f64> {
    let max_id = reference.id.iter().chain(test.id).copied().max()?.raw() as usize;
    let mut at = vec![u32::MAX; max_id + 1];
    for (i, &id) in reference.id.iter().enumerate() {
        at[id.raw() as usize] = i as u32;
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for i in 0..reference.id.len() {
        for a in 0..3 {
            let x = f64::from(reference.pos[a][i]);
            lo[a] = lo[a].min(x);
            hi[a] = hi[a].max(x);
        }
    }
    let diag = (0..3)
        .map(|a| (hi[a] - lo[a]).powi(2))
        .sum::<f64>()
        .sqrt()
        .max(f64::MIN_POSITIVE);
    let (mut sum, mut n) = (0.0, 0usize);
    for (j, &id) in test.id.iter().enumerate() {
        let i = at[id.raw() as usize];
        if i == u32::MAX {
            continue;
        }
        let d2: f64 = (0..3)
            .map(|a| (f64::from(test.pos[a][j]) - f64::from(reference.pos[a][i as usize])).powi(2))
            .sum();
        sum += d2;
        n += 1;
    }
    (n > 0).then(|| (sum / n as f64).sqrt() / diag)
}

/// Side of the density grid.
pub const DENSITY_GRID: usize = 128;

/// The smoothed, normalised mass map of a snapshot over `view`'s x–y rectangle.
pub fn density_map(s: Snapshot, view: &Aabb) -> Vec<f64> {
    let g = DENSITY_GRID;
    let mut raw = vec![0.0f64; g * g];
    let (x0, y0) = (view.min.x, view.min.y);
    let (sx, sy) = (g as f32 / (view.max.x - x0), g as f32 / (view.max.y - y0));
    for i in 0..s.mass.len() {
        let (fx, fy) = ((s.pos[0][i] - x0) * sx, (s.pos[1][i] - y0) * sy);
        if fx >= 0.0 && fy >= 0.0 && (fx as usize) < g && (fy as usize) < g {
            raw[fy as usize * g + fx as usize] += f64::from(s.mass[i]);
        }
    }
    let mut out = vec![0.0f64; g * g];
    for y in 0..g {
        for x in 0..g {
            let mut acc = 0.0;
            for yy in y.saturating_sub(1)..(y + 2).min(g) {
                for xx in x.saturating_sub(1)..(x + 2).min(g) {
                    acc += raw[yy * g + xx];
                }
            }
            out[y * g + x] = acc;
        }
    }
    let total: f64 = out.iter().sum();
    if total > 0.0 {
        out.iter_mut().for_each(|v| *v /= total);
    }
    out
}

/// Half the L1 distance of the two density maps: 0 same, 1 disjoint.
pub fn density_error(reference: Snapshot, test: Snapshot, view: &Aabb) -> f64 {
    let a = density_map(reference, view);
    let b = density_map(test, view);
    0.5 * a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum::<f64>()
}

/// Relative force errors over bodies (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ForceError {
    /// Root mean square of the per-body relative errors.
    pub rms: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

/// Relative force error of `test` against `reference` (accelerations per axis, same order).
/// Bodies whose reference acceleration is zero are skipped; with arrays of unequal length the
/// shortest sets how many bodies are compared.
pub fn force_error(test: &[Vec<f64>; 3], reference: &[Vec<f64>; 3]) -> ForceError {
    let n = test
        .iter()
        .chain(reference)
        .map(Vec::len)
        .min()
        .unwrap_or(0);
    let mut e: Vec<f64> = (0..n)
        .filter_map(|i| {
            let r2: f64 = (0..3).map(|a| reference[a][i].powi(2)).sum();
            let d2: f64 = (0..3).map(|a| (test[a][i] - reference[a][i]).powi(2)).sum();
            (r2 > 0.0).then(|| (d2 / r2).sqrt())
        })
        .collect();
    if e.is_empty() {
        return ForceError {
            rms: 0.0,
            p99: 0.0,
            max: 0.0,
        };
    }
    e.sort_by(f64::total_cmp);
    let rms = (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
    let p99 = e[((e.len() - 1) as f64 * 0.99).round() as usize];
    ForceError {
        rms,
        p99,
        max: e[e.len() - 1],
    }
}

/// Mass fractions of the Lagrangian radii.
pub const LAGRANGIAN_FRACTIONS: [f64; 3] = [0.1, 0.5, 0.9];

/// Radii about the centre of mass enclosing 10, 50 and 90 % of the mass (zeros without mass).
pub fn lagrangian_radii(pos: [&[f64]; 3], mass: &[f64]) -> [f64; 3] {
    let total: f64 = mass.iter().sum();
    if total <= 0.0 {
        return [0.0; 3];
    }
    let com: [f64; 3] =
        std::array::from_fn(|a| pos[a].iter().zip(mass).map(|(x, m)| x * m).sum::<f64>() / total);
    let mut r: Vec<(f64, f64)> = (0..mass.len())
        .map(|i| {
            let d2: f64 = (0..3).map(|a| (pos[a][i] - com[a]).powi(2)).sum();
            (d2.sqrt(), mass[i])
        })
        .collect();
    r.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out = [0.0; 3];
    let mut acc = 0.0;
    let mut k = 0;
    for &(ri, mi) in &r {
        acc += mi;
        while k < 3 && acc >= LAGRANGIAN_FRACTIONS[k] * total {
            out[k] = ri;
            k += 1;
        }
    }
    out
}

/// Mean relative difference of Lagrangian radii, `mean |r / r_ref − 1|` (radii of zero in the
/// reference are skipped).
pub fn lagrangian_error(reference: [f64; 3], test: [f64; 3]) -> f64 {
    let terms: Vec<f64> = (0..3)
        .filter(|&k| reference[k] > 0.0)
        .map(|k| (test[k] / reference[k] - 1.0).abs())
        .collect();
    terms.iter().sum::<f64>() / terms.len().max(1) as f64
}

/// Momentum drift `|p1 − p0| / scale`, with `scale` = Σ m|v| at the start.
pub fn momentum_drift(p0: [f64; 3], p1: [f64; 3], scale: f64) -> f64 {
    let d: f64 = (0..3).map(|a| (p1[a] - p0[a]).powi(2)).sum::<f64>().sqrt();
    if scale > 0.0 {
        d / scale
    } else {
        d
    }
}
