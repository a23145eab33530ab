//! The study's Figures 5 to 7 for one case: axial, coronal and sagittal slices through the
//! targets, with the planning contours and the selected solutions' simulated contours in the
//! colours of the front chart. There is no planning image in a case, only its contours, so
//! the targets are filled lightly where the image would be.

use super::figure::{FAMILY, error};
use anyhow::Result;
use brachyfit_case::grid::{Convention, Grid, LabelMap};
use plotters::coord::Shift;
use plotters::prelude::*;

pub const SIZE: (u32, u32) = (1500, 620);
/// Space kept around the contours in each view (mm).
const MARGIN: f64 = 15.0;

pub struct Views<'a> {
    pub case: &'a str,
    /// The world frame of the grids, for showing each axis the way radiology does.
    pub convention: Convention,
    pub targets: &'a LabelMap,
    /// The vagina-uterus's and the bladder's labels, in the targets and the masks.
    pub labels: [u16; 2],
    /// Each solution's name, colour and simulated masks on the planning grid.
    pub solutions: Vec<(String, RGBColor, LabelMap)>,
}

/// One slice: the voxel axis held at `index`, and the two in the picture (horizontal,
/// vertical), each with the world axis it mostly runs along.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub name: &'static str,
    pub normal: usize,
    pub index: usize,
    pub axes: [usize; 2],
    pub world: [usize; 2],
}

/// The world axis voxel axis `a` mostly runs along.
fn dominant(grid: &Grid, a: usize) -> usize {
    (0..3).max_by(|&p, &q| grid.affine[(p, a)].abs().total_cmp(&grid.affine[(q, a)].abs())).unwrap_or(a)
}

/// The three planes through the targets' centroid (axial, coronal, sagittal).
pub fn planes(targets: &LabelMap, labels: [u16; 2]) -> Vec<Plane> {
    let g = &targets.grid;
    let dims = g.dims;
    let mut along: [usize; 3] = [0, 1, 2];
    let doms: Vec<usize> = (0..3).map(|a| dominant(g, a)).collect();
    if (0..3).all(|w| doms.contains(&w)) {
        for (a, &w) in doms.iter().enumerate() {
            along[w] = a;
        }
    }
    let mut sum = [0.0; 3];
    let mut count = 0usize;
    for (v, l) in targets.labels.iter().enumerate() {
        if labels.contains(l) && *l != 0 {
            let ijk = g.voxel(v);
            for a in 0..3 {
                sum[a] += ijk[a] as f64;
            }
            count += 1;
        }
    }
    let centre: [usize; 3] = std::array::from_fn(|a| {
        if count == 0 { dims[a] / 2 } else { ((sum[a] / count as f64).round() as usize).min(dims[a] - 1) }
    });
    // World axes: 0 left-right, 1 anterior-posterior, 2 inferior-superior.
    [("axial", 2, [0, 1]), ("coronal", 1, [0, 2]), ("sagittal", 0, [1, 2])]
        .into_iter()
        .map(|(name, normal, world)| Plane {
            name,
            normal: along[normal],
            index: centre[along[normal]],
            axes: [along[world[0]], along[world[1]]],
            world,
        })
        .collect()
}

/// A slice of `map` in `plane`: per (horizontal, vertical) pixel, its label.
struct Slice {
    size: [usize; 2],
    labels: Vec<u16>,
}

fn slice(map: &LabelMap, p: &Plane) -> Slice {
    let dims = map.grid.dims;
    let size = [dims[p.axes[0]], dims[p.axes[1]]];
    let mut labels = vec![0; size[0] * size[1]];
    for v in 0..size[1] {
        for u in 0..size[0] {
            let mut ijk = [0; 3];
            ijk[p.normal] = p.index;
            ijk[p.axes[0]] = u;
            ijk[p.axes[1]] = v;
            labels[u + size[0] * v] = map.labels[map.grid.index(ijk[0], ijk[1], ijk[2])];
        }
    }
    Slice { size, labels }
}

impl Slice {
    fn at(&self, u: i64, v: i64, label: u16) -> bool {
        u >= 0
            && v >= 0
            && (u as usize) < self.size[0]
            && (v as usize) < self.size[1]
            && self.labels[u as usize + self.size[0] * v as usize] == label
    }

    /// The boundary of `label`'s pixels as segments between pixel corners (in pixel
    /// coordinates, centres at integers), collinear neighbours merged.
    fn contour(&self, label: u16) -> Vec<[(f64, f64); 2]> {
        let mut out = Vec::new();
        let [nu, nv] = [self.size[0] as i64, self.size[1] as i64];
        // Edges between rows v and v + 1, then between columns u and u + 1.
        for v in -1..nv {
            let mut run: Option<i64> = None;
            for u in 0..=nu {
                let edge = u < nu && self.at(u, v, label) != self.at(u, v + 1, label);
                match (edge, run) {
                    (true, None) => run = Some(u),
                    (false, Some(s)) => {
                        out.push([(s as f64 - 0.5, v as f64 + 0.5), (u as f64 - 0.5, v as f64 + 0.5)]);
                        run = None;
                    }
                    _ => {}
                }
            }
        }
        for u in -1..nu {
            let mut run: Option<i64> = None;
            for v in 0..=nv {
                let edge = v < nv && self.at(u, v, label) != self.at(u + 1, v, label);
                match (edge, run) {
                    (true, None) => run = Some(v),
                    (false, Some(s)) => {
                        out.push([(u as f64 + 0.5, s as f64 - 0.5), (u as f64 + 0.5, v as f64 - 0.5)]);
                        run = None;
                    }
                    _ => {}
                }
            }
        }
        out
    }

    /// `label`'s pixels as one rectangle per run along a row.
    fn runs(&self, label: u16) -> Vec<[(f64, f64); 2]> {
        let mut out = Vec::new();
        for v in 0..self.size[1] as i64 {
            let mut start: Option<i64> = None;
            for u in 0..=self.size[0] as i64 {
                let inside = self.at(u, v, label);
                match (inside, start) {
                    (true, None) => start = Some(u),
                    (false, Some(s)) => {
                        out.push([(s as f64 - 0.5, v as f64 - 0.5), (u as f64 - 0.5, v as f64 + 0.5)]);
                        start = None;
                    }
                    _ => {}
                }
            }
        }
        out
    }

    fn bounds(&self, labels: [u16; 2]) -> Option<([f64; 2], [f64; 2])> {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for v in 0..self.size[1] {
            for u in 0..self.size[0] {
                let l = self.labels[u + self.size[0] * v];
                if l != 0 && labels.contains(&l) {
                    for (a, x) in [u, v].into_iter().enumerate() {
                        lo[a] = lo[a].min(x as f64);
                        hi[a] = hi[a].max(x as f64);
                    }
                }
            }
        }
        (lo[0] <= hi[0]).then_some((lo, hi))
    }
}

/// Millimetres along the plane's world axes at pixel coordinates (exact for grids whose
/// voxel axes are the world's, the usual case; approximate for oblique ones).
fn to_mm(grid: &Grid, p: &Plane, (u, v): (f64, f64)) -> (f64, f64) {
    let at = |t: f64, k: usize| {
        let (w, a) = (p.world[k], p.axes[k]);
        let mut ijk = nalgebra::Vector3::zeros();
        ijk[p.normal] = p.index as f64;
        ijk[a] = t;
        grid.world(ijk)[w]
    };
    (at(u, 0), at(v, 1))
}

/// The sense each world axis is shown in, as radiology shows it: patient's right on the
/// image's left, anterior up in axial slices and to the left in sagittal ones, superior up.
/// `+1` where the world axis already increases that way on screen, `-1` where it is flipped.
fn sense(world: usize, axial: bool, convention: Convention) -> f64 {
    // Screen-positive directions: x towards the patient's left, y anterior (axial, up) or
    // posterior (sagittal, to the right), z superior.
    let lps_positive = match world {
        0 => true,
        1 => !axial,
        _ => true,
    };
    let positive = if world < 2 && convention == Convention::Ras { !lps_positive } else { lps_positive };
    if positive { 1.0 } else { -1.0 }
}

fn axis_name(world: usize, axial: bool) -> &'static str {
    match (world, axial) {
        (0, _) => "patient's right <-  x (mm)  -> left",
        (1, true) => "posterior <-  y (mm)  -> anterior",
        (1, false) => "anterior <-  y (mm)  -> posterior",
        _ => "inferior <-  z (mm)  -> superior",
    }
}

pub fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, views: &Views) -> Result<()> {
    root.fill(&WHITE).map_err(error)?;
    let (body, legend) = root.split_vertically(SIZE.1 - 70);
    let body = body
        .titled(&format!("{}: planning contours and the selected solutions", views.case), (FAMILY, 22))
        .map_err(error)?;
    let grid = &views.targets.grid;
    let panels = body.split_evenly((1, 3));
    let fills = [RGBColor(225, 225, 225), RGBColor(205, 222, 236)];
    for (plane, panel) in planes(views.targets, views.labels).iter().zip(&panels) {
        let target = slice(views.targets, plane);
        let masks: Vec<Slice> = views.solutions.iter().map(|(_, _, m)| slice(m, plane)).collect();
        let boxes = std::iter::once(&target).chain(&masks).filter_map(|s| s.bounds(views.labels));
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for (l, h) in boxes {
            for a in 0..2 {
                lo[a] = lo[a].min(l[a]);
                hi[a] = hi[a].max(h[a]);
            }
        }
        if lo[0] > hi[0] {
            (lo, hi) = ([0.0; 2], [target.size[0] as f64 - 1.0, target.size[1] as f64 - 1.0]);
        }
        // The crop in screen millimetres (world millimetres, flipped as radiology shows
        // them), squared so that a millimetre is as long both ways.
        let axial = plane.name == "axial";
        let signs = [sense(plane.world[0], axial, views.convention), sense(plane.world[1], axial, views.convention)];
        let mm = |p: (f64, f64)| {
            let (x, y) = to_mm(grid, plane, p);
            (signs[0] * x, signs[1] * y)
        };
        let (a, b) = (mm((lo[0], lo[1])), mm((hi[0], hi[1])));
        let (x0, x1) = (a.0.min(b.0) - MARGIN, a.0.max(b.0) + MARGIN);
        let (y0, y1) = (a.1.min(b.1) - MARGIN, a.1.max(b.1) + MARGIN);
        let half = 0.5 * (x1 - x0).max(y1 - y0);
        let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("{} (slice {} of axis {})", plane.name, plane.index, plane.normal), (FAMILY, 17))
            .margin(8)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)
            .map_err(error)?;
        let (sx, sy) = (signs[0], signs[1]);
        let x_label = move |v: &f64| format!("{:.0}", sx * v + 0.0);
        let y_label = move |v: &f64| format!("{:.0}", sy * v + 0.0);
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(6)
            .y_labels(6)
            .x_label_formatter(&x_label)
            .y_label_formatter(&y_label)
            .x_desc(axis_name(plane.world[0], axial))
            .y_desc(axis_name(plane.world[1], axial))
            .label_style((FAMILY, 13))
            .axis_desc_style((FAMILY, 14))
            .draw()
            .map_err(error)?;
        for (k, &label) in views.labels.iter().enumerate() {
            let style = fills[k].filled();
            chart
                .draw_series(target.runs(label).into_iter().map(|[a, b]| Rectangle::new([mm(a), mm(b)], style)))
                .map_err(error)?;
        }
        for (m, (_, col, _)) in masks.iter().zip(&views.solutions) {
            for &label in &views.labels {
                let style = col.stroke_width(2);
                chart
                    .draw_series(m.contour(label).into_iter().map(|[a, b]| PathElement::new(vec![mm(a), mm(b)], style)))
                    .map_err(error)?;
            }
        }
        for &label in &views.labels {
            let style = BLACK.stroke_width(2);
            chart
                .draw_series(
                    target.contour(label).into_iter().map(|[a, b]| PathElement::new(vec![mm(a), mm(b)], style)),
                )
                .map_err(error)?;
        }
    }
    // The legend: the targets, then each solution in its colour.
    let font = TextStyle::from((FAMILY, 15).into_font());
    let mut x = 20;
    let mut entry = |text: String, col: RGBColor, fill: bool| -> Result<()> {
        let y = 25;
        if fill {
            legend.draw(&Rectangle::new([(x, y - 8), (x + 26, y + 8)], col.filled())).map_err(error)?;
        } else {
            legend.draw(&PathElement::new(vec![(x, y), (x + 26, y)], col.stroke_width(3))).map_err(error)?;
        }
        legend.draw(&Text::new(text.clone(), (x + 32, y - 8), font.clone())).map_err(error)?;
        let (w, _) = legend.estimate_text_size(&text, &font).map_err(error)?;
        x += 32 + w as i32 + 24;
        Ok(())
    };
    entry("planning contour".into(), BLACK, false)?;
    entry("vagina-uterus target".into(), fills[0], true)?;
    entry("bladder target".into(), fills[1], true)?;
    for (name, col, _) in &views.solutions {
        entry(name.clone(), *col, false)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn a_square_slice_has_one_closed_outline_of_merged_edges() {
        let grid = Grid::axis_aligned([6, 5, 3], [1.0, 2.0, 4.0], Vector3::new(0.0, 0.0, 0.0));
        let mut map = LabelMap::new(grid);
        // A 2 x 3 block of label 7 in the middle slice.
        for (u, v) in [(1, 1), (2, 1), (1, 2), (2, 2), (1, 3), (2, 3)] {
            let i = map.grid.index(u, v, 1);
            map.labels[i] = 7;
        }
        let p = planes(&map, [7, 0]);
        assert_eq!(p[0].normal, 2);
        assert_eq!(p[0].index, 1);
        let s = slice(&map, &p[0]);
        let c = s.contour(7);
        // Four sides, each one merged segment.
        assert_eq!(c.len(), 4, "{c:?}");
        let length: f64 = c.iter().map(|[a, b]| (b.0 - a.0).abs() + (b.1 - a.1).abs()).sum();
        assert_eq!(length, 10.0);
        assert_eq!(s.runs(7).len(), 3);
        // Millimetres follow the spacing: the block spans 2 voxels of 1 mm and 3 of 2 mm.
        let (a, b) = (to_mm(&map.grid, &p[0], (0.5, 0.5)), to_mm(&map.grid, &p[0], (2.5, 3.5)));
        assert_eq!((b.0 - a.0, b.1 - a.1), (2.0, 6.0));
    }
}
