//! The scene bundle: everything an evaluation needs, prepared once from a case, in one file
//! that workers load by its digest (the problem's identity). Format in `docs/scene.md`.
//!
//! The file is gzip-compressed JSON. The digest is the SHA-256 of the uncompressed JSON, so
//! it names the content whatever the compression; JSON's floating-point numbers are written
//! and read back exactly (shortest round-trip form), so a loaded scene is bit-identical to
//! the prepared one.

use crate::file::{FileError, error, write_atomically};
use crate::grid::{Grid, LabelMap};
use crate::quality::Quality;
use brachyfit_fem::scene::Scene;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::io::{Read, Write};
use std::path::Path;

pub const FORMAT: &str = "brachyfit-scene/1";

/// The most JSON a bundle file may inflate to. Patients' scenes are a few megabytes
/// (`patient1-venezia`'s 0.7 MB); without a bound a small file that inflates without end (a
/// gzip bomb), sent with a study or fetched by a worker, would take the whole memory of the
/// coordinator or the worker.
pub const MAX_JSON_BYTES: u64 = 1 << 30;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bundle {
    pub format: String,
    /// The case it was prepared from (its folder's name).
    pub case: String,
    /// The world frame of every coordinate here, as the case stated it.
    pub convention: crate::grid::Convention,
    /// The start state in the planning frame: bodies `vagina-uterus` then `bladder` (rest
    /// shapes as the applicator's insertion left them, fixed nodes), rigid surfaces
    /// `applicator` then `cavity`. Materials and loads hold the insertion's generic values;
    /// an evaluation sets its own.
    pub scene: Scene,
    /// Where the four padding spheres sit, along the vagina's centreline.
    pub padding: Vec<Vector3<f64>>,
    pub targets: Targets,
    pub report: Report,
    /// Where the organs came from, for mapping a simulated state back to the diagnostic
    /// scan (the report's deformation field); absent in bundles prepared before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diagnostic: Option<Diagnostic>,
}

/// The diagnostic scan's side of the scene: its label map, the rigid transform into the
/// planning frame, and each organ's nodes as meshed there, before the move and the
/// insertion (node `i` here is node `i` of the scene's body).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Diagnostic {
    pub grid: Grid,
    /// Run-length coded as `Targets::runs`.
    pub runs: Vec<(u32, u16)>,
    /// Diagnostic world to planning world, as the case's transform states it.
    pub to_planning: nalgebra::Matrix4<f64>,
    /// Per body (vagina-uterus, bladder), its nodes in the diagnostic frame.
    pub nodes: Vec<Vec<Vector3<f64>>>,
}

impl Diagnostic {
    pub fn labels(&self) -> Result<LabelMap, String> {
        decode(&self.grid, &self.runs).map_err(|e| format!("the diagnostic labels {e}"))
    }
}

/// A label map run-length coded over voxels in NIfTI order: (count, label).
pub fn encode(map: &LabelMap) -> Vec<(u32, u16)> {
    let mut runs: Vec<(u32, u16)> = Vec::new();
    for &l in &map.labels {
        match runs.last_mut() {
            Some((n, last)) if *last == l && *n < u32::MAX => *n += 1,
            _ => runs.push((1, l)),
        }
    }
    runs
}

fn decode(grid: &Grid, runs: &[(u32, u16)]) -> Result<LabelMap, String> {
    // A bundle is input: its grid is checked before anything is sized by it.
    grid.validate().map_err(|e| format!("have an invalid grid: {e}"))?;
    let covered: u64 = runs.iter().map(|&(n, _)| u64::from(n)).sum();
    if covered != grid.len() as u64 {
        return Err(format!("cover {covered} voxels of a {} voxel grid", grid.len()));
    }
    let mut labels = Vec::with_capacity(grid.len());
    for &(n, l) in runs {
        labels.extend(std::iter::repeat_n(l, n as usize));
    }
    Ok(LabelMap { grid: grid.clone(), labels })
}

/// The planning contours the objectives score against.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Targets {
    pub grid: Grid,
    pub vagina_uterus: u16,
    pub bladder: u16,
    /// The label map, run-length coded over voxels in NIfTI order (`i` fastest): (count, label).
    pub runs: Vec<(u32, u16)>,
}

impl Targets {
    pub fn new(map: &LabelMap, vagina_uterus: u16, bladder: u16) -> Targets {
        Targets { grid: map.grid.clone(), vagina_uterus, bladder, runs: encode(map) }
    }

    pub fn labels(&self) -> Result<LabelMap, String> {
        decode(&self.grid, &self.runs).map_err(|e| format!("the target labels {e}"))
    }
}

/// How the scene was made, for the record (no timings: the bundle is reproducible).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Report {
    pub vagina_uterus: Quality,
    pub bladder: Quality,
    pub cavity_vertices: usize,
    pub applicator_vertices: usize,
    /// Stray components dropped from the contours: (vagina-uterus, bladder) count and mm^3.
    pub dropped: [(usize, f64); 2],
    pub fixed_nodes: [usize; 2],
    pub spacers: usize,
    pub insertion_steps: usize,
    /// The smallest gap between an organ and the applicator after insertion (mm).
    pub applicator_clearance: f64,
    /// Dice of the start state against the targets (vagina-uterus, bladder).
    pub start_dice: [f64; 2],
}

/// The name of the scene's rigid surface that is the abdomino-pelvic cavity, the boundary
/// beyond which nothing moves.
pub const CAVITY: &str = "cavity";

impl Bundle {
    /// The scene's cavity surface (planning frame), by its name.
    pub fn cavity(&self) -> Option<&brachyfit_fem::scene::RigidSurface> {
        self.scene.rigid.iter().find(|r| r.name == CAVITY)
    }

    /// The canonical bytes (compact JSON), which the digest is taken over.
    pub fn canonical_bytes(&self) -> Vec<u8> {
        serde_json::to_vec(self).expect("a bundle always serialises")
    }

    pub fn digest(&self) -> String {
        digest_of(&self.canonical_bytes())
    }

    /// Writes the bundle atomically; returns its digest.
    pub fn write(&self, path: &Path) -> Result<String, FileError> {
        let bytes = self.canonical_bytes();
        write_atomically(path, |tmp| {
            let file = std::fs::File::create(tmp).map_err(|e| e.to_string())?;
            let mut gz = flate2::write::GzEncoder::new(file, flate2::Compression::new(6));
            gz.write_all(&bytes).map_err(|e| e.to_string())?;
            gz.finish().map_err(|e| e.to_string())?.sync_all().map_err(|e| e.to_string())
        })?;
        Ok(digest_of(&bytes))
    }

    /// Reads a bundle and its digest; with `expected`, refuses one whose digest differs.
    pub fn read(path: &Path, expected: Option<&str>) -> Result<(Bundle, String), FileError> {
        let bytes = std::fs::read(path).map_err(|e| error(path, e.to_string()))?;
        Self::from_file_bytes(&bytes, expected).map_err(|e| error(path, e))
    }

    /// A bundle file's bytes (gzip-compressed, as `write` leaves them) parsed and checked
    /// as `read` does: what the coordinator receives with a study and workers fetch.
    pub fn from_file_bytes(file: &[u8], expected: Option<&str>) -> Result<(Bundle, String), String> {
        let bytes = inflate(file, MAX_JSON_BYTES)?;
        let digest = digest_of(&bytes);
        if let Some(expected) = expected {
            if digest != expected {
                return Err(format!("scene digest is {digest}, expected {expected}"));
            }
        }
        let bundle: Bundle = serde_json::from_slice(&bytes).map_err(|e| format!("not a scene bundle: {e}"))?;
        if bundle.format != FORMAT {
            return Err(format!("scene format '{}', this brachyfit reads '{FORMAT}'", bundle.format));
        }
        bundle.scene.validate().map_err(|e| format!("invalid scene: {e}"))?;
        // Bodies name the files written of them (`NAME-start.vtu`): a name must stay in the
        // folder it is written to, and two bodies must not write one file.
        let names: Vec<&str> = bundle.scene.bodies.iter().map(|b| b.name.as_str()).collect();
        for (k, name) in names.iter().enumerate() {
            let plain = |c: char| c.is_ascii_alphanumeric() || "-_.".contains(c);
            if name.is_empty() || name.starts_with('.') || !name.chars().all(plain) || name.len() > 64 {
                return Err(format!(
                    "a body is named {name:?}: a name is 1 to 64 letters, digits, '-', '_' and '.', not starting with '.'"
                ));
            }
            if names[..k].contains(name) {
                return Err(format!("two bodies are named {name:?}"));
            }
        }
        if bundle.scene.bodies.len() != 2 || bundle.padding.len() != 4 {
            return Err(format!(
                "a placement scene has 2 bodies (vagina-uterus, bladder) and 4 padding centres, this one {} and {}",
                bundle.scene.bodies.len(),
                bundle.padding.len()
            ));
        }
        bundle.targets.labels()?;
        if let Some(d) = &bundle.diagnostic {
            d.labels()?;
            let counts: Vec<usize> = bundle.scene.bodies.iter().map(|b| b.mesh.nodes.len()).collect();
            if d.nodes.iter().map(Vec::len).collect::<Vec<_>>() != counts {
                return Err(format!("the diagnostic nodes do not match the scene's bodies ({counts:?} nodes)"));
            }
        }
        Ok((bundle, digest))
    }
}

/// A bundle file's JSON, refused once it passes `limit` bytes: the limit, not the file's
/// claim, bounds what is allocated.
fn inflate(file: &[u8], limit: u64) -> Result<Vec<u8>, String> {
    let mut bytes = Vec::new();
    flate2::read::GzDecoder::new(file)
        .take(limit + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("not a scene bundle (gzip-compressed JSON): {e}"))?;
    if bytes.len() as u64 > limit {
        return Err(format!(
            "not a scene bundle: it inflates to more than {limit} bytes of JSON, the most a scene may hold"
        ));
    }
    Ok(bytes)
}

pub fn digest_of(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use brachyfit_fem::generate::Applicator;
    use brachyfit_fem::generate::study_scene;

    fn quality() -> Quality {
        Quality {
            nodes: 1,
            tets: 1,
            min_dihedral: 10.1,
            max_dihedral: 150.3,
            below_10_degrees: 0,
            volume: 1.0 / 3.0,
            boundary_volumes: vec![0.1],
            problem: None,
        }
    }

    #[test]
    fn a_bundle_round_trips_bit_identically_and_its_digest_is_checked() {
        let grid = Grid::axis_aligned([5, 4, 3], [0.5324, 0.5324, 4.0], Vector3::new(-1.1, 2.2, -3.3));
        let mut map = LabelMap::new(grid);
        for (n, l) in map.labels.iter_mut().enumerate() {
            *l = [0, 0, 1, 2, 2, 0, 3][n % 7];
        }
        let b = Bundle {
            format: FORMAT.into(),
            case: "test".into(),
            convention: crate::grid::Convention::Ras,
            scene: study_scene(0.1, Applicator::Rod),
            padding: vec![Vector3::new(0.1, 1.0 / 3.0, -2.0 / 7.0); 4],
            targets: Targets::new(&map, 1, 2),
            report: Report {
                vagina_uterus: quality(),
                bladder: quality(),
                cavity_vertices: 3,
                applicator_vertices: 4,
                dropped: [(0, 0.0), (1, 2.5)],
                fixed_nodes: [5, 6],
                spacers: 7,
                insertion_steps: 8,
                applicator_clearance: 0.7,
                start_dice: [0.81, 0.72],
            },
            diagnostic: None,
        };
        let dir = std::env::temp_dir().join(format!("brachyfit-bundle-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("scene.bfs");
        let digest = b.write(&path).unwrap();
        let (read, d) = Bundle::read(&path, Some(&digest)).unwrap();
        assert_eq!(d, digest);
        assert_eq!(read.canonical_bytes(), b.canonical_bytes());
        assert_eq!(read.targets.labels().unwrap(), map);
        // An edited bundle's grid is refused before it sizes anything.
        let mut huge = b.targets.clone();
        huge.grid.dims = [65_536; 3];
        let e = huge.labels().unwrap_err();
        assert!(e.contains("target labels have an invalid grid") && e.contains("too large"), "{e}");
        let mut short = b.targets.clone();
        short.runs.pop();
        assert!(short.labels().unwrap_err().contains("voxel grid"));
        let bits = |s: &Scene| {
            s.bodies
                .iter()
                .flat_map(|b| b.mesh.nodes.iter().flat_map(|x| x.iter().map(|c| c.to_bits())).collect::<Vec<_>>())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&read.scene), bits(&b.scene));
        // A body's name becomes a file name: one that leaves the folder, or two alike, is refused.
        for (first, want) in [
            ("../../escape", "a body is named \"../../escape\""),
            ("/tmp/x", "a body is named \"/tmp/x\""),
            ("", "a body is named \"\""),
            ("bladder", "two bodies are named \"bladder\""),
        ] {
            let mut renamed = b.clone();
            renamed.scene.bodies[0].name = first.into();
            let other = dir.join("renamed.bfs");
            renamed.write(&other).unwrap();
            let e = Bundle::read(&other, None).unwrap_err().to_string();
            assert!(e.contains(want), "{first:?}: {e}");
        }
        let wrong = Bundle::read(&path, Some("00")).unwrap_err().to_string();
        assert!(wrong.contains("scene.bfs") && wrong.contains("expected 00"), "{wrong}");
        std::fs::write(&path, b"not gzip").unwrap();
        let bad = Bundle::read(&path, None).unwrap_err().to_string();
        assert!(bad.contains("not a scene bundle"), "{bad}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A file is inflated only as far as the limit: a gzip bomb is refused, not allocated.
    #[test]
    fn a_bundle_that_inflates_past_the_limit_is_refused() {
        let gz = |n: usize| {
            let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
            e.write_all(&vec![b' '; n]).unwrap();
            e.finish().unwrap()
        };
        assert_eq!(inflate(&gz(1_000), 1_000).unwrap().len(), 1_000);
        let e = inflate(&gz(1_001), 1_000).unwrap_err();
        assert!(e.contains("more than 1000 bytes"), "{e}");
        // 16 MiB of blanks in a file of about 16 kB (deflate's ratio is at most about 1,000):
        // refused after the first MiB.
        let bomb = gz(16 << 20);
        assert!(bomb.len() < 64 << 10);
        assert!(inflate(&bomb, 1 << 20).unwrap_err().contains("more than 1048576 bytes"));
    }
}
