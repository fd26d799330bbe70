//! Kobuki (TurtleBot 2) base protocol, simulated base and bridge service. Not written yet: see README.md.
