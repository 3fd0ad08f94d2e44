//! The Barnes-Hut evaluation (the paper's reference \[1\], §3): every target group walks the
//! source trees once ([`super::walk`]) and runs the lane kernels
//! ([`crate::dynamics::gravity::kernel`], [`crate::dynamics::gravity::tidal`]) for each of its
//! targets, in parallel over the groups; the results go back to the targets' input order.

use super::build::Tree;
use super::walk::gather;
use crate::dynamics::gravity::kernel::{accel, accel_quad, potential, QuadList, SourceList};
use crate::dynamics::gravity::tidal::{accel_tidal, TidalOut, TIDAL};
use rayon::prelude::*;

#[derive(Clone, Copy, PartialEq)]
pub(super) enum Kind {
    /// Accelerations; with quadrupoles when `true`.
    Accel(bool),
    /// Accelerations (with quadrupoles when `true`) and monopole tidal tensors.
    Tidal(bool),
    /// Potentials (monopoles only).
    Potential,
}

/// Walks `sources` once per group of `targets` and runs the kernel for each target; writes
/// accelerations (or, for [`Kind::Potential`], potentials into `out[0]`) in the targets' input
/// order, and for [`Kind::Tidal`] the tidal tensors into `tidal`. Returns the interactions.
pub(super) fn evaluate(
    targets: &Tree,
    sources: &[&Tree],
    eps2: f32,
    kind: Kind,
    out: &mut [Vec<f64>; 3],
    tidal: Option<TidalOut>,
) -> u64 {
    let n = targets.order.len();
    let smoothing = tidal.as_ref().map(|t| t.smoothing2);
    let wanted = tidal.as_ref().and_then(|t| t.wanted);
    // Per sorted target: acceleration (or potential), and with tidal tensors their components
    // and the concentration (a second buffer, so that plain accelerations move no more bytes).
    let mut sorted = vec![[0.0f32; 3]; n];
    let mut extra = vec![[0.0f32; TIDAL + 1]; if tidal.is_some() { n } else { 0 }];
    // Groups partition the sorted targets in order, so each gets its own output slices.
    let mut slices = Vec::with_capacity(targets.groups.len());
    let (mut rest, mut rest_extra) = (&mut sorted[..], &mut extra[..]);
    for &(_, c) in targets.groups {
        let (h, t) = rest.split_at_mut(c as usize);
        // Without tidal tensors `extra` is empty and every group's part of it too.
        let (he, te) = rest_extra.split_at_mut((c as usize).min(rest_extra.len()));
        slices.push((h, he));
        (rest, rest_extra) = (t, te);
    }
    let quads_on = matches!(kind, Kind::Accel(true) | Kind::Tidal(true));
    let interactions: u64 = slices
        .into_par_iter()
        .zip(targets.groups.par_iter())
        .map_init(
            || (SourceList::default(), QuadList::default()),
            |(list, quads), ((dst, dst_extra), &(st, c))| {
                let (st, c) = (st as usize, c as usize);
                let (tx, ty, tz) = (
                    &targets.x[st..st + c],
                    &targets.y[st..st + c],
                    &targets.z[st..st + c],
                );
                let lo = [min(tx), min(ty), min(tz)];
                let hi = [max(tx), max(ty), max(tz)];
                list.clear();
                quads.clear();
                for src in sources {
                    gather(src, lo, hi, list, quads_on.then_some(&mut *quads));
                }
                let used = (list.len() + quads.len()) as u64;
                list.pad();
                quads.pad();
                let add = |a: [f32; 3], b: [f32; 3]| [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
                for (k, d) in dst.iter_mut().enumerate() {
                    let t = [tx[k], ty[k], tz[k]];
                    let j = targets.order[st + k] as usize;
                    let h2 = smoothing.map_or(0.0, |h| h[j] as f32);
                    // A target whose tensor is not wanted takes the plain kernel (the same
                    // acceleration, bit for bit) at about half the cost.
                    let kind = match kind {
                        Kind::Tidal(q) if !TidalOut::wants(wanted, j) => Kind::Accel(q),
                        k => k,
                    };
                    let (a, tt, conc) = match kind {
                        Kind::Accel(false) => (accel(t, list, eps2), [0.0; TIDAL], 1.0),
                        Kind::Accel(true) => (
                            add(accel(t, list, eps2), accel_quad(t, quads, eps2)),
                            [0.0; TIDAL],
                            1.0,
                        ),
                        Kind::Tidal(false) => accel_tidal(t, list, eps2, h2),
                        Kind::Tidal(true) => {
                            // The concentration of the opened part (accepted nodes are far).
                            let (a, t1, c) = accel_tidal(t, list, eps2, h2);
                            let (_, t2, _) = accel_tidal(t, &quads.mono, eps2, h2);
                            (
                                add(a, accel_quad(t, quads, eps2)),
                                std::array::from_fn(|j| t1[j] + t2[j]),
                                c,
                            )
                        }
                        Kind::Potential => {
                            ([potential(t, list, eps2), 0.0, 0.0], [0.0; TIDAL], 1.0)
                        }
                    };
                    *d = a;
                    if let Some(e) = dst_extra.get_mut(k) {
                        e[..TIDAL].copy_from_slice(&tt);
                        e[TIDAL] = conc;
                    }
                }
                used * c as u64
            },
        )
        .sum();
    let mut rank = vec![0u32; n];
    for (s, &i) in targets.order.iter().enumerate() {
        rank[i as usize] = s as u32;
    }
    let axes = if kind == Kind::Potential { 1 } else { 3 };
    let unsort = |o: &mut Vec<f64>, value: &(dyn Fn(usize) -> f32 + Sync)| {
        o.resize(n, 0.0);
        o.par_iter_mut()
            .zip(rank.par_iter())
            .for_each(|(v, &r)| *v = f64::from(value(r as usize)));
    };
    for (a, o) in out.iter_mut().enumerate().take(axes) {
        unsort(o, &|r| sorted[r][a]);
    }
    if let Some(tidal) = tidal {
        for (j, o) in tidal.out.iter_mut().enumerate() {
            unsort(o, &|r| extra[r][j]);
        }
        unsort(tidal.concentration, &|r| extra[r][TIDAL]);
    }
    interactions
}

fn min(v: &[f32]) -> f32 {
    v.iter().copied().fold(f32::INFINITY, f32::min)
}

fn max(v: &[f32]) -> f32 {
    v.iter().copied().fold(f32::NEG_INFINITY, f32::max)
}
