//! brachyfit's soft-tissue finite-element engine.
//!
//! Knows meshes, materials, contact and solvers; knows nothing of gRPC, databases or the
//! optimiser. One energy (elastic + loads + contact barrier + lumen volume + inertia) is
//! shared by the quasi-static, implicit and explicit solvers.

pub mod contact;
pub mod distance;
pub mod dynamics;
pub mod elastic;
pub mod generate;
pub mod isotropic;
pub mod material;
pub mod mesh;
pub mod newton;
pub mod scene;
pub mod sparse;
pub mod statics;
pub mod status;
pub mod sweep;
pub mod system;
pub mod trust_region;
pub mod validation;

/// Threads for the sparse factorisation; 1 (the default) keeps results bit-identical across
/// machines. faer's setting is process-wide, so every solver entry point calls this.
pub fn set_threads(threads: usize) {
    faer::set_global_parallelism(if threads <= 1 { faer::Par::Seq } else { faer::Par::rayon(threads) });
}
