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
    let candidates: Vec<_> = dirs
        .iter()
        .map(|d| std::path::Path::new(d).join("libopenblas.so"))
        .collect();
    // Found, the library's file is watched. Not found, nothing is: a path that does not exist
    // would run this again, and rebuild the crate, on every build of a robot computer without
    // it; `scripts/setup.sh` touches this file when it installs the library.
    if let Some(found) = candidates.iter().find(|p| p.exists()) {
        println!("cargo:rustc-link-lib=dylib=openblas");
        println!("cargo:rerun-if-changed={}", found.display());
    }
    println!("cargo:rerun-if-changed=build.rs");
}
