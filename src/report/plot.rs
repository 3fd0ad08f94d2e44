//! The pictures of a comparison, as PNG files: drawn headless with `plotters` into an RGB
//! buffer and encoded with `png` (no system fonts: DejaVu Sans is bundled in `assets/` and
//! registered once per process).
//!
//! * [`speedup_chart`]: speed-up (of mean step times) against maximum cluster size, ours beside
//!   the paper's Fig. 5;
//! * [`pareto_chart`]: mean step time against density error for every setting (the Pareto
//!   view);
//! * [`frame_time_chart`]: step time over simulated time (as Fig. 8), median and 99th
//!   percentile over a sliding window;
//! * [`snapshots`]: particles seen side by side, clusters tinted (as Figs. 4 and 9).

use super::{FrameSeries, GovernedSeries, Report};
use crate::governor::percentile;
use crate::roi::Aabb;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

type Res = crate::Result<()>;

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for crate::SlodError {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        crate::SlodError::Report(format!("drawing: {e}"))
    }
}

impl From<png::EncodingError> for crate::SlodError {
    fn from(e: png::EncodingError) -> Self {
        crate::SlodError::Report(format!("PNG: {e}"))
    }
}

const FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Registers the bundled font as "sans-serif" (once; plotters panics on text without a font).
pub fn register_font() {
    REGISTER.call_once(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("the bundled DejaVu Sans font is valid"));
    });
}

fn save_png(path: &Path, buf: &[u8], w: u32, h: u32) -> Res {
    let file = std::fs::File::create(path).map_err(|e| crate::SlodError::io(path, &e))?;
    let file = std::io::BufWriter::new(file);
    let mut enc = png::Encoder::new(file, w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(buf)?;
    Ok(())
}

/// Draws with `f` into a `w × h` white canvas and writes it to `path`.
fn canvas(
    path: &Path,
    w: u32,
    h: u32,
    f: impl FnOnce(&DrawingArea<BitMapBackend, plotters::coord::Shift>) -> Res,
) -> Res {
    register_font();
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        f(&root)?;
        root.present()?;
    }
    save_png(path, &buf, w, h)
}

/// The series legend every chart here draws, in one style.
fn legend<'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>,
    at: SeriesLabelPosition,
) -> Res {
    chart
        .configure_series_labels()
        .position(at)
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

fn colour(k: usize) -> RGBColor {
    const P: [RGBColor; 12] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
        RGBColor(188, 189, 34),
        RGBColor(0, 0, 0),
        RGBColor(127, 127, 127),
        RGBColor(255, 187, 120),
    ];
    P[k % P.len()]
}

fn range_log(vals: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = vals
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if lo > hi {
        return 0.1..10.0;
    }
    lo / 2.0..hi * 2.0
}

/// Speed-up of mean step times (step alone, and step plus extraction) against maximum cluster
/// size for SLOD (one line per motion model) and subsampling, beside the paper's Fig. 5
/// values.
pub fn speedup_chart(path: &Path, report: &Report, paper: &[(u32, f64)]) -> Res {
    let series = |method: &str, model: Option<&str>, with_extraction: bool| -> Vec<(f64, f64)> {
        report
            .rows
            .iter()
            .filter(|r| r.method == method && r.model.as_deref() == model)
            .filter_map(|r| {
                let s = if with_extraction {
                    r.speedup_with_extraction
                } else {
                    r.speedup
                };
                Some((f64::from(r.max_cluster?), s?))
            })
            .collect()
    };
    let mut models: Vec<&str> = report
        .rows
        .iter()
        .filter(|r| r.method == "slod")
        .filter_map(|r| r.model.as_deref())
        .collect();
    models.dedup();
    let mut lines: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for with_extraction in [false, true] {
        for &m in &models {
            let what = if with_extraction {
                "step + extraction"
            } else {
                "step"
            };
            lines.push((
                format!("SLOD {m}, {what} (mean)"),
                series("slod", Some(m), with_extraction),
            ));
        }
    }
    lines.push((
        "subsample, step (mean)".into(),
        series("subsample", None, false),
    ));
    lines.push((
        "paper Fig. 5".into(),
        paper.iter().map(|&(k, s)| (f64::from(k), s)).collect(),
    ));
    let ys = range_log(
        lines
            .iter()
            .flat_map(|l| l.1.iter().map(|p| p.1))
            .chain([1.0]),
    );
    let xs = range_log(lines.iter().flat_map(|l| l.1.iter().map(|p| p.0)));
    canvas(path, 900, 600, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!(
                    "{}: speed-up (of mean step times) over {} against maximum cluster size",
                    report.scene, report.speed_reference
                ),
                ("sans-serif", 22),
            )
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(xs.clone().log_scale(), ys.log_scale())?;
        chart
            .configure_mesh()
            .x_desc("maximum cluster size (SLOD) / subsampling factor k (log scale)")
            .y_desc("speed-up: reference's mean step over this one's (×, log scale)")
            .x_labels(8)
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v}"))
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .draw()?;
        for (i, (name, pts)) in lines.iter().enumerate() {
            let c = colour(i);
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled())))?;
        }
        chart
            .draw_series(LineSeries::new(
                [(xs.start, 1.0), (xs.end, 1.0)],
                BLACK.mix(0.4),
            ))?
            .label("break-even (1×)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.4)));
        legend(&mut chart, SeriesLabelPosition::UpperLeft)
    })
}

/// Mean step time against density error for every setting: which option buys the most speed
/// for a given loss of appearance.
pub fn pareto_chart(path: &Path, report: &Report) -> Res {
    let pts: Vec<(String, String, f64, f64)> = report
        .rows
        .iter()
        .filter_map(|r| {
            Some((
                r.method.clone(),
                r.label(),
                r.step_ms_mean,
                r.density_error?,
            ))
        })
        .collect();
    let xs = range_log(pts.iter().map(|p| p.2));
    let ymax = pts.iter().map(|p| p.3).fold(0.0f64, f64::max).max(1e-3) * 1.25;
    let methods: Vec<String> = {
        let mut m: Vec<String> = pts.iter().map(|p| p.0.clone()).collect();
        m.dedup();
        m
    };
    canvas(path, 900, 600, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!(
                    "{}: mean step time against density error (reference: {})",
                    report.scene, report.reference
                ),
                ("sans-serif", 22),
            )
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(xs.log_scale(), 0.0..ymax)?;
        chart
            .configure_mesh()
            .x_desc("step time, ms (mean, log scale)")
            .y_desc("density error (0 = same picture, 1 = disjoint)")
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .draw()?;
        for (i, m) in methods.iter().enumerate() {
            let c = colour(i);
            let mine: Vec<&(String, String, f64, f64)> = pts.iter().filter(|p| &p.0 == m).collect();
            chart
                .draw_series(mine.iter().map(|p| Circle::new((p.2, p.3), 5, c.filled())))?
                .label(m.as_str())
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, c.filled()));
            // Settings of one method often sit close together: stagger their labels upward
            // and join each to its point.
            let place = |k: usize| ymax * (0.03 + 0.05 * (k % 4) as f64);
            chart.draw_series(mine.iter().enumerate().map(|(k, p)| {
                PathElement::new(vec![(p.2, p.3), (p.2, p.3 + place(k))], c.mix(0.6))
            }))?;
            chart.draw_series(
                mine.iter().enumerate().map(|(k, p)| {
                    Text::new(p.1.clone(), (p.2, p.3 + place(k)), ("sans-serif", 13))
                }),
            )?;
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight)
    })
}

/// The sliding window of [`frame_time_chart`] over a run of `n` steps: 200 steps (enough that
/// its 99th percentile is not simply its slowest step), or a quarter of a shorter run.
fn frame_window(n: usize) -> usize {
    (n / 4).clamp(1, 200)
}

/// Points of a line: (simulated time, ms).
type Line = Vec<(f64, f64)>;

/// The median and the 99th percentile of `s`'s step times over a sliding window of
/// [`frame_window`] steps centred on each point, at about 200 points.
fn rolling(s: &FrameSeries) -> (Line, Line) {
    let n = s.step_ms.len().min(s.time.len());
    let w = frame_window(n);
    let stride = (n / 200).max(1);
    let (mut median, mut p99) = (Vec::new(), Vec::new());
    for i in (0..n).step_by(stride) {
        let lo = i.saturating_sub(w / 2).min(n - w);
        let window = &s.step_ms[lo..lo + w];
        median.push((s.time[i], percentile(window, 50.0)));
        p99.push((s.time[i], percentile(window, 99.0)));
    }
    (median, p99)
}

/// Step time over simulated time for each series (as the paper's Fig. 8): the median (thick)
/// and the 99th percentile (thin, same colour) over a sliding window of steps.
pub fn frame_time_chart(path: &Path, title: &str, time_unit: &str, series: &[FrameSeries]) -> Res {
    let tmax = series
        .iter()
        .flat_map(|s| s.time.last().copied())
        .fold(0.0f64, f64::max)
        .max(1e-3);
    let lines: Vec<_> = series.iter().map(rolling).collect();
    let ys = range_log(
        lines
            .iter()
            .flat_map(|(m, p)| m.iter().chain(p).map(|q| q.1)),
    );
    let longest = series.iter().map(|s| s.step_ms.len()).max().unwrap_or(0);
    canvas(path, 900, 600, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..tmax, ys.log_scale())?;
        chart
            .configure_mesh()
            .x_desc(format!("simulated time, {time_unit}"))
            .y_desc(format!(
                "step time, ms (log): median (thick), p99 (thin) of {} steps sliding",
                frame_window(longest)
            ))
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 15))
            .draw()?;
        for (i, (s, (median, p99))) in series.iter().zip(&lines).enumerate() {
            let c = colour(i);
            chart
                .draw_series(LineSeries::new(median.iter().copied(), c.stroke_width(2)))?
                .label(format!("{}: median, p99", s.label))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
            chart.draw_series(LineSeries::new(
                p99.iter().copied(),
                c.mix(0.7).stroke_width(1),
            ))?;
        }
        legend(&mut chart, SeriesLabelPosition::UpperLeft)
    })
}

/// Fig. 8, one column per governor policy: above, frame time over simulated time without
/// SLOD and under the policy for each motion model, with the budget line (each legend gives
/// the run's 95th-percentile frame and the share of frames within 1.1 B after the first
/// second, what the governor holds); below, each run's background maximum cluster size.
pub fn governor_chart(
    path: &Path,
    title: &str,
    baseline: &FrameSeries,
    governed: &[GovernedSeries],
) -> Res {
    let budget = governed.first().map_or(1.0, |g| g.budget_ms);
    let tmax = baseline.time.last().copied().unwrap_or(1.0).max(1e-3);
    let mut policies: Vec<&str> = Vec::new();
    for g in governed {
        if !policies.contains(&g.policy.as_str()) {
            policies.push(&g.policy);
        }
    }
    // The y range: 1.6 times the 95th percentile of every frame time, and at least twice the
    // budget (rarer spikes are clipped; the legends give each run's 95th percentile).
    let all: Vec<f64> = baseline
        .step_ms
        .iter()
        .chain(governed.iter().flat_map(|g| g.frame_ms.iter()))
        .copied()
        .filter(|v| v.is_finite())
        .collect();
    let p95 = percentile(&all, 95.0);
    let ymax = if p95.is_finite() { 1.6 * p95 } else { 1.0 }.max(2.0 * budget);
    let kmax = governed
        .iter()
        .flat_map(|g| g.max_cluster.iter().copied())
        .max()
        .unwrap_or(1)
        .max(1) as f64
        * 1.1;
    // What the governor holds, over the frames after the first second.
    let held = |time: &[f64], frame: &[f64]| {
        let after: Vec<f64> = time
            .iter()
            .zip(frame)
            .filter(|(t, _)| **t > 1.0)
            .map(|(_, &f)| f)
            .collect();
        let within = after.iter().filter(|&&f| f <= 1.1 * budget).count();
        (
            percentile(&after, 95.0),
            100.0 * within as f64 / after.len().max(1) as f64,
        )
    };
    let width = 760 * policies.len().max(1) as u32;
    canvas(path, width, 820, |root| {
        let root = root.titled(title, ("sans-serif", 22))?;
        let columns = root.split_evenly((1, policies.len().max(1)));
        for (column, policy) in columns.iter().zip(&policies) {
            let (top, bottom) = column.split_vertically(560);
            let mut chart = ChartBuilder::on(&top)
                .caption(format!("{policy} policy"), ("sans-serif", 19))
                .margin(12)
                .x_label_area_size(35)
                .y_label_area_size(65)
                .build_cartesian_2d(0.0..tmax, 0.0..ymax)?;
            chart
                .configure_mesh()
                .y_desc("frame time, ms")
                .label_style(("sans-serif", 14))
                .axis_desc_style(("sans-serif", 16))
                .draw()?;
            let clip = |v: f64| v.min(ymax);
            let black = colour(9);
            let (p95, within) = held(&baseline.time, &baseline.step_ms);
            chart
                .draw_series(LineSeries::new(
                    baseline
                        .time
                        .iter()
                        .copied()
                        .zip(baseline.step_ms.iter().map(|&v| clip(v))),
                    black.stroke_width(1),
                ))?
                .label(format!(
                    "{}: p95 {p95:.3} ms, {within:.0} % within 1.1 B",
                    baseline.label
                ))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], black.stroke_width(2))
                });
            let grey = colour(10);
            chart
                .draw_series(LineSeries::new(
                    [(0.0, budget), (tmax, budget)],
                    grey.stroke_width(3),
                ))?
                .label(format!("budget B = {budget:.3} ms"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], grey.stroke_width(3))
                });
            let mine: Vec<(usize, &GovernedSeries)> = governed
                .iter()
                .filter(|g| g.policy == *policy)
                .enumerate()
                .collect();
            for &(i, g) in &mine {
                let c = colour(i);
                let (p95, within) = held(&g.time, &g.frame_ms);
                chart
                    .draw_series(LineSeries::new(
                        g.time
                            .iter()
                            .copied()
                            .zip(g.frame_ms.iter().map(|&v| clip(v))),
                        c.mix(0.85).stroke_width(1),
                    ))?
                    .label(format!(
                        "SLOD {}: p95 {p95:.3} ms, {within:.0} % within 1.1 B",
                        g.model
                    ))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                    });
            }
            legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
            let mut sizes = ChartBuilder::on(&bottom)
                .margin(12)
                .x_label_area_size(45)
                .y_label_area_size(65)
                .build_cartesian_2d(0.0..tmax, 0.0..kmax)?;
            sizes
                .configure_mesh()
                .x_desc("simulated time, s")
                .y_desc("max cluster size")
                .label_style(("sans-serif", 14))
                .axis_desc_style(("sans-serif", 16))
                .draw()?;
            for &(i, g) in &mine {
                let c = colour(i);
                sizes
                    .draw_series(LineSeries::new(
                        g.time
                            .iter()
                            .copied()
                            .zip(g.max_cluster.iter().map(|&k| f64::from(k))),
                        c.stroke_width(2),
                    ))?
                    .label(format!("SLOD {}: background max cluster size", g.model))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                    });
            }
            legend(&mut sizes, SeriesLabelPosition::UpperLeft)?;
        }
        Ok(())
    })
}

/// One panel of [`snapshots`]: positions seen along z (x right, y up), optionally tinted by
/// cluster.
pub struct Panel<'a> {
    /// Title above the panel.
    pub title: String,
    /// x coordinates.
    pub x: &'a [f32],
    /// y coordinates.
    pub y: &'a [f32],
    /// Cluster of each particle; `None` draws every particle in one colour.
    pub cluster: Option<&'a [u32]>,
    /// Each particle's position some steps earlier (x, y; NaN: none), drawn as a streak to
    /// where it is now.
    pub trail: Option<(&'a [f32], &'a [f32])>,
}

/// The panels side by side over the view rectangle, one pixel a particle.
pub fn snapshots(path: &Path, view: &Aabb, unit: &str, panels: &[Panel]) -> Res {
    let w = 560 * panels.len().max(1) as u32;
    canvas(path, w, 600, |root| {
        for (area, p) in root
            .split_evenly((1, panels.len().max(1)))
            .iter()
            .zip(panels)
        {
            let mut chart = ChartBuilder::on(area)
                .caption(p.title.as_str(), ("sans-serif", 20))
                .margin(12)
                .x_label_area_size(45)
                .y_label_area_size(55)
                .build_cartesian_2d(
                    f64::from(view.min.x)..f64::from(view.max.x),
                    f64::from(view.min.y)..f64::from(view.max.y),
                )?;
            chart
                .configure_mesh()
                .disable_mesh()
                .x_desc(format!("x, {unit}"))
                .y_desc(format!("y, {unit}"))
                .label_style(("sans-serif", 14))
                .axis_desc_style(("sans-serif", 16))
                .draw()?;
            let hue = |i: usize| match p.cluster {
                Some(cl) => {
                    let h = (cl[i].wrapping_mul(2_654_435_761) >> 8) as f64 / f64::from(1u32 << 24);
                    HSLColor(h, 0.75, 0.45).to_rgba()
                }
                None => RGBColor(20, 60, 140).to_rgba(),
            };
            if let Some((tx, ty)) = p.trail {
                // Streaks first, faint, under the dots.
                chart.draw_series(
                    (0..p.x.len())
                        .filter(|&i| tx[i].is_finite() && ty[i].is_finite())
                        .map(|i| {
                            let from = (f64::from(tx[i]), f64::from(ty[i]));
                            let to = (f64::from(p.x[i]), f64::from(p.y[i]));
                            PathElement::new(vec![from, to], hue(i).mix(0.5))
                        }),
                )?;
            }
            // One pixel a particle for large counts, a 3-pixel dot below 50,000 so that sparse
            // scenes stay visible.
            let dot = p.x.len() < 50_000;
            // With streaks, only the particles that have one are drawn (every n-th at large
            // counts): a million dots would cover the streaks, and the gusts with them.
            let drawn = |i: &usize| p.trail.is_none_or(|(tx, _)| tx[*i].is_finite());
            chart.draw_series((0..p.x.len()).filter(drawn).map(|i| {
                // A fixed scramble of the cluster slot picks a hue: neighbours differ.
                let c = hue(i);
                let at = (f64::from(p.x[i]), f64::from(p.y[i]));
                if dot {
                    EmptyElement::at(at) + Circle::new((0, 0), 1, c.filled())
                } else {
                    EmptyElement::at(at) + Circle::new((0, 0), 0, c.filled())
                }
            }))?;
        }
        Ok(())
    })
}
