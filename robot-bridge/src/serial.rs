//! The host side over a real serial port (115200 8N1): reads feedback, writes what the host core
//! answers, and reopens the port after the device disappears.

use crate::host::{HostCore, HostEvent};
use serialport::SerialPort;
use std::io::{Read, Write};
use std::time::{Duration, Instant};

pub const BAUD: u32 = 115_200;
const REOPEN_EVERY: Duration = Duration::from_millis(500);

/// What the link reported in one poll.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkEvent {
    Opened,
    Closed(String),
    OpenFailed(String),
    Host(HostEvent),
}

pub struct SerialHost {
    path: String,
    port: Option<Box<dyn SerialPort>>,
    last_try: Option<Instant>,
    pub core: HostCore,
    epoch: Instant,
}

impl std::fmt::Debug for SerialHost {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialHost")
            .field("path", &self.path)
            .field("open", &self.port.is_some())
            .finish_non_exhaustive()
    }
}

impl SerialHost {
    pub fn new(path: &str, use_gyro_heading: bool) -> SerialHost {
        SerialHost {
            path: path.to_owned(),
            port: None,
            last_try: None,
            core: HostCore::new(use_gyro_heading),
            epoch: Instant::now(),
        }
    }

    /// Seconds since this host started (the core's clock).
    pub fn now(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    pub fn is_open(&self) -> bool {
        self.port.is_some()
    }

    fn open(&mut self) -> Result<(), String> {
        let port = serialport::new(&self.path, BAUD)
            .data_bits(serialport::DataBits::Eight)
            .stop_bits(serialport::StopBits::One)
            .parity(serialport::Parity::None)
            .flow_control(serialport::FlowControl::None)
            .timeout(Duration::from_millis(5))
            .open()
            .map_err(|e| format!("{}: {e}", self.path))?;
        self.port = Some(port);
        self.core.reset_link();
        Ok(())
    }

    /// Reads what is there (waiting at most a few ms), feeds the core and writes its answer.
    pub fn poll(&mut self) -> Vec<LinkEvent> {
        let mut events = Vec::new();
        if self.port.is_none() {
            if self.last_try.is_some_and(|t| t.elapsed() < REOPEN_EVERY) {
                std::thread::sleep(Duration::from_millis(5));
                return events;
            }
            self.last_try = Some(Instant::now());
            match self.open() {
                Ok(()) => events.push(LinkEvent::Opened),
                Err(e) => {
                    events.push(LinkEvent::OpenFailed(e));
                    return events;
                }
            }
        }
        let mut buf = [0u8; 512];
        let Some(port) = self.port.as_mut() else {
            return events;
        };
        let read = port.read(&mut buf);
        let now = self.epoch.elapsed().as_secs_f64();
        match read {
            Ok(0) => {}
            Ok(n) => {
                let (out, ev) = self.core.on_bytes(now, &buf[..n]);
                events.extend(ev.into_iter().map(LinkEvent::Host));
                if !out.is_empty() {
                    if let Err(e) = port.write_all(&out) {
                        self.port = None;
                        events.push(LinkEvent::Closed(format!("write: {e}")));
                    }
                }
            }
            Err(e)
                if e.kind() == std::io::ErrorKind::TimedOut
                    || e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(e) => {
                self.port = None;
                events.push(LinkEvent::Closed(format!("read: {e}")));
            }
        }
        events
    }

    /// Sends a stop directly (for shutdown), whether or not a frame arrives.
    pub fn stop_now(&mut self) {
        self.core.set_velocity(0.0, 0.0);
        if let Some(p) = self.port.as_mut() {
            let _ = p.write_all(
                &crate::kobuki::command::Command::BaseControl {
                    speed: 0,
                    radius: 0,
                }
                .to_frame(),
            );
            let _ = p.flush();
        }
    }
}
