//! A ground station of the tests' own, written from the MAVLink v2 specification (framing,
//! CRC, message signing) and not from the `mavlink` crate the gateway uses: it reads the
//! gateway's frames with its own parser and checks their CRC and signature, and writes
//! COMMAND_LONGs signed with a key, with a wrong key, unsigned or as MAVLink 1 frames.

use sha2::Digest as _;

/// CRC-16/MCRF4XX, MAVLink's checksum.
pub fn x25(bytes: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in bytes {
        let mut t = b ^ (crc & 0xFF) as u8;
        t ^= t << 4;
        crc = (crc >> 8) ^ (u16::from(t) << 8) ^ (u16::from(t) << 3) ^ (u16::from(t) >> 4);
    }
    crc
}

/// CRC_EXTRA of the messages the tests read or write (from the common dialect's XML).
pub fn crc_extra(msgid: u32) -> Option<u8> {
    Some(match msgid {
        0 => 50,    // HEARTBEAT
        1 => 124,   // SYS_STATUS
        30 => 39,   // ATTITUDE
        32 => 185,  // LOCAL_POSITION_NED
        33 => 104,  // GLOBAL_POSITION_INT
        76 => 152,  // COMMAND_LONG
        77 => 143,  // COMMAND_ACK
        147 => 154, // BATTERY_STATUS
        253 => 83,  // STATUSTEXT
        _ => return None,
    })
}

/// The key of a passphrase, as QGroundControl and MAVProxy make it: its SHA-256.
pub fn key_of(passphrase: &str) -> [u8; 32] {
    sha2::Sha256::digest(passphrase.trim().as_bytes()).into()
}

/// MAVLink's signing timestamp now: 10 us units since 2015-01-01.
pub fn timestamp_now() -> u64 {
    let unix_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default()
        .as_micros() as u64;
    unix_us.saturating_sub(1_420_070_400 * 1_000_000) / 10
}

#[derive(Debug, Clone)]
pub struct Frame {
    pub sys: u8,
    pub comp: u8,
    pub msgid: u32,
    /// The payload with MAVLink v2's truncated trailing zeros put back (up to 64 bytes).
    pub payload: Vec<u8>,
    /// Signed, and the signature is `key`'s (None: unsigned).
    pub signature_ok: Option<bool>,
}

/// Parses one MAVLink v2 datagram, checking the CRC of the messages it knows and, when the
/// frame is signed, its signature with `key`.
pub fn parse(d: &[u8], key: Option<&[u8; 32]>) -> Option<Frame> {
    if d.len() < 12 || d[0] != 0xFD {
        return None;
    }
    let len = usize::from(d[1]);
    if d.len() < 12 + len {
        return None;
    }
    let msgid = u32::from(d[7]) | u32::from(d[8]) << 8 | u32::from(d[9]) << 16;
    let mut c = d[1..10 + len].to_vec();
    c.push(crc_extra(msgid)?);
    let crc = u16::from_le_bytes([d[10 + len], d[11 + len]]);
    assert_eq!(crc, x25(&c), "bad CRC on message {msgid}");
    let signed = d[2] & 1 == 1;
    let signature_ok = signed.then(|| {
        let end = 12 + len;
        d.len() >= end + 13
            && key.is_some_and(|k| {
                let mut h = sha2::Sha256::new();
                h.update(k);
                h.update(&d[..end + 7]);
                h.finalize()[..6] == d[end + 7..end + 13]
            })
    });
    let mut payload = d[10..10 + len].to_vec();
    payload.resize(64, 0);
    Some(Frame {
        sys: d[5],
        comp: d[6],
        msgid,
        payload,
        signature_ok,
    })
}

/// How a command is written.
#[derive(Debug, Clone, Copy)]
pub enum Signing<'a> {
    /// MAVLink 2, signed with the key, on link `link` at signing time `ts`.
    Signed {
        key: &'a [u8; 32],
        link: u8,
        ts: u64,
    },
    /// MAVLink 2 without a signature.
    Unsigned,
    /// MAVLink 1.
    V1,
}

/// A COMMAND_LONG from system 255, component 190 to `target` (component 1).
pub fn command_long(seq: u8, target: u8, command: u16, param1: f32, signing: Signing) -> Vec<u8> {
    let mut p = Vec::new();
    p.extend_from_slice(&param1.to_le_bytes());
    for _ in 0..6 {
        p.extend_from_slice(&0f32.to_le_bytes());
    }
    p.extend_from_slice(&command.to_le_bytes());
    p.extend_from_slice(&[target, 1, 0]);
    if let Signing::V1 = signing {
        // STX 0xFE, len, seq, sys, comp, msgid (1 byte); the full payload; CRC.
        let mut f = vec![0xFE, p.len() as u8, seq, 255, 190, 76];
        f.extend_from_slice(&p);
        let mut c = f[1..].to_vec();
        c.push(152);
        f.extend_from_slice(&x25(&c).to_le_bytes());
        return f;
    }
    while p.last() == Some(&0) {
        p.pop();
    }
    let signed = matches!(signing, Signing::Signed { .. });
    let mut f = vec![
        0xFD,
        p.len() as u8,
        u8::from(signed),
        0,
        seq,
        255,
        190,
        76,
        0,
        0,
    ];
    f.extend_from_slice(&p);
    let mut c = f[1..].to_vec();
    c.push(152);
    f.extend_from_slice(&x25(&c).to_le_bytes());
    if let Signing::Signed { key, link, ts } = signing {
        f.push(link);
        f.extend_from_slice(&ts.to_le_bytes()[..6]);
        let mut h = sha2::Sha256::new();
        h.update(key);
        h.update(&f);
        let sig = h.finalize();
        f.extend_from_slice(&sig[..6]);
    }
    f
}

/// (command, result) of a COMMAND_ACK.
pub fn ack_of(f: &Frame) -> (u16, u8) {
    (
        u16::from_le_bytes([f.payload[0], f.payload[1]]),
        f.payload[2],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_crc_is_mavlinks() {
        assert_eq!(x25(b"123456789"), 0x6F91);
    }

    #[test]
    fn a_signed_frame_parses_and_verifies_with_its_key_only() {
        let key = key_of("k");
        let f = command_long(
            3,
            1,
            400,
            0.0,
            Signing::Signed {
                key: &key,
                link: 1,
                ts: 77,
            },
        );
        assert_eq!(parse(&f, Some(&key)).unwrap().signature_ok, Some(true));
        assert_eq!(
            parse(&f, Some(&key_of("other"))).unwrap().signature_ok,
            Some(false)
        );
        let u = command_long(3, 1, 400, 0.0, Signing::Unsigned);
        assert_eq!(parse(&u, Some(&key)).unwrap().signature_ok, None);
    }
}
