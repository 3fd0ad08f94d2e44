//! The lanes of Φ's blocks (the linear motion model; see [`crate::motion`]): [`LANES`] slots
//! advanced together, and the whole-lane arithmetic the updates are written in (each one
//! vector instruction on one AVX2 register).

/// Slots advanced together by [`super::PhiStore`]'s update: eight `f32` lanes (one AVX2 register).
pub const LANES: usize = 8;

// Φ's blocks take their columns through `dynamics::lanes_of`, whose groups are the noise's.
const _: () = assert!(LANES == crate::dynamics::noise::LANES);

pub(super) type Lanes = [f32; LANES];

#[inline(always)]
pub(super) fn splat(x: f32) -> Lanes {
    [x; LANES]
}

#[inline(always)]
pub(super) fn add(a: Lanes, b: Lanes) -> Lanes {
    std::array::from_fn(|l| a[l] + b[l])
}

#[inline(always)]
pub(super) fn sub(a: Lanes, b: Lanes) -> Lanes {
    std::array::from_fn(|l| a[l] - b[l])
}

#[inline(always)]
pub(super) fn mul(a: Lanes, b: Lanes) -> Lanes {
    std::array::from_fn(|l| a[l] * b[l])
}

#[inline(always)]
pub(super) fn scale(x: f32, a: Lanes) -> Lanes {
    std::array::from_fn(|l| x * a[l])
}
