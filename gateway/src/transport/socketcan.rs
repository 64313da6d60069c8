//! A Linux SocketCAN interface as a [`CanTransport`].
use std::time::Duration;

use ::socketcan::Socket;
use drives::CanFrame;

use super::{CanTransport, TransportError};
use crate::pacer::MonoTime;

/// A raw CAN socket bound to one interface. Error frames are not requested and remote frames
/// are passed through.
#[derive(Debug)]
pub struct SocketCanTransport {
    socket: ::socketcan::CanSocket,
    interface: String,
}

impl SocketCanTransport {
    /// Opens `interface`.
    pub fn open(interface: &str) -> Result<Self, TransportError> {
        if !std::path::Path::new("/sys/class/net")
            .join(interface)
            .exists()
        {
            return Err(TransportError::NoSuchInterface {
                interface: interface.to_string(),
            });
        }
        let socket =
            ::socketcan::CanSocket::open(interface).map_err(|source| TransportError::Io {
                interface: interface.to_string(),
                source,
            })?;
        Ok(Self {
            socket,
            interface: interface.to_string(),
        })
    }

    fn io(&self, source: std::io::Error) -> TransportError {
        TransportError::Io {
            interface: self.interface.clone(),
            source,
        }
    }
}

pub use drives::socketcan::{from_socketcan, to_socketcan};

impl CanTransport for SocketCanTransport {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        self.socket
            .write_frame_insist(&to_socketcan(frame))
            .map_err(|e| self.io(e))
    }

    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, TransportError> {
        loop {
            let left = deadline.since(MonoTime::now());
            let got = if left.is_zero() {
                self.socket.set_nonblocking(true).map_err(|e| self.io(e))?;
                let r = self.socket.read_frame();
                self.socket.set_nonblocking(false).map_err(|e| self.io(e))?;
                r
            } else {
                // poll(2) counts whole milliseconds: round up so it never returns early.
                let ms = (left.as_micros() as u64).div_ceil(1000);
                self.socket.read_frame_timeout(Duration::from_millis(ms))
            };
            match got {
                Ok(f) => match from_socketcan(&f) {
                    Some(frame) => return Ok(Some(frame)),
                    None => continue, // an error frame: not a protocol frame
                },
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock
                    ) =>
                {
                    if MonoTime::now() >= deadline {
                        return Ok(None);
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(self.io(e)),
            }
        }
    }

    fn name(&self) -> &str {
        &self.interface
    }
}
