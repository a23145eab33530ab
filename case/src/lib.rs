//! Patient cases: the label maps of a diagnostic and a planning scan, the applicator, the
//! transform between the scans; turned once into a simulation scene, and the metrics that
//! score a simulated placement against the planning contours.
//!
//! Knows images, grids and surfaces; uses the FEM engine's meshes; knows nothing of the
//! optimiser, gRPC or the database.

/// The evaluator's identity: the package version and the digest of the sources, lock file
/// and compiler it was built from (`build.rs`). Workers and coordinators of other builds may
/// round differently, so they do not work together.
pub const EVALUATOR: &str = concat!(env!("CARGO_PKG_VERSION"), "+", env!("BRACHYFIT_EVALUATOR_BUILD"));

pub mod anatomy;
pub mod applicator;
pub mod bundle;
pub mod decimate;
pub mod definition;
pub mod dice;
pub mod distance;
pub mod dvf;
pub mod evaluation;
pub mod file;
pub mod gmsh;
pub mod grid;
pub mod hollow;
pub mod insertion;
pub mod isosurface;
pub mod meshing;
pub mod nifti;
pub mod organs;
pub mod padding;
pub mod phantom;
pub mod prepare;
pub mod quality;
pub mod separate;
pub mod simulate;
pub mod surface;
pub mod surface_file;
pub mod transform;
pub mod voxelize;
pub mod vtu;
