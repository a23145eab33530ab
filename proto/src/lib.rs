//! The wire contract between the coordinator and its workers and operators, generated from
//! `brachyfit/v1/brachyfit.proto`, and how a client reaches a coordinator (`endpoint`).

pub mod endpoint;

pub mod v1 {
    tonic::include_proto!("brachyfit.v1");
}

/// Bumped on any incompatible change of the contract; a worker of another version is
/// refused at registration. 2: a wall-clock stop is reported as such (`timed_out`), and
/// handed out again rather than told to the optimiser.
pub const PROTOCOL_VERSION: u32 = 2;
