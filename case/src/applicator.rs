//! Synthetic tandem-and-ovoids applicators for the built-in phantoms: the geometry that the
//! study's Venezia and Utrecht applicators share (a tandem of 1.5 mm radius bent from its
//! stem, two ovoids beside its base), as one rigid triangle surface with the axes the case
//! file records.
//!
//! The surface is a union of closed capsules that overlap; contact needs only the outside,
//! and organs never reach the hidden parts.

use crate::surface::TriSurface;
use nalgebra::{Rotation3, Unit, Vector3};

type V = Vector3<f64>;

/// How far below the tandem's base the ovoids' tops sit (mm).
const OVOID_DROP: f64 = 2.0;

#[derive(Clone, Copy, Debug)]
pub struct Design {
    /// Across an ovoid (mm): 26 and 22 for the study's Venezia placements, 20 for Utrecht.
    pub ovoid_diameter: f64,
    /// An ovoid cap (the study's patient 2) thickens the ovoid's top by this much (mm).
    pub cap: f64,
    pub tandem_length: f64,
    /// Between the tandem and its stem (degrees).
    pub tandem_angle: f64,
    pub tandem_radius: f64,
    pub stem_radius: f64,
    /// From the tandem's base down to where the stem leaves the vagina's lumen (mm).
    pub stem_length: f64,
}

impl Design {
    pub fn new(ovoid_diameter: f64, cap: f64) -> Design {
        Design {
            ovoid_diameter,
            cap,
            tandem_length: 60.0,
            tandem_angle: 30.0,
            tandem_radius: 1.5,
            stem_radius: 2.5,
            stem_length: 20.0,
        }
    }
}

/// Where an applicator is: its tandem's base, the stem's axis pointing from the stem up to
/// the base, and the direction (orthogonal to it) the tandem bends towards.
#[derive(Clone, Copy, Debug)]
pub struct Pose {
    pub base: V,
    pub up: V,
    pub bend: V,
}

/// An applicator's surface and the axes a case records of it.
#[derive(Clone, Debug)]
pub struct Placed {
    pub surface: TriSurface,
    pub tandem_tip: V,
    pub tandem_base: V,
    pub stem: V,
    /// Each ovoid's axis, top to bottom.
    pub ovoids: Vec<[V; 2]>,
}

impl Design {
    pub fn place(&self, pose: &Pose) -> Placed {
        let up = pose.up.normalize();
        let bend = (pose.bend - up * up.dot(&pose.bend)).normalize();
        let lateral = up.cross(&bend);
        let angle = self.tandem_angle.to_radians();
        let along = up * angle.cos() + bend * angle.sin();
        let base = pose.base;
        let tip = base + along * self.tandem_length;
        let stem = base - up * self.stem_length;
        let mut surface = TriSurface::default();
        // The tandem's rounded end is its tip.
        let r = self.tandem_radius;
        surface.append(capsule(base, tip - along * r, r, 16, 4, 2.0));
        surface.append(capsule(stem, base, self.stem_radius, 16, 3, 2.5));
        let radius = self.ovoid_diameter / 2.0;
        let mut ovoids = Vec::new();
        for side in [-1.0, 1.0] {
            // Beside the stem, touching it, their tops just below the tandem's base: inside
            // the vaginal vault, clear of the cervix.
            let half = 0.05 * self.ovoid_diameter + 0.5 * self.cap;
            let centre =
                base + lateral * (side * (radius + self.stem_radius + 0.5)) - up * (radius + half + OVOID_DROP);
            let (top, bottom) = (centre + up * half, centre - up * half);
            surface.append(capsule(bottom, top, radius, 24, 6, 2.5));
            ovoids.push([top, bottom]);
        }
        Placed { surface, tandem_tip: tip, tandem_base: base, stem, ovoids }
    }
}

/// A capsule around the segment `a`-`b`, outward-oriented: `around` segments per ring,
/// `cap` rings per end, and rings along the cylinder at most `step` mm apart.
pub fn capsule(a: V, b: V, radius: f64, around: usize, cap: usize, step: f64) -> TriSurface {
    let length = (b - a).norm();
    let along = ((length / step).ceil() as usize).max(1);
    let (vertices, triangles) = brachyfit_fem::generate::rod_surface(radius, 0.0, length, around, cap, along);
    let axis = Unit::new_normalize(b - a);
    let rotation = Rotation3::rotation_between(&V::z(), &axis).unwrap_or_else(|| {
        // Opposite to z: any half turn about a perpendicular axis.
        Rotation3::from_axis_angle(&V::x_axis(), std::f64::consts::PI)
    });
    TriSurface { vertices: vertices.iter().map(|v| a + rotation * v).collect(), triangles }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_applicator_is_closed_and_its_axes_are_where_the_design_says() {
        let pose = Pose { base: V::new(1.0, 2.0, 3.0), up: V::z(), bend: -V::y() };
        let p = Design::new(26.0, 0.0).place(&pose);
        for part in p.surface.components() {
            part.check_outward().unwrap();
        }
        assert!(((p.tandem_tip - p.tandem_base).norm() - 60.0).abs() < 1e-12);
        let angle = (p.tandem_tip - p.tandem_base).normalize().dot(&V::z()).acos().to_degrees();
        assert!((angle - 30.0).abs() < 1e-9, "{angle}");
        // The tip is the surface's extreme point along the tandem.
        let along = (p.tandem_tip - p.tandem_base).normalize();
        let reach = p.surface.vertices.iter().map(|v| (v - p.tandem_base).dot(&along)).fold(f64::MIN, f64::max);
        assert!((reach - 60.0).abs() < 1e-9, "{reach}");
        // Two ovoids of 26 mm: 52 mm and the stem between them across.
        let width = p.surface.vertices.iter().map(|v| v.x).fold(f64::MIN, f64::max)
            - p.surface.vertices.iter().map(|v| v.x).fold(f64::MAX, f64::min);
        assert!((width - (52.0 + 5.0 + 1.0)).abs() < 0.5, "{width}");
        eprintln!("{} vertices {} triangles", p.surface.vertices.len(), p.surface.triangles.len());
    }
}
