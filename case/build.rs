//! The evaluator's build digest (`brachyfit_case::EVALUATOR`): the sources of everything
//! between a parameter vector and its objectives.

include!("source_digest.rs");

fn main() {
    let digest = source_digest(&["common/src", "fem/src", "case/src"]);
    println!("cargo:rustc-env=BRACHYFIT_EVALUATOR_BUILD={digest}");
}
