//! The rigid transform from the diagnostic scan's frame to the planning scan's: a 4x4
//! matrix in `case.toml`, or an ITK/3D Slicer transform file.
//!
//! ITK files hold the transform that resamples the moving image onto the fixed one, so it
//! maps fixed-frame points to moving-frame points; with the planning scan fixed and the
//! diagnostic scan moving (the study's registration), the organs move by its inverse. ITK's
//! world is always LPS, so in an RAS case the file's transform is carried into RAS. A
//! registration that scaled or sheared would deform the organs before the simulation does,
//! so anything but a rotation and a translation is refused.

use crate::grid::Convention;
use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3};
use std::path::Path;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TransformError {
    #[error("is not rigid: its 3x3 part is {kind} (|R^T R - I| = {deviation:.2e}, det {det:.6})")]
    NotRigid { kind: &'static str, deviation: f64, det: f64 },
    #[error("is not a 3-D affine transform: its last row is not (0, 0, 0, 1)")]
    NotAffine,
    #[error("has a non-finite entry")]
    NonFinite,
    #[error("{0}")]
    File(String),
}

/// Checks `m` is a proper rigid transform (rotation and translation) to 1e-6.
pub fn check_rigid(m: &Matrix4<f64>) -> Result<(), TransformError> {
    if !m.iter().all(|v| v.is_finite()) {
        return Err(TransformError::NonFinite);
    }
    if m.row(3) != nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0) {
        return Err(TransformError::NotAffine);
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let deviation = (r.transpose() * r - Matrix3::identity()).abs().max();
    let det = r.determinant();
    if deviation > 1e-6 || det < 0.0 {
        let kind = if det < 0.0 { "a reflection" } else { "scaled or sheared" };
        return Err(TransformError::NotRigid { kind, deviation, det });
    }
    Ok(())
}

pub fn apply(m: &Matrix4<f64>, p: &Vector3<f64>) -> Vector3<f64> {
    (m * p.push(1.0)).xyz()
}

/// Reads an ITK transform file (`.tfm`/`.txt`, as 3D Slicer saves linear transforms) and
/// returns the map from the moving frame to the fixed frame (the inverse of the file's) in
/// the world of `convention`. Knows `AffineTransform`, `MatrixOffsetTransformBase`,
/// `Euler3DTransform`, `VersorRigid3DTransform` and `Rigid3DTransform` (double, 3-D), with a
/// centre in `FixedParameters`.
pub fn read_itk(path: &Path, convention: Convention) -> Result<Matrix4<f64>, TransformError> {
    let file = |p: String| TransformError::File(format!("{}: {p}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| file(e.to_string()))?;
    let field = |name: &str| text.lines().find_map(|l| l.trim().strip_prefix(name).map(str::trim));
    let kind = field("Transform:").ok_or_else(|| file("no 'Transform:' line: not an ITK transform file".into()))?;
    let numbers = |name: &str| -> Result<Vec<f64>, TransformError> {
        field(name)
            .ok_or_else(|| file(format!("no '{name}' line")))?
            .split_whitespace()
            .map(|v| v.parse::<f64>().map_err(|_| file(format!("'{name}' holds '{v}', not a number"))))
            .collect()
    };
    let p = numbers("Parameters:")?;
    // No centre is the origin; a centre that does not parse is an error, not the origin,
    // which would move the organs by (I - R) c without a word.
    let centre = match field("FixedParameters:").map(|_| numbers("FixedParameters:")).transpose()? {
        Some(c) if c.len() == 3 => Vector3::new(c[0], c[1], c[2]),
        Some(c) if c.is_empty() => Vector3::zeros(),
        Some(c) => return Err(file(format!("FixedParameters has {} values, not 3", c.len()))),
        None => Vector3::zeros(),
    };
    let need = |n: usize| {
        if p.len() == n { Ok(()) } else { Err(file(format!("{kind} needs {n} parameters, has {}", p.len()))) }
    };
    let base = kind.split('_').next().unwrap_or(kind);
    let (r, t) = match base {
        "AffineTransform" | "MatrixOffsetTransformBase" | "Rigid3DTransform" => {
            need(12)?;
            (Matrix3::from_row_slice(&p[..9]), Vector3::new(p[9], p[10], p[11]))
        }
        "Euler3DTransform" => {
            need(6)?;
            // ITK's default order (ComputeZYX off): R = Rz Rx Ry.
            let (rx, ry, rz) = (
                Rotation3::from_axis_angle(&Vector3::x_axis(), p[0]),
                Rotation3::from_axis_angle(&Vector3::y_axis(), p[1]),
                Rotation3::from_axis_angle(&Vector3::z_axis(), p[2]),
            );
            ((rz * rx * ry).into_inner(), Vector3::new(p[3], p[4], p[5]))
        }
        "VersorRigid3DTransform" => {
            need(6)?;
            let v = Vector3::new(p[0], p[1], p[2]);
            let w = (1.0 - v.norm_squared()).max(0.0).sqrt();
            let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, v.x, v.y, v.z));
            (q.to_rotation_matrix().into_inner(), Vector3::new(p[3], p[4], p[5]))
        }
        other => return Err(file(format!("transform type '{other}' is not supported (use an affine or rigid one)"))),
    };
    // ITK: x' = R (x - c) + c + t, from the fixed frame to the moving frame.
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&(centre + t - r * centre));
    check_rigid(&m).map_err(|e| file(format!("the transform {e}")))?;
    let lps = m.try_inverse().ok_or_else(|| file("the transform is singular".into()))?;
    // From ITK's LPS into an RAS case's world and back: the flip of the first two axes,
    // its own inverse.
    Ok(match convention {
        Convention::Lps => lps,
        Convention::Ras => {
            let flip = Convention::Lps.from_ras();
            flip * lps * flip
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rigid_transforms_pass_and_others_are_named() {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(Rotation3::from_euler_angles(0.1, 0.2, 0.3).matrix());
        m[(0, 3)] = 12.0;
        check_rigid(&m).unwrap();
        let mut scaled = m;
        scaled[(0, 0)] *= 1.01;
        assert!(matches!(check_rigid(&scaled), Err(TransformError::NotRigid { kind: "scaled or sheared", .. })));
        let mut mirrored = Matrix4::identity();
        mirrored[(0, 0)] = -1.0;
        assert!(matches!(check_rigid(&mirrored), Err(TransformError::NotRigid { kind: "a reflection", .. })));
    }

    #[test]
    fn itk_files_give_the_inverse_of_their_fixed_to_moving_map() {
        let dir = std::env::temp_dir().join(format!("brachyfit-tfm-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A rotation of 90 degrees about z around (10, 0, 0), then 5 mm along x.
        let affine = "#Insight Transform File V1.0\n#Transform 0\nTransform: AffineTransform_double_3_3\n\
            Parameters: 0 -1 0 1 0 0 0 0 1 5 0 0\nFixedParameters: 10 0 0\n";
        std::fs::write(dir.join("a.tfm"), affine).unwrap();
        let m = read_itk(&dir.join("a.tfm"), Convention::Lps).unwrap();
        // Fixed (10, 1, 0) -> R (0, 1, 0) + c + t = (-1, 0, 0) + (10, 0, 0) + (5, 0, 0) = (14, 0, 0).
        let back = apply(&m, &Vector3::new(14.0, 0.0, 0.0));
        assert!((back - Vector3::new(10.0, 1.0, 0.0)).norm() < 1e-12, "{back}");
        // The same rotation as a versor: sin(45 deg) about z.
        let versor = format!(
            "Transform: VersorRigid3DTransform_double_3_3\nParameters: 0 0 {} 5 0 0\nFixedParameters: 10 0 0\n",
            std::f64::consts::FRAC_1_SQRT_2
        );
        std::fs::write(dir.join("v.tfm"), versor).unwrap();
        assert!((read_itk(&dir.join("v.tfm"), Convention::Lps).unwrap() - m).abs().max() < 1e-12);
        let euler = "Transform: Euler3DTransform_double_3_3\nParameters: 0 0 1.5707963267948966 5 0 0\nFixedParameters: 10 0 0\n";
        std::fs::write(dir.join("e.tfm"), euler).unwrap();
        assert!((read_itk(&dir.join("e.tfm"), Convention::Lps).unwrap() - m).abs().max() < 1e-12);
        let sheared =
            "Transform: AffineTransform_double_3_3\nParameters: 1 0.2 0 0 1 0 0 0 1 0 0 0\nFixedParameters: 0 0 0\n";
        std::fs::write(dir.join("s.tfm"), sheared).unwrap();
        let e = read_itk(&dir.join("s.tfm"), Convention::Lps).unwrap_err().to_string();
        assert!(e.contains("s.tfm") && e.contains("not rigid"), "{e}");
        let centre =
            "Transform: AffineTransform_double_3_3\nParameters: 1 0 0 0 1 0 0 0 1 0 0 0\nFixedParameters: 0 x 0\n";
        std::fs::write(dir.join("c.tfm"), centre).unwrap();
        let e = read_itk(&dir.join("c.tfm"), Convention::Lps).unwrap_err().to_string();
        assert!(e.contains("'FixedParameters:' holds 'x', not a number"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// An ITK file is in LPS whatever the case's convention: read into an RAS case, it
    /// moves every point as it moves that point's LPS twin.
    #[test]
    fn an_itk_file_moves_an_ras_case_as_it_moves_lps() {
        let dir = std::env::temp_dir().join(format!("brachyfit-tfm-ras-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let euler =
            "Transform: Euler3DTransform_double_3_3\nParameters: 0.3 -0.2 0.5 4 -7 11\nFixedParameters: 10 -20 30\n";
        std::fs::write(dir.join("e.tfm"), euler).unwrap();
        let lps = read_itk(&dir.join("e.tfm"), Convention::Lps).unwrap();
        let ras = read_itk(&dir.join("e.tfm"), Convention::Ras).unwrap();
        let twin = |p: Vector3<f64>| Vector3::new(-p.x, -p.y, p.z);
        for p in [Vector3::new(0.0, 0.0, 0.0), Vector3::new(12.0, -5.0, 40.0), Vector3::new(-30.0, 60.0, -8.0)] {
            let moved = twin(apply(&lps, &twin(p)));
            assert!((apply(&ras, &p) - moved).norm() < 1e-12, "{p}: {} against {moved}", apply(&ras, &p));
        }
        // A translation's first two components change sign: the fault this test was written for.
        let shift = "Transform: AffineTransform_double_3_3\nParameters: 1 0 0 0 1 0 0 0 1 1 2 3\n";
        std::fs::write(dir.join("t.tfm"), shift).unwrap();
        let ras = read_itk(&dir.join("t.tfm"), Convention::Ras).unwrap();
        assert!((apply(&ras, &Vector3::zeros()) - Vector3::new(1.0, 2.0, -3.0)).norm() < 1e-12);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
