//! Robot bridge: the simulated base (plant) for now; the Kobuki protocol and the bridge service
//! come later (see README.md).

pub mod plant;
