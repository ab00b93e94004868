//! Process-wide CPU settings that decide how fast libtorch runs here: MKL's processor dispatch
//! (the switch that gives AMD processors its AVX-512 kernels) and glibc's allocator.
//!
//! ## MKL's dispatch
//!
//! libtorch's dense fp32 matmuls are MKL's `sgemm`. MKL asks `mkl_serv_intel_cpu_true()` whether
//! the processor is an Intel one and runs any other on its generic AVX2 path, whatever the
//! processor supports; bf16 matmuls go through oneDNN and are not affected. On the AMD EPYC these
//! numbers were taken on (Zen 5, AVX-512 at full width) that halves fp32 matmul throughput: 75
//! against 163 GFLOP/s at 1024³ and 62 against 99 at the sampler's 16×256×256, one thread
//! (docs/benchmarks.md). A program answers the question itself by invoking [`mkl_dispatch!`] in
//! its crate root and exporting the symbol from its executable
//! (`build-support/torch_rpath.rs`: `export_mkl_dispatch`); the `flowgate` binary and the
//! benchmarks do. Libraries and unit tests keep MKL's own dispatch.
//!
//! The answer: yes on an Intel processor (what MKL's own check says), yes on another x86-64
//! processor with AVX-512 F/BW/DQ/VL (the instruction sets MKL's AVX-512 kernels use), otherwise
//! MKL's own answer. `FLOWGATE_MKL_DISPATCH=stock` restores MKL's own answer everywhere. The
//! results are fp32 matmuls either way (rounding differs: same seed, same bits holds per CPU kind
//! and per this setting).

//! ## The allocator
//!
//! glibc serves allocations above its mmap threshold (128 KiB, adjusted upward at run time) with
//! fresh `mmap`s and returns them with `munmap` when freed, so every [512·K, 256] activation of
//! an update is new memory the kernel must fault in and zero: a third of an fp32 update's time
//! here (page faults, zeroing, unmapping in `perf`). [`keep_freed_memory`] raises the threshold
//! to glibc's maximum (32 MiB) and the trim threshold to 1 GiB, so those blocks are reused from
//! the heap. Results are unchanged (libtorch aligns its buffers itself).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

/// Environment variable: `stock` keeps MKL's own vendor check.
pub const ENV: &str = "FLOWGATE_MKL_DISPATCH";

static ANSWER: OnceLock<bool> = OnceLock::new();
static CONSULTED: AtomicBool = AtomicBool::new(false);

/// Whether the processor's vendor string is `GenuineIntel` (MKL's own check).
#[cfg(target_arch = "x86_64")]
pub fn is_intel() -> bool {
    // SAFETY: `cpuid` leaf 0 exists on every x86-64 processor.
    #[allow(unused_unsafe)]
    let r = unsafe { std::arch::x86_64::__cpuid(0) };
    (r.ebx, r.edx, r.ecx) == (0x756e_6547, 0x4965_6e69, 0x6c65_746e)
}

#[cfg(not(target_arch = "x86_64"))]
pub fn is_intel() -> bool {
    false
}

/// Whether MKL may run its AVX-512 kernels here: the processor has the instruction sets they use.
#[cfg(target_arch = "x86_64")]
pub fn has_avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512bw")
        && std::arch::is_x86_feature_detected!("avx512dq")
        && std::arch::is_x86_feature_detected!("avx512vl")
}

#[cfg(not(target_arch = "x86_64"))]
pub fn has_avx512() -> bool {
    false
}

/// What [`mkl_dispatch!`]'s `mkl_serv_intel_cpu_true` answers (computed once; MKL may ask on
/// every call).
pub fn answer() -> bool {
    CONSULTED.store(true, Ordering::Relaxed);
    *ANSWER.get_or_init(|| {
        let stock = std::env::var(ENV).is_ok_and(|v| v == "stock");
        rule(is_intel(), has_avx512(), stock)
    })
}

/// The module doc's rule: MKL's own answer on Intel, AVX-512 kernels elsewhere when the processor
/// has them and `stock` was not asked for.
pub fn rule(intel: bool, avx512: bool, stock: bool) -> bool {
    intel || (avx512 && !stock)
}

/// Whether MKL has asked this process's [`answer`] (after a first fp32 matmul): false in a
/// program without [`mkl_dispatch!`], or where the symbol is not exported.
pub fn consulted() -> bool {
    CONSULTED.load(Ordering::Relaxed)
}

/// One line for benchmarks: which kernels MKL runs in this process and why.
pub fn describe() -> String {
    let intel = is_intel();
    if !consulted() {
        return "MKL dispatch: MKL's own (this program does not answer its vendor check)".into();
    }
    match (answer(), intel) {
        (true, true) => "MKL dispatch: MKL's own kernels for this Intel processor".into(),
        (true, false) => format!(
            "MKL dispatch: AVX-512 kernels on this non-Intel processor ({ENV}=stock for MKL's \
             AVX2 path)"
        ),
        (false, _) => format!(
            "MKL dispatch: MKL's generic AVX2 path for a non-Intel processor ({})",
            if has_avx512() {
                format!("{ENV}=stock")
            } else {
                "no AVX-512".into()
            }
        ),
    }
}

/// Defines `mkl_serv_intel_cpu_true`, which MKL calls to choose its kernels, as [`answer`]. Invoke
/// once in a binary's crate root; its build script must export the symbol (`export_mkl_dispatch`
/// in `build-support/torch_rpath.rs`), or MKL keeps calling its own.
#[macro_export]
macro_rules! mkl_dispatch {
    () => {
        /// MKL's vendor check, answered by `policy::cpu::answer` (see that module).
        #[no_mangle]
        pub extern "C" fn mkl_serv_intel_cpu_true() -> std::os::raw::c_int {
            $crate::cpu::answer() as std::os::raw::c_int
        }
    };
}

/// glibc's `mallopt(M_MMAP_THRESHOLD, 32 MiB)` and `mallopt(M_TRIM_THRESHOLD, 1 GiB)` (see the
/// module doc). Call at the start of `main`, before libtorch allocates; returns whether glibc
/// accepted both.
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only sets allocator parameters; both values are within glibc's limits.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rule_keeps_intel_as_mkl_decides_and_gives_avx512_elsewhere_unless_stock() {
        for stock in [false, true] {
            assert!(rule(true, true, stock) && rule(true, false, stock));
            assert!(!rule(false, false, stock));
        }
        assert!(rule(false, true, false));
        assert!(!rule(false, true, true));
    }

    #[test]
    fn glibc_accepts_the_allocator_thresholds() {
        assert_eq!(
            keep_freed_memory(),
            cfg!(all(target_os = "linux", target_env = "gnu"))
        );
    }

    #[test]
    fn a_program_without_the_macro_is_not_consulted() {
        // This test binary does not define `mkl_serv_intel_cpu_true`: an fp32 matmul runs MKL's
        // own check.
        let a = tch::Tensor::ones([64, 64], (tch::Kind::Float, tch::Device::Cpu));
        let _ = a.matmul(&a);
        assert!(!consulted());
        assert!(describe().contains("MKL's own"), "{}", describe());
    }
}
