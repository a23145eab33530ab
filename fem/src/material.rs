//! Constitutive models: a shape-changing (deviatoric) energy per element and a volumetric
//! energy `U(J) = kappa/2 (J - 1)^2` that the element formulation places per element or per node.
//!
//! Both models split the same way so that the locking-free nodal-pressure element applies to
//! either, and both linearise to isotropic linear elasticity with the body's `E` and `nu`:
//! - corotational: `mu |S - I|^2 - mu/3 tr(S - I)^2` (the study's model; `F = R S`);
//! - stable Neo-Hookean (Smith et al. 2018): `mu/2 (I_C - 3) - mu (J - 1) + mu/6 (J - 1)^2`,
//!   which stays smooth and invertible at the large stretch of a filled bladder.

use crate::isotropic::{SigmaDerivatives, Svd3, cofactor, polar_rotation};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Model {
    Corotational,
    NeoHookean,
}

/// Where the volumetric energy is integrated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Formulation {
    /// One volume ratio per tetrahedron: plain P1, which locks as `nu` approaches 1/2.
    Standard,
    /// The volume ratio averaged at the nodes (Bonet and Burton 1998): locking-free for linear
    /// tetrahedra at soft tissue's Poisson ratio. The default.
    NodalPressure,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Material {
    pub model: Model,
    /// N/mm^2.
    pub youngs_modulus: f64,
    pub poisson_ratio: f64,
    /// tonne/mm^3; soft tissue is about 1e-9.
    pub density: f64,
    /// A volume ratio below which each tetrahedron meets an energy barrier that is infinite
    /// at zero volume, so that no accepted state inverts an element (IPC's barrier, applied
    /// to `J`); 0, the default, for none. Neither material model resists inversion by
    /// itself; the applicator's insertion, which drags slivers of a 1 mm wall through
    /// large rotations, needs this.
    #[serde(default)]
    pub inversion_barrier: f64,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MaterialError {
    #[error("Young's modulus must be positive and finite, got {0}")]
    Youngs(f64),
    #[error("Poisson's ratio must lie in [0, 0.5), got {0}")]
    Poisson(f64),
    #[error("density must be positive and finite, got {0}")]
    Density(f64),
    #[error("the inversion barrier's volume ratio must lie in [0, 1), got {0}")]
    Barrier(f64),
}

impl Material {
    pub fn new(model: Model, youngs_modulus: f64, poisson_ratio: f64) -> Material {
        Material { model, youngs_modulus, poisson_ratio, density: 1e-9, inversion_barrier: 0.0 }
    }

    pub fn validate(&self) -> Result<(), MaterialError> {
        if !(self.youngs_modulus.is_finite() && self.youngs_modulus > 0.0) {
            return Err(MaterialError::Youngs(self.youngs_modulus));
        }
        if !(0.0..0.5).contains(&self.poisson_ratio) {
            return Err(MaterialError::Poisson(self.poisson_ratio));
        }
        if !(self.density.is_finite() && self.density > 0.0) {
            return Err(MaterialError::Density(self.density));
        }
        if !(0.0..1.0).contains(&self.inversion_barrier) {
            return Err(MaterialError::Barrier(self.inversion_barrier));
        }
        Ok(())
    }

    /// Shear modulus.
    pub fn mu(&self) -> f64 {
        self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))
    }

    /// Bulk modulus `lambda + 2 mu / 3`.
    pub fn kappa(&self) -> f64 {
        self.youngs_modulus / (3.0 * (1.0 - 2.0 * self.poisson_ratio))
    }

    /// Dilatational wave speed `sqrt((lambda + 2 mu) / rho)`, which bounds an explicit step.
    pub fn dilatational_wave_speed(&self) -> f64 {
        (self.kappa() + 4.0 / 3.0 * self.mu()).sqrt() / self.density.sqrt()
    }

    /// The deviatoric energy density at signed singular values `s`.
    pub fn deviatoric(&self, s: &Vector3<f64>) -> SigmaDerivatives {
        let mu = self.mu();
        match self.model {
            Model::Corotational => {
                let t = s.sum() - 3.0;
                let d = s - Vector3::repeat(1.0);
                let gradient = 2.0 * mu * d - Vector3::repeat(2.0 * mu / 3.0 * t);
                let mut twist = Vector3::zeros();
                for k in 0..3 {
                    let (i, j) = ((k + 1) % 3, (k + 2) % 3);
                    let sum = s[i] + s[j];
                    // Beyond a fold (sigma_i + sigma_j <= 0) the twist mode has no minimum;
                    // a large negative value is clamped to zero by the projection.
                    twist[k] = if sum > 1e-12 { (gradient[i] + gradient[j]) / sum } else { -1e30 };
                }
                SigmaDerivatives {
                    psi: mu * d.norm_squared() - mu / 3.0 * t * t,
                    gradient,
                    hessian: Matrix3::from_diagonal_element(2.0 * mu) - Matrix3::repeat(2.0 * mu / 3.0),
                    flip: Vector3::repeat(2.0 * mu),
                    twist,
                }
            }
            Model::NeoHookean => {
                let volume = SigmaDerivatives::volume(s);
                let j = volume.psi;
                let c = -mu + mu / 3.0 * (j - 1.0);
                let prod = volume.gradient;
                SigmaDerivatives {
                    psi: mu / 2.0 * (s.norm_squared() - 3.0) - mu * (j - 1.0) + mu / 6.0 * (j - 1.0).powi(2),
                    gradient: mu * s + c * prod,
                    hessian: Matrix3::from_diagonal_element(mu)
                        + mu / 3.0 * prod * prod.transpose()
                        + c * volume.hessian,
                    flip: Vector3::repeat(mu) + c * volume.flip,
                    twist: Vector3::repeat(mu) + c * volume.twist,
                }
            }
        }
    }

    /// The deviatoric energy density and its first Piola-Kirchhoff stress, from `F` itself.
    ///
    /// The stress must be exact to rounding, since the residual is made of it: through an
    /// SVD, `U diag(dpsi/dsigma) V^T` loses digits when singular values nearly coincide (near
    /// rest), which stalled Newton at a relative residual of 1e-3 on the thick sphere. The SVD
    /// remains the way to the Hessian, where such errors only slow convergence.
    /// `svd` is `F`'s when the caller has it; it is only needed for an inverted element.
    pub fn deviatoric_stress(&self, f: &Matrix3<f64>, svd: Option<&Svd3>) -> (f64, Matrix3<f64>) {
        let mu = self.mu();
        match self.model {
            Model::Corotational => {
                // An inverted element has no polar rotation; the SVD's rotation-variant one
                // (a reflected smallest singular value) continues the energy through inversion.
                let r = polar_rotation(f).unwrap_or_else(|| {
                    let svd = svd.copied().unwrap_or_else(|| Svd3::new(f));
                    svd.u * svd.v.transpose()
                });
                let t = (r.transpose() * f).trace() - 3.0;
                let d = f - r;
                (mu * d.norm_squared() - mu / 3.0 * t * t, 2.0 * mu * d - (2.0 * mu / 3.0 * t) * r)
            }
            Model::NeoHookean => {
                let j = f.determinant();
                let c = -mu + mu / 3.0 * (j - 1.0);
                let psi = mu / 2.0 * (f.norm_squared() - 3.0) - mu * (j - 1.0) + mu / 6.0 * (j - 1.0).powi(2);
                (psi, mu * f + c * cofactor(f))
            }
        }
    }

    /// `B(J)`, `B'(J)` and `B''(J)` of the inversion barrier's energy density: `kappa`
    /// times `-(J - J0)^2 ln(J / J0)` below `J0`, twice continuously differentiable there,
    /// infinite at and below zero volume.
    pub fn barrier(&self, j: f64) -> (f64, f64, f64) {
        let j0 = self.inversion_barrier;
        if !(j < j0) {
            return (0.0, 0.0, 0.0);
        }
        if !(j > 0.0) {
            return (f64::INFINITY, 0.0, 0.0);
        }
        let (kappa, d, l) = (self.kappa(), j - j0, (j / j0).ln());
        (-kappa * d * d * l, -kappa * (2.0 * d * l + d * d / j), -kappa * (2.0 * l + 4.0 * d / j - d * d / (j * j)))
    }

    /// `U(J)`, `U'(J)` and `U''(J)` of the volumetric energy density.
    pub fn volumetric(&self, j: f64) -> (f64, f64, f64) {
        let kappa = self.kappa();
        (0.5 * kappa * (j - 1.0).powi(2), kappa * (j - 1.0), kappa)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn energy(m: &Material, f: &Matrix3<f64>) -> f64 {
        let svd = Svd3::new(f);
        let direct = m.deviatoric_stress(f, Some(&svd)).0;
        assert!((direct - m.deviatoric(&svd.sigma).psi).abs() < 1e-12 * (1.0 + direct.abs()));
        direct + m.volumetric(f.determinant()).0
    }

    fn stress(m: &Material, f: &Matrix3<f64>) -> Matrix3<f64> {
        let svd = Svd3::new(f);
        let (_, du, _) = m.volumetric(f.determinant());
        let mut d = m.deviatoric(&svd.sigma);
        d.add_scaled(du, &SigmaDerivatives::volume(&svd.sigma));
        let through_sigma = svd.compose(&d.gradient);
        let direct = m.deviatoric_stress(f, Some(&svd)).1 + du * cofactor(f);
        assert!((through_sigma - direct).norm() < 1e-10 * (1.0 + direct.norm()));
        direct
    }

    #[test]
    fn both_models_linearise_to_lame() {
        for model in [Model::Corotational, Model::NeoHookean] {
            let m = Material::new(model, 3.0, 0.45);
            let lambda = m.youngs_modulus * m.poisson_ratio / ((1.0 + m.poisson_ratio) * (1.0 - 2.0 * m.poisson_ratio));
            let eps = Matrix3::new(1.0, 0.3, -0.2, 0.3, -0.5, 0.1, -0.2, 0.1, 0.7) * 1e-7;
            let p = stress(&m, &(Matrix3::identity() + eps));
            let linear = 2.0 * m.mu() * eps + lambda * eps.trace() * Matrix3::identity();
            assert!((p - linear).norm() < 1e-6 * linear.norm(), "{model:?}");
        }
    }

    #[test]
    fn stress_is_the_derivative_of_energy_and_hessian_of_stress() {
        let f = Matrix3::new(1.3, 0.2, -0.1, 0.05, 0.8, 0.3, -0.2, 0.1, 1.1);
        for model in [Model::Corotational, Model::NeoHookean] {
            let m = Material::new(model, 2.0, 0.4);
            let p = stress(&m, &f);
            let svd = Svd3::new(&f);
            let (_, du, ddu) = m.volumetric(f.determinant());
            let mut d = m.deviatoric(&svd.sigma);
            let vol = SigmaDerivatives::volume(&svd.sigma);
            d.add_scaled(du, &vol);
            let mut h = d.hessian_f(&svd, false);
            let cof = svd.compose(&vol.gradient);
            let cof = crate::isotropic::Vector9::from_column_slice(cof.as_slice());
            h += ddu * cof * cof.transpose();
            let e = 1e-6;
            for k in 0..9 {
                let mut fp = f;
                fp.as_mut_slice()[k] += e;
                let mut fm = f;
                fm.as_mut_slice()[k] -= e;
                let dp = (energy(&m, &fp) - energy(&m, &fm)) / (2.0 * e);
                assert!((dp - p.as_slice()[k]).abs() < 1e-6, "{model:?} dpsi/dF {k}");
                let col = (stress(&m, &fp) - stress(&m, &fm)) / (2.0 * e);
                for r in 0..9 {
                    assert!((col.as_slice()[r] - h[(r, k)]).abs() < 1e-5, "{model:?} hessian {r},{k}");
                }
            }
        }
    }

    #[test]
    fn rotations_cost_nothing() {
        let r = nalgebra::Rotation3::from_euler_angles(0.7, -1.1, 2.3).into_inner();
        for model in [Model::Corotational, Model::NeoHookean] {
            let m = Material::new(model, 5.0, 0.45);
            assert!(energy(&m, &r).abs() < 1e-12);
            assert!(stress(&m, &r).norm() < 1e-12);
        }
    }

    #[test]
    fn bad_parameters_are_named() {
        let mut m = Material::new(Model::NeoHookean, -1.0, 0.3);
        assert_eq!(m.validate(), Err(MaterialError::Youngs(-1.0)));
        m.youngs_modulus = 1.0;
        m.poisson_ratio = 0.5;
        assert!(m.validate().unwrap_err().to_string().contains("Poisson"));
    }
}
