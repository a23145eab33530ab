//! The case commands: `phantom` writes a built-in synthetic patient's case folder,
//! `prepare` turns a case folder into the scene bundle that runs evaluate.

use anyhow::{Context, Result};
use brachyfit_case::bundle::Bundle;
use brachyfit_case::definition::Case;
use brachyfit_case::file::error;
use brachyfit_case::grid::LabelMap;
use brachyfit_case::prepare::{PrepareOptions, prepare as prepare_case};
use brachyfit_case::surface::outer_wall;
use brachyfit_case::voxelize::voxelize;
use std::path::Path;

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

pub fn prepare(dir: &Path, out: &Path, export: Option<&Path>) -> Result<()> {
    let case = Case::read(dir)?;
    if export.is_some_and(|e| e.exists()) {
        let e = export.unwrap_or(Path::new(""));
        return Err(error(e, "already exists; choose a new folder for the export").into());
    }
    let (bundle, timings) =
        prepare_case(&case, &PrepareOptions::default()).with_context(|| format!("preparing {}", dir.display()))?;
    if let Some(e) = export {
        write_export(&bundle, e)?;
    }
    let digest = bundle.write(out)?;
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
    println!(
        "  pre-optimisation Dice: vagina-uterus {:.4}, bladder {:.4}; {:.1} s in all ({:.1} s meshing)",
        r.start_dice[0], r.start_dice[1], timings.total_seconds, timings.meshing_seconds
    );
    println!("{}", serde_json::json!({ "scene": out, "digest": digest, "report": r, "timings": timings }));
    Ok(())
}

/// The start state as files a viewer opens: each organ's mesh (VTU) and its mask on the
/// planning grid, and the targets, in a folder created whole.
fn write_export(bundle: &Bundle, dir: &Path) -> Result<()> {
    brachyfit_case::file::write_folder_atomically(dir, |tmp: &Path| -> Result<()> {
        let targets = bundle.targets.labels().map_err(anyhow::Error::msg)?;
        let mut masks = LabelMap::new(targets.grid.clone());
        for (k, b) in bundle.scene.bodies.iter().enumerate() {
            brachyfit_case::vtu::write(&tmp.join(format!("{}-start.vtu", b.name)), &b.mesh, Some(b.start_positions()))?;
            let outer = outer_wall(&b.mesh, b.start_positions());
            let runs = voxelize(&targets.grid, &outer.vertices, &outer.triangles)?;
            let label = [bundle.targets.vagina_uterus, bundle.targets.bladder][k];
            for (l, inside) in masks.labels.iter_mut().zip(runs.mask()) {
                if inside && *l == 0 {
                    *l = label;
                }
            }
        }
        brachyfit_case::nifti::write_labels(&tmp.join("start-masks.nii.gz"), &masks, bundle.convention)?;
        brachyfit_case::nifti::write_labels(&tmp.join("targets.nii.gz"), &targets, bundle.convention)?;
        Ok(())
    })
}
