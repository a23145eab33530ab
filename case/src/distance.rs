//! RMS surface distance, the study's independent quality metric: points sampled uniformly
//! (by area) on one surface, each one's distance to the other surface, root-mean-squared.
//! One-sided, as MeshLab's Hausdorff filter (which the study used) computes it from the
//! sampled mesh to the target; the reverse direction is reported beside it because a
//! simulated organ that covers only part of its contour scores well one way only.

use crate::surface::TriSurface;
use nalgebra::Vector3;
use parry3d_f64::math::Vector as PVector;
use parry3d_f64::query::PointQuery;
use parry3d_f64::shape::TriMesh;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The study's sample count.
pub const SAMPLES: usize = 200_000;

/// A surface prepared for distance queries (a bounding-volume tree over its triangles).
pub struct Target {
    mesh: TriMesh,
}

impl Target {
    pub fn new(surface: &TriSurface) -> Option<Target> {
        let vertices = surface.vertices.iter().map(|v| PVector::new(v.x, v.y, v.z)).collect();
        TriMesh::new(vertices, surface.triangles.clone()).ok().map(|mesh| Target { mesh })
    }

    /// Unsigned distance from `p` to the surface.
    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        self.mesh.distance_to_local_point(PVector::new(p.x, p.y, p.z), false)
    }
}

/// `samples` points on `surface`, uniform by area, from `seed` (the same points each time).
pub fn sample(surface: &TriSurface, samples: usize, seed: u64) -> Vec<Vector3<f64>> {
    let mut cumulative = Vec::with_capacity(surface.triangles.len());
    let mut total = 0.0;
    for t in &surface.triangles {
        total += surface.triangle_area(t);
        cumulative.push(total);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..samples)
        .map(|_| {
            let u: f64 = rng.random::<f64>() * total;
            let f = cumulative.partition_point(|&c| c < u).min(cumulative.len() - 1);
            let [a, b, c] = surface.triangles[f].map(|v| surface.vertices[v as usize]);
            let (mut r, mut s): (f64, f64) = (rng.random(), rng.random());
            if r + s > 1.0 {
                (r, s) = (1.0 - r, 1.0 - s);
            }
            a + (b - a) * r + (c - a) * s
        })
        .collect()
}

/// Root-mean-square distance from `samples` points on `from` to `to` (mm).
pub fn rms(from: &TriSurface, to: &Target, samples: usize, seed: u64) -> f64 {
    let points = sample(from, samples, seed);
    let sum: f64 = points.iter().map(|p| to.distance(p).powi(2)).sum();
    (sum / points.len().max(1) as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::voxelize::tests::sphere;

    #[test]
    fn concentric_spheres_are_their_radii_apart() {
        let (v, t) = sphere(Vector3::zeros(), 20.0, 32);
        let (w, u) = sphere(Vector3::new(0.0, 0.0, 0.0), 23.0, 32);
        let (a, b) = (TriSurface { vertices: v, triangles: t }, TriSurface { vertices: w, triangles: u });
        let d = rms(&a, &Target::new(&b).unwrap(), 20_000, 1);
        // The tessellations sit slightly inside their spheres: within 1% of 3 mm.
        assert!((d - 3.0).abs() < 0.03, "{d}");
        let back = rms(&b, &Target::new(&a).unwrap(), 20_000, 1);
        assert!((back - 3.0).abs() < 0.03, "{back}");
        assert_eq!(sample(&a, 10, 5), sample(&a, 10, 5));
    }

    #[test]
    fn samples_are_uniform_by_area() {
        // A 1 x 1 square split into a large and a small triangle: 3/4 and 1/4 of the area.
        let s = TriSurface {
            vertices: vec![
                Vector3::zeros(),
                Vector3::new(1.0, 0.0, 0.0),
                Vector3::new(1.0, 1.0, 0.0),
                Vector3::new(0.5, 1.0, 0.0),
                Vector3::new(0.0, 1.0, 0.0),
            ],
            triangles: vec![[0, 1, 3], [1, 2, 3], [0, 3, 4]],
        };
        let left = sample(&s, 40_000, 3).iter().filter(|p| p.y > 0.0 && p.x < 0.5 * p.y).count() as f64 / 40_000.0;
        assert!((left - 0.25).abs() < 0.01, "{left}");
    }
}
