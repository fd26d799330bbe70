//! Launcher and experiment runner (lockstep world, `fleet` CLI). Not written yet: see README.md.
