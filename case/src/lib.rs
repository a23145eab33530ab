//! Patient cases: the label maps of a diagnostic and a planning scan, the applicator, the
//! transform between the scans; turned once into a simulation scene, and the metrics that
//! score a simulated placement against the planning contours.
//!
//! Knows images, grids and surfaces; uses the FEM engine's meshes; knows nothing of the
//! optimiser, gRPC or the database.

/// The evaluator's identity: the package version and the digest of the sources, lock file
/// and compiler it was built from (`build.rs`). Workers and coordinators of other builds may
/// round differently, so they do not work together.
pub const EVALUATOR: &str = concat!(env!("CARGO_PKG_VERSION"), "+", env!("BRACHYFIT_EVALUATOR_BUILD"));

pub mod anatomy;
pub mod applicator;
pub mod bundle;
pub mod decimate;
pub mod definition;
pub mod dice;
pub mod distance;
pub mod dvf;
pub mod evaluation;
pub mod file;
pub mod gmsh;
pub mod grid;
pub mod hollow;
pub mod insertion;
pub mod isosurface;
pub mod meshing;
pub mod nifti;
pub mod organs;
pub mod padding;
pub mod phantom;
pub mod prepare;
pub mod quality;
pub mod separate;
pub mod simulate;
pub mod surface;
pub mod surface_file;
pub mod transform;
pub mod voxelize;
pub mod vtu;

/// The build scripts' source digest, tested here since a build script has no tests.
#[cfg(test)]
#[allow(dead_code)]
mod source_digest {
    include!("../source_digest.rs");

    fn of(text: &str) -> u64 {
        file_digest(Path::new("x.rs"), text.as_bytes())
    }

    #[test]
    fn comments_and_layout_are_the_same_build_and_tokens_are_not() {
        let code = "/// Sums.\nfn f(a: f64, b: f64) -> f64 {\n    a + b * 0.5 // the half\n}\n";
        let same = [
            "//! A module.\n\n/// Sums,\n/// in order.\nfn f(a: f64, b: f64) -> f64 {\n    /* why */ a + b * 0.5\n}",
            "fn f(a:f64,b:f64)->f64{a+b*0.5}",
            "#[doc = \"Sums.\"]\nfn f(a: f64, b: f64) -> f64 { a + b * 0.5 }",
        ];
        for text in same {
            assert_eq!(of(code), of(text), "{text}");
        }
        let other = [
            "fn f(a: f64, b: f64) -> f64 { b * 0.5 + a }",
            "fn f(a: f64, b: f64) -> f64 { a + b * 0.50 }",
            "fn f(a: f64, b: f64) -> f64 { (a + b) * 0.5 }",
            "#[inline] fn f(a: f64, b: f64) -> f64 { a + b * 0.5 }",
            "fn f(a: f64, b: f64) -> f64 { a + b * 0.5 ; }",
        ];
        for text in other {
            assert_ne!(of(code), of(text), "{text}");
        }
        // Spacing tells a logical and from a bitwise and of a reference.
        assert_ne!(of("fn g(a: bool, b: bool) -> bool { a && b }"), of("fn g(a: bool, b: bool) -> bool { a & &b }"));
        // A string's contents are tokens, comment-like or not.
        assert_ne!(of(r#"const S: &str = "// a";"#), of(r#"const S: &str = "// b";"#));
        // Files that are not Rust count by their bytes.
        assert_ne!(file_digest(Path::new("Cargo.lock"), b"a\n"), file_digest(Path::new("Cargo.lock"), b"a \n"));
    }
}
