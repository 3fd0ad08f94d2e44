//! The scenes `slod run` and `slod compare` build from command-line knobs: the fountain, the
//! cones and the storm from [`FieldArgs`], the galaxy and the Plummer sphere from [`SceneArgs`], and the
//! gravity solver.

use crate::dynamics::gravity::{BarnesHut, DirectSum, Gravity};
use crate::motion::{MotionModel, SplitRule};
use crate::roi::Aabb;
use crate::scene::cones::{cones, ConesConfig};
use crate::scene::fountain::{fountain, FountainConfig, Scale};
use crate::scene::galaxy::{galaxy, GalaxyConfig};
use crate::scene::plummer::{plummer, PlummerConfig};
use crate::scene::storm::{storm, StormConfig};
use crate::scene::{NbodyScene, Scene};
use glam::Vec3;

/// How the comparison shows a built-in scene: its name in reports and the box whose x–y
/// rectangle the pictures show and the density error is measured over.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Framing {
    /// The name in reports.
    pub name: &'static str,
    /// The picture box (its x–y plane).
    pub view: Aabb,
}

/// The fountain's framing.
pub fn fountain_framing() -> Framing {
    Framing {
        name: "fountain",
        view: Aabb::new(Vec3::new(-7.0, 0.0, -6.0), Vec3::new(7.0, 6.5, 6.0)),
    }
}

/// The cones' framing.
pub fn cones_framing() -> Framing {
    Framing {
        name: "cones",
        view: Aabb::new(Vec3::new(-5.0, 0.0, -3.0), Vec3::new(5.0, 6.0, 3.0)),
    }
}

/// The storm's framing ([`crate::scene::storm::view`]).
pub fn storm_framing() -> Framing {
    Framing {
        name: "storm",
        view: crate::scene::storm::view(),
    }
}

/// An N-body scene's framing.
pub fn nbody_framing(kind: Kind) -> Framing {
    match kind {
        Kind::Galaxy => Framing {
            name: "galaxy",
            view: Aabb::new(Vec3::new(-6.0, -6.0, -1.0), Vec3::new(6.0, 6.0, 1.0)),
        },
        Kind::Plummer => Framing {
            name: "plummer",
            view: Aabb::new(Vec3::new(-2.0, -2.0, -2.0), Vec3::new(2.0, 2.0, 2.0)),
        },
    }
}

/// Which N-body scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// The rotating disk galaxy.
    Galaxy,
    /// The equal-mass Plummer sphere.
    Plummer,
}

/// N-body scene knobs the command line sets.
#[derive(Debug, Clone, Copy)]
#[allow(missing_docs)]
pub struct SceneArgs {
    pub kind: Kind,
    pub stars: usize,
    pub seed: u64,
    pub max_cluster: u32,
    pub heavy_max_cluster: Option<u32>,
    pub softening: Option<f64>,
    pub breadth: Option<f32>,
    pub cell_breadths: Option<f32>,
    pub bypass: bool,
    pub near_field: Option<f64>,
    pub near_every: Option<u32>,
    pub model: MotionModel,
}

/// Stars (bodies) at a scale: paper 10,000, default 100,000, large 1,000,000.
pub fn stars_for(scale: Option<Scale>) -> usize {
    match scale {
        Some(Scale::Paper) => 10_000,
        None => 100_000,
        Some(Scale::Large) => 1_000_000,
    }
}

impl SceneArgs {
    /// The knobs of `slod run galaxy|plummer` with no options.
    pub fn new(kind: Kind) -> Self {
        SceneArgs {
            kind,
            stars: 100_000,
            seed: 1,
            max_cluster: 16,
            heavy_max_cluster: None,
            softening: None,
            breadth: None,
            cell_breadths: None,
            bypass: false,
            near_field: None,
            near_every: None,
            model: MotionModel::Rigid,
        }
    }
}

/// The scene for `a` at maximum cluster size `k`.
pub fn scene(a: &SceneArgs, k: u32) -> crate::Result<NbodyScene> {
    match nbody_config(a, k) {
        NbodyConfig::Galaxy(c) => galaxy(&c),
        NbodyConfig::Plummer(c) => plummer(&c),
    }
}

/// The generator config of an N-body scene.
#[derive(Debug, Clone, Copy)]
pub enum NbodyConfig {
    /// The galaxy's.
    Galaxy(GalaxyConfig),
    /// The Plummer sphere's.
    Plummer(PlummerConfig),
}

/// The generator config for `a` at maximum cluster size `k`.
pub fn nbody_config(a: &SceneArgs, k: u32) -> NbodyConfig {
    match a.kind {
        Kind::Galaxy => {
            let d = GalaxyConfig::default();
            NbodyConfig::Galaxy(GalaxyConfig {
                stars: a.stars,
                seed: a.seed,
                max_cluster: k,
                heavy_max_cluster: a.heavy_max_cluster.unwrap_or(1),
                softening: a.softening.unwrap_or(d.softening),
                breadth: a.breadth,
                cell_breadths: a.cell_breadths.unwrap_or(d.cell_breadths),
                bypass: a.bypass,
                near_field: a.near_field.or(d.near_field),
                near_every: a.near_every.or(d.near_every),
                model: a.model,
                ..d
            })
        }
        Kind::Plummer => {
            let d = PlummerConfig::default();
            NbodyConfig::Plummer(PlummerConfig {
                bodies: a.stars,
                seed: a.seed,
                max_cluster: k,
                softening: a.softening.unwrap_or(d.softening),
                model: a.model,
                ..d
            })
        }
    }
}

/// Direct summation or Barnes-Hut (monopoles) at `theta`.
pub fn gravity(direct: bool, theta: f64, softening: f64) -> crate::Result<Gravity> {
    Ok(if direct {
        Gravity::Direct(DirectSum::new(softening)?)
    } else {
        Gravity::BarnesHut(BarnesHut::new(theta, softening)?)
    })
}

/// Turns on quadrupole moments when the solver is Barnes-Hut.
pub fn with_quadrupoles(g: Gravity, on: bool) -> Gravity {
    match g {
        Gravity::BarnesHut(b) => Gravity::BarnesHut(b.with_quadrupoles(on)),
        d => d,
    }
}

/// Which field scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldKind {
    /// The three-stream fountain.
    Fountain,
    /// Two streams falling on two cones (Fig. 7).
    Cones,
    /// Snow in turbulent wind (issue 19).
    Storm,
}

/// Field scene knobs the command line sets.
#[derive(Debug, Clone, Copy)]
pub struct FieldArgs {
    /// Which scene.
    pub kind: FieldKind,
    /// Paper or large.
    pub scale: Scale,
    /// The emitters' seed.
    pub seed: u64,
    /// The background ROI's maximum cluster size.
    pub max_cluster: u32,
    /// How clusters' members move.
    pub model: MotionModel,
    /// When linear clusters split (fountain).
    pub split_rule: SplitRule,
    /// Emitter clusters keep their first particle's velocity (§5.1; fountain).
    pub first_particle_velocity: bool,
    /// Grid cell edge in breadths (fountain; default [`crate::roi::CELL_BREADTHS`]).
    pub cell_breadths: Option<f32>,
    /// Maximum cluster size in the emitters' ROIs (fountain).
    pub emitter_max_cluster: Option<u32>,
}

impl FieldArgs {
    /// The defaults of `slod run` for `kind`.
    pub fn new(kind: FieldKind) -> Self {
        Self {
            kind,
            scale: Scale::Paper,
            seed: 1,
            max_cluster: 16,
            model: MotionModel::default(),
            split_rule: SplitRule::default(),
            first_particle_velocity: false,
            cell_breadths: None,
            emitter_max_cluster: None,
        }
    }
}

/// A field scene's framing.
pub fn field_framing(kind: FieldKind) -> Framing {
    match kind {
        FieldKind::Fountain => fountain_framing(),
        FieldKind::Cones => cones_framing(),
        FieldKind::Storm => storm_framing(),
    }
}

/// The field scene for `a`.
pub fn field_scene(a: &FieldArgs) -> crate::Result<Scene> {
    if a.kind == FieldKind::Storm {
        let d = StormConfig::default();
        return storm(&StormConfig {
            scale: a.scale,
            seed: a.seed,
            max_cluster: a.max_cluster,
            model: a.model,
            split_rule: a.split_rule,
            cell_breadths: a.cell_breadths.unwrap_or(d.cell_breadths),
            ..d
        });
    }
    if a.kind == FieldKind::Cones {
        let d = ConesConfig::default();
        return cones(&ConesConfig {
            seed: a.seed,
            max_cluster: a.max_cluster,
            model: a.model,
            rate: match a.scale {
                Scale::Paper => d.rate,
                Scale::Large => 60.0 * d.rate,
            },
            ..d
        });
    }
    let d = FountainConfig::default();
    fountain(&FountainConfig {
        scale: a.scale,
        seed: a.seed,
        max_cluster: a.max_cluster,
        first_particle_velocity: a.first_particle_velocity,
        model: a.model,
        split_rule: a.split_rule,
        cell_breadths: a.cell_breadths.unwrap_or(d.cell_breadths),
        emitter_max_cluster: a.emitter_max_cluster,
        ..d
    })
}

/// A built-in scene as `slod run NAME` builds it with default options, written as a scene file
/// (`slod scene dump NAME`).
#[cfg(feature = "scene-file")]
pub fn dump(name: &str) -> crate::Result<String> {
    use crate::scene::file::SceneFile;
    use toml::Spanned;
    let file = match name {
        "fountain" | "cones" | "storm" => {
            let kind = match name {
                "cones" => FieldKind::Cones,
                "storm" => FieldKind::Storm,
                _ => FieldKind::Fountain,
            };
            let scene = field_scene(&FieldArgs::new(kind))?;
            SceneFile::of_field(name, &scene, 15.0, field_framing(kind).view)
        }
        "galaxy" | "plummer" => {
            let kind = if name == "galaxy" {
                Kind::Galaxy
            } else {
                Kind::Plummer
            };
            let a = SceneArgs::new(kind);
            let mut f = SceneFile {
                name: name.into(),
                seconds: Some(15.0),
                view: Some(nbody_framing(kind).view),
                camera: None,
                governor: None,
                field: None,
                galaxy: None,
                plummer: None,
            };
            match nbody_config(&a, a.max_cluster) {
                NbodyConfig::Galaxy(c) => f.galaxy = Some(Spanned::new(0..0, c)),
                NbodyConfig::Plummer(c) => f.plummer = Some(Spanned::new(0..0, c)),
            }
            f
        }
        _ => {
            return Err(crate::SlodError::BadChoice {
                name: "scene",
                value: name.into(),
                choices: "fountain, cones, storm, galaxy, plummer",
            })
        }
    };
    file.to_toml()
}
