//! Feedback sub-payloads (base -> host), with encoders for the simulator.

use super::command::split_sub_payloads;
use super::{DecodeError, Reader};

pub const BASIC_SENSOR_DATA: u8 = 0x01;
pub const DOCKING_IR: u8 = 0x03;
pub const INERTIAL: u8 = 0x04;
pub const CLIFF: u8 = 0x05;
pub const CURRENT: u8 = 0x06;
pub const HARDWARE_VERSION: u8 = 0x0A;
pub const FIRMWARE_VERSION: u8 = 0x0B;
pub const RAW_GYRO: u8 = 0x0D;
pub const GP_INPUT: u8 = 0x10;
pub const UDID: u8 = 0x13;
pub const CONTROLLER_INFO: u8 = 0x15;

/// Basic Sensor Data (id 01, 15 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BasicSensorData {
    /// ms, wraps at 65535.
    pub timestamp: u16,
    pub bumper: u8,
    pub wheel_drop: u8,
    pub cliff: u8,
    pub left_encoder: u16,
    pub right_encoder: u16,
    pub left_pwm: i8,
    pub right_pwm: i8,
    pub buttons: u8,
    pub charger: u8,
    /// Volts x 10.
    pub battery: u8,
    pub over_current: u8,
}

/// A version `major.minor.patch`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Version {
    pub major: u8,
    pub minor: u8,
    pub patch: u8,
}

impl std::fmt::Display for Version {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{}.{}", self.major, self.minor, self.patch)
    }
}

impl Version {
    /// The 4-byte form `patch minor major 0`, or the old 2-byte forms the driver accepts.
    fn decode(data: &[u8], firmware: bool) -> Version {
        if data.len() == 2 {
            let v = u16::from_le_bytes([data[0], data[1]]);
            let known = match (firmware, v) {
                (true, 123) => Some((1, 0, 0)),
                (true, 110 | 10100) => Some((1, 1, 0)),
                (true, 111 | 10101) => Some((1, 1, 1)),
                _ => None,
            };
            let (major, minor, patch) =
                known.unwrap_or(((v / 100) as u8, ((v / 10) % 10) as u8, (v % 10) as u8));
            return Version {
                major,
                minor,
                patch,
            };
        }
        Version {
            patch: data.first().copied().unwrap_or(0),
            minor: data.get(1).copied().unwrap_or(0),
            major: data.get(2).copied().unwrap_or(0),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Feedback {
    BasicSensor(BasicSensorData),
    /// right, central, left bit sets.
    DockingIr {
        right: u8,
        central: u8,
        left: u8,
    },
    /// angle in 0.01 degree, angle rate in 0.01 degree/s, 3 unused bytes.
    Inertial {
        angle: i16,
        angle_rate: i16,
        unused: [u8; 3],
    },
    Cliff {
        right: u16,
        central: u16,
        left: u16,
    },
    /// In 10 mA units.
    Current {
        left: u8,
        right: u8,
    },
    HardwareVersion(Version),
    FirmwareVersion(Version),
    /// frame id and N samples (x, y, z), 0.00875 degree/s per digit.
    RawGyro {
        frame_id: u8,
        samples: Vec<[i16; 3]>,
    },
    GpInput {
        digital: u16,
        analog: [u16; 4],
        unused: [u16; 3],
    },
    Udid([u32; 3]),
    ControllerInfo {
        kind: u8,
        p: u32,
        i: u32,
        d: u32,
    },
    /// Any other id, kept as bytes (skipped by its length).
    Unknown {
        id: u8,
        data: Vec<u8>,
    },
}

fn check(id: u8, data: &[u8], ok: bool, expected: &str) -> Result<(), DecodeError> {
    if ok {
        Ok(())
    } else {
        Err(DecodeError::Length {
            id,
            len: data.len(),
            expected: expected.into(),
        })
    }
}

impl Feedback {
    pub fn decode(id: u8, data: &[u8]) -> Result<Feedback, DecodeError> {
        let mut r = Reader::new(data);
        let n = data.len();
        Ok(match id {
            BASIC_SENSOR_DATA => {
                check(id, data, n == 15, "15")?;
                Feedback::BasicSensor(BasicSensorData {
                    timestamp: r.u16(),
                    bumper: r.u8(),
                    wheel_drop: r.u8(),
                    cliff: r.u8(),
                    left_encoder: r.u16(),
                    right_encoder: r.u16(),
                    left_pwm: r.u8() as i8,
                    right_pwm: r.u8() as i8,
                    buttons: r.u8(),
                    charger: r.u8(),
                    battery: r.u8(),
                    over_current: r.u8(),
                })
            }
            DOCKING_IR => {
                check(id, data, n == 3, "3")?;
                Feedback::DockingIr {
                    right: r.u8(),
                    central: r.u8(),
                    left: r.u8(),
                }
            }
            INERTIAL => {
                check(id, data, n == 7, "7")?;
                Feedback::Inertial {
                    angle: r.i16(),
                    angle_rate: r.i16(),
                    unused: [r.u8(), r.u8(), r.u8()],
                }
            }
            CLIFF => {
                check(id, data, n == 6, "6")?;
                Feedback::Cliff {
                    right: r.u16(),
                    central: r.u16(),
                    left: r.u16(),
                }
            }
            CURRENT => {
                check(id, data, n == 2, "2")?;
                Feedback::Current {
                    left: r.u8(),
                    right: r.u8(),
                }
            }
            HARDWARE_VERSION | FIRMWARE_VERSION => {
                check(id, data, n == 4 || n == 2, "4 (or the old 2)")?;
                let v = Version::decode(data, id == FIRMWARE_VERSION);
                if id == HARDWARE_VERSION {
                    Feedback::HardwareVersion(v)
                } else {
                    Feedback::FirmwareVersion(v)
                }
            }
            RAW_GYRO => {
                let frame_id = r.u8();
                let followed = usize::from(r.u8());
                check(
                    id,
                    data,
                    n >= 4 && n == 2 + 2 * followed && followed % 3 == 0,
                    "2 + 6N",
                )?;
                let samples = (0..followed / 3)
                    .map(|_| [r.i16(), r.i16(), r.i16()])
                    .collect();
                Feedback::RawGyro { frame_id, samples }
            }
            GP_INPUT => {
                check(id, data, n == 16, "16")?;
                Feedback::GpInput {
                    digital: r.u16(),
                    analog: [r.u16(), r.u16(), r.u16(), r.u16()],
                    unused: [r.u16(), r.u16(), r.u16()],
                }
            }
            UDID => {
                check(id, data, n == 12, "12")?;
                Feedback::Udid([r.u32(), r.u32(), r.u32()])
            }
            CONTROLLER_INFO => {
                check(id, data, n == 13, "13")?;
                Feedback::ControllerInfo {
                    kind: r.u8(),
                    p: r.u32(),
                    i: r.u32(),
                    d: r.u32(),
                }
            }
            _ => Feedback::Unknown {
                id,
                data: data.to_vec(),
            },
        })
    }

    pub fn id(&self) -> u8 {
        match self {
            Feedback::BasicSensor(_) => BASIC_SENSOR_DATA,
            Feedback::DockingIr { .. } => DOCKING_IR,
            Feedback::Inertial { .. } => INERTIAL,
            Feedback::Cliff { .. } => CLIFF,
            Feedback::Current { .. } => CURRENT,
            Feedback::HardwareVersion(_) => HARDWARE_VERSION,
            Feedback::FirmwareVersion(_) => FIRMWARE_VERSION,
            Feedback::RawGyro { .. } => RAW_GYRO,
            Feedback::GpInput { .. } => GP_INPUT,
            Feedback::Udid(_) => UDID,
            Feedback::ControllerInfo { .. } => CONTROLLER_INFO,
            Feedback::Unknown { id, .. } => *id,
        }
    }

    /// Appends the sub-payload `id len data` (the simulator's direction).
    pub fn encode_into(&self, out: &mut Vec<u8>) {
        let mut d: Vec<u8> = Vec::with_capacity(20);
        match self {
            Feedback::BasicSensor(b) => {
                d.extend(b.timestamp.to_le_bytes());
                d.extend([b.bumper, b.wheel_drop, b.cliff]);
                d.extend(b.left_encoder.to_le_bytes());
                d.extend(b.right_encoder.to_le_bytes());
                d.extend([
                    b.left_pwm as u8,
                    b.right_pwm as u8,
                    b.buttons,
                    b.charger,
                    b.battery,
                    b.over_current,
                ]);
            }
            Feedback::DockingIr {
                right,
                central,
                left,
            } => d.extend([*right, *central, *left]),
            Feedback::Inertial {
                angle,
                angle_rate,
                unused,
            } => {
                d.extend(angle.to_le_bytes());
                d.extend(angle_rate.to_le_bytes());
                d.extend(unused);
            }
            Feedback::Cliff {
                right,
                central,
                left,
            } => {
                for v in [right, central, left] {
                    d.extend(v.to_le_bytes());
                }
            }
            Feedback::Current { left, right } => d.extend([*left, *right]),
            Feedback::HardwareVersion(v) | Feedback::FirmwareVersion(v) => {
                d.extend([v.patch, v.minor, v.major, 0])
            }
            Feedback::RawGyro { frame_id, samples } => {
                d.push(*frame_id);
                d.push((3 * samples.len()) as u8);
                for s in samples {
                    for v in s {
                        d.extend(v.to_le_bytes());
                    }
                }
            }
            Feedback::GpInput {
                digital,
                analog,
                unused,
            } => {
                d.extend(digital.to_le_bytes());
                for v in analog.iter().chain(unused) {
                    d.extend(v.to_le_bytes());
                }
            }
            Feedback::Udid(u) => {
                for v in u {
                    d.extend(v.to_le_bytes());
                }
            }
            Feedback::ControllerInfo { kind, p, i, d: dd } => {
                d.push(*kind);
                d.extend(p.to_le_bytes());
                d.extend(i.to_le_bytes());
                d.extend(dd.to_le_bytes());
            }
            Feedback::Unknown { data, .. } => d.extend(data),
        }
        out.push(self.id());
        out.push(d.len() as u8);
        out.extend(d);
    }
}

/// What decoding a feedback payload gave: the sub-payloads and how many were malformed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FeedbackFrame {
    pub items: Vec<Feedback>,
    pub malformed: usize,
}

impl FeedbackFrame {
    pub fn basic(&self) -> Option<&BasicSensorData> {
        self.items.iter().find_map(|f| match f {
            Feedback::BasicSensor(b) => Some(b),
            _ => None,
        })
    }

    /// (angle, angle rate) of the inertial sensor, raw.
    pub fn inertial(&self) -> Option<(i16, i16)> {
        self.items.iter().find_map(|f| match f {
            Feedback::Inertial {
                angle, angle_rate, ..
            } => Some((*angle, *angle_rate)),
            _ => None,
        })
    }
}

/// Decodes a feedback payload. Unknown ids are kept as `Unknown`; malformed known ones are
/// skipped by their length and counted.
pub fn decode_feedback(payload: &[u8]) -> FeedbackFrame {
    let (subs, err) = split_sub_payloads(payload);
    let mut f = FeedbackFrame {
        items: Vec::with_capacity(subs.len()),
        malformed: usize::from(err.is_some()),
    };
    for (id, data) in subs {
        match Feedback::decode(id, data) {
            Ok(item) => f.items.push(item),
            Err(_) => f.malformed += 1,
        }
    }
    f
}

/// Encodes sub-payloads into one frame.
pub fn encode_feedback(items: &[Feedback]) -> Vec<u8> {
    let mut p = Vec::with_capacity(96);
    for i in items {
        i.encode_into(&mut p);
    }
    super::frame::encode_frame(&p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kobuki::hex;

    /// The default 50 Hz frame of the spec (ts 0x1234, encoders 1000/65000, 16.0 V, angle 9000,
    /// rate -150, cliffs 1000/2000/3000, currents 5/7, two gyro samples, analog 100..400).
    pub(crate) fn spec_default_items() -> Vec<Feedback> {
        vec![
            Feedback::BasicSensor(BasicSensorData {
                timestamp: 0x1234,
                left_encoder: 1000,
                right_encoder: 65000,
                battery: 0xA0,
                ..BasicSensorData::default()
            }),
            Feedback::DockingIr {
                right: 0,
                central: 0,
                left: 0,
            },
            Feedback::Inertial {
                angle: 9000,
                angle_rate: -150,
                unused: [0; 3],
            },
            Feedback::Cliff {
                right: 1000,
                central: 2000,
                left: 3000,
            },
            Feedback::Current { left: 5, right: 7 },
            Feedback::RawGyro {
                frame_id: 0x0E,
                samples: vec![[10, -20, 30], [10, -20, 30]],
            },
            Feedback::GpInput {
                digital: 0,
                analog: [100, 200, 300, 400],
                unused: [0; 3],
            },
        ]
    }

    #[test]
    fn golden_default_frame() {
        let frame = hex(
            "AA 55 4D 01 0F 34 12 00 00 00 E8 03 E8 FD 00 00 00 00 A0 00 03 03 00 00 00 04 07 28 23 6A FF 00 00 00 \
             05 06 E8 03 D0 07 B8 0B 06 02 05 07 0D 0E 42 06 0A 00 EC FF 1E 00 0A 00 EC FF 1E 00 10 10 00 00 64 00 \
             C8 00 2C 01 90 01 00 00 00 00 00 00 7B",
        );
        // The spec's dump gives the gyro frame id as 0x42 and followed_len 6 after the 0E length
        // byte: `0D 0E 42 06 ...`.
        let mut items = spec_default_items();
        items[5] = Feedback::RawGyro {
            frame_id: 0x42,
            samples: vec![[10, -20, 30], [10, -20, 30]],
        };
        assert_eq!(encode_feedback(&items), frame);
        assert_eq!(frame.len(), 77 + 4);
        let decoded = decode_feedback(&frame[3..frame.len() - 1]);
        assert_eq!(decoded.malformed, 0);
        assert_eq!(decoded.items, items);
    }

    #[test]
    fn golden_version_reply() {
        let frame = hex("AA 55 1A 0A 04 04 00 01 00 0B 04 00 02 01 00 13 0C 30 FF D2 05 4D 58 36 32 22 61 25 51 3C");
        let items = vec![
            Feedback::HardwareVersion(Version {
                major: 1,
                minor: 0,
                patch: 4,
            }),
            Feedback::FirmwareVersion(Version {
                major: 1,
                minor: 2,
                patch: 0,
            }),
            Feedback::Udid([97713968, 842422349, 1361404194]),
        ];
        assert_eq!(encode_feedback(&items), frame);
        assert_eq!(decode_feedback(&frame[3..frame.len() - 1]).items, items);
        // The old 2-byte forms.
        assert_eq!(
            Version::decode(&104u16.to_le_bytes(), false),
            Version {
                major: 1,
                minor: 0,
                patch: 4
            }
        );
        assert_eq!(
            Version::decode(&10100u16.to_le_bytes(), true),
            Version {
                major: 1,
                minor: 1,
                patch: 0
            }
        );
    }

    #[test]
    fn every_feedback_round_trips_and_unknowns_are_skipped() {
        let mut items = spec_default_items();
        items.extend([
            Feedback::ControllerInfo {
                kind: 1,
                p: 100_000,
                i: 100,
                d: 2000,
            },
            Feedback::Unknown {
                id: 0x0F,
                data: vec![7; 17],
            },
            Feedback::Udid([1, 2, 3]),
            Feedback::RawGyro {
                frame_id: 255,
                samples: vec![[1, 2, 3]; 3],
            },
        ]);
        let f = encode_feedback(&items);
        let d = decode_feedback(&f[3..f.len() - 1]);
        assert_eq!(d.items, items);
        // A known id with a wrong length is skipped and counted; the rest still decodes.
        let d = decode_feedback(&[0x06, 3, 1, 2, 3, 0x06, 2, 5, 7]);
        assert_eq!(d.malformed, 1);
        assert_eq!(d.items, vec![Feedback::Current { left: 5, right: 7 }]);
    }
}
