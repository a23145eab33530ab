//! Applicator insertion as in the study: spacer spheres start on the organ's cavity
//! centrelines with no size, move to the applicator's axes and grow until they cover it,
//! pushing the vagina-uterus open under the study's generic lower-bound parameters; then
//! the applicator replaces them. What comes out is the optimisation's start state, checked
//! free of crossings.
//!
//! The spacers lie on the study's two lines (tandem tip to base, base to stem) and, since
//! the spheres must cover the whole applicator for the start state to be free of crossings,
//! on each ovoid's axis. Each spacer's final radius is the distance to the farthest
//! applicator vertex nearest to it, plus a margin.

use crate::hollow::{length, prefix};
use brachyfit_fem::material::Formulation;
use brachyfit_fem::mesh::TetMesh;
use brachyfit_fem::scene::{Scene, Sphere};
use brachyfit_fem::statics::classify;
use brachyfit_fem::status::Status;
use brachyfit_fem::sweep::{Motion, SweepOptions, Swept, sweep};
use brachyfit_fem::system::System;
use nalgebra::Vector3;

type V = Vector3<f64>;

/// A line of spacers: from where they start (on a centreline) to where they end (on an
/// applicator axis), pointwise.
#[derive(Clone, Debug)]
pub struct SpacerLine {
    pub from: Vec<V>,
    pub to: [V; 2],
}

#[derive(Clone, Copy, Debug)]
pub struct InsertionOptions {
    /// Between spacers along a line (mm).
    pub spacing: f64,
    /// By how much the spacers' union exceeds the applicator (mm).
    pub margin: f64,
    /// The spacers' radius at the start (mm): a point, in effect.
    pub start_radius: f64,
    /// Before they move, the spacers grow in place to this fraction of their spacing, so
    /// neighbours overlap: a wall they then sweep through is pushed as by a rod, never
    /// caught between two of them.
    pub overlap: f64,
    /// The contact distance while the spacers move (mm): wider than the simulation's, so
    /// the tissue is pushed from further ahead and each step can be longer.
    pub contact_distance: f64,
    /// The volume ratio below which elements meet an inversion barrier while the spacers
    /// move (`Material::inversion_barrier`). The decimated walls hold slivers that the
    /// spacers would otherwise turn inside out; the start state is checked without it.
    pub inversion_barrier: f64,
    /// The element formulation while the spacers move. Plain P1 (`Standard`) locks towards
    /// incompressibility, which only stiffens tissue at the insertion's lowest moduli a
    /// little, and the insertion is mostly factorisations: on the consistent phantom its
    /// one-ring matrix has 0.66 million factor entries against the nodal-pressure saddle
    /// system's 2.0 million, and the insertion's moving phase took 24 s instead of 42.
    pub formulation: Formulation,
    pub sweep: SweepOptions,
}

impl Default for InsertionOptions {
    fn default() -> Self {
        InsertionOptions {
            spacing: 2.0,
            margin: 0.6,
            start_radius: 0.05,
            overlap: 0.55,
            contact_distance: 1.5,
            inversion_barrier: 0.2,
            formulation: Formulation::Standard,
            // The start state needs to be free of crossings and inversions, not an exact
            // equilibrium: it becomes the scene's rest state. The cores are `prepare`'s to
            // use, and the result does not depend on how many there are.
            sweep: SweepOptions {
                tolerance_along: 1e-2,
                threads: brachyfit_fem::parallel::available(),
                newton: brachyfit_fem::newton::NewtonOptions { tolerance: 1e-2, ..Default::default() },
                ..SweepOptions::default()
            },
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum InsertionError {
    #[error("applicator insertion: {0}")]
    Scene(#[from] brachyfit_fem::scene::SceneError),
    #[error(
        "applicator insertion stopped {reached:.0}% of the way ({status}){at}: the spacers cannot open the organ to the applicator's position"
    )]
    Stopped { reached: f64, status: Status, at: String },
    #[error("applicator insertion: with the applicator in place the start state is not valid ({0})")]
    Start(Status),
    #[error(
        "applicator insertion: spacer {spacer} of {count} starts in the {body}'s tissue at ({:.1}, {:.1}, {:.1}) mm, not in its cavity: the centreline leaves the lumen there",
        at.x, at.y, at.z
    )]
    InTissue { spacer: usize, count: usize, body: String, at: V },
}

/// The spheres' paths: evenly spaced along each line, the `k`th of `n` starting at the
/// point of `from` as far along it (by arc length, in proportion) as it ends along `to`.
pub fn spacers(lines: &[SpacerLine], applicator: &[V], o: &InsertionOptions) -> Vec<Motion> {
    let mut paths = Vec::new();
    for line in lines {
        let [a, b] = line.to;
        let n = (((b - a).norm() / o.spacing).ceil() as usize).max(1) + 1;
        let total = length(&line.from);
        for k in 0..n {
            let s = k as f64 / (n - 1) as f64;
            paths.push((at_length(&line.from, s * total), a + (b - a) * s));
        }
    }
    // Each applicator vertex belongs to the nearest spacer end; a spacer grows to its farthest.
    let mut radius = vec![o.start_radius; paths.len()];
    for v in applicator {
        let (k, d) = paths
            .iter()
            .enumerate()
            .map(|(k, (_, end))| (k, (v - end).norm()))
            .fold((0, f64::INFINITY), |best, c| if c.1 < best.1 { c } else { best });
        radius[k] = radius[k].max(d + o.margin);
    }
    paths
        .iter()
        .zip(&radius)
        .map(|(&(from, to), &r)| Motion {
            from: Sphere { center: from, radius: o.start_radius },
            to: Sphere { center: to, radius: r },
        })
        .collect()
}

/// How far along `line` (mm of arc length) it stays out of `mesh`'s tissue, sampled every
/// `step` mm from its start: the length of a meshed cavity along its centreline. A thin
/// canal's closed end can come out of decimation shorter than its centreline, and a spacer
/// started in the tissue beyond it would pinch the end between itself and its neighbour.
pub fn open_length(line: &[V], mesh: &TetMesh, step: f64) -> f64 {
    let total = length(line);
    let samples = (total / step).ceil() as usize;
    (0..=samples)
        .map(|k| (k as f64 * step).min(total))
        .take_while(|&s| !mesh.contains(&at_length(line, s)))
        .last()
        .unwrap_or(0.0)
}

/// The point at arc length `s` along `line` (clamped to its ends).
pub fn at_length(line: &[V], s: f64) -> V {
    *prefix(line, s.max(0.0)).last().expect("a centreline has points")
}

/// The result: the bodies' positions with the applicator in, and how the sweep went.
#[derive(Clone, Debug)]
pub struct Inserted {
    /// Per body of the scene, its nodes' positions.
    pub positions: Vec<Vec<V>>,
    pub spacers: usize,
    pub sweep: Swept,
    /// The smallest distance from an organ's surface node to the applicator (mm).
    pub clearance: f64,
}

/// Opens `scene`'s bodies (already holding the insertion's parameters, the applicator not
/// among its rigid surfaces) with `motions`, then checks the start state with `applicator`
/// added as a rigid surface.
pub fn insert(
    scene: &Scene,
    motions: &[Motion],
    applicator: &brachyfit_fem::scene::RigidSurface,
    o: &InsertionOptions,
) -> Result<Inserted, InsertionError> {
    // Spheres only push surfaces: one started in the tissue would open nothing, and pinch
    // the wall it reaches between itself and a neighbour in the cavity.
    for b in &scene.bodies {
        let mesh = TetMesh { nodes: b.start_positions().to_vec(), tets: b.mesh.tets.clone() };
        if let Some(k) = motions.iter().position(|m| mesh.contains(&m.from.center)) {
            let (count, body, at) = (motions.len(), b.name.clone(), motions[k].from.center);
            return Err(InsertionError::InTissue { spacer: k + 1, count, body, at });
        }
    }
    let mut opening = scene.clone();
    opening.contact.distance = o.contact_distance;
    for b in &mut opening.bodies {
        b.material.inversion_barrier = o.inversion_barrier;
        b.formulation = o.formulation;
    }
    let grown = |m: &Motion| m.from.radius.max((o.overlap * o.spacing).min(m.to.radius));
    let growing: Vec<Motion> = motions
        .iter()
        .map(|m| Motion { from: m.from, to: Sphere { center: m.from.center, radius: grown(m) } })
        .collect();
    let moving: Vec<Motion> =
        motions.iter().map(|m| Motion { from: Sphere { center: m.from.center, radius: grown(m) }, to: m.to }).collect();
    let (mut steps, mut seconds) = (0, 0.0);
    let mut positions = Vec::new();
    let mut swept = None;
    for (phase, motions) in [(0.0, growing), (0.5, moving)] {
        let s = sweep(&opening, &motions, &o.sweep)?;
        steps += s.steps;
        seconds += s.seconds;
        if !s.status.is_converged() {
            let at = match s.limiting {
                Some((k, c)) => format!(
                    "; spacer {} of {} could not make room at ({:.1}, {:.1}, {:.1}) mm",
                    k + 1,
                    motions.len(),
                    c.x,
                    c.y,
                    c.z
                ),
                None => String::new(),
            };
            return Err(InsertionError::Stopped { reached: 100.0 * (phase + 0.5 * s.reached), status: s.status, at });
        }
        positions.clear();
        let mut offset = 0;
        for b in opening.bodies.iter_mut() {
            let n = b.mesh.nodes.len();
            positions.push(s.positions[offset..offset + n].to_vec());
            b.start = Some(positions.last().expect("just pushed").clone());
            offset += n;
        }
        swept = Some(s);
    }
    let mut swept = swept.expect("two phases ran");
    swept.steps = steps;
    swept.seconds = seconds;
    let mut start = scene.clone();
    for (b, p) in start.bodies.iter_mut().zip(&positions) {
        b.start = Some(p.clone());
    }
    start.rigid.push(applicator.clone());
    let system = System::new(&start)?;
    if let Some(status) = classify(&system, &system.start) {
        return Err(InsertionError::Start(status));
    }
    let clearance = organ_clearance(&start, &positions, applicator);
    if !(clearance > 0.0) {
        return Err(InsertionError::Start(Status::Interpenetration { crossings: 1 }));
    }
    Ok(Inserted { positions, spacers: motions.len(), sweep: swept, clearance })
}

/// The smallest distance from a body's boundary node to the applicator's surface.
fn organ_clearance(scene: &Scene, positions: &[Vec<V>], applicator: &brachyfit_fem::scene::RigidSurface) -> f64 {
    let surface =
        crate::surface::TriSurface { vertices: applicator.vertices.clone(), triangles: applicator.triangles.clone() };
    let Some(target) = crate::distance::Target::new(&surface) else { return f64::NAN };
    let mut best = f64::INFINITY;
    for (b, p) in scene.bodies.iter().zip(positions) {
        for s in b.mesh.surfaces() {
            for t in &s.triangles {
                for &i in t {
                    best = best.min(target.distance(&p[i as usize]));
                }
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hollow::to_polyline;

    fn near_line(x: &V, line: &[V], radius: f64) -> bool {
        to_polyline(x, line) <= radius
    }

    /// A line out of a hollow ball's centre is open as far as the lumen's faceted wall.
    #[test]
    fn a_cavity_is_open_up_to_its_wall() {
        let shell = brachyfit_fem::generate::spherical_shell(10.0, 20.0, 6, 3);
        let line = [V::zeros(), V::new(0.0, 10.0, 10.0), V::new(0.0, 20.0, 20.0)];
        let open = open_length(&line, &shell, 0.25);
        // The wall's facets sag inwards by under 0.2 mm at this resolution.
        assert!((9.5..10.0).contains(&open), "open for {open} mm");
        // Started in the tissue, a line is open for nothing.
        assert_eq!(open_length(&[V::new(0.0, 0.0, 15.0), V::new(0.0, 0.0, 30.0)], &shell, 0.25), 0.0);
    }

    /// A spacer that would start in the tissue is refused by name before anything moves.
    #[test]
    fn a_spacer_started_in_tissue_is_named() {
        use brachyfit_fem::material::{Material, Model};
        let shell = brachyfit_fem::generate::spherical_shell(10.0, 20.0, 6, 3);
        let body = brachyfit_fem::scene::Body::new("ball", shell, Material::new(Model::Corotational, 0.01, 0.45));
        let scene = Scene { bodies: vec![body], ..Default::default() };
        let sphere = |z: f64| Sphere { center: V::new(0.0, 0.0, z), radius: 0.05 };
        let motions = [
            Motion { from: sphere(0.0), to: Sphere { radius: 1.0, ..sphere(1.0) } },
            Motion { from: sphere(15.0), to: Sphere { radius: 1.0, ..sphere(5.0) } },
        ];
        let applicator = brachyfit_fem::scene::RigidSurface {
            name: "applicator".into(),
            vertices: vec![V::zeros(), V::x(), V::y()],
            triangles: vec![[0, 1, 2]],
        };
        match insert(&scene, &motions, &applicator, &InsertionOptions::default()) {
            Err(e @ InsertionError::InTissue { spacer: 2, count: 2, .. }) => {
                assert!(
                    e.to_string().contains("spacer 2 of 2 starts in the ball's tissue at (0.0, 0.0, 15.0) mm"),
                    "{e}"
                )
            }
            other => panic!("{:?}", other.map(|i| i.sweep.status)),
        }
    }

    #[test]
    fn spacers_cover_the_applicator_and_start_on_the_centreline() {
        let pose = crate::applicator::Pose { base: V::zeros(), up: V::z(), bend: -V::y() };
        let p = crate::applicator::Design::new(20.0, 0.0).place(&pose);
        let canal: Vec<V> = (0..=30).map(|k| V::new(0.0, -0.5 * k as f64, 2.0 * k as f64)).collect();
        let vagina: Vec<V> = (0..=10).map(|k| V::new(0.0, 0.0, -2.0 * k as f64)).collect();
        let mut lines = vec![
            SpacerLine { from: canal.iter().rev().copied().collect(), to: [p.tandem_tip, p.tandem_base] },
            SpacerLine { from: vagina.clone(), to: [p.tandem_base, p.stem] },
        ];
        for o in &p.ovoids {
            lines.push(SpacerLine { from: vec![V::new(0.0, 0.0, -5.0)], to: *o });
        }
        let o = InsertionOptions::default();
        let m = spacers(&lines, &p.surface.vertices, &o);
        for v in &p.surface.vertices {
            let inside = m.iter().any(|s| (v - s.to.center).norm() <= s.to.radius - o.margin + 1e-9);
            assert!(inside, "vertex {v:?} uncovered");
        }
        for s in &m {
            let on = near_line(&s.from.center, &canal, 1e-9) || near_line(&s.from.center, &vagina, 1e-9);
            assert!(on || s.from.center == V::new(0.0, 0.0, -5.0), "{:?}", s.from.center);
        }
        // The tandem's spacers are about its radius (plus the spacing's sagitta and the margin).
        let tip = m.iter().find(|s| s.to.center == p.tandem_tip).unwrap();
        assert!(tip.to.radius < 1.5 + 1.0 + o.margin, "{}", tip.to.radius);
    }
}
