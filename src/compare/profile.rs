//! Flamegraphs of any `slod run` (`--flamegraph FILE`, a build with `--features profile`):
//! pprof samples the process at 250 Hz between [`start`] and [`finish`]. See `profiling/`.

use crate::{Result, SlodError};
use std::path::Path;

/// The running profiler, if one was asked for.
#[cfg(feature = "profile")]
pub struct Guard(Option<pprof::ProfilerGuard<'static>>);
/// Stands in for the profiler guard in builds without the `profile` feature.
#[cfg(not(feature = "profile"))]
pub struct Guard;

fn failed(e: impl std::fmt::Display) -> SlodError {
    SlodError::Report(format!("profiler: {e}"))
}

/// Starts sampling when `on`.
#[cfg(feature = "profile")]
pub fn start(on: bool) -> Result<Guard> {
    let guard = on
        .then(|| {
            pprof::ProfilerGuardBuilder::default()
                .frequency(250)
                .build()
        })
        .transpose()
        .map_err(failed)?;
    Ok(Guard(guard))
}

/// Without the `profile` feature asking for a flamegraph is an error.
#[cfg(not(feature = "profile"))]
pub fn start(on: bool) -> Result<Guard> {
    if on {
        return Err(failed(
            "--flamegraph needs a build with `--features profile`",
        ));
    }
    Ok(Guard)
}

/// Writes the flamegraph to `path` (when both a profiler and a path are given).
#[cfg(feature = "profile")]
pub fn finish(guard: Guard, path: Option<&Path>) -> Result<()> {
    if let (Some(g), Some(path)) = (guard.0, path) {
        let report = g.report().build().map_err(failed)?;
        let file = std::fs::File::create(path).map_err(|e| SlodError::io(path, &e))?;
        report.flamegraph(file).map_err(failed)?;
        println!("wrote flamegraph to {}", path.display());
    }
    Ok(())
}

/// Nothing to write without the `profile` feature.
#[cfg(not(feature = "profile"))]
pub fn finish(_: Guard, _: Option<&Path>) -> Result<()> {
    Ok(())
}
