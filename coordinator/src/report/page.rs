//! The report's tables and its page: per case, the selected solutions' parameters (with
//! units) and scores as CSV, the aggregated front as CSV, and one HTML page that shows the
//! pictures and the tables together, readable without any tool but a browser.

use super::figure::colour;
use super::front::{Fronts, Id, Pool, Solution};
use super::{Case, Resimulated, Written};
use crate::dispatch::percentile;
use anyhow::{Context, Result};
use brachyfit_common::placement;
use std::fmt::Write as _;
use std::path::Path;

fn write_file(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn number(x: Option<f64>, digits: usize) -> String {
    x.filter(|v| v.is_finite()).map_or_else(String::new, |v| format!("{v:.digits$}"))
}

fn header() -> String {
    let mut h = String::from("id,run,generation,index");
    for k in 0..placement::NAMES.len() {
        let _ = write!(h, ",{}", placement::label(k));
    }
    h.push_str(",dice_vagina_uterus,dice_bladder,rms_vagina_uterus (mm),rms_bladder (mm),violation,status,seconds");
    h
}

fn row(s: &Solution) -> String {
    let mut r = format!("{},{},{},{}", s.id, s.id.run, s.id.generation, s.id.index);
    for x in &s.params {
        let _ = write!(r, ",{x}");
    }
    let _ = write!(
        r,
        ",{},{},{},{},{},{},{}",
        s.dice[0],
        s.dice[1],
        number(s.rms[0], 3),
        number(s.rms[1], 3),
        s.violation,
        s.status,
        s.seconds
    );
    r
}

/// `solutions.csv` (the selected and the best mean Dice) and `front.csv` (the aggregated
/// front) in the case's folder.
pub fn tables(dir: &Path, case: &Case, fronts: &Fronts, resimulated: &[Resimulated]) -> Result<()> {
    let mut text = format!("{},selected,colour,best_mean,reproduced\n", header());
    for i in listed(fronts) {
        let s = &case.solutions[i];
        let k = fronts.selected.iter().position(|&j| j == i);
        let reproduced = resimulated.iter().find(|r| r.id == s.id).is_some_and(|r| r.reproduced);
        let _ = writeln!(
            text,
            "{},{},{},{},{}",
            row(s),
            k.map_or(String::new(), |k| (k + 1).to_string()),
            k.map_or(String::new(), hex),
            fronts.best_average == Some(i),
            reproduced
        );
    }
    write_file(&dir.join("solutions.csv"), &text)?;
    let mut text = format!("{}\n", header());
    for &i in &fronts.aggregated {
        let _ = writeln!(text, "{}", row(&case.solutions[i]));
    }
    write_file(&dir.join("front.csv"), &text)
}

/// The selected solutions, then the best mean Dice if it is not one of them.
fn listed(fronts: &Fronts) -> Vec<usize> {
    let mut l = fronts.selected.clone();
    l.extend(fronts.best_average.filter(|b| !l.contains(b)));
    l
}

fn hex(k: usize) -> String {
    let c = colour(k);
    format!("#{:02x}{:02x}{:02x}", c.0, c.1, c.2)
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// `index.html`: every case's summary, pictures and tables.
pub fn index(dir: &Path, cases: &[Case], written: &[Written], chosen: Option<Id>) -> Result<()> {
    let mut h = String::from(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>brachyfit report</title><style>\
         body{font-family:sans-serif;margin:2em;max-width:1600px}table{border-collapse:collapse;margin:1em 0}\
         td,th{border:1px solid #bbb;padding:3px 7px;text-align:right}th{background:#eee}\
         td.l,th.l{text-align:left}img{max-width:100%;border:1px solid #ddd}.swatch{display:inline-block;width:1em;height:1em;vertical-align:middle}\
         </style></head><body><h1>brachyfit report</h1>\n",
    );
    for (c, w) in cases.iter().zip(written) {
        let f = &w.fronts;
        let s = &c.seconds;
        let ok = c.solutions.iter().filter(|s| s.violation == 0.0).count();
        let _ = write!(
            h,
            "<h2>{name}</h2><p>scene <code>{scene}</code>; {runs} run(s) of budget {budget}; {n} evaluations: \
             {ok} succeeded, {infeasible} failed with a graded violation, {failed} without a result. \
             Seconds per evaluation: median {med:.1} (10th-90th percentile {p10:.1}-{p90:.1}); \
             Newton iterations per evaluation at most {iters}; {stops} stop(s) by the wall clock of \
             {limit} s (each handed out again, a task's third recorded as its failure).</p>\
             <p>Pre-optimisation: Dice vagina-uterus {d0:.3}, bladder {d1:.3}; RMS {r0:.2} mm, {r1:.2} mm.</p>",
            name = escape(&c.name),
            scene = c.scene,
            runs = c.runs.len(),
            budget = join(c.runs.iter().map(|r| r.budget)),
            n = s.len(),
            infeasible = c.solutions.len() - ok,
            failed = c.failed,
            med = percentile(s, 0.5),
            p10 = percentile(s, 0.1),
            p90 = percentile(s, 0.9),
            iters = join(c.runs.iter().map(|r| r.iterations)),
            stops = c.stops,
            limit = join(c.runs.iter().map(|r| r.timeout_seconds)),
            d0 = w.start_dice[0],
            d1 = w.start_dice[1],
            r0 = w.start_rms[0],
            r1 = w.start_rms[1],
        );
        let _ = writeln!(h, "<p>Outcomes: {}.</p>", escape(&outcomes(&c.solutions)));
        // Which code and machine the stored bits came from, beside the re-simulations' own.
        let builds = join(c.runs.iter().map(|r| r.build.as_deref().unwrap_or("not recorded")));
        let _ = writeln!(
            h,
            "<p>Evaluated by: {}. Simulated again here by: {}.</p>",
            escape(&builds),
            escape(crate::identity::this_build())
        );
        if let Some(rule) = held_to_the_start(c) {
            let _ = write!(h, "<p>{}</p>", escape(&rule));
        }
        match f.pool {
            Pool::Feasible => {}
            Pool::Succeeded => h.push_str(
                "<p><b>No simulation beat the start on both organs yet:</b> the fronts below are of those that \
                 succeeded.</p>",
            ),
            Pool::LeastViolation => h.push_str(
                "<p><b>No simulation succeeded yet:</b> the fronts below are of the least-violating evaluations.</p>",
            ),
        }
        let folder = &w.folder;
        let progress = escape(&progress_line(w));
        let _ = write!(
            h,
            "<p><a href=\"{folder}/front.svg\"><img src=\"{folder}/front.png\" width=\"600\"></a></p>\
             <p><a href=\"{folder}/views.svg\"><img src=\"{folder}/views.png\"></a></p>\
             <p><a href=\"{folder}/progress.svg\"><img src=\"{folder}/progress.png\" width=\"600\"></a></p>\
             <p>{progress}</p>\
             <table><tr><th></th><th class=\"l\">solution</th>"
        );
        for k in 0..placement::NAMES.len() {
            let _ = write!(h, "<th>{}</th>", escape(&placement::label(k)));
        }
        h.push_str("<th>Dice vagina-uterus</th><th>Dice bladder</th><th>RMS vagina-uterus (mm)</th><th>RMS bladder (mm)</th><th class=\"l\">status</th><th>s</th><th class=\"l\">simulated again</th></tr>\n");
        for i in listed(f) {
            let sol = &c.solutions[i];
            let swatch =
                f.selected.iter().position(|&j| j == i).map_or(String::new(), |k| {
                    format!("<span class=\"swatch\" style=\"background:{}\"></span>", hex(k))
                });
            let best = if f.best_average == Some(i) { " (best mean Dice)" } else { "" };
            let _ = write!(h, "<tr><td>{swatch}</td><td class=\"l\">{}{best}</td>", sol.id);
            for x in &sol.params {
                let _ = write!(h, "<td>{}</td>", significant(*x));
            }
            let again = match w.resimulated.iter().find(|r| r.id == sol.id) {
                Some(r) if r.reproduced => "same bits".to_string(),
                Some(r) if r.scored.is_some() => "<b>different bits</b>".to_string(),
                Some(r) => format!("failed: {}", escape(r.error.as_deref().unwrap_or(""))),
                None => String::new(),
            };
            let _ = writeln!(
                h,
                "<td>{:.4}</td><td>{:.4}</td><td>{}</td><td>{}</td><td class=\"l\">{}</td><td>{:.1}</td><td class=\"l\">{again}</td></tr>",
                sol.dice[0],
                sol.dice[1],
                number(sol.rms[0], 2),
                number(sol.rms[1], 2),
                escape(&sol.status),
                sol.seconds
            );
        }
        let _ = write!(
            h,
            "</table><p>Tables: <a href=\"{folder}/solutions.csv\">solutions.csv</a> (these), \
             <a href=\"{folder}/front.csv\">front.csv</a> (the aggregated front, {} solutions); \
             deformed meshes in <code>{folder}/meshes/</code> (VTU).</p>\n",
            f.aggregated.len()
        );
    }
    if let Some(id) = chosen {
        let _ = write!(
            h,
            "<h2>Deformation of solution {id}</h2><p>In <code>solution-{id}/</code>: <code>displacement.nii.gz</code> \
             ({}), <code>warped-diagnostic.nii.gz</code> (the diagnostic label map resampled through it), the \
             simulated meshes and masks, and <code>deformation.json</code>.</p>\n",
            escape(super::deformation::CONVENTION)
        );
    }
    h.push_str("</body></html>\n");
    write_file(&dir.join("index.html"), &h)
}

/// Where each run's hypervolume stands and when it last grew: whether more evaluations
/// were still buying anything.
fn progress_line(w: &Written) -> String {
    let runs: Vec<String> = w
        .progress
        .iter()
        .map(|r| {
            let n = r.hypervolume.len();
            let h = r.hypervolume.last().copied().unwrap_or(0.0);
            match r.last_improved() {
                Some(k) => format!("run {}: {h:.4} after {n} evaluations, last grown at evaluation {k}", r.run),
                None => format!("run {}: no success in {n} evaluations", r.run),
            }
        })
        .collect();
    format!(
        "Hypervolume (the area the front dominates in Dice space from 0, 0; the pre-optimisation state alone {:.4}): {}.",
        w.start_hypervolume,
        runs.join("; ")
    )
}

/// What the case's runs were held to, where any had to beat the start on both organs: the
/// page says so, since a front under that rule means something other than the study's.
fn held_to_the_start(c: &Case) -> Option<String> {
    let held: Vec<i64> = c.runs.iter().filter(|r| r.improve_on.is_some()).map(|r| r.id).collect();
    let succeeded = |s: &&Solution| s.violation == 0.0 && held.contains(&s.id.run);
    let ok = c.solutions.iter().filter(succeeded).count();
    let better = c.solutions.iter().filter(succeeded).filter(|s| s.feasible).count();
    if held.is_empty() {
        None
    } else if held.len() == c.runs.len() {
        Some(format!(
            "The fronts are of the settings better than the start on both organs: {better} of the {ok} that succeeded."
        ))
    } else {
        Some(format!(
            "{} of the {} runs were held to settings better than the start on both organs: the fronts take {better} of \
             those runs' {ok} successes (the ones that beat it) and every success of the other runs.",
            held.len(),
            c.runs.len()
        ))
    }
}

/// How the evaluations ended, by status and stage, with their mean seconds and share of
/// the time: where a study's time goes.
fn outcomes(solutions: &[Solution]) -> String {
    let mut groups: Vec<(String, usize, f64)> = Vec::new();
    for s in solutions {
        let key = if s.status == "converged" { s.status.clone() } else { format!("{} while {}", s.status, s.stage) };
        match groups.iter_mut().find(|g| g.0 == key) {
            Some(g) => {
                g.1 += 1;
                g.2 += s.seconds;
            }
            None => groups.push((key, 1, s.seconds)),
        }
    }
    groups.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    // The share of the time says where a week goes, which the count hides: on
    // patient1-utrecht's first 468 evaluations the loadings stopped at the iteration budget
    // were a tenth of them and 43% of the time, and that budget is the user's to set.
    let total: f64 = groups.iter().map(|g| g.2).sum();
    let parts: Vec<String> = groups
        .iter()
        .map(|(k, n, t)| {
            let share = if total > 0.0 { 100.0 * t / total } else { 0.0 };
            format!("{k} {n} (mean {:.1} s, {share:.0}% of the time)", t / *n as f64)
        })
        .collect();
    if parts.is_empty() { "none yet".into() } else { parts.join("; ") }
}

/// Distinct values, in order, as `a, b`.
fn join<T: PartialEq + std::fmt::Display>(values: impl Iterator<Item = T>) -> String {
    let mut seen: Vec<T> = Vec::new();
    for v in values {
        if !seen.contains(&v) {
            seen.push(v);
        }
    }
    seen.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(", ")
}

/// Four significant digits, without an exponent for the study's magnitudes.
fn significant(x: f64) -> String {
    if x == 0.0 {
        return "0".into();
    }
    let digits = (3 - x.abs().log10().floor() as i32).clamp(0, 6) as usize;
    format!("{x:.digits$}")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A result of `run` with what the page's summaries read.
    fn solution(run: i64, status: &str, stage: &str, seconds: f64, violation: f64, feasible: bool) -> Solution {
        let id = Id { run, generation: 0, index: 0 };
        Solution {
            feasible,
            status: status.into(),
            stage: stage.into(),
            seconds,
            ..Solution::example(id, [0.5, 0.5], violation)
        }
    }

    #[test]
    fn outcomes_group_by_status_and_stage_most_common_first() {
        let s = |status, stage, seconds| solution(1, status, stage, seconds, 0.0, true);
        let all = [
            s("converged", "loading", 10.0),
            s("not-converged", "padding", 4.0),
            s("not-converged", "padding", 6.0),
            s("not-converged", "loading", 90.0),
        ];
        assert_eq!(
            outcomes(&all),
            "not-converged while padding 2 (mean 5.0 s, 9% of the time); converged 1 (mean 10.0 s, 9% of the time); \
             not-converged while loading 1 (mean 90.0 s, 82% of the time)"
        );
        assert_eq!(outcomes(&[]), "none yet");
    }

    #[test]
    fn the_page_says_which_runs_had_to_beat_the_start() {
        let s = |run, violation, feasible| solution(run, "converged", "loading", 1.0, violation, feasible);
        let run = |id: i64, held: bool| super::super::Run {
            id,
            budget: 10,
            iterations: 600,
            timeout_seconds: 600.0,
            improve_on: held.then(|| vec![0.3, 0.1]),
            build: None,
        };
        let case = |runs| Case {
            name: "p".into(),
            scene: "s".into(),
            bundle: vec![],
            runs,
            // Run 1's: one success better than the start, one not, one failure; run 2's: one success.
            solutions: vec![s(1, 0.0, true), s(1, 0.0, false), s(1, 2.0, false), s(2, 0.0, true)],
            failed: 0,
            seconds: vec![],
            stops: 0,
        };
        assert_eq!(held_to_the_start(&case(vec![run(1, false), run(2, false)])), None);
        assert_eq!(
            held_to_the_start(&case(vec![run(1, true), run(2, true)])).unwrap(),
            "The fronts are of the settings better than the start on both organs: 2 of the 3 that succeeded."
        );
        let mixed = held_to_the_start(&case(vec![run(1, true), run(2, false)])).unwrap();
        assert!(
            mixed.starts_with("1 of the 2 runs were held") && mixed.contains("take 1 of those runs' 2 successes"),
            "{mixed}"
        );
    }
}
