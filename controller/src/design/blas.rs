//! OpenBLAS thread count. The LMIs here are a few dozen rows; OpenBLAS's worker threads only
//! add hand-offs, and on a busy two-core machine they made one design run 4 to 60 times slower
//! (measured: 1.8 s and 28 s against 0.42 s single-threaded). The count is set once, before the
//! first solve, unless the user chose one with OPENBLAS_NUM_THREADS.

use std::sync::Once;

#[allow(unsafe_code)]
mod ffi {
    extern "C" {
        pub fn openblas_set_num_threads(n: std::ffi::c_int);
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
