//! Cargo unifies a dependency's features across the packages of one build: in a workspace build,
//! Clarabel comes with the `sdp` feature that the `design` crate enables, and its BLAS calls
//! then need a BLAS when this crate's binary is linked. When Debian's OpenBLAS is installed it
//! is linked (the linker runs with --as-needed, so a binary that does not call it does not
//! depend on it). A robot computer builds `cargo build --release -p controller`: no `sdp`, no
//! BLAS, and no library is needed.
fn main() {
    let dirs = [
        "/usr/lib/x86_64-linux-gnu",
        "/usr/lib/aarch64-linux-gnu",
        "/usr/lib",
        "/usr/lib64",
        "/usr/local/lib",
    ];
    if dirs
        .iter()
        .any(|d| std::path::Path::new(d).join("libopenblas.so").exists())
    {
        println!("cargo:rustc-link-lib=dylib=openblas");
    }
    println!("cargo:rerun-if-changed=build.rs");
}
