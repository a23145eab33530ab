//! Intersection-free contact: an incremental-potential-contact barrier (Li et al. 2020) and
//! the continuous collision detection that bounds every step of a solver.
//!
//! Each pair of surface primitives closer than the contact distance `d^` adds
//! `kappa b(d)`, `b(d) = -(d - d^)^2 ln(d / d^)`, which is infinite at contact. Solvers never
//! accept a step further than additive CCD (Li et al. 2021) allows, so no accepted state has
//! crossing surfaces. Pairs: deformable vertex and triangle, edge and edge, rigid vertex and
//! deformable triangle, a sphere's centre and a deformable triangle (distance less the radius),
//! a deformable vertex and a plane. A body's outer wall never contacts its own lumen (solid
//! lies between), and pairs of one surface closer than `1.5 d^` at the start are left out.

use crate::distance::{point_triangle, segment_crosses_triangle, segment_segment};
use crate::elastic::HessianSink;
use nalgebra::Vector3;
use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::math::Vector as PVector;
use parry3d_f64::partitioning::{Bvh, BvhBuildStrategy};

type V = Vector3<f64>;

/// Positions `x + t dx`, read by node: CCD moves one pair's nodes without copying the rest.
#[derive(Clone, Copy)]
pub struct At<'a> {
    pub x: &'a [V],
    pub dx: Option<&'a [V]>,
    pub t: f64,
}

impl<'a> At<'a> {
    pub fn rest(x: &'a [V]) -> At<'a> {
        At { x, dx: None, t: 0.0 }
    }

    fn get(&self, i: u32) -> V {
        let i = i as usize;
        match self.dx {
            Some(dx) => self.x[i] + dx[i] * self.t,
            None => self.x[i],
        }
    }
}

/// A surface component: one closed boundary of a body, or one rigid surface.
#[derive(Clone, Copy, Debug)]
pub struct Group {
    pub body: Option<usize>,
}

/// The primitives of all contact surfaces, in global node numbering.
#[derive(Clone, Debug, Default)]
pub struct Surfaces {
    pub groups: Vec<Group>,
    pub triangles: Vec<([u32; 3], u32)>,
    /// Each node once, with its group.
    pub vertices: Vec<(u32, u32)>,
    pub edges: Vec<([u32; 2], u32)>,
    /// Sphere centre (a fixed node) and radius.
    pub spheres: Vec<(u32, f64)>,
    /// Unit normal and offset: `n . x >= c`.
    pub planes: Vec<(V, f64)>,
}

impl Surfaces {
    /// Adds a closed triangle surface as a new group; edges and vertices are derived.
    pub fn add(&mut self, triangles: &[[u32; 3]], body: Option<usize>) {
        let g = self.groups.len() as u32;
        self.groups.push(Group { body });
        let mut edges = Vec::with_capacity(triangles.len() * 3);
        let mut vertices = Vec::with_capacity(triangles.len() * 3);
        for t in triangles {
            self.triangles.push((*t, g));
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                edges.push([a.min(b), a.max(b)]);
                vertices.push(a);
            }
        }
        edges.sort_unstable();
        edges.dedup();
        vertices.sort_unstable();
        vertices.dedup();
        self.edges.extend(edges.into_iter().map(|e| (e, g)));
        self.vertices.extend(vertices.into_iter().map(|v| (v, g)));
    }
}

/// One active pair: distance `|sum_k w_k x_k| - offset`, or `n . sum_k w_k x_k - offset`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Constraint {
    pub nodes: [u32; 4],
    pub weights: [f64; 4],
    pub len: usize,
    /// Nodes before `split` are one side of the pair (the point, or the first edge).
    pub split: usize,
    pub offset: f64,
    pub normal: Option<V>,
    /// For edge-edge pairs, the mollifier threshold `eps` on `|e0 x e1|^2` (Li et al. 2020):
    /// the barrier fades out as the edges become parallel, where their closest points stop
    /// being unique and the pair's gradient would jump. Point-triangle pairs carry the contact
    /// there.
    pub mollifier: Option<f64>,
}

/// The mollifier `m(c)` and `dm/dc` with `c = |e0 x e1|^2`.
fn mollifier(c: f64, eps: f64) -> (f64, f64) {
    if c >= eps { (1.0, 0.0) } else { (-c * c / (eps * eps) + 2.0 * c / eps, -2.0 * c / (eps * eps) + 2.0 / eps) }
}

impl Constraint {
    /// The edge-edge mollifier and its gradient on the four nodes (1 and none otherwise).
    fn mollify(&self, x: &[V]) -> (f64, Option<[V; 4]>) {
        let Some(eps) = self.mollifier else { return (1.0, None) };
        let [p0, p1, q0, q1] = self.nodes.map(|n| x[n as usize]);
        let (a, b) = (p1 - p0, q1 - q0);
        let axb = a.cross(&b);
        let (m, dm) = mollifier(axb.norm_squared(), eps);
        if dm == 0.0 {
            return (m, None);
        }
        let ga = b.cross(&axb) * (2.0 * dm);
        let gb = axb.cross(&a) * (2.0 * dm);
        (m, Some([-ga, ga, -gb, gb]))
    }

    pub fn distance(&self, x: &[V]) -> (f64, V) {
        self.distance_at(&At::rest(x))
    }

    pub fn distance_at(&self, at: &At) -> (f64, V) {
        let mut r = V::zeros();
        for k in 0..self.len {
            r += at.get(self.nodes[k]) * self.weights[k];
        }
        match self.normal {
            Some(n) => (n.dot(&r) - self.offset, n),
            None => {
                let d = r.norm();
                (d - self.offset, if d > 0.0 { r / d } else { V::zeros() })
            }
        }
    }
}

/// `b(d)`, `b'(d)`, `b''(d)` for `0 < d < dhat`.
pub fn barrier(d: f64, dhat: f64) -> (f64, f64, f64) {
    if d >= dhat {
        return (0.0, 0.0, 0.0);
    }
    let (e, l) = (d - dhat, (d / dhat).ln());
    (-e * e * l, -2.0 * e * l - e * e / d, -2.0 * l - 4.0 * e / d + e * e / (d * d))
}

pub struct Contact {
    pub surfaces: Surfaces,
    pub dhat: f64,
    pub kappa: f64,
    pub self_contact: bool,
    /// Whether each global node moves (is part of a deformable body).
    deformable: Vec<bool>,
    /// Start positions, for leaving out pairs that are already close at the start.
    start: Vec<V>,
}

fn aabb(points: &[&V], margin: f64) -> Aabb {
    let mut lo = *points[0];
    let mut hi = *points[0];
    for p in &points[1..] {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    Aabb::new(
        PVector::new(lo.x - margin, lo.y - margin, lo.z - margin),
        PVector::new(hi.x + margin, hi.y + margin, hi.z + margin),
    )
}

/// Primitive boxes at `x`, or swept from `x` to `x + dx`, inflated by `margin`.
struct Boxes<'a> {
    x: &'a [V],
    end: Option<&'a [V]>,
    margin: f64,
}

impl Boxes<'_> {
    fn of(&self, nodes: &[u32]) -> Aabb {
        let mut pts: [&V; 8] = [&self.x[0]; 8];
        let mut n = 0;
        for &i in nodes {
            pts[n] = &self.x[i as usize];
            n += 1;
            if let Some(end) = self.end {
                pts[n] = &end[i as usize];
                n += 1;
            }
        }
        aabb(&pts[..n], self.margin)
    }
}

impl Contact {
    pub fn new(
        surfaces: Surfaces,
        dhat: f64,
        kappa: f64,
        self_contact: bool,
        deformable: Vec<bool>,
        start: Vec<V>,
    ) -> Contact {
        Contact { surfaces, dhat, kappa, self_contact, deformable, start }
    }

    fn moves(&self, nodes: &[u32]) -> bool {
        nodes.iter().any(|&n| self.deformable[n as usize])
    }

    /// Whether two primitives of groups `ga`, `gb` may touch.
    fn may_touch(&self, ga: u32, gb: u32, a: &[u32], b: &[u32]) -> bool {
        if a.iter().any(|n| b.contains(n)) || !(self.moves(a) || self.moves(b)) {
            return false;
        }
        if ga == gb {
            return self.self_contact;
        }
        let (ba, bb) = (self.surfaces.groups[ga as usize].body, self.surfaces.groups[gb as usize].body);
        !(ba.is_some() && ba == bb)
    }

    fn point_triangle_constraint(at: &At, p: u32, t: [u32; 3], offset: f64) -> Constraint {
        let [a, b, c] = t.map(|i| at.get(i));
        let w = point_triangle(&at.get(p), &a, &b, &c);
        Constraint {
            nodes: [p, t[0], t[1], t[2]],
            weights: [1.0, -w[0], -w[1], -w[2]],
            len: 4,
            split: 1,
            offset,
            normal: None,
            mollifier: None,
        }
    }

    fn edge_edge_constraint(&self, at: &At, e: [u32; 2], f: [u32; 2]) -> Constraint {
        let [p0, p1] = e.map(|i| at.get(i));
        let [q0, q1] = f.map(|i| at.get(i));
        let (s, t) = segment_segment(&p0, &p1, &q0, &q1);
        let rest = |n: [u32; 2]| (self.start[n[1] as usize] - self.start[n[0] as usize]).norm_squared();
        Constraint {
            nodes: [e[0], e[1], f[0], f[1]],
            weights: [1.0 - s, s, t - 1.0, -t],
            len: 4,
            split: 2,
            offset: 0.0,
            normal: None,
            mollifier: Some(1e-3 * rest(e) * rest(f)),
        }
    }

    /// Same-group pairs closer than 1.5 contact distances at the start are neighbours on the
    /// surface, not contacts: a margin, so that a small strain does not make them touch.
    fn close_at_start(&self, ga: u32, gb: u32, c: &dyn Fn(&At) -> Constraint) -> bool {
        let start = At::rest(&self.start);
        ga == gb && c(&start).distance_at(&start).0 < 1.5 * self.dhat
    }

    /// Visits every pair of primitives whose boxes overlap; `f` gets a constraint builder.
    fn for_each_pair(&self, boxes: &Boxes, mut f: impl FnMut(&dyn Fn(&At) -> Constraint, u32, u32)) {
        let s = &self.surfaces;
        let tri_boxes: Vec<Aabb> = s.triangles.iter().map(|(t, _)| boxes.of(t)).collect();
        if !tri_boxes.is_empty() {
            let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &tri_boxes);
            for &(p, gp) in &s.vertices {
                let query = boxes.of(&[p]);
                for ti in bvh.intersect_aabb(&query) {
                    let (t, gt) = s.triangles[ti as usize];
                    if self.may_touch(gp, gt, &[p], &t) {
                        f(&|at: &At| Self::point_triangle_constraint(at, p, t, 0.0), gp, gt);
                    }
                }
            }
            for &(center, radius) in &s.spheres {
                let mut query = boxes.of(&[center]);
                query.mins -= PVector::splat(radius);
                query.maxs += PVector::splat(radius);
                for ti in bvh.intersect_aabb(&query) {
                    let (t, gt) = s.triangles[ti as usize];
                    if self.moves(&t) {
                        f(&|at: &At| Self::point_triangle_constraint(at, center, t, radius), u32::MAX, gt);
                    }
                }
            }
        }
        let edge_boxes: Vec<Aabb> = s.edges.iter().map(|(e, _)| boxes.of(e)).collect();
        if !edge_boxes.is_empty() {
            let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &edge_boxes);
            for (i, &(e, ge)) in s.edges.iter().enumerate() {
                if !self.moves(&e) {
                    continue;
                }
                for j in bvh.intersect_aabb(&edge_boxes[i]) {
                    let (g, gg) = s.edges[j as usize];
                    // Each moving pair once: from its lower index, or from the moving edge.
                    if (j as usize > i || !self.moves(&g)) && self.may_touch(ge, gg, &e, &g) {
                        f(&|at: &At| self.edge_edge_constraint(at, e, g), ge, gg);
                    }
                }
            }
        }
    }

    /// The pairs within the contact distance at `x`, each once.
    pub fn constraints(&self, x: &[V]) -> Vec<Constraint> {
        let mut out = Vec::new();
        let boxes = Boxes { x, end: None, margin: self.dhat };
        let at = At::rest(x);
        self.for_each_pair(&boxes, |build, ga, gb| {
            let c = build(&at);
            if c.distance(x).0 < self.dhat && !self.close_at_start(ga, gb, build) {
                out.push(c);
            }
        });
        for &(n, c) in &self.surfaces.planes {
            for &(v, _) in &self.surfaces.vertices {
                if self.deformable[v as usize] && n.dot(&x[v as usize]) - c < self.dhat {
                    out.push(Constraint {
                        nodes: [v, 0, 0, 0],
                        weights: [1.0, 0.0, 0.0, 0.0],
                        len: 1,
                        split: 1,
                        offset: c,
                        normal: Some(n),
                        mollifier: None,
                    });
                }
            }
        }
        // No merging of pairs that degenerate to the same feature (a vertex above an edge
        // counts once per triangle): merging only some of them, as degeneracy comes and
        // goes, makes the energy jump. Each primitive pair's distance is continuous.
        out
    }

    /// Barrier energy; infinite if any pair touches or crosses.
    pub fn energy(&self, constraints: &[Constraint], x: &[V]) -> f64 {
        let mut e = 0.0;
        for c in constraints {
            let (d, _) = c.distance(x);
            if d <= 0.0 {
                return f64::INFINITY;
            }
            e += self.kappa * barrier(d, self.dhat).0 * c.mollify(x).0;
        }
        e
    }

    pub fn add_gradient(&self, constraints: &[Constraint], x: &[V], gradient: &mut [V]) {
        for c in constraints {
            let (d, u) = c.distance(x);
            let (b, db, _) = barrier(d, self.dhat);
            let (m, dm) = c.mollify(x);
            for k in 0..c.len {
                gradient[c.nodes[k] as usize] += u * (self.kappa * m * db * c.weights[k]);
            }
            if let Some(dm) = dm {
                for k in 0..4 {
                    gradient[c.nodes[k] as usize] += dm[k] * (self.kappa * b);
                }
            }
        }
    }

    /// `kappa b''(d) grad d grad d^T`: the barrier's curvature along the contact normal. The
    /// dropped term `b'(d) hess d` is negative semi-definite along the sliding directions
    /// (b' < 0) and would be removed by the PSD projection.
    pub fn add_hessian(&self, constraints: &[Constraint], x: &[V], sink: &mut dyn HessianSink) {
        for c in constraints {
            let (d, u) = c.distance(x);
            let ddb = self.kappa * barrier(d, self.dhat).2 * c.mollify(x).0;
            let uu = u * u.transpose() * ddb;
            for k in 0..c.len {
                for l in 0..c.len {
                    let (a, b) = (c.nodes[k] as usize, c.nodes[l] as usize);
                    if a < b || (a == b && k == l) {
                        sink.add(a, b, &(uu * (c.weights[k] * c.weights[l])));
                    }
                }
            }
        }
    }

    pub fn node_pairs(constraints: &[Constraint], out: &mut Vec<(u32, u32)>) {
        for c in constraints {
            for k in 0..c.len {
                for l in 0..c.len {
                    let (a, b) = (c.nodes[k], c.nodes[l]);
                    if a < b {
                        out.push((a, b));
                    }
                }
            }
        }
    }

    /// The largest fraction of the step `dx` (at most 1) that keeps every pair apart, with
    /// each gap shrinking to no less than a tenth of what it was (additive CCD).
    pub fn max_step(&self, x: &[V], dx: &[V]) -> f64 {
        let end: Vec<V> = x.iter().zip(dx).map(|(a, b)| a + b).collect();
        let boxes = Boxes { x, end: Some(&end), margin: 1e-9 * (1.0 + self.dhat) };
        let mut t_max = 1.0f64;
        self.for_each_pair(&boxes, |build, ga, gb| {
            if !self.close_at_start(ga, gb, build) {
                t_max = t_max.min(additive_ccd(build, x, dx, t_max));
            }
        });
        for &(n, c) in &self.surfaces.planes {
            for &(v, _) in &self.surfaces.vertices {
                let (d, rate) = (n.dot(&x[v as usize]) - c, n.dot(&dx[v as usize]));
                if self.deformable[v as usize] && rate < 0.0 {
                    t_max = t_max.min(0.9 * d / -rate);
                }
            }
        }
        t_max.max(0.0)
    }

    /// Counts crossings at `x`: edges through triangles, vertices inside spheres or beyond
    /// planes, among pairs that contact applies to.
    pub fn intersections(&self, x: &[V]) -> usize {
        let s = &self.surfaces;
        let mut count = 0;
        let tri_boxes: Vec<Aabb> = s.triangles.iter().map(|(t, _)| aabb(&t.map(|i| &x[i as usize]), 0.0)).collect();
        if !tri_boxes.is_empty() {
            let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &tri_boxes);
            for &(e, ge) in &s.edges {
                let query = aabb(&e.map(|i| &x[i as usize]), 0.0);
                for ti in bvh.intersect_aabb(&query) {
                    let (t, gt) = s.triangles[ti as usize];
                    if self.may_touch(ge, gt, &e, &t) {
                        let [a, b, c] = t.map(|i| &x[i as usize]);
                        if segment_crosses_triangle(&x[e[0] as usize], &x[e[1] as usize], a, b, c) {
                            count += 1;
                        }
                    }
                }
            }
            for &(center, radius) in &s.spheres {
                for &(v, _) in &s.vertices {
                    if self.deformable[v as usize] && (x[v as usize] - x[center as usize]).norm() < radius {
                        count += 1;
                    }
                }
            }
        }
        for &(n, c) in &s.planes {
            count +=
                s.vertices.iter().filter(|(v, _)| self.deformable[*v as usize] && n.dot(&x[*v as usize]) < c).count();
        }
        count
    }
}

/// Conservative advancement: the pair's gap shrinks at most at the rate `l_p`, the largest
/// relative speed of its two sides, so advancing by a fraction of `gap / l_p` never crosses.
/// Returns the time (at most `t_limit`) at which the gap is down to a tenth.
fn additive_ccd(build: &dyn Fn(&At) -> Constraint, x: &[V], dx: &[V], t_limit: f64) -> f64 {
    let at = |t: f64| At { x, dx: Some(dx), t };
    let c0 = build(&at(0.0));
    let nodes = &c0.nodes[..c0.len];
    let mean = nodes.iter().map(|&n| dx[n as usize]).sum::<V>() / c0.len as f64;
    let (mut side_a, mut side_b) = (0.0f64, 0.0f64);
    let split = c0.split;
    for (k, &n) in nodes.iter().enumerate() {
        let speed = (dx[n as usize] - mean).norm();
        if k < split { side_a = side_a.max(speed) } else { side_b = side_b.max(speed) }
    }
    let lp = side_a + side_b;
    let d0 = c0.distance_at(&at(0.0)).0;
    if lp <= 0.0 {
        return t_limit;
    }
    if d0 <= 0.0 {
        return 0.0;
    }
    let mut t = 0.0;
    let mut d = d0;
    for _ in 0..1000 {
        let step = 0.9 * (d - 0.1 * d0) / lp;
        if t + step >= t_limit {
            return t_limit;
        }
        if step <= 1e-9 * t_limit {
            return t;
        }
        t += step;
        let here = at(t);
        d = build(&here).distance_at(&here).0;
        if d <= 0.2 * d0 {
            return t;
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn barrier_derivatives_are_consistent() {
        let dhat = 0.5;
        for d in [0.01, 0.1, 0.3, 0.49] {
            let (b, db, ddb) = barrier(d, dhat);
            let h = 1e-7;
            let (bp, dbp, _) = barrier(d + h, dhat);
            let (bm, dbm, _) = barrier(d - h, dhat);
            assert!(b > 0.0 && db < 0.0 && ddb > 0.0);
            assert!(((bp - bm) / (2.0 * h) - db).abs() < 1e-6 * db.abs().max(1.0));
            assert!(((dbp - dbm) / (2.0 * h) - ddb).abs() < 1e-5 * ddb.abs().max(1.0));
        }
        assert_eq!(barrier(0.6, dhat), (0.0, 0.0, 0.0));
    }
}
