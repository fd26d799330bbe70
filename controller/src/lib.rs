//! ADRFC online control of "Active Disturbance Rejection Formation Control for Multiagent Systems
//! with Input Constraints": the error model (5), the topology matrices, the certified design as
//! read from design.json, and the online section of Algorithm 1 (DIE, ESO, IDMPC, Nash iteration,
//! the methods of Table I). The offline design lives in the `design` crate.

pub mod certified;
pub mod graph;
pub mod linalg;
pub mod model;
pub mod online;
pub mod service;
pub mod watch;
