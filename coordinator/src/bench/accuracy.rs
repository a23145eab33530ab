//! `brachyfit bench accuracy`: what an evaluation's time buys. A built-in phantom is
//! prepared at several mesh resolutions and simulated at a few parameter settings under
//! each way of applying the loads (quasi-static at several tolerances, implicit Euler, the
//! study's explicit Euler); each run's Dice values are compared with a converged reference
//! (the finest mesh, quasi-static at the tightest tolerance) and charted against its time.
//!
//! The error that matters to the optimiser is the error of its objectives, so a run's
//! error is the larger of its two Dice values' differences from the reference's. Across
//! resolutions that includes the discretisation: a coarser mesh is a different organ.

use super::super::report::figure::{FAMILY, PALETTE, error, render};
use super::{distinct, median};
use anyhow::{Context, Result, bail};
use brachyfit_case::bundle::Bundle;
use brachyfit_case::definition::Case;
use brachyfit_case::evaluation::{Evaluation, Limits};
use brachyfit_case::file::write_folder_atomically;
use brachyfit_case::phantom;
use brachyfit_case::prepare::{PrepareOptions, RESOLUTIONS, prepare};
use brachyfit_case::simulate::{Loading, Params, simulate_with};
use brachyfit_fem::dynamics::{DynamicOptions, Integrator, Mass};
use brachyfit_fem::newton::NewtonOptions;
use brachyfit_fem::statics::StaticOptions;
use brachyfit_fem::sweep::SweepOptions;
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Duration;

pub struct Options {
    /// The built-in phantom.
    pub case: String,
    pub resolutions: Vec<f64>,
    pub tolerances: Vec<f64>,
    /// Implicit Euler: steps and step (s). The study's span is 5 s.
    pub implicit: (usize, f64),
    /// The study's explicit Euler: 2,000 steps of 2.5 ms.
    pub explicit: (usize, f64),
    /// Newton iterations a quasi-static run may spend: well above the evaluations' default 300, so
    /// that the reference converges.
    pub iterations: usize,
    pub wall_clock: Duration,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            case: "patient1-utrecht".into(),
            resolutions: vec![0.7, 1.0, 1.4, 2.0],
            tolerances: vec![1e-3, 1e-6, 1e-9],
            implicit: (20, 0.25),
            explicit: (2000, 2.5e-3),
            iterations: 1500,
            wall_clock: Duration::from_secs(600),
        }
    }
}

impl Options {
    pub fn check(&self) -> Result<()> {
        if self.resolutions.is_empty() || self.tolerances.is_empty() {
            bail!("--resolutions and --tolerances need at least one value each");
        }
        if let Some(r) = self.resolutions.iter().find(|r| !(RESOLUTIONS.0..=RESOLUTIONS.1).contains(*r)) {
            bail!("--resolutions: {r} is outside [{}, {}]", RESOLUTIONS.0, RESOLUTIONS.1);
        }
        if let Some(t) = self.tolerances.iter().find(|t| !(**t > 0.0 && **t < 1.0)) {
            bail!("--tolerances: {t} is not in (0, 1)");
        }
        if !phantom::names().contains(&self.case.as_str()) {
            bail!("--case: no built-in phantom `{}`; there are {}", self.case, phantom::names().join(", "));
        }
        Ok(())
    }

    /// The mesh the time-integrated runs use: the resolution nearest the default.
    fn dynamic_resolution(&self) -> f64 {
        self.resolutions.iter().copied().min_by(|a, b| (a - 1.0).abs().total_cmp(&(b - 1.0).abs())).unwrap_or(1.0)
    }

    fn methods(&self, resolution: f64) -> Vec<Method> {
        let mut m: Vec<Method> = self.tolerances.iter().map(|&t| Method::QuasiStatic(t)).collect();
        if resolution == self.dynamic_resolution() {
            m.push(Method::ImplicitEuler(self.implicit.0, self.implicit.1));
            m.push(Method::ExplicitEuler(self.explicit.0, self.explicit.1));
        }
        m
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Method {
    QuasiStatic(f64),
    /// Steps and step (s).
    ImplicitEuler(usize, f64),
    ExplicitEuler(usize, f64),
}

impl Method {
    fn name(&self) -> String {
        match *self {
            Method::QuasiStatic(t) => format!("quasi-static {t:.0e}"),
            Method::ImplicitEuler(n, h) => format!("implicit Euler {n} x {h} s"),
            Method::ExplicitEuler(n, h) => format!("explicit Euler {n} x {h} s"),
        }
    }

    fn loading(&self, o: &Options) -> Loading {
        match *self {
            Method::QuasiStatic(tolerance) => {
                let mut s = StaticOptions { wall_clock: o.wall_clock, ..StaticOptions::default() };
                s.newton.tolerance = tolerance;
                s.newton.budget = Some(o.iterations);
                Loading::Static(s)
            }
            Method::ImplicitEuler(steps, step) | Method::ExplicitEuler(steps, step) => {
                let integrator = match self {
                    Method::ImplicitEuler(..) => Integrator::ImplicitEuler,
                    _ => Integrator::SymplecticEuler(Mass::Lumped),
                };
                Loading::Dynamic(DynamicOptions {
                    integrator,
                    step,
                    steps,
                    damping: 0.0,
                    newton: NewtonOptions::default(),
                    wall_clock: o.wall_clock,
                })
            }
        }
    }
}

/// One simulation.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub setting: String,
    pub resolution: f64,
    pub method: String,
    pub status: String,
    pub succeeded: bool,
    pub dice: [f64; 2],
    /// Newton iterations, the padding's sweep included.
    pub iterations: usize,
    /// Time steps taken (load increments, quasi-static).
    pub steps: usize,
    pub seconds: f64,
    /// The larger Dice difference from the reference run of this setting.
    pub error: Option<f64>,
    pub reference: bool,
}

/// The parameter settings: the phantom's hidden ones and two departures from them, each a
/// case the default solve converges on at the default resolution (so the reference does
/// too). The bladder's volumes are absolute, the same for every mesh.
fn settings(truth: Params) -> Vec<(String, Params)> {
    vec![
        ("hidden".into(), truth),
        ("half force, no padding".into(), Params { force: truth.force.map(|f| 0.5 * f), padding: [0.0; 4], ..truth }),
        (
            "stiffer, fuller".into(),
            Params {
                vagina_uterus_modulus: 2.5 * truth.vagina_uterus_modulus,
                bladder_modulus: 2.5 * truth.bladder_modulus,
                padding: [10.0, 10.0, 10.0, 0.0],
                bladder_volume: truth.bladder_volume + 20.0,
                ..truth
            },
        ),
    ]
}

/// A prepared mesh: its size and its start state's Dice, which says how much of a run's
/// error is the organs' shape at this resolution rather than the mechanics.
#[derive(Clone, Debug, Serialize)]
pub struct Mesh {
    pub resolution: f64,
    pub nodes: usize,
    pub tets: usize,
    pub start_dice: [f64; 2],
}

pub struct Bench {
    pub meshes: Vec<Mesh>,
    /// The parameter settings by name, in the study's units.
    pub settings: Vec<(String, Params)>,
    pub rows: Vec<Row>,
    /// Resolution and method name of the reference.
    pub reference: (f64, String),
    pub seconds: f64,
}

/// Writes `out` (which must not exist) whole or not at all: the phantom's case, its
/// scenes, `accuracy.csv`, `meshes.csv` and the chart `accuracy.png` / `.svg`.
pub fn run(o: &Options, out: &Path) -> Result<Bench> {
    o.check()?;
    let mut bench = None;
    write_folder_atomically(out, |dir: &Path| -> Result<()> {
        bench = Some(measure(o, dir)?);
        Ok(())
    })?;
    bench.context("the benchmark wrote nothing")
}

fn measure(o: &Options, out: &Path) -> Result<Bench> {
    let started = std::time::Instant::now();
    let case_dir = out.join("case");
    eprintln!("writing phantom {} ...", o.case);
    let made = phantom::make(&o.case, &case_dir, &PrepareOptions::default())?;
    let case = Case::read(&case_dir)?;
    let mut resolutions = o.resolutions.clone();
    resolutions.sort_by(f64::total_cmp);
    resolutions.dedup();
    let mut bundles: Vec<(f64, Bundle)> = Vec::new();
    let mut meshes = Vec::new();
    for &r in &resolutions {
        eprintln!("preparing at resolution {r} ...");
        let (bundle, _) = prepare(&case, &PrepareOptions::with_resolution(r)?)
            .with_context(|| format!("preparing {} at resolution {r}", case_dir.display()))?;
        bundle.write(&out.join(format!("scene-{r}.scene")))?;
        let q = [&bundle.report.vagina_uterus, &bundle.report.bladder];
        meshes.push(Mesh {
            resolution: r,
            nodes: q.iter().map(|q| q.nodes).sum(),
            tets: q.iter().map(|q| q.tets).sum(),
            start_dice: bundle.report.start_dice,
        });
        bundles.push((r, bundle));
    }
    let settings = settings(made.truth);
    let finest = *resolutions.last().expect("checked");
    let tightest = o.tolerances.iter().copied().fold(f64::INFINITY, f64::min);
    let reference_method = Method::QuasiStatic(tightest);
    let reference = (finest, reference_method.name());
    let mut rows = Vec::new();
    let limits = Limits { iterations: o.iterations, wall_clock: o.wall_clock, threads: 1 };
    for (r, bundle) in bundles {
        let methods = o.methods(r);
        let evaluation = Evaluation::new(bundle, limits).map_err(|e| anyhow::anyhow!("{e}"))?;
        let b = &evaluation.bundle;
        let sweeping = SweepOptions { wall_clock: o.wall_clock, ..SweepOptions::default() };
        for (setting, p) in &settings {
            for m in &methods {
                let outcome = simulate_with(&b.scene, &b.padding, p, &m.loading(o), &sweeping)?;
                let (dice, _) = evaluation.score(&outcome.positions);
                let succeeded = outcome.status.is_converged();
                let row = Row {
                    setting: setting.clone(),
                    resolution: r,
                    method: m.name(),
                    status: outcome.status.to_string(),
                    succeeded,
                    dice,
                    iterations: outcome.iterations,
                    steps: outcome.steps,
                    seconds: outcome.seconds,
                    error: None,
                    reference: r == finest && *m == reference_method,
                };
                eprintln!(
                    "  {setting:<24} {r:<4} {:<30} {:<40} Dice {:.4} {:.4}  {:.1} s",
                    row.method, row.status, dice[0], dice[1], row.seconds
                );
                rows.push(row);
            }
        }
    }
    errors(&mut rows);
    std::fs::write(out.join("accuracy.csv"), csv(&rows))?;
    let mut m = String::from("resolution,nodes,tets,start_dice_vagina_uterus,start_dice_bladder\n");
    for x in &meshes {
        let _ = writeln!(m, "{},{},{},{},{}", x.resolution, x.nodes, x.tets, x.start_dice[0], x.start_dice[1]);
    }
    std::fs::write(out.join("meshes.csv"), m)?;
    let bench = Bench { meshes, settings, rows, reference, seconds: started.elapsed().as_secs_f64() };
    render!(&out.join("accuracy"), SIZE, |root: &DrawingArea<_, Shift>| draw(root, &o.case, &bench))?;
    Ok(bench)
}

/// Each row's error against its setting's reference, where that reference succeeded.
fn errors(rows: &mut [Row]) {
    let references: Vec<(String, [f64; 2])> =
        rows.iter().filter(|r| r.reference && r.succeeded).map(|r| (r.setting.clone(), r.dice)).collect();
    for row in rows.iter_mut() {
        if let Some((_, d)) = references.iter().find(|(s, _)| *s == row.setting) {
            row.error = Some((row.dice[0] - d[0]).abs().max((row.dice[1] - d[1]).abs()));
        }
    }
}

fn csv(rows: &[Row]) -> String {
    let mut s = String::from(
        "setting,resolution,method,status,succeeded,dice_vagina_uterus,dice_bladder,iterations,steps,seconds,dice_error,reference\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "\"{}\",{},\"{}\",\"{}\",{},{},{},{},{},{:.3},{},{}",
            r.setting,
            r.resolution,
            r.method,
            r.status.replace('"', "'"),
            r.succeeded,
            r.dice[0],
            r.dice[1],
            r.iterations,
            r.steps,
            r.seconds,
            r.error.map_or(String::new(), |e| e.to_string()),
            r.reference
        );
    }
    s
}

/// Per resolution and method: runs, failures, the median seconds and the median and
/// largest error of the runs that succeeded.
pub struct Summary {
    pub resolution: f64,
    pub method: String,
    pub runs: usize,
    pub failures: usize,
    pub median_seconds: f64,
    pub median_error: Option<f64>,
    pub max_error: Option<f64>,
}

pub fn summary(rows: &[Row]) -> Vec<Summary> {
    distinct(rows.iter().map(|r| (r.resolution, r.method.clone())))
        .into_iter()
        .map(|(resolution, method)| {
            let of: Vec<&Row> = rows.iter().filter(|r| r.resolution == resolution && r.method == method).collect();
            let mut errs: Vec<f64> = of.iter().filter(|r| r.succeeded).filter_map(|r| r.error).collect();
            let mut seconds: Vec<f64> = of.iter().map(|r| r.seconds).collect();
            Summary {
                resolution,
                method,
                runs: of.len(),
                failures: of.iter().filter(|r| !r.succeeded).count(),
                median_seconds: median(&mut seconds).unwrap_or(f64::NAN),
                median_error: median(&mut errs),
                max_error: errs.last().copied(),
            }
        })
        .collect()
}

/// The meshes and the summary as the command prints them.
pub fn table(b: &Bench) -> String {
    let mut t = String::from("resolution  nodes   tets  start Dice vagina-uterus / bladder\n");
    for m in &b.meshes {
        let _ = writeln!(
            t,
            "{:<10}  {:>5}  {:>5}  {:.4} / {:.4}",
            m.resolution, m.nodes, m.tets, m.start_dice[0], m.start_dice[1]
        );
    }
    t.push_str("resolution  method                          runs  failed  median s  median error  max error\n");
    let e = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.4}"));
    for s in summary(&b.rows) {
        let _ = writeln!(
            t,
            "{:<10}  {:<30}  {:>4}  {:>6}  {:>8.2}  {:>12}  {:>9}",
            s.resolution,
            s.method,
            s.runs,
            s.failures,
            s.median_seconds,
            e(s.median_error),
            e(s.max_error)
        );
    }
    t
}

const SIZE: (u32, u32) = (1000, 700);
/// Errors below this are drawn on it: a voxel of a 100 cm^3 organ is 1e-5 of its Dice.
const FLOOR: f64 = 1e-4;

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, case: &str, b: &Bench) -> Result<()> {
    root.fill(&WHITE).map_err(error)?;
    let rows: Vec<&Row> = b.rows.iter().filter(|r| !r.reference).collect();
    let secs = rows.iter().map(|r| r.seconds.max(1e-3));
    let (lo, hi) = secs.fold((f64::INFINITY, 0.0f64), |(a, c), s| (a.min(s), c.max(s)));
    let (lo, hi) = if lo <= hi { (lo / 1.5, hi * 1.5) } else { (0.1, 100.0) };
    let methods = distinct(b.rows.iter().map(|r| r.method.clone()));
    let resolutions = distinct(b.rows.iter().map(|r| r.resolution));
    // A dot's radius grows with the mesh's resolution (its rank among those run).
    let radius = |k: usize| 4 + 3 * k as i32;
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!(
                "{case}: seconds per evaluation against Dice error (reference: {} at resolution {})",
                b.reference.1, b.reference.0
            ),
            (FAMILY, 20),
        )
        .margin(14)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d((lo..hi).log_scale(), (FLOOR * 0.7..1.0).log_scale())
        .map_err(error)?;
    chart
        .configure_mesh()
        .max_light_lines(1)
        .x_desc("seconds per evaluation (one thread)")
        .y_desc("Dice error (larger of the two organs; 1e-4 or less on the floor)")
        .label_style((FAMILY, 15))
        .axis_desc_style((FAMILY, 17))
        .draw()
        .map_err(error)?;
    let at = |r: &Row| (r.seconds.max(1e-3), r.error.unwrap_or(1.0).max(FLOOR));
    for (k, m) in methods.iter().enumerate() {
        let col = PALETTE[k % PALETTE.len()];
        let of = |ok: bool| rows.iter().filter(move |r| r.method == *m && r.succeeded == ok);
        chart
            .draw_series(of(true).map(|r| {
                let p = at(r);
                let rank = resolutions.iter().position(|x| *x == r.resolution).unwrap_or(0);
                EmptyElement::at(p) + Circle::new((0, 0), radius(rank), col.filled())
            }))
            .map_err(error)?
            .label(m.clone())
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, col.filled()));
        chart.draw_series(of(false).map(|r| Cross::new(at(r), 7, col.stroke_width(3)))).map_err(error)?;
    }
    chart
        .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())
        .map_err(error)?
        .label("x: failed (its Dice at the end)")
        .legend(|(x, y)| Cross::new((x + 10, y), 6, BLACK.stroke_width(3)));
    let sizes: Vec<String> =
        resolutions.iter().enumerate().map(|(k, r)| format!("{r}: {} px", 2 * radius(k))).collect();
    chart
        .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())
        .map_err(error)?
        .label(format!("dot size: mesh resolution ({})", sizes.join(", ")))
        .legend(|(x, y)| Circle::new((x + 10, y), 4, BLACK.stroke_width(1)));
    chart
        .configure_series_labels()
        .label_font((FAMILY, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerLeft)
        .draw()
        .map_err(error)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(setting: &str, resolution: f64, method: &str, dice: [f64; 2], ok: bool, reference: bool) -> Row {
        Row {
            setting: setting.into(),
            resolution,
            method: method.into(),
            status: String::new(),
            succeeded: ok,
            dice,
            iterations: 0,
            steps: 0,
            seconds: resolution,
            error: None,
            reference,
        }
    }

    #[test]
    fn errors_are_against_the_settings_own_reference_and_summaries_leave_failures_out() {
        let mut rows = vec![
            row("a", 2.0, "q 1e-9", [0.80, 0.70], true, true),
            row("b", 2.0, "q 1e-9", [0.60, 0.50], true, true),
            row("a", 1.0, "q 1e-9", [0.79, 0.72], true, false),
            row("b", 1.0, "q 1e-9", [0.60, 0.46], true, false),
            row("a", 1.0, "explicit", [0.10, 0.70], false, false),
            row("c", 1.0, "q 1e-9", [0.5, 0.5], true, false),
        ];
        errors(&mut rows);
        let e: Vec<Option<f64>> = rows.iter().map(|r| r.error.map(|e| (e * 1e6).round() / 1e6)).collect();
        assert_eq!(e, vec![Some(0.0), Some(0.0), Some(0.02), Some(0.04), Some(0.7), None]);
        let s = summary(&rows);
        let q = s.iter().find(|s| s.resolution == 1.0 && s.method == "q 1e-9").unwrap();
        assert_eq!((q.runs, q.failures), (3, 0));
        assert!((q.median_error.unwrap() - 0.03).abs() < 1e-9 && (q.max_error.unwrap() - 0.04).abs() < 1e-9);
        let x = s.iter().find(|s| s.method == "explicit").unwrap();
        assert_eq!((x.failures, x.median_error, x.max_error), (1, None, None));
    }

    #[test]
    fn bad_options_are_named() {
        let o = Options { resolutions: vec![0.1], ..Options::default() };
        assert!(o.check().unwrap_err().to_string().contains("--resolutions: 0.1"));
        let o = Options { tolerances: vec![0.0], ..Options::default() };
        assert!(o.check().unwrap_err().to_string().contains("--tolerances: 0"));
        let o = Options { case: "patient9".into(), ..Options::default() };
        assert!(o.check().unwrap_err().to_string().contains("`patient9`"));
        let o = Options { resolutions: vec![0.7, 1.4, 2.0], ..Options::default() };
        assert_eq!(o.dynamic_resolution(), 0.7);
        assert_eq!(o.methods(1.4).len(), 3);
        assert_eq!(o.methods(0.7).len(), 5);
    }
}
