//! `brachyfit prepare`: a case becomes a scene, once. The organs are meshed from the
//! diagnostic contours, moved into the planning frame, fixed at their inferior ends, opened
//! by the applicator's insertion, and bundled with the planning contours they are scored
//! against.

use crate::bundle::{Bundle, CAVITY, Diagnostic, FORMAT, Report, Targets, encode};
use crate::definition::Case;
use crate::grid::LabelMap;
use crate::hollow::{VaginaUterus, length, prefix};
use crate::insertion::{InsertionError, InsertionOptions, SpacerLine, at_length, insert, open_length, spacers};
use crate::meshing::{Meshed, MeshingError, fill, mesh_decimated};
use crate::organs::{
    OrganOptions, VAGINA_UTERUS, bladder_boundary, bladder_mesh, cavity, enclosed, vagina_uterus_boundary,
    vagina_uterus_mesh,
};
use crate::surface::TriSurface;
use crate::transform::apply;
use brachyfit_fem::material::{Material, Model};
use brachyfit_fem::mesh::TetMesh;
use brachyfit_fem::scene::{ANCHORS, Body, ContactSettings, RigidSurface, STUDY_BASES, Scene};
use nalgebra::{Matrix4, Vector3};

type V = Vector3<f64>;

#[derive(Clone, Debug)]
pub struct PrepareOptions {
    pub organs: OrganOptions,
    pub insertion: InsertionOptions,
    /// The vaginal wall (mm) and the uterine canal's radius (mm; the tandem's).
    pub vaginal_wall: f64,
    pub canal_radius: f64,
    /// The most inferior millimetres of the vagina-uterus and of the bladder, fixed in the
    /// superior-inferior direction.
    pub fixed: [f64; 2],
    /// Of those, the most inferior millimetres fixed in every direction: the introitus and
    /// the bladder's neck, anchored in the pelvic floor (`Body::fix_base`). Fixed in the
    /// superior-inferior direction only (the study's choice), an organ can slide and turn in
    /// the axial plane held by nothing but contact.
    pub anchored: [f64; 2],
    /// Elements meet an energy barrier below this volume ratio in every simulation of the
    /// scene (`Material::inversion_barrier`): the same material above it, and no state
    /// with an element turned inside out, which the study's solver could reach and had to
    /// score as a failure.
    pub inversion_barrier: f64,
    pub poisson_ratio: f64,
    /// The study's generic lower-bound moduli for the insertion (N/mm^2): vagina-uterus,
    /// bladder.
    pub insertion_moduli: [f64; 2],
    /// Where the padding spheres sit, as fractions of the vagina's centreline from the
    /// introitus.
    pub padding: [f64; 4],
}

impl Default for PrepareOptions {
    fn default() -> Self {
        PrepareOptions {
            organs: OrganOptions::default(),
            insertion: InsertionOptions::default(),
            vaginal_wall: 1.0,
            canal_radius: 1.5,
            fixed: STUDY_BASES,
            anchored: ANCHORS,
            inversion_barrier: 0.1,
            poisson_ratio: 0.45,
            insertion_moduli: [0.001, 0.05],
            padding: [0.2, 0.4, 0.6, 0.8],
        }
    }
}

impl PrepareOptions {
    /// The default options with the organs' outer walls decimated to `scale` times the
    /// default vertex counts (800 vagina-uterus, 250 bladder; lumens follow the wall's
    /// density). How fine the meshes are is the lever between an evaluation's time and its
    /// Dice error (`brachyfit bench accuracy`).
    pub fn with_resolution(scale: f64) -> Result<PrepareOptions, PrepareError> {
        if !(RESOLUTIONS.0..=RESOLUTIONS.1).contains(&scale) {
            return Err(PrepareError::Bad(format!(
                "resolution {scale} is outside [{}, {}] (times the default vertex counts)",
                RESOLUTIONS.0, RESOLUTIONS.1
            )));
        }
        let mut o = PrepareOptions::default();
        let scaled = |n: usize| ((n as f64 * scale).round() as usize).max(1);
        o.organs.vagina_uterus_vertices = scaled(o.organs.vagina_uterus_vertices);
        o.organs.bladder_vertices = scaled(o.organs.bladder_vertices);
        Ok(o)
    }
}

/// The resolutions `with_resolution` accepts, bounds that only keep a request sane: at 0.5
/// the built-in phantom's bladder already passes through itself after decimation (which
/// preparing refuses, naming the triangles), and at 2 an evaluation takes 2.6 times the
/// default's (`brachyfit bench accuracy`).
pub const RESOLUTIONS: (f64, f64) = (0.25, 4.0);

#[derive(Debug, thiserror::Error)]
pub enum PrepareError {
    #[error(transparent)]
    Meshing(#[from] MeshingError),
    #[error(transparent)]
    Insertion(#[from] InsertionError),
    #[error("{0}")]
    Bad(String),
}

/// The organs meshed in the diagnostic frame.
pub struct Organs {
    pub vagina_uterus: Meshed,
    pub bladder: Meshed,
    pub cavity: TriSurface,
    pub lumen: VaginaUterus,
}

/// Which labels of a diagnostic map are which organ.
#[derive(Clone, Copy, Debug)]
pub struct OrganLabels {
    pub vagina_uterus: u16,
    pub bladder: u16,
    pub cavity: u16,
}

pub fn mesh_organs(
    map: &LabelMap,
    labels: OrganLabels,
    centrelines: (Vec<V>, Vec<V>),
    tandem_length: f64,
    o: &PrepareOptions,
) -> Result<Organs, PrepareError> {
    let lumen = VaginaUterus {
        vagina: centrelines.0,
        uterus: centrelines.1,
        wall: o.vaginal_wall,
        canal_radius: o.canal_radius,
        canal_length: tandem_length,
    };
    // The bladder and the cavity are decimated beside the vagina-uterus (each alone is
    // single-threaded and deterministic); the bladder is kept clear of the vagina-uterus's
    // final wall while Gmsh fills the vagina-uterus, and then filled beside it. Errors are
    // reported in the order the organs are listed, whichever came first.
    let (vu, bl, cav) = std::thread::scope(|scope| -> Result<_, MeshingError> {
        let others = scope.spawn(|| {
            let bl = bladder_boundary(map, labels.bladder, labels.vagina_uterus, &o.organs);
            let cav = cavity(map, &[labels.vagina_uterus, labels.bladder, labels.cavity], &o.organs);
            (bl, cav)
        });
        let vu = vagina_uterus_boundary(map, labels.vagina_uterus, &lumen, &o.organs)?;
        let wall = vu.boundary[0].clone();
        let filling = scope.spawn(|| fill(vu, VAGINA_UTERUS, &vagina_uterus_mesh(&o.organs)));
        let (bl, cav) = join(others);
        let bl = bl.and_then(|b| mesh_decimated(b, &[&wall], "bladder", &bladder_mesh(&o.organs)));
        let vu = join(filling)?;
        Ok((vu, bl?, cav?))
    })?;
    enclosed(&cav, VAGINA_UTERUS, &vu.boundary[0])?;
    enclosed(&cav, "bladder", &bl.boundary[0])?;
    Ok(Organs { vagina_uterus: vu, bladder: bl, cavity: cav, lumen })
}

/// A scoped thread's result, its panic carried on.
pub(crate) fn join<T>(h: std::thread::ScopedJoinHandle<'_, T>) -> T {
    h.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic))
}

/// The applicator in the planning frame, with the axes its spacers follow.
pub struct Applicator<'a> {
    pub surface: &'a TriSurface,
    pub tandem_tip: V,
    pub tandem_base: V,
    pub stem: V,
    pub ovoids: &'a [[V; 2]],
}

/// The start state, assembled and opened.
pub struct Assembled {
    pub scene: Scene,
    pub padding: Vec<V>,
    pub fixed_nodes: [usize; 2],
    pub spacers: usize,
    pub insertion_steps: usize,
    pub insertion_seconds: f64,
    pub clearance: f64,
}

fn moved(mesh: &TetMesh, m: &Matrix4<f64>) -> TetMesh {
    TetMesh { nodes: mesh.nodes.iter().map(|x| apply(m, x)).collect(), tets: mesh.tets.clone() }
}

/// Moves `organs` by `transform` (diagnostic to planning) and inserts `applicator`.
pub fn assemble(
    organs: &Organs,
    transform: &Matrix4<f64>,
    applicator: &Applicator,
    o: &PrepareOptions,
) -> Result<Assembled, PrepareError> {
    let vu_mesh = moved(&organs.vagina_uterus.mesh, transform);
    let bl_mesh = moved(&organs.bladder.mesh, transform);
    let mut vu = Body::new(
        "vagina-uterus",
        vu_mesh.clone(),
        Material::new(Model::Corotational, o.insertion_moduli[0], o.poisson_ratio),
    );
    vu.fix_base(o.fixed[0], o.anchored[0]);
    let mut bl =
        Body::new("bladder", bl_mesh.clone(), Material::new(Model::NeoHookean, o.insertion_moduli[1], o.poisson_ratio));
    bl.fix_base(o.fixed[1], o.anchored[1]);
    let fixed_nodes = [vu.fixed.iter().filter(|&&f| f != 0).count(), bl.fixed.iter().filter(|&&f| f != 0).count()];
    let cavity = RigidSurface {
        name: CAVITY.into(),
        vertices: organs.cavity.vertices.iter().map(|x| apply(transform, x)).collect(),
        triangles: organs.cavity.triangles.clone(),
    };
    let scene =
        Scene { bodies: vec![vu, bl], rigid: vec![cavity], contact: ContactSettings::default(), ..Default::default() };

    // The spacers start on the cavities' centrelines in the planning frame: the tandem's
    // on the uterine canal, the stem's and the ovoids' in the vagina below the os.
    let to_planning = |line: &[V]| -> Vec<V> { line.iter().map(|x| apply(transform, x)).collect() };
    let canal = to_planning(&organs.lumen.canal());
    let down: Vec<V> = to_planning(&organs.lumen.vagina).into_iter().rev().collect();
    let a = applicator;
    let stem_length = (a.stem - a.tandem_base).norm();
    let up = (a.tandem_base - a.stem).try_normalize(1e-9).unwrap_or_else(V::z);
    // The tandem's spacers start in the canal as meshed, short of its closed end by its
    // radius, where the decimated wall may be.
    let open = open_length(&canal, &vu_mesh, 0.25);
    let full = length(&canal);
    if open < 0.5 * full {
        return Err(PrepareError::Bad(format!(
            "the meshed uterine canal is open for only {open:.1} mm of its {full:.1} mm: the tandem's spacers have no room to start in"
        )));
    }
    if open < full {
        tracing::info!("the meshed uterine canal closes {:.1} mm short of its centreline's end", full - open);
    }
    let mut lines = vec![
        SpacerLine { from: prefix(&canal, open - o.canal_radius), to: [a.tandem_base, a.tandem_tip] },
        SpacerLine { from: prefix(&down, stem_length), to: [a.tandem_base, a.stem] },
    ];
    // An ovoid's spacers start at the heights they end at, so that they open the lumen
    // sideways rather than drag its wall down along the vagina.
    for ovoid in a.ovoids {
        let depth = |x: &V| (a.tandem_base - x).dot(&up).max(0.0);
        lines.push(SpacerLine {
            from: vec![at_length(&down, depth(&ovoid[0])), at_length(&down, depth(&ovoid[1]))],
            to: *ovoid,
        });
    }
    let motions = spacers(&lines, &a.surface.vertices, &o.insertion);
    let rigid = RigidSurface {
        name: "applicator".into(),
        vertices: a.surface.vertices.clone(),
        triangles: a.surface.triangles.clone(),
    };
    let inserted = insert(&scene, &motions, &rigid, &o.insertion)?;
    let mut scene = scene;
    scene.rigid.insert(0, rigid);

    // The padding spheres: on the vagina's centreline, carried by the lumen's opening (the
    // mean displacement of the lumen's nodes around each point).
    let vagina = to_planning(&organs.lumen.vagina);
    let total = length(&vagina);
    let rest = &scene.bodies[0].mesh.nodes;
    let start = &inserted.positions[0];
    let lumen_nodes: Vec<usize> = {
        let mut n: Vec<usize> = scene.bodies[0]
            .mesh
            .surfaces()
            .iter()
            .filter(|s| s.is_lumen())
            .flat_map(|s| s.triangles.iter().flatten().map(|&i| i as usize).collect::<Vec<_>>())
            .collect();
        n.sort_unstable();
        n.dedup();
        n
    };
    let mut padding = Vec::new();
    for f in o.padding {
        let c = at_length(&vagina, f * total);
        let near: Vec<usize> = lumen_nodes.iter().copied().filter(|&i| (rest[i] - c).norm() < 12.0).collect();
        let shift = if near.is_empty() {
            V::zeros()
        } else {
            near.iter().map(|&i| start[i] - rest[i]).sum::<V>() / near.len() as f64
        };
        padding.push(c + shift);
    }
    // The pre-deformed organs are the scene's rest state, as a mesh exported from the
    // study's insertion and loaded for its optimisation would be: the insertion's generic
    // parameters leave no stress for an evaluation's own parameters to inherit.
    for (b, p) in scene.bodies.iter_mut().zip(&inserted.positions) {
        b.mesh.nodes = p.clone();
        b.start = None;
        b.material.inversion_barrier = o.inversion_barrier;
    }
    Ok(Assembled {
        scene,
        padding,
        fixed_nodes,
        spacers: inserted.spacers,
        insertion_steps: inserted.sweep.steps,
        insertion_seconds: inserted.sweep.seconds,
        clearance: inserted.clearance,
    })
}

/// What `prepare` reports beyond the bundle: timings.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Timings {
    pub meshing_seconds: f64,
    pub insertion_seconds: f64,
    pub total_seconds: f64,
}

/// A case's scene bundle.
pub fn prepare(case: &Case, o: &PrepareOptions) -> Result<(Bundle, Timings), PrepareError> {
    let started = std::time::Instant::now();
    let l = case.file.labels;
    let labels = OrganLabels { vagina_uterus: l.vagina_uterus, bladder: l.bladder, cavity: l.cavity };
    let line = |p: &[[f64; 3]]| p.iter().map(|&x| V::from(x)).collect::<Vec<V>>();
    let centrelines = (line(&case.file.centreline.vagina), line(&case.file.centreline.uterus));
    let organs = mesh_organs(&case.diagnostic, labels, centrelines, case.tandem_length(), o)?;
    let meshing_seconds = started.elapsed().as_secs_f64();
    let a = &case.file.applicator;
    let ovoids: Vec<[V; 2]> = a.ovoids.iter().map(|s| [V::from(s[0]), V::from(s[1])]).collect();
    let applicator = Applicator {
        surface: &case.applicator,
        tandem_tip: V::from(a.tandem_tip),
        tandem_base: V::from(a.tandem_base),
        stem: V::from(a.stem),
        ovoids: &ovoids,
    };
    let assembled = assemble(&organs, &case.transform, &applicator, o)?;
    let targets = Targets::new(&case.planning, l.vagina_uterus, l.bladder);
    let starts: Vec<Vec<V>> = assembled.scene.bodies.iter().map(|b| b.start_positions().to_vec()).collect();
    let start_dice = crate::simulate::dice(&assembled.scene, &starts, &targets).map_err(PrepareError::Bad)?;
    let name = case.dir.canonicalize().ok().and_then(|d| d.file_name().map(|n| n.to_string_lossy().into_owned()));
    let bundle = Bundle {
        format: FORMAT.into(),
        case: name.unwrap_or_else(|| "case".into()),
        convention: case.file.convention,
        scene: assembled.scene,
        padding: assembled.padding,
        targets,
        report: Report {
            vagina_uterus: organs.vagina_uterus.quality.clone(),
            bladder: organs.bladder.quality.clone(),
            cavity_vertices: organs.cavity.vertices.len(),
            applicator_vertices: case.applicator.vertices.len(),
            dropped: [organs.vagina_uterus.dropped, organs.bladder.dropped],
            fixed_nodes: assembled.fixed_nodes,
            spacers: assembled.spacers,
            insertion_steps: assembled.insertion_steps,
            applicator_clearance: assembled.clearance,
            start_dice,
        },
        diagnostic: Some(Diagnostic {
            grid: case.diagnostic.grid.clone(),
            runs: encode(&case.diagnostic),
            to_planning: case.transform,
            nodes: vec![organs.vagina_uterus.mesh.nodes.clone(), organs.bladder.mesh.nodes.clone()],
        }),
    };
    let timings = Timings {
        meshing_seconds,
        insertion_seconds: assembled.insertion_seconds,
        total_seconds: started.elapsed().as_secs_f64(),
    };
    Ok((bundle, timings))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::anatomy::{Anatomy, SCAN_CENTRE, diagnostic_grid};

    /// A bladder contoured apart from the other organs, with no cavity label around it, is
    /// not in the cavity's piece: refused, not simulated unconstrained.
    #[test]
    fn an_organ_outside_the_cavity_is_refused() {
        let anatomy = Anatomy::new(65.0, 1.0, V::new(30.0, 22.0, 24.0));
        let mut map = anatomy.labels(&diagnostic_grid(SCAN_CENTRE));
        // The bladder's place becomes cavity, and a ball of 10 mm in a corner of the field
        // of view, clear of the cavity's ellipsoid, becomes the bladder.
        let corner = V::new(75.0, 52.0, 0.0);
        for n in 0..map.labels.len() {
            let [i, j, k] = map.grid.voxel(n);
            let x = map.grid.world(V::new(i as f64, j as f64, k as f64));
            if map.labels[n] == 2 {
                map.labels[n] = 3;
            } else if (x - corner).norm() <= 10.0 {
                assert_eq!(map.labels[n], 0, "the corner is outside the cavity");
                map.labels[n] = 2;
            }
        }
        let labels = OrganLabels { vagina_uterus: 1, bladder: 2, cavity: 3 };
        let error = match mesh_organs(&map, labels, anatomy.centrelines(), 40.0, &PrepareOptions::default()) {
            Ok(_) => panic!("a bladder outside the cavity was meshed"),
            Err(e) => e.to_string(),
        };
        assert!(error.starts_with("abdomino-pelvic cavity: ") && error.contains("of the bladder's"), "{error}");
        assert!(error.contains("outer-wall vertices lie outside it"), "{error}");
    }
}
