//! ADRFC control maths of "Active Disturbance Rejection Formation Control for Multiagent Systems
//! with Input Constraints": the error model (5), the topology matrices, and the offline section
//! of Algorithm 1 (K, H, E_tcs, P4) with the certificates that accept a design.

pub mod design;
pub mod graph;
pub mod linalg;
pub mod model;
pub mod online;
