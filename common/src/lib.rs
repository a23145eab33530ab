//! What the coordinator and the workers must agree on, with no I/O and no async:
//! the parameter space an optimiser searches, the outcome an evaluation returns,
//! the Pareto order on outcomes, the study's placement parameters, the hypervolume indicator and the benchmark problems
//! whose true fronts are known, and the problem definitions workers fetch by digest.

pub mod benchmark;
pub mod hypervolume;
pub mod outcome;
pub mod pareto;
pub mod placement;
pub mod problem;
pub mod space;
