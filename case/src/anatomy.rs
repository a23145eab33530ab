//! Synthetic pelvic anatomy for the built-in phantoms: organs as tubes of elliptical
//! cross-section swept along centrelines, sampled at voxel centres into label maps.
//!
//! No patient data may ship, yet the pipeline must run end to end on a fresh machine; so
//! the phantoms have the shapes that matter to the simulation: a vagina with a flattened
//! cross-section, a cervix and an anteflexed uterus whose centreline the uterine canal
//! follows, a bladder against the uterus and the vagina's anterior wall, and a cavity
//! around them. World frame LPS (x to the patient's left, y posterior, z superior), mm, the
//! external os on the z axis.

use crate::grid::{Grid, LabelMap};
use nalgebra::Vector3;

type V = Vector3<f64>;

/// A tube along `points` with semi-axes `lateral[k]` (along x) and `depth[k]` (in the
/// sagittal plane, across the centreline) at each point, linearly interpolated between
/// them, closed by ellipsoidal caps of length `cap` at both ends.
#[derive(Clone, Debug)]
pub struct Tube {
    pub points: Vec<V>,
    pub lateral: Vec<f64>,
    pub depth: Vec<f64>,
    pub cap: [f64; 2],
}

impl Tube {
    /// `(u/a)^2 + (v/b)^2 + (w/c)^2` at the nearest cross-section: below 1 inside.
    pub fn level(&self, x: &V) -> f64 {
        let mut best = f64::INFINITY;
        let n = self.points.len();
        for k in 0..n - 1 {
            let (p, q) = (self.points[k], self.points[k + 1]);
            let d = q - p;
            let length = d.norm();
            let t = d / length;
            let along = (x - p).dot(&t);
            let s = (along / length).clamp(0.0, 1.0);
            let a = self.lateral[k] + s * (self.lateral[k + 1] - self.lateral[k]);
            let b = self.depth[k] + s * (self.depth[k + 1] - self.depth[k]);
            let centre = p + d * s;
            let r = x - centre;
            // The lateral axis is the patient's x, orthogonal to every centreline here
            // (they bend in the sagittal plane only).
            let lateral = V::x();
            let across = t.cross(&lateral);
            let (u, v) = (r.dot(&lateral), r.dot(&across));
            let mut level = (u / a).powi(2) + (v / b).powi(2);
            // Beyond an end: the end's cap; beyond an interior joint, a round one (the
            // outside of a bend would otherwise be notched).
            let beyond = if along < 0.0 { -along } else { (along - length).max(0.0) };
            let cap = match (k, along < 0.0) {
                (0, true) => self.cap[0],
                (k, false) if k == n - 2 => self.cap[1],
                _ => b,
            };
            level += (beyond / cap).powi(2);
            best = best.min(level);
        }
        best
    }
}

/// One synthetic patient's anatomy in the diagnostic scan.
#[derive(Clone, Debug)]
pub struct Anatomy {
    /// Introitus to external os.
    pub vagina: Tube,
    /// External os to fundus, through the cervix.
    pub uterus: Tube,
    pub bladder_centre: V,
    pub bladder_axes: V,
    pub cavity_centre: V,
    pub cavity_axes: V,
}

/// The cervix's heading at the os (radians from +z towards -y): anteverted.
pub const UTERUS_HEADING: f64 = 0.55;

/// A point on a circular arc in the sagittal plane: from `start`, heading `angle` (radians
/// from +z towards -y, anterior), turning anteriorly by `bend` radians over `length` mm.
fn arc(start: V, angle: f64, bend: f64, length: f64, samples: usize) -> Vec<V> {
    let mut points = vec![start];
    let mut p = start;
    for k in 0..samples {
        let heading = angle + bend * (k as f64 + 0.5) / samples as f64;
        p += V::new(0.0, -heading.sin(), heading.cos()) * (length / samples as f64);
        points.push(p);
    }
    points
}

impl Anatomy {
    /// A uterus of `uterus_length` mm (cervix included), flexed forward by `flexion`
    /// radians, and a bladder of semi-axes `bladder` mm: the parameters the built-in
    /// phantoms vary.
    pub fn new(uterus_length: f64, flexion: f64, bladder: V) -> Anatomy {
        // The vagina rises from the introitus to the os. It is nearly vertical so that a
        // tandem at the study's 30 degrees from its stem can follow the anteverted canal
        // without the insertion folding the 1 mm vaginal wall.
        let introitus = V::new(0.0, 2.0, -51.0);
        let os = V::new(0.0, 0.0, -18.0);
        let vagina = Tube {
            points: vec![introitus, (introitus + os) / 2.0, os],
            lateral: vec![12.0, 20.0, 27.0],
            depth: vec![6.0, 8.0, 11.0],
            cap: [4.0, 6.0],
        };
        // The uterus leaves the os heading anteriorly and superiorly and flexes forward
        // over the bladder.
        let samples = 8;
        let points = arc(os, UTERUS_HEADING, flexion, uterus_length, samples);
        let profile = |s: f64, cervix: f64, body: f64| {
            // Cervix for the first third, widening into the body, rounded at the fundus.
            if s < 0.33 { cervix } else { cervix + (body - cervix) * ((s - 0.33) / 0.4).min(1.0) }
        };
        let u: Vec<f64> = (0..=samples).map(|k| k as f64 / samples as f64).collect();
        let uterus = Tube {
            points,
            lateral: u.iter().map(|&s| profile(s, 14.0, 24.0)).collect(),
            depth: u.iter().map(|&s| profile(s, 12.0, 15.0)).collect(),
            cap: [6.0, 14.0],
        };
        let bladder_centre = V::new(0.0, -26.0 - bladder.y, -20.0 + 0.3 * bladder.z);
        Anatomy {
            vagina,
            uterus,
            bladder_centre,
            bladder_axes: bladder,
            // Room in front of the bladder to fill into.
            cavity_centre: V::new(0.0, -28.0, -8.0),
            cavity_axes: V::new(66.0, 70.0, 62.0),
        }
    }

    fn in_bladder(&self, x: &V) -> bool {
        ((x - self.bladder_centre).component_div(&self.bladder_axes)).norm_squared() <= 1.0
    }

    /// The label at `x`: 1 vagina-uterus, 2 bladder, 3 cavity, 0 outside. Where organs
    /// would overlap the vagina-uterus wins: a contour belongs to one organ.
    pub fn label(&self, x: &V) -> u16 {
        if self.vagina.level(x) <= 1.0 || self.uterus.level(x) <= 1.0 {
            1
        } else if self.in_bladder(x) {
            2
        } else if ((x - self.cavity_centre).component_div(&self.cavity_axes)).norm_squared() <= 1.0 {
            3
        } else {
            0
        }
    }

    /// Samples the anatomy at `grid`'s voxel centres (the grid in this anatomy's frame).
    pub fn labels(&self, grid: &Grid) -> LabelMap {
        let mut m = LabelMap::new(grid.clone());
        let [nx, ny, nz] = grid.dims;
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    let x = grid.world(V::new(i as f64, j as f64, k as f64));
                    m.labels[grid.index(i, j, k)] = self.label(&x);
                }
            }
        }
        m
    }

    /// The centrelines the case file records: introitus to os, os to fundus.
    pub fn centrelines(&self) -> (Vec<V>, Vec<V>) {
        (self.vagina.points.clone(), self.uterus.points.clone())
    }
}

/// Where the phantoms' diagnostic scan is centred: the vagina's lower end inside it, above
/// the cavity's cut edge, the fundus below the top.
pub const SCAN_CENTRE: V = V::new(0.0, -22.0, -10.0);

/// The study's diagnostic grid (288 x 288 x 24 voxels of 0.625 x 0.625 x 4 mm), centred on
/// `centre`.
pub fn diagnostic_grid(centre: V) -> Grid {
    let spacing = [0.625, 0.625, 4.0];
    let dims = [288, 288, 24];
    let origin = centre - V::from(std::array::from_fn(|a| 0.5 * (dims[a] as f64 - 1.0) * spacing[a]));
    Grid::axis_aligned(dims, spacing, origin)
}

/// The study's planning grid (432 x 432 x 40 voxels of 0.5324 x 0.5324 x 4 mm): a wider
/// field of view than the diagnostic scan's, centred on `centre`.
pub fn planning_grid(centre: V) -> Grid {
    let spacing = [0.5324, 0.5324, 4.0];
    let dims = [432, 432, 40];
    let origin = centre - V::from(std::array::from_fn(|a| 0.5 * (dims[a] as f64 - 1.0) * spacing[a]));
    Grid::axis_aligned(dims, spacing, origin)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_organs_have_plausible_volumes_and_fit_the_diagnostic_scan() {
        let a = Anatomy::new(65.0, 1.0, V::new(30.0, 22.0, 24.0));
        let grid = diagnostic_grid(SCAN_CENTRE);
        let m = a.labels(&grid);
        eprintln!(
            "vu {} bladder {} cavity {} bounds vu {:?} bl {:?}",
            m.volume(1) / 1e3,
            m.volume(2) / 1e3,
            m.volume(3) / 1e3,
            m.bounds(1),
            m.bounds(2)
        );
        let cm3 = |l| m.volume(l) / 1000.0;
        // A vagina and uterus of 60-200 cm^3, a bladder of ~65 cm^3 here.
        assert!((60.0..200.0).contains(&cm3(1)), "vagina-uterus {} cm^3", cm3(1));
        assert!((40.0..90.0).contains(&cm3(2)), "bladder {} cm^3", cm3(2));
        assert!(cm3(3) > 100.0);
        // Nothing touches the edge of the field of view but the cavity.
        let (lo, hi) = m.bounds(1).unwrap();
        assert!(lo.iter().all(|&l| l > 0) && hi[0] < 288 && hi[1] < 288 && hi[2] < 24, "{lo:?} {hi:?}");
        let (lo, hi) = m.bounds(2).unwrap();
        assert!(lo.iter().all(|&l| l > 0) && hi[2] < 24, "{lo:?} {hi:?}");
    }
}
