//! The offline section of Algorithm 1.

pub mod riccati;
