//! A case folder: `case.toml` and the standard files it names (`docs/case.md` documents
//! them), read and checked as a whole before anything is prepared from it. Every problem
//! names the file at fault; nothing is written here.

use crate::file::{FileError, error};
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
    /// Each ovoid's axis (top, bottom), for spacers that cover the ovoids too.
    #[serde(default)]
    pub ovoids: Vec<[[f64; 3]; 2]>,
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

impl Case {
    /// Reads `dir/case.toml` and everything it names.
    pub fn read(dir: &Path) -> Result<Case, FileError> {
        let toml_path = dir.join("case.toml");
        let text = std::fs::read_to_string(&toml_path).map_err(|e| error(&toml_path, e.to_string()))?;
        let file: CaseFile = toml::from_str(&text).map_err(|e| error(&toml_path, e.to_string()))?;
        let l = file.labels;
        // 0 is the background, so it always "holds" voxels; two organs on one label would
        // mesh as one body. Either fails far from here, in meshing, without the cause.
        let organs = [("vagina_uterus", l.vagina_uterus), ("bladder", l.bladder), ("cavity", l.cavity)];
        for (i, (name, label)) in organs.iter().enumerate() {
            if *label == 0 {
                return Err(error(&toml_path, format!("[labels] {name} is 0, the background's label")));
            }
            if let Some((other, _)) = organs[..i].iter().find(|(_, o)| o == label) {
                return Err(error(&toml_path, format!("[labels] {other} and {name} are both label {label}")));
            }
        }
        let at = |p: &Path| dir.join(p);
        let nifti = |p: &Path| crate::nifti::read_labels(&at(p), file.convention);
        let diagnostic = nifti(&file.diagnostic)?;
        let planning = nifti(&file.planning)?;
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
            (None, Some(f)) => read_itk(&at(f), file.convention).map_err(|e| error(&at(f), e.to_string()))?,
            _ => return Err(error(&toml_path, "[transform] needs exactly one of `matrix` and `file`")),
        };
        let applicator_path = at(&file.applicator.surface);
        let applicator = crate::surface_file::read(&applicator_path)?;
        applicator.check().map_err(|e| error(&applicator_path, format!("the applicator surface is {e}")))?;
        let a = &file.applicator;
        let points = [a.tandem_tip, a.tandem_base, a.stem]
            .into_iter()
            .chain(a.ovoids.iter().flatten().copied())
            .chain(file.centreline.vagina.iter().copied());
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
            // A line of one repeated point has no direction to hollow the organ along.
            let points: Vec<Vector3<f64>> = line.iter().map(|&p| Vector3::from(p)).collect();
            let length = crate::hollow::length(&points);
            if length < 1.0 {
                return Err(error(
                    &toml_path,
                    format!("[centreline] {name} is {length} mm long: its points are (nearly) one point"),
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::anatomy::Anatomy;
    use crate::grid::Grid;
    use crate::surface_file::write_stl;

    /// A small valid case folder: the phantom anatomy on coarse grids, an identity
    /// transform and a tandem-and-ovoids applicator.
    pub fn fixture(dir: &Path) {
        std::fs::create_dir_all(dir).unwrap();
        let a = Anatomy::new(65.0, 1.0, Vector3::new(30.0, 22.0, 24.0));
        let grid = Grid::axis_aligned([64, 64, 24], [2.0, 2.0, 4.0], Vector3::new(-63.0, -85.0, -46.0));
        crate::nifti::write_labels(&dir.join("diagnostic.nii.gz"), &a.labels(&grid), Convention::Lps).unwrap();
        crate::nifti::write_labels(&dir.join("planning.nii"), &a.labels(&grid), Convention::Lps).unwrap();
        let (v, t) = brachyfit_fem::generate::tandem_and_ovoids();
        write_stl(&dir.join("applicator.stl"), &TriSurface { vertices: v, triangles: t }).unwrap();
        let (vagina, uterus) = a.centrelines();
        let line = |l: &[Vector3<f64>]| {
            l.iter().map(|p| format!("[{}, {}, {}]", p.x, p.y, p.z)).collect::<Vec<_>>().join(", ")
        };
        let toml = format!(
            "convention = \"LPS\"\ndiagnostic = \"diagnostic.nii.gz\"\nplanning = \"planning.nii\"\n\n\
             [transform]\nmatrix = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n\n\
             [applicator]\nsurface = \"applicator.stl\"\ntandem_tip = [0, 0, 25]\ntandem_base = [0, 0, -10]\nstem = [0, 0, -20]\n\n\
             [centreline]\nvagina = [{}]\nuterus = [{}]\n",
            line(&vagina),
            line(&uterus)
        );
        std::fs::write(dir.join("case.toml"), toml).unwrap();
    }

    fn expect_error(dir: &Path, file: &str, words: &[&str]) {
        let e = Case::read(dir).unwrap_err();
        let text = e.to_string();
        assert!(e.path.ends_with(file), "{text}: should name {file}");
        for w in words {
            assert!(text.contains(w), "{text}: should say '{w}'");
        }
    }

    #[test]
    fn a_valid_case_reads_and_each_bad_input_is_named() {
        let dir = std::env::temp_dir().join(format!("brachyfit-case-{}", std::process::id()));
        fixture(&dir);
        let case = Case::read(&dir).unwrap();
        assert!((case.tandem_length() - 35.0).abs() < 1e-12);
        assert!(case.diagnostic.count(2) > 0 && case.applicator.check().is_ok());
        let toml = std::fs::read_to_string(dir.join("case.toml")).unwrap();
        let with = |from: &str, to: &str| std::fs::write(dir.join("case.toml"), toml.replace(from, to)).unwrap();
        let restore = || std::fs::write(dir.join("case.toml"), &toml).unwrap();

        // A label that is not in the maps.
        with("[transform]", "[labels]\nbladder = 9\n\n[transform]");
        expect_error(&dir, "diagnostic.nii.gz", &["bladder", "label 9", "empty"]);
        // The background's label, and one label for two organs.
        with("[transform]", "[labels]\ncavity = 0\n\n[transform]");
        expect_error(&dir, "case.toml", &["[labels] cavity is 0"]);
        with("[transform]", "[labels]\nbladder = 1\n\n[transform]");
        expect_error(&dir, "case.toml", &["[labels] vagina_uterus and bladder are both label 1"]);
        // An organ erased from the planning map.
        restore();
        let mut planning = crate::nifti::read_labels(&dir.join("planning.nii"), Convention::Lps).unwrap();
        planning.labels.iter_mut().filter(|l| **l == 2).for_each(|l| *l = 3);
        crate::nifti::write_labels(&dir.join("planning.nii"), &planning, Convention::Lps).unwrap();
        expect_error(&dir, "planning.nii", &["bladder", "empty"]);
        // A truncated NIfTI file.
        let bytes = std::fs::read(dir.join("diagnostic.nii.gz")).unwrap();
        std::fs::write(dir.join("diagnostic.nii.gz"), &bytes[..bytes.len() / 2]).unwrap();
        expect_error(&dir, "diagnostic.nii.gz", &["truncated"]);
        fixture(&dir);
        // A transform that scales.
        with("[[1, 0, 0, 0], [0, 1, 0, 0]", "[[1.05, 0, 0, 0], [0, 1, 0, 0]");
        expect_error(&dir, "case.toml", &["[transform]", "not rigid"]);
        // An applicator with a hole.
        restore();
        let mut stl = crate::surface_file::read(&dir.join("applicator.stl")).unwrap();
        stl.triangles.remove(100);
        write_stl(&dir.join("applicator.stl"), &stl).unwrap();
        expect_error(&dir, "applicator.stl", &["applicator", "not watertight"]);
        // A misspelt key.
        fixture(&dir);
        with("convention", "convension");
        expect_error(&dir, "case.toml", &["convension"]);
        // A centreline of one point, repeated.
        let uterus = toml.lines().find(|l| l.starts_with("uterus = ")).unwrap();
        with(uterus, "uterus = [[1, 2, 3], [1, 2, 3]]");
        expect_error(&dir, "case.toml", &["[centreline] uterus is 0 mm long"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
