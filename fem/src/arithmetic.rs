//! Which CPUs round alike: the condition for a run's bits to be the same on every worker.
//!
//! faer chooses its dense kernels when it runs, from the CPU it finds: AVX-512, AVX2 with
//! fused multiply-add, or plain SSE2. The first two round alike, since each entry of a
//! product accumulates the same fused multiply-adds in the same order and only the number of
//! entries a kernel computes at once differs; without FMA every product is rounded before
//! its sum. Measured (session 35, `brachyfit simulate` of `patient2-venezia` under
//! `qemu-x86_64 -cpu MODEL` against this project's AVX-512 machine): a Haswell model (AVX2,
//! FMA) gave the same bits after 60 Newton iterations, a Nehalem model (SSE4.2, no FMA)
//! other bits after 10. A worker that rounds differently would mix its bits into a run and
//! break resumption, so an evaluation refuses such a CPU instead. Other architectures are
//! not measured and not refused.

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
