//! A simulated Kobuki firmware, sans-IO: command bytes in, the 50 Hz feedback stream out. It
//! answers version and gain requests, drives the unicycle plant with the commanded wheel speeds
//! (plus a configurable angular-velocity disturbance), and produces encoder ticks, gyro angle and
//! rate, a discharging battery and a firmware command timeout. Time comes in as seconds.

use crate::kobuki::command::{
    decode_commands, Command, EXTRA_FIRMWARE_VERSION, EXTRA_HARDWARE_VERSION, EXTRA_UDID,
};
use crate::kobuki::feedback::{encode_feedback, BasicSensorData, Feedback, Version};
use crate::kobuki::frame::FrameDecoder;
use crate::kobuki::mapping::{base_to_velocity, wheel_speeds};
use crate::kobuki::odometry::{TICK_TO_RAD, WHEEL_RADIUS};
use plant::{Pose2, Unicycle};

/// Parameters of the simulated base.
#[derive(Debug, Clone)]
pub struct SimConfig {
    pub hardware: Version,
    pub firmware: Version,
    pub udid: [u32; 3],
    /// The firmware stops the wheels this long after the last Base Control (s).
    pub command_timeout: f64,
    /// Angular-velocity disturbance added to the commanded turn rate (rad/s).
    pub disturbance: f64,
    /// Battery at start (V) and its discharge rate (V/s).
    pub battery_start: f64,
    pub battery_drain: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            hardware: Version {
                major: 1,
                minor: 0,
                patch: 4,
            },
            firmware: Version {
                major: 1,
                minor: 2,
                patch: 0,
            },
            udid: [97713968, 842422349, 1361404194],
            command_timeout: 5.0,
            disturbance: 0.0,
            battery_start: 16.7,
            battery_drain: 1e-4,
        }
    }
}

/// The simulated base's true state, for tests and status output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimState {
    pub t: f64,
    pub pose: Pose2,
    /// Commanded (v, w) in force (zero after the firmware timeout).
    pub v: f64,
    pub w: f64,
    pub battery: f64,
    pub commands: u64,
    pub timed_out: bool,
}

#[derive(Debug)]
pub struct SimKobuki {
    cfg: SimConfig,
    decoder: FrameDecoder,
    plant: Unicycle,
    t: f64,
    last_command_at: Option<f64>,
    cmd: (f64, f64),
    wheel_rad: (f64, f64),
    gyro_angle_deg: f64,
    pending_extra: u16,
    pending_gain: bool,
    gain: (u8, u32, u32, u32),
    commands: u64,
    gyro_frame: u8,
    started: bool,
}

impl SimKobuki {
    pub fn new(cfg: SimConfig) -> SimKobuki {
        SimKobuki {
            cfg,
            decoder: FrameDecoder::new(),
            plant: Unicycle::new(Pose2 {
                x: 0.0,
                y: 0.0,
                theta: 0.0,
            }),
            t: 0.0,
            last_command_at: None,
            cmd: (0.0, 0.0),
            wheel_rad: (0.0, 0.0),
            gyro_angle_deg: 0.0,
            pending_extra: 0,
            pending_gain: false,
            gain: (0, 100_000, 100, 2000),
            commands: 0,
            gyro_frame: 0,
            started: false,
        }
    }

    /// Bytes from the host, received at time `now` (s).
    pub fn on_bytes(&mut self, now: f64, bytes: &[u8]) {
        let mut cmds = Vec::new();
        self.decoder
            .push(bytes, |p| cmds.extend(decode_commands(p).0));
        for c in cmds {
            match c {
                Command::BaseControl { speed, radius } => {
                    self.cmd = base_to_velocity(speed, radius);
                    self.last_command_at = Some(now);
                    self.commands += 1;
                }
                Command::RequestExtra(flags) => self.pending_extra |= flags,
                Command::GetControllerGain => self.pending_gain = true,
                Command::SetControllerGain { kind, p, i, d } => self.gain = (kind, p, i, d),
                _ => {}
            }
        }
    }

    fn timed_out(&self, now: f64) -> bool {
        self.last_command_at
            .is_none_or(|t| now - t > self.cfg.command_timeout)
    }

    pub fn state(&self) -> SimState {
        let (v, w) = if self.timed_out(self.t) {
            (0.0, 0.0)
        } else {
            self.cmd
        };
        SimState {
            t: self.t,
            pose: self.plant.pose,
            v,
            w,
            battery: self.battery(),
            commands: self.commands,
            timed_out: self.last_command_at.is_some() && self.timed_out(self.t),
        }
    }

    fn battery(&self) -> f64 {
        (self.cfg.battery_start - self.cfg.battery_drain * self.t).max(0.0)
    }

    /// Advances the base to `now` and returns the feedback frame to write (one write per frame).
    pub fn tick(&mut self, now: f64) -> Vec<u8> {
        let dt = if self.started {
            (now - self.t).max(0.0)
        } else {
            0.0
        };
        self.started = true;
        let (v, w) = if self.timed_out(now) {
            (0.0, 0.0)
        } else {
            self.cmd
        };
        // The disturbance acts on a moving base only: a stopped Kobuki does not spin.
        let f_d = if v != 0.0 || w != 0.0 {
            self.cfg.disturbance
        } else {
            0.0
        };
        self.plant.step(v, w, f_d, dt);
        let w_true = w + f_d;
        // Wheels follow the true motion of the base.
        let (vl, vr) = wheel_speeds(v, w_true);
        self.wheel_rad.0 += vl * dt / WHEEL_RADIUS;
        self.wheel_rad.1 += vr * dt / WHEEL_RADIUS;
        self.gyro_angle_deg += w_true.to_degrees() * dt;
        self.t = now;
        let ticks = |rad: f64| ((rad / TICK_TO_RAD).round() as i64).rem_euclid(65536) as u16;
        let ms = ((now * 1000.0).round() as i64).rem_euclid(65536) as u16;
        let angle = (self.gyro_angle_deg + 180.0).rem_euclid(360.0) - 180.0;
        let rate_raw = (w_true.to_degrees() * 100.0)
            .round()
            .clamp(-32768.0, 32767.0) as i16;
        // Raw gyro: robot z = +0.00875 z_raw deg/s; x, y rotated (zero here).
        let z_raw = (w_true.to_degrees() / 0.00875)
            .round()
            .clamp(-32768.0, 32767.0) as i16;
        self.gyro_frame = self.gyro_frame.wrapping_add(1);
        let mut items = vec![
            Feedback::BasicSensor(BasicSensorData {
                timestamp: ms,
                left_encoder: ticks(self.wheel_rad.0),
                right_encoder: ticks(self.wheel_rad.1),
                left_pwm: (vl * 100.0).clamp(-127.0, 127.0) as i8,
                right_pwm: (vr * 100.0).clamp(-127.0, 127.0) as i8,
                battery: (self.battery() * 10.0).round().clamp(0.0, 255.0) as u8,
                ..BasicSensorData::default()
            }),
            Feedback::DockingIr {
                right: 0,
                central: 0,
                left: 0,
            },
            Feedback::Inertial {
                angle: (angle * 100.0).round() as i16,
                angle_rate: rate_raw,
                unused: [0; 3],
            },
            Feedback::Cliff {
                right: 2000,
                central: 2000,
                left: 2000,
            },
            Feedback::Current {
                left: (vl.abs() * 20.0) as u8,
                right: (vr.abs() * 20.0) as u8,
            },
            Feedback::RawGyro {
                frame_id: self.gyro_frame,
                samples: vec![[0, 0, z_raw]; 2],
            },
            Feedback::GpInput {
                digital: 0,
                analog: [0; 4],
                unused: [0; 3],
            },
        ];
        // Replies ride in this cycle's frame: hardware, firmware, then UDID.
        if self.pending_extra & EXTRA_HARDWARE_VERSION != 0 {
            items.push(Feedback::HardwareVersion(self.cfg.hardware));
        }
        if self.pending_extra & EXTRA_FIRMWARE_VERSION != 0 {
            items.push(Feedback::FirmwareVersion(self.cfg.firmware));
        }
        if self.pending_extra & EXTRA_UDID != 0 {
            items.push(Feedback::Udid(self.cfg.udid));
        }
        self.pending_extra = 0;
        if std::mem::take(&mut self.pending_gain) {
            let (kind, p, i, d) = self.gain;
            items.push(Feedback::ControllerInfo { kind, p, i, d });
        }
        encode_feedback(&items)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kobuki::feedback::decode_feedback;
    use crate::kobuki::frame::FrameDecoder;

    #[test]
    fn streams_the_default_frame_and_answers_requests() {
        let mut sim = SimKobuki::new(SimConfig::default());
        let f = sim.tick(0.0);
        assert_eq!(f[2], 77, "default payload length");
        sim.on_bytes(0.01, &Command::RequestExtra(0x000B).to_frame());
        sim.on_bytes(0.01, &Command::GetControllerGain.to_frame());
        let f = sim.tick(0.02);
        let mut d = FrameDecoder::new();
        let p = d.push_collect(&f);
        let items = decode_feedback(&p[0]).items;
        assert!(items.contains(&Feedback::FirmwareVersion(Version {
            major: 1,
            minor: 2,
            patch: 0
        })));
        assert!(items.iter().any(|i| matches!(i, Feedback::Udid(_))));
        assert!(items
            .iter()
            .any(|i| matches!(i, Feedback::ControllerInfo { p: 100_000, .. })));
        // Answered once.
        assert_eq!(sim.tick(0.04)[2], 77);
    }

    #[test]
    fn drives_and_times_out() {
        let mut sim = SimKobuki::new(SimConfig {
            command_timeout: 0.5,
            ..SimConfig::default()
        });
        sim.tick(0.0);
        sim.on_bytes(
            0.0,
            &Command::BaseControl {
                speed: 200,
                radius: 0,
            }
            .to_frame(),
        );
        let mut t = 0.0;
        while t < 0.4 {
            t += 0.02;
            sim.tick(t);
        }
        assert!(
            (sim.state().pose.x - 0.08).abs() < 1e-9,
            "{:?}",
            sim.state()
        );
        while t < 1.0 {
            t += 0.02;
            sim.tick(t);
        }
        let s = sim.state();
        assert!(s.timed_out && s.v == 0.0);
        assert!(
            (s.pose.x - 0.1).abs() < 0.005,
            "stopped about 0.5 s after the command: {}",
            s.pose.x
        );
    }
}
