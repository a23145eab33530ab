//! Rigid surfaces from files: the applicator exported from the planning system, as STL
//! (binary or ASCII) or Wavefront OBJ. Both are welded by exact coordinates (stl_io does
//! it for STL's triangle soup, this module for OBJ's objects and groups), so a watertight
//! export reads as a closed surface.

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
            // One index per position: with `single_index` tobj would copy a corner for each
            // normal or texture coordinate it has, and a watertight export with flat normals
            // would read as open.
            let options = tobj::LoadOptions { triangulate: true, single_index: false, ..Default::default() };
            let file = std::fs::File::open(path).map_err(|e| error(path, e.to_string()))?;
            // Materials say nothing about a surface's shape; a `mtllib` line is not followed
            // (it may name any file, `/dev/zero` or a pipe among them).
            let (models, _) =
                tobj::load_obj_buf(&mut std::io::BufReader::new(file), &options, |_| Ok(Default::default()))
                    .map_err(|e| error(path, format!("not a readable OBJ file: {e}")))?;
            // tobj numbers each object's or group's corners on its own: corners are welded
            // by exact coordinates across them, as STL's are.
            let mut s = TriSurface::default();
            let mut index: std::collections::HashMap<[u64; 3], u32> = std::collections::HashMap::new();
            for m in models {
                let corners: Vec<u32> = m
                    .mesh
                    .positions
                    .chunks_exact(3)
                    .map(|p| {
                        let v = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                        // -0 and 0 are one coordinate.
                        let key = [v.x + 0.0, v.y + 0.0, v.z + 0.0].map(f64::to_bits);
                        *index.entry(key).or_insert_with(|| {
                            s.vertices.push(v);
                            s.vertices.len() as u32 - 1
                        })
                    })
                    .collect();
                for t in m.mesh.indices.chunks_exact(3) {
                    let corner = |i: u32| corners.get(i as usize).copied();
                    match (corner(t[0]), corner(t[1]), corner(t[2])) {
                        (Some(a), Some(b), Some(c)) => s.triangles.push([a, b, c]),
                        _ => return Err(error(path, "a face names a vertex the file does not have")),
                    }
                }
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
        std::fs::write(dir.join("a.obj"), &obj).unwrap();
        read(&dir.join("a.obj")).unwrap().check_outward().unwrap();
        // As modelling tools export it: flat normals, two groups, and a material library
        // (here one that would never end if it were read).
        let mut exported = String::from("mtllib /dev/zero\n");
        for p in &s.vertices {
            exported += &format!("v {} {} {}\n", p.x, p.y, p.z);
        }
        for (k, t) in s.triangles.iter().enumerate() {
            if k == 0 || k == s.triangles.len() / 2 {
                exported += &format!("g part{k}\nusemtl m{k}\n");
            }
            let n = (s.vertices[t[1] as usize] - s.vertices[t[0] as usize])
                .cross(&(s.vertices[t[2] as usize] - s.vertices[t[0] as usize]))
                .normalize();
            exported += &format!("vn {} {} {}\n", n.x, n.y, n.z);
            exported += &format!("f {}//{} {}//{} {}//{}\n", t[0] + 1, k + 1, t[1] + 1, k + 1, t[2] + 1, k + 1);
        }
        std::fs::write(dir.join("exported.obj"), exported).unwrap();
        let welded = read(&dir.join("exported.obj")).unwrap();
        welded.check_outward().unwrap();
        assert_eq!((welded.vertices.len(), welded.triangles.len()), (s.vertices.len(), s.triangles.len()));
        std::fs::write(dir.join("short.obj"), "v 0 0 0\nv 1 0 0\nf 1 2 3\n").unwrap();
        let e = read(&dir.join("short.obj")).unwrap_err().to_string();
        assert!(e.contains("short.obj"), "{e}");
        let e = read(&dir.join("a.ply")).unwrap_err().to_string();
        assert!(e.contains("a.ply") && e.contains(".stl or .obj"), "{e}");
        std::fs::write(dir.join("bad.stl"), b"solid x\nfacet oops").unwrap();
        let e = read(&dir.join("bad.stl")).unwrap_err().to_string();
        assert!(e.contains("bad.stl"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
