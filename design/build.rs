//! Clarabel's `sdp` feature calls BLAS and LAPACK through `blas-sys` / `lapack-sys`, which only
//! declare the symbols; its `blas-src` / `lapack-src` features are enabled without a backend.
//! Debian's `libopenblas-dev` provides both in one shared library, linked here directly instead
//! of through `openblas-src`, whose build script compiles a TLS stack to download sources that a
//! system build never needs.
fn main() {
    println!("cargo:rustc-link-lib=dylib=openblas");
    println!("cargo:rerun-if-changed=build.rs");
}
