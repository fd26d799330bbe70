//! The operator's tools: orders that move or stop the bases (arm, disarm, e-stop) and their
//! confirmations, the fleet status view, the deployment doctor, and the lab's certificates and
//! MAVLink signing key. This crate links no solver, no BLAS and no viewer: it is what an
//! operator's laptop or a robot computer needs to stop a fleet.

pub mod certs;
pub mod doctor;
pub mod orders;
pub mod signing_key;
pub mod status;
