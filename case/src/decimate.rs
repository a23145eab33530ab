//! Quadric edge-collapse decimation (Garland and Heckbert), as MeshLab's filter the study
//! used: a label's surface comes out of `isosurface` with tens of thousands of triangles,
//! and the simulation wants the study's resolution (~1,350 vertices for the vagina-uterus).
//!
//! A collapse is refused when it would make the surface non-manifold (the link condition),
//! turn a triangle over, or create a sliver worse than the ones it replaces, so the output
//! stays a closed manifold surface fit for meshing.

use crate::surface::TriSurface;
use dary_heap::QuaternaryHeap;
use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use std::cmp::Ordering;
use std::collections::HashSet;

/// Collapses edges, cheapest first, until at most `target` vertices remain or no collapse
/// is allowed. A collapse whose quadric error, per unit of the area it stands for, exceeds
/// `max_error`^2 (a root-mean-square distance from the original surface, mm) is not
/// allowed: a thin wall's two sides must each stay close to where they were, or they cross.
pub fn decimate(surface: &TriSurface, target: usize, max_error: f64) -> TriSurface {
    let mut m = Work::new(surface);
    let mut first = Vec::new();
    for (a, around) in m.faces_of.iter().enumerate() {
        for &f in around {
            for &b in &m.faces[f as usize] {
                // Each edge once (from its lower end, and from one of its two triangles).
                if (b as usize) > a && runs(&m.faces[f as usize], a as u32, b) {
                    first.push(m.entry(a as u32, b));
                }
            }
        }
    }
    let mut heap = Queue::new(first);
    let mut alive = surface.vertices.len();
    // Edges refused at their turn, by vertex: retried once a collapse changes that
    // vertex's neighbourhood.
    let mut refused: Vec<Vec<u32>> = vec![Vec::new(); surface.vertices.len()];
    let mut waiting: HashSet<(u32, u32)> = HashSet::new();
    while alive > target.max(4) {
        let Some(c) = heap.pop() else { break };
        if m.stamp[c.a as usize] != c.stamp_a
            || m.stamp[c.b as usize] != c.stamp_b
            || !m.alive[c.b as usize]
            || !m.alive[c.a as usize]
        {
            continue;
        }
        let area = m.area[c.a as usize] + m.area[c.b as usize];
        if c.cost > max_error * max_error * area {
            // Quadrics only grow: this edge will never be cheap enough.
            continue;
        }
        if !m.collapse(c.a, c.b, m.best(c.a, c.b).1) {
            if waiting.insert((c.a, c.b)) {
                refused[c.a as usize].push(c.b);
                refused[c.b as usize].push(c.a);
            }
            continue;
        }
        alive -= 1;
        // Costs changed only along the merged vertex's edges; the neighbours' refused
        // edges may now be allowed.
        let mut ring = std::mem::take(&mut m.ring);
        m.neighbours_into(c.a, &mut ring);
        for &u in &ring {
            m.push(&mut heap, c.a.min(u), c.a.max(u));
        }
        for &v in ring.iter().chain(&[c.a, c.b]) {
            for u in std::mem::take(&mut refused[v as usize]) {
                let edge = (v.min(u), v.max(u));
                if waiting.remove(&edge) && m.alive[u as usize] && m.alive[v as usize] && u != c.a && v != c.a {
                    m.push(&mut heap, edge.0, edge.1);
                }
            }
        }
        m.ring = ring;
    }
    m.finish()
}

/// Improves the triangles' shapes without moving the surface: edge flips towards the
/// Delaunay criterion where the two triangles are nearly coplanar, and tangential
/// relaxation (each vertex towards its neighbours' centroid, within its tangent plane).
/// Decimation leaves slivers that Gmsh would otherwise turn into flat tetrahedra.
pub fn improve(surface: &mut TriSurface, rounds: usize) {
    let before = surface.clone();
    improve_with(surface, rounds, false);
    // Where the surface folds sharply (the canal opening into the vaginal lumen), a
    // vertex's averaged tangent plane is no tangent plane, and relaxing in it can pull the
    // surface through itself. Then again, with such vertices held.
    if !crate::separate::self_crossings(surface).is_empty() {
        *surface = before;
        improve_with(surface, rounds, true);
    }
}

fn improve_with(surface: &mut TriSurface, rounds: usize, hold_creases: bool) {
    for _ in 0..rounds {
        flip_edges(surface);
        relax(surface, hold_creases);
    }
    flip_edges(surface);
}

/// Whether triangle `t` runs along its edge from `a` to `b` (rather than from `b` to `a`).
fn runs(t: &[u32; 3], a: u32, b: u32) -> bool {
    (0..3).any(|k| t[k] == a && t[(k + 1) % 3] == b)
}

fn flip_edges(s: &mut TriSurface) {
    use std::collections::HashMap;
    let mut edges: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (f, t) in s.triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            edges.entry((a.min(b), a.max(b))).or_default().push(f);
        }
    }
    let mut keys: Vec<(u32, u32)> = edges.keys().copied().collect();
    keys.sort_unstable();
    let mut valence = vec![0usize; s.vertices.len()];
    for &(a, b) in &keys {
        valence[a as usize] += 1;
        valence[b as usize] += 1;
    }
    let mut touched = vec![false; s.triangles.len()];
    // Edges made by this pass's flips: `edges` does not know them.
    let mut made: HashSet<(u32, u32)> = HashSet::new();
    for (a, b) in keys {
        let fs = &edges[&(a, b)];
        if fs.len() != 2 || touched[fs[0]] || touched[fs[1]] {
            continue;
        }
        let (f1, f2) = (fs[0], fs[1]);
        let opposite = |f: usize| s.triangles[f].into_iter().find(|&v| v != a && v != b).unwrap_or(a);
        let (c, d) = (opposite(f1), opposite(f2));
        let diagonal = (c.min(d), c.max(d));
        if c == d
            || edges.contains_key(&diagonal)
            || made.contains(&diagonal)
            || valence[a as usize] <= 3
            || valence[b as usize] <= 3
        {
            continue;
        }
        let p = |v: u32| s.vertices[v as usize];
        let (n1, n2) = (normal(p(a), p(b), p(c)), normal(p(b), p(a), p(d)));
        // Only nearly coplanar pairs (within ~15 degrees), so the shape does not change.
        if n1.dot(&n2) < 0.966 * n1.norm() * n2.norm() {
            continue;
        }
        let angle = |at: u32, x: u32, y: u32| (p(x) - p(at)).angle(&(p(y) - p(at)));
        // Delaunay: flip when the angles opposite the edge sum past 180 degrees.
        if angle(c, a, b) + angle(d, a, b) <= std::f64::consts::PI + 1e-9 {
            continue;
        }
        // Orient the new pair like the old: f1 runs a -> b, so the quad is a, d, b, c.
        let (a, b) = if runs(&s.triangles[f1], a, b) { (a, b) } else { (b, a) };
        let (new1, new2) = ([a, d, c], [d, b, c]);
        if normal(p(a), p(d), p(c)).dot(&n1) <= 0.0 || normal(p(d), p(b), p(c)).dot(&n1) <= 0.0 {
            continue;
        }
        s.triangles[f1] = new1;
        s.triangles[f2] = new2;
        touched[f1] = true;
        touched[f2] = true;
        made.insert(diagonal);
        valence[a as usize] -= 1;
        valence[b as usize] -= 1;
        valence[c as usize] += 1;
        valence[d as usize] += 1;
    }
}

fn relax(s: &mut TriSurface, hold_creases: bool) {
    let neighbours = s.neighbours();
    let mut normals = vec![Vector3::zeros(); s.vertices.len()];
    let faces: Vec<Vector3<f64>> = s
        .triangles
        .iter()
        .map(|t| normal(s.vertices[t[0] as usize], s.vertices[t[1] as usize], s.vertices[t[2] as usize]))
        .collect();
    for (t, n) in s.triangles.iter().zip(&faces) {
        for &v in t {
            normals[v as usize] += n;
        }
    }
    // Held creases: vertices with a well-shaped triangle facing over ~40 degrees away from
    // their normal. (Decimation leaves folds in smooth regions too, which relaxation would
    // undo; so this is the fallback, not the rule.)
    let mut flat = vec![true; s.vertices.len()];
    for (t, f) in s.triangles.iter().zip(&faces).filter(|_| hold_creases) {
        if quality(s.vertices[t[0] as usize], s.vertices[t[1] as usize], s.vertices[t[2] as usize]) < 0.2 {
            continue;
        }
        for &v in t {
            let n = normals[v as usize];
            if f.dot(&n) < 0.75 * f.norm() * n.norm() {
                flat[v as usize] = false;
            }
        }
    }
    let moved: Vec<Vector3<f64>> = (0..s.vertices.len())
        .map(|v| {
            let x = s.vertices[v];
            let (nb, n) = (&neighbours[v], normals[v].try_normalize(0.0));
            let Some(n) = n.filter(|_| !nb.is_empty() && flat[v]) else { return x };
            let centroid = nb.iter().map(|&u| s.vertices[u as usize]).sum::<Vector3<f64>>() / nb.len() as f64;
            let d = centroid - x;
            x + 0.5 * (d - n * n.dot(&d))
        })
        .collect();
    s.vertices = moved;
}

struct Collapse {
    cost: f64,
    a: u32,
    b: u32,
    stamp_a: u32,
    stamp_b: u32,
}

impl PartialEq for Collapse {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for Collapse {}
impl PartialOrd for Collapse {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Collapse {
    // BinaryHeap pops the largest: the cheapest collapse must compare largest. Ties go to
    // the lower vertex numbers, so the order is deterministic.
    fn cmp(&self, o: &Self) -> Ordering {
        o.cost.total_cmp(&self.cost).then(o.a.cmp(&self.a)).then(o.b.cmp(&self.b))
    }
}

/// The collapses, cheapest first in exactly `Collapse`'s order, binned by cost: only the
/// cheapest bin is a heap, the others are appended to. A wall cut at 0.5 mm makes millions
/// of entries (every edge, and each collapse's new ones, most of them stale by the time
/// they come up); one heap of them all was a third of the decimation's time in cache misses.
struct Queue {
    /// By `bin(cost)`; those at and below `current` are in `heap`.
    bins: Vec<Vec<Collapse>>,
    current: usize,
    heap: QuaternaryHeap<Collapse>,
}

impl Queue {
    fn new(entries: Vec<Collapse>) -> Queue {
        let mut q = Queue { bins: Vec::new(), current: 0, heap: QuaternaryHeap::new() };
        entries.into_iter().for_each(|c| q.push(c));
        q
    }

    /// Monotone in the cost (which is never negative): the exponent and three bits of the
    /// mantissa, so a bin spans at most an eighth of an octave.
    fn bin(cost: f64) -> usize {
        (cost.max(0.0).to_bits() >> 49) as usize
    }

    fn push(&mut self, c: Collapse) {
        let b = Self::bin(c.cost);
        if b <= self.current {
            self.heap.push(c);
        } else {
            if b >= self.bins.len() {
                self.bins.resize_with(b + 1, Vec::new);
            }
            self.bins[b].push(c);
        }
    }

    fn pop(&mut self) -> Option<Collapse> {
        while self.heap.is_empty() {
            let next = (self.current + 1..self.bins.len()).find(|&b| !self.bins[b].is_empty())?;
            self.current = next;
            self.heap = QuaternaryHeap::from(std::mem::take(&mut self.bins[next]));
        }
        self.heap.pop()
    }
}

struct Work {
    vertices: Vec<Vector3<f64>>,
    faces: Vec<[u32; 3]>,
    face_alive: Vec<bool>,
    faces_of: Vec<Vec<u32>>,
    quadric: Vec<Matrix4<f64>>,
    /// The area each vertex's quadric was accumulated over (a third of each triangle's).
    area: Vec<f64>,
    alive: Vec<bool>,
    /// Bumped whenever a vertex's neighbourhood changes: older heap entries are stale.
    stamp: Vec<u32>,
    /// Reused one-rings: a collapse needs three, and allocating them was a tenth of the time.
    ring: Vec<u32>,
    ring_a: Vec<u32>,
    ring_b: Vec<u32>,
}

fn normal(a: Vector3<f64>, b: Vector3<f64>, c: Vector3<f64>) -> Vector3<f64> {
    (b - a).cross(&(c - a))
}

/// `4 sqrt(3) area / sum of squared edges`: 1 for an equilateral triangle, 0 for a sliver.
fn quality(a: Vector3<f64>, b: Vector3<f64>, c: Vector3<f64>) -> f64 {
    let l = (b - a).norm_squared() + (c - b).norm_squared() + (a - c).norm_squared();
    if l == 0.0 { 0.0 } else { 2.0 * 3f64.sqrt() * normal(a, b, c).norm() / l }
}

impl Work {
    fn new(s: &TriSurface) -> Work {
        let n = s.vertices.len();
        let mut faces_of = vec![Vec::new(); n];
        let mut quadric = vec![Matrix4::zeros(); n];
        let mut area = vec![0.0; n];
        for (f, t) in s.triangles.iter().enumerate() {
            let [a, b, c] = t.map(|v| s.vertices[v as usize]);
            let nrm = normal(a, b, c);
            let area2 = nrm.norm();
            if area2 > 0.0 {
                let u = nrm / area2;
                let plane = Vector4::new(u.x, u.y, u.z, -u.dot(&a));
                // Area-weighted, so that a flat region of many small triangles costs what
                // one large one does.
                let q = plane * plane.transpose() * (0.5 * area2);
                for &v in t {
                    quadric[v as usize] += q;
                    area[v as usize] += area2 / 6.0;
                }
            }
            for &v in t {
                faces_of[v as usize].push(f as u32);
            }
        }
        Work {
            vertices: s.vertices.clone(),
            faces: s.triangles.clone(),
            face_alive: vec![true; s.triangles.len()],
            faces_of,
            quadric,
            area,
            alive: vec![true; n],
            stamp: vec![0; n],
            ring: Vec::new(),
            ring_a: Vec::new(),
            ring_b: Vec::new(),
        }
    }

    /// `a`'s one-ring, sorted, into `n`.
    fn neighbours_into(&self, a: u32, n: &mut Vec<u32>) {
        n.clear();
        for &f in &self.faces_of[a as usize] {
            for v in self.faces[f as usize] {
                if v != a {
                    n.push(v);
                }
            }
        }
        n.sort_unstable();
        n.dedup();
    }

    /// The cheapest place to merge `a` and `b`, and its quadric cost.
    fn best(&self, a: u32, b: u32) -> (f64, Vector3<f64>) {
        let q = self.quadric[a as usize] + self.quadric[b as usize];
        let cost = |p: &Vector3<f64>| {
            let h = p.push(1.0);
            (h.transpose() * q * h)[0].max(0.0)
        };
        let (pa, pb) = (self.vertices[a as usize], self.vertices[b as usize]);
        let mut best = (cost(&pa), pa);
        let mut consider = |p: Vector3<f64>| {
            let c = cost(&p);
            if c < best.0 {
                best = (c, p);
            }
        };
        consider(pb);
        consider(0.5 * (pa + pb));
        // The quadric's minimiser, when it is well defined and near the edge.
        let m: Matrix3<f64> = q.fixed_view::<3, 3>(0, 0).into_owned();
        if let Some(inv) = m.try_inverse() {
            let p = -inv * q.fixed_view::<3, 1>(0, 3);
            if (p - 0.5 * (pa + pb)).norm() <= (pa - pb).norm() {
                consider(p);
            }
        }
        best
    }

    fn entry(&self, a: u32, b: u32) -> Collapse {
        Collapse { cost: self.best(a, b).0, a, b, stamp_a: self.stamp[a as usize], stamp_b: self.stamp[b as usize] }
    }

    fn push(&self, heap: &mut Queue, a: u32, b: u32) {
        heap.push(self.entry(a, b));
    }

    /// Merges `b` into `a` at `p` if that keeps the surface manifold, unfolded and free of
    /// new slivers.
    fn collapse(&mut self, a: u32, b: u32, p: Vector3<f64>) -> bool {
        let (mut na, mut nb) = (std::mem::take(&mut self.ring_a), std::mem::take(&mut self.ring_b));
        self.neighbours_into(a, &mut na);
        self.neighbours_into(b, &mut nb);
        let shared = na.iter().filter(|v| nb.binary_search(v).is_ok()).count();
        (self.ring_a, self.ring_b) = (na, nb);
        // Link condition on a closed surface: the edge's two opposite vertices only.
        let edge_faces: Vec<u32> =
            self.faces_of[a as usize].iter().copied().filter(|&f| self.faces[f as usize].contains(&b)).collect();
        if shared != 2 || edge_faces.len() != 2 {
            return false;
        }
        let mut worst_before = f64::INFINITY;
        let mut worst_after = f64::INFINITY;
        for &v in &[a, b] {
            for &f in &self.faces_of[v as usize] {
                let t = self.faces[f as usize];
                if t.contains(&a) && t.contains(&b) {
                    continue;
                }
                let [x, y, z] = t.map(|u| self.vertices[u as usize]);
                let moved = t.map(|u| if u == a || u == b { p } else { self.vertices[u as usize] });
                let (before, after) = (normal(x, y, z), normal(moved[0], moved[1], moved[2]));
                // No triangle may turn by more than ~60 degrees (or over).
                if before.dot(&after) <= 0.5 * before.norm() * after.norm() {
                    return false;
                }
                worst_before = worst_before.min(quality(x, y, z));
                worst_after = worst_after.min(quality(moved[0], moved[1], moved[2]));
            }
        }
        if worst_after < 0.2 && worst_after < worst_before {
            return false;
        }
        for f in edge_faces {
            self.face_alive[f as usize] = false;
            for v in self.faces[f as usize] {
                self.faces_of[v as usize].retain(|&g| g != f);
            }
        }
        let moved = std::mem::take(&mut self.faces_of[b as usize]);
        for &f in &moved {
            for v in self.faces[f as usize].iter_mut() {
                if *v == b {
                    *v = a;
                }
            }
        }
        self.faces_of[a as usize].extend(moved);
        self.vertices[a as usize] = p;
        self.quadric[a as usize] = self.quadric[a as usize] + self.quadric[b as usize];
        self.area[a as usize] += self.area[b as usize];
        self.alive[b as usize] = false;
        // The entries of a's and b's edges are stale; the others' costs did not change
        // (their validity is checked when they are popped).
        self.stamp[a as usize] += 1;
        self.stamp[b as usize] += 1;
        true
    }

    fn finish(self) -> TriSurface {
        let mut map = vec![u32::MAX; self.vertices.len()];
        let mut out = TriSurface::default();
        for (v, &alive) in self.alive.iter().enumerate() {
            if alive && !self.faces_of[v].is_empty() {
                map[v] = out.vertices.len() as u32;
                out.vertices.push(self.vertices[v]);
            }
        }
        for (f, t) in self.faces.iter().enumerate() {
            if self.face_alive[f] {
                out.triangles.push(t.map(|v| map[v as usize]));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;
    use crate::isosurface::{IsoOptions, extract, tests::labels_of};
    use crate::voxelize::tests::{sphere, torus};

    #[test]
    fn decimated_surfaces_stay_closed_manifold_and_keep_their_volume() {
        let grid = Grid::axis_aligned([70, 70, 70], [0.7, 0.7, 0.7], Vector3::new(-24.0, -24.0, -24.0));
        for (name, shape) in [
            ("sphere", sphere(Vector3::new(0.3, -0.2, 0.4), 17.0, 24)),
            ("torus", torus(Vector3::new(0.0, 0.0, 0.5), 13.0, 6.0, 64, 24)),
        ] {
            let dense = extract(&labels_of(&grid, &[shape]), &[1], &IsoOptions::default()).unwrap().remove(0);
            let mut coarse = decimate(&dense, 500, f64::INFINITY);
            improve(&mut coarse, 5);
            coarse.check_outward().unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(coarse.vertices.len() <= 500 && coarse.vertices.len() > 450, "{name}: {}", coarse.vertices.len());
            let change = coarse.volume() / dense.volume() - 1.0;
            assert!(change.abs() < 0.01, "{name}: volume changed by {change}");
            let worst = coarse
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|v| coarse.vertices[v as usize]);
                    quality(a, b, c)
                })
                .fold(f64::INFINITY, f64::min);
            eprintln!(
                "{name}: {} -> {} vertices, volume {change:+.4}, worst quality {worst:.3}",
                dense.vertices.len(),
                coarse.vertices.len()
            );
            assert!(worst > 0.2, "{name}: worst triangle quality {worst}");
        }
    }

    #[test]
    fn holding_creases_keeps_a_box_s_edges_and_faces_in_place() {
        // A box: every vertex on an edge is on a crease; the others lie in a face's plane.
        let block = brachyfit_fem::generate::block([4.0, 3.0, 2.0], [4, 3, 2]);
        let triangles = block.surfaces().remove(0).triangles;
        let mut s = TriSurface { vertices: block.nodes.clone(), triangles };
        improve_with(&mut s, 5, true);
        let on_bounds = |x: &Vector3<f64>| {
            (0..3).filter(|&a| x[a].abs() < 1e-9 || (x[a] - [4.0, 3.0, 2.0][a]).abs() < 1e-9).count()
        };
        for (before, after) in block.nodes.iter().zip(&s.vertices) {
            match on_bounds(before) {
                0 => assert_eq!(before, after, "an unused vertex moved"),
                1 => assert_eq!(on_bounds(after), 1, "{before:?} left its face for {after:?}"),
                _ => assert!((before - after).norm() < 1e-12, "crease vertex {before:?} moved to {after:?}"),
            }
        }
        assert!(crate::separate::self_crossings(&s).is_empty());
    }
}
