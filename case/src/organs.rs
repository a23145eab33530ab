//! The three organs of a case's diagnostic label map as the simulation needs them: the
//! vagina-uterus and the bladder as hollow tetrahedral meshes, the abdomino-pelvic cavity as
//! a rigid surface.

use crate::decimate::{decimate, improve};
use crate::grid::LabelMap;
use crate::hollow::{VaginaUterus, shell, signed_distance};
use crate::isosurface::{Field, IsoError};
use crate::meshing::{
    Bounded, Decimated, MeshOptions, Meshed, MeshingError, bound, decimate_parts, fill, mesh_decimated,
};
use crate::surface::TriSurface;

#[derive(Clone, Debug)]
pub struct OrganOptions {
    /// The fine grid the walls are cut on (mm): half the thinnest wall. (At 0.4 mm the
    /// phantom's vaginal lumen still crosses its wall at the introitus after separation.)
    pub spacing: f64,
    pub smoothing: usize,
    pub bladder_wall: f64,
    /// The gap cut between organs whose contours touch (mm): the bladder gives way to the
    /// vagina-uterus by this much, so their meshes start apart.
    pub organ_gap: f64,
    /// Outer-wall vertices after decimation (the study's meshes: ~1,350 and ~500 in all,
    /// lumens included; ~500 for the cavity).
    pub vagina_uterus_vertices: usize,
    pub bladder_vertices: usize,
    pub cavity_vertices: usize,
    pub mesh: MeshOptions,
}

impl Default for OrganOptions {
    fn default() -> Self {
        OrganOptions {
            spacing: 0.5,
            smoothing: 10,
            bladder_wall: 2.0,
            organ_gap: 1.0,
            vagina_uterus_vertices: 800,
            bladder_vertices: 250,
            cavity_vertices: 500,
            mesh: MeshOptions::default(),
        }
    }
}

fn distance(map: &LabelMap, label: u16, o: &OrganOptions) -> Result<Field, IsoError> {
    // A margin of a few samples, so the outer wall never touches the field's edge.
    Ok(signed_distance(&Field::occupancy(map, &[label], o.spacing, 3.0 * o.spacing)?))
}

/// The vagina-uterus: its tissue between the contour and the lumen `vu` describes.
pub fn vagina_uterus(map: &LabelMap, label: u16, vu: &VaginaUterus, o: &OrganOptions) -> Result<Meshed, MeshingError> {
    fill(vagina_uterus_boundary(map, label, vu, o)?, VAGINA_UTERUS, &vagina_uterus_mesh(o))
}

/// The organ's name in errors.
pub const VAGINA_UTERUS: &str = "vagina-uterus";

/// The vagina-uterus's meshing options.
pub fn vagina_uterus_mesh(o: &OrganOptions) -> MeshOptions {
    MeshOptions { vertices: o.vagina_uterus_vertices, ..o.mesh.clone() }
}

/// The vagina-uterus's final boundary, before Gmsh fills it (the bladder is kept clear of
/// its outer wall meanwhile).
pub fn vagina_uterus_boundary(
    map: &LabelMap,
    label: u16,
    vu: &VaginaUterus,
    o: &OrganOptions,
) -> Result<Bounded, MeshingError> {
    let what = VAGINA_UTERUS;
    let (tissue, clearance) = vu.tissue(&distance(map, label, o)?);
    if clearance < 1.0 {
        return Err(MeshingError::Bad {
            what: what.into(),
            problem: format!(
                "the uterine canal ({:.0} mm, the tandem's length) ends {clearance:.1} mm from the organ's surface: the centreline is too short or leaves the contour",
                vu.canal_length
            ),
        });
    }
    let parts = tissue.surfaces(o.smoothing);
    let options = vagina_uterus_mesh(o);
    bound(decimate_parts(parts, what, &options)?, &[], what, &options)
}

/// The bladder: a shell of `bladder_wall` mm inside its contour, `organ_gap` mm clear of
/// the `neighbour` label (the vagina-uterus) where their contours touch, and kept clear of
/// `neighbour_wall` (its meshed outer wall) after decimation.
pub fn bladder(
    map: &LabelMap,
    label: u16,
    neighbour: u16,
    neighbour_wall: &TriSurface,
    o: &OrganOptions,
) -> Result<Meshed, MeshingError> {
    mesh_decimated(bladder_boundary(map, label, neighbour, o)?, &[neighbour_wall], "bladder", &bladder_mesh(o))
}

/// The bladder's decimated boundary, before it is kept clear of its neighbour's wall (which
/// it does not need yet, so the two organs can be decimated at once).
pub fn bladder_boundary(
    map: &LabelMap,
    label: u16,
    neighbour: u16,
    o: &OrganOptions,
) -> Result<Decimated, MeshingError> {
    // The contour less the neighbour grown by the gap, and the wall inside that: the
    // whole wall gives way, so it stays a closed shell around its lumen.
    let own = distance(map, label, o)?;
    let other = signed_distance(&own.occupancy_like(map, &[neighbour]));
    let gap = o.organ_gap as f32;
    let mut region = own;
    for (r, d) in region.values.iter_mut().zip(&other.values) {
        *r = r.min(-d - gap);
    }
    let tissue = shell(&signed_distance(&region), o.bladder_wall);
    decimate_parts(tissue.surfaces(o.smoothing), "bladder", &bladder_mesh(o))
}

/// The bladder's meshing options.
pub fn bladder_mesh(o: &OrganOptions) -> MeshOptions {
    // The bladder's lumen is wide and smooth: the wall's density describes it.
    MeshOptions { vertices: o.bladder_vertices, lumen_max_error: f64::INFINITY, ..o.mesh.clone() }
}

/// The cavity's wall: the outer boundary of everything it holds (`labels`, organs
/// included), decimated.
pub fn cavity(map: &LabelMap, labels: &[u16], o: &OrganOptions) -> Result<TriSurface, MeshingError> {
    // A surface of ~500 vertices needs no fine sampling: 2 mm (it was 1 mm: four times the
    // samples and ~220k vertices for the decimation to remove, 3.4 s of it).
    let field = Field::occupancy(map, labels, 2.0, 4.0)?;
    let outer = field
        .surfaces(o.smoothing)
        .into_iter()
        .next()
        .filter(|s| s.volume() > 0.0)
        .ok_or_else(|| MeshingError::Bad { what: CAVITY.into(), problem: "encloses no volume".into() })?;
    let mut s = decimate(&outer, o.cavity_vertices, f64::INFINITY);
    improve(&mut s, 5);
    Ok(s)
}

/// The cavity's name in errors.
pub const CAVITY: &str = "abdomino-pelvic cavity";

/// Refuses an organ whose outer wall leaves the cavity. The cavity is one piece, the
/// largest of its labels' union, so an organ in another piece (a bladder contoured apart
/// from the rest, with no cavity label between) would be simulated with nothing to hold
/// it; one that crosses the wall would start the simulation crossed.
pub fn enclosed(cavity: &TriSurface, organ: &str, wall: &TriSurface) -> Result<(), MeshingError> {
    let bad = |problem: String| MeshingError::Bad { what: CAVITY.into(), problem };
    let out = crate::separate::outside(cavity, &wall.vertices).ok_or_else(|| bad("cannot be indexed".into()))?;
    let Some(&first) = out.first() else { return Ok(()) };
    let x = wall.vertices[first];
    Err(bad(format!(
        "{} of the {}'s {} outer-wall vertices lie outside it, the first at ({:.1}, {:.1}, {:.1}) mm: the cavity is the largest connected piece of the organs' and the cavity's labels (sampled at 2 mm), so the cavity label must surround both organs in one piece",
        out.len(),
        organ,
        wall.vertices.len(),
        x.x,
        x.y,
        x.z
    )))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::anatomy::{Anatomy, SCAN_CENTRE, diagnostic_grid};
    use nalgebra::Vector3;

    /// The phantom anatomy's organs mesh, hollow, at about the study's resolution.
    #[test]
    fn the_phantom_organs_mesh_hollow() {
        let a = Anatomy::new(65.0, 1.0, Vector3::new(30.0, 22.0, 24.0));
        let map = a.labels(&diagnostic_grid(SCAN_CENTRE));
        let o = OrganOptions::default();
        let (vagina, uterus) = a.centrelines();
        let vu = VaginaUterus { vagina, uterus, wall: 1.0, canal_radius: 1.5, canal_length: 40.0 };
        let m = vagina_uterus(&map, 1, &vu, &o).unwrap();
        eprintln!("vagina-uterus {:?}", m.quality);
        assert_eq!(m.quality.boundary_volumes.len(), 2, "an outer wall and one lumen");
        let b = bladder(&map, 2, 1, &m.boundary[0], &o).unwrap();
        eprintln!("bladder {:?}", b.quality);
        assert_eq!(b.quality.boundary_volumes.len(), 2);
        let c = cavity(&map, &[1, 2, 3], &o).unwrap();
        c.check_outward().unwrap();
        // The contours touch; the meshes must not.
        use crate::separate::crossings;
        assert!(crossings(&m.boundary[0], &b.boundary[0]).is_empty());
        assert!(crossings(&m.boundary[0], &c).is_empty() && crossings(&b.boundary[0], &c).is_empty());
    }
}
