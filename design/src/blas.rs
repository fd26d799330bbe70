//! OpenBLAS thread count. The LMIs here are a few dozen rows; OpenBLAS's worker threads only
//! add hand-offs, and on a busy two-core machine they made one design run 4 to 60 times slower
//! (measured: 1.8 s and 28 s against 0.42 s single-threaded). The count is set once, before the
//! first solve, unless the user chose one with OPENBLAS_NUM_THREADS.

use std::sync::Once;

#[allow(unsafe_code)]
mod ffi {
    extern "C" {
        pub fn openblas_set_num_threads(n: std::ffi::c_int);
        pub fn openblas_get_corename() -> *const std::ffi::c_char;
    }
}

static ONCE: Once = Once::new();

pub fn single_threaded_unless_configured() {
    ONCE.call_once(|| {
        if std::env::var_os("OPENBLAS_NUM_THREADS").is_none() {
            // SAFETY: a plain setter exported by libopenblas (linked in build.rs); it takes an
            // int and touches only OpenBLAS's own thread-pool state, before any BLAS call here.
            #[allow(unsafe_code)]
            unsafe {
                ffi::openblas_set_num_threads(1)
            };
        }
    });
}

/// The OpenBLAS kernel family in use ("Haswell", "SkylakeX", ...): picked from the CPU, or from
/// OPENBLAS_CORETYPE. Recorded with every design because the solver's answers depend on it in
/// their last digits.
pub fn core_name() -> String {
    // SAFETY: returns a pointer to a static NUL-terminated string inside libopenblas (or null).
    #[allow(unsafe_code)]
    unsafe {
        let p = ffi::openblas_get_corename();
        if p.is_null() {
            return "unknown".into();
        }
        std::ffi::CStr::from_ptr(p).to_string_lossy().into_owned()
    }
}
