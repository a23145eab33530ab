//! A brachyfit worker: stateless, it pulls tasks from a coordinator, evaluates them and
//! returns the objectives. Everything it needs comes from the coordinator.

pub mod evaluator;
pub mod external;
pub mod placement;
pub mod pull;
