//! Scene files (TOML, feature `scene-file`): everything a scene is made of, written down, so
//! that a new effect needs no Rust. A file holds either a field system spelled out (`[field]`:
//! forces, emitters, ROIs with their partition parameters, colliders, the motion model, `dt`)
//! or one of the built-in N-body generators (`[galaxy]` or `[plummer]`, their configs), plus
//! how a run goes: its `name`, `seconds`, the picture box `view`, a `camera` path and a
//! `governor` with its budget. The schema is documented in docs/embedding.md ("Scene files") and
//! `slod scene dump fountain` writes a built-in scene as a working file.
//!
//! A bad file is a [`SlodError::SceneFile`] naming the line, the key and the reason: a file
//! that is not TOML, an unknown key, a wrong type, a value out of its range, a missing
//! background ROI. Range checks are the engine's own ([`Roi::new`], [`Emitter::new`], …), run
//! per entry; the line is found from the entry's span.

use crate::collider::{Collider, Shape};
use crate::dynamics::field::{FieldForces, Wind};
use crate::dynamics::turbulence::Turbulence;
use crate::emitter::{EmissionVolume, Emitter, EmitterSpec};
use crate::error::{Result, SlodError};
use crate::governor::Policy;
use crate::motion::{MotionModel, SplitRule};
use crate::roi::{Aabb, PhysicalAxis, Region, Roi, RoiParams};
use crate::scene::galaxy::GalaxyConfig;
use crate::scene::plummer::PlummerConfig;
use crate::scene::{NbodyScene, Scene};
use crate::view::CameraPath;
use glam::Vec3;
use serde::{Deserialize, Serialize};
use std::ops::Range;
use toml::Spanned;

/// A scene file.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    /// The scene's name in reports.
    pub name: String,
    /// How long a run lasts: simulated seconds (time units for N-body scenes).
    pub seconds: Option<f64>,
    /// The picture box (its x–y plane) for the comparison's pictures and density error.
    pub view: Option<Aabb>,
    /// A camera path the view ROIs follow ("orbit", "fly-in").
    pub camera: Option<CameraPath>,
    /// A frame budget for the governor (§5.2).
    pub governor: Option<GovernorFile>,
    /// A field system, spelled out.
    pub field: Option<Spanned<FieldFile>>,
    /// The galaxy generator (§6).
    pub galaxy: Option<Spanned<GalaxyConfig>>,
    /// The Plummer sphere generator.
    pub plummer: Option<Spanned<PlummerConfig>>,
}

/// `[governor]`: hold a frame budget by adjusting the ROIs' maximum cluster sizes.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GovernorFile {
    /// The budget, ms.
    pub budget_ms: f64,
    /// `model` (the default) or `paper`.
    #[serde(default)]
    pub policy: Policy,
}

/// `[field]`: a field system.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldFile {
    /// Time step, s.
    pub dt: f32,
    /// `rigid` or `linear`.
    #[serde(default)]
    pub model: MotionModel,
    /// `error` or `extent` (linear model).
    #[serde(default)]
    pub split_rule: SplitRule,
    /// Steps between top-down relocation passes (§4.3).
    #[serde(default = "default_topdown")]
    pub topdown_every: u32,
    /// Particles below this height die.
    pub floor: Option<f32>,
    /// `[field.forces]`.
    pub forces: Spanned<ForcesFile>,
    /// `[[field.emitters]]`.
    #[serde(default)]
    pub emitters: Vec<Spanned<EmitterFile>>,
    /// `[[field.rois]]`, in precedence order, the background (`region.everywhere`) last.
    pub rois: Spanned<Vec<Spanned<RoiFile>>>,
    /// `[[field.colliders]]`.
    #[serde(default)]
    pub colliders: Vec<Spanned<ColliderFile>>,
}

fn default_topdown() -> u32 {
    crate::scene::DEFAULT_TOPDOWN_EVERY
}

/// `[field.forces]`.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForcesFile {
    /// Gravitational acceleration, m/s².
    pub gravity: Vec3,
    /// Quadratic drag per unit mass, 1/m (absent: no air).
    pub drag: Option<f32>,
    /// Wind `base + shear·y` (with drag).
    pub wind: Option<Wind>,
    /// A turbulent wind, `{ mean, amplitude, length_scale, evolution, seed }` (with drag;
    /// added to `wind`).
    pub turbulence: Option<Turbulence>,
}

/// `[[field.emitters]]`: an emitter's spec and its random stream.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmitterFile {
    /// Nozzle position.
    pub position: Vec3,
    /// Direction of the cone's axis.
    pub direction: Vec3,
    /// Cone half-angle, radians.
    pub spread: f32,
    /// Mean launch speed, m/s.
    pub speed: f32,
    /// Relative speed jitter.
    pub speed_jitter: f32,
    /// Particles per second.
    pub rate: f32,
    /// Mean lifetime, s.
    pub lifetime: f32,
    /// Relative lifetime jitter.
    pub lifetime_jitter: f32,
    /// Mass of each particle.
    pub mass: f32,
    /// Emission starts at this time, s.
    #[serde(default)]
    pub start: f64,
    /// The random stream (any number; the same number gives the same particles).
    pub stream: u32,
    /// Births over a box around `position`, `{ half_extent, sweep }`, instead of at it.
    pub volume: Option<EmissionVolume>,
}

/// `[[field.rois]]`: a region of interest and its partition parameters (§4.1).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoiFile {
    /// The name in reports and errors.
    pub name: String,
    /// `{ box = { min, max } }`, `{ everywhere = { grid = { min, max } } }` or a cone.
    pub region: Region,
    /// Maximum particles per cluster.
    pub max_cluster: u32,
    /// Maximum cluster breadth, m.
    pub max_breadth: f32,
    /// Grid cell edge, m.
    pub cell_size: f32,
    /// Linear model's split tolerance, m.
    pub tolerance: f32,
    /// Velocity-angle limit θ, radians.
    pub theta: f32,
    /// Speed-ratio limit λ.
    pub lambda: f32,
    /// Emitter clusters keep their first particle's velocity (§5.1).
    #[serde(default)]
    pub first_particle_velocity: bool,
    /// Extra partition dimensions (§3.3).
    #[serde(default)]
    pub axes: Vec<PhysicalAxis>,
    /// Only clusters with a mean particle mass in `[lo, hi)`.
    pub mass_band: Option<(f32, f32)>,
}

/// `[[field.colliders]]`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColliderFile {
    /// The name in reports.
    #[serde(default = "collider_name")]
    pub name: String,
    /// `{ plane = { point, normal } }`, `{ sphere = { centre, radius } }` or
    /// `{ cone = { apex, axis, half_angle, height } }`.
    pub shape: Shape,
    /// Fraction of the normal speed kept, [0, 1].
    pub restitution: f32,
    /// Fraction of the tangential speed lost, [0, 1].
    pub friction: f32,
}

fn collider_name() -> String {
    "collider".into()
}

/// What a scene file describes.
#[derive(Debug, Clone)]
pub enum Described {
    /// A field system.
    Field(Scene),
    /// An N-body system, generated.
    Nbody(NbodyScene),
}

/// A scene file read and checked.
#[derive(Debug, Clone)]
pub struct Loaded {
    /// The file as written.
    pub file: SceneFile,
    /// The scene it describes.
    pub scene: Described,
}

impl SceneFile {
    /// Parses and checks `text` (`origin` names it in errors: a path, or `<string>`).
    pub fn parse(text: &str, origin: &str) -> Result<Loaded> {
        let file: SceneFile = toml::from_str(text).map_err(|e| {
            let at = e.span().map(|s| line_of(text, s.start)).unwrap_or(0);
            let key = e.span().map(|s| key_at(text, s)).unwrap_or_default();
            SlodError::SceneFile {
                origin: origin.into(),
                line: at,
                key,
                reason: e.message().replace('\n', "; "),
            }
        })?;
        let scene = file.describe(text, origin)?;
        Ok(Loaded { file, scene })
    }

    /// Reads and checks the file at `path`.
    pub fn read(path: &std::path::Path) -> Result<Loaded> {
        let text = std::fs::read_to_string(path).map_err(|e| SlodError::io(path, &e))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// The file as TOML text.
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| SlodError::Report(format!("TOML: {e}")))
    }

    /// The scene a parsed file describes, each entry checked by the engine's own rules.
    fn describe(&self, text: &str, origin: &str) -> Result<Described> {
        let fail = |span: Range<usize>, e: SlodError| scene_error(text, origin, span, e);
        let whole = 0..text.len();
        let given = [
            self.field.is_some(),
            self.galaxy.is_some(),
            self.plummer.is_some(),
        ];
        if given.iter().filter(|&&g| g).count() != 1 {
            return Err(fail(
                whole,
                SlodError::BadChoice {
                    name: "scene",
                    value: format!(
                        "{} of [field], [galaxy], [plummer]",
                        given.iter().filter(|&&g| g).count()
                    ),
                    choices: "exactly one of [field], [galaxy] or [plummer]",
                },
            ));
        }
        if let Some(s) = self.seconds {
            crate::system::check_dt(s).map_err(|_| {
                fail(
                    whole.clone(),
                    SlodError::BadParameter {
                        name: "seconds",
                        value: s,
                        why: "a run's length must be finite and > 0",
                    },
                )
            })?;
        }
        if let Some(g) = self.governor {
            crate::governor::check_budget(g.budget_ms).map_err(|e| fail(whole.clone(), e))?;
        }
        if let Some(g) = &self.galaxy {
            let scene = crate::scene::galaxy::galaxy(g.get_ref()).map_err(|e| fail(g.span(), e))?;
            return Ok(Described::Nbody(scene));
        }
        if let Some(p) = &self.plummer {
            let scene =
                crate::scene::plummer::plummer(p.get_ref()).map_err(|e| fail(p.span(), e))?;
            return Ok(Described::Nbody(scene));
        }
        let f = self.field.as_ref().expect("one of the three");
        let ff = f.get_ref();
        let forces = ff.forces.get_ref();
        let forces = FieldForces::new(forces.gravity, forces.drag, forces.wind)
            .and_then(|f| match forces.turbulence {
                Some(t) => f.with_turbulence(t),
                None => Ok(f),
            })
            .map_err(|e| fail(ff.forces.span(), e))?;
        let mut emitters = Vec::with_capacity(ff.emitters.len());
        for e in &ff.emitters {
            emitters.push(e.get_ref().emitter().map_err(|err| fail(e.span(), err))?);
        }
        let mut rois = Vec::with_capacity(ff.rois.get_ref().len());
        for r in ff.rois.get_ref() {
            rois.push(r.get_ref().roi().map_err(|err| fail(r.span(), err))?);
        }
        let mut colliders = Vec::with_capacity(ff.colliders.len());
        for c in &ff.colliders {
            colliders.push(c.get_ref().collider().map_err(|err| fail(c.span(), err))?);
        }
        let scene = Scene {
            forces,
            emitters,
            floor: ff.floor,
            rois,
            dt: ff.dt,
            topdown_every: ff.topdown_every,
            model: ff.model,
            split_rule: ff.split_rule,
            colliders,
        };
        scene.validate().map_err(|e| {
            let span = match e {
                SlodError::NoBackground => ff.rois.span(),
                _ => f.span(),
            };
            fail(span, e)
        })?;
        Ok(Described::Field(scene))
    }

    /// A field scene written down as a file (`slod scene dump`).
    pub fn of_field(name: &str, scene: &Scene, seconds: f64, view: Aabb) -> SceneFile {
        let sp = |v| Spanned::new(0..0, v);
        let f = FieldFile {
            dt: scene.dt,
            model: scene.model,
            split_rule: scene.split_rule,
            topdown_every: scene.topdown_every,
            floor: scene.floor,
            forces: sp(ForcesFile {
                gravity: scene.forces.gravity,
                drag: scene.forces.drag,
                wind: scene.forces.wind,
                turbulence: scene.forces.turbulence,
            }),
            emitters: scene
                .emitters
                .iter()
                .map(|e| Spanned::new(0..0, EmitterFile::of(e)))
                .collect(),
            rois: Spanned::new(
                0..0,
                scene
                    .rois
                    .iter()
                    .map(|r| Spanned::new(0..0, RoiFile::of(r)))
                    .collect(),
            ),
            colliders: scene
                .colliders
                .iter()
                .map(|c| {
                    Spanned::new(
                        0..0,
                        ColliderFile {
                            name: c.name.into(),
                            shape: c.shape,
                            restitution: c.restitution,
                            friction: c.friction,
                        },
                    )
                })
                .collect(),
        };
        SceneFile {
            name: name.into(),
            seconds: Some(seconds),
            view: Some(view),
            camera: None,
            governor: None,
            field: Some(Spanned::new(0..0, f)),
            galaxy: None,
            plummer: None,
        }
    }
}

impl EmitterFile {
    fn of(e: &Emitter) -> Self {
        let s = e.spec();
        EmitterFile {
            position: s.position,
            direction: s.direction,
            spread: s.spread,
            speed: s.speed,
            speed_jitter: s.speed_jitter,
            rate: s.rate,
            lifetime: s.lifetime,
            lifetime_jitter: s.lifetime_jitter,
            mass: s.mass,
            start: s.start,
            stream: e.stream(),
            volume: e.volume(),
        }
    }

    fn emitter(&self) -> Result<Emitter> {
        let spec = EmitterSpec {
            position: self.position,
            direction: self.direction,
            spread: self.spread,
            speed: self.speed,
            speed_jitter: self.speed_jitter,
            rate: self.rate,
            lifetime: self.lifetime,
            lifetime_jitter: self.lifetime_jitter,
            mass: self.mass,
            start: self.start,
        };
        let e = Emitter::with_stream(spec, self.stream)?;
        match self.volume {
            Some(v) => e.with_volume(v),
            None => Ok(e),
        }
    }
}

impl RoiFile {
    fn of(r: &Roi) -> Self {
        let p = r.params;
        RoiFile {
            name: r.name.clone(),
            region: r.region,
            max_cluster: p.max_cluster,
            max_breadth: p.max_breadth,
            cell_size: p.cell_size,
            tolerance: p.tolerance,
            theta: p.theta,
            lambda: p.lambda,
            first_particle_velocity: p.first_particle_velocity,
            axes: r.axes.clone(),
            mass_band: r.mass_band,
        }
    }

    fn roi(&self) -> Result<Roi> {
        let params = RoiParams {
            max_cluster: self.max_cluster,
            max_breadth: self.max_breadth,
            cell_size: self.cell_size,
            tolerance: self.tolerance,
            theta: self.theta,
            lambda: self.lambda,
            first_particle_velocity: self.first_particle_velocity,
        };
        let mut roi = Roi::new(&self.name, self.region, params)?;
        for a in &self.axes {
            roi = roi.with_axis(PhysicalAxis::new(a.quantity, a.edges.clone())?);
        }
        if let Some((lo, hi)) = self.mass_band {
            roi = roi.with_mass_band(lo, hi)?;
        }
        Ok(roi)
    }
}

impl ColliderFile {
    /// The collider; a normal or axis already of unit length (within 1e-5) is kept as
    /// written, so that a dumped scene reads back bit for bit.
    fn collider(&self) -> Result<Collider> {
        let mut c = Collider::new(self.shape, self.restitution, self.friction)?;
        let unit = |v: Vec3| (v.length() - 1.0).abs() < 1e-5;
        match self.shape {
            Shape::Plane { normal, .. } | Shape::Cone { axis: normal, .. } if unit(normal) => {
                c.shape = self.shape;
            }
            _ => {}
        }
        Ok(c.named(intern(&self.name)))
    }
}

/// Collider names are `&'static str` (colliders are `Copy`): each distinct name read from a
/// file is kept once for the process's life.
pub(crate) fn intern(name: &str) -> &'static str {
    use std::collections::BTreeSet;
    use std::sync::Mutex;
    static NAMES: Mutex<BTreeSet<&'static str>> = Mutex::new(BTreeSet::new());
    let mut names = NAMES.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(&n) = names.get(name) {
        return n;
    }
    let n: &'static str = Box::leak(name.to_owned().into_boxed_str());
    names.insert(n);
    n
}

/// 1-based line of byte `at` in `text`.
fn line_of(text: &str, at: usize) -> usize {
    text[..at.min(text.len())].matches('\n').count() + 1
}

/// The key on the line where `span` starts: the text before `=` (or a `[table]` header).
fn key_at(text: &str, span: Range<usize>) -> String {
    let start = text[..span.start.min(text.len())]
        .rfind('\n')
        .map_or(0, |i| i + 1);
    let line = text[start..].lines().next().unwrap_or("");
    let key = line.split('=').next().unwrap_or("").trim();
    key.to_string()
}

/// The key an engine error is about, as the file spells it.
fn key_of(e: &SlodError) -> Option<String> {
    Some(match e {
        SlodError::ZeroMaxCluster(_) => "max_cluster".into(),
        SlodError::BadBreadth(_) => "max_breadth".into(),
        SlodError::ThetaOutOfRange(_) => "theta".into(),
        SlodError::LambdaBelowOne(_) => "lambda".into(),
        SlodError::NegativeMass(_) => "mass".into(),
        SlodError::EmptyRegion { .. } => "region".into(),
        SlodError::NoBackground => "rois".into(),
        SlodError::GridTooLarge { .. } => "cell_size".into(),
        SlodError::BadAxisEdges(_) => "axes".into(),
        SlodError::BadParameter { name, .. } => name.split(' ').next_back()?.to_string(),
        SlodError::NonFinite { what, .. } => what.split(' ').next_back()?.to_string(),
        _ => return None,
    })
}

/// An engine error inside the entry at `span`, placed at the line of its key in the entry (or
/// the entry's first line).
fn scene_error(text: &str, origin: &str, span: Range<usize>, e: SlodError) -> SlodError {
    let key = key_of(&e).unwrap_or_default();
    // The entry: from its span's start to the next `[[` entry (an array-of-tables entry's
    // span may cover only its header), or the span's end, whichever is later.
    let from = span.start.min(text.len());
    let rest = &text[from..];
    let next = rest
        .match_indices("\n[[")
        .next()
        .map_or(rest.len(), |(i, _)| i);
    let end = (from + next).max(span.end.min(text.len()));
    let mut at = from;
    let mut pos = from;
    for l in text[from..end].split('\n') {
        let k = l.split('=').next().unwrap_or("").trim();
        if !key.is_empty() && (k == key || k.ends_with(&format!(".{key}"))) {
            at = pos;
            break;
        }
        pos += l.len() + 1;
    }
    SlodError::SceneFile {
        origin: origin.into(),
        line: line_of(text, at),
        key,
        reason: e.to_string().replace('\n', "; "),
    }
}
