//! brachyfit's soft-tissue finite-element engine.
//!
//! Knows meshes, materials, contact and solvers; knows nothing of gRPC, databases or the
//! optimiser. One energy (elastic + loads + contact barrier + lumen volume + inertia) is
//! shared by the quasi-static, implicit and explicit solvers.

pub mod arithmetic;
pub mod contact;
pub mod distance;
pub mod dynamics;
pub mod elastic;
pub mod generate;
pub mod isotropic;
pub mod material;
pub mod mesh;
pub mod newton;
pub mod parallel;
pub mod scene;
pub mod sparse;
pub mod statics;
pub mod status;
pub mod sweep;
pub mod system;
pub mod trust_region;
pub mod validation;

/// Threads for the per-element terms (`parallel`); the results are the same bit for bit on
/// any number. The setting is process-wide, so every solver entry point calls this.
pub fn set_threads(threads: usize) {
    faer::set_global_parallelism(faer::Par::Seq);
    parallel::set_threads(threads);
}
