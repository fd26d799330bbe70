//! CDR, little endian, as ROS 2 serialises a message (XCDR1, encapsulation `CDR_LE`): a 4-byte
//! encapsulation header `00 01 00 00`, then the fields in order, each primitive aligned to its
//! size counted from the end of the header; a string as a uint32 length that counts its
//! terminating NUL, its bytes and the NUL; a sequence as a uint32 count and its elements; a
//! fixed array as its elements alone.

/// The encapsulation header of little-endian CDR.
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A CDR writer: the encapsulation header, then what is written.
#[derive(Debug, Clone)]
pub struct Writer {
    buf: Vec<u8>,
}

impl Default for Writer {
    fn default() -> Self {
        Writer::new()
    }
}

impl Writer {
    pub fn new() -> Writer {
        Writer {
            buf: CDR_LE.to_vec(),
        }
    }

    /// Pads with zeros to a multiple of `n` from the end of the header.
    fn align(&mut self, n: usize) {
        while !(self.buf.len() - CDR_LE.len()).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    pub fn u8(&mut self, x: u8) {
        self.buf.push(x);
    }

    pub fn i32(&mut self, x: i32) {
        self.align(4);
        self.buf.extend_from_slice(&x.to_le_bytes());
    }

    pub fn u32(&mut self, x: u32) {
        self.align(4);
        self.buf.extend_from_slice(&x.to_le_bytes());
    }

    pub fn f64(&mut self, x: f64) {
        self.align(8);
        self.buf.extend_from_slice(&x.to_le_bytes());
    }

    /// A sequence's or a string's length. Named choice: a length beyond u32 (4 GiB) saturates;
    /// nothing the stack publishes comes near it.
    pub fn len(&mut self, n: usize) {
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    pub fn string(&mut self, s: &str) {
        self.len(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// A `uint8[]` (or `byte[]`): its count and its bytes.
    pub fn bytes(&mut self, b: &[u8]) {
        self.len(b.len());
        self.buf.extend_from_slice(b);
    }

    /// The serialised message, header included.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}
