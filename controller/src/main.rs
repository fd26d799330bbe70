//! `controller`: the per-robot controller service.

fn main() {
    eprintln!("controller: the service is being built");
    std::process::exit(2);
}
