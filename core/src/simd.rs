//! Hot loops compiled for AVX2 and FMA where the processor has them, chosen at run time.
//!
//! The build targets the x86-64 baseline (SSE2) so that it runs anywhere; [`run`] lets a
//! loop use the wider vectors of the processor it finds. Results are bit-identical to the
//! baseline build: integer lanes have no rounding, and Rust never contracts a multiply and
//! an add into an FMA on its own.

/// Which compilation runs a hot loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Build {
    /// AVX2 and FMA where the processor has them, else the baseline.
    Detected,
    /// The target's baseline, whatever the processor has (tests compare the two).
    Baseline,
}

/// Whether [`Build::Detected`] runs the AVX2 and FMA compilation on this processor.
pub fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Calls `f`, compiled for AVX2 and FMA where `build` is [`Build::Detected`] and the
/// processor has them, else as built. Only code inlined into the call is compiled so: mark
/// the closure itself `#[inline(always)]` (otherwise it stays one function, compiled for the
/// baseline, that both branches call) and its hot callees too.
#[inline(always)]
pub fn run<R>(build: Build, f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    if build == Build::Detected && has_avx2_fma() {
        // SAFETY: the processor has both features, checked just above.
        return unsafe { on_avx2_fma(f) };
    }
    let _ = build;
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn on_avx2_fma<R>(f: impl FnOnce() -> R) -> R {
    f()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_builds_run_the_closure_once_and_return_its_value() {
        let mut calls = 0;
        for build in [Build::Detected, Build::Baseline] {
            let sum = run(build, || {
                calls += 1;
                (1..=100u32).sum::<u32>()
            });
            assert_eq!(sum, 5050);
        }
        assert_eq!(calls, 2);
    }
}
