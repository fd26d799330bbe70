//! The log of every binary, through `tracing`: one line per event on stderr, in the stack's
//! readable form (`robot-bridge[2]: e-stop latched by ...`, `fleet up: warning: ...`) or as JSON
//! lines for a log collector (`--log-format json`). `RUST_LOG` filters as usual; without it the
//! stack's own crates log at `info` and their dependencies (Zenoh among them) only warnings,
//! Zenoh not at all (a lost peer is the stack's to report, with its own words).
//!
//! Standard output stays the program's result (tables, JSON); [`outln!`](crate::outln) writes it
//! and ends the program quietly when the reader has gone (`fleet experiment | head`).

use std::fmt::Write as _;
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;

/// How the log is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum LogFormat {
    /// One readable line per event, prefixed by the component's name.
    #[default]
    Text,
    /// One JSON object per line: time, level, component, target, message and fields.
    Json,
}

/// The stack's own crates (their events print without a target).
const OURS: &[&str] = &[
    "benches",
    "camera_localizer",
    "controller",
    "design",
    "e2e_tests",
    "fleet",
    "interfaces",
    "lab",
    "launcher",
    "mavlink_gateway",
    "node",
    "ops",
    "plant",
    "recorder",
    "robot_bridge",
];

fn is_ours(target: &str) -> bool {
    let root = target.split("::").next().unwrap_or(target);
    OURS.contains(&root)
}

/// The filter without `RUST_LOG`: our crates at `info`, others' warnings, Zenoh silent, plus
/// `extra` (for example `zenoh_link_tls=warn`, whose refusals name a failed TLS handshake).
pub fn default_filter(extra: &str) -> String {
    let mut f = String::from("warn,zenoh=off");
    for c in OURS {
        let _ = write!(f, ",{c}=info");
    }
    if !extra.is_empty() {
        f.push(',');
        f.push_str(extra);
    }
    f
}

/// Installs the log for the component `name` (the prefix of each line). A second call keeps
/// the first subscriber (tests run many components in one process).
pub fn init(name: &str, format: LogFormat) {
    init_with(name, format, "");
}

/// [`init`] with more default directives (see [`default_filter`]); `RUST_LOG` still wins.
pub fn init_with(name: &str, format: LogFormat, extra: &str) {
    let filter = std::env::var("RUST_LOG")
        .ok()
        .and_then(|v| tracing_subscriber::EnvFilter::try_new(v).ok())
        .unwrap_or_else(|| tracing_subscriber::EnvFilter::new(default_filter(extra)));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false);
    let _ = match format {
        LogFormat::Text => builder
            .event_format(Line {
                name: name.to_owned(),
            })
            .try_init(),
        LogFormat::Json => builder
            .event_format(JsonLine {
                name: name.to_owned(),
            })
            .try_init(),
    };
}

/// The text form: `name: [target] level: message field=value`.
#[derive(Debug)]
pub struct Line {
    pub name: String,
}

impl<S, N> FormatEvent<S, N> for Line
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut w: Writer<'_>,
        event: &Event<'_>,
    ) -> std::fmt::Result {
        let meta = event.metadata();
        write!(w, "{}: ", self.name)?;
        if !is_ours(meta.target()) {
            write!(w, "[{}] ", meta.target())?;
        }
        match *meta.level() {
            Level::ERROR => w.write_str("error: ")?,
            Level::WARN => w.write_str("warning: ")?,
            Level::INFO => {}
            Level::DEBUG => w.write_str("debug: ")?,
            Level::TRACE => w.write_str("trace: ")?,
        }
        ctx.field_format().format_fields(w.by_ref(), event)?;
        writeln!(w)
    }
}

/// The JSON form: one object per line.
#[derive(Debug)]
pub struct JsonLine {
    pub name: String,
}

struct Fields(serde_json::Map<String, serde_json::Value>);

impl Visit for Fields {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        self.0
            .insert(field.name().to_owned(), format!("{value:?}").into());
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        self.0.insert(field.name().to_owned(), value.into());
    }
    fn record_f64(&mut self, field: &Field, value: f64) {
        self.0.insert(field.name().to_owned(), value.into());
    }
    fn record_i64(&mut self, field: &Field, value: i64) {
        self.0.insert(field.name().to_owned(), value.into());
    }
    fn record_u64(&mut self, field: &Field, value: u64) {
        self.0.insert(field.name().to_owned(), value.into());
    }
    fn record_bool(&mut self, field: &Field, value: bool) {
        self.0.insert(field.name().to_owned(), value.into());
    }
}

/// The JSON object of an event (public for its test and for tools that log the same way).
pub fn json_of(name: &str, unix_seconds: f64, event: &Event<'_>) -> serde_json::Value {
    let meta = event.metadata();
    let mut fields = Fields(serde_json::Map::new());
    event.record(&mut fields);
    let mut o = serde_json::Map::new();
    o.insert("time".into(), unix_seconds.into());
    o.insert("level".into(), meta.level().as_str().into());
    o.insert("component".into(), name.into());
    o.insert("target".into(), meta.target().into());
    if let Some(m) = fields.0.remove("message") {
        o.insert("message".into(), m);
    }
    o.extend(fields.0);
    serde_json::Value::Object(o)
}

impl<S, N> FormatEvent<S, N> for JsonLine
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        _ctx: &FmtContext<'_, S, N>,
        mut w: Writer<'_>,
        event: &Event<'_>,
    ) -> std::fmt::Result {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        writeln!(w, "{}", json_of(&self.name, t, event))
    }
}

/// Writes a line of the program's result to standard output; a closed pipe (the reader has
/// what it wanted: `| head`) ends the program with success instead of a panic.
#[macro_export]
macro_rules! outln {
    () => { $crate::log::write_out(format_args!("")) };
    ($($arg:tt)*) => { $crate::log::write_out(format_args!($($arg)*)) };
}

/// [`outln!`](crate::outln) without the line's end.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => { $crate::log::write_out_raw(format_args!($($arg)*)) };
}

/// What [`outln!`](crate::outln) calls.
pub fn write_out(args: std::fmt::Arguments<'_>) {
    write_out_raw(format_args!("{args}\n"));
}

/// What [`out!`](crate::out) calls.
pub fn write_out_raw(args: std::fmt::Arguments<'_>) {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    if let Err(e) = out.write_fmt(args).and_then(|_| out.flush()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        // Any other failure of stdout (a full disk) is an error the user must see.
        tracing::error!("writing the standard output: {e}");
        std::process::exit(1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    #[derive(Clone, Default)]
    struct Buf(Arc<Mutex<Vec<u8>>>);
    impl std::io::Write for Buf {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn capture(format: LogFormat, f: impl FnOnce()) -> String {
        let buf = Buf::default();
        let b2 = buf.clone();
        let builder = tracing_subscriber::fmt()
            .with_env_filter(tracing_subscriber::EnvFilter::new(default_filter("")))
            .with_writer(move || b2.clone())
            .with_ansi(false);
        let name = "robot-bridge[2]".to_owned();
        match format {
            LogFormat::Text => {
                tracing::subscriber::with_default(builder.event_format(Line { name }).finish(), f)
            }
            LogFormat::Json => tracing::subscriber::with_default(
                builder.event_format(JsonLine { name }).finish(),
                f,
            ),
        }
        let v = buf.0.lock().unwrap().clone();
        String::from_utf8(v).unwrap()
    }

    #[test]
    fn text_lines_keep_the_components_prefix_and_name_foreign_targets() {
        let out = capture(LogFormat::Text, || {
            tracing::info!(target: "robot_bridge::service", "e-stop latched");
            tracing::warn!(target: "recorder", "{} dropped", 3);
            tracing::warn!(target: "rustls::conn", "bad record");
            tracing::info!(target: "zenoh_transport", "hidden by the default filter");
            tracing::info!(target: "lab", steps = 5u64, "ran");
        });
        assert_eq!(
            out,
            "robot-bridge[2]: e-stop latched\n\
             robot-bridge[2]: warning: 3 dropped\n\
             robot-bridge[2]: [rustls::conn] warning: bad record\n\
             robot-bridge[2]: ran steps=5\n"
        );
    }

    #[test]
    fn json_lines_carry_level_component_message_and_fields() {
        let out = capture(LogFormat::Json, || {
            tracing::error!(target: "controller::service", robot = 3u64, "no pose");
        });
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        assert_eq!(v["level"], "ERROR");
        assert_eq!(v["component"], "robot-bridge[2]");
        assert_eq!(v["target"], "controller::service");
        assert_eq!(v["message"], "no pose");
        assert_eq!(v["robot"], 3);
        assert!(v["time"].as_f64().unwrap() > 1.7e9);
    }
}
