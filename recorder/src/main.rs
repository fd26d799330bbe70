//! `recorder`: MCAP recordings (only `info` so far).

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "recorder",
    version,
    about = "MCAP recordings of the stack's messages"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Record everything under the namespace on Zenoh into an MCAP file: one channel per key,
    /// JSON messages with their JSON Schemas, poses also as foxglove.PoseInFrame, zstd chunks
    /// closed every --flush-every seconds. SIGINT / SIGTERM close the file with its summary.
    Record {
        /// Output file.
        #[arg(long)]
        out: PathBuf,
        /// Key namespace.
        #[arg(long, default_value = interfaces::keys::DEFAULT_NAMESPACE)]
        namespace: String,
        /// Zenoh endpoints to listen on (repeatable); default tcp/127.0.0.1:7447.
        #[arg(long)]
        listen: Vec<String>,
        /// Zenoh endpoints to connect to (repeatable); default tcp/127.0.0.1:7447.
        #[arg(long)]
        connect: Vec<String>,
        /// Close the current chunk this often (s): at most this much is lost if killed.
        #[arg(long, default_value_t = 0.5)]
        flush_every: f64,
        /// Stop after this many seconds (0: until SIGINT / SIGTERM).
        #[arg(long, default_value_t = 0.0)]
        duration: f64,
    },
    /// Print a recording's channels, schemas, message counts and time span. A file cut short by a
    /// crash is read up to its last complete chunk, and the cut is reported.
    Info {
        /// The .mcap file.
        file: PathBuf,
    },
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Command::Record {
            out,
            namespace,
            listen,
            connect,
            flush_every,
            duration,
        } => {
            use std::sync::atomic::AtomicBool;
            use std::sync::Arc;
            let net = interfaces::net::NetSettings::with_endpoints(listen, connect);
            let stop = Arc::new(AtomicBool::new(false));
            for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
                if let Err(e) = signal_hook::flag::register(sig, Arc::clone(&stop)) {
                    eprintln!("error: installing signal handlers: {e}");
                    return ExitCode::from(1);
                }
            }
            let every = std::time::Duration::from_secs_f64(flush_every.max(0.01));
            let duration = (duration > 0.0).then(|| std::time::Duration::from_secs_f64(duration));
            match recorder::record::record(
                &out,
                interfaces::keys::Keys::new(namespace),
                &net,
                every,
                duration,
                stop,
            ) {
                Ok(counts) => {
                    let total: u64 = counts.messages.values().sum();
                    eprintln!(
                        "recorder: {total} messages on {} channels in {}",
                        counts.messages.len(),
                        out.display()
                    );
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {}: {e}", out.display());
                    ExitCode::from(1)
                }
            }
        }
        Command::Info { file } => {
            let bytes = match std::fs::read(&file) {
                Ok(b) => b,
                Err(e) => {
                    eprintln!("error: {}: {e}", file.display());
                    return ExitCode::from(2);
                }
            };
            let info = recorder::info::read(&bytes);
            println!(
                "{:<48} {:<24} {:>9} {:>14} {:>10}",
                "channel", "schema", "messages", "span (s)", "monotonic"
            );
            for (topic, c) in &info.channels {
                println!(
                    "{topic:<48} {:<24} {:>9} {:>14.3} {:>10}",
                    c.schema.as_deref().unwrap_or("(none)"),
                    c.messages,
                    (c.last_log_time.saturating_sub(c.first_log_time)) as f64 * 1e-9,
                    c.monotonic
                );
            }
            if let Some(cut) = info.truncated {
                println!(
                    "{}: incomplete after the last complete chunk ({cut})",
                    file.display()
                );
            }
            ExitCode::SUCCESS
        }
    }
}
