//! A label to a simulation-ready tetrahedral mesh: its boundary surfaces extracted
//! (`isosurface`), decimated to the wanted resolution (`decimate`), filled by Gmsh
//! (`gmsh`), and the result checked (`quality`).

use crate::decimate::{decimate, improve};
use crate::gmsh::{GmshError, GmshOptions, mesh_solid};
use crate::grid::LabelMap;
use crate::isosurface::{IsoError, IsoOptions, extract};
use crate::quality::{Quality, report};
use crate::separate::{Side, separate};
use crate::surface::TriSurface;
use brachyfit_fem::mesh::TetMesh;

#[derive(Clone, Debug)]
pub struct MeshOptions {
    pub iso: IsoOptions,
    /// Vertices of the outer surface after decimation; lumens get the same density.
    pub vertices: usize,
    /// Boundary components enclosing less than this (mm^3) are stray voxels, dropped.
    pub min_component: f64,
    /// The least distance kept between a lumen and the outer wall after decimation (mm).
    pub clearance: f64,
    /// The largest root-mean-square departure of a decimated region from the extracted
    /// surface (mm): where a surface needs more vertices to stay this close, it keeps them.
    pub max_error: f64,
    /// The same bound for lumens, which the outer wall's vertex density would leave far
    /// too coarse where they are narrow: a uterine canal of 1.5 mm radius decimated to the
    /// wall's density keeps a handful of vertices around, a tube half as wide.
    pub lumen_max_error: f64,
    pub gmsh: GmshOptions,
}

impl Default for MeshOptions {
    fn default() -> Self {
        MeshOptions {
            iso: IsoOptions::default(),
            vertices: 700,
            min_component: 50.0,
            clearance: 0.3,
            max_error: f64::INFINITY,
            lumen_max_error: 0.5,
            gmsh: GmshOptions::default(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum MeshingError {
    #[error(transparent)]
    Iso(#[from] IsoError),
    #[error(transparent)]
    Gmsh(#[from] GmshError),
    #[error("{what}: {problem}")]
    Bad { what: String, problem: String },
}

pub struct Meshed {
    pub mesh: TetMesh,
    pub quality: Quality,
    /// The decimated boundary the mesh was filled from: the outer wall, then lumens.
    pub boundary: Vec<TriSurface>,
    /// Stray components dropped, and the volume they held (mm^3).
    pub dropped: (usize, f64),
}

/// Meshes the region of `labels` in `map` (with whatever cavities it holds). `what` names
/// the organ in errors.
pub fn mesh_label(map: &LabelMap, labels: &[u16], what: &str, options: &MeshOptions) -> Result<Meshed, MeshingError> {
    mesh_parts(extract(map, labels, &options.iso)?, &[], what, options)
}

/// Meshes the solid bounded by `parts` (closed surfaces from one field: the largest its
/// outer wall, the ones with negative volume its cavities), its outer wall kept
/// `options.clearance` outside each of `apart_from` (organs already meshed).
pub fn mesh_parts(
    parts: Vec<TriSurface>,
    apart_from: &[&TriSurface],
    what: &str,
    options: &MeshOptions,
) -> Result<Meshed, MeshingError> {
    mesh_decimated(decimate_parts(parts, what, options)?, apart_from, what, options)
}

/// A solid's boundary decimated (the outer wall, then lumens), not yet kept clear of its
/// neighbours nor meshed: the part of meshing that needs no other organ, so that organs
/// can be decimated side by side.
pub struct Decimated {
    boundary: Vec<TriSurface>,
    dropped: (usize, f64),
}

pub fn decimate_parts(parts: Vec<TriSurface>, what: &str, options: &MeshOptions) -> Result<Decimated, MeshingError> {
    let (kept, stray): (Vec<TriSurface>, Vec<TriSurface>) =
        parts.into_iter().partition(|p| p.volume().abs() >= options.min_component);
    let dropped = (stray.len(), stray.iter().map(|p| p.volume().abs()).sum());
    let Some(outer) = kept.first() else {
        return Err(MeshingError::Bad { what: what.into(), problem: "no part of it encloses a volume".into() });
    };
    if outer.volume() <= 0.0 {
        return Err(MeshingError::Bad { what: what.into(), problem: "its largest boundary is a cavity".into() });
    }
    // A second positive component is a separate piece of the organ: refuse rather than guess.
    if let Some(p) = kept.iter().skip(1).find(|p| p.volume() > 0.0) {
        return Err(MeshingError::Bad {
            what: what.into(),
            problem: format!(
                "it is in separate pieces ({:.0} mm^3 and {:.0} mm^3); one organ must be one connected region",
                outer.volume(),
                p.volume()
            ),
        });
    }
    let density = options.vertices as f64 / outer.area();
    let boundary: Vec<TriSurface> = kept
        .iter()
        .map(|p| {
            let (target, max_error) = if std::ptr::eq(p, outer) {
                (options.vertices, options.max_error)
            } else {
                ((density * p.area()).round() as usize, options.max_error.min(options.lumen_max_error))
            };
            let mut s = decimate(p, target.max(20), max_error);
            improve(&mut s, 5);
            s
        })
        .collect();
    Ok(Decimated { boundary, dropped })
}

/// Meshes a decimated boundary, kept `options.clearance` clear of `apart_from`.
pub fn mesh_decimated(
    decimated: Decimated,
    apart_from: &[&TriSurface],
    what: &str,
    options: &MeshOptions,
) -> Result<Meshed, MeshingError> {
    fill(bound(decimated, apart_from, what, options)?, what, options)
}

/// A solid's final boundary: decimated, kept clear of its neighbours, checked; what the
/// next organ is kept clear of, before (and while) Gmsh fills this one.
pub struct Bounded {
    pub boundary: Vec<TriSurface>,
    dropped: (usize, f64),
}

/// Keeps a decimated boundary `options.clearance` clear of `apart_from` and its lumens
/// inside its outer wall, and checks it.
pub fn bound(
    decimated: Decimated,
    apart_from: &[&TriSurface],
    what: &str,
    options: &MeshOptions,
) -> Result<Bounded, MeshingError> {
    let Decimated { mut boundary, dropped } = decimated;
    let (outer, lumens) = boundary
        .split_first_mut()
        .ok_or_else(|| MeshingError::Bad { what: what.into(), problem: "no part of it encloses a volume".into() })?;
    for (k, other) in apart_from.iter().enumerate() {
        separate(other, outer, Side::Outside, options.clearance).map_err(|p| MeshingError::Bad {
            what: what.into(),
            problem: format!("kept clear of organ {}: {p}", k + 1),
        })?;
    }
    for (k, lumen) in lumens.iter_mut().enumerate() {
        separate(outer, lumen, Side::Inside, options.clearance).map_err(|p| MeshingError::Bad {
            what: what.into(),
            problem: format!("lumen {} after decimation: {p}", k + 1),
        })?;
    }
    for (k, b) in boundary.iter().enumerate() {
        b.check().map_err(|e| MeshingError::Bad {
            what: what.into(),
            problem: format!("boundary {k} after decimation: {e}"),
        })?;
        // Gmsh would refuse it with a message about its own facets.
        if let Some((t, u)) = crate::separate::self_crossings(b).first() {
            return Err(MeshingError::Bad {
                what: what.into(),
                problem: format!("boundary {k} passes through itself after decimation (triangles {t} and {u})"),
            });
        }
    }
    Ok(Bounded { boundary, dropped })
}

/// Fills a final boundary with tetrahedra (Gmsh) and checks them.
pub fn fill(bounded: Bounded, what: &str, options: &MeshOptions) -> Result<Meshed, MeshingError> {
    let Bounded { boundary, dropped } = bounded;
    let refs: Vec<&TriSurface> = boundary.iter().collect();
    let mesh = mesh_solid(&refs, what, &options.gmsh)?;
    let quality = report(&mesh);
    if let Some(p) = &quality.problem {
        return Err(MeshingError::Bad {
            what: what.into(),
            problem: format!("the tetrahedral mesh is not valid: {p}"),
        });
    }
    Ok(Meshed { mesh, quality, boundary, dropped })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;
    use crate::isosurface::tests::labels_of;
    use crate::voxelize::tests::{sphere, torus};
    use nalgebra::Vector3;

    /// Label maps of a sphere, a torus and a hollow shell on the study's diagnostic voxels
    /// (0.625 x 0.625 x 4 mm) become valid meshes with watertight manifold boundaries, no
    /// dihedral angle below 10 degrees and the labelled volume within 2%.
    #[test]
    fn labels_become_valid_meshes_of_their_volume() {
        let grid = Grid::axis_aligned([96, 96, 20], [0.625, 0.625, 4.0], Vector3::new(-30.0, -30.0, -38.0));
        let shapes = [
            ("sphere", vec![sphere(Vector3::new(0.3, -0.2, 0.4), 22.0, 24)]),
            ("torus", vec![torus(Vector3::new(0.0, 0.0, 0.5), 18.0, 8.0, 64, 24)]),
            ("hollow shell", vec![sphere(Vector3::zeros(), 25.0, 24), sphere(Vector3::zeros(), 17.0, 24)]),
        ];
        for (name, shape) in shapes {
            let map = labels_of(&grid, &shape);
            let m = mesh_label(&map, &[1], name, &MeshOptions { vertices: 600, ..MeshOptions::default() })
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            let q = &m.quality;
            assert_eq!(q.boundary_volumes.len(), shape.len(), "{name}: boundary components");
            let error = q.volume / map.volume(1) - 1.0;
            eprintln!(
                "{name}: {} nodes, {} tets, dihedral {:.1}-{:.1} degrees, volume {:+.2}% of labelled",
                q.nodes,
                q.tets,
                q.min_dihedral,
                q.max_dihedral,
                100.0 * error
            );
            assert!(q.min_dihedral >= 10.0, "{name}: minimum dihedral angle {}", q.min_dihedral);
            if name == "sphere" {
                // The same sphere on an oblique scan (rotated 20 degrees about two axes).
                let r = nalgebra::Rotation3::from_euler_angles(0.35, 0.0, 0.35).into_inner();
                let mut oblique = grid.clone();
                let linear = r * grid.linear();
                oblique.affine.fixed_view_mut::<3, 3>(0, 0).copy_from(&linear);
                oblique.affine.fixed_view_mut::<3, 1>(0, 3).copy_from(&(-linear * Vector3::new(47.5, 47.5, 9.5)));
                let tilted = labels_of(&oblique, &shape);
                let t =
                    mesh_label(&tilted, &[1], name, &MeshOptions { vertices: 600, ..MeshOptions::default() }).unwrap();
                let error = t.quality.volume / tilted.volume(1) - 1.0;
                eprintln!(
                    "oblique sphere: dihedral {:.1}-{:.1}, volume {:+.2}%",
                    t.quality.min_dihedral,
                    t.quality.max_dihedral,
                    100.0 * error
                );
                assert!(t.quality.min_dihedral >= 10.0 && error.abs() < 0.02, "oblique: {:?}", t.quality);
                // Single-threaded Gmsh: the same labels give the same mesh.
                let again =
                    mesh_label(&map, &[1], name, &MeshOptions { vertices: 600, ..MeshOptions::default() }).unwrap();
                assert!(again.mesh.nodes == m.mesh.nodes && again.mesh.tets == m.mesh.tets, "{name}: meshes differ");
            }
            assert!(error.abs() < 0.02, "{name}: volume {} vs labelled {}", q.volume, map.volume(1));
        }
    }
}
