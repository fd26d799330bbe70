//! The Rerun web viewer's page, served by the recorder: the files bundled in the `rerun` crate
//! (`re_web_viewer_server::WebViewerData`), on a `tiny_http` server as Rerun's own is, with three
//! differences that a viewer on the LAN needs:
//!
//! - a bare `/` (no `?url=`) is redirected to the page told where the live stream is, at the
//!   host name the browser used (`http://ground:9090` works, not only the printed URL);
//! - the page seeds the viewer's memory limit (Rerun's `AppOptions.memory_limit`, kept in the
//!   browser's local storage under `app`) when the browser has no state of its own: Rerun
//!   gives no URL parameter for it, and its default in a browser is 2.5 GB;
//! - a watchdog reloads the page once the viewer's heap passes four fifths of that limit
//!   (`reload_at`): at its limit the viewer's heap grew without bound.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum PageError {
    #[error("the viewer's files: {0}")]
    Data(String),
    #[error("cannot listen on {addr}: {why}")]
    Bind { addr: SocketAddr, why: String },
}

/// The page's server; it stops when `stop` is set or this is dropped.
#[derive(Debug)]
pub struct Page {
    thread: Option<std::thread::JoinHandle<()>>,
    done: Arc<AtomicBool>,
}

impl Drop for Page {
    fn drop(&mut self) {
        self.done.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Page {
    /// Serves the page at `addr`; its stream is on `grpc_port` of the host the browser used.
    pub fn serve(
        addr: SocketAddr,
        grpc_port: u16,
        viewer_memory_limit: u64,
        stop: Arc<AtomicBool>,
    ) -> Result<Page, PageError> {
        let data = viewer_data()?;
        let index: &'static [u8] =
            Box::leak(seeded_index(data.index_html(), viewer_memory_limit).into_boxed_slice());
        let server = tiny_http::Server::http(addr).map_err(|e| PageError::Bind {
            addr,
            why: e.to_string(),
        })?;
        let done = Arc::new(AtomicBool::new(false));
        let finished = done.clone();
        let fallback_host = interfaces::launch::view_host(addr);
        let open = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let thread = std::thread::Builder::new()
            .name("web-page".into())
            .spawn(move || {
                while !stop.load(Ordering::Relaxed) && !finished.load(Ordering::Relaxed) {
                    let Ok(Some(request)) = server.recv_timeout(Duration::from_millis(100)) else {
                        continue;
                    };
                    // A thread per request: a browser that reads the 40 MB wasm slowly holds
                    // up no other.
                    if open.load(Ordering::Relaxed) >= MAX_REQUESTS {
                        let _ = request.respond(tiny_http::Response::empty(503));
                        continue;
                    }
                    open.fetch_add(1, Ordering::Relaxed);
                    let (open, fallback) = (open.clone(), fallback_host.clone());
                    let spawned = std::thread::Builder::new()
                        .name("web-page-req".into())
                        .spawn(move || {
                            let host = host_of(&request).unwrap_or(fallback);
                            let answer = answer(request.url(), &host, grpc_port, index, data);
                            let _ = respond(request, answer);
                            open.fetch_sub(1, Ordering::Relaxed);
                        });
                    if spawned.is_err() {
                        tracing::debug!("web page: no thread for a request");
                    }
                }
            })
            .map_err(|e| PageError::Bind {
                addr,
                why: e.to_string(),
            })?;
        Ok(Page {
            thread: Some(thread),
            done,
        })
    }
}

/// Requests served at once; beyond, 503.
pub const MAX_REQUESTS: usize = 32;

/// The viewer's files, loaded once (they are the crate's, borrowed for the process's life).
fn viewer_data() -> Result<&'static re_web_viewer_server::WebViewerData, PageError> {
    static DATA: std::sync::OnceLock<&'static re_web_viewer_server::WebViewerData> =
        std::sync::OnceLock::new();
    if let Some(d) = DATA.get() {
        return Ok(d);
    }
    let d = re_web_viewer_server::WebViewerData::load(None)
        .map_err(|e| PageError::Data(e.to_string()))?;
    Ok(DATA.get_or_init(|| Box::leak(Box::new(d))))
}

/// What a request gets.
#[derive(Debug, PartialEq)]
pub enum Answer {
    /// 302 to this location.
    Redirect(String),
    File {
        mime: &'static str,
        bytes: &'static [u8],
    },
    NotFound,
}

/// The answer to a request for `url` (path and query) from a browser that reached the page at
/// `host`.
pub fn answer(
    url: &str,
    host: &str,
    grpc_port: u16,
    index: &'static [u8],
    data: &'static re_web_viewer_server::WebViewerData,
) -> Answer {
    let (path, query) = url.split_once('?').unwrap_or((url, ""));
    let file = |mime, bytes| Answer::File { mime, bytes };
    match path {
        "/" | "/index.html" if !query.split('&').any(|p| p.starts_with("url=")) => {
            let sep = if query.is_empty() { "" } else { "&" };
            Answer::Redirect(format!(
                "/?{query}{sep}url=rerun%2Bhttp://{host}:{grpc_port}/proxy"
            ))
        }
        "/" | "/index.html" => file("text/html", index),
        "/favicon.ico" => file("image/x-icon", data.favicon()),
        "/apple-touch-icon.png" => file("image/png", data.apple_touch_icon()),
        "/sw.js" => file("text/javascript", data.sw_js()),
        "/re_viewer.js" => file("text/javascript", data.viewer_js()),
        "/re_viewer_bg.wasm" => file("application/wasm", data.viewer_wasm()),
        "/signed-in" => file("text/html", data.signed_in_html()),
        "/signed-out" => file("text/html", data.signed_out_html()),
        _ => Answer::NotFound,
    }
}

/// The host part of the request's `Host` header, when it is a plain name or address (it goes
/// into a `Location` header and a URL: anything else is not trusted).
fn host_of(request: &tiny_http::Request) -> Option<String> {
    let value = request
        .headers()
        .iter()
        .find(|h| h.field.equiv("Host"))?
        .value
        .as_str()
        .to_owned();
    host_part(&value)
}

/// `ground:9090` → `ground`, `[::1]:9090` → `[::1]`; None for what is not a host name or an
/// address.
pub fn host_part(value: &str) -> Option<String> {
    let host = if value.starts_with('[') {
        &value[..=value.find(']')?]
    } else {
        value.split(':').next()?
    };
    let plain = host
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_' | '[' | ']' | ':'));
    (!host.is_empty() && plain).then(|| host.to_owned())
}

fn respond(request: tiny_http::Request, answer: Answer) -> std::io::Result<()> {
    let header = |k: &str, v: &str| tiny_http::Header::from_bytes(k.as_bytes(), v.as_bytes()).ok();
    match answer {
        Answer::Redirect(to) => {
            let mut r = tiny_http::Response::empty(302);
            if let Some(h) = header("Location", &to) {
                r.add_header(h);
            }
            request.respond(r)
        }
        Answer::File { mime, bytes } => {
            // Read in place: the wasm is 40 MB.
            let mut r = tiny_http::Response::new(
                tiny_http::StatusCode(200),
                Vec::new(),
                std::io::Cursor::new(bytes),
                Some(bytes.len()),
                None,
            );
            if let Some(h) = header("Content-Type", mime) {
                r.add_header(h);
            }
            // The page shows the wasm's download progress from this (it is sent chunked).
            if let Some(h) = header("rerun-final-length", &bytes.len().to_string()) {
                r.add_header(h);
            }
            request.respond(r)
        }
        Answer::NotFound => request.respond(tiny_http::Response::empty(404)),
    }
}

/// The key under which the viewer keeps its state in the browser (eframe's `APP_KEY`).
pub const APP_STATE_KEY: &str = "app";

/// The viewer's state that sets only its memory limit (RON, as Rerun stores it: every other
/// field keeps its default).
pub fn memory_state(limit: u64) -> String {
    format!("(app_options:(memory_limit:Some({limit})))")
}

/// The viewer's heap (its wasm memory) at which the page reloads itself: four fifths of the
/// viewer's memory limit as the recorder seeds it (a limit set in the browser is not read),
/// at least 256 MiB (under it, a page that had just started would reload) and at most 3 GiB
/// (a wasm32 heap ends at 4 GiB). The viewer's own answer at its limit is to drop its oldest data, but measured
/// here it freed nothing ("GC result: -1.9 KiB") while its heap ran from 1 to 4 GiB in a
/// minute, and a wasm heap is never given back: a reload is. The viewer counts more than its
/// heap (it reached its limit of 1 GiB with a heap under 819 MiB), so the reload comes soon
/// after the viewer reaches its limit rather than before. The reloaded page joins the stream
/// again as a late viewer does (`views`: the history and the newest state of every entity),
/// and with the served layout.
pub fn reload_at(limit: u64) -> u64 {
    (limit / 5 * 4).clamp(256 << 20, 3 << 30)
}

/// `index.html` with a first script that seeds the viewer's memory limit when the browser has
/// no viewer state for this page yet (a user's own Settings are left alone), and a watchdog
/// after the viewer's loader that reloads the page once the viewer's heap passes
/// `reload_at(limit)`. The loader (`wasm_bindgen`, a global of `re_viewer.js`) resolves to the
/// module's exports, its memory among them; the watchdog wraps it to keep that memory.
pub fn seeded_index(index: &[u8], limit: u64) -> Vec<u8> {
    let script = format!(
        "<script>try{{if(localStorage.getItem(\"{APP_STATE_KEY}\")===null){{localStorage.setItem(\"{APP_STATE_KEY}\",\"{}\");}}}}catch(e){{}}</script>",
        memory_state(limit)
    );
    let watchdog = format!(
        "<script>(function(){{if(typeof wasm_bindgen!==\"function\")return;const init=wasm_bindgen;\
wasm_bindgen=Object.assign(function(arg){{return init(arg).then(function(wasm){{\
const memory=wasm&&wasm.memory;if(memory){{setInterval(function(){{\
if(memory.buffer.byteLength>{max}){{console.warn(\"adrfc: the viewer's heap passed {max} bytes: reloading\");location.reload();}}\
}},{WATCHDOG_MS});}}return wasm;}});}},init);}})();</script>",
        max = reload_at(limit)
    );
    let mut text = String::from_utf8_lossy(index).into_owned();
    if let Some(i) = text.find(VIEWER_LOADER) {
        text.insert_str(i + VIEWER_LOADER.len(), &watchdog);
    }
    match text.find("<head>") {
        Some(i) => {
            let at = i + "<head>".len();
            format!("{}{script}{}", &text[..at], &text[at..]).into_bytes()
        }
        None => format!("{script}{text}").into_bytes(),
    }
}

/// The tag of the viewer's loader in Rerun's `index.html`, after which the watchdog goes.
const VIEWER_LOADER: &str = "<script src=\"re_viewer.js\"></script>";

/// How often the watchdog looks at the viewer's heap.
const WATCHDOG_MS: u32 = 2000;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bare_page_is_sent_to_the_stream_at_the_name_the_browser_used() {
        let data = viewer_data().unwrap();
        let index: &'static [u8] =
            Box::leak(seeded_index(data.index_html(), 1 << 30).into_boxed_slice());
        assert_eq!(
            answer("/", "ground", 9876, index, data),
            Answer::Redirect("/?url=rerun%2Bhttp://ground:9876/proxy".into())
        );
        assert_eq!(
            answer("/?renderer=webgl", "10.0.0.2", 9000, index, data),
            Answer::Redirect("/?renderer=webgl&url=rerun%2Bhttp://10.0.0.2:9000/proxy".into())
        );
        let Answer::File { mime, bytes } = answer(
            "/?url=rerun%2Bhttp://ground:9876/proxy",
            "ground",
            9876,
            index,
            data,
        ) else {
            panic!("the page");
        };
        assert_eq!(mime, "text/html");
        let page = String::from_utf8_lossy(bytes);
        assert!(page.contains("(app_options:(memory_limit:Some(1073741824)))"));
        // Seeded before the viewer's own scripts run.
        assert!(page.find("localStorage.setItem").unwrap() < page.find("re_viewer.js").unwrap());
        // The watchdog wraps the loader once it is defined, before the page calls it, and
        // reloads past four fifths of the limit.
        let watchdog = page
            .find("wasm_bindgen=Object.assign")
            .expect("the watchdog");
        assert!(page.find(VIEWER_LOADER).unwrap() < watchdog);
        assert!(watchdog < page.find("wasm_bindgen(res)").unwrap());
        assert!(page.contains("memory.buffer.byteLength>858993456"));
        assert_eq!(reload_at(64 << 20), 256 << 20);
        assert_eq!(reload_at(8 << 30), 3 << 30);
        assert!(matches!(
            answer("/re_viewer_bg.wasm", "x", 1, index, data),
            Answer::File { mime: "application/wasm", bytes } if bytes.starts_with(b"\0asm")
        ));
        assert_eq!(
            answer("/../etc/passwd", "x", 1, index, data),
            Answer::NotFound
        );
    }

    #[test]
    fn only_plain_hosts_are_trusted() {
        assert_eq!(host_part("ground:9090").as_deref(), Some("ground"));
        assert_eq!(host_part("ground").as_deref(), Some("ground"));
        assert_eq!(host_part("[::1]:9090").as_deref(), Some("[::1]"));
        assert_eq!(host_part("10.0.0.2:80").as_deref(), Some("10.0.0.2"));
        assert_eq!(host_part("evil\r\nX: y"), None);
        assert_eq!(host_part("a/b"), None);
        assert_eq!(host_part(""), None);
        assert_eq!(host_part("[::1"), None);
    }
}
