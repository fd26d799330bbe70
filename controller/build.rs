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
    match candidates.iter().find(|p| p.exists()) {
        Some(found) => {
            println!("cargo:rustc-link-lib=dylib=openblas");
            println!("cargo:rerun-if-changed={}", found.display());
        }
        // A path that does not exist makes Cargo run this again on every build: a build made
        // before `scripts/setup.sh` installed the library links it once it is there.
        None => {
            for p in &candidates {
                println!("cargo:rerun-if-changed={}", p.display());
            }
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
}
