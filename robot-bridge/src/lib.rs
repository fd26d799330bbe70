//! Robot bridge: the Kobuki (TurtleBot 2) protocol (sans-IO), the simulated base (plant), the
//! simulated Kobuki firmware, and the host side over a serial port.

pub mod bridge;
pub mod fuzz;
pub mod host;
pub mod kobuki;
pub mod pace;
pub mod pty;
pub mod serial;
pub mod service;
pub mod sim;
