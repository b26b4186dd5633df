//! MKL's kernels chosen by what the CPU can do, not by who made it. libtorch's CPU matmul is
//! MKL's sgemm, and MKL asks `mkl_serv_intel_cpu_true` before it looks at the CPU's features:
//! off Intel it keeps to a generic path. On a 2-core AMD EPYC (Zen 5, AVX-512) sgemm ran at
//! 94 GFLOP/s on one core that way, and at 210 with the AVX-512 kernels the features select.
//!
//! libtorch_cpu.so exports that function and calls it through its PLT, so a definition in
//! the executable comes first for the dynamic linker. build.rs exports this one from every
//! binary we link. On Intel it gives the answer MKL gives itself, so nothing changes there.

use std::ffi::{c_int, c_void};

/// MKL's vendor check, answered "yes": the kernel is then picked from the CPU's features
/// (AVX2, AVX-512...), which MKL still reads itself.
#[unsafe(no_mangle)]
pub extern "C" fn mkl_serv_intel_cpu_true() -> c_int {
    1
}

/// Whether MKL sees the definition above: the process's first `mkl_serv_intel_cpu_true` is
/// ours only in an executable that links this module and exports it (build.rs), and the
/// answer counts only where a later object, libtorch's MKL, defines the name too: an MKL
/// without that function would never ask it.
pub fn picks_by_features() -> bool {
    let name = c"mkl_serv_intel_cpu_true";
    // SAFETY: dlsym with a NUL-terminated name only looks the symbol up.
    let (first, mkls) = unsafe {
        (libc::dlsym(libc::RTLD_DEFAULT, name.as_ptr()), libc::dlsym(libc::RTLD_NEXT, name.as_ptr()))
    };
    std::ptr::eq(first, mkl_serv_intel_cpu_true as *const c_void) && !mkls.is_null()
}

/// How MKL chooses its kernels in this process, for `bench` to print.
pub fn dispatch() -> &'static str {
    if !tch::utils::has_mkl() {
        "no MKL in this libtorch"
    } else if picks_by_features() {
        "kernels by the CPU's features (course-check answers MKL's vendor check)"
    } else {
        "kernels by CPU vendor, or a vendor check this build does not answer (generic code off Intel)"
    }
}
