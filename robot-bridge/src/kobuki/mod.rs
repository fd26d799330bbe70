//! The Kobuki (TurtleBot 2 base) serial protocol, sans-IO: frames, host commands, feedback
//! sub-payloads, the (v, w) <-> (speed, radius) mapping and odometry. Bytes in, values out, and
//! back; nothing here touches a port or a clock, and no input makes it panic.

pub mod command;
pub mod feedback;
pub mod frame;
pub mod mapping;
pub mod odometry;

/// Why a sub-payload could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("sub-payload {id:#04x}: length {len}, expected {expected}")]
    Length {
        id: u8,
        len: usize,
        expected: String,
    },
    #[error("sub-payload header cut short")]
    Truncated,
}

/// Little-endian reader over a byte slice that never panics.
pub(crate) struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(b: &'a [u8]) -> Self {
        Reader { b, at: 0 }
    }
    pub(crate) fn u8(&mut self) -> u8 {
        let v = self.b.get(self.at).copied().unwrap_or(0);
        self.at += 1;
        v
    }
    pub(crate) fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }
    pub(crate) fn i16(&mut self) -> i16 {
        self.u16() as i16
    }
    pub(crate) fn u32(&mut self) -> u32 {
        u32::from_le_bytes([self.u8(), self.u8(), self.u8(), self.u8()])
    }
}

/// Parses a spec-style byte vector ("AA 55 06 ...") for the golden tests.
#[cfg(test)]
pub(crate) fn hex(s: &str) -> Vec<u8> {
    s.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).unwrap_or(0))
        .collect()
}
