//! brachyfit's soft-tissue finite-element engine.
//!
//! Knows meshes, materials, contact and solvers; knows nothing of gRPC, databases or the
//! optimiser. One energy (elastic + loads + contact barrier + lumen volume + inertia) is
//! shared by the quasi-static, implicit and explicit solvers.

pub mod contact;
pub mod distance;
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
pub mod system;
pub mod validation;
