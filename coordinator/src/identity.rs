//! What decides a run's bits besides its seed: the evaluator's build, the optimiser's build
//! and the machine's arithmetic. A run records it when it is created; a resume by another
//! build is refused (it would not give the bits of an uninterrupted run), and so is a
//! worker whose evaluator or arithmetic differs from this coordinator's, which is the
//! reference because the report re-simulates solutions here.

use std::sync::OnceLock;

use brachyfit_case::EVALUATOR;
use brachyfit_fem::arithmetic;

/// The optimiser's identity: the package version and the digest of the sources, lock file
/// and compiler it was built from (`build.rs`).
pub const OPTIMIZER: &str = concat!(env!("CARGO_PKG_VERSION"), "+", env!("BRACHYFIT_OPTIMIZER_BUILD"));

/// The identity a run records: one line naming the three parts, compared whole.
pub fn this_build() -> &'static str {
    static BUILD: OnceLock<String> = OnceLock::new();
    BUILD
        .get_or_init(|| format!("evaluator {EVALUATOR} optimizer {OPTIMIZER} arithmetic {}", arithmetic::fingerprint()))
}

/// How a recorded identity differs from this build's, part by part: "its optimizer is A,
/// this build's B" (the whole line where it does not parse as one).
pub fn difference(recorded: &str) -> String {
    let parts = |line: &str| -> Option<Vec<(String, String)>> {
        let words: Vec<&str> = line.split(' ').collect();
        words.len().is_multiple_of(2).then(|| words.chunks(2).map(|p| (p[0].to_string(), p[1].to_string())).collect())
    };
    let this = this_build();
    match (parts(recorded), parts(this)) {
        (Some(theirs), Some(ours)) if theirs.iter().map(|p| &p.0).eq(ours.iter().map(|p| &p.0)) => theirs
            .iter()
            .zip(&ours)
            .filter(|(a, b)| a.1 != b.1)
            .map(|(a, b)| format!("its {} is {}, this build's {}", a.0, a.1, b.1))
            .collect::<Vec<_>>()
            .join("; "),
        _ => format!("it is \"{recorded}\", this build \"{this}\""),
    }
}

/// `brachyfit --version`: the package version, then the identity's parts, one a line.
pub fn long_version() -> &'static str {
    static TEXT: OnceLock<String> = OnceLock::new();
    TEXT.get_or_init(|| {
        format!(
            "{}\nevaluator {EVALUATOR}\noptimizer {OPTIMIZER}\narithmetic {}",
            env!("CARGO_PKG_VERSION"),
            arithmetic::fingerprint()
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_difference_names_the_parts_that_differ() {
        let this = this_build();
        assert_eq!(difference(this), "");
        let other = this.replacen("optimizer ", "optimizer x", 1);
        let optimizer = this.split(' ').nth(3).unwrap();
        assert_eq!(difference(&other), format!("its optimizer is x{optimizer}, this build's {optimizer}"));
        assert_eq!(difference("0.1.0"), format!("it is \"0.1.0\", this build \"{this}\""));
    }
}
