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

use crate::distance::{
    Matrix12, distance_hessian, point_triangle, point_triangle_free, segment_crosses_triangle, segment_segment,
    segment_segment_free,
};
use crate::elastic::{Curvature, HessianSink};
use nalgebra::Vector3;
use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::math::Vector as PVector;
use parry3d_f64::partitioning::{Bvh, BvhBuildStrategy, BvhWorkspace};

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

    /// The free directions of the closest points' weights (see `distance_hessian`).
    fn free_directions(&self) -> Vec<[f64; 4]> {
        match (self.normal, self.split) {
            (Some(_), _) => Vec::new(),
            (None, 1) => point_triangle_free(&[-self.weights[1], -self.weights[2], -self.weights[3]]),
            (None, _) => segment_segment_free(self.weights[1], -self.weights[3]),
        }
    }

    /// The edge-edge mollifier's gradient and Hessian over the four nodes, with `m` itself;
    /// `None` where it is constant (1).
    fn mollifier_derivatives(&self, x: &[V]) -> Option<(f64, nalgebra::SVector<f64, 12>, Matrix12)> {
        let eps = self.mollifier?;
        let [p0, p1, q0, q1] = self.nodes.map(|n| x[n as usize]);
        let (a, b) = (p1 - p0, q1 - q0);
        let c = a.cross(&b).norm_squared();
        if c >= eps {
            return None;
        }
        let (m, dm) = mollifier(c, eps);
        let ddm = -2.0 / (eps * eps);
        let ab = a.dot(&b);
        let grads = [(a * b.norm_squared() - b * ab) * 2.0, (b * a.norm_squared() - a * ab) * 2.0];
        let identity = nalgebra::Matrix3::<f64>::identity();
        let caa = (identity * b.norm_squared() - b * b.transpose()) * 2.0;
        let cbb = (identity * a.norm_squared() - a * a.transpose()) * 2.0;
        let cab = a * b.transpose() * 4.0 - b * a.transpose() * 2.0 - identity * (2.0 * ab);
        let side = |k: usize| (if k % 2 == 0 { -1.0 } else { 1.0 }, k / 2);
        let mut g = nalgebra::SVector::<f64, 12>::zeros();
        let mut h = Matrix12::zeros();
        for k in 0..4 {
            let (sk, ek) = side(k);
            g.fixed_rows_mut::<3>(3 * k).copy_from(&(grads[ek] * sk));
            for l in 0..4 {
                let (sl, el) = side(l);
                let block = match (ek, el) {
                    (0, 0) => caa,
                    (1, 1) => cbb,
                    (0, _) => cab,
                    _ => cab.transpose(),
                };
                h.fixed_view_mut::<3, 3>(3 * k, 3 * l).copy_from(&(block * (sk * sl)));
            }
        }
        // m(c(x)): grad m = m' grad c, hess m = m'' grad c grad c^T + m' hess c.
        Some((m, g * dm, g * g.transpose() * ddm + h * dm))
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

/// Two surface primitives that may touch.
#[derive(Clone, Copy, Debug)]
enum Pair {
    /// A vertex, or a sphere's centre (`offset` its radius), and a triangle.
    PointTriangle {
        p: u32,
        t: [u32; 3],
        offset: f64,
    },
    EdgeEdge {
        e: [u32; 2],
        f: [u32; 2],
    },
}

/// The broad phase's result for one state or one straight path between two states.
pub struct Candidates {
    pairs: Vec<Pair>,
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
    /// Indices of the triangles, edges and vertices with a deformable node, and of the
    /// others, with the others' trees (their boxes grown by the margin).
    moving_triangles: Vec<u32>,
    rigid_triangles: Vec<u32>,
    moving_edges: Vec<u32>,
    rigid_edges: Vec<u32>,
    moving_vertices: Vec<u32>,
    rigid_vertices: Vec<u32>,
    rigid_triangle_tree: Option<Bvh>,
    rigid_edge_tree: Option<Bvh>,
    rigid_vertex_tree: Option<Bvh>,
    /// Same-group pairs close at the start (see `close_at_start`), sorted: point-triangle as
    /// `[p, t0, t1, t2]`, edge-edge as `[e0, e1, f0, f1]`.
    neighbours: (Vec<[u32; 4]>, Vec<[u32; 4]>),
}

/// A tree over the boxes of the primitives `ids` (none for none).
fn tree(ids: &[u32], of: &dyn Fn(u32) -> Aabb) -> Option<Bvh> {
    let leaves: Vec<Aabb> = ids.iter().map(|&i| of(i)).collect();
    (!leaves.is_empty()).then(|| Bvh::from_leaves(BvhBuildStrategy::Binned, &leaves))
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
        let moves = |nodes: &[u32]| nodes.iter().any(|&n| deformable[n as usize]);
        let split = |moving: Vec<bool>| -> (Vec<u32>, Vec<u32>) {
            let (a, b): (Vec<u32>, Vec<u32>) = (0..moving.len() as u32).partition(|&i| moving[i as usize]);
            (a, b)
        };
        let (moving_triangles, rigid_triangles) = split(surfaces.triangles.iter().map(|(t, _)| moves(t)).collect());
        let (moving_edges, rigid_edges) = split(surfaces.edges.iter().map(|(e, _)| moves(e)).collect());
        let (moving_vertices, rigid_vertices) = split(surfaces.vertices.iter().map(|(v, _)| moves(&[*v])).collect());
        let boxes = Boxes { x: &start, end: None, margin: Self::margin(dhat) };
        let rigid_triangle_tree = tree(&rigid_triangles, &|i| boxes.of(&surfaces.triangles[i as usize].0));
        let rigid_edge_tree = tree(&rigid_edges, &|i| boxes.of(&surfaces.edges[i as usize].0));
        let rigid_vertex_tree = tree(&rigid_vertices, &|i| boxes.of(&[surfaces.vertices[i as usize].0]));
        let mut contact = Contact {
            surfaces,
            dhat,
            kappa,
            self_contact,
            deformable,
            start,
            moving_triangles,
            rigid_triangles,
            moving_edges,
            rigid_edges,
            moving_vertices,
            rigid_vertices,
            rigid_triangle_tree,
            rigid_edge_tree,
            rigid_vertex_tree,
            neighbours: (Vec::new(), Vec::new()),
        };
        contact.neighbours = contact.find_neighbours();
        contact
    }

    /// The same-group pairs closer than 1.5 contact distances at the start, found once: the
    /// broad phase meets them again at every step (neighbours on a fine surface mesh), and
    /// measuring their rest distance each time cost a tenth of the contact work.
    fn find_neighbours(&self) -> (Vec<[u32; 4]>, Vec<[u32; 4]>) {
        let start = At::rest(&self.start);
        // Boxes grown by 0.75 d^ overlap whenever their primitives are within 1.5 d^.
        let boxes = Boxes { x: &self.start, end: None, margin: 0.75 * self.dhat * (1.0 + 1e-9) };
        let (mut point_triangle, mut edge_edge) = (Vec::new(), Vec::new());
        for (pair, ga, gb) in self.pairs_unfiltered(&boxes) {
            if ga == gb && self.build(&pair, &start).distance_at(&start).0 < 1.5 * self.dhat {
                match pair {
                    Pair::PointTriangle { p, t, .. } => point_triangle.push([p, t[0], t[1], t[2]]),
                    Pair::EdgeEdge { e, f } => edge_edge.push([e[0], e[1], f[0], f[1]]),
                }
            }
        }
        point_triangle.sort_unstable();
        edge_edge.sort_unstable();
        (point_triangle, edge_edge)
    }

    /// Two boxes each grown by half the contact distance overlap whenever their primitives
    /// come closer than it.
    fn margin(dhat: f64) -> f64 {
        0.5 * dhat * (1.0 + 1e-9)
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
    fn close_at_start(&self, ga: u32, gb: u32, pair: &Pair) -> bool {
        ga == gb
            && match *pair {
                Pair::PointTriangle { p, t, .. } => self.neighbours.0.binary_search(&[p, t[0], t[1], t[2]]).is_ok(),
                Pair::EdgeEdge { e, f } => self.neighbours.1.binary_search(&[e[0], e[1], f[0], f[1]]).is_ok(),
            }
    }

    fn build(&self, pair: &Pair, at: &At) -> Constraint {
        match *pair {
            Pair::PointTriangle { p, t, offset } => Self::point_triangle_constraint(at, p, t, offset),
            Pair::EdgeEdge { e, f } => self.edge_edge_constraint(at, e, f),
        }
    }

    /// The primitive pairs whose boxes overlap, less those contact leaves out: trees of
    /// vertices, triangles and edges traversed against each other. Rigid primitives never
    /// move: their trees are built once, and rigid-rigid pairs are never looked at.
    fn pairs(&self, boxes: &Boxes) -> Vec<Pair> {
        let mut pairs = self.pairs_unfiltered(boxes);
        pairs.retain(|(pair, ga, gb)| !self.close_at_start(*ga, *gb, pair));
        pairs.into_iter().map(|(pair, _, _)| pair).collect()
    }

    /// `pairs` with the primitives' groups, neighbours included.
    fn pairs_unfiltered(&self, boxes: &Boxes) -> Vec<(Pair, u32, u32)> {
        let s = &self.surfaces;
        let mut out = Vec::new();
        let mut keep = |pair: Pair, ga: u32, gb: u32| out.push((pair, ga, gb));
        let overlap = |a: &parry3d_f64::partitioning::BvhNode, b: &parry3d_f64::partitioning::BvhNode| a.intersects(b);
        let vertex_tree = tree(&self.moving_vertices, &|i| boxes.of(&[s.vertices[i as usize].0]));
        let triangle_tree = tree(&self.moving_triangles, &|i| boxes.of(&s.triangles[i as usize].0));
        let edge_tree = tree(&self.moving_edges, &|i| boxes.of(&s.edges[i as usize].0));
        let mut point_triangle = |vertices: (&Option<Bvh>, &[u32]), triangles: (&Option<Bvh>, &[u32])| {
            let (Some(vt), Some(tt)) = (vertices.0, triangles.0) else { return };
            for (i, j) in vt.leaf_pairs(tt, overlap) {
                let (p, gp) = s.vertices[vertices.1[i as usize] as usize];
                let (t, gt) = s.triangles[triangles.1[j as usize] as usize];
                if self.may_touch(gp, gt, &[p], &t) {
                    keep(Pair::PointTriangle { p, t, offset: 0.0 }, gp, gt);
                }
            }
        };
        let moving_vertices = (&vertex_tree, self.moving_vertices.as_slice());
        let moving_triangles = (&triangle_tree, self.moving_triangles.as_slice());
        point_triangle(moving_vertices, moving_triangles);
        point_triangle(moving_vertices, (&self.rigid_triangle_tree, &self.rigid_triangles));
        point_triangle((&self.rigid_vertex_tree, &self.rigid_vertices), moving_triangles);
        if let Some(tt) = &triangle_tree {
            for &(center, radius) in &s.spheres {
                let mut query = boxes.of(&[center]);
                query.mins -= PVector::splat(radius);
                query.maxs += PVector::splat(radius);
                for k in tt.intersect_aabb(&query) {
                    let (t, gt) = s.triangles[self.moving_triangles[k as usize] as usize];
                    keep(Pair::PointTriangle { p: center, t, offset: radius }, u32::MAX, gt);
                }
            }
        }
        if let Some(et) = &edge_tree {
            let mut edge_edge = |i: u32, j: u32, other: &[u32]| {
                let (e, ge) = s.edges[self.moving_edges[i as usize] as usize];
                let (f, gf) = s.edges[other[j as usize] as usize];
                if self.may_touch(ge, gf, &e, &f) {
                    keep(Pair::EdgeEdge { e, f }, ge, gf);
                }
            };
            // A tree against itself: each overlapping pair of leaves once.
            et.traverse_bvtt_single_tree::<false>(&mut BvhWorkspace::default(), &mut |i, j| {
                edge_edge(i.min(j), i.max(j), &self.moving_edges)
            });
            if let Some(rt) = &self.rigid_edge_tree {
                for (i, j) in et.leaf_pairs(rt, overlap) {
                    edge_edge(i, j, &self.rigid_edges);
                }
            }
        }
        out
    }

    /// The pairs that can come within the contact distance anywhere on the straight path
    /// from `x` to `x + dx` (with `dx` none: at `x`). A solver finds them once per step and
    /// reads every trial state of its line search, and the next state's pairs, from them.
    pub fn candidates(&self, x: &[V], dx: Option<&[V]>) -> Candidates {
        let end: Option<Vec<V>> = dx.map(|dx| x.iter().zip(dx).map(|(a, b)| a + b).collect());
        let boxes = Boxes { x, end: end.as_deref(), margin: Self::margin(self.dhat) };
        Candidates { pairs: self.pairs(&boxes) }
    }

    /// The pairs within the contact distance at `x`, each once.
    pub fn constraints(&self, x: &[V]) -> Vec<Constraint> {
        self.constraints_among(&self.candidates(x, None), x)
    }

    /// The pairs of `candidates` within the contact distance at `x`, with the planes' pairs.
    pub fn constraints_among(&self, candidates: &Candidates, x: &[V]) -> Vec<Constraint> {
        let at = At::rest(x);
        let mut out: Vec<Constraint> =
            candidates.pairs.iter().map(|pair| self.build(pair, &at)).filter(|c| c.distance(x).0 < self.dhat).collect();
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

    /// The barrier energy at `x` of the pairs of `after` that are not in `before`: what a
    /// step brought into the band, which a model made from `before` could not foresee (the
    /// barrier and its first two derivatives vanish at the band's edge).
    pub fn energy_entering(&self, before: &[Constraint], after: &[Constraint], x: &[V]) -> f64 {
        // The offset tells apart the pairs of one vertex with different planes.
        let key = |c: &Constraint| (c.nodes, c.len, c.offset.to_bits());
        let mut known: Vec<([u32; 4], usize, u64)> = before.iter().map(key).collect();
        known.sort_unstable();
        let entering: Vec<Constraint> =
            after.iter().filter(|c| known.binary_search(&key(c)).is_err()).copied().collect();
        self.energy(&entering, x)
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

    /// Projected: `kappa b''(d) grad d grad d^T`, the barrier's curvature along the contact
    /// normal, PSD as it stands (a per-pair eigen-projection of the full Hessian would cost
    /// more than the rest of the assembly). Exact: the full Hessian of `kappa b(d) m`,
    /// including `b'(d) hess d`, the turning of the contact force with the surfaces.
    pub fn add_hessian(&self, constraints: &[Constraint], x: &[V], sink: &mut dyn HessianSink, curvature: Curvature) {
        for c in constraints {
            let (d, u) = c.distance(x);
            let (b, db, ddb) = barrier(d, self.dhat);
            let mut g = nalgebra::SVector::<f64, 12>::zeros();
            for k in 0..c.len {
                g.fixed_rows_mut::<3>(3 * k).copy_from(&(u * c.weights[k]));
            }
            let projected = || g * g.transpose() * (self.kappa * ddb * c.mollify(x).0);
            let exact = || {
                let local: Vec<V> = c.nodes[..c.len].iter().map(|&n| x[n as usize]).collect();
                let hd = match c.normal {
                    Some(_) => Matrix12::zeros(),
                    None => distance_hessian(&local, &c.weights[..c.len], &c.free_directions())
                        .unwrap_or_else(Matrix12::zeros),
                };
                let barrier_hessian = (g * g.transpose() * ddb + hd * db) * self.kappa;
                match c.mollifier_derivatives(x) {
                    None => barrier_hessian,
                    Some((m, gm, hm)) => {
                        barrier_hessian * m
                            + (g * gm.transpose() + gm * g.transpose()) * (self.kappa * db)
                            + hm * (self.kappa * b)
                    }
                }
            };
            let (h, second) = match curvature {
                Curvature::Projected => (projected(), None),
                Curvature::Exact => (exact(), None),
                Curvature::Both => (exact(), Some(projected())),
            };
            for k in 0..c.len {
                for l in 0..c.len {
                    let (a, b) = (c.nodes[k] as usize, c.nodes[l] as usize);
                    if a < b || (a == b && k == l) {
                        let block = h.fixed_view::<3, 3>(3 * k, 3 * l).into_owned();
                        let projected = second.map(|p| p.fixed_view::<3, 3>(3 * k, 3 * l).into_owned());
                        sink.add_both(a, b, &block, projected.as_ref());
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
        self.max_step_among(&self.candidates(x, Some(dx)), x, dx)
    }

    /// `max_step` over pairs found for the path from `x` to `x + dx` (or a longer one).
    pub fn max_step_among(&self, candidates: &Candidates, x: &[V], dx: &[V]) -> f64 {
        let mut t_max = 1.0f64;
        for pair in &candidates.pairs {
            t_max = t_max.min(additive_ccd(&|at: &At| self.build(pair, at), x, dx, t_max));
        }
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

    /// A deformable square, a deformable tetrahedron's surface hovering over it (one vertex
    /// over the interior, two over an edge, one edge nearly parallel to the square's edge so
    /// that the mollifier acts), and a rigid sphere under the square.
    fn scene() -> (Contact, Vec<V>) {
        let x = vec![
            V::new(0.0, 0.0, 0.0),
            V::new(2.0, 0.0, 0.0),
            V::new(2.0, 2.0, 0.0),
            V::new(0.0, 2.0, 0.0),
            V::new(0.08, 0.6, 0.3),
            V::new(1.4, 0.9, 0.35),
            V::new(0.1, 1.5, 0.32),
            V::new(0.6, 1.0, 1.2),
            V::new(1.2, 0.8, -0.9),
        ];
        let mut s = Surfaces::default();
        s.add(&[[0, 1, 2], [0, 2, 3]], Some(0));
        s.add(&[[4, 5, 6], [4, 7, 5], [5, 7, 6], [6, 7, 4]], Some(1));
        s.spheres.push((8, 0.6));
        let deformable = (0..x.len()).map(|i| i < 8).collect();
        (Contact::new(s, 0.5, 3.0, false, deformable, x.clone()), x)
    }

    struct Dense(std::collections::BTreeMap<(usize, usize), nalgebra::Matrix3<f64>>);

    impl HessianSink for Dense {
        fn add(&mut self, a: usize, b: usize, m: &nalgebra::Matrix3<f64>) {
            *self.0.entry((a, b)).or_insert_with(nalgebra::Matrix3::zeros) += m;
        }
    }

    #[test]
    fn exact_pair_hessian_matches_finite_differences() {
        let (contact, x) = scene();
        let constraints = contact.constraints(&x);
        assert!(constraints.iter().any(|c| c.split == 1 && c.free_directions().len() == 2), "interior pair");
        assert!(constraints.iter().any(|c| c.split == 1 && c.free_directions().len() == 1), "edge pair");
        assert!(constraints.iter().any(|c| c.offset > 0.0), "sphere pair");
        assert!(constraints.iter().any(|c| c.mollifier_derivatives(&x).is_some()), "mollified pair");
        let mut dense = Dense(Default::default());
        contact.add_hessian(&constraints, &x, &mut dense, Curvature::Exact);
        let gradient = |y: &[V]| {
            let mut g = vec![V::zeros(); y.len()];
            contact.add_gradient(&contact.constraints(y), y, &mut g);
            g
        };
        let h = 1e-6;
        for n in 0..8 {
            for c in 0..3 {
                let (mut xp, mut xm) = (x.clone(), x.clone());
                xp[n][c] += h;
                xm[n][c] -= h;
                let (gp, gm) = (gradient(&xp), gradient(&xm));
                for m in 0..8 {
                    let fd = (gp[m] - gm[m]) / (2.0 * h);
                    let block = if m <= n {
                        dense.0.get(&(m, n)).map(|b| b.column(c).into_owned())
                    } else {
                        dense.0.get(&(n, m)).map(|b| b.row(c).transpose())
                    }
                    .unwrap_or_else(V::zeros);
                    assert!((fd - block).norm() < 1e-5 * (1.0 + fd.norm()), "({m},{n},{c}): {fd} vs {block}");
                }
            }
        }
    }

    #[test]
    fn pairs_found_for_a_path_serve_every_state_on_it() {
        let (contact, x) = scene();
        let dx: Vec<V> = (0..x.len())
            .map(|i| if (4..8).contains(&i) { V::new(0.3, -0.2, -0.25 + 0.01 * i as f64) } else { V::zeros() })
            .collect();
        let candidates = contact.candidates(&x, Some(&dx));
        let key = |c: &Constraint| (c.nodes, c.len);
        for t in [0.0, 0.3, 0.7, 1.0] {
            let y: Vec<V> = x.iter().zip(&dx).map(|(a, b)| a + b * t).collect();
            let mut direct: Vec<_> = contact.constraints(&y).iter().map(key).collect();
            let mut reused: Vec<_> = contact.constraints_among(&candidates, &y).iter().map(key).collect();
            direct.sort();
            reused.sort();
            assert!(!direct.is_empty());
            assert_eq!(direct, reused, "t = {t}");
        }
        assert_eq!(contact.max_step_among(&candidates, &x, &dx), contact.max_step(&x, &dx));
    }

    #[test]
    fn the_energy_entering_is_that_of_the_pairs_a_step_brought_into_the_band() {
        let (contact, x) = scene();
        // The tetrahedron's top vertex lowered into the band; the pairs at `x` stay in it.
        let mut y = x.clone();
        y[7].z = 0.45;
        let (before, after) = (contact.constraints(&x), contact.constraints(&y));
        let known = |c: &Constraint| before.iter().any(|b| (b.nodes, b.len, b.offset) == (c.nodes, c.len, c.offset));
        let new: Vec<Constraint> = after.iter().filter(|c| !known(c)).copied().collect();
        assert!(!new.is_empty() && new.len() < after.len(), "{} of {} new", new.len(), after.len());
        let entering = contact.energy_entering(&before, &after, &y);
        assert!(entering > 0.0);
        assert_eq!(entering, contact.energy(&new, &y));
        assert_eq!(contact.energy_entering(&after, &after, &y), 0.0);
    }
}
