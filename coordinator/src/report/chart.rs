//! The study's Figure 4 for one case: the approximation fronts (Dice of the vagina-uterus
//! against Dice of the bladder), the pre-optimisation point, the selected solutions in the
//! colours the views use, the best mean Dice ringed, and below it the independent RMS
//! distance of the aggregated front's solutions.

use super::figure::{FAMILY, colour, error};
use super::front::{Fronts, Pool, Solution};
use anyhow::Result;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

pub const SIZE: (u32, u32) = (900, 900);

pub struct FrontChart<'a> {
    pub case: &'a str,
    pub solutions: &'a [Solution],
    pub fronts: &'a Fronts,
    /// Dice and RMS distance (mm) of the start state, before any optimisation.
    pub start_dice: [f64; 2],
    pub start_rms: [f64; 2],
}

/// A range around `values` padded by a tenth of its span (at least 0.02), within `[lo, hi]`.
pub(super) fn range(values: impl Iterator<Item = f64>, lo: f64, hi: f64) -> std::ops::Range<f64> {
    let (mut a, mut b) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        a = a.min(v);
        b = b.max(v);
    }
    if a > b {
        return lo..hi;
    }
    let pad = (0.1 * (b - a)).max(0.02);
    (a - pad).max(lo)..(b + pad).min(hi)
}

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Both panels' axes: units in the descriptions, the grid's minor lines thinned.
pub(super) fn axes<'a, DB: DrawingBackend + 'a>(chart: &mut Chart<'a, DB>, x: &str, y: &str) -> Result<()> {
    axes_counting(chart, x, y, false)
}

/// `axes`, with the x axis labelled in whole numbers where it `counts` (evaluations).
pub(super) fn axes_counting<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    x: &str,
    y: &str,
    counts: bool,
) -> Result<()> {
    let whole = |v: &f64| format!("{v:.0}");
    let mut mesh = chart.configure_mesh();
    mesh.max_light_lines(1).x_desc(x).y_desc(y).label_style((FAMILY, 15)).axis_desc_style((FAMILY, 17));
    if counts {
        mesh.x_label_formatter(&whole);
    }
    mesh.draw().map_err(error)
}

/// Of `corners`, the first whose legend box covers the fewest of the panel's `points`: where
/// a front's points fall changes from case to case, and a legend in a fixed corner hid the
/// bladder's largest RMS distance of a patient1-utrecht run (session 21).
pub(super) fn clear_corner<'a, DB: DrawingBackend + 'a>(
    chart: &Chart<'a, DB>,
    points: &[(f64, f64)],
    labels: &[String],
    corners: [SeriesLabelPosition; 4],
) -> SeriesLabelPosition {
    // The box as plotters lays it out (5 px in from the corner, a 30 px symbol column, 10 px
    // margins), its text over-estimated at 8 px a character and 18 px a line of 14 px type.
    let chars = labels.iter().map(|l| l.chars().count()).max().unwrap_or(0) as i32;
    let (w, h) = (chars * 8 + 50, labels.len() as i32 * 18 + 20);
    let (xs, ys) = chart.plotting_area().get_pixel_range();
    let pixels: Vec<(i32, i32)> = points.iter().map(|p| chart.backend_coord(p)).collect();
    let covered = |corner: &SeriesLabelPosition| {
        use SeriesLabelPosition::*;
        let left = matches!(corner, UpperLeft | LowerLeft);
        let upper = matches!(corner, UpperLeft | UpperRight);
        let x0 = if left { xs.start + 5 } else { xs.end - w - 5 };
        let y0 = if upper { ys.start + 5 } else { ys.end - h - 5 };
        // A marker is drawn around its point: up to 12 px for the best mean's ring.
        let hides = |&&(x, y): &&(i32, i32)| (x0 - 12..x0 + w + 12).contains(&x) && (y0 - 12..y0 + h + 12).contains(&y);
        pixels.iter().filter(hides).count()
    };
    corners.into_iter().min_by_key(covered).unwrap_or(SeriesLabelPosition::UpperRight)
}

/// Both panels' legends, at `position`.
pub(super) fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    position: SeriesLabelPosition,
) -> Result<()> {
    chart
        .configure_series_labels()
        .label_font((FAMILY, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(position)
        .draw()
        .map_err(error)
}

pub fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, c: &FrontChart) -> Result<()> {
    root.fill(&WHITE).map_err(error)?;
    let s = c.solutions;
    let f = c.fronts;
    let on_runs: Vec<usize> = f.runs.iter().flat_map(|(_, r)| r.iter().copied()).collect();
    let shown = || on_runs.iter().map(|&i| s[i].dice);
    let x = range(shown().map(|d| d[0]).chain([c.start_dice[0]]), 0.0, 1.0);
    let y = range(shown().map(|d| d[1]).chain([c.start_dice[1]]), 0.0, 1.0);
    let (top, bottom) = root.split_vertically(SIZE.1 * 2 / 3);
    let title = match f.pool {
        Pool::Feasible => format!("{}: approximation fronts of {} run(s)", c.case, f.runs.len()),
        Pool::Succeeded => format!("{}: none better than the start on both organs yet", c.case),
        Pool::LeastViolation => format!("{}: no simulation succeeded yet; the least-violating shown", c.case),
    };
    let mut chart = ChartBuilder::on(&top)
        .caption(title, (FAMILY, 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(x.clone(), y)
        .map_err(error)?;
    axes(&mut chart, "Dice vagina-uterus", "Dice bladder")?;
    let mut labels = Vec::new();
    let grey = RGBColor(170, 170, 170);
    chart
        .draw_series(on_runs.iter().map(|&i| Circle::new((s[i].dice[0], s[i].dice[1]), 3, grey.filled())))
        .map_err(error)?
        .label(last(&mut labels, "each run's front".into()))
        .legend(move |(x, y)| Circle::new((x + 10, y), 3, grey.filled()));
    let line: Vec<(f64, f64)> = f.aggregated.iter().map(|&i| (s[i].dice[0], s[i].dice[1])).collect();
    chart
        .draw_series(LineSeries::new(line, BLACK.stroke_width(2)))
        .map_err(error)?
        .label(last(&mut labels, "aggregated front".into()))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    if let Some(b) = f.best_average {
        let mean = 0.5 * (s[b].dice[0] + s[b].dice[1]);
        chart
            .draw_series([Circle::new((s[b].dice[0], s[b].dice[1]), 12, BLACK.stroke_width(2))])
            .map_err(error)?
            .label(last(&mut labels, format!("best mean Dice {mean:.3} ({})", s[b].id)))
            .legend(|(x, y)| Circle::new((x + 10, y), 7, BLACK.stroke_width(2)));
    }
    for (k, &i) in f.selected.iter().enumerate() {
        let col = colour(k);
        chart
            .draw_series([Circle::new((s[i].dice[0], s[i].dice[1]), 7, col.filled())])
            .map_err(error)?
            .label(last(&mut labels, format!("{} ({:.3}, {:.3})", s[i].id, s[i].dice[0], s[i].dice[1])))
            .legend(move |(x, y)| Circle::new((x + 10, y), 6, col.filled()));
    }
    let red = RGBColor(200, 0, 0);
    chart
        .draw_series([Cross::new((c.start_dice[0], c.start_dice[1]), 8, red.stroke_width(3))])
        .map_err(error)?
        .label(last(&mut labels, format!("pre-optimisation ({:.3}, {:.3})", c.start_dice[0], c.start_dice[1])))
        .legend(move |(x, y)| Cross::new((x + 10, y), 6, red.stroke_width(3)));
    // The lower left is dominated by the front, so only the start or another run's front
    // can lie there; the upper right is free unless the front reaches Dice 1 on both.
    let points: Vec<(f64, f64)> = shown().map(|d| (d[0], d[1])).chain([(c.start_dice[0], c.start_dice[1])]).collect();
    use SeriesLabelPosition::{LowerLeft, LowerRight, UpperLeft, UpperRight};
    let corner = clear_corner(&chart, &points, &labels, [LowerLeft, UpperRight, LowerRight, UpperLeft]);
    legend(&mut chart, corner)?;

    // The RMS distances of the aggregated front's solutions, on the same Dice axis.
    let rms: Vec<(f64, [Option<f64>; 2])> = f.aggregated.iter().map(|&i| (s[i].dice[0], s[i].rms)).collect();
    let top_rms = rms
        .iter()
        .flat_map(|(_, r)| r.iter().flatten().copied())
        .chain(c.start_rms)
        .filter(|v| v.is_finite())
        .fold(1.0f64, f64::max);
    let mut lower = ChartBuilder::on(&bottom)
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        // Headroom above the largest distance, where the legend usually goes.
        .build_cartesian_2d(x, 0.0..top_rms * 1.35)
        .map_err(error)?;
    axes(&mut lower, "Dice vagina-uterus of the front's solution", "RMS distance (mm)")?;
    let dark = RGBColor(60, 60, 60);
    let mut labels = Vec::new();
    for (organ, name) in [(0, "vagina-uterus"), (1, "bladder")] {
        let points = rms.iter().filter_map(|(d, r)| r[organ].map(|v| (*d, v)));
        if organ == 0 {
            lower
                .draw_series(points.map(|p| Circle::new(p, 4, dark.filled())))
                .map_err(error)?
                .label(last(&mut labels, format!("{name} (start {:.1} mm)", c.start_rms[0])))
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, dark.filled()));
        } else {
            lower
                .draw_series(points.map(|p| TriangleMarker::new(p, 5, grey.filled())))
                .map_err(error)?
                .label(last(&mut labels, format!("{name} (start {:.1} mm)", c.start_rms[1])))
                .legend(move |(x, y)| TriangleMarker::new((x + 10, y), 5, grey.filled()));
        }
    }
    let points: Vec<(f64, f64)> = rms.iter().flat_map(|&(d, r)| r.into_iter().flatten().map(move |v| (d, v))).collect();
    let corner = clear_corner(&lower, &points, &labels, [UpperRight, UpperLeft, LowerRight, LowerLeft]);
    legend(&mut lower, corner)?;
    Ok(())
}

/// `label` kept in `labels` for sizing the legend, and returned for the series.
pub(super) fn last(labels: &mut Vec<String>, label: String) -> String {
    labels.push(label.clone());
    label
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_legend_goes_to_a_corner_that_hides_no_point() {
        let mut buffer = vec![0u8; 400 * 300 * 3];
        let root = BitMapBackend::with_buffer(&mut buffer, (400, 300)).into_drawing_area();
        let chart = ChartBuilder::on(&root).build_cartesian_2d(0.0..1.0, 0.0..1.0).unwrap();
        let labels = vec!["vagina-uterus (start 8.3 mm)".to_string(), "bladder (start 2.0 mm)".to_string()];
        use SeriesLabelPosition::{LowerLeft, LowerRight, UpperLeft, UpperRight};
        let order = [UpperRight, UpperLeft, LowerRight, LowerLeft];
        let corner = |points: &[(f64, f64)]| clear_corner(&chart, points, &labels, order.clone());
        assert_eq!(corner(&[(0.5, 0.5)]), UpperRight);
        assert_eq!(corner(&[(0.95, 0.95), (0.5, 0.5)]), UpperLeft);
        assert_eq!(corner(&[(0.95, 0.95), (0.05, 0.95)]), LowerRight);
        // Every corner taken: the one hiding fewest.
        assert_eq!(
            corner(&[(0.95, 0.95), (0.9, 0.9), (0.05, 0.95), (0.95, 0.05), (0.1, 0.1), (0.05, 0.05)]),
            UpperLeft
        );
    }
}
