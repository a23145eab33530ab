//! Benchmarks: commands that print measured figures (never timed tests).

pub mod accuracy;
pub mod coordinator;
pub mod dice;
pub mod mesh;
pub mod optimizer;
pub mod sim;
pub mod stability;
pub mod validate;
