//! What a simulation is about: deformable bodies, rigid obstacles and the contact settings.
//!
//! A scene holds only what the physics needs; where it came from (label maps, a case file)
//! is another crate's business. Units: mm, N, N/mm^2, s, tonne/mm^3.

use crate::material::{Formulation, Material, MaterialError};
use crate::mesh::{MeshError, TetMesh};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Body {
    pub name: String,
    /// The rest shape.
    pub mesh: TetMesh,
    pub material: Material,
    pub formulation: Formulation,
    /// Per node, bit `c` set when component `c` is held at its start value.
    pub fixed: Vec<u8>,
    /// Where the simulation starts, if not at rest (a pre-deformed organ, an imposed
    /// displacement on the fixed nodes).
    pub start: Option<Vec<Vector3<f64>>>,
    /// Total external force (N), spread over the nodes in proportion to their volume.
    pub force: Vector3<f64>,
    /// Forces (N) on single nodes, such as a traction or a pressure lumped to its nodes.
    pub point_loads: Vec<(u32, Vector3<f64>)>,
    /// Target volume of the lumen (mm^3), for a hollow body filled to a volume.
    pub lumen_volume: Option<f64>,
}

/// The study's fixed bases (mm above each organ's lowest node, fixed in z): the
/// vagina-uterus's and the bladder's.
pub const STUDY_BASES: [f64; 2] = [20.0, 10.0];
/// The part of each base also fixed laterally in every scene brachyfit builds (`Body::fix_base`).
pub const ANCHORS: [f64; 2] = [3.0, 3.0];

impl Body {
    pub fn new(name: &str, mesh: TetMesh, material: Material) -> Body {
        let n = mesh.nodes.len();
        Body {
            name: name.to_string(),
            mesh,
            material,
            formulation: Formulation::NodalPressure,
            fixed: vec![0; n],
            start: None,
            force: Vector3::zeros(),
            point_loads: Vec::new(),
            lumen_volume: None,
        }
    }

    /// Holds the organ's base as every scene does: the nodes within `height` of the lowest
    /// (in z, superior-inferior) fixed in z, as the study fixes them, and those within
    /// `anchored` of it in every direction. Fixed in z only, an organ can slide and turn in
    /// the axial plane held by nothing but frictionless contact, so that contact alone
    /// decides where it comes to rest; a few millimetres of anchor, the introitus or the
    /// bladder's neck in the pelvic floor, hold it as the tissue around it does.
    pub fn fix_base(&mut self, height: f64, anchored: f64) {
        let low = self.mesh.nodes.iter().map(|x| x.z).fold(f64::INFINITY, f64::min);
        self.fixed = self
            .mesh
            .nodes
            .iter()
            .map(|x| {
                if x.z < low + anchored {
                    0b111
                } else if x.z < low + height {
                    0b100
                } else {
                    0
                }
            })
            .collect();
    }

    pub fn start_positions(&self) -> &[Vector3<f64>] {
        self.start.as_deref().unwrap_or(&self.mesh.nodes)
    }
}

/// A rigid, fixed triangle surface (applicator, abdomino-pelvic cavity).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RigidSurface {
    pub name: String,
    pub vertices: Vec<Vector3<f64>>,
    pub triangles: Vec<[u32; 3]>,
}

/// A rigid ball that deformable surfaces stay outside of (the vaginal padding).
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct Sphere {
    pub center: Vector3<f64>,
    pub radius: f64,
}

/// A rigid half-space `normal . (x - point) >= 0` that deformable surfaces stay inside of.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct Plane {
    pub point: Vector3<f64>,
    pub normal: Vector3<f64>,
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct ContactSettings {
    /// Distance (mm) below which surfaces repel; at rest they sit closer than this.
    pub distance: f64,
    /// Barrier stiffness (N/mm); by default the stiffest body's modulus times its mean
    /// boundary-triangle area, over the contact distance.
    pub stiffness: Option<f64>,
    /// Contact of a surface with itself (a collapsing lumen).
    pub self_contact: bool,
}

impl Default for ContactSettings {
    fn default() -> Self {
        ContactSettings { distance: 0.5, stiffness: None, self_contact: true }
    }
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Scene {
    pub bodies: Vec<Body>,
    pub rigid: Vec<RigidSurface>,
    pub spheres: Vec<Sphere>,
    pub planes: Vec<Plane>,
    pub contact: ContactSettings,
}

#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("scene has no deformable body")]
    NoBodies,
    #[error("body '{body}': {source}")]
    Mesh { body: String, source: MeshError },
    #[error("body '{body}': {source}")]
    Material { body: String, source: MaterialError },
    #[error("body '{body}': {what} has {got} entries for {nodes} nodes")]
    Length { body: String, what: &'static str, got: usize, nodes: usize },
    #[error("body '{body}': {what} is not finite")]
    NonFinite { body: String, what: &'static str },
    #[error("body '{body}': a lumen volume is set but the mesh has no lumen (no inner boundary)")]
    NoLumen { body: String },
    #[error("body '{body}': lumen volume must be finite and non-negative, got {value}")]
    LumenVolume { body: String, value: f64 },
    #[error("rigid surface '{name}': {problem}")]
    Rigid { name: String, problem: String },
    #[error("sphere {index}: {problem}")]
    Sphere { index: usize, problem: String },
    #[error("plane {index}: {problem}")]
    Plane { index: usize, problem: String },
    #[error("contact distance must be positive and finite, got {0}")]
    ContactDistance(f64),
}

impl Scene {
    pub fn validate(&self) -> Result<(), SceneError> {
        if self.bodies.is_empty() {
            return Err(SceneError::NoBodies);
        }
        for b in &self.bodies {
            let body = b.name.clone();
            b.mesh.validate().map_err(|source| SceneError::Mesh { body: body.clone(), source })?;
            b.material.validate().map_err(|source| SceneError::Material { body: body.clone(), source })?;
            let nodes = b.mesh.nodes.len();
            if b.fixed.len() != nodes {
                return Err(SceneError::Length { body, what: "fixed", got: b.fixed.len(), nodes });
            }
            if let Some(start) = &b.start {
                if start.len() != nodes {
                    return Err(SceneError::Length { body, what: "start", got: start.len(), nodes });
                }
                if !start.iter().all(|x| x.iter().all(|c| c.is_finite())) {
                    return Err(SceneError::NonFinite { body, what: "start" });
                }
            }
            if !b.force.iter().all(|c| c.is_finite()) {
                return Err(SceneError::NonFinite { body, what: "force" });
            }
            for (n, f) in &b.point_loads {
                if *n as usize >= nodes {
                    return Err(SceneError::Length { body, what: "point load node index", got: *n as usize, nodes });
                }
                if !f.iter().all(|c| c.is_finite()) {
                    return Err(SceneError::NonFinite { body, what: "point load" });
                }
            }
            if let Some(v) = b.lumen_volume {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(SceneError::LumenVolume { body, value: v });
                }
                if !b.mesh.surfaces().iter().any(|s| s.is_lumen()) {
                    return Err(SceneError::NoLumen { body });
                }
            }
        }
        for r in &self.rigid {
            let problem = |p: String| Err(SceneError::Rigid { name: r.name.clone(), problem: p });
            if !r.vertices.iter().all(|x| x.iter().all(|c| c.is_finite())) {
                return problem("a vertex is not finite".into());
            }
            if let Some(t) = r.triangles.iter().position(|t| t.iter().any(|&i| i as usize >= r.vertices.len())) {
                return problem(format!("triangle {t} refers to a vertex beyond the {} given", r.vertices.len()));
            }
        }
        for (index, s) in self.spheres.iter().enumerate() {
            if !(s.radius.is_finite() && s.radius >= 0.0 && s.center.iter().all(|c| c.is_finite())) {
                return Err(SceneError::Sphere {
                    index,
                    problem: format!("radius {} or centre not finite and non-negative", s.radius),
                });
            }
        }
        for (index, p) in self.planes.iter().enumerate() {
            let n = p.normal.norm();
            if !(n.is_finite() && n > 0.0 && p.point.iter().all(|c| c.is_finite())) {
                return Err(SceneError::Plane { index, problem: "normal must be non-zero and finite".into() });
            }
        }
        let d = self.contact.distance;
        if !(d.is_finite() && d > 0.0) {
            return Err(SceneError::ContactDistance(d));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::Model;

    #[test]
    fn a_base_is_fixed_in_z_over_its_height_and_in_every_direction_over_its_anchor() {
        // A 10 mm column on a base at z = -5, nodes every millimetre.
        let mut mesh = crate::generate::block([2.0, 2.0, 10.0], [1, 1, 10]);
        mesh.nodes.iter_mut().for_each(|x| x.z -= 5.0);
        let mut body = Body::new("column", mesh, Material::new(Model::Corotational, 1.0, 0.45));
        body.fix_base(4.5, 2.5);
        for (x, mask) in body.mesh.nodes.iter().zip(&body.fixed) {
            let height = x.z + 5.0;
            let expected = if height < 2.5 {
                0b111
            } else if height < 4.5 {
                0b100
            } else {
                0
            };
            assert_eq!(*mask, expected, "node at {height} mm above the base");
        }
        // Without an anchor, the study's: z only.
        body.fix_base(4.5, 0.0);
        assert!(body.fixed.iter().all(|m| *m == 0 || *m == 0b100));
        assert_eq!(body.fixed.iter().filter(|m| **m != 0).count(), 4 * 5);
    }
}
