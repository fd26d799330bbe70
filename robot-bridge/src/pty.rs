//! Driver of the simulated Kobuki on a pseudo-terminal: the device end is linked at a path, the
//! feedback stream goes out every 20 ms in one write per frame, and command bytes come in.

use crate::sim::{SimKobuki, SimState};
use nix::fcntl::OFlag;
use nix::pty::{grantpt, posix_openpt, ptsname_r, unlockpt, PtyMaster};
use nix::sys::termios::{cfmakeraw, tcgetattr, tcsetattr, SetArg};
use std::fs::File;
use std::io::{Read, Write};
use std::os::fd::AsFd;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// A pseudo-terminal whose device end is linked at `link`.
#[derive(Debug)]
pub struct Pty {
    master: File,
    /// The device end, held open so that the master never reads EIO between host sessions.
    _slave: File,
    link: PathBuf,
}

#[derive(Debug, thiserror::Error)]
pub enum PtyError {
    #[error("pseudo-terminal: {0}")]
    Nix(#[from] nix::Error),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> PtyError + '_ {
    move |source| PtyError::Io {
        path: path.to_owned(),
        source,
    }
}

impl Pty {
    pub fn open(link: &Path) -> Result<Pty, PtyError> {
        let master: PtyMaster = posix_openpt(OFlag::O_RDWR | OFlag::O_NOCTTY | OFlag::O_NONBLOCK)?;
        grantpt(&master)?;
        unlockpt(&master)?;
        let name = PathBuf::from(ptsname_r(&master)?);
        let slave = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&name)
            .map_err(io(&name))?;
        // Raw: no echo of the host's bytes back to it, no line editing.
        let mut t = tcgetattr(slave.as_fd())?;
        cfmakeraw(&mut t);
        tcsetattr(slave.as_fd(), SetArg::TCSANOW, &t)?;
        if link.symlink_metadata().is_ok() {
            std::fs::remove_file(link).map_err(io(link))?;
        }
        std::os::unix::fs::symlink(&name, link).map_err(io(link))?;
        let master = File::from(std::os::fd::OwnedFd::from(master));
        Ok(Pty {
            master,
            _slave: slave,
            link: link.to_owned(),
        })
    }
}

impl Drop for Pty {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.link);
    }
}

/// Runs the simulated base until `stop()` says so, calling `status` every `status_every`.
pub fn run(
    pty: &mut Pty,
    sim: &mut SimKobuki,
    status_every: Option<Duration>,
    mut status: impl FnMut(&SimState),
    stop: impl Fn() -> bool,
) {
    let start = Instant::now();
    let mut pacer = crate::pace::Pacer::new(Duration::from_millis(20));
    let mut next_status = start;
    let mut buf = [0u8; 1024];
    while !stop() {
        // Commands that arrived since the last cycle.
        loop {
            match pty.master.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => sim.on_bytes(start.elapsed().as_secs_f64(), &buf[..n]),
                Err(_) => break,
            }
        }
        let frame = sim.tick(start.elapsed().as_secs_f64());
        // One write per frame; with nobody reading, a full buffer drops the frame like an
        // unplugged cable would.
        let _ = pty.master.write(&frame);
        if let Some(every) = status_every {
            if Instant::now() >= next_status {
                status(&sim.state());
                next_status += every;
            }
        }
        pacer.wait();
    }
}
