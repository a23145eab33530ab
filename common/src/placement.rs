//! The study's ten simulation parameters of an applicator placement, named once: the
//! optimiser's box, the store's columns, the exports' headers and the plots' axes all read
//! this list, so a name, unit or bound cannot drift between them.
//!
//! Bounds are the study's. The two moduli span two and four decades, so they are searched
//! on a log scale; forces, diameters and the volume are linear.

use crate::space::{ParamSpace, Parameter};

/// The parameters in their order in a parameter vector.
pub const NAMES: [&str; 10] = [
    "force_x",
    "force_y",
    "force_z",
    "vagina_uterus_modulus",
    "padding_1",
    "padding_2",
    "padding_3",
    "padding_4",
    "bladder_modulus",
    "bladder_volume",
];

/// Where each quantity sits in a parameter vector.
pub const FORCE: [usize; 3] = [0, 1, 2];
pub const VAGINA_UTERUS_MODULUS: usize = 3;
pub const PADDING: [usize; 4] = [4, 5, 6, 7];
pub const BLADDER_MODULUS: usize = 8;
pub const BLADDER_VOLUME: usize = 9;

/// The objectives, in order, and what they are.
pub const OBJECTIVES: [&str; 2] = ["1 - Dice(vagina-uterus)", "1 - Dice(bladder)"];

/// The study's search box.
pub fn parameters() -> Vec<Parameter> {
    let force = |axis: &str| Parameter::linear(format!("force_{axis}"), "N", -1000.0, 1000.0);
    let padding = |k: usize| Parameter::linear(format!("padding_{k}"), "mm", 0.0, 40.0);
    vec![
        force("x"),
        force("y"),
        force("z"),
        Parameter::log("vagina_uterus_modulus", "N/mm^2", 0.001, 100.0),
        padding(1),
        padding(2),
        padding(3),
        padding(4),
        Parameter::log("bladder_modulus", "N/mm^2", 0.05, 11.5),
        Parameter::linear("bladder_volume", "cm^3", 0.0, 600.0),
    ]
}

pub fn space() -> ParamSpace {
    ParamSpace::new(parameters()).expect("the study's box is valid")
}

/// Human labels for plots and tables: `name (unit)`.
pub fn label(index: usize) -> String {
    let p = &parameters()[index];
    format!("{} ({})", p.name, p.unit)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_names_the_indices_and_the_box_agree() {
        let s = space();
        let names: Vec<&str> = s.params().iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, NAMES);
        for (i, unit) in
            [(FORCE[0], "N"), (VAGINA_UTERUS_MODULUS, "N/mm^2"), (PADDING[3], "mm"), (BLADDER_VOLUME, "cm^3")]
        {
            assert_eq!(s.params()[i].unit, unit);
        }
        assert_eq!(s.params()[BLADDER_MODULUS].name, "bladder_modulus");
        // The study's bounds, with both moduli on a log scale.
        let v = s.to_values(&[0.0; 10]);
        assert_eq!(v, vec![-1000.0, -1000.0, -1000.0, 0.001, 0.0, 0.0, 0.0, 0.0, 0.05, 0.0]);
        let v = s.to_values(&[1.0; 10]);
        assert_eq!(v, vec![1000.0, 1000.0, 1000.0, 100.0, 40.0, 40.0, 40.0, 40.0, 11.5, 600.0]);
        let mid = s.to_values(&[0.5; 10]);
        assert!((mid[VAGINA_UTERUS_MODULUS] - 0.316_227_766).abs() < 1e-8, "{}", mid[3]);
        assert_eq!(label(BLADDER_VOLUME), "bladder_volume (cm^3)");
    }
}
