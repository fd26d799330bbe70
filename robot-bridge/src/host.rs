//! The host side of the Kobuki protocol, sans-IO: feedback bytes in, command bytes out. It asks
//! for the versions until they arrive, refuses a firmware major version other than 1, counts the
//! base as alive while valid frames keep coming (0.1 s), sends one Base Control per received
//! frame, and keeps the odometry.

use crate::kobuki::command::Command;
use crate::kobuki::feedback::{decode_feedback, BasicSensorData, Feedback, Version};
use crate::kobuki::frame::{DecoderStats, FrameDecoder};
use crate::kobuki::mapping::velocity_to_base;
use crate::kobuki::odometry::{OdomSample, Odometry};

/// The base is not alive after this long without a valid frame (s).
pub const ALIVE_TIMEOUT: f64 = 0.1;
/// The firmware major version this host speaks.
pub const COMPATIBLE_MAJOR: u8 = 1;

#[derive(Debug, Clone, PartialEq)]
pub enum HostEvent {
    Versions {
        hardware: Version,
        firmware: Version,
        udid: [u32; 3],
    },
    Gains {
        kind: u8,
        p: u32,
        i: u32,
        d: u32,
    },
    /// The firmware's major version is not 1: the host stops commanding the base.
    Incompatible(Version),
    /// A frame carried malformed sub-payloads.
    Malformed(usize),
}

#[derive(Debug)]
pub struct HostCore {
    decoder: FrameDecoder,
    odom: Odometry,
    last_valid: Option<f64>,
    hardware: Option<Version>,
    firmware: Option<Version>,
    udid: Option<[u32; 3]>,
    gains_known: bool,
    command: (i16, i16),
    latest: Option<OdomSample>,
    basic: Option<BasicSensorData>,
    incompatible: Option<Version>,
}

impl HostCore {
    pub fn new(use_gyro_heading: bool) -> HostCore {
        HostCore {
            decoder: FrameDecoder::new(),
            odom: Odometry::new(use_gyro_heading),
            last_valid: None,
            hardware: None,
            firmware: None,
            udid: None,
            gains_known: false,
            command: (0, 0),
            latest: None,
            basic: None,
            incompatible: None,
        }
    }

    /// The velocity to command from the next frame on (through the driver's mapping).
    pub fn set_velocity(&mut self, v: f64, w: f64) {
        self.command = velocity_to_base(v, w);
    }

    pub fn command(&self) -> (i16, i16) {
        self.command
    }

    pub fn is_alive(&self, now: f64) -> bool {
        self.last_valid.is_some_and(|t| now - t <= ALIVE_TIMEOUT)
    }

    pub fn versions(&self) -> Option<(Version, Version, [u32; 3])> {
        Some((self.hardware?, self.firmware?, self.udid?))
    }

    pub fn incompatible(&self) -> Option<Version> {
        self.incompatible
    }

    pub fn odometry(&self) -> Option<OdomSample> {
        self.latest
    }

    pub fn sensors(&self) -> Option<BasicSensorData> {
        self.basic
    }

    pub fn stats(&self) -> DecoderStats {
        self.decoder.stats()
    }

    /// Forget the link (after the device disappeared): versions are asked for again.
    pub fn reset_link(&mut self) {
        self.decoder = FrameDecoder::new();
        self.last_valid = None;
        self.hardware = None;
        self.firmware = None;
        self.udid = None;
        self.gains_known = false;
    }

    /// Bytes read from the port at time `now`; returns the bytes to write and what happened.
    pub fn on_bytes(&mut self, now: f64, bytes: &[u8]) -> (Vec<u8>, Vec<HostEvent>) {
        let mut payloads = Vec::new();
        self.decoder.push(bytes, |p| payloads.push(p.to_vec()));
        let mut out = Vec::new();
        let mut events = Vec::new();
        for p in payloads {
            self.last_valid = Some(now);
            let f = decode_feedback(&p);
            if f.malformed > 0 {
                events.push(HostEvent::Malformed(f.malformed));
            }
            let had_versions = self.versions().is_some();
            for item in &f.items {
                match *item {
                    Feedback::HardwareVersion(v) => self.hardware = Some(v),
                    Feedback::FirmwareVersion(v) => {
                        self.firmware = Some(v);
                        if v.major != COMPATIBLE_MAJOR && self.incompatible.is_none() {
                            self.incompatible = Some(v);
                            events.push(HostEvent::Incompatible(v));
                        }
                    }
                    Feedback::Udid(u) => self.udid = Some(u),
                    Feedback::ControllerInfo { kind, p, i, d } => {
                        self.gains_known = true;
                        events.push(HostEvent::Gains { kind, p, i, d });
                    }
                    _ => {}
                }
            }
            if let (false, Some((hardware, firmware, udid))) = (had_versions, self.versions()) {
                events.push(HostEvent::Versions {
                    hardware,
                    firmware,
                    udid,
                });
            }
            if let Some(b) = f.basic() {
                self.basic = Some(*b);
                self.latest = Some(self.odom.update(b, f.inertial()));
            }
            // One Base Control per received frame; nothing at all for a refused firmware.
            if self.incompatible.is_none() {
                let (speed, radius) = self.command;
                out.extend(Command::BaseControl { speed, radius }.to_frame());
                if self.udid.is_none() {
                    out.extend(Command::RequestExtra(0x000B).to_frame());
                }
                if !self.gains_known {
                    out.extend(Command::GetControllerGain.to_frame());
                }
            }
        }
        (out, events)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{SimConfig, SimKobuki};

    #[test]
    fn talks_to_the_simulated_firmware() {
        let mut sim = SimKobuki::new(SimConfig::default());
        let mut host = HostCore::new(true);
        host.set_velocity(0.2, 0.0);
        let mut t = 0.0;
        let mut events = Vec::new();
        for _ in 0..100 {
            let frame = sim.tick(t);
            let (out, ev) = host.on_bytes(t, &frame);
            events.extend(ev);
            sim.on_bytes(t, &out);
            t += 0.02;
        }
        assert!(
            events
                .iter()
                .any(|e| matches!(e, HostEvent::Versions { .. })),
            "{events:?}"
        );
        assert!(events.iter().any(|e| matches!(e, HostEvent::Gains { .. })));
        let o = host.odometry().unwrap();
        // 99 frames of 20 ms at 0.2 m/s, less the first frame's latency.
        assert!((o.x - 0.2 * 0.02 * 98.0).abs() < 0.01, "{o:?}");
        assert!(host.is_alive(t - 0.02) && !host.is_alive(t + 0.2));
    }

    #[test]
    fn refuses_firmware_2() {
        let mut sim = SimKobuki::new(SimConfig {
            firmware: Version {
                major: 2,
                minor: 0,
                patch: 0,
            },
            ..SimConfig::default()
        });
        let mut host = HostCore::new(true);
        host.set_velocity(0.3, 0.0);
        let (out, _) = host.on_bytes(0.0, &sim.tick(0.0));
        sim.on_bytes(0.0, &out);
        let (out, ev) = host.on_bytes(0.02, &sim.tick(0.02));
        assert!(ev.contains(&HostEvent::Incompatible(Version {
            major: 2,
            minor: 0,
            patch: 0
        })));
        assert!(out.is_empty());
        let (out, _) = host.on_bytes(0.04, &sim.tick(0.04));
        assert!(out.is_empty());
    }
}
