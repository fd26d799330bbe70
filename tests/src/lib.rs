//! End-to-end tests across processes and Zenoh. None yet: see README.md.
