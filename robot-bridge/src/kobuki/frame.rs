//! Framing: `AA 55 len payload checksum`, checksum = XOR of the length byte and the payload.
//! The streaming decoder takes bytes in any chunking, resynchronises on the next header, and
//! counts what it drops.

pub const HEADER: [u8; 2] = [0xAA, 0x55];

/// XOR of the length byte and every payload byte.
pub fn checksum(len: u8, payload: &[u8]) -> u8 {
    payload.iter().fold(len, |c, b| c ^ b)
}

/// Wraps a payload (at most 255 bytes; longer payloads are cut, which callers avoid) in a frame.
pub fn encode_frame(payload: &[u8]) -> Vec<u8> {
    let payload = &payload[..payload.len().min(255)];
    let len = payload.len() as u8;
    let mut out = Vec::with_capacity(payload.len() + 4);
    out.extend_from_slice(&HEADER);
    out.push(len);
    out.extend_from_slice(payload);
    out.push(checksum(len, payload));
    out
}

/// Counters of a decoder.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    pub frames: u64,
    pub bad_checksums: u64,
    /// Bytes skipped while hunting for a header, including the bytes of rejected frames.
    pub dropped_bytes: u64,
}

/// Streaming frame decoder.
///
/// Unlike the official driver, which drops a frame that fails its checksum whole, this decoder
/// rescans a rejected frame's bytes (from the byte after its header) for the next header, so a
/// truncated frame followed by a good one loses only the truncated one.
#[derive(Debug, Default)]
pub struct FrameDecoder {
    buf: Vec<u8>,
    stats: DecoderStats,
}

impl FrameDecoder {
    pub fn new() -> FrameDecoder {
        FrameDecoder::default()
    }

    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Bytes held for a frame not complete yet.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// Feeds bytes; calls `on_payload` for every complete frame with a valid checksum.
    pub fn push(&mut self, bytes: &[u8], mut on_payload: impl FnMut(&[u8])) {
        self.buf.extend_from_slice(bytes);
        let mut start = 0;
        loop {
            // Hunt for the header.
            let rest = &self.buf[start..];
            let Some(h) = rest.windows(2).position(|w| w == HEADER) else {
                // Keep a trailing AA: it may be the first half of a header.
                let keep = usize::from(rest.last() == Some(&HEADER[0]));
                self.stats.dropped_bytes += (rest.len() - keep) as u64;
                start = self.buf.len() - keep;
                break;
            };
            self.stats.dropped_bytes += h as u64;
            let at = start + h;
            let Some(&len) = self.buf.get(at + 2) else {
                start = at;
                break;
            };
            let end = at + 3 + usize::from(len) + 1;
            if self.buf.len() < end {
                start = at;
                break;
            }
            let payload = &self.buf[at + 3..end - 1];
            if checksum(len, payload) == self.buf[end - 1] {
                self.stats.frames += 1;
                on_payload(payload);
                start = end;
            } else {
                self.stats.bad_checksums += 1;
                // Drop the header's first byte and rescan the rest.
                self.stats.dropped_bytes += 1;
                start = at + 1;
            }
        }
        self.buf.drain(..start);
    }

    /// Convenience: all payloads of a chunk, owned.
    pub fn push_collect(&mut self, bytes: &[u8]) -> Vec<Vec<u8>> {
        let mut v = Vec::new();
        self.push(bytes, |p| v.push(p.to_vec()));
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stack's PRNG, for the property tests.
    pub(crate) struct Rng(interfaces::rng::SplitMix64);
    impl Rng {
        pub fn new(seed: u64) -> Rng {
            Rng(interfaces::rng::SplitMix64::new(seed))
        }
        pub fn next(&mut self) -> u64 {
            self.0.next_u64()
        }
        pub fn below(&mut self, n: usize) -> usize {
            self.0.below(n.max(1))
        }
    }

    #[test]
    fn golden_checksum_from_the_spec() {
        // 7(c): Basic Sensor Data only.
        let frame = [
            0xAA, 0x55, 0x11, 0x01, 0x0F, 0x34, 0x12, 0x01, 0x00, 0x00, 0xE8, 0x03, 0xE8, 0xFD,
            0x10, 0xF0, 0x00, 0x00, 0xA0, 0x00, 0x86,
        ];
        assert_eq!(encode_frame(&frame[3..20]), frame.to_vec());
        assert_eq!(frame[2..].iter().fold(0, |a, b| a ^ b), 0);
        let mut d = FrameDecoder::new();
        assert_eq!(d.push_collect(&frame), vec![frame[3..20].to_vec()]);
    }

    fn stream(rng: &mut Rng, n: usize) -> (Vec<u8>, Vec<Vec<u8>>) {
        let mut bytes = Vec::new();
        let mut payloads = Vec::new();
        for _ in 0..n {
            let len = 1 + rng.below(80);
            let p: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
            bytes.extend(encode_frame(&p));
            payloads.push(p);
        }
        (bytes, payloads)
    }

    #[test]
    fn every_chunking_gives_the_same_frames() {
        let mut rng = Rng::new(0x9E3779B97F4A7C15);
        let (bytes, payloads) = stream(&mut rng, 40);
        for chunk in [1, 2, 3, 5, 7, 16, 77, 1000] {
            let mut d = FrameDecoder::new();
            let got: Vec<Vec<u8>> = bytes
                .chunks(chunk)
                .flat_map(|c| d.push_collect(c))
                .collect();
            assert_eq!(got, payloads, "chunk size {chunk}");
            assert_eq!(d.stats().bad_checksums, 0);
        }
        for _ in 0..200 {
            let mut d = FrameDecoder::new();
            let mut got = Vec::new();
            let mut at = 0;
            while at < bytes.len() {
                let n = 1 + rng.below(50);
                let end = (at + n).min(bytes.len());
                got.extend(d.push_collect(&bytes[at..end]));
                at = end;
            }
            assert_eq!(got, payloads);
        }
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut rng = Rng::new(12345);
        for _ in 0..2000 {
            let n = rng.below(300);
            let bytes: Vec<u8> = (0..n)
                .map(|_| {
                    if rng.below(8) == 0 {
                        0xAA
                    } else if rng.below(8) == 0 {
                        0x55
                    } else {
                        rng.next() as u8
                    }
                })
                .collect();
            let mut d = FrameDecoder::new();
            let got = d.push_collect(&bytes);
            // Whatever comes out was a well-formed frame somewhere in the input.
            for p in &got {
                let f = encode_frame(p);
                assert!(bytes.windows(f.len()).any(|w| w == f.as_slice()));
            }
            let s = d.stats();
            assert!(
                s.dropped_bytes as usize + got.iter().map(|p| p.len() + 4).sum::<usize>()
                    <= bytes.len()
            );
        }
    }

    #[test]
    fn corruption_loses_only_the_damaged_frames() {
        let mut rng = Rng::new(777);
        for _ in 0..300 {
            let (mut bytes, payloads) = stream(&mut rng, 12);
            // Corrupt one byte inside frame `victim` (not its header, so the others stay framed).
            let victim = rng.below(payloads.len());
            let start: usize = payloads[..victim].iter().map(|p| p.len() + 4).sum();
            let flen = payloads[victim].len() + 4;
            let pos = start + 3 + rng.below(flen - 3);
            bytes[pos] ^= 1 + (rng.next() as u8 % 255);
            let mut d = FrameDecoder::new();
            let got = d.push_collect(&bytes);
            let expected: Vec<Vec<u8>> = payloads
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != victim)
                .map(|(_, p)| p.clone())
                .collect();
            // A changed length byte can, rarely, still frame a valid-looking message; every good
            // frame must come through in order all the same.
            let mut it = got.iter();
            for e in &expected {
                assert!(it.any(|g| g == e), "lost an undamaged frame");
            }
        }
    }

    #[test]
    fn a_truncated_frame_does_not_take_the_next_one_with_it() {
        let a = encode_frame(&[1, 2, 3, 4, 5, 6, 7, 8]);
        let b = encode_frame(&[9, 9, 9]);
        let mut bytes = a[..6].to_vec(); // cut short
        bytes.extend(&b);
        let mut d = FrameDecoder::new();
        let got = d.push_collect(&bytes);
        assert_eq!(got, vec![vec![9, 9, 9]]);
        assert_eq!(d.stats().bad_checksums, 1);
    }
}
