//! `brachyfit bench mesh`: the phantom anatomy's organs from label map to tetrahedral mesh,
//! per organ: resolution, element quality and wall time (Gmsh included).

use anyhow::Result;
use brachyfit_case::anatomy::{Anatomy, SCAN_CENTRE, diagnostic_grid};
use brachyfit_case::hollow::VaginaUterus;
use brachyfit_case::organs::{OrganOptions, bladder, cavity, vagina_uterus};
use brachyfit_case::separate::crossings;
use nalgebra::Vector3;
use serde::Serialize;
use std::time::Instant;

#[derive(Debug, Serialize)]
pub struct Row {
    pub organ: &'static str,
    pub nodes: usize,
    pub tets: usize,
    pub min_dihedral: f64,
    pub below_10_degrees: usize,
    /// Solid volume and, for hollow organs, the lumen's (mm^3).
    pub volume: f64,
    pub lumen: Option<f64>,
    pub seconds: f64,
}

#[derive(Debug, Serialize)]
pub struct Figures {
    pub rows: Vec<Row>,
    pub cavity_vertices: usize,
    pub cavity_seconds: f64,
    /// Triangle pairs crossing between the organs' walls and the cavity (must be 0).
    pub crossings: usize,
    pub total_seconds: f64,
}

pub fn run(canal_length: f64) -> Result<Figures> {
    let start = Instant::now();
    let a = Anatomy::new(65.0, 1.0, Vector3::new(30.0, 22.0, 24.0));
    let map = a.labels(&diagnostic_grid(SCAN_CENTRE));
    let o = OrganOptions::default();
    let (vagina, uterus) = a.centrelines();
    let vu = VaginaUterus { vagina, uterus, wall: 1.0, canal_radius: 1.5, canal_length };
    let row = |organ, m: &brachyfit_case::meshing::Meshed, seconds| Row {
        organ,
        nodes: m.quality.nodes,
        tets: m.quality.tets,
        min_dihedral: m.quality.min_dihedral,
        below_10_degrees: m.quality.below_10_degrees,
        volume: m.quality.volume,
        lumen: m.quality.boundary_volumes.get(1).map(|v| v.abs()),
        seconds,
    };
    let t = Instant::now();
    let m = vagina_uterus(&map, 1, &vu, &o)?;
    let vu_row = row("vagina-uterus", &m, t.elapsed().as_secs_f64());
    let t = Instant::now();
    let b = bladder(&map, 2, 1, &m.boundary[0], &o)?;
    let bladder_row = row("bladder", &b, t.elapsed().as_secs_f64());
    let t = Instant::now();
    let c = cavity(&map, &[1, 2, 3], &o)?;
    let cavity_seconds = t.elapsed().as_secs_f64();
    let crossings = crossings(&m.boundary[0], &b.boundary[0]).len()
        + crossings(&m.boundary[0], &c).len()
        + crossings(&b.boundary[0], &c).len();
    Ok(Figures {
        rows: vec![vu_row, bladder_row],
        cavity_vertices: c.vertices.len(),
        cavity_seconds,
        crossings,
        total_seconds: start.elapsed().as_secs_f64(),
    })
}
