//! Turbulent wind: curl noise (Bridson, Houriham and Nordenstam, "Curl-noise for procedural
//! fluid flow", SIGGRAPH 2007), the wind of the `storm` scene (beyond the paper, whose §6.1
//! wind is smooth; it is the case the paper's claim, that SLODs pay where dynamics are
//! complicated, is about).
//!
//! **The field.** The wind is `w(p, t) = mean + ∇ × ψ(p, t)` with a vector potential of
//! [`OCTAVES`] octaves of 3-D simplex noise ([`crate::dynamics::noise`]): octave `o` has length
//! `L_o = L / 2^o` and speed `a_o = A·c / 2^o`,
//!
//! `ψ_o(p, t) = a_o L_o · N(p / L_o + s_o − (mean + e·u_o)·t / L_o)`
//!
//! with `N` three independent noise fields, `s_o` a seeded offset and `u_o` a fixed unit
//! vector per octave. So `∇ × ψ_o = a_o · (∇_q × N)`: the curl needs only the noise's
//! gradient, and the wind's Jacobian `∂w/∂p = Σ_o (a_o / L_o) · ∂(∇_q × N)/∂q` only its
//! Hessian. The field is **divergence-free by construction** (the divergence of a curl; in
//! the discrete code `tr ∂w/∂p` is a sum of Hessian entries that cancel to rounding). The
//! pattern is carried by the mean wind (Taylor's frozen turbulence) and each octave also
//! slides at the evolution speed `e` along its own `u_o`, so the gusts change shape over time
//! (`e = 0`: a frozen pattern carried by the mean wind). `c` ([`AMPLITUDE_NORM`]) makes `A`
//! the RMS of each wind component about the mean (measured by a test).
//!
//! **Costs.** Per point: [`OCTAVES`] lattice walks of 4 corners, 3 gradients a corner. The
//! particles' kernel evaluates it in `f32` inside the loop over SoA lanes
//! ([`crate::dynamics::field::Kernel::advance_all`]); the clusters' Φ update evaluates it at
//! each centre with the Hessians (about as costly again), and with them `∂w/∂t` (each
//! octave's pattern drifts at the mean wind plus its slide, so `∂w_o/∂t = −W_o·drift_o`),
//! every [`crate::dynamics::field::FieldForces::jacobian_every`] steps; in between a centre
//! takes the first-order expansion of that evaluation in place and time
//! ([`crate::motion::WindJacobianBlock`]), within a few thousandths of the amplitude
//! (`tests/turbulence.rs`).
//!
//! **What the linear model neglects** ([`Turbulence::curvature_bound`],
//! [`Turbulence::curvature_rms`], [`crate::tree::rules::turbulent_error`]). Over a cluster of
//! radius `R` the wind departs from its linearisation at the centre by at most `½·κ·R²`, with
//! `κ` the bound on its second derivatives (by about `½·κ_rms·R²` at a typical point, a fifth
//! of it): `κ = K₃ Σ_o 2^o · A / L²` (`K₃`, [`CURVATURE_NORM`], bounds the curl noise's
//! second derivative; a test samples it). The finest octave dominates (an octave's
//! `a_o / L_o²` doubles each octave: 4/7 of `κ` with three octaves). The length scale is the
//! noise lattice's spacing; the gusts it makes are about half of it across. Where the linear part
//! is about `|∂w/∂p|·R ≈ K₂ (a_2 / L_2)·R`, the neglected part is as large once `R` reaches
//! `2·K₂/K₃·L_2`, of the order of the finest length `L_2 = L/4`
//! ([`Turbulence::finest_length`]): a cluster wider than that is not in one linear piece of
//! the flow, however short its time since the rebase, and the error rule splits it.

// Index loops over axes and lanes are the point here: they unroll into whole-lane vector
// operations, and read as the formulas in the docs.
#![allow(clippy::needless_range_loop)]

use crate::dynamics::field::Real;
use crate::dynamics::noise::{self, by_axis, Lane};
use crate::error::{finite, finite3, within_magnitude, within_magnitude3, Result, SlodError};
use glam::Vec3;

/// Octaves of noise in the potential.
pub const OCTAVES: usize = 3;

/// Scale of each octave's curl so that [`Turbulence::amplitude`] is the RMS of each wind
/// component about the mean over all octaves: the unit-scaled three-octave curl noise has an
/// RMS of 0.0262 per component (10⁶ samples), and `tests/turbulence.rs` samples that the
/// scaled one's is the amplitude within 3 %.
pub const AMPLITUDE_NORM: f64 = 38.2;

/// `K₃`: the wind's second derivative along a unit direction, `|∂²w/∂e²|`, is at most
/// `K₃ · Σ_o 2^o · A / L²` (`A` the amplitude, `L` the length scale). The largest of 10⁶
/// samples of the three-octave field was `1158·A/L²`, i.e. `165·Σ_o 2^o·A/L²`; this is it with
/// a 1.2 margin (`tests/turbulence.rs` samples other points and another seed against it). A
/// typical point's is several times smaller: the bound makes the error rule conservative.
pub const CURVATURE_NORM: f64 = 200.0;

/// `K₃` for the typical point: the RMS over the field (and over directions) of
/// `|∂²w/∂e²|` is `K₃,rms · Σ_o 2^o · A / L²`: 280·A/L² sampled at 3·10⁵ points, i.e. 40 per
/// `Σ_o 2^o = 7` (the median is 235·A/L², the 99th percentile 607, the largest 1,134).
/// `tests/turbulence.rs` samples it within 10 %.
pub const CURVATURE_RMS_NORM: f64 = 40.0;

/// The unit directions along which the octaves slide (see the module docs): no two alike,
/// none along an axis, so the octaves' patterns drift apart in every view.
const SLIDE: [[f64; 3]; OCTAVES] = [[0.0, 0.6, 0.8], [0.8, 0.0, -0.6], [-0.6, -0.8, 0.0]];

/// A turbulent wind (see the module docs). Only meaningful with drag: the air moves the
/// particles through drag.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Turbulence {
    /// Mean wind, m/s.
    pub mean: Vec3,
    /// RMS of each wind component about the mean, m/s.
    pub amplitude: f32,
    /// Length of the largest octave, m; octave `o` has `length_scale / 2^o`.
    pub length_scale: f32,
    /// Speed at which the octaves slide over one another, m/s (0: a frozen pattern carried by
    /// the mean wind).
    #[serde(default)]
    pub evolution: f32,
    /// Which pattern (any number; the same number gives the same wind).
    #[serde(default)]
    pub seed: u32,
}

/// Shortest length scale of a turbulent wind, m.
pub const MIN_LENGTH_SCALE: f32 = 1e-3;

impl Turbulence {
    /// A checked turbulent wind.
    ///
    /// ```
    /// use slod::dynamics::turbulence::Turbulence;
    /// use glam::Vec3;
    /// let t = Turbulence::new(Vec3::new(4.0, 0.0, 1.0), 1.5, 40.0, 0.3, 7).unwrap();
    /// assert_eq!(t.finest_length(), 10.0);
    /// assert!(Turbulence::new(Vec3::ZERO, 1.0, 0.0, 0.0, 7).is_err()); // no length scale
    /// ```
    pub fn new(
        mean: Vec3,
        amplitude: f32,
        length_scale: f32,
        evolution: f32,
        seed: u32,
    ) -> Result<Self> {
        let t = Turbulence {
            mean,
            amplitude,
            length_scale,
            evolution,
            seed,
        };
        t.validate()?;
        Ok(t)
    }

    /// Names the first bad value: a non-finite mean, a negative or non-finite amplitude or
    /// evolution, a length scale that is not finite and > 0, a magnitude beyond
    /// [`crate::error::MAX_MAGNITUDE`], a length scale under [`MIN_LENGTH_SCALE`], a gradient
    /// (amplitude over length scale) over [`crate::dynamics::field::MAX_AIR_GRADIENT`].
    pub fn validate(&self) -> Result<()> {
        finite3("turbulence mean", self.mean)?;
        within_magnitude3("mean", self.mean)?;
        let check = |name: &'static str, v: f32, ok: bool, why: &'static str| {
            finite("turbulence", name, v)?;
            if ok {
                Ok(())
            } else {
                Err(SlodError::BadParameter {
                    name,
                    value: crate::error::f32_value(v),
                    why,
                })
            }
        };
        check(
            "amplitude",
            self.amplitude,
            self.amplitude >= 0.0,
            "the turbulent wind's amplitude must be >= 0",
        )?;
        check(
            "length_scale",
            self.length_scale,
            self.length_scale > 0.0,
            "the turbulent wind's length scale must be > 0",
        )?;
        check(
            "evolution",
            self.evolution,
            self.evolution >= 0.0,
            "the turbulent wind's evolution speed must be >= 0",
        )?;
        within_magnitude("amplitude", self.amplitude)?;
        within_magnitude("length_scale", self.length_scale)?;
        within_magnitude("evolution", self.evolution)?;
        // The noise's gradients, and so the wind, scale as 1/length: a length scale of 1e-40 m
        // gave infinite winds (issue 20).
        check(
            "length_scale",
            self.length_scale,
            self.length_scale >= MIN_LENGTH_SCALE,
            "the turbulent wind's length scale must be >= MIN_LENGTH_SCALE (1 mm)",
        )?;
        check(
            "amplitude",
            self.amplitude,
            self.amplitude <= crate::dynamics::field::MAX_AIR_GRADIENT * self.length_scale,
            "the turbulent wind's amplitude over its length scale (its gradient) is at most MAX_AIR_GRADIENT (10 1/s)",
        )
    }

    /// The length of the finest octave, m: clusters wider than it split
    /// ([`crate::tree::rules::turbulent_error`]).
    pub fn finest_length(&self) -> f32 {
        self.length_scale / (1 << (OCTAVES - 1)) as f32
    }

    /// Octave `o`'s length (m) and speed (m/s).
    fn octave(&self, o: usize) -> (f64, f64) {
        let div = (1u32 << o) as f64;
        (
            f64::from(self.length_scale) / div,
            f64::from(self.amplitude) * AMPLITUDE_NORM / div,
        )
    }

    /// Bound `κ` on the wind's second derivative along any unit direction, 1/(m·s) (see the
    /// module docs): over a cluster of radius `R` the linearised wind is off by at most
    /// `½·κ·R²`.
    pub fn curvature_bound(&self) -> f64 {
        let (l, a) = (f64::from(self.length_scale), f64::from(self.amplitude));
        (0..OCTAVES).map(|o| (1u32 << o) as f64).sum::<f64>() * CURVATURE_NORM * a / (l * l)
    }

    /// The RMS of the wind's second derivative along a direction over the field, 1/(m·s):
    /// the curvature of a typical point, a fifth of [`Turbulence::curvature_bound`]. The
    /// linear model's error estimate uses it ([`crate::tree::rules::turbulent_error`]): an
    /// estimate, as the drag term's is, where the bound would split every cluster five times
    /// too early for the few that sit in the sharpest gusts.
    pub fn curvature_rms(&self) -> f64 {
        self.curvature_bound() * CURVATURE_RMS_NORM / CURVATURE_NORM
    }

    /// The seeded lattice offset and hash seed of octave `o`.
    fn octave_seed(&self, o: usize) -> ([f64; 3], u32) {
        let h = noise::corner_hashes(o as i32, 0x5EED, 0x7071, self.seed);
        let frac = |x: u32| f64::from(x >> 8) / f64::from(1u32 << 24) * 64.0;
        (
            [frac(h[0]), frac(h[1]), frac(h[2])],
            h[0] ^ h[1].rotate_left(7),
        )
    }

    /// Octave `o`'s lattice coordinates are `p·freq + offset(t)`: (freq, offset, seed).
    fn octave_at(&self, o: usize, t: f64) -> (f64, [f64; 3], u32) {
        let (l, _) = self.octave(o);
        let freq = 1.0 / l;
        let (base, seed) = self.octave_seed(o);
        let mean = self.mean.as_dvec3().to_array();
        let e = f64::from(self.evolution);
        let offset = std::array::from_fn(|a| base[a] - (mean[a] + e * SLIDE[o][a]) * t * freq);
        (freq, offset, seed)
    }

    /// The kernel's constants at time `t`, in precision `T`.
    pub fn kernel_at<T: Real>(&self, t: f64) -> TurbulenceKernel<T> {
        TurbulenceKernel {
            mean: self.mean.as_dvec3().to_array().map(T::of_f64),
            octaves: std::array::from_fn(|o| {
                let (freq, offset, seed) = self.octave_at(o, t);
                let (_, a) = self.octave(o);
                let e = f64::from(self.evolution);
                let mean = self.mean.as_dvec3().to_array();
                Octave {
                    freq: T::of_f64(freq),
                    offset: offset.map(T::of_f64),
                    speed: T::of_f64(a),
                    slope: T::of_f64(a * freq),
                    drift: std::array::from_fn(|k| T::of_f64(mean[k] + e * SLIDE[o][k])),
                    seed,
                }
            }),
        }
    }

    /// The wind and its Jacobian `∂w/∂p` (row `i` is `∇w_i`) at `p`, time `t`, in `f64`
    /// through [`noise::reference`], one field and octave at a time: the reference the
    /// kernel is checked against.
    pub fn reference(&self, p: [f64; 3], t: f64) -> ([f64; 3], [[f64; 3]; 3]) {
        let mut w = self.mean.as_dvec3().to_array();
        let mut jac = [[0.0; 3]; 3];
        for o in 0..OCTAVES {
            let (freq, offset, seed) = self.octave_at(o, t);
            let (_, a) = self.octave(o);
            let q: [f64; 3] = std::array::from_fn(|k| p[k] * freq + offset[k]);
            let f: [([f64; 3], [[f64; 3]; 3]); 3] = std::array::from_fn(|c| {
                let (_, g, h) = noise::reference(q, seed, c);
                (g, h)
            });
            // w = ∇ × ψ: (∂_y ψ_z − ∂_z ψ_y, ∂_z ψ_x − ∂_x ψ_z, ∂_x ψ_y − ∂_y ψ_x).
            for (i, (pc, pa, nc, na)) in CURL.iter().enumerate() {
                w[i] += a * (f[*pc].0[*pa] - f[*nc].0[*na]);
                for j in 0..3 {
                    jac[i][j] += a * freq * (f[*pc].1[*pa][j] - f[*nc].1[*na][j]);
                }
            }
        }
        (w, jac)
    }
}

/// Component `i` of a curl is `∂_{pa} ψ_{pc} − ∂_{na} ψ_{nc}`: `(pc, pa, nc, na)`.
const CURL: [(usize, usize, usize, usize); 3] = [(2, 1, 1, 2), (0, 2, 2, 0), (1, 0, 0, 1)];

/// One octave's constants at a time.
#[derive(Debug, Clone, Copy)]
pub struct Octave<T> {
    freq: T,
    offset: [T; 3],
    speed: T,
    slope: T,
    /// The velocity the octave's pattern moves at (the mean wind plus its slide), m/s: its
    /// wind at a fixed point changes at `−W_o · drift`.
    drift: [T; 3],
    seed: u32,
}

/// The loop-invariant constants of a turbulent wind at one time, in precision `T`
/// ([`Turbulence::kernel_at`]).
#[derive(Debug, Clone, Copy)]
pub struct TurbulenceKernel<T> {
    mean: [T; 3],
    octaves: [Octave<T>; OCTAVES],
}

impl<T: Real> TurbulenceKernel<T> {
    /// The mean wind, which carries the gust pattern.
    pub fn mean(&self) -> [T; 3] {
        self.mean
    }

    /// The air at [`noise::LANES`] points `p` (one per lane): the wind and, with `JACOBIAN`,
    /// `∂w/∂p` (row `i` is `∇w_i`) and `∂w/∂t` (both zero without). Every operation is on
    /// whole lanes: SIMD across points.
    #[inline(always)]
    pub fn wind<const JACOBIAN: bool>(&self, p: &[Lane<T>; 3]) -> Air<T> {
        let zero = Lane::splat(T::of(0.0));
        let mut w: [Lane<T>; 3] = by_axis!(|a| Lane::splat(self.mean[a]));
        let mut jac = [[zero; 3]; 3];
        let mut rate = [zero; 3];
        for o in &self.octaves {
            let q: [Lane<T>; 3] =
                by_axis!(|k| p[k] * Lane::splat(o.freq) + Lane::splat(o.offset[k]));
            let f = noise::fields::<T, JACOBIAN>(&q, o.seed);
            let (speed, slope) = (Lane::splat(o.speed), Lane::splat(o.slope));
            for (i, &(pc, pa, nc, na)) in CURL.iter().enumerate() {
                w[i] = w[i] + speed * (f.gradient[pc][pa] - f.gradient[nc][na]);
                if JACOBIAN {
                    for j in 0..3 {
                        let h = slope * (f.hessian[pc][pa][j] - f.hessian[nc][na][j]);
                        jac[i][j] = jac[i][j] + h;
                        rate[i] = rate[i] - h * Lane::splat(o.drift[j]);
                    }
                }
            }
        }
        Air { w, jac, rate }
    }

    /// [`TurbulenceKernel::wind`] at one point (lane 0 of a call; the other lanes at the
    /// origin): what the scalar paths and the tests use, with the same bits as a lane of a
    /// full call.
    #[inline(always)]
    pub fn wind_at<const JACOBIAN: bool>(&self, p: [T; 3]) -> ([T; 3], [[T; 3]; 3]) {
        let mut lanes = [Lane::splat(T::of(0.0)); 3];
        for a in 0..3 {
            lanes[a].0[0] = p[a];
        }
        let Air { w, jac, .. } = self.wind::<JACOBIAN>(&lanes);
        (w.map(|x| x.0[0]), jac.map(|r| r.map(|x| x.0[0])))
    }
}

/// The air at [`noise::LANES`] points under a turbulent wind ([`TurbulenceKernel::wind`]).
#[derive(Debug, Clone, Copy)]
pub struct Air<T> {
    /// The wind.
    pub w: [Lane<T>; 3],
    /// Its Jacobian `∂w/∂p`, row `i` is `∇w_i` (zero unless asked for).
    pub jac: [[Lane<T>; 3]; 3],
    /// Its rate of change at the points, `∂w/∂t = −Σ_o W_o · drift_o` (each octave's pattern
    /// moves at its drift), zero unless the Jacobian was asked for.
    pub rate: [Lane<T>; 3],
}
