//! How far each padding sphere can grow in a scene's start state. A sphere narrower than
//! its distance to the vagina's wall touches nothing, so up to that diameter its padding
//! leaves Dice at the start's; a sphere that reaches tissue fixed in every direction (the
//! anchored introitus, `Body::fix_base`) cannot make room there, and its sweep stops. On the
//! built-in phantoms the sphere nearest the introitus works over a few millimetres of the
//! study's 0-40 mm, which explains most padding failures of a run's first generation;
//! `brachyfit prepare` prints both diameters per sphere.

use brachyfit_fem::distance::point_triangle_distance;
use brachyfit_fem::scene::Body;
use nalgebra::Vector3;
use serde::Serialize;

type V = Vector3<f64>;

/// Fixed in all three directions (`Body::fixed`'s bits).
const ANCHORED: u8 = 0b111;

/// One padding sphere's diameters (mm) at its centre in the start state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Reach {
    /// Where it first touches the body's lumen wall.
    pub touches: f64,
    /// Where it reaches the nearest node fixed in every direction (infinite if none is).
    pub anchored: f64,
}

/// Each centre's reach in `body` (the vagina-uterus) at its start positions.
pub fn reach(body: &Body, centres: &[V]) -> Vec<Reach> {
    let x = body.start_positions();
    let lumen: Vec<[u32; 3]> =
        body.mesh.surfaces().into_iter().filter(|s| s.is_lumen()).flat_map(|s| s.triangles).collect();
    centres
        .iter()
        .map(|c| {
            let wall = lumen
                .iter()
                .map(|t| point_triangle_distance(c, &x[t[0] as usize], &x[t[1] as usize], &x[t[2] as usize]))
                .fold(f64::INFINITY, f64::min);
            let anchored = x
                .iter()
                .zip(&body.fixed)
                .filter(|(_, f)| **f == ANCHORED)
                .map(|(p, _)| (p - c).norm())
                .fold(f64::INFINITY, f64::min);
            Reach { touches: 2.0 * wall, anchored: 2.0 * anchored }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use brachyfit_fem::generate::spherical_shell;
    use brachyfit_fem::material::{Material, Model};

    #[test]
    fn a_sphere_reaches_the_lumen_wall_then_the_anchored_base() {
        // A shell of 10 mm lumen radius and a 20 mm outer one, anchored at its lowest 3 mm.
        let mut body =
            Body::new("shell", spherical_shell(10.0, 20.0, 6, 2), Material::new(Model::Corotational, 1.0, 0.45));
        body.fix_base(5.0, 3.0);
        let low = body.mesh.nodes.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
        let centre = V::new(0.0, 0.0, -2.0);
        let [r] = reach(&body, &[centre])[..] else { panic!("one centre, one reach") };
        // The lumen's faceted wall lies at most 10 mm from the centre, nearest below it.
        assert!(r.touches > 2.0 * 6.0 && r.touches < 2.0 * 8.0 + 1e-9, "{r:?}");
        let anchored = body
            .mesh
            .nodes
            .iter()
            .filter(|p| p.z < low + 3.0)
            .map(|p| (p - centre).norm())
            .fold(f64::INFINITY, f64::min);
        assert_eq!(r.anchored, 2.0 * anchored);
        assert!(r.anchored > r.touches, "the anchor lies in the wall, beyond the lumen: {r:?}");
        // Without an anchor nothing stops a sphere.
        body.fix_base(5.0, 0.0);
        assert_eq!(reach(&body, &[centre])[0].anchored, f64::INFINITY);
    }
}
