//! Regions of interest (§4, §4.1, §5.1): where an ROI is, which particles it takes, and the
//! partitioning parameters that define its simulation level of detail.

use crate::error::{Result, SlodError};
use glam::Vec3;

/// An axis-aligned box.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Aabb {
    /// Lower corner.
    pub min: Vec3,
    /// Upper corner.
    pub max: Vec3,
}

impl Aabb {
    /// A box from two corners (not checked; see [`Roi::new`]).
    pub const fn new(min: Vec3, max: Vec3) -> Self {
        Self { min, max }
    }

    /// A cube of half-edge `half` around `centre`.
    pub fn around(centre: Vec3, half: f32) -> Self {
        Self::new(centre - Vec3::splat(half), centre + Vec3::splat(half))
    }

    /// Half-open containment: `min <= p < max` on every axis.
    #[inline]
    pub fn contains(&self, p: Vec3) -> bool {
        p.cmpge(self.min).all() && p.cmplt(self.max).all()
    }

    /// True when the box is finite and has volume.
    pub fn is_valid(&self) -> bool {
        self.min.is_finite() && self.max.is_finite() && self.max.cmpgt(self.min).all()
    }
}

/// The partitioning parameters of one ROI (§4.1, §6.2).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RoiParams {
    /// Maximum particles per cluster: a goal, not a hard cap (§4.1).
    pub max_cluster: u32,
    /// Maximum cluster breadth, metres: the merge rules keep a cluster's box of member
    /// offsets within twice this (§4.1).
    pub max_breadth: f32,
    /// Edge of the ROI grid's cells, metres. Set apart from the breadth: the merge rules
    /// enforce the breadth, the cells only bucket clusters, and a cluster relocates when it
    /// crosses a cell boundary, so larger cells mean rarer relocations (see `tree::grid`).
    /// [`RoiParams::new`] sets [`CELL_BREADTHS`] breadths.
    pub cell_size: f32,
    /// Linear motion model: a cluster splits when its estimated second-order position error
    /// passes this, metres (`tree::rules::linear_error`). [`RoiParams::new`] sets
    /// [`TOLERANCE_BREADTHS`] breadths.
    pub tolerance: f32,
    /// Velocity-angle limit θ for merges, radians, in (0, π].
    pub theta: f32,
    /// Speed-ratio limit λ for merges, >= 1.
    pub lambda: f32,
    /// Emitter rule (§5.1): a cluster keeps the velocity of its first particle instead of
    /// averaging in the velocities of particles that join it.
    pub first_particle_velocity: bool,
}

/// The default cell edge in breadths. Measured on the large fountain (`slod run fountain
/// --scale large --cell-breadths B`): see docs/results.md, "Where a fountain step's time goes".
pub const CELL_BREADTHS: f32 = 8.0;

/// The default linear-model tolerance in breadths. Measured on the large fountain at k = 32
/// (`slod compare fountain --scale large --sizes 32 --seconds 15`, lock-step): at 0.05, 0.2
/// and 1.0 breadths the density error is 0.0017 each time, but at 0.05 the split rule halves
/// ~2,600 clusters every 10 steps (9 µs each, and the halves churn back through merges), and
/// the linear step's mean is 2.6× that at 0.2, where it no longer fires there. 0.2 keeps the
/// rule for the scenes whose spread does break the linear model.
pub const TOLERANCE_BREADTHS: f32 = 0.2;

impl RoiParams {
    /// Checked parameters.
    ///
    /// ```
    /// use slod::roi::RoiParams;
    /// let p = RoiParams::new(16, 0.5, 0.3, 1.2).unwrap();
    /// assert_eq!(p.max_cluster, 16);
    /// assert!(RoiParams::new(0, 0.5, 0.3, 1.2).is_err());
    /// ```
    pub fn new(max_cluster: u32, max_breadth: f32, theta: f32, lambda: f32) -> Result<Self> {
        let p = Self {
            max_cluster,
            max_breadth,
            cell_size: CELL_BREADTHS * max_breadth,
            tolerance: TOLERANCE_BREADTHS * max_breadth,
            theta,
            lambda,
            first_particle_velocity: false,
        };
        p.validate()?;
        Ok(p)
    }

    /// Names the first parameter out of its domain.
    pub fn validate(&self) -> Result<()> {
        if self.max_cluster == 0 {
            return Err(SlodError::ZeroMaxCluster(self.max_cluster));
        }
        if !(self.max_breadth.is_finite() && self.max_breadth > 0.0) {
            return Err(SlodError::BadBreadth(self.max_breadth));
        }
        if !(self.cell_size.is_finite() && self.cell_size > 0.0) {
            return Err(SlodError::BadParameter {
                name: "cell_size",
                value: f64::from(self.cell_size),
                why: "must be finite and > 0",
            });
        }
        if !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return Err(SlodError::BadParameter {
                name: "tolerance",
                value: f64::from(self.tolerance),
                why: "must be finite and > 0",
            });
        }
        if !(self.theta > 0.0 && self.theta <= std::f32::consts::PI) {
            return Err(SlodError::ThetaOutOfRange(self.theta));
        }
        if !(self.lambda.is_finite() && self.lambda >= 1.0) {
            return Err(SlodError::LambdaBelowOne(self.lambda));
        }
        Ok(())
    }
}

/// Which space an ROI takes particles from.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum Region {
    /// A bounded box: particles outside go to the next ROI in precedence order.
    Box(Aabb),
    /// All space (the background). The grid is laid over `grid` and its border cells extend
    /// to infinity, so nothing falls outside.
    Everywhere {
        /// Where the uniform grid is laid.
        grid: Aabb,
    },
    /// A cone of view (§4: the view ROIs, [`crate::view`]): the points `p` with
    /// `near ≤ (p − apex)·axis ≤ far` and `(p − apex)·axis ≥ |p − apex|·cos_half`. The grid is
    /// laid over `grid`, a box holding the part of the cone that matters.
    Cone {
        /// The eye.
        apex: Vec3,
        /// Unit view direction.
        axis: Vec3,
        /// Cosine of the half-angle.
        cos_half: f32,
        /// Nearest and farthest distance along the axis.
        near: f32,
        /// Farthest distance along the axis.
        far: f32,
        /// Where the uniform grid is laid.
        grid: Aabb,
    },
}

impl Region {
    /// The box the grid is laid over.
    pub fn grid_box(&self) -> Aabb {
        match *self {
            Region::Box(b) | Region::Everywhere { grid: b } | Region::Cone { grid: b, .. } => b,
        }
    }

    /// The same region moved by `shift`.
    pub fn translated(&self, shift: Vec3) -> Region {
        let mv = |b: Aabb| Aabb::new(b.min + shift, b.max + shift);
        match *self {
            Region::Box(b) => Region::Box(mv(b)),
            Region::Everywhere { grid } => Region::Everywhere { grid: mv(grid) },
            Region::Cone {
                apex,
                axis,
                cos_half,
                near,
                far,
                grid,
            } => Region::Cone {
                apex: apex + shift,
                axis,
                cos_half,
                near,
                far,
                grid: mv(grid),
            },
        }
    }

    /// Checks the region, naming ROI `name` in the error: its grid box is finite and not
    /// empty; a cone has a finite apex, a unit axis, a cosine in [−1, 1] and
    /// `0 ≤ near < far`.
    pub fn validate(&self, name: &str) -> Result<()> {
        let b = self.grid_box();
        if !b.is_valid() {
            return Err(SlodError::EmptyRegion {
                name: name.to_owned(),
                min: b.min.to_array(),
                max: b.max.to_array(),
            });
        }
        if let Region::Cone {
            apex,
            axis,
            cos_half,
            near,
            far,
            ..
        } = *self
        {
            crate::error::finite3("cone apex", apex)?;
            crate::error::finite3("cone axis", axis)?;
            let bad = |name, value: f32, why| {
                Err(SlodError::BadParameter {
                    name,
                    value: f64::from(value),
                    why,
                })
            };
            if (axis.length() - 1.0).abs() > 1e-3 {
                return bad(
                    "cone axis length",
                    axis.length(),
                    "the axis must be a unit vector",
                );
            }
            if !(-1.0..=1.0).contains(&cos_half) {
                return bad("cone cos_half", cos_half, "a cosine lies in [-1, 1]");
            }
            if !(near >= 0.0 && near.is_finite()) {
                return bad("cone near", near, "must be finite and >= 0");
            }
            if !(far > near && far.is_finite()) {
                return bad("cone far", far, "must be finite and > near");
            }
        }
        Ok(())
    }

    /// True for all space.
    pub fn is_everywhere(&self) -> bool {
        matches!(self, Region::Everywhere { .. })
    }

    /// Spatial containment.
    #[inline]
    pub fn contains(&self, p: Vec3) -> bool {
        match self {
            Region::Box(b) => b.contains(p),
            Region::Everywhere { .. } => true,
            Region::Cone {
                apex,
                axis,
                cos_half,
                near,
                far,
                grid,
            } => {
                let d = p - *apex;
                let t = d.dot(*axis);
                grid.contains(p) && t >= *near && t <= *far && t >= d.length() * cos_half
            }
        }
    }
}

/// A physical quantity used as an extra top-level partition dimension (§3.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Quantity {
    /// Speed of the cluster's centre of mass.
    Speed,
    /// Mean particle mass of the cluster.
    Mass,
}

/// Bins of one physical quantity: bin `k` holds values in `[edges[k-1], edges[k])`, with the
/// first and last bins open-ended, so `edges.len() + 1` bins.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhysicalAxis {
    /// Which quantity.
    pub quantity: Quantity,
    /// Strictly increasing bin edges.
    pub edges: Vec<f32>,
}

impl PhysicalAxis {
    /// Checked axis.
    ///
    /// ```
    /// use slod::roi::{PhysicalAxis, Quantity};
    /// let a = PhysicalAxis::new(Quantity::Speed, vec![2.0, 6.0]).unwrap();
    /// assert_eq!(a.bin(1.0), 0);
    /// assert_eq!(a.bin(4.0), 1);
    /// assert_eq!(a.bin(9.0), 2);
    /// ```
    pub fn new(quantity: Quantity, edges: Vec<f32>) -> Result<Self> {
        let ok = edges.iter().all(|e| e.is_finite()) && edges.windows(2).all(|w| w[0] < w[1]);
        if !ok {
            return Err(SlodError::BadAxisEdges(edges));
        }
        Ok(Self { quantity, edges })
    }

    /// Number of bins.
    pub fn bins(&self) -> usize {
        self.edges.len() + 1
    }

    /// The bin of `value`.
    #[inline]
    pub fn bin(&self, value: f32) -> usize {
        self.edges.partition_point(|&e| e <= value)
    }
}

/// One region of interest: a subtree of the master node (§4.2).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Roi {
    /// A name for reports and errors.
    pub name: String,
    /// Where it takes particles from.
    pub region: Region,
    /// Its level of detail.
    pub params: RoiParams,
    /// Extra top-level partition dimensions (§3.3).
    pub axes: Vec<PhysicalAxis>,
    /// Only particles (clusters) whose mean particle mass lies in `[lo, hi)` belong here:
    /// mass-partitioned ROIs (§5.1, §6.1).
    pub mass_band: Option<(f32, f32)>,
}

impl Roi {
    /// A checked ROI with no extra dimensions and no mass band.
    ///
    /// ```
    /// use slod::roi::{Aabb, Region, Roi, RoiParams};
    /// use glam::Vec3;
    /// let params = RoiParams::new(4, 0.25, 0.3, 1.2).unwrap();
    /// let roi = Roi::new("emitter", Region::Box(Aabb::around(Vec3::ZERO, 0.5)), params).unwrap();
    /// assert!(roi.region.contains(Vec3::ZERO));
    /// let empty = Region::Box(Aabb::new(Vec3::ONE, Vec3::ONE));
    /// assert!(Roi::new("bad", empty, params).is_err());
    /// ```
    pub fn new(name: &str, region: Region, params: RoiParams) -> Result<Self> {
        let roi = Self {
            name: name.to_string(),
            region,
            params,
            axes: Vec::new(),
            mass_band: None,
        };
        roi.validate()?;
        Ok(roi)
    }

    /// Adds a physical partition dimension.
    pub fn with_axis(mut self, axis: PhysicalAxis) -> Self {
        self.axes.push(axis);
        self
    }

    /// Restricts the ROI to a band of mean particle mass.
    pub fn with_mass_band(mut self, lo: f32, hi: f32) -> Result<Self> {
        if lo.is_nan() || hi.is_nan() || hi <= lo {
            return Err(SlodError::BadParameter {
                name: "mass_band",
                value: f64::from(hi - lo),
                why: "the band's upper bound must exceed its lower bound",
            });
        }
        self.mass_band = Some((lo, hi));
        Ok(self)
    }

    /// Checks region and parameters.
    pub fn validate(&self) -> Result<()> {
        self.params.validate()?;
        self.region.validate(&self.name)?;
        crate::tree::grid::UniformGrid::size(self).map(|_| ())
    }

    /// Does this ROI take a particle or cluster at `p` with mean particle mass `mass`?
    #[inline]
    pub fn accepts(&self, p: Vec3, mass: f32) -> bool {
        self.region.contains(p)
            && self
                .mass_band
                .is_none_or(|(lo, hi)| mass >= lo && mass < hi)
    }
}
