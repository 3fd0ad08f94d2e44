//! Speed against error, reported: the rows of a `slod compare` run, written as `report.json`
//! and `report.csv`, and the pictures of [`plot`].
//!
//! One row per setting (method and parameter). Step times are given as mean, median, 95th
//! and 99th percentile (nearest rank), min and max over the measured steps, and the same for
//! the frame: the step plus that step's extraction of every particle's position (what a
//! renderer pays). Speed-ups are ratios of **means** (of total time), `speedup` for the step
//! alone and `speedup_with_extraction` for the frame; `speedup_median` keeps the ratio of
//! median steps. Field scenes add each row's cost per item (births, deaths, relocations,
//! cluster steps, extracted particles) and, with colliders, the most particles found inside
//! one in any frame.
//! Errors are measured against the run named in [`Report::reference`] with the metrics of
//! [`crate::metrics`]; a field that does not apply to a row or scene is `null`.

pub mod plot;

use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;

/// The paper's Fig. 5 speed-ups at maximum cluster sizes 8, 16, 32, 64: fountain.
pub const PAPER_FOUNTAIN: [(u32, f64); 4] = [(8, 1.79), (16, 3.07), (32, 6.33), (64, 10.53)];
/// The paper's Fig. 5 speed-ups: N-body.
pub const PAPER_NBODY: [(u32, f64); 4] = [(8, 14.28), (16, 45.94), (32, 122.78), (64, 295.67)];

/// One setting's measurements. Fields added after the first reports carry
/// `#[serde(default)]`, so older `report.json` files still parse (with 0 or `null` there).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// "no-slod", "slod", "barnes-hut", "direct" or "subsample".
    pub method: String,
    /// SLOD's motion model: "rigid" (the paper's) or "linear" (first order); `None` for
    /// other methods.
    pub model: Option<String>,
    /// Maximum cluster size (SLOD) or subsampling factor k (subsample).
    pub max_cluster: Option<u32>,
    /// Barnes-Hut opening angle.
    pub theta: Option<f64>,
    /// Particles per simulated body, averaged over the run.
    pub mean_cluster_size: f64,
    /// Step time, mean over the run's steps, ms.
    #[serde(default)]
    pub step_ms_mean: f64,
    /// Step time, median over the run, ms.
    pub step_ms_median: f64,
    /// Step time, 95th percentile (nearest rank), ms.
    #[serde(default)]
    pub step_ms_p95: f64,
    /// Step time, 99th percentile (nearest rank), ms.
    #[serde(default)]
    pub step_ms_p99: f64,
    /// Step time, fastest step, ms.
    pub step_ms_min: f64,
    /// Step time, slowest step, ms.
    pub step_ms_max: f64,
    /// Frame time (a step plus that step's extraction), mean, ms.
    #[serde(default)]
    pub frame_ms_mean: f64,
    /// Frame time, median, ms.
    #[serde(default)]
    pub frame_ms_median: f64,
    /// Frame time, 95th percentile, ms.
    #[serde(default)]
    pub frame_ms_p95: f64,
    /// Frame time, 99th percentile, ms.
    #[serde(default)]
    pub frame_ms_p99: f64,
    /// Frame time, slowest frame, ms.
    #[serde(default)]
    pub frame_ms_max: f64,
    /// The speed reference's mean step time over this row's (the ratio of total times).
    pub speedup: Option<f64>,
    /// The speed reference's median step time over this row's.
    #[serde(default)]
    pub speedup_median: Option<f64>,
    /// Extraction of every particle's position, mean, ms.
    #[serde(default)]
    pub extract_ms_mean: f64,
    /// Extraction of every particle's position, median, ms.
    pub extract_ms_median: f64,
    /// As `speedup`, of mean frame times (step plus extraction).
    pub speedup_with_extraction: Option<f64>,
    /// Position error at the end (field systems).
    pub position_error: Option<f64>,
    /// Density error at the end.
    pub density_error: Option<f64>,
    /// Relative energy drift over the run (N-body).
    pub energy_drift: Option<f64>,
    /// Momentum drift over the run (N-body).
    pub momentum_drift: Option<f64>,
    /// Lagrangian radii error at the end against the reference (N-body).
    pub lagrangian_error: Option<f64>,
    /// RMS relative force error at the start against direct summation (N-body; against
    /// Barnes-Hut at θ = 0.2 above 50,000 particles).
    pub force_error_rms: Option<f64>,
    /// The paper's Fig. 5 speed-up at this maximum cluster size (SLOD rows).
    pub paper_speedup: Option<f64>,
    /// Governed SLOD rows (`slod-governed`): the governor's policy.
    #[serde(default)]
    pub governor: Option<String>,
    /// Governed rows: the frame budget, ms.
    #[serde(default)]
    pub budget_ms: Option<f64>,
    /// Governed rows: the fraction of frames after the first second within 1.1 of the budget.
    #[serde(default)]
    pub within_budget: Option<f64>,
    /// Scenes with colliders: the density error of the particles near each collider.
    #[serde(default)]
    pub collider_error: Option<Vec<ColliderError>>,
    /// With a camera: the density error of what the camera sees at the end, projected.
    #[serde(default)]
    pub density_error_in_view: Option<f64>,
    /// With a camera: the largest per-frame jump of a particle's image position beyond smooth
    /// motion (second difference over three frames), pixels of a 1080-line view.
    #[serde(default)]
    pub popping_px: Option<f64>,
    /// N-body SLOD with a mass partition: light-band stars per light-band cluster, sampled
    /// once a time unit and averaged (`null` elsewhere).
    #[serde(default)]
    pub light_mean_cluster_size: Option<f64>,
    /// Field scenes: the spawn phase's time over the particles born, over the run, ns (`null`
    /// where none were born).
    #[serde(default)]
    pub ns_per_birth: Option<f64>,
    /// Field scenes: the cull phase's time over the particles that died, ns.
    #[serde(default)]
    pub ns_per_death: Option<f64>,
    /// Field scenes: the relocation phase's time over the clusters relocated, ns (`null`
    /// without SLOD).
    #[serde(default)]
    pub ns_per_relocation: Option<f64>,
    /// Field scenes: the dynamics phase's time over the bodies stepped (live clusters; the
    /// particles without SLOD), ns.
    #[serde(default)]
    pub ns_per_cluster_step: Option<f64>,
    /// Field scenes: the extraction's time over the particles extracted, ns.
    #[serde(default)]
    pub extract_ns_per_particle: Option<f64>,
    /// Field scenes with colliders: the most extracted particles inside a collider (by more
    /// than its skin) in any frame (must be 0).
    #[serde(default)]
    pub penetrations: Option<u64>,
}

/// One collider's density error: the particles within a band around it (Fig. 7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ColliderError {
    /// The collider's name.
    pub collider: String,
    /// Density error of the particles within the band, against the reference's.
    pub density_error: f64,
}

/// A governed run over simulated time (Fig. 8): its frame times and background size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GovernedSeries {
    /// The setting, e.g. "slod rigid, model governor".
    pub label: String,
    /// The motion model, e.g. "rigid".
    #[serde(default)]
    pub model: String,
    /// The governor's policy, e.g. "model".
    #[serde(default)]
    pub policy: String,
    /// The budget, ms.
    pub budget_ms: f64,
    /// Simulated time of each step.
    pub time: Vec<f64>,
    /// Frame (step) time, ms.
    pub frame_ms: Vec<f64>,
    /// The background ROI's maximum cluster size after each step.
    pub max_cluster: Vec<u32>,
}

/// Step times of one setting over simulated time (Fig. 8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameSeries {
    /// The setting, e.g. "slod 16".
    pub label: String,
    /// Simulated time of each step.
    pub time: Vec<f64>,
    /// Step time, ms.
    pub step_ms: Vec<f64>,
}

/// A whole comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Scene name.
    pub scene: String,
    /// Particles at the end of the reference run.
    pub particles: usize,
    /// Which run the errors are measured against.
    pub reference: String,
    /// Which run the speed-ups are measured against.
    pub speed_reference: String,
    /// Simulated time.
    pub seconds: f64,
    /// Steps each setting ran.
    pub steps: usize,
    /// One row per setting.
    pub rows: Vec<Row>,
    /// Step times over simulated time, per setting.
    pub frames: Vec<FrameSeries>,
    /// N-body scenes: energy drift and Lagrangian radii once a time unit, per setting.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub evolution: Vec<Evolution>,
    /// Fountain with `--budget-ms`: the governed runs over time.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub governed: Vec<GovernedSeries>,
}

/// How an N-body run's energy and mass profile evolve (sampled once a time unit).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Evolution {
    /// The setting, e.g. "slod rigid 16".
    pub label: String,
    /// Simulated time of each sample.
    pub time: Vec<f64>,
    /// `|E − E₀| / |E₀|` at each sample.
    pub energy_drift: Vec<Option<f64>>,
    /// Radii enclosing 10, 50 and 90 % of the mass at each sample.
    pub lagrangian_radii: Vec<[f64; 3]>,
}

impl Row {
    /// A short label: "slod 16", "barnes-hut θ=0.5", "subsample 8", "no-slod".
    pub fn label(&self) -> String {
        match (self.method.as_str(), self.max_cluster, self.theta) {
            ("slod", Some(k), theta) => {
                let base = match &self.model {
                    Some(m) => format!("slod {m} {k}"),
                    None => format!("slod {k}"),
                };
                // N-body rows walk at θ = 0.5 unless asked otherwise (`--slod-theta`).
                match theta {
                    Some(t) if t != 0.5 => format!("{base} θ={t}"),
                    _ => base,
                }
            }
            ("slod-auto", Some(k), _) => {
                format!("slod-auto {} {k}", self.model.as_deref().unwrap_or("?"))
            }
            ("slod-view", Some(k), _) => {
                format!("slod-view {} {k}", self.model.as_deref().unwrap_or("?"))
            }
            ("slod-governed", _, _) => format!(
                "slod {} governed ({})",
                self.model.as_deref().unwrap_or("?"),
                self.governor.as_deref().unwrap_or("?")
            ),
            ("subsample", Some(k), _) => format!("subsample {k}"),
            ("barnes-hut", _, Some(t)) => format!("barnes-hut θ={t}"),
            (m, _, _) => m.to_string(),
        }
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| format!("{x:.6e}"))
}

fn ms(v: f64) -> String {
    format!("{v:.6}")
}

/// A column of `report.csv`: its header and its cell of a row.
type CsvColumn = (&'static str, fn(&Row) -> String);

/// The columns of `report.csv` after `scene`, in order (empty cells where a field does not
/// apply).
const CSV_COLUMNS: &[CsvColumn] = &[
    ("method", |r| r.method.clone()),
    ("model", |r| r.model.clone().unwrap_or_default()),
    ("max_cluster", |r| {
        r.max_cluster.map_or(String::new(), |k| k.to_string())
    }),
    ("theta", |r| {
        r.theta.map_or(String::new(), |t| t.to_string())
    }),
    ("mean_cluster_size", |r| {
        format!("{:.3}", r.mean_cluster_size)
    }),
    ("step_ms_mean", |r| ms(r.step_ms_mean)),
    ("step_ms_median", |r| ms(r.step_ms_median)),
    ("step_ms_p95", |r| ms(r.step_ms_p95)),
    ("step_ms_p99", |r| ms(r.step_ms_p99)),
    ("step_ms_min", |r| ms(r.step_ms_min)),
    ("step_ms_max", |r| ms(r.step_ms_max)),
    ("frame_ms_mean", |r| ms(r.frame_ms_mean)),
    ("frame_ms_median", |r| ms(r.frame_ms_median)),
    ("frame_ms_p95", |r| ms(r.frame_ms_p95)),
    ("frame_ms_p99", |r| ms(r.frame_ms_p99)),
    ("frame_ms_max", |r| ms(r.frame_ms_max)),
    ("speedup", |r| opt(r.speedup)),
    ("speedup_median", |r| opt(r.speedup_median)),
    ("extract_ms_mean", |r| ms(r.extract_ms_mean)),
    ("extract_ms_median", |r| ms(r.extract_ms_median)),
    (
        "speedup_with_extraction",
        |r| opt(r.speedup_with_extraction),
    ),
    ("position_error", |r| opt(r.position_error)),
    ("density_error", |r| opt(r.density_error)),
    ("energy_drift", |r| opt(r.energy_drift)),
    ("momentum_drift", |r| opt(r.momentum_drift)),
    ("lagrangian_error", |r| opt(r.lagrangian_error)),
    ("force_error_rms", |r| opt(r.force_error_rms)),
    ("paper_speedup", |r| opt(r.paper_speedup)),
    ("governor", |r| r.governor.clone().unwrap_or_default()),
    ("budget_ms", |r| opt(r.budget_ms)),
    ("within_budget", |r| opt(r.within_budget)),
    ("ns_per_birth", |r| opt(r.ns_per_birth)),
    ("ns_per_death", |r| opt(r.ns_per_death)),
    ("ns_per_relocation", |r| opt(r.ns_per_relocation)),
    ("ns_per_cluster_step", |r| opt(r.ns_per_cluster_step)),
    (
        "extract_ns_per_particle",
        |r| opt(r.extract_ns_per_particle),
    ),
    ("penetrations", |r| {
        r.penetrations.map_or(String::new(), |n| n.to_string())
    }),
    (
        "light_mean_cluster_size",
        |r| opt(r.light_mean_cluster_size),
    ),
];

impl Report {
    /// Writes `report.json` into `dir`.
    pub fn write_json(&self, dir: &Path) -> crate::Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| crate::SlodError::Report(format!("JSON: {e}")))?;
        let path = dir.join("report.json");
        std::fs::write(&path, text).map_err(|e| crate::SlodError::io(&path, &e))
    }

    /// Writes `report.csv` into `dir` (the rows; empty cells where a field does not apply).
    pub fn write_csv(&self, dir: &Path) -> crate::Result<()> {
        let path = dir.join("report.csv");
        self.csv_into(&path)
            .map_err(|e| crate::SlodError::io(&path, &e))
    }

    fn csv_into(&self, path: &Path) -> std::io::Result<()> {
        let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
        let header: Vec<&str> = CSV_COLUMNS.iter().map(|c| c.0).collect();
        writeln!(f, "scene,{}", header.join(","))?;
        for r in &self.rows {
            let cells: Vec<String> = CSV_COLUMNS.iter().map(|c| (c.1)(r)).collect();
            writeln!(f, "{},{}", self.scene, cells.join(","))?;
        }
        f.flush()
    }

    /// The rows as a markdown table: step times (mean, median with min–max, p99), speed-ups
    /// (of means and of medians), errors.
    pub fn markdown(&self) -> String {
        let f = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |x| format!("{x:.p$}"));
        let e = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.2e}"));
        let mut s = String::from("| setting | mean cluster size | step ms mean | step ms median (min–max) | step ms p99 | speed-up (mean) | speed-up (median) | speed-up incl. extraction (mean) | paper Fig. 5 | position error | density error | energy drift | momentum drift | Lagrangian radii error | force error (RMS) |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
        for r in &self.rows {
            s += &format!(
                "| {} | {:.1} | {:.3} | {:.3} ({:.3}–{:.3}) | {:.3} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                r.label(),
                r.mean_cluster_size,
                r.step_ms_mean,
                r.step_ms_median,
                r.step_ms_min,
                r.step_ms_max,
                r.step_ms_p99,
                f(r.speedup, 2),
                f(r.speedup_median, 2),
                f(r.speedup_with_extraction, 2),
                f(r.paper_speedup, 2),
                e(r.position_error),
                f(r.density_error, 3),
                e(r.energy_drift),
                e(r.momentum_drift),
                e(r.lagrangian_error),
                e(r.force_error_rms),
            );
        }
        s
    }

    /// The frame times (step plus extraction: mean, median, p95, p99, max) and per-item costs
    /// of the rows that have costs, as a markdown table; `None` where no row has (N-body).
    pub fn costs_markdown(&self) -> Option<String> {
        let rows: Vec<&Row> = self
            .rows
            .iter()
            .filter(|r| r.ns_per_birth.is_some() || r.ns_per_cluster_step.is_some())
            .collect();
        if rows.is_empty() {
            return None;
        }
        let ns = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.1}"));
        let mut s = String::from("| setting | frame ms mean | median | p95 | p99 | max | ns a birth | ns a death | ns a relocation | ns a cluster step | extraction ns a particle | penetrations (most in a frame) |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n");
        for r in rows {
            s += &format!(
                "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {} | {} | {} | {} | {} |\n",
                r.label(),
                r.frame_ms_mean,
                r.frame_ms_median,
                r.frame_ms_p95,
                r.frame_ms_p99,
                r.frame_ms_max,
                ns(r.ns_per_birth),
                ns(r.ns_per_death),
                ns(r.ns_per_relocation),
                ns(r.ns_per_cluster_step),
                ns(r.extract_ns_per_particle),
                r.penetrations.map_or("-".to_string(), |n| n.to_string()),
            );
        }
        Some(s)
    }
}

#[cfg(test)]
mod tests {
    use super::Row;

    /// A SLOD row's label names its opening angle only when it walks at another than 0.5
    /// (`slod compare --slod-theta`), so the default rows keep the labels the scripts read.
    #[test]
    fn slod_labels_name_an_opening_angle_other_than_the_default() {
        let row = |theta| Row {
            method: "slod".into(),
            max_cluster: Some(64),
            theta,
            model: Some("linear".into()),
            ..Default::default()
        };
        assert_eq!(row(Some(0.5)).label(), "slod linear 64");
        assert_eq!(row(None).label(), "slod linear 64");
        assert_eq!(row(Some(0.9)).label(), "slod linear 64 θ=0.9");
    }
}
