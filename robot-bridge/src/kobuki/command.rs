//! Host commands (host -> base), each one sub-payload: `id len data`.

use super::{DecodeError, Reader};

pub const BASE_CONTROL: u8 = 0x01;
pub const SOUND: u8 = 0x03;
pub const SOUND_SEQUENCE: u8 = 0x04;
pub const REQUEST_EXTRA: u8 = 0x09;
pub const CHANGE_FRAME: u8 = 0x0A;
pub const REQUEST_EEPROM: u8 = 0x0B;
pub const GENERAL_PURPOSE_OUTPUT: u8 = 0x0C;
pub const SET_CONTROLLER_GAIN: u8 = 0x0D;
pub const GET_CONTROLLER_GAIN: u8 = 0x0E;

/// Request Extra flags.
pub const EXTRA_HARDWARE_VERSION: u16 = 0x0001;
pub const EXTRA_FIRMWARE_VERSION: u16 = 0x0002;
pub const EXTRA_UDID: u16 = 0x0008;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Speed in mm/s, radius in mm (see `mapping`).
    BaseControl {
        speed: i16,
        radius: i16,
    },
    /// note = 1 / (f 0.00000275), duration in ms.
    Sound {
        note: u16,
        duration_ms: u8,
    },
    SoundSequence(u8),
    RequestExtra(u16),
    ChangeFrame(u8),
    RequestEeprom(u8),
    GeneralPurposeOutput(u16),
    /// kind 0 factory default, 1 user; gains x 1000.
    SetControllerGain {
        kind: u8,
        p: u32,
        i: u32,
        d: u32,
    },
    GetControllerGain,
}

impl Command {
    pub fn id(&self) -> u8 {
        match self {
            Command::BaseControl { .. } => BASE_CONTROL,
            Command::Sound { .. } => SOUND,
            Command::SoundSequence(_) => SOUND_SEQUENCE,
            Command::RequestExtra(_) => REQUEST_EXTRA,
            Command::ChangeFrame(_) => CHANGE_FRAME,
            Command::RequestEeprom(_) => REQUEST_EEPROM,
            Command::GeneralPurposeOutput(_) => GENERAL_PURPOSE_OUTPUT,
            Command::SetControllerGain { .. } => SET_CONTROLLER_GAIN,
            Command::GetControllerGain => GET_CONTROLLER_GAIN,
        }
    }

    /// Appends the sub-payload `id len data`.
    pub fn encode_into(&self, out: &mut Vec<u8>) {
        let mut d = Vec::with_capacity(13);
        match *self {
            Command::BaseControl { speed, radius } => {
                d.extend(speed.to_le_bytes());
                d.extend(radius.to_le_bytes());
            }
            Command::Sound { note, duration_ms } => {
                d.extend(note.to_le_bytes());
                d.push(duration_ms);
            }
            Command::SoundSequence(s) => d.push(s),
            Command::RequestExtra(f) => d.extend(f.to_le_bytes()),
            Command::ChangeFrame(f) | Command::RequestEeprom(f) => d.push(f),
            Command::GeneralPurposeOutput(g) => d.extend(g.to_le_bytes()),
            Command::SetControllerGain { kind, p, i, d: dd } => {
                d.push(kind);
                d.extend(p.to_le_bytes());
                d.extend(i.to_le_bytes());
                d.extend(dd.to_le_bytes());
            }
            Command::GetControllerGain => d.push(0),
        }
        out.push(self.id());
        out.push(d.len() as u8);
        out.extend(d);
    }

    /// One command as a complete frame (the official driver sends one sub-payload per frame).
    pub fn to_frame(&self) -> Vec<u8> {
        let mut p = Vec::new();
        self.encode_into(&mut p);
        super::frame::encode_frame(&p)
    }

    /// Decodes one sub-payload (the simulator's direction). `Ok(None)`: an unknown id.
    pub fn decode(id: u8, data: &[u8]) -> Result<Option<Command>, DecodeError> {
        let expected = match id {
            BASE_CONTROL => 4,
            SOUND => 3,
            SOUND_SEQUENCE | CHANGE_FRAME | REQUEST_EEPROM | GET_CONTROLLER_GAIN => 1,
            REQUEST_EXTRA | GENERAL_PURPOSE_OUTPUT => 2,
            SET_CONTROLLER_GAIN => 13,
            _ => return Ok(None),
        };
        if data.len() != expected {
            return Err(DecodeError::Length {
                id,
                len: data.len(),
                expected: expected.to_string(),
            });
        }
        let mut r = Reader::new(data);
        Ok(Some(match id {
            BASE_CONTROL => Command::BaseControl {
                speed: r.i16(),
                radius: r.i16(),
            },
            SOUND => Command::Sound {
                note: r.u16(),
                duration_ms: r.u8(),
            },
            SOUND_SEQUENCE => Command::SoundSequence(r.u8()),
            REQUEST_EXTRA => Command::RequestExtra(r.u16()),
            CHANGE_FRAME => Command::ChangeFrame(r.u8()),
            REQUEST_EEPROM => Command::RequestEeprom(r.u8()),
            GENERAL_PURPOSE_OUTPUT => Command::GeneralPurposeOutput(r.u16()),
            SET_CONTROLLER_GAIN => Command::SetControllerGain {
                kind: r.u8(),
                p: r.u32(),
                i: r.u32(),
                d: r.u32(),
            },
            _ => Command::GetControllerGain,
        }))
    }
}

/// Splits a payload into its sub-payloads `(id, data)`. A sub-payload whose length runs past the
/// end is reported as an error and ends the split.
pub fn split_sub_payloads(payload: &[u8]) -> (Vec<(u8, &[u8])>, Option<DecodeError>) {
    let mut out = Vec::new();
    let mut at = 0;
    while at < payload.len() {
        if at + 2 > payload.len() {
            return (out, Some(DecodeError::Truncated));
        }
        let (id, len) = (payload[at], usize::from(payload[at + 1]));
        let end = at + 2 + len;
        if end > payload.len() {
            return (
                out,
                Some(DecodeError::Length {
                    id,
                    len,
                    expected: format!("at most {}", payload.len() - at - 2),
                }),
            );
        }
        out.push((id, &payload[at + 2..end]));
        at = end;
    }
    (out, None)
}

/// Decodes every command of a payload; unknown ids are skipped by their length and counted.
pub fn decode_commands(payload: &[u8]) -> (Vec<Command>, usize) {
    let (subs, err) = split_sub_payloads(payload);
    let mut bad = usize::from(err.is_some());
    let mut cmds = Vec::new();
    for (id, data) in subs {
        match Command::decode(id, data) {
            Ok(Some(c)) => cmds.push(c),
            _ => bad += 1,
        }
    }
    (cmds, bad)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kobuki::hex;

    #[test]
    fn golden_command_frames() {
        let cases = [
            (
                Command::BaseControl {
                    speed: 200,
                    radius: 0,
                },
                "AA 55 06 01 04 C8 00 00 00 CB",
            ),
            (
                Command::BaseControl {
                    speed: 115,
                    radius: 1,
                },
                "AA 55 06 01 04 73 00 01 00 71",
            ),
            (
                Command::BaseControl {
                    speed: -115,
                    radius: 1,
                },
                "AA 55 06 01 04 8D FF 01 00 70",
            ),
            (
                Command::BaseControl {
                    speed: -200,
                    radius: 0,
                },
                "AA 55 06 01 04 38 FF 00 00 C4",
            ),
            (
                Command::BaseControl {
                    speed: 257,
                    radius: 400,
                },
                "AA 55 06 01 04 01 01 90 01 92",
            ),
            (
                Command::BaseControl {
                    speed: 257,
                    radius: -400,
                },
                "AA 55 06 01 04 01 01 70 FE 8D",
            ),
            (
                Command::BaseControl {
                    speed: 0,
                    radius: 0,
                },
                "AA 55 06 01 04 00 00 00 00 03",
            ),
            (Command::RequestExtra(0x000B), "AA 55 04 09 02 0B 00 04"),
            (Command::GetControllerGain, "AA 55 03 0E 01 00 0C"),
            (
                Command::SetControllerGain {
                    kind: 1,
                    p: 100_000,
                    i: 100,
                    d: 2000,
                },
                "AA 55 0F 0D 0D 01 A0 86 01 00 64 00 00 00 D0 07 00 00 9A",
            ),
            (Command::SoundSequence(0), "AA 55 03 04 01 00 06"),
            (
                Command::Sound {
                    note: 826,
                    duration_ms: 100,
                },
                "AA 55 05 03 03 3A 03 64 58",
            ),
            (
                Command::GeneralPurposeOutput(0x02F0),
                "AA 55 04 0C 02 F0 02 F8",
            ),
        ];
        for (cmd, frame) in cases {
            assert_eq!(cmd.to_frame(), hex(frame), "{cmd:?}");
            let payload = &hex(frame)[3..hex(frame).len() - 1];
            assert_eq!(decode_commands(payload), (vec![cmd], 0));
        }
    }

    #[test]
    fn every_command_round_trips() {
        let all = [
            Command::BaseControl {
                speed: -32768,
                radius: 32767,
            },
            Command::Sound {
                note: 65535,
                duration_ms: 255,
            },
            Command::SoundSequence(6),
            Command::RequestExtra(0x000B),
            Command::ChangeFrame(3),
            Command::RequestEeprom(4),
            Command::GeneralPurposeOutput(0x0F0F),
            Command::SetControllerGain {
                kind: 0,
                p: u32::MAX,
                i: 1,
                d: 7,
            },
            Command::GetControllerGain,
        ];
        let mut payload = Vec::new();
        for c in &all {
            c.encode_into(&mut payload);
        }
        assert_eq!(decode_commands(&payload), (all.to_vec(), 0));
        // Unknown ids are skipped by their length; a wrong length is refused.
        let (cmds, bad) = decode_commands(&[0x77, 2, 1, 2, 0x01, 4, 0, 0, 0, 0]);
        assert_eq!((cmds.len(), bad), (1, 1));
        assert!(Command::decode(BASE_CONTROL, &[1, 2, 3]).is_err());
    }
}
