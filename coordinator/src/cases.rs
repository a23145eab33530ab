//! The case commands: `phantom` writes a built-in synthetic patient's case folder,
//! `prepare` turns a case folder into the scene bundle that runs evaluate, `simulate`
//! evaluates one setting of a scene and writes what it produced; and the placement problem
//! a scene bundle defines.

use crate::daemon::Problem;
use anyhow::{Context, Result};
use brachyfit_case::bundle::Bundle;
use brachyfit_case::definition::Case;
use brachyfit_case::evaluation::{Evaluation, Limits};
use brachyfit_case::file::error;
use brachyfit_case::grid::LabelMap;
use brachyfit_case::prepare::{PrepareOptions, prepare as prepare_case};
use brachyfit_case::simulate::Params;
use brachyfit_common::placement;
use brachyfit_common::problem::ProblemSpec;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

type V = Vector3<f64>;

pub fn phantom(name: &str, out: &Path) -> Result<()> {
    let made = brachyfit_case::phantom::make(name, out, &PrepareOptions::default())?;
    println!(
        "phantom {} written to {} in {:.1} s: planning vagina-uterus {:.1} cm^3, bladder {:.1} cm^3 (placement simulation {})",
        made.name,
        out.display(),
        made.seconds,
        made.planning_volumes[0],
        made.planning_volumes[1],
        made.truth_status
    );
    println!("{}", serde_json::json!({ "phantom": made, "out": out }));
    Ok(())
}

pub fn prepare(dir: &Path, out: &Path, export: Option<&Path>, resolution: f64) -> Result<()> {
    let options = PrepareOptions::with_resolution(resolution).map_err(|e| anyhow::anyhow!("--resolution: {e}"))?;
    let case = Case::read(dir)?;
    if export.is_some_and(|e| e.exists()) {
        let e = export.unwrap_or(Path::new(""));
        return Err(error(e, "already exists; choose a new folder for the export").into());
    }
    // Refused before minutes of meshing, and before the export is written without its scene.
    if out.is_dir() {
        return Err(error(out, "is a folder; --out names the scene file to write").into());
    }
    if export == Some(out) {
        return Err(error(out, "is given as both --out and --export").into());
    }
    let (bundle, timings) = prepare_case(&case, &options).with_context(|| format!("preparing {}", dir.display()))?;
    if let Some(e) = export {
        write_export(&bundle, e)?;
    }
    // The export did not exist before (refused above), so it is ours to take back when the
    // scene it goes with cannot be written.
    let digest = bundle.write(out).inspect_err(|_| {
        if let Some(e) = export {
            let _ = std::fs::remove_dir_all(e);
        }
    })?;
    let r = &bundle.report;
    println!("scene {} from case {} ({digest})", out.display(), bundle.case);
    for (name, q, fixed, dropped) in [
        ("vagina-uterus", &r.vagina_uterus, r.fixed_nodes[0], r.dropped[0]),
        ("bladder", &r.bladder, r.fixed_nodes[1], r.dropped[1]),
    ] {
        println!(
            "  {name:<14} {:>5} nodes {:>6} tets  dihedral {:.1}-{:.1} deg ({} below 10)  {fixed} fixed  islands dropped {} ({:.0} mm^3)",
            q.nodes, q.tets, q.min_dihedral, q.max_dihedral, q.below_10_degrees, dropped.0, dropped.1
        );
    }
    println!(
        "  cavity {} vertices, applicator {} vertices; insertion {} spacers, {} steps, {:.1} s, applicator clearance {:.2} mm",
        r.cavity_vertices,
        r.applicator_vertices,
        r.spacers,
        r.insertion_steps,
        timings.insertion_seconds,
        r.applicator_clearance
    );
    // Which padding diameters do anything and which cannot be swept in, before a run spends
    // evaluations finding out.
    let padding = brachyfit_case::padding::reach(&bundle.scene.bodies[0], &bundle.padding);
    let diameters = |d: fn(&brachyfit_case::padding::Reach) -> f64| {
        padding.iter().map(|r| format!("{:.1}", d(r))).collect::<Vec<_>>().join(", ")
    };
    println!(
        "  padding spheres 1-4 (diameters, mm): touch the wall at {}; held by the fixed base at {}",
        diameters(|r| r.touches),
        diameters(|r| r.held)
    );
    println!(
        "  pre-optimisation Dice: vagina-uterus {:.4}, bladder {:.4}; {:.1} s in all ({:.1} s meshing)",
        r.start_dice[0], r.start_dice[1], timings.total_seconds, timings.meshing_seconds
    );
    println!(
        "{}",
        serde_json::json!({ "scene": out, "digest": digest, "report": r, "padding": padding, "timings": timings })
    );
    Ok(())
}

/// The start state as files a viewer opens: each organ's mesh (VTU) and its mask on the
/// planning grid, and the targets, in a folder created whole.
fn write_export(bundle: &Bundle, dir: &Path) -> Result<()> {
    let start: Vec<Vec<V>> = bundle.scene.bodies.iter().map(|b| b.start_positions().to_vec()).collect();
    brachyfit_case::file::write_folder_atomically(dir, |tmp: &Path| write_state(bundle, &start, tmp, "start").map(drop))
}

/// Each organ's mesh at `positions` as `NAME-TAG.vtu`, both organs' masks on the planning
/// grid as `TAG-masks.nii.gz`, and the targets as `targets.nii.gz`, into `dir`; returns the
/// masks.
pub(crate) fn write_state(bundle: &Bundle, positions: &[Vec<V>], dir: &Path, tag: &str) -> Result<LabelMap> {
    let targets = bundle.targets.labels().map_err(anyhow::Error::msg)?;
    for (k, b) in bundle.scene.bodies.iter().enumerate() {
        brachyfit_case::vtu::write(&dir.join(format!("{}-{tag}.vtu", b.name)), &b.mesh, Some(&positions[k]))?;
    }
    let labels = [bundle.targets.vagina_uterus, bundle.targets.bladder];
    let masks = brachyfit_case::evaluation::masks(&bundle.scene, positions, &targets.grid, labels)?;
    brachyfit_case::nifti::write_labels(&dir.join(format!("{tag}-masks.nii.gz")), &masks, bundle.convention)?;
    brachyfit_case::nifti::write_labels(&dir.join("targets.nii.gz"), &targets, bundle.convention)?;
    Ok(masks)
}

/// A case folder prepared into its scene beside it (`scene_path`), as `run --case` and
/// `study experiment --case` take it; returns the scene's path.
pub fn prepare_beside(dir: &Path) -> Result<PathBuf> {
    let scene = scene_path(dir);
    prepare(dir, &scene, None, 1.0)?;
    Ok(scene)
}

/// Where `run --case DIR` keeps the scene it prepares: `DIR.scene` beside the folder.
pub fn scene_path(dir: &Path) -> PathBuf {
    let name = dir.file_name().map_or_else(|| "case".into(), |n| n.to_string_lossy().into_owned());
    dir.with_file_name(format!("{name}.scene"))
}

/// The placement problem of a scene bundle file, with the file's bytes for the coordinator.
/// `improve` asks for results better than the start on both organs (`ProblemSpec`'s
/// `improve_on`): the start is scored here as the report scores it, so the report's
/// pre-optimisation point is the bound the optimiser was held to, to the bit.
pub fn placement(scene: &Path, iterations: usize, timeout_seconds: f64, improve: bool) -> Result<Problem> {
    let bytes = std::fs::read(scene).map_err(|e| error(scene, e.to_string()))?;
    let (bundle, digest) = Bundle::from_file_bytes(&bytes, None).map_err(|e| error(scene, e))?;
    let case = bundle.case.clone();
    let improve_on = if improve {
        let limits = Limits { iterations, wall_clock: std::time::Duration::from_secs_f64(timeout_seconds), threads: 1 };
        let (dice, _) = start_score(&Evaluation::new(bundle, limits).map_err(|e| error(scene, e))?);
        Some(dice.iter().map(|d| 1.0 - d).collect())
    } else {
        None
    };
    let spec = ProblemSpec::Placement { scene: digest, case, iterations, timeout_seconds, improve_on };
    spec.space()?;
    Ok(Problem { spec, scene: Some(bytes) })
}

/// Dice and RMS distance of both organs in the scene's start state (the applicator inserted,
/// nothing calibrated): the pre-optimisation point the report shows and, to the bit, the
/// start a placement's results must beat.
pub fn start_score(evaluation: &Evaluation) -> ([f64; 2], [f64; 2]) {
    let bodies = &evaluation.bundle.scene.bodies;
    evaluation.score(&bodies.iter().map(|b| b.start_positions().to_vec()).collect::<Vec<Vec<V>>>())
}

/// The phantom `brachyfit run` optimises when told nothing.
pub const BUILTIN_CASE: &str = "patient1-utrecht";
/// Its default budget: two generations of the smallest population MAMaLGaM allows in ten
/// dimensions (80), the least that is an optimisation rather than a sample. Meant to take
/// about ten minutes on a 2-core machine, it took 22 (session 33: 8.0 s of throughput an
/// evaluation on two workers, most of it in the first generations' loadings that reach the
/// iteration budget), on a day this machine ran about twice as fast as in earlier sessions.
pub const BUILTIN_BUDGET: u64 = 160;

/// The built-in phantom's scene in `dir`: its case folder `brachyfit-phantom` and scene
/// `brachyfit-phantom.scene`, each made once (both are deterministic) and reused after.
pub fn builtin_scene(dir: &Path) -> Result<PathBuf> {
    let case = dir.join("brachyfit-phantom");
    let scene = scene_path(&case);
    if !case.exists() {
        eprintln!("writing the built-in phantom {BUILTIN_CASE} to {}", case.display());
        phantom(BUILTIN_CASE, &case)?;
    }
    if !scene.exists() {
        eprintln!("preparing {} into {}", case.display(), scene.display());
        prepare(&case, &scene, None, 1.0)?;
    }
    Ok(scene)
}

/// `brachyfit simulate`: one evaluation of `settings` on a scene, its meshes and masks
/// written to `out` (created whole), one JSON line printed.
pub fn simulate(scene: &Path, settings: &[(String, f64)], out: &Path, limits: Limits) -> Result<()> {
    if out.exists() {
        return Err(error(out, "already exists; choose a new folder for the output").into());
    }
    // Here as well as in the evaluation, so that the CPU is named as what is wrong, not the scene.
    brachyfit_fem::arithmetic::check()?;
    let (bundle, digest) = Bundle::read(scene, None)?;
    let p = Params::with_settings(&bundle.scene, settings).map_err(|e| anyhow::anyhow!("--params: {e}"))?;
    let started = std::time::Instant::now();
    let evaluation = Evaluation::new(bundle, limits).map_err(|e| error(scene, e))?;
    let prepared = started.elapsed().as_secs_f64();
    let scored = evaluation.evaluate(&p).map_err(|e| anyhow::anyhow!("the evaluation failed: {e}"))?;
    let wall = started.elapsed().as_secs_f64();
    let line = serde_json::json!({
        "scene": digest,
        "params": placement::NAMES.iter().zip(p.to_vector()).map(|(n, v)| (n.to_string(), serde_json::json!(v))).collect::<serde_json::Map<String, serde_json::Value>>(),
        "dice": { "vagina_uterus": scored.dice[0], "bladder": scored.dice[1] },
        "rms_mm": { "vagina_uterus": scored.rms[0], "bladder": scored.rms[1] },
        "objectives": scored.objectives(),
        "status": scored.status.name(),
        "detail": scored.status.to_string(),
        "stage": scored.stage,
        "violation": scored.violation,
        "bladder_volume_cm3": scored.bladder_volume,
        "iterations": scored.iterations,
        "sweep_iterations": scored.sweep_iterations,
        "padding_stop": scored.padding_stop,
        "seconds": { "wall": wall, "targets": prepared, "simulation": scored.simulation_seconds, "scoring": scored.scoring_seconds },
    });
    brachyfit_case::file::write_folder_atomically(out, |tmp: &Path| -> Result<()> {
        write_state(&evaluation.bundle, &scored.positions, tmp, "simulated")?;
        std::fs::write(tmp.join("result.json"), format!("{line}\n"))
            .map_err(|e| error(&tmp.join("result.json"), e.to_string()))?;
        Ok(())
    })?;
    println!("{line}");
    Ok(())
}
