//! A ground station for the perimeter tests (`e2e_tests::gcs`, written from the MAVLink
//! specification): it binds an address, sends one COMMAND_LONG (or the bytes of a saved one)
//! to the gateway's vehicle ports, and reports what comes back for a while.
//!
//! gcs BIND SIGNING KEYFILE TO TARGET COMMAND PARAM1 SECONDS [SAVE]
//! gcs BIND replay KEYFILE TO FILE SECONDS
//!
//! SIGNING: `signed` (with KEYFILE's passphrase), `wrong-key`, `unsigned` or `v1`; TO: the
//! vehicle ports, comma-separated; SAVE: a file to write the frame sent to (for a replay).
//! Prints `ack <sys> <command> <result>` per COMMAND_ACK, then
//! `frames <n> signed-by-key <m> other <k>` for every frame received.

use e2e_tests::gcs::{ack_of, command_long, key_of, parse, timestamp_now, Signing};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let usage = || -> ! {
        eprintln!("gcs BIND SIGNING KEYFILE TO TARGET COMMAND PARAM1 SECONDS [SAVE] | gcs BIND replay KEYFILE TO FILE SECONDS");
        std::process::exit(2)
    };
    if a.len() < 6 {
        usage();
    }
    let sock = UdpSocket::bind(&a[0]).unwrap_or_else(|e| {
        eprintln!("gcs: bind {}: {e}", a[0]);
        std::process::exit(2)
    });
    sock.set_read_timeout(Some(Duration::from_millis(50)))
        .expect("a read timeout");
    let key = key_of(&std::fs::read_to_string(&a[2]).unwrap_or_default());
    let to: Vec<SocketAddr> = a[3].split(',').filter_map(|x| x.parse().ok()).collect();
    let (frame, seconds) = if a[1] == "replay" {
        (std::fs::read(&a[4]).unwrap_or_else(|_| usage()), &a[5])
    } else {
        if a.len() < 8 {
            usage();
        }
        let target: u8 = a[4].parse().unwrap_or_else(|_| usage());
        let command: u16 = a[5].parse().unwrap_or_else(|_| usage());
        let param1: f32 = a[6].parse().unwrap_or_else(|_| usage());
        let wrong = key_of("not the lab's key");
        let signing = match a[1].as_str() {
            "signed" => Signing::Signed {
                key: &key,
                link: 1,
                ts: timestamp_now(),
            },
            "wrong-key" => Signing::Signed {
                key: &wrong,
                link: 1,
                ts: timestamp_now(),
            },
            "unsigned" => Signing::Unsigned,
            "v1" => Signing::V1,
            _ => usage(),
        };
        let f = command_long(0, target, command, param1, signing);
        if let Some(save) = a.get(8) {
            std::fs::write(save, &f).expect("the saved frame");
        }
        (f, &a[7])
    };
    for t in &to {
        let _ = sock.send_to(&frame, t);
    }
    let until = Instant::now() + Duration::from_secs_f64(seconds.parse().unwrap_or(1.0));
    let (mut frames, mut good, mut other) = (0u64, 0u64, 0u64);
    let mut buf = [0u8; 512];
    while Instant::now() < until {
        let Ok((n, _)) = sock.recv_from(&mut buf) else {
            continue;
        };
        let Some(f) = parse(&buf[..n], Some(&key)) else {
            continue;
        };
        frames += 1;
        if f.signature_ok == Some(true) {
            good += 1;
        } else {
            other += 1;
        }
        if f.msgid == 77 {
            let (c, r) = ack_of(&f);
            println!("ack {} {c} {r}", f.sys);
        }
    }
    println!("frames {frames} signed-by-key {good} other {other}");
}
