//! `brachyfit phantom`: synthetic patients, since no patient data may ship. Each is a full
//! case folder: the diagnostic contours of a synthetic anatomy, an applicator placed in the
//! planning frame, a rigid registration, and planning contours made by simulating the
//! placement.
//!
//! The planning contours come from a model the optimised one does not contain: the organs
//! meshed from contours sampled on 1 mm slices (the diagnostic scan has 4 mm), a cervix
//! shrunk as by tumour regression, and parameters written nowhere.
//! So no parameter setting reproduces both organs and a trade-off appears, as in the study.
//! The `consistent` case instead takes its target from the optimised model itself at known
//! parameters (written to `truth.toml`), so that a test can check the optimiser finds them.

use crate::anatomy::{Anatomy, diagnostic_grid, planning_grid};
use crate::applicator::{Design, Pose};
use crate::file::{FileError, error};
use crate::grid::{Convention, Grid, LabelMap};
use crate::prepare::{Applicator, OrganLabels, PrepareError, PrepareOptions, assemble, join, mesh_organs};
use crate::simulate::{Params, simulate};
use crate::surface::outer_wall;
use crate::transform::apply;
use crate::voxelize::voxelize;
use brachyfit_fem::statics::StaticOptions;
use brachyfit_fem::sweep::SweepOptions;
use nalgebra::{Matrix4, Rotation3, Vector3};
use std::path::Path;

type V = Vector3<f64>;

#[derive(Clone, Debug)]
pub struct Phantom {
    pub name: &'static str,
    pub description: &'static str,
    pub uterus_length: f64,
    /// Anteflexion of the uterus (radians).
    pub flexion: f64,
    pub bladder_axes: V,
    pub ovoid_diameter: f64,
    pub cap: f64,
    /// The registration, diagnostic to planning: rotations about x, y, z (degrees), then a
    /// translation (mm).
    pub rotation: [f64; 3],
    pub translation: V,
    /// Where the planning scan's field of view is centred, relative to the diagnostic's.
    pub field_of_view_shift: V,
    /// The cervix's size in the planning scan relative to the diagnostic (tumour regression).
    pub regression: f64,
    /// The hidden parameters, but for the bladder's volume: `bladder_volume` here is the
    /// fill (cm^3) above the prepared bladder's own lumen, which only meshing knows.
    pub truth: Params,
    /// The target is the optimised model's own (no regression, same meshes).
    pub consistent: bool,
}

/// The built-in phantoms, modelled on the study's three placements, and `consistent`.
/// Their hidden loads are moderate: on the Venezia placements, forces near 50 N with the
/// padding pressing the wall took the placement simulation 280-1,800 Newton iterations,
/// or ended with the bladder's volume unreached; these take 55-100.
pub fn phantoms() -> Vec<Phantom> {
    let p1 = |name, description, ovoid_diameter, truth| Phantom {
        name,
        description,
        uterus_length: 65.0,
        flexion: 1.0,
        bladder_axes: V::new(30.0, 22.0, 24.0),
        ovoid_diameter,
        cap: 0.0,
        rotation: [4.0, -2.0, 3.0],
        translation: V::new(2.0, -3.0, 5.0),
        field_of_view_shift: V::new(0.0, 0.0, 8.0),
        regression: 0.85,
        truth,
        consistent: false,
    };
    vec![
        p1(
            "patient1-venezia",
            "patient 1, Venezia applicator, 26 mm ovoids without cap, tandem 60 mm at 30 degrees",
            26.0,
            Params {
                force: [0.0, 15.0, -25.0],
                vagina_uterus_modulus: 0.08,
                padding: [0.0, 10.0, 12.0, 0.0],
                bladder_modulus: 0.3,
                bladder_volume: 6.0,
            },
        ),
        p1(
            "patient1-utrecht",
            "patient 1, Utrecht applicator, 20 mm ovoids, tandem 60 mm at 30 degrees",
            20.0,
            Params {
                force: [-15.0, 30.0, -40.0],
                vagina_uterus_modulus: 0.08,
                padding: [8.0, 16.0, 14.0, 0.0],
                bladder_modulus: 0.4,
                bladder_volume: 10.0,
            },
        ),
        Phantom {
            name: "patient2-venezia",
            description: "patient 2, Venezia applicator, 22 mm ovoids with cap, tandem 60 mm at 30 degrees",
            uterus_length: 72.0,
            flexion: 0.9,
            bladder_axes: V::new(33.0, 24.0, 26.0),
            ovoid_diameter: 22.0,
            cap: 3.0,
            rotation: [-3.0, 2.5, -4.0],
            translation: V::new(-3.0, 4.0, -6.0),
            field_of_view_shift: V::new(0.0, 6.0, 16.0),
            regression: 0.7,
            truth: Params {
                force: [5.0, 20.0, -30.0],
                vagina_uterus_modulus: 0.07,
                padding: [0.0, 12.0, 8.0, 0.0],
                bladder_modulus: 0.3,
                bladder_volume: 8.0,
            },
            consistent: false,
        },
        Phantom {
            name: "consistent",
            description: "patient 1's anatomy with the Venezia applicator, its target simulated by the optimised model itself at the parameters in truth.toml",
            consistent: true,
            regression: 1.0,
            ..p1(
                "consistent",
                "",
                26.0,
                Params {
                    force: [0.0, 10.0, -15.0],
                    vagina_uterus_modulus: 0.06,
                    padding: [0.0, 0.0, 0.0, 0.0],
                    bladder_modulus: 0.3,
                    bladder_volume: 8.0,
                },
            )
        },
    ]
}

/// How much of the misfit between the applicator's angle and the anatomy's is taken by
/// the stem (turning the vagina) rather than the tandem (turning the uterus).
const STEM_SHARE: f64 = 0.5;

pub fn names() -> Vec<&'static str> {
    phantoms().iter().map(|p| p.name).collect()
}

#[derive(Debug, thiserror::Error)]
pub enum PhantomError {
    #[error("no phantom '{0}'; the built-in phantoms are {1}")]
    Unknown(String, String),
    #[error(transparent)]
    File(#[from] FileError),
    #[error("phantom {0}: {1}")]
    Prepare(String, PrepareError),
    #[error("phantom {0}: the placement simulation ended {1}")]
    Simulation(String, String),
}

/// What `make` reports.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Made {
    pub name: String,
    /// Labelled volumes of the planning map (cm^3): vagina-uterus, bladder.
    pub planning_volumes: [f64; 2],
    /// The hidden parameters the planning contours were simulated at, the bladder's volume
    /// absolute (cm^3). Not printed: only `consistent` tells its truth (`truth.toml`); the
    /// others' stay hidden from whoever calibrates them.
    #[serde(skip)]
    pub truth: Params,
    pub truth_status: String,
    pub seconds: f64,
}

impl Phantom {
    pub fn anatomy(&self) -> Anatomy {
        Anatomy::new(self.uterus_length, self.flexion, self.bladder_axes)
    }

    /// Diagnostic frame to planning frame.
    pub fn transform(&self) -> Matrix4<f64> {
        let [a, b, c] = self.rotation.map(f64::to_radians);
        let r = Rotation3::from_axis_angle(&V::z_axis(), c)
            * Rotation3::from_axis_angle(&V::y_axis(), b)
            * Rotation3::from_axis_angle(&V::x_axis(), a);
        let mut m = r.to_homogeneous();
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// The applicator's pose in the diagnostic frame: its base at the os, and its stem
    /// between the vaginal axis and the direction that puts the tandem along the chord of
    /// the canal over the tandem's length. A rigid applicator fits neither exactly; the
    /// insertion deforms both, as a real placement straightens the flexed uterus.
    fn pose(&self, anatomy: &Anatomy, design: &Design) -> Pose {
        // Headings from +z towards -y (anterior), in the sagittal plane.
        let heading = |d: V| (-d.y).atan2(d.z);
        let os = anatomy.uterus.points[0];
        let vagina = heading(os - anatomy.vagina.points[0]);
        let chord = heading(crate::insertion::at_length(&anatomy.uterus.points, design.tandem_length) - os);
        let stem = vagina + STEM_SHARE * (chord - design.tandem_angle.to_radians() - vagina);
        let up = V::new(0.0, -stem.sin(), stem.cos());
        let bend = V::new(0.0, -stem.cos(), -stem.sin());
        Pose { base: os, up, bend }
    }

    /// The anatomy the planning scan shows before the placement: the cervix regressed.
    fn regressed(&self, anatomy: &Anatomy) -> Anatomy {
        let mut a = anatomy.clone();
        let n = a.uterus.points.len();
        for k in 0..n {
            // The cervix is the uterus's first third; the body keeps its size.
            let s = k as f64 / (n - 1) as f64;
            let f = if s < 0.4 { self.regression } else { 1.0 };
            a.uterus.lateral[k] *= f;
            a.uterus.depth[k] *= f;
        }
        a
    }
}

/// Writes phantom `name`'s case folder `out` (which must not exist), all or nothing.
pub fn make(name: &str, out: &Path, o: &PrepareOptions) -> Result<Made, PhantomError> {
    let started = std::time::Instant::now();
    let p = phantoms()
        .into_iter()
        .find(|p| p.name == name)
        .ok_or_else(|| PhantomError::Unknown(name.into(), names().join(", ")))?;
    if out.exists() {
        return Err(error(out, "already exists; choose a new folder for the case").into());
    }
    let prepare_error = |e| PhantomError::Prepare(p.name.into(), e);
    let anatomy = p.anatomy();
    let centre = crate::anatomy::SCAN_CENTRE;
    let diagnostic = anatomy.labels(&diagnostic_grid(centre));
    let transform = p.transform();
    let design = Design::new(p.ovoid_diameter, p.cap);
    let pose = p.pose(&anatomy, &design);
    let rotate = |v: &V| transform.fixed_view::<3, 3>(0, 0) * v;
    let planning_pose = Pose { base: apply(&transform, &pose.base), up: rotate(&pose.up), bend: rotate(&pose.bend) };
    let mut placed = design.place(&planning_pose);
    // As the case's STL file will hold it (single precision), so `consistent` is exact.
    for v in &mut placed.surface.vertices {
        *v = v.map(|c| c as f32 as f64);
    }
    let tandem_length = (placed.tandem_tip - placed.tandem_base).norm();
    let grid = planning_grid(apply(&transform, &(centre + p.field_of_view_shift)));

    // The truth: meshed from finer contours (or, for `consistent`, exactly as `prepare` will).
    let labels = OrganLabels { vagina_uterus: 1, bladder: 2, cavity: 3 };
    let (truth_map, truth_options) = if p.consistent {
        (diagnostic.clone(), o.clone())
    } else {
        let regressed = p.regressed(&anatomy);
        let fine = Grid::axis_aligned([288, 288, 96], [0.625, 0.625, 1.0], diagnostic.grid.world(V::zeros()));
        (regressed.labels(&fine), o.clone())
    };
    let stage = |what: &str| tracing::debug!(seconds = started.elapsed().as_secs_f64(), "phantom: {what}");
    stage("label maps");
    let organs =
        mesh_organs(&truth_map, labels, anatomy.centrelines(), tandem_length, &truth_options).map_err(prepare_error)?;
    stage("organs meshed");
    let applicator = Applicator {
        surface: &placed.surface,
        tandem_tip: placed.tandem_tip,
        tandem_base: placed.tandem_base,
        stem: placed.stem,
        ovoids: &placed.ovoids,
    };
    // The planning contours: the simulated organs (the vagina-uterus wins where they
    // touch), and the cavity, which moves rigidly with the pelvis. The cavity's labels need
    // no simulation, so they are made beside it.
    let inverse = transform.try_inverse().expect("a rigid transform is invertible");
    let cavity = || {
        let mut planning = LabelMap::new(grid.clone());
        for (n, l) in planning.labels.iter_mut().enumerate() {
            if anatomy.label(&apply(&inverse, &grid.centre(n))) != 0 {
                *l = 3;
            }
        }
        planning
    };
    let (assembled, truth, outcome, mut planning) = std::thread::scope(|scope| {
        let cavity = scope.spawn(cavity);
        let assembled = assemble(&organs, &transform, &applicator, &truth_options).map_err(prepare_error)?;
        stage("applicator inserted");
        let lumen = assembled.scene.bodies[1].mesh.lumen_volume();
        let truth = Params { bladder_volume: lumen / 1e3 + p.truth.bladder_volume, ..p.truth };
        // On every core: the result does not depend on how many there are.
        let threads = brachyfit_fem::parallel::available();
        let statics = StaticOptions { threads, ..StaticOptions::default() };
        let sweeping = SweepOptions { threads, ..SweepOptions::default() };
        let outcome = simulate(&assembled.scene, &assembled.padding, &truth, &statics, &sweeping)
            .map_err(|e| PhantomError::Simulation(p.name.into(), e.to_string()))?;
        if !outcome.status.is_converged() {
            return Err(PhantomError::Simulation(p.name.into(), outcome.status.to_string()));
        }
        stage("placement simulated");
        let planning = join(cavity);
        Ok((assembled, truth, outcome, planning))
    })?;
    for (k, label) in [(1usize, 2u16), (0, 1)] {
        let b = &assembled.scene.bodies[k];
        let outer = outer_wall(&b.mesh, &outcome.positions[k]);
        let runs = voxelize(&grid, &outer.vertices, &outer.triangles)
            .map_err(|e| PhantomError::Simulation(p.name.into(), format!("{}: {e}", b.name)))?;
        for (l, inside) in planning.labels.iter_mut().zip(runs.mask()) {
            if inside {
                *l = label;
            }
        }
    }
    let planning_volumes = [planning.volume(1) / 1e3, planning.volume(2) / 1e3];
    stage("planning labels");

    write_case(&p, &truth, out, &diagnostic, &planning, &transform, &placed, &anatomy)?;
    Ok(Made {
        name: p.name.into(),
        planning_volumes,
        truth,
        truth_status: outcome.status.to_string(),
        seconds: started.elapsed().as_secs_f64(),
    })
}

#[allow(clippy::too_many_arguments)]
fn write_case(
    p: &Phantom,
    truth: &Params,
    out: &Path,
    diagnostic: &LabelMap,
    planning: &LabelMap,
    transform: &Matrix4<f64>,
    placed: &crate::applicator::Placed,
    anatomy: &Anatomy,
) -> Result<(), FileError> {
    crate::file::write_folder_atomically(out, |tmp: &Path| -> Result<(), FileError> {
        crate::nifti::write_labels(&tmp.join("diagnostic.nii.gz"), diagnostic, Convention::Lps)?;
        crate::nifti::write_labels(&tmp.join("planning.nii.gz"), planning, Convention::Lps)?;
        crate::surface_file::write_stl(&tmp.join("applicator.stl"), &placed.surface)?;
        let toml = case_toml(p, transform, placed, anatomy);
        std::fs::write(tmp.join("case.toml"), toml).map_err(|e| error(&tmp.join("case.toml"), e.to_string()))?;
        if p.consistent {
            let truth = toml::to_string(truth).map_err(|e| error(&tmp.join("truth.toml"), e.to_string()))?;
            let text = format!("# The parameters the planning contours were simulated at.\n{truth}");
            std::fs::write(tmp.join("truth.toml"), text).map_err(|e| error(&tmp.join("truth.toml"), e.to_string()))?;
        }
        Ok(())
    })
}

fn case_toml(p: &Phantom, transform: &Matrix4<f64>, placed: &crate::applicator::Placed, anatomy: &Anatomy) -> String {
    let point = |v: &V| format!("[{}, {}, {}]", v.x, v.y, v.z);
    let line = |l: &[V]| format!("[{}]", l.iter().map(point).collect::<Vec<_>>().join(", "));
    let rows: Vec<String> = (0..4)
        .map(|r| format!("[{}]", (0..4).map(|c| transform[(r, c)].to_string()).collect::<Vec<_>>().join(", ")))
        .collect();
    let (vagina, uterus) = anatomy.centrelines();
    let ovoids: Vec<String> = placed.ovoids.iter().map(|[a, b]| format!("[{}, {}]", point(a), point(b))).collect();
    format!(
        "# brachyfit phantom '{}': {}.\n# Synthetic; no patient's data.\nconvention = \"LPS\"\ndiagnostic = \"diagnostic.nii.gz\"\nplanning = \"planning.nii.gz\"\n\n[labels]\nvagina_uterus = 1\nbladder = 2\ncavity = 3\n\n[transform]\nmatrix = [{}]\n\n[applicator]\nsurface = \"applicator.stl\"\ntandem_tip = {}\ntandem_base = {}\nstem = {}\novoids = [{}]\n\n[centreline]\nvagina = {}\nuterus = {}\n",
        p.name,
        p.description,
        rows.join(", "),
        point(&placed.tandem_tip),
        point(&placed.tandem_base),
        point(&placed.stem),
        ovoids.join(", "),
        line(&vagina),
        line(&uterus),
    )
}
