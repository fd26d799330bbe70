//! Seeded inputs for robustness tests and the `fleet fuzz` bench: a small PRNG (xorshift64*) and
//! mutations of valid messages (bytes flipped, inserted, deleted, duplicated, cut), so that a
//! failure is reproducible from its seed and iteration.

/// xorshift64* (Vigna): fast and good enough for test inputs; never zero.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// A number in 0..n (0 for n = 0).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }

    pub fn bytes(&mut self, max_len: usize) -> Vec<u8> {
        let n = self.below(max_len + 1);
        (0..n).map(|_| self.next_u64() as u8).collect()
    }
}

/// Bytes that parsers are sensitive to (JSON and TOML punctuation, digits, NaN-ish words).
const INTERESTING: &[&[u8]] = &[
    b"{",
    b"}",
    b"[",
    b"]",
    b"\"",
    b",",
    b":",
    b"=",
    b"\n",
    b"-",
    b".",
    b"e",
    b"1e400",
    b"-1e400",
    b"NaN",
    b"nan",
    b"inf",
    b"null",
    b"true",
    b"18446744073709551616",
    b"-0",
    b"\\u0000",
    b"\xff",
    b"#",
];

/// One to four mutations of `valid`.
pub fn mutate(rng: &mut Rng, valid: &[u8]) -> Vec<u8> {
    let mut d = valid.to_vec();
    for _ in 0..1 + rng.below(4) {
        let at = rng.below(d.len() + 1);
        match rng.below(6) {
            0 if !d.is_empty() => {
                let i = rng.below(d.len());
                d[i] = rng.next_u64() as u8;
            }
            1 => {
                let piece = INTERESTING[rng.below(INTERESTING.len())];
                d.splice(at..at, piece.iter().copied());
            }
            2 if at < d.len() => {
                let end = (at + 1 + rng.below(8)).min(d.len());
                d.drain(at..end);
            }
            3 => d.truncate(at),
            4 if !d.is_empty() => {
                // A copy of a run of the input elsewhere (repeated fields, nested garbage).
                let from = rng.below(d.len());
                let len = (1 + rng.below(16)).min(d.len() - from);
                let run: Vec<u8> = d[from..from + len].to_vec();
                d.splice(at..at, run);
            }
            _ => {
                let extra = rng.bytes(8);
                d.splice(at..at, extra);
            }
        }
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_inputs() {
        let (mut a, mut b) = (Rng::new(7), Rng::new(7));
        let v = b"{\"a\":1}";
        for _ in 0..100 {
            assert_eq!(mutate(&mut a, v), mutate(&mut b, v));
        }
        assert_ne!(Rng::new(7).next_u64(), Rng::new(8).next_u64());
    }
}
