//! The live viewer of `slod view` (feature `viewer`): a field scene drawn by a small software
//! renderer into a `u32` pixel buffer, shown in a minifb window, or rendered off-screen to a
//! PNG (`--screenshot FILE --frames N`).
//!
//! The SLOD engine and the no-SLOD baseline run side by side from the same scene, so that the
//! `S` key switches between them at the same simulated moment. What is drawn:
//! * the particles, additively, white, or tinted by cluster (`C`);
//! * the ROIs' boxes as outlines (`R`), the background's grid box included;
//! * a frame-time graph of the shown engine's step (the bottom strip), and the governor's
//!   budget as a red line when there is one (§5.2).
//!
//! The camera orbits the scene: drag with the left mouse button, zoom with the wheel (or `+`
//! and `-`). `Escape` quits. The window's title says which engine is shown, the particle and
//! cluster counts and the last step's time.

use crate::governor::{FrameCost, Governor, Policy};
use crate::prelude::*;
use crate::roi::RoiParams;
use std::collections::VecDeque;
use std::path::Path;

/// Frames of history in the frame-time graph.
const GRAPH_FRAMES: usize = 240;
/// Height of the frame-time strip, pixels.
const GRAPH_HEIGHT: usize = 90;

/// The viewer's state: both engines, what is shown, the camera and the frame times.
pub struct Viewer {
    width: usize,
    height: usize,
    pixels: Vec<u32>,
    slod: SlodSim,
    baseline: BaselineSim,
    governor: Option<(Governor, Vec<RoiParams>)>,
    /// Show the SLOD engine (else the baseline).
    pub show_slod: bool,
    /// Tint particles by cluster.
    pub tint: bool,
    /// Draw the ROIs' outlines.
    pub show_rois: bool,
    target: Vec3,
    yaw: f32,
    pitch: f32,
    distance: f32,
    frame_ms: VecDeque<(f64, f64)>,
    snapshot: Particles,
}

impl Viewer {
    /// A viewer of `scene` looking at the middle of `view`, `width × height` pixels, with a
    /// governor holding `budget` (ms, policy) over the SLOD engine when given.
    pub fn new(
        scene: &Scene,
        view: Aabb,
        budget: Option<(f64, Policy)>,
        width: usize,
        height: usize,
    ) -> Result<Self> {
        if !(64..=8192).contains(&width) || !(64 + GRAPH_HEIGHT..=8192).contains(&height) {
            return Err(SlodError::BadParameter {
                name: "window size",
                value: (width * height) as f64,
                why: "width in 64..=8192 and height in 154..=8192 pixels",
            });
        }
        let mut slod = SlodSim::new(scene)?;
        // A governor sets the sizes itself: `auto` mode stays out of its way.
        if budget.is_some() {
            slod.set_auto(false);
        }
        let governor = budget
            .map(|(b, policy)| -> Result<_> {
                let base: Vec<RoiParams> = (0..scene.rois.len())
                    .map(|r| slod.roi_params(r))
                    .collect::<Result<_>>()?;
                let sizes = base.iter().map(|p| p.max_cluster).collect();
                Ok((Governor::new(b, policy, sizes, 512)?, base))
            })
            .transpose()?;
        let extent = (view.max - view.min).length();
        Ok(Self {
            width,
            height,
            pixels: vec![0; width * height],
            slod,
            baseline: BaselineSim::new(scene)?,
            governor,
            show_slod: true,
            tint: true,
            show_rois: true,
            target: 0.5 * (view.min + view.max),
            yaw: 0.0,
            pitch: 0.25,
            distance: 1.2 * extent,
            frame_ms: VecDeque::with_capacity(GRAPH_FRAMES),
            snapshot: Particles::default(),
        })
    }

    /// Steps both engines by `dt` (the governor adjusts the SLOD engine after its step) and
    /// records the shown engine's step time.
    pub fn step(&mut self, dt: f64) -> Result<()> {
        self.slod.step(dt)?;
        self.baseline.step(dt)?;
        let budget = if let Some((g, base)) = self.governor.as_mut() {
            let cost = FrameCost::of_step(&self.slod.timings(), &self.slod.counts());
            let settings = g.observe(&cost);
            self.slod.apply_governor(base, &settings)?;
            g.budget_ms()
        } else {
            f64::NAN
        };
        let ms = if self.show_slod {
            self.slod.step_ms()
        } else {
            self.baseline.step_ms()
        };
        if self.frame_ms.len() == GRAPH_FRAMES {
            self.frame_ms.pop_front();
        }
        self.frame_ms.push_back((ms, budget));
        Ok(())
    }

    /// Turns the camera by `yaw` and `pitch` radians (pitch kept within ±1.5).
    pub fn orbit(&mut self, yaw: f32, pitch: f32) {
        self.yaw += yaw;
        self.pitch = (self.pitch + pitch).clamp(-1.5, 1.5);
    }

    /// Moves the camera towards (`factor` < 1) or away from the target.
    pub fn zoom(&mut self, factor: f32) {
        self.distance = (self.distance * factor).clamp(0.5, 1e4);
    }

    fn camera(&self) -> Result<Camera> {
        let dir = Vec3::new(
            self.pitch.cos() * self.yaw.sin(),
            self.pitch.sin(),
            self.pitch.cos() * self.yaw.cos(),
        );
        let aspect = self.width as f32 / (self.height - GRAPH_HEIGHT) as f32;
        Camera::new(
            self.target + dir * self.distance,
            self.target,
            0.8,
            aspect,
            0.05,
            10.0 * self.distance,
        )
    }

    /// A one-line status: the engine shown, its particles and clusters, the last step.
    pub fn status(&self) -> String {
        let (name, sim): (&str, &dyn Simulation<Timings = StepTimings>) = if self.show_slod {
            ("SLOD", &self.slod)
        } else {
            ("no SLOD", &self.baseline)
        };
        format!(
            "slod view: {name}, {} particles in {} clusters, step {:.3} ms (S: SLOD, C: tint, R: ROIs)",
            sim.particles(),
            sim.clusters(),
            sim.step_ms()
        )
    }

    /// Draws the frame into the pixel buffer.
    pub fn render(&mut self) -> Result<()> {
        let cam = self.camera()?;
        self.pixels.fill(0x0010_1018);
        let scene_h = self.height - GRAPH_HEIGHT;
        if self.show_slod {
            self.slod.snapshot(&mut self.snapshot);
        } else {
            self.baseline.snapshot(&mut self.snapshot);
        }
        let snap = std::mem::take(&mut self.snapshot);
        for i in 0..snap.len() {
            let p = Vec3::new(snap.pos[0][i], snap.pos[1][i], snap.pos[2][i]);
            let Some(s) = cam.project_visible(p) else {
                continue;
            };
            let colour = match (self.tint, snap.owner.get(i)) {
                (true, Some(&c)) => tint_of(c),
                _ => 0x00c8_c8c8,
            };
            // A 2×2 dot, so that a stream reads at a glance.
            let (x, y) = self.to_pixel(s, scene_h);
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                self.add(x + dx, y + dy, colour);
            }
        }
        self.snapshot = snap;
        if self.show_rois {
            let rois: Vec<Aabb> = self
                .slod
                .tree()
                .rois()
                .iter()
                .map(|t| t.roi.region.grid_box())
                .collect();
            let last = rois.len().saturating_sub(1);
            for (r, b) in rois.iter().enumerate() {
                let colour = if r == last { 0x0040_4060 } else { 0x0030_a0ff };
                self.outline(&cam, b, colour, scene_h);
            }
        }
        self.graph(scene_h);
        Ok(())
    }

    fn to_pixel(&self, s: [f32; 2], h: usize) -> (i64, i64) {
        let x = (0.5 * (s[0] + 1.0) * self.width as f32) as i64;
        let y = (0.5 * (1.0 - s[1]) * h as f32) as i64;
        (x, y)
    }

    /// Adds `colour` to the pixel at (x, y), saturating (particles pile up into brightness).
    fn add(&mut self, x: i64, y: i64, colour: u32) {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return;
        }
        let px = &mut self.pixels[y as usize * self.width + x as usize];
        let mut out = 0;
        for shift in [0, 8, 16] {
            let a = (*px >> shift) & 0xff;
            let b = ((colour >> shift) & 0xff) / 2;
            out |= (a + b).min(0xff) << shift;
        }
        *px = out;
    }

    fn set(&mut self, x: i64, y: i64, colour: u32) {
        if x >= 0 && y >= 0 && x < self.width as i64 && y < self.height as i64 {
            self.pixels[y as usize * self.width + x as usize] = colour;
        }
    }

    /// A line from `a` to `b` in pixels (DDA).
    fn line(&mut self, a: (i64, i64), b: (i64, i64), colour: u32) {
        let n = (b.0 - a.0).abs().max((b.1 - a.1).abs()).clamp(1, 4 * 8192);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let x = a.0 as f64 + t * (b.0 - a.0) as f64;
            let y = a.1 as f64 + t * (b.1 - a.1) as f64;
            self.set(x.round() as i64, y.round() as i64, colour);
        }
    }

    /// The twelve edges of `b` where both ends are in front of the camera.
    fn outline(&mut self, cam: &Camera, b: &Aabb, colour: u32, h: usize) {
        let corner = |k: usize| {
            Vec3::new(
                if k & 1 == 0 { b.min.x } else { b.max.x },
                if k & 2 == 0 { b.min.y } else { b.max.y },
                if k & 4 == 0 { b.min.z } else { b.max.z },
            )
        };
        for k in 0..8 {
            for bit in [1, 2, 4] {
                if k & bit == 0 {
                    let (p, q) = (cam.project(corner(k)), cam.project(corner(k | bit)));
                    if let (Some(p), Some(q)) = (p, q) {
                        let (p, q) = (self.to_pixel(p, h), self.to_pixel(q, h));
                        self.line(p, q, colour);
                    }
                }
            }
        }
    }

    /// The frame-time strip: one bar per frame (green, or orange above the budget), the budget
    /// as a red line.
    fn graph(&mut self, top: usize) {
        for y in top..self.height {
            for x in 0..self.width {
                self.pixels[y * self.width + x] = 0x0008_0808;
            }
        }
        let scale = self
            .frame_ms
            .iter()
            .flat_map(|&(ms, b)| [ms, if b.is_finite() { b } else { 0.0 }])
            .fold(1e-3, f64::max)
            * 1.25;
        let h = (GRAPH_HEIGHT - 4) as f64;
        let bottom = self.height as i64 - 2;
        let frames: Vec<(f64, f64)> = self.frame_ms.iter().copied().collect();
        let bar = (self.width / GRAPH_FRAMES).max(1);
        for (i, &(ms, budget)) in frames.iter().enumerate() {
            let x0 = (i * self.width / GRAPH_FRAMES) as i64;
            let y = bottom - (ms / scale * h) as i64;
            let colour = if budget.is_finite() && ms > budget {
                0x00ff_a020
            } else {
                0x0040_d060
            };
            for x in x0..x0 + bar as i64 {
                self.line((x, bottom), (x, y), colour);
            }
            if budget.is_finite() {
                let yb = bottom - (budget / scale * h) as i64;
                self.line((x0, yb), (x0 + bar as i64, yb), 0x00ff_3030);
            }
        }
    }

    /// The pixel buffer, `0RGB` per pixel, rows top to bottom.
    pub fn pixels(&self) -> &[u32] {
        &self.pixels
    }

    /// The buffer's size in pixels.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Writes the buffer as an RGB PNG.
    pub fn save_png(&self, path: &Path) -> Result<()> {
        let rgb: Vec<u8> = self
            .pixels
            .iter()
            .flat_map(|&p| [(p >> 16) as u8, (p >> 8) as u8, p as u8])
            .collect();
        let file = std::fs::File::create(path).map_err(|e| SlodError::io(path, &e))?;
        let mut enc = png::Encoder::new(
            std::io::BufWriter::new(file),
            self.width as u32,
            self.height as u32,
        );
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()?.write_image_data(&rgb)?;
        Ok(())
    }
}

/// A bright colour per cluster slot (a hash of it).
fn tint_of(c: u32) -> u32 {
    let h = c.wrapping_mul(0x9E37_79B9).rotate_left(13);
    let ch = |s: u32| 0x60 + ((h >> s) & 0x9f);
    (ch(0) << 16) | (ch(8) << 8) | ch(16)
}

/// A frame budget, ms, and the governor's policy.
pub type Budget = (f64, Policy);

/// The scene `slod view` shows: a built-in field scene by name (`fountain`, `cones`, `storm`) or a
/// field scene file; its picture box and the file's governor budget.
pub fn scene(name: Option<&str>, file: Option<&Path>) -> Result<(Scene, Aabb, Option<Budget>)> {
    use crate::compare::scenes::{field_framing, field_scene, FieldArgs, FieldKind};
    match (name, file) {
        (Some(n @ ("fountain" | "cones" | "storm")), None) => {
            let kind = match n {
                "cones" => FieldKind::Cones,
                "storm" => FieldKind::Storm,
                _ => FieldKind::Fountain,
            };
            Ok((
                field_scene(&FieldArgs::new(kind))?,
                field_framing(kind).view,
                None,
            ))
        }
        (None, Some(path)) => {
            let loaded = crate::scene::file::SceneFile::read(path)?;
            let crate::scene::file::Described::Field(scene) = loaded.scene else {
                return Err(SlodError::Incompatible {
                    option: "slod view --scene",
                    why: "the viewer shows field scenes",
                });
            };
            let view = loaded.file.view.unwrap_or_else(|| {
                scene
                    .rois
                    .last()
                    .map_or(field_framing(FieldKind::Fountain).view, |r| {
                        r.region.grid_box()
                    })
            });
            let budget = loaded.file.governor.map(|g| (g.budget_ms, g.policy));
            Ok((scene, view, budget))
        }
        (name, _) => Err(SlodError::BadChoice {
            name: "scene",
            value: name.unwrap_or("(none)").into(),
            choices: "fountain, cones, storm, or --scene FILE (a field scene)",
        }),
    }
}

/// How `slod view` runs.
#[derive(Debug, Clone)]
pub struct ViewRun {
    /// Render this many frames off-screen (in a window too, when a display is there), write
    /// the PNG here and exit.
    pub screenshot: Option<(std::path::PathBuf, usize)>,
    /// Window size, pixels.
    pub size: (usize, usize),
}

/// `slod view [NAME | --scene FILE] [--screenshot PNG --frames N] [--budget-ms B]` at
/// 960×640.
pub fn command(
    name: Option<&str>,
    file: Option<&Path>,
    screenshot: Option<(std::path::PathBuf, usize)>,
    budget_ms: Option<f64>,
) -> Result<()> {
    let (sc, view_box, budget) = scene(name, file)?;
    let how = ViewRun {
        screenshot,
        size: (960, 640),
    };
    view(
        &sc,
        view_box,
        budget_ms.map(|b| (b, Policy::Model)).or(budget),
        &how,
    )
}

/// `slod view`: a window until Escape, or a screenshot.
pub fn view(
    scene: &Scene,
    framing: Aabb,
    budget: Option<(f64, Policy)>,
    how: &ViewRun,
) -> Result<()> {
    let mut v = Viewer::new(scene, framing, budget, how.size.0, how.size.1)?;
    let dt = f64::from(scene.dt);
    if let Some((path, frames)) = &how.screenshot {
        // A window when a display is there (CI runs this under Xvfb), else off-screen only.
        let mut window = std::env::var_os("DISPLAY").and_then(|_| open_window(&v).ok());
        for _ in 0..*frames {
            v.step(dt)?;
            v.orbit(0.004, 0.0);
            v.render()?;
            if let Some(w) = window.as_mut() {
                present(w, &v)?;
            }
        }
        v.save_png(path)?;
        println!(
            "wrote {} ({}×{}, {} frames, {}): {}",
            path.display(),
            v.width,
            v.height,
            frames,
            if window.is_some() {
                "shown in a window"
            } else {
                "off-screen"
            },
            v.status()
        );
        return Ok(());
    }
    let mut w = open_window(&v)?;
    let mut last_mouse: Option<(f32, f32)> = None;
    while w.is_open() && !w.is_key_down(minifb::Key::Escape) {
        for k in w.get_keys_pressed(minifb::KeyRepeat::No) {
            match k {
                minifb::Key::S => v.show_slod = !v.show_slod,
                minifb::Key::C => v.tint = !v.tint,
                minifb::Key::R => v.show_rois = !v.show_rois,
                minifb::Key::Equal | minifb::Key::NumPadPlus => v.zoom(0.9),
                minifb::Key::Minus | minifb::Key::NumPadMinus => v.zoom(1.1),
                _ => {}
            }
        }
        let mouse = w.get_mouse_pos(minifb::MouseMode::Pass);
        if w.get_mouse_down(minifb::MouseButton::Left) {
            if let (Some((x0, y0)), Some((x, y))) = (last_mouse, mouse) {
                v.orbit(-(x - x0) * 0.01, (y - y0) * 0.01);
            }
            last_mouse = mouse;
        } else {
            last_mouse = None;
        }
        if let Some((_, dy)) = w.get_scroll_wheel() {
            v.zoom(if dy > 0.0 { 0.9 } else { 1.1 });
        }
        v.step(dt)?;
        v.render()?;
        w.set_title(&v.status());
        present(&mut w, &v)?;
    }
    Ok(())
}

fn window_error(e: minifb::Error) -> SlodError {
    SlodError::Report(format!("window: {e}"))
}

fn open_window(v: &Viewer) -> Result<minifb::Window> {
    let mut w = minifb::Window::new(
        "slod view",
        v.width,
        v.height,
        minifb::WindowOptions::default(),
    )
    .map_err(window_error)?;
    w.set_target_fps(60);
    Ok(w)
}

fn present(w: &mut minifb::Window, v: &Viewer) -> Result<()> {
    w.update_with_buffer(&v.pixels, v.width, v.height)
        .map_err(window_error)
}
