//! Camera localiser: robot poses for the controllers, one message per robot and camera frame k.
//! So far the simulated camera (`sim`): true poses of the simulated bases with the seeded noise,
//! quantisation, latency and dropout of the scenario's `[camera]` table. The tag detector
//! publishes the same messages (a later issue).

pub mod sim;
