//! The hollow organs' tissue: contours are drawn around the outside of an organ (its
//! cavity cannot be seen on the diagnostic MRI), so the cavity is made here as the study
//! made it. The bladder's lumen lies 2 mm inside its contour; the vagina's 1 mm inside; the
//! uterus is solid around a canal of 1.5 mm radius along its centreline for the tandem's
//! length, opening into the vaginal lumen at the external os.
//!
//! Everything is a field on a fine isotropic grid, positive in tissue, so that one marching
//! pass gives the outer wall and the lumen as closed surfaces: the signed distance to the
//! contour (an exact Euclidean distance transform), less the wall, united with the canal.

use crate::isosurface::Field;
use nalgebra::Vector3;

type V = Vector3<f64>;

/// Squared Euclidean distance (in samples) from every sample to the nearest sample where
/// `seed` holds, by Felzenszwalb and Huttenlocher's separable transform.
fn squared_distance(n: [usize; 3], seed: impl Fn(usize) -> bool) -> Vec<f64> {
    let total = n[0] * n[1] * n[2];
    let mut d: Vec<f64> = (0..total).map(|g| if seed(g) { 0.0 } else { f64::INFINITY }).collect();
    let stride = [1, n[0], n[0] * n[1]];
    let longest = *n.iter().max().unwrap_or(&1);
    let (mut f, mut out) = (vec![0.0; longest], vec![0.0; longest]);
    let (mut v, mut z) = (vec![0usize; longest], vec![0.0; longest + 1]);
    for axis in 0..3 {
        let len = n[axis];
        let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
        for i in 0..n[a] {
            for j in 0..n[b] {
                let base = i * stride[a] + j * stride[b];
                for q in 0..len {
                    f[q] = d[base + q * stride[axis]];
                }
                lower_envelope(&f[..len], &mut out[..len], &mut v, &mut z);
                for q in 0..len {
                    d[base + q * stride[axis]] = out[q];
                }
            }
        }
    }
    d
}

/// One line of the transform: `out[q] = min_p (q - p)^2 + f[p]`.
fn lower_envelope(f: &[f64], out: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    let first = match f.iter().position(|x| x.is_finite()) {
        Some(p) => p,
        None => {
            out.fill(f64::INFINITY);
            return;
        }
    };
    let mut k = 0;
    v[0] = first;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in first + 1..n {
        if !f[q].is_finite() {
            continue;
        }
        loop {
            let p = v[k];
            let s = ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * (q as f64 - p as f64));
            if s <= z[k] && k > 0 {
                k -= 1;
                continue;
            }
            if s <= z[k] {
                // k == 0 and the new parabola dominates from the start.
                v[0] = q;
                z[1] = f64::INFINITY;
                break;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
            break;
        }
    }
    let mut k = 0;
    for (q, o) in out.iter_mut().enumerate() {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        *o = (q as f64 - p as f64).powi(2) + f[p];
    }
}

/// The signed distance (mm) to the boundary of `occupancy`'s positive region, positive
/// inside; boundaries fall midway between samples of opposite sign.
pub fn signed_distance(occupancy: &Field) -> Field {
    let inside = |g: usize| occupancy.values[g] >= 0.0;
    let to_outside = squared_distance(occupancy.n, |g| !inside(g));
    let to_inside = squared_distance(occupancy.n, inside);
    let h = occupancy.spacing;
    let values = (0..occupancy.values.len())
        .map(|g| { if inside(g) { (to_outside[g].sqrt() - 0.5) * h } else { -(to_inside[g].sqrt() - 0.5) * h } } as f32)
        .collect();
    Field { values, ..occupancy.clone() }
}

/// A shell's tissue: within `wall` mm inside the contour.
pub fn shell(distance: &Field, wall: f64) -> Field {
    let values = distance.values.iter().map(|&d| d.min(wall as f32 - d)).collect();
    Field { values, ..distance.clone() }
}

/// Distance from `x` to a polyline.
pub fn to_polyline(x: &V, line: &[V]) -> f64 {
    let mut best = f64::INFINITY;
    for w in line.windows(2) {
        let d = w[1] - w[0];
        let s = ((x - w[0]).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
        best = best.min((x - (w[0] + d * s)).norm());
    }
    best
}

/// A polyline's length (mm).
pub fn length(line: &[V]) -> f64 {
    line.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

/// The first `length` mm of a polyline.
pub fn prefix(line: &[V], length: f64) -> Vec<V> {
    let Some(&first) = line.first() else { return Vec::new() };
    let mut out = vec![first];
    let mut left = length;
    for w in line.windows(2) {
        let l = (w[1] - w[0]).norm();
        if l >= left {
            out.push(w[0] + (w[1] - w[0]) * (left / l));
            return out;
        }
        out.push(w[1]);
        left -= l;
    }
    out
}

#[derive(Clone, Debug)]
pub struct VaginaUterus {
    /// Introitus to external os, and os to fundus (the organ's frame).
    pub vagina: Vec<V>,
    pub uterus: Vec<V>,
    pub wall: f64,
    pub canal_radius: f64,
    pub canal_length: f64,
}

impl VaginaUterus {
    /// The canal's centreline: from 3 mm below the os (inside the vaginal lumen, so the
    /// two cavities join) up the uterus for the canal's length.
    pub fn canal(&self) -> Vec<V> {
        let n = self.vagina.len();
        let into_vagina = match n {
            0 | 1 => None,
            _ => (self.vagina[n - 2] - self.vagina[n - 1]).try_normalize(1e-9),
        };
        let os = self.uterus.first().copied().unwrap_or_else(V::zeros);
        let mut canal: Vec<V> = into_vagina.map(|d| os + 3.0 * d).into_iter().collect();
        canal.extend(prefix(&self.uterus, self.canal_length));
        canal
    }

    /// The tissue field, and how far the canal's end stays inside the organ (mm; the
    /// caller refuses a canal that would break through).
    pub fn tissue(&self, distance: &Field) -> (Field, f64) {
        let canal = self.canal();
        let wall = self.wall as f32;
        let mut values = Vec::with_capacity(distance.values.len());
        for (g, &d) in distance.values.iter().enumerate() {
            let x = distance.position(g);
            // The vaginal lumen: inside the wall, on the vagina's side of the os.
            let to_vagina = to_polyline(&x, &self.vagina);
            let to_uterus = to_polyline(&x, &self.uterus);
            let vaginal = if to_vagina < to_uterus { d - wall } else { f32::NEG_INFINITY };
            let canal_field = (self.canal_radius - to_polyline(&x, &canal)) as f32;
            let lumen = vaginal.max(canal_field);
            values.push(d.min(-lumen));
        }
        // No canal (no uterine centreline) cannot break through.
        let clearance = match canal.last() {
            Some(end) => distance.values[nearest_sample(distance, end)] as f64 - self.canal_radius,
            None => f64::INFINITY,
        };
        (Field { values, ..distance.clone() }, clearance)
    }
}

fn nearest_sample(f: &Field, x: &V) -> usize {
    let p = (x - f.origin) / f.spacing;
    let c: [usize; 3] = std::array::from_fn(|a| (p[a].round().max(0.0) as usize).min(f.n[a] - 1));
    f.index(c[0], c[1], c[2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_are_euclidean() {
        // One seed in a 9 x 7 x 5 grid: every distance is the straight line to it.
        let n = [9, 7, 5];
        let d = squared_distance(n, |g| g == 4 + 9 * (3 + 7 * 2));
        for g in 0..d.len() {
            let (i, j, k) = (g % 9, (g / 9) % 7, g / 63);
            let want = (i as f64 - 4.0).powi(2) + (j as f64 - 3.0).powi(2) + (k as f64 - 2.0).powi(2);
            assert_eq!(d[g], want);
        }
    }

    #[test]
    fn a_ball_gets_a_shell_of_its_wall() {
        let (h, r) = (0.5, 10.0);
        let n = [50, 50, 50];
        let origin = V::repeat(-12.25);
        let mut f = Field { n, origin, spacing: h, values: vec![0.0; 125_000] };
        for g in 0..f.values.len() {
            f.values[g] = if f.position(g).norm() <= r { 0.5 } else { -0.5 };
        }
        let sd = signed_distance(&f);
        for g in 0..f.values.len() {
            let exact = r - f.position(g).norm();
            assert!((sd.values[g] as f64 - exact).abs() < 0.6 * h, "{} vs {exact}", sd.values[g]);
        }
        let parts = shell(&sd, 2.0).surfaces(10);
        assert_eq!(parts.len(), 2);
        let (outer, inner) = (parts[0].volume(), -parts[1].volume());
        let ball = |r: f64| 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        assert!((outer / ball(r) - 1.0).abs() < 0.05, "{outer}");
        assert!((inner / ball(r - 2.0) - 1.0).abs() < 0.08, "{inner} vs {}", ball(r - 2.0));
    }
}
