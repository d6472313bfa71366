//! What the processor needs told between kinds of code.
//!
//! faer's (and candle's) matrix products run hand-written AVX-512 kernels that return with the upper halves of
//! the vector registers still "dirty". Until a `vzeroupper` clears them, every switch between this workspace's
//! code (built for baseline x86-64: legacy SSE instructions) and glibc's VEX-encoded maths (`expf`, `floorf`,
//! `atan2f`, …) stalls for a state transition. Measured on this project's 2-core Xeon: 1,000 `expf` calls take
//! 3 µs normally and 150 µs right after a 1000 × 10 · 10 × 50 faer product. Code that calls libm after a matrix
//! product calls [`clear_upper_simd_state`] once after it.

/// Clears the upper halves of the vector registers (`vzeroupper`) where the processor has AVX; nothing
/// elsewhere. Cheap (a cached feature test and one instruction).
pub fn clear_upper_simd_state() {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        #[allow(unsafe_code)]
        // SAFETY: `zero_upper` needs AVX only, which the processor was just found to have.
        unsafe {
            zero_upper();
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn zero_upper() {
    std::arch::x86_64::_mm256_zeroupper();
}

/// [`clear_upper_simd_state`] on this thread and, when called from outside rayon's pool, on every thread of
/// the global pool as well (a parallel product leaves each thread that ran a kernel dirty). Inside the pool
/// only this thread is cleared (broadcasting from a worker would wait on the work around it).
pub fn clear_upper_simd_state_everywhere() {
    clear_upper_simd_state();
    if rayon::current_thread_index().is_none() {
        rayon::broadcast(|_| clear_upper_simd_state());
    }
}
