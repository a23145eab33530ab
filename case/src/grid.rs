//! A scan's voxel grid and the label maps on it.
//!
//! Everything downstream (meshes, the applicator, the transform, Dice) lives in one world
//! frame: the case's stated convention, LPS (DICOM, ITK, 3D Slicer's files) or RAS (NIfTI's
//! own world). A NIfTI affine always maps to RAS, so reading a label map into an LPS case
//! flips its first two world axes once, here, and nothing else needs to know.

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// The world axes' directions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum Convention {
    /// x to the patient's left, y posterior, z superior (DICOM, ITK, Slicer's files).
    Lps,
    /// x to the patient's right, y anterior, z superior (NIfTI's world, nibabel).
    Ras,
}

impl Convention {
    /// The map from NIfTI's RAS world into this convention's.
    pub fn from_ras(self) -> Matrix4<f64> {
        match self {
            Convention::Ras => Matrix4::identity(),
            Convention::Lps => Matrix4::from_diagonal(&Vector4::new(-1.0, -1.0, 1.0, 1.0)),
        }
    }
}

/// `dims` voxels, voxel index `(i, j, k)` (its centre) to world millimetres by `affine`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    pub dims: [usize; 3],
    pub affine: Matrix4<f64>,
}

/// The most voxels a grid may have: 268 million, past a pelvis (300 x 300 x 200 mm) at
/// 0.5 mm (144 million) and 5 times a planning MRI. A label map is read as doubles, 2 GiB at
/// the limit; without one, a header or a scene bundle of a few bytes could ask for tens.
pub const MAX_VOXELS: usize = 1 << 28;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GridError {
    #[error("grid has a zero dimension: {0:?}")]
    Empty([usize; 3]),
    #[error("grid of {0:?} voxels is too large (over 2^28, {MAX_VOXELS})")]
    TooLarge([usize; 3]),
    #[error("grid affine (the voxel-to-world map, its origin too) holds a number that is not finite")]
    NotFinite,
    #[error("grid affine is not invertible")]
    Singular,
    #[error("grid origin {0:?} is over 10 m from the world's")]
    Origin([f64; 3]),
    #[error("grid voxels of {0:?} mm: each edge must be from 0.01 to 100 mm")]
    VoxelSize([f64; 3]),
    #[error("grid affine's last row is not (0, 0, 0, 1)")]
    NotAffine,
}

impl Grid {
    /// An axis-aligned grid with voxel `spacing` whose first voxel's centre is at `origin`.
    pub fn axis_aligned(dims: [usize; 3], spacing: [f64; 3], origin: Vector3<f64>) -> Grid {
        let mut affine = Matrix4::from_diagonal(&Vector4::new(spacing[0], spacing[1], spacing[2], 1.0));
        affine.fixed_view_mut::<3, 1>(0, 3).copy_from(&origin);
        Grid { dims, affine }
    }

    pub fn validate(&self) -> Result<(), GridError> {
        if self.dims.contains(&0) {
            return Err(GridError::Empty(self.dims));
        }
        if self.dims.iter().try_fold(1usize, |n, &d| n.checked_mul(d)).is_none_or(|n| n > MAX_VOXELS) {
            return Err(GridError::TooLarge(self.dims));
        }
        if !self.affine.iter().all(|v| v.is_finite()) {
            return Err(GridError::NotFinite);
        }
        if self.affine.row(3) != nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0) {
            return Err(GridError::NotAffine);
        }
        let linear = self.linear();
        if linear.determinant().abs() < 1e-12 {
            return Err(GridError::Singular);
        }
        // A scan's voxels are tenths of a millimetre to centimetres. Outside these bounds a
        // header is wrong, and sizes computed from it (the isosurface's samples, the
        // meshing's box) overflow or are not finite.
        let origin: [f64; 3] = std::array::from_fn(|r| self.affine[(r, 3)]);
        if !origin.iter().all(|v| v.abs() <= 1e4) {
            return Err(GridError::Origin(origin));
        }
        let edges = self.spacing();
        if !edges.iter().all(|e| (0.01..=100.0).contains(e)) {
            return Err(GridError::VoxelSize(edges));
        }
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.dims.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The flat index of voxel `(i, j, k)`: `i` fastest, as NIfTI stores it.
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// The voxel indices `(i, j, k)` of the `n`th voxel in NIfTI order: `index`'s inverse.
    pub fn voxel(&self, n: usize) -> [usize; 3] {
        let [nx, ny, _] = self.dims;
        [n % nx, (n / nx) % ny, n / (nx * ny)]
    }

    /// The world position of the `n`th voxel's centre.
    pub fn centre(&self, n: usize) -> Vector3<f64> {
        self.world(Vector3::from(self.voxel(n).map(|i| i as f64)))
    }

    /// The voxel index box `[lo, hi)` of the voxels `inside` takes, or `None` if none.
    pub fn bounds_of(&self, inside: impl Fn(usize) -> bool) -> Option<([usize; 3], [usize; 3])> {
        let (mut lo, mut hi) = ([usize::MAX; 3], [0; 3]);
        for n in (0..self.len()).filter(|&n| inside(n)) {
            let ijk = self.voxel(n);
            for a in 0..3 {
                lo[a] = lo[a].min(ijk[a]);
                hi[a] = hi[a].max(ijk[a] + 1);
            }
        }
        (lo[0] != usize::MAX).then_some((lo, hi))
    }

    /// The 3x3 part: columns are the voxel axes' steps in world millimetres.
    pub fn linear(&self) -> Matrix3<f64> {
        self.affine.fixed_view::<3, 3>(0, 0).into_owned()
    }

    /// Voxel sizes in millimetres (the columns' lengths).
    pub fn spacing(&self) -> [f64; 3] {
        let l = self.linear();
        [l.column(0).norm(), l.column(1).norm(), l.column(2).norm()]
    }

    pub fn world(&self, index: Vector3<f64>) -> Vector3<f64> {
        (self.affine * index.push(1.0)).xyz()
    }

    /// The map from world millimetres to continuous voxel indices.
    pub fn world_to_index(&self) -> Matrix4<f64> {
        self.affine.try_inverse().unwrap_or_else(Matrix4::zeros)
    }

    /// This grid with its world frame mapped by `transform` (a 4x4 affine).
    pub fn transformed(&self, transform: &Matrix4<f64>) -> Grid {
        Grid { dims: self.dims, affine: transform * self.affine }
    }
}

/// Integer labels on a grid (0 background).
#[derive(Clone, Debug, PartialEq)]
pub struct LabelMap {
    pub grid: Grid,
    pub labels: Vec<u16>,
}

impl LabelMap {
    pub fn new(grid: Grid) -> LabelMap {
        let labels = vec![0; grid.len()];
        LabelMap { grid, labels }
    }

    pub fn count(&self, label: u16) -> usize {
        self.labels.iter().filter(|&&l| l == label).count()
    }

    /// The labelled volume in mm^3.
    pub fn volume(&self, label: u16) -> f64 {
        self.count(label) as f64 * self.grid.linear().determinant().abs()
    }

    /// The voxel index box `[lo, hi)` holding `label`, or `None` if it is absent.
    pub fn bounds(&self, label: u16) -> Option<([usize; 3], [usize; 3])> {
        self.grid.bounds_of(|n| self.labels[n] == label)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_and_world_agree_with_the_affine() {
        let g = Grid::axis_aligned([4, 3, 2], [0.5, 0.25, 4.0], Vector3::new(-10.0, 5.0, 1.0));
        g.validate().unwrap();
        assert_eq!(g.index(1, 2, 1), 1 + 4 * (2 + 3));
        assert_eq!(g.world(Vector3::new(2.0, 1.0, 1.0)), Vector3::new(-9.0, 5.25, 5.0));
        let back = g.world_to_index() * Vector4::new(-9.0, 5.25, 5.0, 1.0);
        assert!((back.xyz() - Vector3::new(2.0, 1.0, 1.0)).norm() < 1e-12);
        assert_eq!(g.spacing(), [0.5, 0.25, 4.0]);
    }

    #[test]
    fn bad_grids_are_named() {
        let mut g = Grid::axis_aligned([4, 0, 2], [1.0; 3], Vector3::zeros());
        assert_eq!(g.validate(), Err(GridError::Empty([4, 0, 2])));
        g.dims = [4, 4, 4];
        g.affine[(1, 1)] = 0.0;
        assert_eq!(g.validate(), Err(GridError::Singular));
        g.affine[(1, 1)] = 1.0;
        g.validate().unwrap();
        g.affine[(2, 3)] = f64::NAN;
        assert_eq!(g.validate(), Err(GridError::NotFinite), "a NaN origin");
        g.affine[(2, 3)] = -2e4;
        assert!(matches!(g.validate(), Err(GridError::Origin(_))), "20 m away");
        g.affine[(2, 3)] = 0.0;
        g.affine[(0, 0)] = 1e20;
        assert_eq!(g.validate(), Err(GridError::VoxelSize([1e20, 1.0, 1.0])));
        g.affine[(0, 0)] = 0.001;
        assert_eq!(g.validate(), Err(GridError::VoxelSize([0.001, 1.0, 1.0])));
    }

    #[test]
    fn lps_flips_left_right_and_anterior_posterior() {
        let ras = Vector4::new(10.0, 20.0, 30.0, 1.0);
        assert_eq!(Convention::Lps.from_ras() * ras, Vector4::new(-10.0, -20.0, 30.0, 1.0));
        assert_eq!(Convention::Ras.from_ras() * ras, ras);
    }
}
