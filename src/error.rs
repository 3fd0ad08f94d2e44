//! Typed errors for everything a user hands the engine: particle states, ROI and scene
//! parameters. Inside the hot loops invariants are `debug_assert!`s; user data is checked here,
//! once, where it enters.

use thiserror::Error;

/// Checks a particle state handed to `set` by id: finite position and velocity.
pub(crate) fn check_state(pos: glam::Vec3, vel: glam::Vec3) -> Result<()> {
    if pos.is_finite() && vel.is_finite() {
        Ok(())
    } else {
        Err(SlodError::NonFinite {
            what: "particle state",
            component: if pos.is_finite() {
                "velocity"
            } else {
                "position"
            },
            value: f32::NAN,
        })
    }
}

impl SlodError {
    /// A failed file operation on `path`.
    pub fn io(path: &std::path::Path, e: &std::io::Error) -> Self {
        SlodError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        }
    }
}

/// An `f32` input as the `f64` of an error message, by its shortest decimal form (so that
/// `-0.01f32` reads `-0.01`, not `-0.009999999776482582`).
pub(crate) fn f32_value(x: f32) -> f64 {
    x.to_string().parse().unwrap_or(f64::from(x))
}

/// Why the engine refused an input.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SlodError {
    /// A position, velocity or lifetime was NaN or infinite.
    #[error("{what} {component} is not finite ({value})")]
    NonFinite {
        /// Which kind of value, e.g. "particle position".
        what: &'static str,
        /// Which component, e.g. "x".
        component: &'static str,
        /// The offending value.
        value: f32,
    },
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// What the system said.
        message: String,
    },
    /// A report or picture could not be written (JSON, CSV, PNG).
    #[error("report: {0}")]
    Report(String),
    /// A scene file that cannot be used: where, which key, and why.
    #[error("{origin}:{line}: {key}: {reason}")]
    SceneFile {
        /// The file (or `<string>`).
        origin: String,
        /// 1-based line.
        line: usize,
        /// The key the error is about (empty when none applies).
        key: String,
        /// Why.
        reason: String,
    },
    /// Options that do not go together.
    #[error("{option}: {why}")]
    Incompatible {
        /// The options.
        option: &'static str,
        /// Why not.
        why: &'static str,
    },
    /// A snapshot could not be written or read: what was wrong ([`crate::snapshot`]).
    #[error("snapshot: {0}")]
    Snapshot(crate::snapshot::SnapshotError),
    /// The engine's own bookkeeping is broken (a bug, never bad input): what is wrong.
    #[error("broken invariant: {0}")]
    BrokenInvariant(String),
    /// A particle mass below zero.
    #[error("particle mass must be >= 0, got {0}")]
    NegativeMass(f32),
    /// Maximum cluster size 0: no cluster could hold a particle.
    #[error("maximum cluster size must be at least 1, got {0}")]
    ZeroMaxCluster(u32),
    /// Maximum cluster breadth not strictly positive (or not finite).
    #[error("maximum cluster breadth must be finite and > 0, got {0}")]
    BadBreadth(f32),
    /// Velocity-angle limit θ outside (0, π].
    #[error("velocity angle limit theta must be in (0, pi], got {0}")]
    ThetaOutOfRange(f32),
    /// Speed-ratio limit λ below 1 (or not finite).
    #[error("speed ratio limit lambda must be finite and >= 1, got {0}")]
    LambdaBelowOne(f32),
    /// An ROI region with no volume, inverted or non-finite bounds.
    #[error("region of interest {name:?} is empty or not finite: min {min:?}, max {max:?}")]
    EmptyRegion {
        /// The ROI's name.
        name: String,
        /// Lower corner given.
        min: [f32; 3],
        /// Upper corner given.
        max: [f32; 3],
    },
    /// An ROI grid would need more cells than the engine allows.
    #[error("region of interest {name:?} needs {cells} grid cells (limit {limit}); raise the breadth or shrink the region")]
    GridTooLarge {
        /// The ROI's name.
        name: String,
        /// Cells the grid would need.
        cells: u64,
        /// The limit.
        limit: u64,
    },
    /// Physical-parameter bin edges that are not finite and strictly increasing.
    #[error("physical axis edges must be finite and strictly increasing, got {0:?}")]
    BadAxisEdges(Vec<f32>),
    /// Any other scalar parameter out of its domain.
    #[error("parameter {name} = {value} is invalid: {why}")]
    BadParameter {
        /// The parameter's name.
        name: &'static str,
        /// The offending value.
        value: f64,
        /// What it must be.
        why: &'static str,
    },
    /// A named option got a value outside its choices.
    #[error("{name} must be one of {choices}, not {value:?}")]
    BadChoice {
        /// The option.
        name: &'static str,
        /// What was given.
        value: String,
        /// What is accepted.
        choices: &'static str,
    },
    /// A particle id that is not alive (never spawned, or dead).
    #[error("no live particle with id {0}")]
    NoSuchParticle(crate::store::ParticleId),
    /// An ROI index that does not exist.
    #[error("no region of interest with index {0}")]
    NoSuchRoi(usize),
    /// The SLOD-tree has no ROI that covers all space, so a particle had nowhere to go.
    #[error("the last region of interest must cover all space (a background ROI)")]
    NoBackground,
}

/// Result alias for fallible slod calls.
pub type Result<T> = std::result::Result<T, SlodError>;

/// Checks that `value` is finite, naming it in the error otherwise.
pub(crate) fn finite(what: &'static str, component: &'static str, value: f32) -> Result<f32> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(SlodError::NonFinite {
            what,
            component,
            value,
        })
    }
}

/// Largest magnitude a scene's positions, lengths, speeds and accelerations may have, in their
/// units (issue 20: a scene file with `speed = 1e30` passed validation and stepped to NaN).
/// The engines keep states in `f32` and square distances and speeds, which overflow `f32`
/// (3.4·10³⁸) from about 10¹⁹; inputs within 10⁹ (a fountain a million metres out is a tested
/// case) leave a run ten thousand million times that room before it gets there.
pub const MAX_MAGNITUDE: f32 = 1e9;

/// Checks that a finite `value` lies within ±[`MAX_MAGNITUDE`], naming it.
pub(crate) fn within_magnitude(name: &'static str, value: f32) -> Result<()> {
    if value.abs() <= MAX_MAGNITUDE {
        Ok(())
    } else {
        Err(SlodError::BadParameter {
            name,
            value: f32_value(value),
            why: "must lie within ±10^9 (MAX_MAGNITUDE: the engines square f32 states)",
        })
    }
}

/// [`within_magnitude`] for every component of a finite vector.
pub(crate) fn within_magnitude3(name: &'static str, v: glam::Vec3) -> Result<()> {
    v.to_array()
        .into_iter()
        .try_for_each(|x| within_magnitude(name, x))
}

/// Checks every component of a vector, naming the first bad one.
pub(crate) fn finite3(what: &'static str, v: glam::Vec3) -> Result<glam::Vec3> {
    finite(what, "x", v.x)?;
    finite(what, "y", v.y)?;
    finite(what, "z", v.z)?;
    Ok(v)
}
