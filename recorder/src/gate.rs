//! The web view's stream gate: the address browsers reach the gRPC stream at, in front of
//! Rerun's server on loopback. Rerun's server also takes writes (`WriteMessages`,
//! `WriteTable`) from anyone who reaches it, and shows what they write to every viewer, and
//! keeps a blueprint they send forever. The gate lets through only the two reads the page
//! makes, one request per connection, and refuses the rest with 403: the view stays
//! read-only.
//!
//! The page speaks gRPC-web over HTTP/1.1, so the gate reads the request's head, checks its
//! method and path, and then copies bytes: the request (head with `Connection: close`, and
//! its `Content-Length` of body) up, the response down, until either side closes. Nothing
//! after the first request's body is forwarded, so a second request on the connection cannot
//! slip through. A native viewer (HTTP/2) is refused: native viewers use `--rerun-connect`.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// The reads the page makes of Rerun's message proxy.
pub const ALLOWED: [&str; 2] = [
    "/rerun.sdk_comms.v1alpha1.MessageProxyService/ReadMessages",
    "/rerun.sdk_comms.v1alpha1.MessageProxyService/ReadTables",
];

/// At most this many connections at once (each viewer holds one while it watches).
pub const MAX_CONNECTIONS: usize = 64;

/// The longest request head read (bytes), and how long a client may take to send it.
const MAX_HEAD: usize = 16 << 10;
const HEAD_TIMEOUT: Duration = Duration::from_secs(10);
/// A request body (a read request is a few bytes).
const MAX_BODY: usize = 64 << 10;

#[derive(Debug, thiserror::Error)]
pub enum GateError {
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
}

/// What the gate does with a request head.
#[derive(Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Forward it: the head to send up (with `Connection: close`) and the body's length.
    Forward {
        head: Vec<u8>,
        body: usize,
    },
    Refuse,
}

/// The verdict on a request head (the bytes up to and with its blank line).
pub fn judge(head: &[u8]) -> Verdict {
    let Ok(text) = std::str::from_utf8(head) else {
        return Verdict::Refuse;
    };
    let mut lines = text.split("\r\n");
    let mut first = lines.next().unwrap_or("").split(' ');
    let (method, path, version) = (first.next(), first.next(), first.next());
    let allowed_path = path.is_some_and(|p| ALLOWED.contains(&p.split('?').next().unwrap_or("")));
    if !(matches!(method, Some("POST" | "OPTIONS")) && allowed_path && version == Some("HTTP/1.1"))
    {
        return Verdict::Refuse;
    }
    let mut out = format!(
        "{} {} HTTP/1.1\r\n",
        method.unwrap_or(""),
        path.unwrap_or("")
    );
    let mut body = 0usize;
    for line in lines.filter(|l| !l.is_empty()) {
        let Some((name, value)) = line.split_once(':') else {
            return Verdict::Refuse;
        };
        let lower = name.trim().to_ascii_lowercase();
        match lower.as_str() {
            "connection" | "keep-alive" | "upgrade" => continue,
            // A body of unknown length would leave the end of the request to the client.
            "transfer-encoding" => return Verdict::Refuse,
            "content-length" => match value.trim().parse::<usize>() {
                Ok(n) if n <= MAX_BODY => body = n,
                _ => return Verdict::Refuse,
            },
            _ => {}
        }
        out.push_str(line);
        out.push_str("\r\n");
    }
    out.push_str("Connection: close\r\n\r\n");
    Verdict::Forward {
        head: out.into_bytes(),
        body,
    }
}

/// The gate's listener; it stops when `stop` is set or this is dropped.
#[derive(Debug)]
pub struct Gate {
    thread: Option<std::thread::JoinHandle<()>>,
    done: Arc<AtomicBool>,
    /// Requests refused so far.
    pub refused: Arc<AtomicUsize>,
}

impl Drop for Gate {
    fn drop(&mut self) {
        self.done.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Gate {
    /// Listens on `addr` and lets the allowed reads through to `upstream`.
    pub fn serve(
        addr: SocketAddr,
        upstream: SocketAddr,
        stop: Arc<AtomicBool>,
    ) -> Result<Gate, GateError> {
        let listener =
            TcpListener::bind(addr).map_err(|source| GateError::Bind { addr, source })?;
        listener
            .set_nonblocking(true)
            .map_err(|source| GateError::Bind { addr, source })?;
        let done = Arc::new(AtomicBool::new(false));
        let refused = Arc::new(AtomicUsize::new(0));
        let (finished, refusals) = (done.clone(), refused.clone());
        let open = Arc::new(AtomicUsize::new(0));
        let thread = std::thread::Builder::new()
            .name("web-gate".into())
            .spawn(move || {
                while !stop.load(Ordering::Relaxed) && !finished.load(Ordering::Relaxed) {
                    match listener.accept() {
                        Ok((client, _)) => {
                            if open.load(Ordering::Relaxed) >= MAX_CONNECTIONS {
                                refusals.fetch_add(1, Ordering::Relaxed);
                                continue;
                            }
                            open.fetch_add(1, Ordering::Relaxed);
                            let (open, counted) = (open.clone(), refusals.clone());
                            let spawned = std::thread::Builder::new()
                                .name("web-gate-conn".into())
                                .spawn(move || {
                                    pass(client, upstream, &counted);
                                    open.fetch_sub(1, Ordering::Relaxed);
                                });
                            if spawned.is_err() {
                                refusals.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                            std::thread::sleep(Duration::from_millis(50));
                        }
                        Err(_) => std::thread::sleep(Duration::from_millis(50)),
                    }
                }
            })
            .map_err(|source| GateError::Bind { addr, source })?;
        Ok(Gate {
            thread: Some(thread),
            done,
            refused,
        })
    }
}

/// One connection: its first request judged, and if allowed, passed up and its response
/// down; a refusal is counted in `refused` (before it is answered).
fn pass(mut client: TcpStream, upstream: SocketAddr, refused: &AtomicUsize) {
    let _ = client.set_nonblocking(false);
    let _ = client.set_read_timeout(Some(HEAD_TIMEOUT));
    let Some((head, rest)) = read_head(&mut client) else {
        refused.fetch_add(1, Ordering::Relaxed);
        return;
    };
    let Verdict::Forward { head, body } = judge(&head) else {
        refused.fetch_add(1, Ordering::Relaxed);
        let _ = client
            .write_all(b"HTTP/1.1 403 Forbidden\r\nContent-Length: 0\r\nConnection: close\r\n\r\n");
        return;
    };
    let mut request = head;
    let mut got = rest;
    while got.len() < body {
        let mut buf = [0u8; 4096];
        match client.read(&mut buf) {
            Ok(0) | Err(_) => return,
            Ok(n) => got.extend_from_slice(&buf[..n]),
        }
    }
    got.truncate(body);
    request.extend_from_slice(&got);
    let Ok(mut up) = TcpStream::connect_timeout(&upstream, Duration::from_secs(5)) else {
        let _ = client.write_all(
            b"HTTP/1.1 502 Bad Gateway\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
        );
        return;
    };
    if up.write_all(&request).is_err() {
        return;
    }
    // The response, as long as it lasts (a live stream lasts until either side leaves).
    let _ = client.set_read_timeout(None);
    let mut buf = vec![0u8; 64 << 10];
    loop {
        match up.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => {
                if client.write_all(&buf[..n]).is_err() {
                    break;
                }
            }
        }
    }
    let _ = up.shutdown(std::net::Shutdown::Both);
    let _ = client.shutdown(std::net::Shutdown::Both);
}

/// The request head (to its blank line) and what came after it; None for a head too long,
/// too slow or cut short.
fn read_head(client: &mut TcpStream) -> Option<(Vec<u8>, Vec<u8>)> {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 2048];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            return Some((buf, rest));
        }
        if buf.len() > MAX_HEAD {
            return None;
        }
        match client.read(&mut chunk) {
            Ok(0) | Err(_) => return None,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_pages_reads_pass() {
        let read = format!(
            "POST {} HTTP/1.1\r\nHost: ground:9876\r\nConnection: keep-alive\r\ncontent-type: application/grpc-web+proto\r\nContent-Length: 5\r\n\r\n",
            ALLOWED[0]
        );
        let Verdict::Forward { head, body } = judge(read.as_bytes()) else {
            panic!("a read is refused");
        };
        let head = String::from_utf8(head).unwrap();
        assert_eq!(body, 5);
        assert!(head.starts_with(&format!("POST {} HTTP/1.1\r\n", ALLOWED[0])));
        assert!(head.ends_with("Connection: close\r\n\r\n"), "{head}");
        assert!(!head.contains("keep-alive"), "{head}");
        assert!(head.contains("content-type: application/grpc-web+proto\r\n"));
        let preflight = format!(
            "OPTIONS {} HTTP/1.1\r\nOrigin: http://ground:9090\r\n\r\n",
            ALLOWED[1]
        );
        assert!(matches!(
            judge(preflight.as_bytes()),
            Verdict::Forward { body: 0, .. }
        ));
        for refused in [
            "POST /rerun.sdk_comms.v1alpha1.MessageProxyService/WriteMessages HTTP/1.1\r\nContent-Length: 5\r\n\r\n".to_owned(),
            "POST /rerun.sdk_comms.v1alpha1.MessageProxyService/WriteTable HTTP/1.1\r\n\r\n".to_owned(),
            format!("GET {} HTTP/1.1\r\n\r\n", ALLOWED[0]),
            "PRI * HTTP/2.0\r\n\r\n".to_owned(),
            format!("POST {} HTTP/1.1\r\nTransfer-Encoding: chunked\r\n\r\n", ALLOWED[0]),
            format!("POST {} HTTP/1.1\r\nContent-Length: 99999999\r\n\r\n", ALLOWED[0]),
            format!("POST {} HTTP/1.1\r\nbroken header\r\n\r\n", ALLOWED[0]),
            format!("POST {}/../WriteMessages HTTP/1.1\r\n\r\n", ALLOWED[0]),
        ] {
            assert_eq!(judge(refused.as_bytes()), Verdict::Refuse, "{refused}");
        }
        assert_eq!(judge(b"\xff\xfe"), Verdict::Refuse);
    }

    /// A fake upstream that answers one request and records what it was sent.
    fn upstream() -> (SocketAddr, std::thread::JoinHandle<Vec<u8>>) {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let at = l.local_addr().unwrap();
        let t = std::thread::spawn(move || {
            let (mut s, _) = l.accept().unwrap();
            s.set_read_timeout(Some(Duration::from_millis(500)))
                .unwrap();
            let mut got = Vec::new();
            let mut buf = [0u8; 4096];
            while let Ok(n) = s.read(&mut buf) {
                if n == 0 {
                    break;
                }
                got.extend_from_slice(&buf[..n]);
            }
            s.write_all(b"HTTP/1.1 200 OK\r\nconnection: close\r\n\r\nstream")
                .unwrap();
            got
        });
        (at, t)
    }

    #[test]
    fn a_read_is_passed_through_once_and_a_write_is_refused() {
        let (up, seen) = upstream();
        let stop = Arc::new(AtomicBool::new(false));
        let addr: SocketAddr = {
            let l = TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap()
        };
        let gate = Gate::serve(addr, up, stop.clone()).unwrap();
        // A read with its body, and a write pipelined after it on the same connection.
        let mut c = TcpStream::connect(addr).unwrap();
        let read = format!(
            "POST {} HTTP/1.1\r\nContent-Length: 5\r\n\r\nhello",
            ALLOWED[0]
        );
        let write = "POST /rerun.sdk_comms.v1alpha1.MessageProxyService/WriteMessages HTTP/1.1\r\nContent-Length: 3\r\n\r\nbad";
        c.write_all(format!("{read}{write}").as_bytes()).unwrap();
        let mut answer = String::new();
        c.read_to_string(&mut answer).unwrap();
        assert!(answer.ends_with("stream"), "{answer}");
        let sent = String::from_utf8(seen.join().unwrap()).unwrap();
        assert!(sent.ends_with("Connection: close\r\n\r\nhello"), "{sent:?}");
        assert!(!sent.contains("WriteMessages"), "{sent:?}");
        // A write alone: 403, and nothing goes up.
        let mut c = TcpStream::connect(addr).unwrap();
        c.write_all(write.as_bytes()).unwrap();
        let mut answer = String::new();
        c.read_to_string(&mut answer).unwrap();
        assert!(answer.starts_with("HTTP/1.1 403"), "{answer}");
        assert!(gate.refused.load(Ordering::Relaxed) >= 1);
        stop.store(true, Ordering::Relaxed);
    }
}
