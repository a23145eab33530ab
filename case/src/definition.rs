//! A case folder: `case.toml` and the standard files it names (`docs/case.md` documents
//! them), read and checked as a whole before anything is prepared from it. Every problem
//! names the file at fault; nothing is written here.

use crate::grid::{Convention, LabelMap};
use crate::surface::TriSurface;
use crate::transform::{check_rigid, read_itk};
use nalgebra::{Matrix4, Vector3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaseFile {
    pub convention: Convention,
    pub diagnostic: PathBuf,
    pub planning: PathBuf,
    #[serde(default)]
    pub labels: Labels,
    pub transform: TransformEntry,
    pub applicator: ApplicatorEntry,
    pub centreline: Centreline,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Labels {
    pub vagina_uterus: u16,
    pub bladder: u16,
    pub cavity: u16,
}

impl Default for Labels {
    fn default() -> Self {
        Labels { vagina_uterus: 1, bladder: 2, cavity: 3 }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransformEntry {
    /// Diagnostic to planning, row by row.
    pub matrix: Option<[[f64; 4]; 4]>,
    /// An ITK/Slicer transform file (fixed = planning, moving = diagnostic).
    pub file: Option<PathBuf>,
}

/// In the planning frame.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApplicatorEntry {
    pub surface: PathBuf,
    pub tandem_tip: [f64; 3],
    pub tandem_base: [f64; 3],
    /// Where the stem starts, below the ovoids.
    pub stem: [f64; 3],
}

/// In the diagnostic frame.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Centreline {
    /// From the introitus to the external os.
    pub vagina: Vec<[f64; 3]>,
    /// From the external os to the fundus.
    pub uterus: Vec<[f64; 3]>,
}

/// A case read and checked.
#[derive(Clone, Debug)]
pub struct Case {
    pub dir: PathBuf,
    pub file: CaseFile,
    pub diagnostic: LabelMap,
    pub planning: LabelMap,
    /// Diagnostic frame to planning frame.
    pub transform: Matrix4<f64>,
    pub applicator: TriSurface,
}

#[derive(Debug, thiserror::Error)]
#[error("{}: {problem}", path.display())]
pub struct CaseError {
    pub path: PathBuf,
    pub problem: String,
}

fn error(path: &Path, problem: impl Into<String>) -> CaseError {
    CaseError { path: path.to_owned(), problem: problem.into() }
}

impl Case {
    /// Reads `dir/case.toml` and everything it names.
    pub fn read(dir: &Path) -> Result<Case, CaseError> {
        let toml_path = dir.join("case.toml");
        let text = std::fs::read_to_string(&toml_path).map_err(|e| error(&toml_path, e.to_string()))?;
        let file: CaseFile = toml::from_str(&text).map_err(|e| error(&toml_path, e.to_string()))?;
        let at = |p: &Path| dir.join(p);
        let nifti = |p: &Path| {
            crate::nifti::read_labels(&at(p), file.convention)
                .map_err(|e| CaseError { path: e.path, problem: e.problem })
        };
        let diagnostic = nifti(&file.diagnostic)?;
        let planning = nifti(&file.planning)?;
        let l = file.labels;
        for (map, path) in [(&diagnostic, &file.diagnostic), (&planning, &file.planning)] {
            for (name, label) in
                [("vagina-uterus", l.vagina_uterus), ("bladder", l.bladder), ("abdomino-pelvic cavity", l.cavity)]
            {
                if map.count(label) == 0 {
                    return Err(error(
                        &at(path),
                        format!(
                            "the {name} (label {label}) is empty: no voxel holds it (labels are set in case.toml [labels])"
                        ),
                    ));
                }
            }
        }
        let transform = match (&file.transform.matrix, &file.transform.file) {
            (Some(rows), None) => {
                let m = Matrix4::from_fn(|r, c| rows[r][c]);
                check_rigid(&m).map_err(|e| error(&toml_path, format!("[transform] matrix {e}")))?;
                m
            }
            (None, Some(f)) => read_itk(&at(f)).map_err(|e| error(&at(f), e.to_string()))?,
            _ => return Err(error(&toml_path, "[transform] needs exactly one of `matrix` and `file`")),
        };
        let applicator_path = at(&file.applicator.surface);
        let applicator =
            crate::surface_file::read(&applicator_path).map_err(|e| CaseError { path: e.path, problem: e.problem })?;
        applicator.check().map_err(|e| error(&applicator_path, format!("the applicator surface is {e}")))?;
        let a = &file.applicator;
        let points = [a.tandem_tip, a.tandem_base, a.stem].into_iter().chain(file.centreline.vagina.iter().copied());
        if points.chain(file.centreline.uterus.iter().copied()).any(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(error(&toml_path, "a point in [applicator] or [centreline] is not finite"));
        }
        if Vector3::from(a.tandem_tip) == Vector3::from(a.tandem_base) {
            return Err(error(&toml_path, "[applicator] tandem_tip and tandem_base are the same point"));
        }
        for (name, line) in [("vagina", &file.centreline.vagina), ("uterus", &file.centreline.uterus)] {
            if line.len() < 2 {
                return Err(error(
                    &toml_path,
                    format!("[centreline] {name} needs at least 2 points, has {}", line.len()),
                ));
            }
        }
        Ok(Case { dir: dir.to_owned(), file, diagnostic, planning, transform, applicator })
    }

    /// The tandem's length (mm): the uterine canal's.
    pub fn tandem_length(&self) -> f64 {
        (Vector3::from(self.file.applicator.tandem_tip) - Vector3::from(self.file.applicator.tandem_base)).norm()
    }
}
