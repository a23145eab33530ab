//! A problem definition: everything a stateless worker needs to evaluate a parameter
//! vector, identified by the SHA-256 digest of its canonical bytes. The coordinator stores
//! and serves definitions by digest; a worker verifies the digest of what it fetched and
//! only takes tasks of definitions it holds.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use thiserror::Error;

use crate::benchmark::{Benchmark, BenchmarkError, Kind};
use crate::space::{ParamSpace, Parameter};

/// The longest wall-clock limit an evaluation may be given: a week, more than any one
/// simulation is worth waiting for; far beyond it a deadline overflows the clock.
pub const MAX_TIMEOUT_SECONDS: f64 = 604_800.0;

/// The most objectives an external problem may have. Past a handful nearly every result is
/// non-dominated, and the optimiser's sizing and archive grow with the count; a definition
/// that asks for millions would take the coordinator's memory at submission.
pub const MAX_OBJECTIVES: usize = 16;

/// What is wrong with `seconds` as a wall-clock limit, if anything: it must be finite,
/// positive (or zero where `zero` allows it) and at most `MAX_TIMEOUT_SECONDS`.
pub fn limit_problem(seconds: f64, zero: bool) -> Option<String> {
    let least = if zero { "zero or more" } else { "positive" };
    let fits = seconds.is_finite() && (seconds > 0.0 || zero && seconds == 0.0) && seconds <= MAX_TIMEOUT_SECONDS;
    (!fits).then(|| format!("must be {least} and at most {MAX_TIMEOUT_SECONDS} (a week), got {seconds}"))
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum ProblemSpec {
    /// A benchmark problem with a known front.
    Benchmark { problem: Kind, dims: usize },
    /// A long-running child process speaking JSON lines (`docs/protocol.md`): any
    /// language, e.g. a script driving another simulator. The command must exist on every
    /// worker; it is part of the digest, so a changed command is another problem.
    External {
        command: Vec<String>,
        params: Vec<Parameter>,
        objectives: usize,
        /// Seconds one evaluation may take before the child is killed and restarted.
        timeout_seconds: f64,
        /// Seconds a freshly started child may take beyond `timeout_seconds` for its first
        /// answer, which includes its own start (an interpreter's imports, another
        /// simulator's licence check). Absent, `timeout_seconds` again: a restarted child
        /// then gets twice the limit once. Absent in definitions written before it existed,
        /// whose digests it keeps.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        startup_seconds: Option<f64>,
    },
    /// An applicator placement: the scene bundle with this digest (`docs/scene.md`),
    /// simulated under the study's ten parameters (`placement`) and scored by Dice.
    Placement {
        /// SHA-256 of the scene bundle's uncompressed JSON.
        scene: String,
        /// The case the scene was prepared from, for people reading the store.
        case: String,
        /// Newton iterations one evaluation may spend (the padding's sweep and the
        /// equilibrium together). A solve still short of equilibrium then counts as not
        /// converged, with its residual as the violation: a bound that falls at the same
        /// iteration on every machine, so that results stay bit-identical.
        iterations: usize,
        /// Seconds one evaluation may take on a worker: a safety net for a stalled machine.
        /// Where it stops depends on the machine, so a stop is not a result: the task is
        /// handed out again, and only its third stop is recorded, as a failure.
        timeout_seconds: f64,
        /// The start state's objectives (`1 - Dice` of each organ after the applicator's
        /// insertion, before any calibration), where the run asks for settings that fit
        /// both organs better than the start: a calibration that fits an organ worse than
        /// leaving the scene alone is no ground truth for it. A successful simulation that
        /// does not beat both is then infeasible by how far it falls short
        /// (`Outcome::improving_on`), so the front is of settings better on both organs.
        /// Absent (as in definitions written before it existed, whose digests it keeps),
        /// every successful simulation is feasible.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        improve_on: Option<Vec<f64>>,
    },
}

/// The default iteration bound of a placement's evaluation (the padding's sweep and the
/// equilibrium together). The solves that need more are the far-fetched settings of a run's
/// first generations, and they took most of its time. In the two runs kept at 600
/// (`docs/runs`), no setting on either front took more than 180 iterations; in `consistent`,
/// none of the 1,290 with Dice above 0.9 on both organs more than 200; in
/// `patient1-utrecht`, none of the 2,253 of its 3,000 that fitted both organs better than the
/// start more than 266. Cutting both at 300 instead of 600 would have spared about 40% of
/// their first two generations' time (an estimate from the stores: `docs/speed.md`, session
/// 29).
pub const PLACEMENT_ITERATIONS: usize = 300;
/// The default safety net: in the kept runs, on a 2-core machine shared with builds, 300
/// iterations took at most 230 s at the slowest rate any evaluation went.
pub const PLACEMENT_TIMEOUT_SECONDS: f64 = 600.0;

#[derive(Debug, Error)]
pub enum ProblemError {
    #[error("problem definition is not valid JSON of a known kind: {0}")]
    Parse(#[from] serde_json::Error),
    #[error(transparent)]
    Benchmark(#[from] BenchmarkError),
    #[error(transparent)]
    Space(#[from] crate::space::SpaceError),
    #[error("external problem: {0}")]
    External(String),
    #[error("placement problem: {0}")]
    Placement(String),
    #[error("problem definition has digest {actual}, expected {expected}")]
    DigestMismatch { expected: String, actual: String },
}

impl ProblemSpec {
    /// Parses and validates a definition.
    pub fn from_json(bytes: &[u8]) -> Result<Self, ProblemError> {
        let spec: ProblemSpec = serde_json::from_slice(bytes)?;
        spec.space()?;
        Ok(spec)
    }

    /// The bytes the digest is taken over: compact JSON with fields in declaration order.
    pub fn canonical_bytes(&self) -> Vec<u8> {
        serde_json::to_vec(self).expect("a problem definition always serialises")
    }

    pub fn digest(&self) -> String {
        digest_of(&self.canonical_bytes())
    }

    pub fn space(&self) -> Result<ParamSpace, ProblemError> {
        match self {
            ProblemSpec::Benchmark { problem, dims } => Ok(Benchmark::new(*problem, *dims)?.space()),
            ProblemSpec::External { command, params, objectives, timeout_seconds, startup_seconds } => {
                if command.is_empty() || command[0].is_empty() {
                    return Err(ProblemError::External("`command` must name a program".into()));
                }
                if !(2..=MAX_OBJECTIVES).contains(objectives) {
                    return Err(ProblemError::External(format!(
                        "needs from 2 to {MAX_OBJECTIVES} objectives, got {objectives}"
                    )));
                }
                if let Some(e) = limit_problem(*timeout_seconds, false) {
                    return Err(ProblemError::External(format!("`timeout_seconds` {e}")));
                }
                if let Some(e) = startup_seconds.and_then(|s| limit_problem(s, true)) {
                    return Err(ProblemError::External(format!("`startup_seconds` {e}")));
                }
                Ok(ParamSpace::new(params.clone())?)
            }
            ProblemSpec::Placement { scene, iterations, timeout_seconds, improve_on, .. } => {
                if !is_digest(scene) {
                    return Err(ProblemError::Placement(format!(
                        "`scene` must be a scene bundle's SHA-256 digest (64 hexadecimal digits), got {scene:?}"
                    )));
                }
                if *iterations == 0 {
                    return Err(ProblemError::Placement("`iterations` must be at least 1".into()));
                }
                if let Some(e) = limit_problem(*timeout_seconds, false) {
                    return Err(ProblemError::Placement(format!("`timeout_seconds` {e}")));
                }
                if let Some(start) = improve_on {
                    let m = crate::placement::OBJECTIVES.len();
                    if start.len() != m || !start.iter().all(|f| (0.0..=1.0).contains(f)) {
                        return Err(ProblemError::Placement(format!(
                            "`improve_on` must be the start's {m} objectives (1 - Dice, each in [0, 1]), got {start:?}"
                        )));
                    }
                }
                Ok(crate::placement::space())
            }
        }
    }

    /// The scene bundle a problem needs besides its definition.
    pub fn scene(&self) -> Option<&str> {
        match self {
            ProblemSpec::Placement { scene, .. } => Some(scene),
            _ => None,
        }
    }

    /// The objectives a result must beat to be feasible, where the problem asks for that.
    pub fn improve_on(&self) -> Option<&[f64]> {
        match self {
            ProblemSpec::Placement { improve_on, .. } => improve_on.as_deref(),
            _ => None,
        }
    }

    pub fn objectives(&self) -> usize {
        match self {
            ProblemSpec::Benchmark { .. } => 2,
            ProblemSpec::External { objectives, .. } => *objectives,
            ProblemSpec::Placement { .. } => crate::placement::OBJECTIVES.len(),
        }
    }

    /// Parses bytes fetched for `expected`, refusing them unless their digest matches.
    pub fn verified(bytes: &[u8], expected: &str) -> Result<Self, ProblemError> {
        let actual = digest_of(bytes);
        if actual != expected {
            return Err(ProblemError::DigestMismatch { expected: expected.into(), actual });
        }
        Self::from_json(bytes)
    }
}

pub fn digest_of(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Whether `s` has the form of a SHA-256 digest as written here (lowercase hexadecimal):
/// digests become file names, so nothing else may pass.
pub fn is_digest(s: &str) -> bool {
    s.len() == 64 && s.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digest_is_stable_and_verified() {
        let spec = ProblemSpec::Benchmark { problem: Kind::Zdt1, dims: 10 };
        let bytes = spec.canonical_bytes();
        assert_eq!(std::str::from_utf8(&bytes).unwrap(), r#"{"kind":"benchmark","problem":"zdt1","dims":10}"#);
        let d = spec.digest();
        assert_eq!(d.len(), 64);
        assert_eq!(ProblemSpec::verified(&bytes, &d).unwrap(), spec);
        let other = ProblemSpec::Benchmark { problem: Kind::Zdt1, dims: 11 };
        assert!(matches!(
            ProblemSpec::verified(&other.canonical_bytes(), &d),
            Err(ProblemError::DigestMismatch { .. })
        ));
    }

    #[test]
    fn bad_definitions_are_refused() {
        assert!(ProblemSpec::from_json(b"{\"kind\":\"benchmark\",\"problem\":\"zdt1\"}").is_err());
        assert!(ProblemSpec::from_json(b"{\"kind\":\"benchmark\",\"problem\":\"zdt1\",\"dims\":1}").is_err());
        assert!(ProblemSpec::from_json(b"{\"kind\":\"fem\"}").is_err());
        let external = |command: &str, objectives: usize, timeout: f64| {
            format!(
                r#"{{"kind":"external","command":[{command}],"params":[{{"name":"a","unit":"","lower":0.0,"upper":1.0,"scale":"linear"}}],"objectives":{objectives},"timeout_seconds":{timeout}}}"#
            )
        };
        assert!(ProblemSpec::from_json(external(r#""sim""#, 2, 10.0).as_bytes()).is_ok());
        let with_startup = |startup: &str| {
            let mut spec = external(r#""sim""#, 2, 10.0);
            spec.pop();
            format!(r#"{spec},"startup_seconds":{startup}}}"#)
        };
        let canonical = |text: String| {
            String::from_utf8(ProblemSpec::from_json(text.as_bytes()).unwrap().canonical_bytes()).unwrap()
        };
        assert!(canonical(with_startup("30.0")).ends_with(r#","startup_seconds":30.0}"#), "kept where given");
        assert!(!canonical(external(r#""sim""#, 2, 10.0)).contains("startup"), "absent where not, as before");
        for bad in [
            external("", 2, 10.0),
            external(r#""sim""#, 1, 10.0),
            external(r#""sim""#, MAX_OBJECTIVES + 1, 10.0),
            external(r#""sim""#, 1_000_000_000, 10.0),
            external(r#""sim""#, 2, 0.0),
            external(r#""sim""#, 2, 1e19),
            with_startup("-1.0"),
            with_startup("1e20"),
        ] {
            let e = ProblemSpec::from_json(bad.as_bytes()).unwrap_err();
            assert!(e.to_string().starts_with("external problem: "), "{bad}: {e}");
        }
    }

    #[test]
    fn a_placement_names_its_scene_by_digest_and_searches_the_studys_box() {
        let placement = |scene: &str, iterations: usize, timeout: f64| {
            format!(
                r#"{{"kind":"placement","scene":"{scene}","case":"p1","iterations":{iterations},"timeout_seconds":{timeout}}}"#
            )
        };
        let d = "ab".repeat(32);
        let spec = ProblemSpec::from_json(placement(&d, 600, 60.0).as_bytes()).unwrap();
        assert_eq!(spec.scene(), Some(d.as_str()));
        assert_eq!(spec.objectives(), 2);
        assert_eq!(spec.space().unwrap().dims(), 10);
        // The definition's bytes are canonical: it parses back to the same digest.
        assert_eq!(ProblemSpec::from_json(&spec.canonical_bytes()).unwrap().digest(), spec.digest());
        for bad in [
            placement("../etc/passwd", 600, 60.0),
            placement(&"AB".repeat(32), 600, 60.0),
            placement(&d, 0, 60.0),
            placement(&d, 600, -1.0),
            placement(&d, 600, 1e20),
            placement(&d, 600, 60.0).replace('}', r#","improve_on":[0.3]}"#),
            placement(&d, 600, 60.0).replace('}', r#","improve_on":[0.3,1.5]}"#),
        ] {
            let e = ProblemSpec::from_json(bad.as_bytes()).unwrap_err();
            assert!(e.to_string().starts_with("placement problem: `"), "{e}");
        }
    }

    /// A definition without `improve_on` keeps its bytes, so the digest of every run stored
    /// before the field existed (the kept runs in `docs/runs/`) still names it; with it, it
    /// is another problem.
    #[test]
    fn improve_on_is_optional_and_keeps_older_digests() {
        let old = r#"{"kind":"placement","scene":"5749aa5d0000000000000000000000000000000000000000000000000000cafe","case":"consistent","iterations":600,"timeout_seconds":600.0}"#;
        let spec = ProblemSpec::from_json(old.as_bytes()).unwrap();
        assert_eq!(spec.canonical_bytes(), old.as_bytes());
        assert_eq!(spec.improve_on(), None);
        let new = old.replace('}', r#","improve_on":[0.2473,0.0769]}"#);
        let spec = ProblemSpec::from_json(new.as_bytes()).unwrap();
        assert_eq!(spec.canonical_bytes(), new.as_bytes());
        assert_eq!(spec.improve_on(), Some(&[0.2473, 0.0769][..]));
    }
}
