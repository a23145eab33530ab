//! Closest points between surface primitives, as the weights of an affine combination.
//!
//! Every contact distance is `|sum_k w_k x_k|` with the weights of the closest points
//! (positive on one side, negative on the other). By the envelope theorem the gradient of the
//! distance is then `w_k r / |r|`, so one representation serves point-point, point-edge,
//! point-triangle and edge-edge pairs, and whichever of those a pair degenerates to.

use nalgebra::Vector3;

type V = Vector3<f64>;

/// Barycentric weights of the point of triangle `abc` closest to `p` (Ericson, 5.1.5).
pub fn point_triangle(p: &V, a: &V, b: &V, c: &V) -> [f64; 3] {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return [1.0, 0.0, 0.0];
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return [0.0, 1.0, 0.0];
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return [1.0 - v, v, 0.0];
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return [0.0, 0.0, 1.0];
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return [1.0 - w, 0.0, w];
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return [0.0, 1.0 - w, w];
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    [1.0 - v - w, v, w]
}

/// Parameters `(s, t)` of the closest points `p0 + s (p1 - p0)` and `q0 + t (q1 - q0)` of two
/// segments (Ericson, 5.1.9). Parallel segments get `s` clamped to an end, so that the pair
/// degenerates to point-edge instead of an ill-conditioned edge-edge.
pub fn segment_segment(p0: &V, p1: &V, q0: &V, q1: &V) -> (f64, f64) {
    let (d1, d2, r) = (p1 - p0, q1 - q0, p0 - q0);
    let (a, e, f) = (d1.norm_squared(), d2.norm_squared(), d2.dot(&r));
    let tiny = 1e-300;
    if a <= tiny && e <= tiny {
        return (0.0, 0.0);
    }
    if a <= tiny {
        return (0.0, (f / e).clamp(0.0, 1.0));
    }
    let c = d1.dot(&r);
    if e <= tiny {
        return ((-c / a).clamp(0.0, 1.0), 0.0);
    }
    let b = d1.dot(&d2);
    let denom = a * e - b * b;
    // Nearly parallel: relative to the product of the squared lengths.
    let mut s = if denom > 1e-10 * a * e { ((b * f - c * e) / denom).clamp(0.0, 1.0) } else { 0.0 };
    let mut t = (b * s + f) / e;
    if t < 0.0 {
        t = 0.0;
        s = (-c / a).clamp(0.0, 1.0);
    } else if t > 1.0 {
        t = 1.0;
        s = ((b - c) / a).clamp(0.0, 1.0);
    }
    (s, t)
}

pub type Matrix12 = nalgebra::SMatrix<f64, 12, 12>;

/// Hessian of the distance `|r|`, `r = sum_k w_k x_k`, over the pair's (up to four) nodes.
///
/// The closest points move with the nodes: along each free direction of the weights (`free`:
/// the change of the weights per unit of that parameter, e.g. along the edge for a point-edge
/// pair) the squared distance is minimal, so its Hessian is the Schur complement
/// `D_xx - D_xt D_tt^-1 D_tx` of the problem in nodes and parameters. Clamped parameters
/// (a vertex region, an edge end) are simply not free. Returns `None` at zero distance or
/// where the parameters are not determined (parallel edges, which the mollifier fades out).
pub fn distance_hessian(x: &[V], weights: &[f64], free: &[[f64; 4]]) -> Option<Matrix12> {
    let n = x.len();
    let r: V = (0..n).map(|k| x[k] * weights[k]).sum();
    let s: Vec<V> = free.iter().map(|b| (0..n).map(|k| x[k] * b[k]).sum()).collect();
    let mut h = Matrix12::zeros();
    // D = |r|^2: D_xx = 2 w_k w_l I.
    for k in 0..n {
        for l in 0..n {
            for c in 0..3 {
                h[(3 * k + c, 3 * l + c)] = 2.0 * weights[k] * weights[l];
            }
        }
    }
    let m = free.len();
    if m > 0 {
        let mut dtt = nalgebra::DMatrix::<f64>::zeros(m, m);
        for i in 0..m {
            for j in 0..m {
                dtt[(i, j)] = 2.0 * s[i].dot(&s[j]);
            }
        }
        // D_xt: column i, node k: 2 (w_k s_i + B_ik r).
        let mut dxt = nalgebra::DMatrix::<f64>::zeros(3 * n, m);
        for i in 0..m {
            for k in 0..n {
                let v = (s[i] * weights[k] + r * free[i][k]) * 2.0;
                for c in 0..3 {
                    dxt[(3 * k + c, i)] = v[c];
                }
            }
        }
        let scale = dtt.diagonal().amax();
        if !(scale > 0.0) || dtt.determinant().abs() <= 1e-12 * scale.powi(m as i32) {
            return None;
        }
        let solved = dtt.cholesky()?.solve(&dxt.transpose());
        let correction = &dxt * solved;
        for a in 0..3 * n {
            for b in 0..3 * n {
                h[(a, b)] -= correction[(a, b)];
            }
        }
    }
    let d = r.norm();
    if !(d > 0.0) {
        return None;
    }
    // d = sqrt(D): grad d = grad D / (2 d), hess d = hess D / (2 d) - grad d grad d^T / d.
    let u = r / d;
    let mut g = nalgebra::SVector::<f64, 12>::zeros();
    for k in 0..n {
        g.fixed_rows_mut::<3>(3 * k).copy_from(&(u * weights[k]));
    }
    Some(h / (2.0 * d) - g * g.transpose() / d)
}

/// Free directions of point-triangle weights `[1, -w_a, -w_b, -w_c]`: one per triangle vertex
/// beyond the first with a positive barycentric weight (none in a vertex region, one on an
/// edge, two inside).
pub fn point_triangle_free(w: &[f64; 3]) -> Vec<[f64; 4]> {
    let on: Vec<usize> = (0..3).filter(|&k| w[k] > 0.0).collect();
    on.iter()
        .skip(1)
        .map(|&k| {
            let mut b = [0.0; 4];
            b[1 + on[0]] = 1.0;
            b[1 + k] = -1.0;
            b
        })
        .collect()
}

/// Free directions of edge-edge weights `[1 - s, s, t - 1, -t]`: `s` and `t` where unclamped.
pub fn segment_segment_free(s: f64, t: f64) -> Vec<[f64; 4]> {
    let mut out = Vec::with_capacity(2);
    if s > 0.0 && s < 1.0 {
        out.push([-1.0, 1.0, 0.0, 0.0]);
    }
    if t > 0.0 && t < 1.0 {
        out.push([0.0, 0.0, 1.0, -1.0]);
    }
    out
}

/// Whether segment `pq` crosses triangle `abc` (Moller-Trumbore, ends included).
pub fn segment_crosses_triangle(p: &V, q: &V, a: &V, b: &V, c: &V) -> bool {
    let dir = q - p;
    let (e1, e2) = (b - a, c - a);
    let h = dir.cross(&e2);
    let det = e1.dot(&h);
    if det.abs() <= 1e-14 * e1.norm() * e2.norm() * dir.norm() {
        return false;
    }
    let s = p - a;
    let u = s.dot(&h) / det;
    if !(0.0..=1.0).contains(&u) {
        return false;
    }
    let qv = s.cross(&e1);
    let v = dir.dot(&qv) / det;
    if v < 0.0 || u + v > 1.0 {
        return false;
    }
    let t = e2.dot(&qv) / det;
    (0.0..=1.0).contains(&t)
}

/// The distance from `p` to triangle `abc`.
pub fn point_triangle_distance(p: &V, a: &V, b: &V, c: &V) -> f64 {
    let w = point_triangle(p, a, b, c);
    (p - (a * w[0] + b * w[1] + c * w[2])).norm()
}

/// The distance between segment `pq` and triangle `abc`: zero where they cross, else
/// attained on an end of the segment or an edge of the triangle.
pub fn segment_triangle(p: &V, q: &V, a: &V, b: &V, c: &V) -> f64 {
    if segment_crosses_triangle(p, q, a, b, c) {
        return 0.0;
    }
    let mut d = point_triangle_distance(p, a, b, c).min(point_triangle_distance(q, a, b, c));
    for (e0, e1) in [(a, b), (b, c), (c, a)] {
        let (s, t) = segment_segment(p, q, e0, e1);
        d = d.min((p + (q - p) * s - (e0 + (e1 - e0) * t)).norm());
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    fn closest_on_triangle_by_sampling(p: &V, a: &V, b: &V, c: &V) -> f64 {
        let mut best = f64::INFINITY;
        let n = 300;
        for i in 0..=n {
            for j in 0..=n - i {
                let (u, v) = (i as f64 / n as f64, j as f64 / n as f64);
                best = best.min((a + (b - a) * u + (c - a) * v - p).norm());
            }
        }
        best
    }

    #[test]
    fn point_triangle_regions_agree_with_sampling() {
        let (a, b, c) = (V::new(0.0, 0.0, 0.0), V::new(2.0, 0.1, 0.0), V::new(0.3, 1.5, 0.2));
        for p in [
            V::new(0.5, 0.5, 1.0),
            V::new(-1.0, -1.0, 0.3),
            V::new(3.0, 0.0, -0.2),
            V::new(1.5, 1.5, 0.5),
            V::new(0.1, 3.0, 0.0),
            V::new(1.0, -1.0, 0.1),
        ] {
            let w = point_triangle(&p, &a, &b, &c);
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12 && w.iter().all(|x| *x >= -1e-12));
            let d = (a * w[0] + b * w[1] + c * w[2] - p).norm();
            let sampled = closest_on_triangle_by_sampling(&p, &a, &b, &c);
            assert!(d <= sampled + 1e-12 && sampled - d < 1e-2, "{p:?}: {d} vs {sampled}");
        }
    }

    #[test]
    fn segments_closest_points_including_parallel() {
        let (s, t) = segment_segment(
            &V::new(0.0, 0.0, 0.0),
            &V::new(1.0, 0.0, 0.0),
            &V::new(0.5, -1.0, 1.0),
            &V::new(0.5, 1.0, 1.0),
        );
        assert!((s - 0.5).abs() < 1e-12 && (t - 0.5).abs() < 1e-12);
        let (s, t) = segment_segment(
            &V::new(0.0, 0.0, 0.0),
            &V::new(1.0, 0.0, 0.0),
            &V::new(0.2, 1.0, 0.0),
            &V::new(2.0, 1.0, 0.0),
        );
        let d = (V::new(s, 0.0, 0.0) - (V::new(0.2, 1.0, 0.0) + V::new(1.8, 0.0, 0.0) * t)).norm();
        assert!((d - 1.0).abs() < 1e-12);
    }

    #[test]
    fn distance_hessian_matches_finite_differences_in_every_region() {
        let tri = [V::new(0.0, 0.0, 0.0), V::new(2.0, 0.1, 0.0), V::new(0.3, 1.5, 0.2)];
        let pt = |x: &[V]| {
            let w = point_triangle(&x[0], &x[1], &x[2], &x[3]);
            let weights = [1.0, -w[0], -w[1], -w[2]];
            let r: V = (0..4).map(|k| x[k] * weights[k]).sum();
            (r.norm(), weights, w)
        };
        let ee = |x: &[V]| {
            let (s, t) = segment_segment(&x[0], &x[1], &x[2], &x[3]);
            let weights = [1.0 - s, s, t - 1.0, -t];
            let r: V = (0..4).map(|k| x[k] * weights[k]).sum();
            (r.norm(), weights, [s, t, 0.0])
        };
        let mut cases: Vec<(Vec<V>, bool, usize)> = Vec::new();
        // Point-triangle: interior, edge and vertex regions.
        for (p, free) in [(V::new(0.6, 0.5, 0.7), 2), (V::new(1.0, -0.8, 0.3), 1), (V::new(-0.7, -0.5, 0.4), 0)] {
            cases.push((vec![p, tri[0], tri[1], tri[2]], true, free));
        }
        // Edge-edge: crossing interiors, and one clamped at an end.
        let e = [V::new(0.0, 0.0, 0.0), V::new(1.0, 0.1, 0.0)];
        cases.push((vec![e[0], e[1], V::new(0.4, -1.0, 0.6), V::new(0.6, 1.0, 0.8)], false, 2));
        cases.push((vec![e[0], e[1], V::new(1.5, -1.0, 0.6), V::new(1.4, 1.0, 0.8)], false, 1));
        for (x, is_pt, expected_free) in cases {
            let f = |y: &[V]| if is_pt { pt(y) } else { ee(y) };
            let (_, weights, p) = f(&x);
            let free = if is_pt { point_triangle_free(&[p[0], p[1], p[2]]) } else { segment_segment_free(p[0], p[1]) };
            assert_eq!(free.len(), expected_free, "{p:?}");
            let h = distance_hessian(&x, &weights, &free).unwrap();
            let eps = 1e-5;
            for a in 0..12 {
                for b in 0..12 {
                    let at = |da: f64, db: f64| {
                        let mut y = x.clone();
                        y[a / 3][a % 3] += da;
                        y[b / 3][b % 3] += db;
                        f(&y).0
                    };
                    let fd = (at(eps, eps) - at(eps, -eps) - at(-eps, eps) + at(-eps, -eps)) / (4.0 * eps * eps);
                    assert!(
                        (fd - h[(a, b)]).abs() < 1e-4 * (1.0 + h[(a, b)].abs()),
                        "{is_pt} {p:?} ({a},{b}): {fd} vs {}",
                        h[(a, b)]
                    );
                }
            }
        }
    }

    #[test]
    fn crossing_segments_are_found() {
        let (a, b, c) = (V::new(0.0, 0.0, 0.0), V::new(1.0, 0.0, 0.0), V::new(0.0, 1.0, 0.0));
        assert!(segment_crosses_triangle(&V::new(0.2, 0.2, -1.0), &V::new(0.2, 0.2, 1.0), &a, &b, &c));
        assert!(!segment_crosses_triangle(&V::new(0.2, 0.2, 0.1), &V::new(0.2, 0.2, 1.0), &a, &b, &c));
        assert!(!segment_crosses_triangle(&V::new(0.8, 0.8, -1.0), &V::new(0.8, 0.8, 1.0), &a, &b, &c));
    }

    #[test]
    fn segment_triangle_distance_agrees_with_sampling_the_segment() {
        let (a, b, c) = (V::new(0.0, 0.0, 0.0), V::new(2.0, 0.1, 0.0), V::new(0.3, 1.5, 0.2));
        for (p, q) in [
            (V::new(0.5, 0.5, 1.0), V::new(0.6, 0.4, 2.0)),
            (V::new(-1.0, 0.5, 0.5), V::new(3.0, 0.5, 0.5)),
            (V::new(0.5, 0.5, -1.0), V::new(0.5, 0.5, 1.0)),
            (V::new(-1.0, -1.0, 0.3), V::new(-2.0, 2.0, -0.3)),
            (V::new(1.0, -0.5, -0.4), V::new(1.0, -0.5, 0.4)),
        ] {
            let d = segment_triangle(&p, &q, &a, &b, &c);
            let sampled = (0..=40)
                .map(|k| closest_on_triangle_by_sampling(&(p + (q - p) * (k as f64 / 40.0)), &a, &b, &c))
                .fold(f64::INFINITY, f64::min);
            assert!(d <= sampled + 1e-12 && sampled - d < 0.1, "{p:?} {q:?}: {d} vs {sampled}");
        }
    }
}
