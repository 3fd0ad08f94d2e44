//! The flat-array uniform grid at the top of each ROI subtree (§4.2, Fig. 2).
//!
//! Cells are indexed `ix + nx*(iy + ny*iz)` plus, for each physical axis (§3.3), a mixed-radix
//! bin digit above the spatial index, so extra dimensions cost one multiply. The cell edge is
//! the ROI's own parameter (`RoiParams::cell_size`), not the breadth: a cluster relocates when
//! its centre crosses a cell boundary, and a cell edge equal to the breadth made 44 % of the
//! large fountain's clusters relocate every step. A cell roots a k-D tree only once a cluster
//! lands in it (`roots[cell] == NONE` otherwise), so empty space costs 4 bytes a cell.

use crate::error::{Result, SlodError};
use crate::roi::{Quantity, Roi};
use crate::store::NONE;
use glam::Vec3;

/// Most cells one ROI grid may have (spatial × physical bins).
pub const MAX_CELLS: u64 = 1 << 24;

/// A uniform grid over one ROI's region.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct UniformGrid {
    /// Lower corner of the grid.
    pub origin: Vec3,
    /// Cell edge per axis (at most the ROI's `cell_size`).
    pub cell: Vec3,
    /// Cells per spatial axis.
    pub dims: [u32; 3],
    /// Border cells extend to infinity (the background ROI).
    pub unbounded: bool,
    /// k-D root node per cell, or `NONE`.
    pub roots: Vec<u32>,
    spatial_cells: u32,
}

impl UniformGrid {
    /// Lays a grid over `roi`'s region.
    pub fn new(roi: &Roi) -> Result<Self> {
        roi.validate()?;
        let b = roi.region.grid_box();
        let extent = b.max - b.min;
        let (dims_f, spatial, cells) = Self::size(roi)?;
        let dims = [dims_f.x as u32, dims_f.y as u32, dims_f.z as u32];
        Ok(Self {
            origin: b.min,
            cell: extent / dims_f,
            dims,
            unbounded: roi.region.is_everywhere(),
            roots: vec![NONE; cells as usize],
            spatial_cells: spatial as u32,
        })
    }

    /// The cells `roi`'s grid needs: per axis (as floats), spatial, and in all (spatial ×
    /// physical bins); more than [`MAX_CELLS`] is [`SlodError::GridTooLarge`] (checked by
    /// [`Roi::validate`], so that a scene is refused before an engine is built).
    pub fn size(roi: &Roi) -> Result<(Vec3, u64, u64)> {
        let b = roi.region.grid_box();
        let dims_f = ((b.max - b.min) / roi.params.cell_size)
            .ceil()
            .max(Vec3::ONE);
        // Saturating: the cells of a huge box under a tiny cell overflow u64 (they wrapped to
        // a small count before, and the grid was indexed past its end; issue 20).
        let spatial = (dims_f.x as u64)
            .saturating_mul(dims_f.y as u64)
            .saturating_mul(dims_f.z as u64);
        let bins = roi
            .axes
            .iter()
            .fold(1u64, |n, a| n.saturating_mul(a.bins() as u64));
        let cells = spatial.saturating_mul(bins);
        if !dims_f.is_finite() || cells > MAX_CELLS {
            return Err(SlodError::GridTooLarge {
                name: roi.name.clone(),
                cells,
                limit: MAX_CELLS,
            });
        }
        Ok((dims_f, spatial, cells))
    }

    /// The physical bin (mixed radix over `roi.axes`) of a cluster with this speed and mean mass.
    #[inline]
    pub fn bin(roi: &Roi, speed: f32, mean_mass: f32) -> u32 {
        let mut bin = 0usize;
        for axis in &roi.axes {
            let v = match axis.quantity {
                Quantity::Speed => speed,
                Quantity::Mass => mean_mass,
            };
            bin = bin * axis.bins() + axis.bin(v);
        }
        bin as u32
    }

    /// The cell holding `p` in physical bin `bin`. Positions outside a bounded grid are clamped
    /// (callers check the ROI's region first).
    #[inline]
    pub fn cell_of(&self, p: Vec3, bin: u32) -> u32 {
        let ix = self.axis_index(p.x, 0);
        let iy = self.axis_index(p.y, 1);
        let iz = self.axis_index(p.z, 2);
        ix + self.dims[0] * (iy + self.dims[1] * iz) + self.spatial_cells * bin
    }

    /// Index along one axis, consistent with [`Self::cell_bounds`] to the last bit: the
    /// division guesses, one comparison with each computed edge corrects the rounding.
    #[inline]
    fn axis_index(&self, x: f32, a: usize) -> u32 {
        let last = self.dims[a] - 1;
        let guess = ((x - self.origin[a]) / self.cell[a]).max(0.0) as u32;
        let mut i = guess.min(last);
        if i > 0 && x < self.edge(i, a) {
            i -= 1;
        } else if i < last && x >= self.edge(i + 1, a) {
            i += 1;
        }
        i
    }

    #[inline]
    fn edge(&self, i: u32, a: usize) -> f32 {
        self.origin[a] + i as f32 * self.cell[a]
    }

    /// Spatial bounds of a cell; border cells of an unbounded grid reach infinity.
    pub fn cell_bounds(&self, cell: u32) -> (Vec3, Vec3) {
        let s = cell % self.spatial_cells;
        let ijk = [
            s % self.dims[0],
            (s / self.dims[0]) % self.dims[1],
            s / (self.dims[0] * self.dims[1]),
        ];
        let mut lo = Vec3::ZERO;
        let mut hi = Vec3::ZERO;
        for a in 0..3 {
            lo[a] = self.edge(ijk[a], a);
            hi[a] = self.edge(ijk[a] + 1, a);
            if self.unbounded {
                if ijk[a] == 0 {
                    lo[a] = f32::NEG_INFINITY;
                }
                if ijk[a] + 1 == self.dims[a] {
                    hi[a] = f32::INFINITY;
                }
            }
        }
        (lo, hi)
    }
}
