//! NIfTI-1 label maps (`.nii`, `.nii.gz`): the files 3D Slicer and ITK-SNAP export.
//!
//! The voxel-to-world affine is read as nibabel reads it: the sform when its code is set,
//! else the qform; a file with neither has no stated orientation and is refused rather than
//! guessed (tools disagree on the fallback). Written files carry both, equal, so ITK (which
//! may prefer the qform) and nibabel agree on them, unless the grid is sheared: a qform
//! cannot hold a shear, so there it is the nearest rotation and ITK places the voxels
//! otherwise than the sform does.

use crate::file::{FileError, error, write_atomically};
use crate::grid::{Convention, Grid, LabelMap};
use ::nifti::writer::WriterOptions;
use ::nifti::{NiftiHeader, NiftiObject, NiftiType, ReaderOptions};
use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3};
use std::path::Path;

fn describe(e: ::nifti::NiftiError) -> String {
    match e {
        ::nifti::NiftiError::Io(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            "truncated: the file ends before its header or voxel data does".into()
        }
        ::nifti::NiftiError::Io(io) if io.kind() == std::io::ErrorKind::NotFound => "no such file".into(),
        ::nifti::NiftiError::InvalidFormat => "not a NIfTI-1 file (bad magic or header size)".into(),
        ::nifti::NiftiError::IncompatibleLength(got, want) => {
            format!("truncated: {got} bytes of voxel data where the header needs {want}")
        }
        other => other.to_string(),
    }
}

/// The header's voxel-to-RAS affine (nibabel's choice: sform, else qform).
pub fn header_affine(h: &NiftiHeader) -> Option<Matrix4<f64>> {
    if h.sform_code > 0 {
        let rows = [h.srow_x, h.srow_y, h.srow_z];
        let mut a = Matrix4::identity();
        for (r, row) in rows.iter().enumerate() {
            for c in 0..4 {
                a[(r, c)] = row[c] as f64;
            }
        }
        return Some(a);
    }
    if h.qform_code > 0 {
        let (b, c, d) = (h.quatern_b as f64, h.quatern_c as f64, h.quatern_d as f64);
        // The spec's a = sqrt(1 - b^2 - c^2 - d^2); rounding can push the sum past 1.
        let a = (1.0 - (b * b + c * c + d * d)).max(0.0).sqrt();
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(a, b, c, d));
        let r = q.to_rotation_matrix().into_inner();
        let qfac = if h.pixdim[0] < 0.0 { -1.0 } else { 1.0 };
        let scale = Vector3::new(h.pixdim[1] as f64, h.pixdim[2] as f64, qfac * h.pixdim[3] as f64);
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&(r * Matrix3::from_diagonal(&scale)));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vector3::new(
            h.quatern_x as f64,
            h.quatern_y as f64,
            h.quatern_z as f64,
        ));
        return Some(m);
    }
    None
}

/// The most bytes of header extensions a label map may carry (the reader holds them all).
const MAX_EXTENSION_BYTES: f32 = (64 << 20) as f32;

/// Reads a label map into the world frame of `convention`. Labels must be non-negative
/// integers below 65,536 (float files holding such values are accepted).
pub fn read_labels(path: &Path, convention: Convention) -> Result<LabelMap, FileError> {
    // The header alone first: its checks (the grid's size among them) come before the
    // volume it describes is read and converted.
    let header = NiftiHeader::from_file(path).map_err(|e| error(path, describe(e)))?;
    scalar_voxels(&header).map_err(|p| error(path, p))?;
    millimetres(&header).map_err(|p| error(path, p))?;
    let dims = spatial_dims(&header).map_err(|p| error(path, p))?;
    // Voxels are read as slope x value + intercept: a NaN would make every label NaN, and
    // the error would name a voxel rather than the header.
    if !(header.scl_slope.is_finite() && header.scl_inter.is_finite()) {
        return Err(error(
            path,
            format!("header's scaling (scl_slope {}, scl_inter {}) is not finite", header.scl_slope, header.scl_inter),
        ));
    }
    let single_file = &header.magic == b"n+1\0";
    if single_file && !(352.0..=352.0 + MAX_EXTENSION_BYTES).contains(&header.vox_offset) {
        return Err(error(
            path,
            format!("header's vox_offset {} is not from 352 to 352 + 64 MiB of extensions", header.vox_offset),
        ));
    }
    let ras = header_affine(&header)
        .ok_or_else(|| error(path, "has neither an sform nor a qform (both codes 0): its orientation is unknown"))?;
    let grid = Grid { dims, affine: convention.from_ras() * ras };
    grid.validate().map_err(|e| error(path, e.to_string()))?;
    let object = ReaderOptions::new().read_file(path).map_err(|e| error(path, describe(e)))?;
    // The reader takes the voxels to follow the extensions; the standard lets padding
    // come between them, which the reader would take for voxels, every label shifted.
    let data_start = 352 + object.extensions().bytes_on_disk();
    if single_file && (data_start as f32) > header.vox_offset {
        return Err(error(
            path,
            format!(
                "its extensions end at byte {data_start}, past its voxels' start (vox_offset {})",
                header.vox_offset
            ),
        ));
    }
    if single_file && data_start as f32 != header.vox_offset {
        return Err(error(
            path,
            format!(
                "its voxels start at byte {} (vox_offset), after {} bytes of padding this reader cannot skip; \
                 save it again without padding (as nibabel, ITK or 3D Slicer do)",
                header.vox_offset,
                header.vox_offset - data_start as f32
            ),
        ));
    }
    use ::nifti::IntoNdArray;
    let data = object.into_volume().into_ndarray::<f64>().map_err(|e| error(path, describe(e)))?;
    // Further dimensions are all 1 (checked above), missing ones count as 1.
    let mut data = data;
    while data.ndim() > 3 {
        let last = ndarray::Axis(data.ndim() - 1);
        data = data.index_axis_move(last, 0);
    }
    while data.ndim() < 3 {
        let next = ndarray::Axis(data.ndim());
        data = data.insert_axis(next);
    }
    let data = data
        .into_dimensionality::<ndarray::Ix3>()
        .ok()
        .filter(|d| d.shape() == dims)
        .ok_or_else(|| error(path, format!("voxel data does not have the header's shape {dims:?}")))?;
    let mut labels = LabelMap::new(grid);
    let mut n = 0;
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let v = data[[i, j, k]];
                if !((0.0..65536.0).contains(&v) && v.fract() == 0.0) {
                    return Err(error(
                        path,
                        format!("voxel ({i}, {j}, {k}) holds {v}, which is not a label (an integer 0-65535)"),
                    ));
                }
                labels.labels[n] = v as u16;
                n += 1;
            }
        }
    }
    Ok(labels)
}

/// A voxel must be one number whose size the header states consistently: the reader sizes
/// the data by `bitpix` and decodes it by `datatype`, and a mismatch would fail inside it.
fn scalar_voxels(h: &NiftiHeader) -> Result<(), String> {
    use NiftiType::*;
    let kind = h.data_type().map_err(|_| format!("header's datatype {} is not a NIfTI-1 type", h.datatype))?;
    if !matches!(kind, Uint8 | Int8 | Uint16 | Int16 | Uint32 | Int32 | Uint64 | Int64 | Float32 | Float64) {
        return Err(format!("holds {kind:?} voxels, not labels (integers or floats)"));
    }
    if i64::from(h.bitpix) != 8 * kind.size_of() as i64 {
        return Err(format!(
            "header's bitpix is {}, but its datatype {kind:?} has {} bits",
            h.bitpix,
            8 * kind.size_of()
        ));
    }
    Ok(())
}

/// Coordinates are read as millimetres, which is what unit code 0 (unknown) means in
/// practice; metres or micrometres would scale the anatomy a thousandfold.
fn millimetres(h: &NiftiHeader) -> Result<(), String> {
    match h.xyzt_units & 0x07 {
        0 | 2 => Ok(()),
        1 => Err("states its coordinates in metres (xyzt_units); brachyfit reads millimetres".into()),
        3 => Err("states its coordinates in micrometres (xyzt_units); brachyfit reads millimetres".into()),
        code => Err(format!("header's spatial unit code {code} (xyzt_units) is not a NIfTI unit")),
    }
}

/// The three spatial dimensions; any further ones must be 1 (a 3-D volume).
fn spatial_dims(h: &NiftiHeader) -> Result<[usize; 3], String> {
    let rank = h.dim[0] as usize;
    if !(1..=7).contains(&rank) {
        return Err(format!("header's dim[0] is {rank}, not 1-7"));
    }
    if h.dim[1..=rank].iter().skip(3).any(|&d| d > 1) {
        return Err(format!("is a {rank}-D image of {:?}, not a 3-D label map", &h.dim[1..=rank]));
    }
    let mut dims = [1usize; 3];
    for (a, d) in dims.iter_mut().enumerate().take(rank.min(3)) {
        *d = h.dim[1 + a] as usize;
    }
    Ok(dims)
}

/// A header for `grid` (in `convention`'s world): sform and qform both set to its affine,
/// millimetres; the qform exactly when the affine is a rotation times a scaling.
fn header_for(grid: &Grid, convention: Convention, description: &str) -> NiftiHeader {
    let ras = convention.from_ras() * grid.affine;
    let mut h = NiftiHeader { sform_code: 1, qform_code: 1, xyzt_units: 2, ..Default::default() };
    for c in 0..4 {
        h.srow_x[c] = ras[(0, c)] as f32;
        h.srow_y[c] = ras[(1, c)] as f32;
        h.srow_z[c] = ras[(2, c)] as f32;
    }
    let linear = ras.fixed_view::<3, 3>(0, 0).into_owned();
    let spacing = Vector3::new(linear.column(0).norm(), linear.column(1).norm(), linear.column(2).norm());
    let mut r = linear * Matrix3::from_diagonal(&spacing.map(|s| 1.0 / s));
    let qfac = if r.determinant() < 0.0 { -1.0 } else { 1.0 };
    r.column_mut(2).scale_mut(qfac);
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
    // The spec stores b, c, d with a >= 0.
    let q = if q.w < 0.0 { -q.into_inner() } else { q.into_inner() };
    (h.quatern_b, h.quatern_c, h.quatern_d) = (q.i as f32, q.j as f32, q.k as f32);
    (h.quatern_x, h.quatern_y, h.quatern_z) = (ras[(0, 3)] as f32, ras[(1, 3)] as f32, ras[(2, 3)] as f32);
    h.pixdim = [qfac as f32, spacing.x as f32, spacing.y as f32, spacing.z as f32, 1.0, 1.0, 1.0, 1.0];
    let mut descrip = description.as_bytes().to_vec();
    descrip.resize(80, 0);
    h.descrip = descrip;
    h
}

/// Writes `labels` (uint8 when every label fits, else uint16) in `convention`'s world.
pub fn write_labels(path: &Path, labels: &LabelMap, convention: Convention) -> Result<(), FileError> {
    let [nx, ny, nz] = labels.grid.dims;
    let header = header_for(&labels.grid, convention, "brachyfit label map");
    let shape = (nx, ny, nz);
    let at = |i: usize, j: usize, k: usize| labels.labels[labels.grid.index(i, j, k)];
    if labels.labels.iter().all(|&l| l <= u8::MAX as u16) {
        let data = ndarray::Array3::from_shape_fn(shape, |(i, j, k)| at(i, j, k) as u8);
        atomically(path, |tmp| WriterOptions::new(tmp).reference_header(&header).write_nifti(&data))
    } else {
        let data = ndarray::Array3::from_shape_fn(shape, |(i, j, k)| at(i, j, k));
        atomically(path, |tmp| {
            WriterOptions::new(tmp).reference_header(&header).write_nifti_with_type(&data, NiftiType::Uint16)
        })
    }
}

/// NIfTI's intent code for a vector per voxel.
pub const INTENT_VECTOR: i16 = 1007;

/// Writes a vector per voxel of `grid` (float32, dims `(nx, ny, nz, 1, 3)`, NIfTI's vector
/// intent), its components as given: the caller states their frame in `description`.
pub fn write_vectors(
    path: &Path,
    grid: &Grid,
    vectors: &[Vector3<f64>],
    convention: Convention,
    description: &str,
) -> Result<(), FileError> {
    if vectors.len() != grid.len() {
        return Err(error(path, format!("{} vectors for a {} voxel grid", vectors.len(), grid.len())));
    }
    let [nx, ny, nz] = grid.dims;
    let mut header = header_for(grid, convention, description);
    header.intent_code = INTENT_VECTOR;
    let data =
        ndarray::Array5::from_shape_fn((nx, ny, nz, 1, 3), |(i, j, k, _, c)| vectors[grid.index(i, j, k)][c] as f32);
    atomically(path, |tmp| WriterOptions::new(tmp).reference_header(&header).write_nifti(&data))
}

fn atomically(path: &Path, write: impl FnOnce(&Path) -> ::nifti::Result<()>) -> Result<(), FileError> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    if !name.ends_with(".nii") && !name.ends_with(".nii.gz") {
        return Err(error(path, "a NIfTI file's name must end in .nii or .nii.gz"));
    }
    write_atomically(path, |tmp| write(tmp).map_err(describe))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector4;

    fn oblique_grid() -> Grid {
        let r = Rotation3::from_euler_angles(0.3, -0.2, 0.7).into_inner();
        let mut affine = Matrix4::identity();
        affine
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(r * Matrix3::from_diagonal(&Vector3::new(0.5324, 0.5324, 4.0))));
        affine.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vector3::new(-110.5, 80.25, -33.0));
        Grid { dims: [7, 5, 3], affine }
    }

    fn sample(grid: &Grid) -> LabelMap {
        let mut m = LabelMap::new(grid.clone());
        for (n, l) in m.labels.iter_mut().enumerate() {
            *l = (n % 4) as u16;
        }
        m
    }

    #[test]
    fn label_maps_round_trip_with_their_world_coordinates() {
        let dir = std::env::temp_dir().join(format!("brachyfit-nifti-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (name, convention) in [("a.nii", Convention::Lps), ("b.nii.gz", Convention::Ras)] {
            let m = sample(&oblique_grid());
            let path = dir.join(name);
            write_labels(&path, &m, convention).unwrap();
            let back = read_labels(&path, convention).unwrap();
            assert_eq!(back.labels, m.labels);
            assert_eq!(back.grid.dims, m.grid.dims);
            // The header holds f32: world coordinates agree to its precision.
            let corner = Vector4::new(6.0, 4.0, 2.0, 1.0);
            let (a, b) = (m.grid.affine * corner, back.grid.affine * corner);
            assert!((a - b).norm() < 1e-4, "{a} vs {b}");
            // The same file read into the other convention differs by the LPS/RAS flip.
            let other = if convention == Convention::Lps { Convention::Ras } else { Convention::Lps };
            let flipped = read_labels(&path, other).unwrap();
            let c = flipped.grid.affine * corner;
            assert!((c.x + b.x).abs() < 1e-9 && (c.y + b.y).abs() < 1e-9 && c.z == b.z);
        }
        // No temporary file is left behind.
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 2, "{names:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_qform_matches_the_sform_it_was_written_with() {
        let g = oblique_grid();
        let mut h = header_for(&g, Convention::Ras, "");
        let s = header_affine(&h).unwrap();
        h.sform_code = 0;
        let q = header_affine(&h).unwrap();
        assert!((s - q).norm() < 1e-5, "{s} vs {q}");
        assert!((s - g.affine).norm() < 1e-4);
    }

    /// Files made by hand with nibabel 5 (`case/testdata`): an oblique qform with qfac -1 and
    /// no sform, and a sheared sform beside an identity qform it must override. The
    /// expected world coordinates and labels are what nibabel printed for them.
    #[test]
    fn world_coordinates_are_those_nibabel_gives() {
        let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata");
        let cases = [
            (
                "qform-only.nii",
                [
                    ([0.0, 0.0, 0.0], [-101.25, 33.5, -12.0], 0),
                    ([3.0, 2.0, 1.0], [-96.96390397082281, 32.861119928804634, -12.951871908207892], 3),
                    ([1.0, 2.0, 0.0], [-100.54723199492788, 33.71295998735309, -11.062975966792582], 4),
                ],
            ),
            (
                "sform-sheared.nii.gz",
                [
                    ([0.0, 0.0, 0.0], [-90.0, 120.0, -40.0], 0),
                    ([3.0, 2.0, 1.0], [-88.02499999850988, 119.05000001192093, -36.0], 3),
                    ([1.0, 2.0, 0.0], [-89.27499999850988, 118.75, -40.0], 4),
                ],
            ),
        ];
        for (name, voxels) in cases {
            let m = read_labels(&data.join(name), Convention::Ras).unwrap();
            assert_eq!(m.grid.dims, [4, 3, 2]);
            for (ijk, world, label) in voxels {
                let w = m.grid.world(Vector3::from(ijk));
                assert!((w - Vector3::from(world)).norm() < 1e-6, "{name} {ijk:?}: {w} vs {world:?}");
                let [i, j, k] = ijk.map(|c| c as usize);
                assert_eq!(m.labels[m.grid.index(i, j, k)], label);
            }
        }
    }

    #[test]
    fn bad_files_are_named_with_their_problem() {
        let dir = std::env::temp_dir().join(format!("brachyfit-nifti-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("labels.nii");
        write_labels(&path, &sample(&oblique_grid()), Convention::Ras).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let cut = dir.join("cut.nii");
        std::fs::write(&cut, &bytes[..bytes.len() - 10]).unwrap();
        let e = read_labels(&cut, Convention::Ras).unwrap_err().to_string();
        assert!(e.contains("cut.nii") && e.contains("truncated"), "{e}");
        std::fs::write(&cut, &bytes[..200]).unwrap();
        let e = read_labels(&cut, Convention::Ras).unwrap_err().to_string();
        assert!(e.contains("cut.nii") && e.contains("truncated"), "{e}");
        let e = read_labels(&dir.join("absent.nii.gz"), Convention::Ras).unwrap_err().to_string();
        assert!(e.contains("absent.nii.gz") && e.contains("no such file"), "{e}");
        // Header fields that the reader trusts: datatype (offset 70), bitpix (72), and
        // the spatial unit (xyzt_units, 123).
        let patched = |offset: usize, value: &[u8]| {
            let mut b = bytes.clone();
            b[offset..offset + value.len()].copy_from_slice(value);
            std::fs::write(&cut, b).unwrap();
            read_labels(&cut, Convention::Ras).unwrap_err().to_string()
        };
        for (offset, value, expect) in [
            (72, &0i16.to_le_bytes()[..], "bitpix is 0, but its datatype Uint8 has 8 bits"),
            (72, &4i16.to_le_bytes()[..], "bitpix is 4"),
            (70, &128i16.to_le_bytes()[..], "Rgb24 voxels, not labels"),
            (70, &3i16.to_le_bytes()[..], "header's datatype 3 is not a NIfTI-1 type"),
            (123, &[1u8][..], "in metres"),
            (123, &[3u8][..], "in micrometres"),
            // 2,048^3 voxels claimed by a file of a few kB: refused from the header alone.
            (42, &[0u8, 8, 0, 8, 0, 8][..], "[2048, 2048, 2048] voxels is too large"),
            // vox_offset (108): past any extensions a label map has, or with padding before
            // the voxels that the reader would take for labels.
            (108, &1e30f32.to_le_bytes()[..], "is not from 352 to 352 + 64 MiB of extensions"),
            (108, &300f32.to_le_bytes()[..], "vox_offset 300 is not from 352"),
            (108, &400f32.to_le_bytes()[..], "after 48 bytes of padding this reader cannot skip"),
            // A NaN scale (scl_slope, 112).
            (112, &f32::NAN.to_le_bytes()[..], "scaling (scl_slope NaN, scl_inter"),
            // A NaN origin (the sform's offsets, 280 + 12, 16 bytes apart).
            (
                292,
                &f32::NAN.to_le_bytes()[..],
                "(the voxel-to-world map, its origin too) holds a number that is not finite",
            ),
        ] {
            let e = patched(offset, value);
            assert!(e.contains("cut.nii") && e.contains(expect), "{expect}: {e}");
        }
        let e = write_labels(&dir.join("labels.png"), &sample(&oblique_grid()), Convention::Ras).unwrap_err();
        assert!(e.to_string().contains(".nii"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
