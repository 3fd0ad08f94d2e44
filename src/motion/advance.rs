//! The per-block kernels of [`super::PhiStore`]'s passes (the linear motion model, beyond the
//! paper; see [`crate::motion`]): the variational half-kick under self-gravity, the drag and
//! drag-and-shear updates, and the turbulent update with the centres' step, all whole-lane
//! operations on one block; and the drag step's Jacobians on [`LANES`] states at once.

use super::lanes::{add, mul, scale, splat, sub, Lanes, LANES};
use super::{PhiBlock, TidalBlock, WindJacobianBlock};
use crate::dynamics::field::Kernel;
use crate::dynamics::noise::Lane;
use crate::dynamics::turbulence::TurbulenceKernel;
use crate::dynamics::{f32_lanes, lanes_of};

/// [`super::PhiStore::kick`] on one block (tail lanes past `m` get `T = 0`: unchanged).
#[inline(always)]
pub(super) fn kick_block(
    b: &mut PhiBlock,
    tb: &mut TidalBlock,
    tidal: &[Vec<f64>; 6],
    start: usize,
    m: usize,
    h: f32,
) {
    let mut t = [[0.0f32; LANES]; 6];
    if m == 0 {
        return;
    }
    for (c, tc) in t.iter_mut().enumerate() {
        for (l, v) in tidal[c][start..start + m].iter().enumerate() {
            tc[l] = h * *v as f32;
        }
    }
    // h·T as a row-major 3×3 of lane arrays.
    let ht = [t[0], t[3], t[4], t[3], t[1], t[5], t[4], t[5], t[2]];
    let (xm, pm) = (tb.x, b.p);
    for row in 0..3 {
        for k in 0..3 {
            // (h·T·(I + X))[row][k] = h·T[row][k] + Σ_j h·T[row][j]·X[j][k].
            let mut dy = splat(0.0);
            let mut dv = splat(0.0);
            for j in 0..3 {
                dy = add(dy, mul(ht[3 * row + j], xm[3 * j + k]));
                dv = add(dv, mul(ht[3 * row + j], pm[3 * j + k]));
            }
            dy = add(dy, ht[3 * row + k]);
            tb.y[3 * row + k] = add(tb.y[3 * row + k], dy);
            b.v[3 * row + k] = add(b.v[3 * row + k], dv);
        }
    }
}

/// Advances one block of Φ: lanes `0..m` are slots `start..start + m` (the tail lanes of the
/// last block advance too, from a state at rest: harmless, and no branch).
#[inline(always)]
pub(super) fn advance_block<const SHEAR: bool>(
    b: &mut PhiBlock,
    kernel: &Kernel<f32>,
    centre: &[Vec<f64>; 3],
    velocity: &[Vec<f64>; 3],
    start: usize,
    m: usize,
    dt: f32,
) {
    let (pos, vel) = gather(centre, velocity, start, m);
    let mut u = [splat(0.0); 3];
    for a in 0..3 {
        let w = add(
            splat(kernel.wind_base[a]),
            scale(kernel.wind_shear[a], pos[1]),
        );
        u[a] = sub(vel[a], w);
    }
    let slip = SlipJacobian::new(kernel, u, dt);
    // c = (I − A)·shear.
    let mut c = [splat(0.0); 3];
    if SHEAR {
        let a_shear = slip.apply(kernel.wind_shear.map(splat));
        for (r, cr) in c.iter_mut().enumerate() {
            *cr = sub(splat(kernel.wind_shear[r]), a_shear[r]);
        }
    }
    // V' = c ⊗ P[y,:] + A·V, P' = P + dt·V'; y' = (1 + x_y)·c + A·y, x' = x + dt·y'.
    // Every operation is on whole lane arrays: one vector instruction each; A·V column by
    // column through A's rank-one form.
    let (pm, vm) = (b.p, b.v);
    for k in 0..3 {
        let av = slip.apply([vm[k], vm[3 + k], vm[6 + k]]);
        for row in 0..3 {
            let mut s = av[row];
            if SHEAR {
                s = add(s, mul(c[row], pm[3 + k]));
            }
            b.v[3 * row + k] = s;
            b.p[3 * row + k] = add(pm[3 * row + k], scale(dt, s));
        }
    }
    if SHEAR {
        let (xs, ys) = (b.x, b.y);
        let one_x = add(splat(1.0), xs[1]);
        let ay = slip.apply(ys);
        for row in 0..3 {
            let y = add(mul(one_x, c[row]), ay[row]);
            b.y[row] = y;
            b.x[row] = add(xs[row], scale(dt, y));
        }
    }
}

/// Slots `start..start + m` of the centres' and velocities' `f64` columns as `f32` lanes
/// (lanes past `m` at zero).
#[inline(always)]
fn gather(
    centre: &[Vec<f64>; 3],
    velocity: &[Vec<f64>; 3],
    start: usize,
    m: usize,
) -> ([Lanes; 3], [Lanes; 3]) {
    // Plain loops, not `std::array::from_fn` (see `SlipJacobian::new`).
    let (mut pos, mut vel) = ([[0.0f32; LANES]; 3], [[0.0f32; LANES]; 3]);
    for a in 0..3 {
        pos[a] = f32_lanes(&centre[a][start..start + m]);
        vel[a] = f32_lanes(&velocity[a][start..start + m]);
    }
    (pos, vel)
}

/// What a turbulent step's blocks need to expand the wind about their last evaluation: the
/// step's simulated time, and the squared distance a centre may have moved from where the
/// wind was evaluated before it is evaluated again.
#[derive(Debug, Clone, Copy)]
pub(super) struct Near {
    pub time: f64,
    pub reach2: f32,
    /// The velocity the gust pattern drifts at (the turbulence's mean wind): how far a centre
    /// has moved is measured against the pattern.
    pub drift: [f32; 3],
}

/// [`super::PhiStore::advance_turbulent`] on one block: lanes `0..m` are the slots of `s` (centre
/// xyz, velocity xyz; the tail lanes of the last block advance from the origin at rest,
/// harmless and branch-free). The wind at each lane's centre (SIMD across the lanes), with its
/// Jacobian `W` and rate (the noise with Hessians) when `refresh` is set; otherwise `jb`'s
/// last evaluation expanded to first order while the block's centres are within `near`'s
/// reach of it, or the noise without Hessians where one is not, and `W` reused; then `A`,
/// `C = (I − A)·W` and `J·Φ` as whole-lane operations, then the centres' `f64` step toward
/// that wind. [`Kernel::jacobian_turbulent`]
/// is the scalar reference (`tests/turbulence.rs`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn advance_block_turbulent(
    b: &mut PhiBlock,
    tb: &mut TidalBlock,
    jb: &mut WindJacobianBlock,
    refresh: bool,
    near: Near,
    kernel: &Kernel<f32>,
    centre_kernel: &Kernel<f64>,
    tk: &TurbulenceKernel<f32>,
    s: [&mut [f64]; 6],
    dt64: f64,
) {
    let dt = dt64 as f32;
    let m = s[0].len();
    let (mut pos, mut vel) = ([[0.0f32; LANES]; 3], [[0.0f32; LANES]; 3]);
    for a in 0..3 {
        pos[a] = f32_lanes(s[a]);
        vel[a] = f32_lanes(s[3 + a]);
    }
    // The wind and its Jacobian (the Hessians) on a refresh; else the last evaluation's
    // first-order expansion while every centre is near where it was then (the lanes past
    // `m` hold no slot and sit at the origin on both sides); else the wind alone.
    // Plain loops here, not `std::array::from_fn` (see `SlipJacobian::new`).
    let since = (near.time - jb.time) as f32;
    let (mut moved, mut across) = ([splat(0.0); 3], [splat(0.0); 3]);
    for a in 0..3 {
        moved[a] = sub(pos[a], jb.at[a]);
        across[a] = sub(moved[a], splat(near.drift[a] * since));
    }
    let mut gone = splat(0.0);
    for l in 0..LANES {
        gone[l] =
            across[0][l] * across[0][l] + across[1][l] * across[1][l] + across[2][l] * across[2][l];
    }
    let expand = !refresh && gone.iter().all(|&d| d <= near.reach2);
    let w: [Lanes; 3] = if refresh {
        let air = kernel.turbulent_air::<true>(tk, &pos.map(Lane));
        jb.w = std::array::from_fn(|e| air.jac[e / 3][e % 3].0);
        jb.wind = air.w.map(|x| x.0);
        jb.rate = air.rate.map(|x| x.0);
        jb.at = pos;
        jb.time = near.time;
        jb.fresh = true;
        jb.wind
    } else if expand {
        let mut w = [splat(0.0); 3];
        for (r, wr) in w.iter_mut().enumerate() {
            let mut x = add(jb.wind[r], scale(since, jb.rate[r]));
            for (k, d) in moved.iter().enumerate() {
                x = add(x, mul(jb.w[3 * r + k], *d));
            }
            *wr = x;
        }
        w
    } else {
        kernel
            .turbulent_air::<false>(tk, &pos.map(Lane))
            .w
            .map(|x| x.0)
    };
    // The centres' step (the kernel's drag step, in f64) toward the wind just evaluated, the
    // block's lanes at once (the tail lanes past `m` step from rest at the origin in still
    // air: no NaN, and discarded).
    let (mut p, mut v, mut wind) = (
        [[0.0f64; LANES]; 3],
        [[0.0f64; LANES]; 3],
        [[0.0; LANES]; 3],
    );
    for a in 0..3 {
        p[a] = lanes_of(s[a], |x| x);
        v[a] = lanes_of(s[3 + a], |x| x);
        for l in 0..LANES {
            wind[a][l] = f64::from(w[a][l]);
        }
    }
    centre_kernel.drag_step_toward_lanes(&wind, &mut p, &mut v, dt64);
    for a in 0..3 {
        s[a][..m].copy_from_slice(&p[a][..m]);
        s[3 + a][..m].copy_from_slice(&v[a][..m]);
    }
    let mut u = [splat(0.0); 3];
    for ax in 0..3 {
        u[ax] = sub(vel[ax], w[ax]);
    }
    let slip = SlipJacobian::new(kernel, u, dt);
    // C = W − A·W, column by column.
    let wj = &jb.w;
    let mut c = [[splat(0.0); 3]; 3];
    for k in 0..3 {
        let aw = slip.apply([wj[k], wj[3 + k], wj[6 + k]]);
        for r in 0..3 {
            c[r][k] = sub(wj[3 * r + k], aw[r]);
        }
    }
    // Y' = C·(I + X) + A·Y, V' = C·P + A·V, X' = X + dt·Y', P' = P + dt·V', a column at a
    // time: column k of each new block reads only column k of the old ones, so only that is
    // copied before it is overwritten (a copy of the four whole blocks, 1.2 KB, was 12 % of
    // the pass's samples in `memcpy`).
    for k in 0..3 {
        let ay = slip.apply([tb.y[k], tb.y[3 + k], tb.y[6 + k]]);
        let av = slip.apply([b.v[k], b.v[3 + k], b.v[6 + k]]);
        let xk = [tb.x[k], tb.x[3 + k], tb.x[6 + k]];
        let pk = [b.p[k], b.p[3 + k], b.p[6 + k]];
        for row in 0..3 {
            let mut y = add(c[row][k], ay[row]);
            let mut v = av[row];
            for j in 0..3 {
                y = add(y, mul(c[row][j], xk[j]));
                v = add(v, mul(c[row][j], pk[j]));
            }
            tb.y[3 * row + k] = y;
            b.v[3 * row + k] = v;
            tb.x[3 * row + k] = add(xk[row], scale(dt, y));
            b.p[3 * row + k] = add(pk[row], scale(dt, v));
        }
    }
}

/// `A = ∂v'/∂v` of one drag step per lane, from the slip `u` (velocity less the air's): the
/// lane twin of `Kernel::slip_jacobian`, shared by the drag-and-shear and turbulent Φ updates.
/// The implicit drag step makes it rank one off a multiple of the identity,
/// `A = inv·(I − (f·q) ⊗ u)` with `s = |u|`, `inv = 1/(1 + k·dt·s)`, `f = inv·k·dt/s` and
/// `q = u + g·dt`, so `A·m = inv·(m − f·q·(u·m))`: 11 lane operations a column instead of 15,
/// and A's nine lane arrays are never formed (the update spilled registers with them: a
/// drag-and-shear block was ~1,000 instructions).
struct SlipJacobian {
    inv: Lanes,
    fq: [Lanes; 3],
    u: [Lanes; 3],
}

impl SlipJacobian {
    // Plain loops, not `std::array::from_fn`: its closures kept the Jacobian from vectorising
    // (a microbenchmark of the drag-and-shear update over 32,768 slots: 13.8-15.5 -> 8.5-8.8
    // ns a slot).
    #[inline(always)]
    fn new(kernel: &Kernel<f32>, u: [Lanes; 3], dt: f32) -> Self {
        let kdt = kernel.k * dt;
        let (mut inv, mut f) = ([0.0f32; LANES], [0.0f32; LANES]);
        for l in 0..LANES {
            let s = (u[0][l] * u[0][l] + u[1][l] * u[1][l] + u[2][l] * u[2][l]).sqrt();
            inv[l] = 1.0 / (1.0 + kdt * s);
            f[l] = if s > 0.0 { inv[l] * kdt / s } else { 0.0 };
        }
        let mut fq = [splat(0.0); 3];
        for (r, fqr) in fq.iter_mut().enumerate() {
            *fqr = mul(f, add(u[r], splat(kernel.g[r] * dt)));
        }
        Self { inv, fq, u }
    }

    /// `A·m` for one column `m`.
    #[inline(always)]
    fn apply(&self, m: [Lanes; 3]) -> [Lanes; 3] {
        let um = add(
            add(mul(self.u[0], m[0]), mul(self.u[1], m[1])),
            mul(self.u[2], m[2]),
        );
        let mut out = [splat(0.0); 3];
        for (r, o) in out.iter_mut().enumerate() {
            *o = mul(self.inv, sub(m[r], mul(self.fq[r], um)));
        }
        out
    }
}
