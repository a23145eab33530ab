//! `brachyfit report`: what a study found, read from its store, as the study reported it.
//! Per case (scene), the approximation fronts of all its runs, five solutions spread along
//! the aggregated front, orthogonal views of their contours, tables of their parameters and
//! scores, and their deformed meshes; for one chosen solution, the dense deformation field
//! that validates a registration.
//!
//! The store holds parameters and scores, not meshes: the selected solutions are simulated
//! again from their parameters (bit-identical by contract, and checked: a solution whose
//! objectives do not come back to the same bits is marked so in the tables).

mod chart;
mod deformation;
pub mod figure;
pub mod front;
mod page;
pub mod progress;
mod views;

use crate::store::Store;
use anyhow::{Context, Result, bail};
use brachyfit_case::bundle::Bundle;
use brachyfit_case::evaluation::{Evaluation, Limits, Scored, masks};
use brachyfit_case::simulate::Params;
use brachyfit_common::outcome::{Class, Outcome};
use brachyfit_common::problem::ProblemSpec;
use figure::{colour, render};
use front::{Fronts, Id, Solution};
use plotters::prelude::IntoDrawingArea;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

pub struct ReportOptions {
    pub db: PathBuf,
    pub out: PathBuf,
    pub solution: Option<Id>,
    /// Export the solution's deformation even if its simulation did not succeed.
    pub allow_failed: bool,
    /// Threads for the re-simulations (any number gives the same bits).
    pub threads: usize,
}

/// One run of a case: what bounded its evaluations, which its re-simulations repeat.
pub struct Run {
    pub id: i64,
    pub budget: u64,
    pub iterations: usize,
    pub timeout_seconds: f64,
    /// The start's objectives, where the run had to beat them.
    pub improve_on: Option<Vec<f64>>,
    /// The build that evaluated it (`identity`), where recorded.
    pub build: Option<String>,
}

/// One case's runs, as read from the store.
pub struct Case {
    pub name: String,
    pub scene: String,
    pub bundle: Vec<u8>,
    pub runs: Vec<Run>,
    pub solutions: Vec<Solution>,
    /// Evaluations without a result (the worker reported an error).
    pub failed: usize,
    /// Every evaluation's wall time (s), sorted.
    pub seconds: Vec<f64>,
    /// How many times the wall clock stopped a task (each handed out again but a task's
    /// third, which is its result).
    pub stops: u64,
}

impl Case {
    /// The stored scene, checked against its digest.
    fn decode(&self) -> Result<Bundle> {
        let (bundle, _) = Bundle::from_file_bytes(&self.bundle, Some(&self.scene))
            .map_err(|e| anyhow::anyhow!("case {}'s stored scene: {e}", self.name))?;
        Ok(bundle)
    }
}

/// A selected solution simulated again.
pub struct Resimulated {
    pub id: Id,
    pub scored: Option<Scored>,
    /// Whether the objectives and the violation came back to the stored bits.
    pub reproduced: bool,
    pub error: Option<String>,
}

/// `brachyfit report`: writes the report and prints where, with one JSON line.
pub async fn report(o: ReportOptions) -> Result<()> {
    let started = std::time::Instant::now();
    let cases = write_report(&o).await?;
    let seconds = started.elapsed().as_secs_f64();
    println!("report written to {} in {seconds:.1} s", o.out.display());
    println!("{}", serde_json::json!({ "report": o.out, "cases": cases, "seconds": seconds }));
    Ok(())
}

/// Writes the report of `o.db` into `o.out`, created whole; returns the cases' folders.
pub async fn write_report(o: &ReportOptions) -> Result<Vec<String>> {
    if o.out.exists() {
        bail!("{}: already exists; choose a new folder for the report", o.out.display());
    }
    let store = Store::open(&o.db, false).await?;
    let cases = read(&store, &o.db).await?;
    if let Some(id) = o.solution {
        let Some((case, s)) = cases.iter().find_map(|c| c.solutions.iter().find(|s| s.id == id).map(|s| (c, s))) else {
            bail!(
                "--solution {id}: {} has no evaluation {id} with a result (run {}, generation {}, index {})",
                o.db.display(),
                id.run,
                id.generation,
                id.index
            );
        };
        // Checked before the hours of simulating the report's solutions again.
        if s.violation != 0.0 && !o.allow_failed {
            bail!(
                "--solution {id}: its simulation did not succeed ({}, violation {}), so its end state is no equilibrium and no ground truth; choose one with violation 0 (the front's solutions, listed in each case's solutions.csv), or pass --allow-failed for the state it reached",
                s.status,
                s.violation
            );
        }
        if case.decode()?.diagnostic.is_none() {
            bail!(
                "--solution {id}: case {}'s scene was prepared before scenes kept the diagnostic frame, which the deformation maps to; prepare the case again",
                case.name
            );
        }
    }
    let chosen = o.solution.map(|id| Chosen { id, allow_failed: o.allow_failed });
    let (out, threads) = (o.out.clone(), o.threads);
    tokio::task::spawn_blocking(move || {
        let mut names = Vec::new();
        brachyfit_case::file::write_folder_atomically(&out, |dir: &Path| -> Result<()> {
            names = write(dir, &cases, chosen, threads)?;
            Ok(())
        })
        .map(|()| names)
    })
    .await
    .context("the report's task")?
}

/// The placement runs of the store, grouped by scene.
async fn read(store: &Store, db: &Path) -> Result<Vec<Case>> {
    let mut cases: BTreeMap<String, Case> = BTreeMap::new();
    for row in store.runs().await? {
        let definition =
            store.problem(&row.problem).await?.with_context(|| format!("run {}'s problem is missing", row.id))?;
        let spec = ProblemSpec::from_json(&definition).with_context(|| format!("run {}'s problem", row.id))?;
        let ProblemSpec::Placement { scene, case, iterations, timeout_seconds, improve_on } = spec else { continue };
        if !cases.contains_key(&scene) {
            let bundle =
                store.scene(&scene).await?.with_context(|| format!("run {}'s scene {scene} is not stored", row.id))?;
            let c = Case {
                name: case,
                scene: scene.clone(),
                bundle,
                runs: vec![],
                solutions: vec![],
                failed: 0,
                seconds: vec![],
                stops: 0,
            };
            cases.insert(scene.clone(), c);
        }
        let c = cases.get_mut(&scene).expect("inserted above");
        c.runs.push(Run {
            id: row.id,
            budget: row.budget,
            iterations,
            timeout_seconds,
            improve_on: improve_on.clone(),
            build: row.build.clone(),
        });
        c.stops += store.stops(row.id, None).await?.iter().map(|s| u64::from(s.2)).sum::<u64>();
        for e in store.evaluations(row.id, None).await? {
            c.seconds.push(e.seconds);
            let (Some(objectives), Some(violation)) = (&e.objectives, e.violation) else {
                c.failed += 1;
                continue;
            };
            let &[f1, f2] = &objectives[..] else {
                bail!("run {}: an evaluation has {} objectives where a placement has 2", row.id, objectives.len());
            };
            let details: serde_json::Value =
                e.details.as_deref().and_then(|d| serde_json::from_str(d).ok()).unwrap_or_default();
            let rms = |k: usize| details["rms"][k].as_f64().filter(|v| v.is_finite());
            c.solutions.push(Solution {
                id: Id { run: e.run_id, generation: e.generation, index: e.index },
                params: e.params.clone(),
                objectives: [f1, f2],
                dice: [1.0 - f1, 1.0 - f2],
                rms: [rms(0), rms(1)],
                violation,
                feasible: feasible(&objectives[..], violation, improve_on.as_deref()),
                status: details["status"].as_str().unwrap_or("unknown").to_string(),
                stage: details["stage"].as_str().unwrap_or("unknown").to_string(),
                seconds: e.seconds,
            });
        }
    }
    for c in cases.values_mut() {
        c.seconds.sort_by(f64::total_cmp);
    }
    if cases.is_empty() {
        bail!(
            "{} holds no applicator-placement runs; a report is of placements (a benchmark run's results export with `brachyfit export`)",
            db.display()
        );
    }
    Ok(cases.into_values().collect())
}

/// Whether the optimiser ranked a stored result feasible: by the one rule it uses
/// (`Outcome::improving_on`), so the report's fronts are the ones the runs searched for.
fn feasible(objectives: &[f64], violation: f64, improve_on: Option<&[f64]>) -> bool {
    let outcome = Outcome::Evaluated { objectives: objectives.to_vec(), violation };
    outcome.improving_on(improve_on).class() == Class::Feasible
}

/// A folder name for each case: its name, made unique by its scene's digest where two
/// cases' names come to the same folder (`patient 1` and `patient_1` as much as two scenes
/// of one case).
fn folders(cases: &[Case]) -> Vec<String> {
    let clean = |s: &str| -> String {
        s.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect()
    };
    cases
        .iter()
        .map(|c| {
            let shared = cases.iter().filter(|d| clean(&d.name) == clean(&c.name)).count() > 1;
            if shared { format!("{}-{}", clean(&c.name), &c.scene[..8]) } else { clean(&c.name) }
        })
        .collect()
}

/// One case written, for the page.
pub struct Written {
    pub folder: String,
    pub fronts: Fronts,
    pub start_dice: [f64; 2],
    pub start_rms: [f64; 2],
    pub resimulated: Vec<Resimulated>,
    pub progress: Vec<progress::RunProgress>,
    pub start_hypervolume: f64,
}

/// The solution whose deformation is exported (`--solution`, `--allow-failed`).
#[derive(Clone, Copy)]
struct Chosen {
    id: Id,
    allow_failed: bool,
}

fn write(dir: &Path, cases: &[Case], chosen: Option<Chosen>, threads: usize) -> Result<Vec<String>> {
    let names = folders(cases);
    let mut written = Vec::new();
    for (case, folder) in cases.iter().zip(&names) {
        written.push(write_case(dir, folder, case, chosen, threads)?);
    }
    page::index(dir, cases, &written, chosen.map(|c| c.id))?;
    Ok(names)
}

/// One case's folder in `dir` (and, if `chosen` is one of its solutions, its deformation).
fn write_case(dir: &Path, folder: &str, case: &Case, chosen: Option<Chosen>, threads: usize) -> Result<Written> {
    let out = &dir.join(folder);
    std::fs::create_dir_all(out.join("meshes")).with_context(|| format!("creating {}", out.display()))?;
    let bundle = case.decode()?;
    // One evaluation per distinct bound on the runs' solves (a case's runs may differ in
    // their iteration budgets), each preparing the targets (half a second).
    let bound = |run: &Run| (run.iterations, run.timeout_seconds.to_bits());
    let mut evaluations: Vec<((usize, u64), Evaluation)> = Vec::new();
    for run in &case.runs {
        if evaluations.iter().any(|(b, _)| *b == bound(run)) {
            continue;
        }
        let limits = Limits {
            iterations: run.iterations,
            wall_clock: Duration::from_secs_f64(run.timeout_seconds),
            threads: threads.max(1),
        };
        let e = Evaluation::new(bundle.clone(), limits).map_err(|e| anyhow::anyhow!("case {}: {e}", case.name))?;
        evaluations.push((bound(run), e));
    }
    let run_of = |s: &Solution| case.runs.iter().find(|r| r.id == s.id.run).expect("a solution's run is the case's");
    let evaluation_of =
        |s: &Solution| &evaluations.iter().find(|(b, _)| *b == bound(run_of(s))).expect("an evaluation per bound").1;
    let b = &bundle;
    let (start_dice, start_rms) = crate::cases::start_score(&evaluations[0].1);
    let fronts = front::fronts(&case.solutions);
    let mut wanted: Vec<usize> = fronts.selected.clone();
    let chosen_here = chosen.and_then(|c| case.solutions.iter().position(|s| s.id == c.id));
    for i in fronts.best_average.into_iter().chain(chosen_here) {
        if !wanted.contains(&i) {
            wanted.push(i);
        }
    }
    let mut resimulated = Vec::new();
    for &i in &wanted {
        let s = &case.solutions[i];
        eprintln!("{}: simulating solution {} again", case.name, s.id);
        resimulated.push(resimulate(evaluation_of(s), s, run_of(s).build.as_deref()));
    }
    for r in &resimulated {
        if let Some(scored) = &r.scored {
            for (k, body) in b.scene.bodies.iter().enumerate() {
                let path = out.join("meshes").join(format!("{}-{}.vtu", r.id, body.name));
                brachyfit_case::vtu::write(&path, &body.mesh, Some(&scored.positions[k]))?;
            }
        }
    }
    let chart_data =
        chart::FrontChart { case: &case.name, solutions: &case.solutions, fronts: &fronts, start_dice, start_rms };
    render!(&out.join("front"), chart::SIZE, |root: &_| chart::draw(root, &chart_data))?;
    let progress = progress::progress(&case.solutions);
    let start_hypervolume = progress::start_hypervolume(start_dice);
    let progress_data = progress::ProgressChart { case: &case.name, runs: &progress, start: start_hypervolume };
    render!(&out.join("progress"), progress::SIZE, |root: &_| progress::draw(root, &progress_data))?;
    let path = out.join("progress.csv");
    std::fs::write(&path, progress::csv(&progress)).with_context(|| format!("writing {}", path.display()))?;
    let targets = b.targets.labels().map_err(anyhow::Error::msg)?;
    let labels = [b.targets.vagina_uterus, b.targets.bladder];
    let mut shown = Vec::new();
    for (k, &i) in fronts.selected.iter().enumerate() {
        let Some(scored) = resimulated.iter().find(|r| r.id == case.solutions[i].id).and_then(|r| r.scored.as_ref())
        else {
            continue;
        };
        let m = masks(&b.scene, &scored.positions, &targets.grid, labels)?;
        shown.push((case.solutions[i].id.to_string(), colour(k), m));
    }
    let v = views::Views { case: &case.name, convention: b.convention, targets: &targets, labels, solutions: shown };
    render!(&out.join("views"), views::SIZE, |root: &_| views::draw(root, &v))?;
    page::tables(&out, case, &fronts, &resimulated)?;
    if let Some((i, c)) = chosen_here.zip(chosen) {
        let id = case.solutions[i].id;
        let r = resimulated.iter().find(|r| r.id == id).expect("the chosen solution was simulated");
        let Some(scored) = &r.scored else {
            bail!("--solution {id}: its simulation failed again: {}", r.error.as_deref().unwrap_or("no result"));
        };
        // A stored success simulated again by another build can come back failed.
        if scored.violation != 0.0 && !c.allow_failed {
            bail!(
                "--solution {id}: simulated again, it did not succeed ({}, violation {}), so its end state is no ground truth",
                scored.status,
                scored.violation
            );
        }
        deformation::write(&dir.join(format!("solution-{id}")), b, scored, r.reproduced, &targets)?;
    }

    Ok(Written { folder: folder.to_string(), fronts, start_dice, start_rms, resimulated, progress, start_hypervolume })
}

/// `built_by`: the build that evaluated the solution's run, where recorded; another build
/// is the likely reason for other bits, and the warning says so.
fn resimulate(evaluation: &Evaluation, s: &Solution, built_by: Option<&str>) -> Resimulated {
    let result = Params::from_vector(&s.params).and_then(|p| evaluation.evaluate(&p).map_err(|e| e.to_string()));
    match result {
        Ok(scored) => {
            let bits = |x: [f64; 2]| x.map(f64::to_bits);
            let reproduced =
                bits(scored.objectives()) == bits(s.objectives) && scored.violation.to_bits() == s.violation.to_bits();
            if !reproduced {
                let why = match built_by {
                    Some(b) if b != crate::identity::this_build() => {
                        format!(" (its run was evaluated by another build: {})", crate::identity::difference(b))
                    }
                    _ => String::new(),
                };
                eprintln!("warning: solution {} did not reproduce its stored objectives bit for bit{why}", s.id);
            }
            Resimulated { id: s.id, scored: Some(scored), reproduced, error: None }
        }
        Err(e) => Resimulated { id: s.id, scored: None, reproduced: false, error: Some(e) },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two cases whose names come to the same folder get their scenes' digests, so that
    /// neither overwrites the other's files; a case alone keeps its name.
    #[test]
    fn cases_that_would_share_a_folder_are_told_apart_by_scene() {
        let case = |name: &str, scene: &str| Case {
            name: name.into(),
            scene: scene.repeat(64),
            bundle: Vec::new(),
            runs: Vec::new(),
            solutions: Vec::new(),
            failed: 0,
            seconds: Vec::new(),
            stops: 0,
        };
        let cases =
            [case("patient 1", "a"), case("patient_1", "b"), case("patient1", "c"), case("p1", "d"), case("p1", "e")];
        assert_eq!(
            folders(&cases),
            ["patient_1-aaaaaaaa", "patient_1-bbbbbbbb", "patient1", "p1-dddddddd", "p1-eeeeeeee"]
        );
    }
}
