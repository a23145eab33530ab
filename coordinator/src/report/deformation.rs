//! The chosen solution's ground-truth deformation as files a registration study reads: the
//! displacement field on the planning grid (a NIfTI vector image in ITK's convention), the
//! diagnostic label map warped by it, and the simulated state it came from.

use anyhow::{Context, Result, anyhow};
use brachyfit_case::bundle::Bundle;
use brachyfit_case::dvf::{EXTENSION_SPACING, Mapped, field, warp};
use brachyfit_case::evaluation::Scored;
use brachyfit_case::grid::{Convention, LabelMap};
use nalgebra::Vector3;
use std::path::Path;

/// What the folder's `deformation.json` says of the field.
#[derive(serde::Serialize)]
struct Summary<'a> {
    convention: &'a str,
    /// How the solution's simulation ended when simulated again for this field (with
    /// violation 0 unless `--allow-failed`), and whether its objectives and violation
    /// came back to the stored bits.
    status: &'static str,
    violation: f64,
    reproduced: bool,
    /// The spacing aimed at for the extension between the organs and the cavity's wall.
    extension_spacing_mm: f64,
    /// The steps the organs' motion was cut into for the extension.
    extension_steps: usize,
    /// Planning voxels the field interpolates from each organ's tetrahedra.
    interpolated_voxels: [usize; 2],
    /// Planning voxels of each organ's lumen, filled from its walls.
    lumen_voxels: [usize; 2],
    /// Dice of each organ's label in the warped diagnostic map against its simulated mask
    /// (the outer wall's region, as the objectives score): how far the diagnostic label map
    /// and the organ's mesh agree, after the deformation.
    warped_dice: [f64; 2],
    max_displacement_mm: f64,
    /// Planning voxels where the field folds (its Jacobian determinant is not positive).
    folded_voxels: usize,
}

pub const CONVENTION: &str = "ITK displacement field: fixed image = planning scan, moving image = diagnostic scan; \
     a planning point x corresponds to x + u(x) in the diagnostic scan; components in LPS millimetres \
     (ITK's physical frame, whatever the case's convention), float32, NIfTI vector intent (1007), dims (nx, ny, nz, 1, 3)";

pub fn write(dir: &Path, bundle: &Bundle, scored: &Scored, reproduced: bool, targets: &LabelMap) -> Result<()> {
    let positions = &scored.positions;
    let diagnostic = bundle.diagnostic.as_ref().ok_or_else(|| {
        anyhow!("scene {} was prepared before scenes kept the diagnostic frame; prepare its case again", bundle.case)
    })?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let to_diagnostic = diagnostic
        .to_planning
        .try_inverse()
        .ok_or_else(|| anyhow!("scene {}: its diagnostic-to-planning transform is singular", bundle.case))?;
    let organs: Vec<Mapped> = bundle
        .scene
        .bodies
        .iter()
        .zip(positions)
        .zip(&diagnostic.nodes)
        .map(|((b, x), d)| Mapped { tets: &b.mesh.tets, deformed: x, diagnostic: d })
        .collect();
    // The simulated organs' masks say which voxels are an organ's and so which are its lumen.
    let simulated = crate::cases::write_state(bundle, positions, dir, "simulated")?;
    let labels = [bundle.targets.vagina_uterus, bundle.targets.bladder];
    let interior: Vec<u8> =
        simulated.labels.iter().map(|l| labels.iter().position(|m| m == l).map_or(0, |k| k as u8 + 1)).collect();
    let cavity = bundle.cavity().ok_or_else(|| {
        anyhow!("scene {} has no rigid surface named {}", bundle.case, brachyfit_case::bundle::CAVITY)
    })?;
    let f = field(&targets.grid, &organs, &interior, (&cavity.vertices, &cavity.triangles), &to_diagnostic)
        .map_err(|e| anyhow!("scene {}: {e}", bundle.case))?;
    // ITK's frame is LPS; a RAS case's vectors turn by the flip of x and y.
    let flip =
        if bundle.convention == Convention::Ras { Vector3::new(-1.0, -1.0, 1.0) } else { Vector3::new(1.0, 1.0, 1.0) };
    let itk: Vec<Vector3<f64>> = f.displacement.iter().map(|u| u.component_mul(&flip)).collect();
    brachyfit_case::nifti::write_vectors(
        &dir.join("displacement.nii.gz"),
        &targets.grid,
        &itk,
        bundle.convention,
        "brachyfit ITK displacement (LPS mm), planning->diagnostic",
    )?;
    let warped = warp(&diagnostic.labels().map_err(anyhow::Error::msg)?, &f);
    brachyfit_case::nifti::write_labels(&dir.join("warped-diagnostic.nii.gz"), &warped, bundle.convention)?;
    let warped_dice: [f64; 2] = std::array::from_fn(|k| {
        let l = labels[k];
        let both = simulated.labels.iter().zip(&warped.labels).filter(|(a, b)| **a == l && **b == l).count();
        let total = simulated.count(l) + warped.count(l);
        if total == 0 { 0.0 } else { 2.0 * both as f64 / total as f64 }
    });
    let summary = Summary {
        convention: CONVENTION,
        status: scored.status.name(),
        violation: scored.violation,
        reproduced,
        extension_spacing_mm: EXTENSION_SPACING,
        extension_steps: f.steps,
        interpolated_voxels: std::array::from_fn(|k| f.voxels(k).0),
        lumen_voxels: std::array::from_fn(|k| f.voxels(k).1),
        warped_dice,
        max_displacement_mm: f.displacement.iter().map(|u| u.norm()).fold(0.0, f64::max),
        folded_voxels: f.folded(),
    };
    let text = serde_json::to_string_pretty(&summary)?;
    std::fs::write(dir.join("deformation.json"), text).with_context(|| format!("writing {}", dir.display()))?;
    // `dir` is inside the report's temporary folder, renamed when the report is whole:
    // the folder's own name is the one that will exist.
    eprintln!(
        "deformation field written to the report's {}: warped diagnostic labels against the simulated organs, Dice {:.3} / {:.3}",
        dir.file_name().unwrap_or(dir.as_os_str()).to_string_lossy(),
        warped_dice[0],
        warped_dice[1]
    );
    Ok(())
}
