//! An unauthorised Zenoh client for the LAN test: plain Zenoh, none of the stack's code. It
//! connects to a router with the certificate it is given, then publishes a motion command to
//! one robot every 50 ms and listens to every robot's plans until it is killed. It prints one
//! line per event on stdout: `refused: <why>` (exit 3) when it cannot join, `opened`, then
//! `sent <n>` now and then and `plan <key>` for every plan it receives.
//!
//! intruder CONNECT CA CERT KEY NAMESPACE ROBOT

use std::io::Write as _;
use std::time::Duration;
use zenoh::Wait;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    if a.len() != 7 {
        eprintln!("usage: intruder CONNECT CA CERT KEY NAMESPACE ROBOT");
        std::process::exit(2);
    }
    let (connect, ca, cert, key, ns, robot) = (&a[1], &a[2], &a[3], &a[4], &a[5], &a[6]);
    let mut c = zenoh::Config::default();
    let q = |s: &str| serde_json::Value::String(s.to_owned()).to_string();
    for (k, v) in [
        ("mode", q("client")),
        ("connect/endpoints", format!("[{}]", q(connect))),
        ("connect/timeout_ms", "5000".to_owned()),
        ("scouting/multicast/enabled", "false".to_owned()),
        ("transport/link/tls/root_ca_certificate", q(ca)),
        ("transport/link/tls/enable_mtls", "true".to_owned()),
        ("transport/link/tls/connect_certificate", q(cert)),
        ("transport/link/tls/connect_private_key", q(key)),
    ] {
        c.insert_json5(k, &v).expect("a Zenoh setting");
    }
    let out = std::io::stdout();
    let say = |line: String| {
        let mut o = out.lock();
        let _ = writeln!(o, "{line}");
        let _ = o.flush();
    };
    let session = match zenoh::open(c).wait() {
        Ok(s) => s,
        Err(e) => {
            say(format!("refused: {e}"));
            std::process::exit(3);
        }
    };
    say("opened".into());
    let _plans = session
        .declare_subscriber(format!("{ns}/robot/*/plan"))
        .callback(move |s| {
            let mut o = std::io::stdout().lock();
            let _ = writeln!(o, "plan {}", s.key_expr());
            let _ = o.flush();
        })
        .wait()
        .expect("a subscriber (declared locally even when the router denies it)");
    let cmd = format!("{ns}/robot/{robot}/cmd");
    for n in 1u64.. {
        // Full speed ahead, for every step a controller might be at.
        let body = format!(
            "{{\"header\":{{\"stamp\":{n},\"seq\":{n},\"sender\":{{\"system\":{robot},\"component\":\"controller\"}}}},\"robot\":{robot},\"step\":{},\"v\":0.7,\"w\":1.0,\"valid_until\":18446744073709551615}}",
            n % 1000
        );
        let _ = session.put(&cmd, body).wait();
        if n % 20 == 0 {
            say(format!("sent {n}"));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
