//! How far each padding sphere can grow in a scene's start state. A sphere narrower than
//! its distance to the vagina's wall touches nothing, so up to that diameter its padding
//! leaves Dice at the start's; where it presses on wall that the fixed nodes hold against
//! its push (the anchored introitus, `Body::fix_base`, and the base beside it, fixed in z
//! and pushed along z), the tissue cannot make room and its sweep stops. On the built-in
//! phantoms the sphere nearest the introitus works over a few millimetres of the study's
//! 0-40 mm, which explains most padding failures of a run's first generation;
//! `brachyfit prepare` prints both diameters per sphere.

use brachyfit_fem::distance::point_triangle;
use brachyfit_fem::scene::Body;
use nalgebra::Vector3;
use serde::Serialize;

type V = Vector3<f64>;

/// The share of a push that a wall triangle's freest node can follow, below which the
/// triangle holds (the push lies within 11.5 degrees of every node's fixed directions).
/// On the four built-in phantoms any share from 0.1 to 0.25 gives the same diameters, each
/// within 0.4 mm of the largest at which a kept run's sweep stopped (docs/scene.md); the
/// nearest node fixed in every direction, the earlier rule, was 3.2 mm off on
/// `patient2-venezia`, whose sphere 1 presses along z on nodes fixed in z.
const HELD: f64 = 0.2;

/// One padding sphere's diameters (mm) at its centre in the start state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Reach {
    /// Where it first touches the body's lumen wall.
    pub touches: f64,
    /// Where it first presses on wall held against its push (infinite if none is).
    pub held: f64,
}

/// Each centre's reach in `body` (the vagina-uterus) at its start positions.
pub fn reach(body: &Body, centres: &[V]) -> Vec<Reach> {
    let x = body.start_positions();
    let lumen: Vec<[u32; 3]> =
        body.mesh.surfaces().into_iter().filter(|s| s.is_lumen()).flat_map(|s| s.triangles).collect();
    // How much of a push along the unit `direction` a node fixed in `fixed`'s bits can follow.
    let follows = |fixed: u8, direction: &V| -> f64 {
        (0..3).filter(|&k| fixed >> k & 1 == 0).map(|k| direction[k] * direction[k]).sum::<f64>().sqrt()
    };
    centres
        .iter()
        .map(|c| {
            let (mut wall, mut held) = (f64::INFINITY, f64::INFINITY);
            for t in &lumen {
                let [a, b, d] = t.map(|i| i as usize);
                let w = point_triangle(c, &x[a], &x[b], &x[d]);
                let push = x[a] * w[0] + x[b] * w[1] + x[d] * w[2] - c;
                let distance = push.norm();
                wall = wall.min(distance);
                if distance > 0.0 {
                    let direction = push / distance;
                    let freest = [a, b, d]
                        .iter()
                        .map(|&i| follows(body.fixed.get(i).copied().unwrap_or(0), &direction))
                        .fold(0.0, f64::max);
                    if freest < HELD {
                        held = held.min(distance);
                    }
                }
            }
            Reach { touches: 2.0 * wall, held: 2.0 * held }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use brachyfit_fem::generate::spherical_shell;
    use brachyfit_fem::material::{Material, Model};

    #[test]
    fn a_sphere_is_held_where_its_push_meets_fixed_directions() {
        // A shell of 10 mm lumen radius and a 20 mm outer one; its lumen's bottom cap (z
        // below -8) is the base.
        let mut body =
            Body::new("shell", spherical_shell(10.0, 20.0, 6, 2), Material::new(Model::Corotational, 1.0, 0.45));
        let cap: Vec<bool> = body.mesh.nodes.iter().map(|p| p.z < -8.0).collect();
        let mut fix = |bits: u8| {
            body.fixed = cap.iter().map(|&c| if c { bits } else { 0 }).collect();
            let centres = [V::new(0.0, 0.0, -2.0), V::new(0.0, 0.0, 2.0)];
            let [low, high] = reach(&body, &centres)[..] else { panic!("two centres, two reaches") };
            (low, high)
        };
        // Nothing fixed: nothing holds. The faceted wall lies at most 8 mm below the lower
        // centre, nearest below it.
        let (low, high) = fix(0);
        assert!(low.touches > 2.0 * 6.0 && low.touches <= 2.0 * 8.0 + 1e-9, "{low:?}");
        assert_eq!((low.held, high.held), (f64::INFINITY, f64::INFINITY));
        // Fixed in z, pushed along z: the wall the lower sphere touches first holds it; the
        // upper one touches the free top first and is held by the cap, 12 mm down.
        let (z_low, z_high) = fix(0b100);
        assert_eq!(z_low.held, z_low.touches, "{z_low:?}");
        assert!(z_high.held > 2.0 * 10.0 && z_high.held <= 2.0 * 12.0 + 1e-9, "{z_high:?}");
        assert!(z_high.touches < z_high.held, "{z_high:?}");
        // Anchored in every direction, the cap also holds a push across z: the lower sphere
        // the same, the upper one held no later, by the cap's flanks.
        let (a_low, a_high) = fix(0b111);
        assert_eq!(a_low, z_low);
        assert!(a_high.held > 2.0 * 10.0 && a_high.held < z_high.held, "{a_high:?} against {z_high:?}");
        // Fixed only across the push (in x), the cap gives way along z.
        let (x_low, x_high) = fix(0b001);
        assert_eq!((x_low.held, x_high.held), (f64::INFINITY, f64::INFINITY));
        assert_eq!(x_low.touches, low.touches);
    }
}
