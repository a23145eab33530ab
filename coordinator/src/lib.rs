//! The brachyfit coordinator: the optimiser, the run store, the dispatcher that leases
//! tasks to workers, its gRPC service, and the commands built on them.

pub mod auth;
pub mod bench;
pub mod cases;
pub mod commit;
pub mod daemon;
pub mod dispatch;
pub mod identity;
pub mod optimizer;
pub mod quality;
pub mod report;
#[cfg(test)]
mod scratch;
pub mod service;
pub mod store;
