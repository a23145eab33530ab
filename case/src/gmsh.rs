//! Tetrahedral meshing by Gmsh, run as an external program (the study's mesher; its GPL
//! does not reach a program that only runs it).
//!
//! Gmsh gets the closed surfaces that bound one solid (an organ's outer wall and its lumens)
//! as discrete surfaces and fills the region between them with its HXT Delaunay algorithm
//! and optimiser, single-threaded so that a case always gives the same mesh. The boundary
//! vertices are kept as given. Measured here: on thick solids HXT's worst dihedral angle is
//! 12-22 degrees; on a 1 mm wall with the study's ~4 mm triangles it is about 8 degrees
//! (prisms through the same wall reach 7).
//!
//! The optimiser works on tetrahedra below quality 0.35. At Gmsh's default 0.5 it spent
//! 5.0 s of a 5.1 s run on the phantom's vagina-uterus, against 1.3 s at 0.35, for the same
//! worst angle (3.4 degrees, set by slivers between boundary triangles it may not move) and
//! 35 tetrahedra below 10 degrees either way. Gmsh's plain Delaunay (0.26 s) leaves 7.9
//! degrees in a sphere that HXT meshes at 16.5.

use crate::surface::TriSurface;
use brachyfit_fem::mesh::TetMesh;
use nalgebra::Vector3;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

#[derive(Clone, Debug)]
pub struct GmshOptions {
    /// The program (default `gmsh` on the `PATH`, or `BRACHYFIT_GMSH`).
    pub program: PathBuf,
    /// Largest interior element size (mm); `None` lets Gmsh grade from the boundary.
    pub max_size: Option<f64>,
    pub timeout: Duration,
}

impl Default for GmshOptions {
    fn default() -> Self {
        let program = std::env::var_os("BRACHYFIT_GMSH").map(PathBuf::from).unwrap_or_else(|| "gmsh".into());
        GmshOptions { program, max_size: None, timeout: Duration::from_secs(300) }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum GmshError {
    #[error(
        "could not run {program}: {error}. Gmsh meshes the organs: install it (Debian: apt-get install gmsh) or set BRACHYFIT_GMSH to its path"
    )]
    Missing { program: String, error: String },
    #[error("gmsh failed meshing {what}: {message}")]
    Failed { what: String, message: String },
    #[error("gmsh took over {0:?} meshing {1}")]
    Timeout(Duration, String),
    #[error("gmsh's output for {what} is unreadable: {problem}")]
    Output { what: String, problem: String },
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// The solid bounded by `surfaces` (the first the outer wall, outward; the others lumens
/// inside it, each oriented out of the solid, i.e. into its cavity). `what` names it in errors.
pub fn mesh_solid(surfaces: &[&TriSurface], what: &str, options: &GmshOptions) -> Result<TetMesh, GmshError> {
    let dir = scratch(what)?;
    let result = run(&dir, surfaces, what, options);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn scratch(what: &str) -> std::io::Result<PathBuf> {
    static COUNTER: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let safe: String = what.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '-' }).collect();
    let dir = std::env::temp_dir().join(format!("brachyfit-gmsh-{}-{n}-{safe}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}

fn run(dir: &Path, surfaces: &[&TriSurface], what: &str, options: &GmshOptions) -> Result<TetMesh, GmshError> {
    std::fs::write(dir.join("surfaces.msh"), surfaces_msh(surfaces))?;
    let loops: Vec<String> = (1..=surfaces.len()).map(|k| k.to_string()).collect();
    let mut geo = String::from("Merge \"surfaces.msh\";\n");
    for k in &loops {
        let _ = writeln!(geo, "Surface Loop({k}) = {{{k}}};");
    }
    let _ = writeln!(geo, "Volume(1) = {{{}}};", loops.join(", "));
    // SaveAll: the input surfaces carry physical tags, and MSH 2 would otherwise save only
    // the elements of physical groups.
    geo += "Mesh.Algorithm3D = 10;\nMesh.Optimize = 1;\nMesh.OptimizeThreshold = 0.35;\nGeneral.NumThreads = 1;\nMesh.MaxNumThreads3D = 1;\nMesh.SaveAll = 1;\n";
    if let Some(h) = options.max_size {
        let _ = writeln!(geo, "Mesh.MeshSizeMax = {h};");
    }
    std::fs::write(dir.join("solid.geo"), geo)?;
    // Gmsh writes its errors to stderr, its progress to stdout: one log holds both.
    let log = std::fs::File::create(dir.join("log"))?;
    let mut child = Command::new(&options.program)
        .current_dir(dir)
        .args(["-3", "-format", "msh22", "-o", "solid.msh", "solid.geo"])
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .map_err(|e| GmshError::Missing { program: options.program.display().to_string(), error: e.to_string() })?;
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if start.elapsed() > options.timeout {
            let _ = child.kill();
            let _ = child.wait();
            return Err(GmshError::Timeout(options.timeout, what.into()));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let log = std::fs::read_to_string(dir.join("log")).unwrap_or_default();
    let errors: Vec<&str> = log.lines().filter(|l| l.starts_with("Error")).collect();
    // Gmsh writes a file even after some errors; its error lines are the judgement.
    if !status.success() || !errors.is_empty() || !dir.join("solid.msh").exists() {
        let message = if errors.is_empty() { status.to_string() } else { errors.join("; ") };
        return Err(GmshError::Failed { what: what.into(), message });
    }
    let text = std::fs::read_to_string(dir.join("solid.msh"))?;
    let mut mesh = parse_tets(&text).map_err(|problem| GmshError::Output { what: what.into(), problem })?;
    mesh.orient();
    Ok(mesh)
}

/// Gmsh's MSH 2.2 ASCII: each surface a discrete entity with its own elementary tag.
fn surfaces_msh(surfaces: &[&TriSurface]) -> String {
    let mut s = String::from("$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$Nodes\n");
    let total: usize = surfaces.iter().map(|s| s.vertices.len()).sum();
    let _ = writeln!(s, "{total}");
    let mut id = 0;
    for surface in surfaces {
        for v in &surface.vertices {
            id += 1;
            // `{:?}` prints the shortest representation that reads back exactly.
            let _ = writeln!(s, "{id} {:?} {:?} {:?}", v.x, v.y, v.z);
        }
    }
    s += "$EndNodes\n$Elements\n";
    let _ = writeln!(s, "{}", surfaces.iter().map(|s| s.triangles.len()).sum::<usize>());
    let (mut element, mut offset) = (0, 0);
    for (k, surface) in surfaces.iter().enumerate() {
        for t in &surface.triangles {
            element += 1;
            let [a, b, c] = t.map(|v| v + offset + 1);
            let _ = writeln!(s, "{element} 2 2 {tag} {tag} {a} {b} {c}", tag = k + 1);
        }
        offset += surface.vertices.len() as u32;
    }
    s += "$EndElements\n";
    s
}

/// The tetrahedra (type 4) of an MSH 2.2 ASCII file and the nodes they use, renumbered
/// in the file's order.
fn parse_tets(text: &str) -> Result<TetMesh, String> {
    let mut lines = text.lines();
    let mut nodes: HashMap<u64, Vector3<f64>> = HashMap::new();
    let mut order: Vec<u64> = Vec::new();
    let mut tets: Vec<[u64; 4]> = Vec::new();
    while let Some(line) = lines.next() {
        match line.trim() {
            "$Nodes" => {
                let n: usize = lines.next().and_then(|l| l.trim().parse().ok()).ok_or("bad $Nodes count")?;
                for _ in 0..n {
                    let l = lines.next().ok_or("truncated $Nodes")?;
                    let f: Vec<&str> = l.split_whitespace().collect();
                    let parse = |s: &str| s.parse::<f64>().map_err(|_| format!("bad node line '{l}'"));
                    if f.len() < 4 {
                        return Err(format!("bad node line '{l}'"));
                    }
                    let id: u64 = f[0].parse().map_err(|_| format!("bad node id in '{l}'"))?;
                    nodes.insert(id, Vector3::new(parse(f[1])?, parse(f[2])?, parse(f[3])?));
                    order.push(id);
                }
            }
            "$Elements" => {
                let n: usize = lines.next().and_then(|l| l.trim().parse().ok()).ok_or("bad $Elements count")?;
                for _ in 0..n {
                    let l = lines.next().ok_or("truncated $Elements")?;
                    let f: Vec<u64> = l
                        .split_whitespace()
                        .map(|s| s.parse().map_err(|_| format!("bad element line '{l}'")))
                        .collect::<Result<_, _>>()?;
                    if f.len() >= 3 && f[1] == 4 {
                        let tags = f[2] as usize;
                        let v = f.get(3 + tags..3 + tags + 4).ok_or(format!("short tetrahedron line '{l}'"))?;
                        tets.push([v[0], v[1], v[2], v[3]]);
                    }
                }
            }
            _ => {}
        }
    }
    if tets.is_empty() {
        return Err("no tetrahedra".into());
    }
    let mut used: HashMap<u64, Option<u32>> = HashMap::new();
    for t in &tets {
        for id in t {
            if !nodes.contains_key(id) {
                return Err(format!("a tetrahedron refers to node {id}, which is not listed"));
            }
            used.insert(*id, None);
        }
    }
    let mut mesh = TetMesh { nodes: Vec::new(), tets: Vec::new() };
    for id in order {
        if let Some(slot @ None) = used.get_mut(&id) {
            *slot = Some(mesh.nodes.len() as u32);
            mesh.nodes.push(nodes[&id]);
        }
    }
    mesh.tets = tets.iter().map(|t| t.map(|id| used[&id].unwrap_or(0))).collect();
    Ok(mesh)
}
