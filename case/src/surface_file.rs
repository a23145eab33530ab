//! Rigid surfaces from files: the applicator exported from the planning system, as STL
//! (binary or ASCII) or Wavefront OBJ. STL is a triangle soup; its corners are welded by
//! exact coordinates (stl_io does), so a watertight export reads as a closed surface.

use crate::file::{FileError, error, write_atomically};
use crate::surface::TriSurface;
use nalgebra::Vector3;
use std::path::Path;

/// Reads an `.stl` or `.obj` surface (millimetres, the case's world frame).
pub fn read(path: &Path) -> Result<TriSurface, FileError> {
    let extension = path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase());
    let surface = match extension.as_deref() {
        Some("stl") => {
            let mut file = std::fs::File::open(path).map_err(|e| error(path, e.to_string()))?;
            let mesh = stl_io::read_stl(&mut file).map_err(|e| error(path, format!("not a readable STL file: {e}")))?;
            TriSurface {
                vertices: mesh.vertices.iter().map(|v| Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64)).collect(),
                triangles: mesh.faces.iter().map(|f| f.vertices.map(|i| i as u32)).collect(),
            }
        }
        Some("obj") => {
            let options = tobj::LoadOptions { triangulate: true, single_index: true, ..Default::default() };
            let (models, _) =
                tobj::load_obj(path, &options).map_err(|e| error(path, format!("not a readable OBJ file: {e}")))?;
            let mut s = TriSurface::default();
            for m in models {
                let offset = s.vertices.len() as u32;
                s.vertices.extend(
                    m.mesh.positions.chunks_exact(3).map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)),
                );
                s.triangles
                    .extend(m.mesh.indices.chunks_exact(3).map(|t| [t[0] + offset, t[1] + offset, t[2] + offset]));
            }
            s
        }
        _ => return Err(error(path, "a surface must be an .stl or .obj file")),
    };
    if surface.triangles.is_empty() {
        return Err(error(path, "holds no triangles"));
    }
    Ok(surface)
}

/// Writes a binary STL.
pub fn write_stl(path: &Path, surface: &TriSurface) -> Result<(), FileError> {
    let triangles: Vec<stl_io::Triangle> = surface
        .triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|v| surface.vertices[v as usize]);
            let n = (b - a).cross(&(c - a)).try_normalize(0.0).unwrap_or_else(Vector3::zeros);
            let v = |p: Vector3<f64>| stl_io::Vector::new([p.x as f32, p.y as f32, p.z as f32]);
            stl_io::Triangle { normal: v(n), vertices: [v(a), v(b), v(c)] }
        })
        .collect();
    write_atomically(path, |tmp| {
        std::fs::File::create(tmp)
            .and_then(|mut f| stl_io::write_stl(&mut f, triangles.iter()))
            .map_err(|e| e.to_string())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::voxelize::tests::sphere;

    #[test]
    fn stl_and_obj_read_back_as_closed_surfaces() {
        let dir = std::env::temp_dir().join(format!("brachyfit-surface-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (v, t) = sphere(Vector3::new(1.0, 2.0, 3.0), 4.0, 6);
        let s = TriSurface { vertices: v, triangles: t };
        write_stl(&dir.join("a.stl"), &s).unwrap();
        let back = read(&dir.join("a.stl")).unwrap();
        back.check_outward().unwrap();
        assert_eq!(back.triangles.len(), s.triangles.len());
        assert!((back.volume() - s.volume()).abs() < 1e-3 * s.volume());
        let mut obj = String::new();
        for p in &s.vertices {
            obj += &format!("v {} {} {}\n", p.x, p.y, p.z);
        }
        for t in &s.triangles {
            obj += &format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1);
        }
        std::fs::write(dir.join("a.obj"), obj).unwrap();
        read(&dir.join("a.obj")).unwrap().check_outward().unwrap();
        let e = read(&dir.join("a.ply")).unwrap_err().to_string();
        assert!(e.contains("a.ply") && e.contains(".stl or .obj"), "{e}");
        std::fs::write(dir.join("bad.stl"), b"solid x\nfacet oops").unwrap();
        let e = read(&dir.join("bad.stl")).unwrap_err().to_string();
        assert!(e.contains("bad.stl"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
