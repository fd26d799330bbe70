//! MCAP and Rerun recording, replay and conversion. Not written yet: see README.md.
