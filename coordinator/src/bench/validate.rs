//! `brachyfit bench validate`: the engine's validation problems as tables (the figures in the
//! README); the tests assert on the same functions at smaller sizes.

use brachyfit_fem::material::Formulation;
use brachyfit_fem::validation::{CANTILEVER_MESHES, Obstacle, SPHERE_MESHES, cantilever, pressed_block, thick_sphere};
use std::fmt::Write as _;

pub fn run() -> String {
    let mut out =
        String::from("Thick-walled sphere a = 10, b = 20 mm, internal pressure, corotational, quarter symmetry\n");
    out += "nu    element          nodes   tets   u(a) error  order  pressure error (volume prescribed)  seconds\n";
    for nu in [0.45, 0.3] {
        for f in [Formulation::Standard, Formulation::NodalPressure] {
            let mut last: Option<(f64, usize)> = None;
            for (c, l) in SPHERE_MESHES {
                let r = thick_sphere(c, l, nu, f);
                let order = last.map_or(String::from("    -"), |(e, n)| {
                    format!("{:>5.2}", (e.abs() / r.error.abs()).ln() / ((r.nodes as f64 / n as f64).ln() / 3.0))
                });
                let _ = writeln!(
                    out,
                    "{nu:<4}  {:<15}  {:>5}  {:>5}  {:>+10.2}%  {order}  {:>+33.2}%  {:>7.2}",
                    format!("{f:?}"),
                    r.nodes,
                    r.tets,
                    100.0 * r.error,
                    100.0 * r.pressure_error,
                    r.seconds
                );
                last = Some((r.error, r.nodes));
            }
        }
    }
    out += "\nCantilever 20 x 2 x 2 mm, nu = 0.45, tip deflection / Timoshenko\n";
    for f in [Formulation::Standard, Formulation::NodalPressure] {
        for c in CANTILEVER_MESHES {
            let r = cantilever(c, f);
            let _ = writeln!(
                out,
                "{:<15}  cells {:>2}x{}x{}  nodes {:>5}  ratio {:.4}",
                format!("{f:?}"),
                c[0],
                c[1],
                c[2],
                r.nodes,
                r.ratio
            );
        }
    }
    out += "\nBlock pressed by its load onto obstacles (contact distance 0.5 mm)\n";
    for o in [Obstacle::HalfSpace, Obstacle::TrianglePlane, Obstacle::Sphere, Obstacle::Block] {
        let r = pressed_block(o);
        let _ = writeln!(
            out,
            "{:<14} balance {:.1e}  lateral {:.2e}  crossings {}  min gap {:.3} mm  iterations {}",
            format!("{o:?}"),
            r.balance,
            r.lateral,
            r.crossings,
            r.min_gap,
            r.iterations
        );
    }
    out
}
