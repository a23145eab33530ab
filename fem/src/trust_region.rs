//! Steihaug-Toint truncated conjugate gradients: a step on an indefinite Hessian.
//!
//! Where organs slide over a curved obstacle or a thin wall is compressed, the exact Hessian
//! is indefinite and cannot be factored, and its PSD projection (each element and contact
//! pair clipped on its own) overstates the curvature along the slide (its elastic part 1.2-3
//! times, measured on the study-size scene):
//! Newton on the projection then crawls in steps of a tenth of a millimetre for hundreds of
//! iterations. This module minimises the exact quadratic model within a trust region,
//! preconditioned by the projection's factorisation. Where the two agree the first
//! iteration is the projected Newton step; where the exact curvature is smaller the
//! iterations lengthen the step; along negative curvature they go to the region's edge.
//! The region is measured in the preconditioner's norm `|s|_M = sqrt(s^T M s)`, so it
//! scales like the projected Newton step (Conn, Gould and Toint, *Trust-region methods*,
//! 2000, 7.5.1).

/// How the iterations ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Ending {
    /// The model's gradient fell below the tolerance inside the region.
    Converged,
    /// The step reached the region's edge.
    Boundary,
    /// Along a direction of non-positive curvature, to the region's edge.
    NegativeCurvature,
    /// Out of iterations.
    Limit,
}

#[derive(Clone, Debug)]
pub struct Step {
    pub step: Vec<f64>,
    /// The model's change `g^T s + s^T H s / 2` (negative).
    pub model: f64,
    /// `|s|_M`.
    pub length: f64,
    /// `|s_1|_M` of the first iterate along `-M^-1 g`: the preconditioned Newton step's length.
    pub newton_length: f64,
    pub iterations: usize,
    pub ending: Ending,
}

/// Minimises `g^T s + s^T H s / 2` over `|s|_M <= radius`, approximately: `hessian(p, out)`
/// sets `out = H p`; `precondition(r)` replaces `r` by `M^-1 r` for a positive definite `M`.
/// Stops once the model's gradient, in the `M^-1` norm, is below `tolerance` times its
/// value at `s = 0`.
pub fn steihaug(
    g: &[f64],
    hessian: &mut dyn FnMut(&[f64], &mut [f64]),
    precondition: &mut dyn FnMut(&mut [f64]),
    radius: f64,
    tolerance: f64,
    max_iterations: usize,
) -> Step {
    let n = g.len();
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let mut z = vec![0.0; n];
    let mut r = g.to_vec();
    let mut y = r.clone();
    precondition(&mut y);
    let mut p: Vec<f64> = y.iter().map(|v| -v).collect();
    let mut ry = dot(&r, &y);
    let first_ry = ry;
    // M-norm products maintained by recurrence: zMz = z^T M z, zMp = z^T M p, pMp = p^T M p.
    let (mut zmz, mut zmp, mut pmp) = (0.0, 0.0, ry);
    let mut model = 0.0;
    let mut hp = vec![0.0; n];
    let mut newton_length = f64::NAN;
    // The root `tau >= 0` of `|z + tau p|_M = radius`.
    let to_edge = |zmz: f64, zmp: f64, pmp: f64| {
        let disc = (zmp * zmp + pmp * (radius * radius - zmz)).max(0.0);
        (-zmp + disc.sqrt()) / pmp
    };
    let finish = |z: Vec<f64>, model: f64, zmz: f64, newton_length: f64, iterations, ending| Step {
        step: z,
        model,
        length: zmz.max(0.0).sqrt(),
        newton_length,
        iterations,
        ending,
    };
    if !(first_ry > 0.0) {
        return finish(z, 0.0, 0.0, 0.0, 0, Ending::Converged);
    }
    for iteration in 1..=max_iterations {
        hessian(&p, &mut hp);
        let kappa = dot(&p, &hp);
        let rp = dot(&r, &p);
        if !(kappa > 0.0) {
            let tau = to_edge(zmz, zmp, pmp);
            axpy(&mut z, tau, &p);
            model += tau * rp + 0.5 * tau * tau * kappa;
            let length = zmz + 2.0 * tau * zmp + tau * tau * pmp;
            if iteration == 1 {
                newton_length = pmp.sqrt();
            }
            return finish(z, model, length, newton_length, iteration, Ending::NegativeCurvature);
        }
        let alpha = ry / kappa;
        let next_zmz = zmz + 2.0 * alpha * zmp + alpha * alpha * pmp;
        if iteration == 1 {
            newton_length = next_zmz.sqrt();
        }
        if next_zmz >= radius * radius {
            let tau = to_edge(zmz, zmp, pmp);
            axpy(&mut z, tau, &p);
            model += tau * rp + 0.5 * tau * tau * kappa;
            return finish(z, model, radius * radius, newton_length, iteration, Ending::Boundary);
        }
        axpy(&mut z, alpha, &p);
        model -= 0.5 * alpha * ry;
        axpy(&mut r, alpha, &hp);
        y.copy_from_slice(&r);
        precondition(&mut y);
        let next_ry = dot(&r, &y);
        if !(next_ry > tolerance * tolerance * first_ry) {
            return finish(z, model, next_zmz, newton_length, iteration, Ending::Converged);
        }
        let beta = next_ry / ry;
        zmp = beta * (zmp + alpha * pmp);
        pmp = next_ry + beta * beta * pmp;
        zmz = next_zmz;
        ry = next_ry;
        for (pi, yi) in p.iter_mut().zip(&y) {
            *pi = -yi + beta * *pi;
        }
    }
    finish(z, model, zmz, newton_length, max_iterations, Ending::Limit)
}

fn axpy(y: &mut [f64], a: f64, x: &[f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// The next radius from how well the model predicted the energy's change over the step
/// taken (`ratio` = actual / predicted): half the step where it predicted badly (with a
/// quarter the 20 load directions of `bench sim` took 2,202 iterations in all, 1,884 with a
/// half and the ratio that `newton` computes without the pairs entering the band),
/// twice the radius where it predicted well and the step reached the edge, and the same
/// radius otherwise. A step cut short by collision detection or the line search but
/// predicted well says nothing against the model: bounding the radius by such steps (as
/// this did before) cost 12% more iterations over 8 load directions of `bench sim` (871
/// against 777, every direction more) and 28% more on the `patient1-utrecht` phantom at its
/// hidden parameters (249 against 194, the same end state to the last digit of Dice).
pub fn next_radius(radius: f64, taken: f64, ratio: f64) -> f64 {
    if !(ratio >= 0.25) {
        0.5 * taken.min(radius)
    } else if ratio > 0.75 && taken >= 0.99 * radius {
        2.0 * radius
    } else {
        radius
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    fn run(h: &DMatrix<f64>, m: &DMatrix<f64>, g: &DVector<f64>, radius: f64) -> Step {
        let mi = m.clone().try_inverse().unwrap();
        steihaug(
            g.as_slice(),
            &mut |p, out| out.copy_from_slice((h * DVector::from_column_slice(p)).as_slice()),
            &mut |r| {
                let v = &mi * DVector::from_column_slice(r);
                r.copy_from_slice(v.as_slice());
            },
            radius,
            1e-12,
            100,
        )
    }

    fn spd(n: usize, seed: u64) -> DMatrix<f64> {
        let mut s = seed;
        let a = DMatrix::from_fn(n, n, |_, _| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        });
        &a * a.transpose() + DMatrix::identity(n, n) * 0.1
    }

    fn m_norm(m: &DMatrix<f64>, s: &[f64]) -> f64 {
        let s = DVector::from_column_slice(s);
        (s.transpose() * m * &s)[0].sqrt()
    }

    #[test]
    fn with_the_hessian_as_preconditioner_the_first_iteration_is_newtons_step() {
        let h = spd(6, 1);
        let g = DVector::from_fn(6, |i, _| i as f64 - 2.5);
        let out = run(&h, &h, &g, 1e9);
        let newton = -h.clone().lu().solve(&g).unwrap();
        assert_eq!(out.iterations, 1);
        assert_eq!(out.ending, Ending::Converged);
        assert!((DVector::from_column_slice(&out.step) - &newton).norm() < 1e-10 * newton.norm());
        let model = g.dot(&newton) + 0.5 * (newton.transpose() * &h * &newton)[0];
        assert!((out.model - model).abs() < 1e-10 * model.abs());
    }

    #[test]
    fn a_positive_definite_model_is_minimised_with_any_preconditioner() {
        let (h, m) = (spd(8, 2), spd(8, 3));
        let g = DVector::from_fn(8, |i, _| (i as f64).sin());
        let out = run(&h, &m, &g, 1e9);
        let newton = -h.clone().lu().solve(&g).unwrap();
        assert_eq!(out.ending, Ending::Converged);
        assert!((DVector::from_column_slice(&out.step) - &newton).norm() < 1e-8 * newton.norm());
        assert!((out.length - m_norm(&m, &out.step)).abs() < 1e-8 * out.length);
    }

    #[test]
    fn a_step_that_would_leave_the_region_ends_on_its_edge_and_lowers_the_model() {
        let (h, m) = (spd(8, 4), spd(8, 5));
        let g = DVector::from_fn(8, |i, _| 1.0 + i as f64);
        let full = run(&h, &m, &g, 1e9);
        let out = run(&h, &m, &g, 0.3 * full.length);
        assert_eq!(out.ending, Ending::Boundary);
        assert!((m_norm(&m, &out.step) - 0.3 * full.length).abs() < 1e-9 * full.length);
        let s = DVector::from_column_slice(&out.step);
        let model = g.dot(&s) + 0.5 * (s.transpose() * &h * &s)[0];
        assert!((out.model - model).abs() < 1e-9 * model.abs());
        assert!(out.model < 0.0 && out.model > full.model);
    }

    #[test]
    fn negative_curvature_is_followed_to_the_edge() {
        // A saddle: the gradient points along the descending direction's axis too.
        let h = DMatrix::from_diagonal(&DVector::from_vec(vec![2.0, -1.0, 3.0]));
        let m = DMatrix::from_diagonal(&DVector::from_vec(vec![2.0, 1.0, 3.0]));
        let g = DVector::from_vec(vec![0.1, 1.0, 0.0]);
        let out = run(&h, &m, &g, 2.0);
        assert_eq!(out.ending, Ending::NegativeCurvature);
        assert!((m_norm(&m, &out.step) - 2.0).abs() < 1e-12);
        let s = DVector::from_column_slice(&out.step);
        let model = g.dot(&s) + 0.5 * (s.transpose() * &h * &s)[0];
        assert!((out.model - model).abs() < 1e-12 && model < -1.0);
    }

    #[test]
    fn the_radius_halves_after_a_bad_prediction_doubles_after_a_good_one_at_its_edge_and_else_stays() {
        assert_eq!(next_radius(4.0, 2.0, 0.1), 1.0);
        assert_eq!(next_radius(4.0, 2.0, f64::NAN), 1.0);
        assert_eq!(next_radius(4.0, 4.0, 0.9), 8.0);
        assert_eq!(next_radius(4.0, 2.0, 0.9), 4.0);
        assert_eq!(next_radius(4.0, 4.0, 0.5), 4.0);
    }
}
