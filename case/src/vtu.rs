//! Tetrahedral meshes as VTK XML unstructured grids (`.vtu`), which ParaView and 3D Slicer
//! open: the deformed organs, with the displacement from the rest shape as point data.

use brachyfit_fem::mesh::TetMesh;
use nalgebra::Vector3;
use std::fmt::Write as _;
use std::path::Path;

/// The file's text: `mesh` at `positions` (its nodes when `None`), with the displacement
/// from `mesh.nodes` when positions are given.
pub fn to_string(mesh: &TetMesh, positions: Option<&[Vector3<f64>]>) -> String {
    let at = positions.unwrap_or(&mesh.nodes);
    let mut s = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"UnstructuredGrid\" version=\"0.1\" byte_order=\"LittleEndian\">\n<UnstructuredGrid>\n",
    );
    let _ = writeln!(s, "<Piece NumberOfPoints=\"{}\" NumberOfCells=\"{}\">", at.len(), mesh.tets.len());
    s += "<Points>\n<DataArray type=\"Float64\" NumberOfComponents=\"3\" format=\"ascii\">\n";
    for p in at {
        let _ = writeln!(s, "{:?} {:?} {:?}", p.x, p.y, p.z);
    }
    s += "</DataArray>\n</Points>\n";
    if positions.is_some() {
        s += "<PointData Vectors=\"displacement\">\n<DataArray type=\"Float64\" Name=\"displacement\" NumberOfComponents=\"3\" format=\"ascii\">\n";
        for (p, x) in at.iter().zip(&mesh.nodes) {
            let d = p - x;
            let _ = writeln!(s, "{:?} {:?} {:?}", d.x, d.y, d.z);
        }
        s += "</DataArray>\n</PointData>\n";
    }
    s += "<Cells>\n<DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">\n";
    for t in &mesh.tets {
        let _ = writeln!(s, "{} {} {} {}", t[0], t[1], t[2], t[3]);
    }
    s += "</DataArray>\n<DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">\n";
    for k in 1..=mesh.tets.len() {
        let _ = writeln!(s, "{}", 4 * k);
    }
    // VTK_TETRA
    s += "</DataArray>\n<DataArray type=\"UInt8\" Name=\"types\" format=\"ascii\">\n";
    for _ in &mesh.tets {
        s += "10\n";
    }
    s += "</DataArray>\n</Cells>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n";
    s
}

pub fn write(path: &Path, mesh: &TetMesh, positions: Option<&[Vector3<f64>]>) -> Result<(), crate::file::FileError> {
    crate::file::write_atomically(path, |tmp| {
        std::fs::write(tmp, to_string(mesh, positions)).map_err(|e| e.to_string())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tetrahedron_is_written_with_its_displacement() {
        let mesh = TetMesh {
            nodes: vec![Vector3::zeros(), Vector3::x(), Vector3::y(), Vector3::z()],
            tets: vec![[0, 1, 2, 3]],
        };
        let moved: Vec<_> = mesh.nodes.iter().map(|p| p + Vector3::new(0.5, 0.0, 0.0)).collect();
        let s = to_string(&mesh, Some(&moved));
        assert!(s.contains("NumberOfPoints=\"4\" NumberOfCells=\"1\""));
        assert!(s.contains("Name=\"displacement\""));
        assert!(s.contains("0.5 0.0 0.0\n0.5 0.0 0.0"));
        assert!(s.contains("0 1 2 3\n") && s.contains(">\n10\n<"));
        let dir = std::env::temp_dir().join(format!("brachyfit-vtu-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        write(&dir.join("t.vtu"), &mesh, None).unwrap();
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
