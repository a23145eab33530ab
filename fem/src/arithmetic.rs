//! Which CPUs round alike: the condition for a run's bits to be the same on every worker.
//!
//! faer chooses its dense kernels when it runs, from the CPU it finds: AVX-512, AVX2 with
//! fused multiply-add, or plain SSE2. The first two round alike, since each entry of a
//! product accumulates the same fused multiply-adds in the same order and only the number of
//! entries a kernel computes at once differs; without FMA every product is rounded before
//! its sum. Measured (session 35, `brachyfit simulate` of `patient2-venezia` under
//! `qemu-x86_64 -cpu MODEL` against this project's AVX-512 machine): a Haswell model (AVX2,
//! FMA) gave the same bits after 60 Newton iterations, a Nehalem model (SSE4.2, no FMA)
//! other bits after 10. glibc does the same: it loads FMA variants of its maths functions
//! where the CPU has FMA, and under the Nehalem model 7 of the 10 functions the probe below
//! calls (`ln`, `exp`, `powf`, `sin`, `cos`, `acos`, `atan2`) gave other bits on its 4,096
//! inputs (session 36). A worker that rounds differently would mix its bits into a run and
//! break resumption, so an evaluation refuses such a CPU instead.
//!
//! The check knows only what was measured. The `fingerprint` is what the coordinator
//! compares instead: the bits of the solver's own factorisation of a fixed system and of the
//! C library's mathematical functions that the energy and the parameter scales call, worked
//! out on the machine at hand. A worker whose fingerprint differs from the coordinator's
//! (another architecture, another libm, a CPU class not measured here) is refused when it
//! registers, before it can mix other bits into a run. Measured (session 36): one
//! fingerprint on this machine, under QEMU's Haswell, Skylake-Client and EPYC models and
//! under Debian's glibc 2.36, 2.41 and 2.43; another under the Nehalem model, which the
//! factorisation alone and the functions alone each tell apart.

use std::sync::{Arc, OnceLock};

use nalgebra::Matrix3;

use crate::elastic::HessianSink;
use crate::sparse::{Dofs, Factorizer, Matrix, Pattern};

#[derive(Debug, thiserror::Error)]
#[error(
    "this CPU lacks {0}: the solver's kernels would round differently from those of CPUs \
     that have it (AVX2 and FMA: Intel from Haswell, 2013, AMD from Excavator, 2015), and an \
     evaluation must give the same bits on every worker"
)]
pub struct UnsupportedCpu(&'static str);

/// Whether this CPU runs the kernels that round as every supported worker's do.
pub fn check() -> Result<(), UnsupportedCpu> {
    #[cfg(target_arch = "x86_64")]
    {
        let avx2 = std::arch::is_x86_feature_detected!("avx2");
        let fma = std::arch::is_x86_feature_detected!("fma");
        match (avx2, fma) {
            (true, true) => {}
            (false, false) => return Err(UnsupportedCpu("AVX2 and FMA")),
            (false, true) => return Err(UnsupportedCpu("AVX2")),
            (true, false) => return Err(UnsupportedCpu("FMA")),
        }
    }
    Ok(())
}

/// Sixteen hex digits that differ between two machines that would round an evaluation
/// differently, as far as a probe of a few milliseconds can tell: computed once a process.
pub fn fingerprint() -> &'static str {
    static FINGERPRINT: OnceLock<String> = OnceLock::new();
    FINGERPRINT.get_or_init(|| format!("{:016x}", probe()))
}

/// FNV-1a over 64-bit words: the probe only has to tell different bits apart, not resist
/// anyone.
struct Fold(u64);

impl Fold {
    fn add(&mut self, x: f64) {
        self.0 = (self.0 ^ x.to_bits()).wrapping_mul(0x0000_0100_0000_01b3);
    }
}

/// SplitMix64: fixed inputs without a dependency on `rand`'s stream staying the same.
fn uniform(state: &mut u64) -> f64 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
}

fn probe() -> u64 {
    let mut fold = Fold(0xcbf2_9ce4_8422_2325);
    let mut state = 1u64;
    // The C library's functions that an evaluation (energies, meshes of the padding, the
    // graded violation), the parameter scales and the optimiser's normal deviates call; an
    // implementation that rounds otherwise differs on a good share of these.
    for _ in 0..4096 {
        let (u, v) = (uniform(&mut state), uniform(&mut state));
        let wide = 1e-3 * 1e6f64.powf(u);
        fold.add(wide.ln());
        fold.add(wide.log10());
        fold.add((100.0 * u - 50.0).exp());
        fold.add(wide.powf(v));
        fold.add((0.1 + 10.0 * u).cbrt());
        fold.add((20.0 * u - 10.0).sin());
        fold.add((20.0 * v - 10.0).cos());
        fold.add((3.0 * u - 1.5).tan());
        fold.add((2.0 * u - 1.0).acos());
        fold.add((2.0 * u - 1.0).atan2(2.0 * v - 1.0));
    }
    // The solver's factorisation of a 3-D lattice of 3x3 blocks, wide enough for faer's
    // supernodes to reach its dense kernels, whose choice by CPU is what the check is for.
    let n = 9;
    let nodes = n * n * n;
    let at = |i: usize, j: usize, k: usize| ((i * n + j) * n + k) as u32;
    let mut pairs = Vec::new();
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                for (di, dj, dk) in [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (0, 1, 1), (1, 0, 1)] {
                    if i + di < n && j + dj < n && k + dk < n {
                        pairs.push((at(i, j, k), at(i + di, j + dj, k + dk)));
                    }
                }
            }
        }
    }
    pairs.sort_unstable();
    let dofs = Dofs::new(&vec![0; nodes]);
    let pattern = Arc::new(Pattern::new(&dofs, pairs.clone(), &[]));
    let mut matrix = Matrix::new(&dofs, &pattern);
    let mut block = || Matrix3::from_fn(|_, _| uniform(&mut state) - 0.5);
    for &(a, b) in &pairs {
        let off = block();
        matrix.add(a as usize, b as usize, &off);
    }
    for a in 0..nodes {
        let d = block();
        matrix.add(a, a, &(d * d.transpose() + Matrix3::identity() * 20.0));
    }
    let (factor, _) = Factorizer::default()
        .factor(&pattern, &matrix.values, 0.0, 0.0)
        .expect("a diagonally dominant lattice is positive definite");
    let mut x: Vec<f64> = (0..dofs.free()).map(|_| uniform(&mut state)).collect();
    factor.solve_in_place(&mut x);
    x.iter().for_each(|&v| fold.add(v));
    fold.0
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Whether the fingerprint tells CPUs apart is tested under QEMU's CPU models in
    /// `tests/tests/placement.rs`; here, that it is one value and that a last bit shows.
    #[test]
    fn the_fingerprint_is_stable_in_a_process_and_changes_with_its_inputs() {
        assert_eq!(fingerprint(), format!("{:016x}", probe()));
        assert_eq!(fingerprint().len(), 16);
        let mut a = Fold(0xcbf2_9ce4_8422_2325);
        let mut b = Fold(0xcbf2_9ce4_8422_2325);
        a.add(1.0);
        b.add(f64::from_bits(1.0f64.to_bits() + 1));
        assert_ne!(a.0, b.0);
    }
}
