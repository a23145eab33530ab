//! The optimiser's build digest (`OPTIMIZER`): the sources that decide which parameter
//! vectors a seeded run asks for, the optimiser and `common` (the parameter space, and the
//! ranking of each outcome against the start before the optimiser is told it).

include!("../case/source_digest.rs");

fn main() {
    let digest = source_digest(&["common/src", "coordinator/src/optimizer"]);
    println!("cargo:rustc-env=BRACHYFIT_OPTIMIZER_BUILD={digest}");
}
