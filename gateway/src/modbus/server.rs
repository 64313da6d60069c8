//! The Modbus/TCP server: tokio-modbus decodes the frames; this module decides the answers.
//!
//! One [`ProcessImage`] is shared by every connection (tokio-modbus' example builds a service
//! state per connection; a PLC and an HMI must see the same image). Requests are answered from
//! the latest status snapshot and committed to the command image whole or not at all; the
//! handler never waits for the control cycle, and the cycle never waits for it.
use std::future::{ready, Ready};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use tokio::net::TcpListener;
use tokio_modbus::server::tcp::Server;
use tokio_modbus::{ExceptionCode, Request, Response};

use super::map::{RegisterMap, Table};
use crate::image::ProcessImage;
use crate::settings::validated::AllowEntry;

/// Largest read quantity of functions 3, 4 and 23 (Modbus application protocol 1.1b3, 6.3/6.4).
pub const MAX_READ: u16 = 125;
/// Largest write quantity of function 16 (6.12).
pub const MAX_WRITE: u16 = 123;
/// Largest write quantity of function 23 (6.17).
pub const MAX_READ_WRITE_WRITE: u16 = 121;

/// Answers requests against the shared image. Cheap to clone: one per connection.
#[derive(Debug, Clone)]
pub struct Handler {
    image: Arc<ProcessImage>,
    map: Arc<RegisterMap>,
    read_only: bool,
}

impl Handler {
    pub fn new(image: Arc<ProcessImage>, map: Arc<RegisterMap>, read_only: bool) -> Self {
        Self {
            image,
            map,
            read_only,
        }
    }

    /// The answer to one request: a response, or the exception to send.
    pub fn handle(&self, req: Request<'_>) -> Result<Response, ExceptionCode> {
        match req {
            Request::ReadHoldingRegisters(addr, qty) => self
                .read(Table::Holding, addr, qty)
                .map(Response::ReadHoldingRegisters),
            Request::ReadInputRegisters(addr, qty) => self
                .read(Table::Input, addr, qty)
                .map(Response::ReadInputRegisters),
            Request::WriteSingleRegister(addr, word) => {
                self.write(addr, &[word])?;
                Ok(Response::WriteSingleRegister(addr, word))
            }
            Request::WriteMultipleRegisters(addr, words) => {
                if words.is_empty() || words.len() > usize::from(MAX_WRITE) {
                    return Err(ExceptionCode::IllegalDataValue);
                }
                self.write(addr, &words)?;
                Ok(Response::WriteMultipleRegisters(addr, words.len() as u16))
            }
            Request::ReadWriteMultipleRegisters(read_addr, qty, write_addr, words) => {
                if qty == 0
                    || qty > MAX_READ
                    || words.is_empty()
                    || words.len() > usize::from(MAX_READ_WRITE_WRITE)
                {
                    return Err(ExceptionCode::IllegalDataValue);
                }
                // Check the read range before writing, so a bad read changes nothing.
                self.read(Table::Holding, read_addr, qty)?;
                self.write(write_addr, &words)?; // the write happens before the read (6.17)
                self.read(Table::Holding, read_addr, qty)
                    .map(Response::ReadWriteMultipleRegisters)
            }
            _ => Err(ExceptionCode::IllegalFunction),
        }
    }

    fn read(&self, table: Table, addr: u16, qty: u16) -> Result<Vec<u16>, ExceptionCode> {
        if qty == 0 || qty > MAX_READ {
            return Err(ExceptionCode::IllegalDataValue);
        }
        let status = self.image.status();
        let commands = self.image.commands();
        self.map.read(table, addr, qty, &status, &commands)
    }

    fn write(&self, addr: u16, words: &[u16]) -> Result<(), ExceptionCode> {
        if self.read_only {
            return Err(ExceptionCode::IllegalFunction);
        }
        let status = self.image.status();
        self.image
            .write_commands(|cmds| self.map.write(addr, words, &status, cmds))
    }
}

/// A connection's service; its drop frees the connection slot.
#[derive(Debug)]
pub struct ConnectionService {
    handler: Handler,
    _slot: Slot,
}

impl tokio_modbus::server::Service for ConnectionService {
    type Request = Request<'static>;
    type Response = Response;
    type Exception = ExceptionCode;
    type Future = Ready<Result<Response, ExceptionCode>>;

    fn call(&self, req: Self::Request) -> Self::Future {
        ready(self.handler.handle(req))
    }
}

#[derive(Debug)]
struct Slot(Arc<AtomicUsize>, Arc<RegisterMap>);

impl Drop for Slot {
    fn drop(&mut self) {
        let now = self.0.fetch_sub(1, Ordering::AcqRel) - 1;
        self.1
            .modbus_clients
            .store(now.min(usize::from(u16::MAX)) as u16, Ordering::Relaxed);
    }
}

/// Listener settings.
#[derive(Debug, Clone)]
pub struct ListenerConfig {
    pub max_connections: usize,
    pub allow: Vec<AllowEntry>,
    pub read_only: bool,
}

/// Serves Modbus/TCP on `listener` until the task is dropped or the listener fails.
pub async fn serve(
    listener: TcpListener,
    handler: Handler,
    cfg: ListenerConfig,
) -> std::io::Result<()> {
    let active = Arc::new(AtomicUsize::new(0));
    let handler = Handler {
        read_only: cfg.read_only || handler.read_only,
        ..handler
    };
    let on_connected = |stream, peer: SocketAddr| {
        let allowed = cfg.allow.is_empty() || cfg.allow.iter().any(|a| a.contains(peer.ip()));
        let result = if !allowed {
            tracing::warn!(%peer, "modbus: connection refused, address not in modbus.allow");
            Ok(None)
        } else if active.fetch_add(1, Ordering::AcqRel) >= cfg.max_connections {
            active.fetch_sub(1, Ordering::AcqRel);
            tracing::warn!(%peer, max = cfg.max_connections, "modbus: connection refused, limit reached");
            Ok(None)
        } else {
            tracing::info!(%peer, read_only = handler.read_only, "modbus: client connected");
            let now = active.load(Ordering::Acquire);
            handler
                .map
                .modbus_clients
                .store(now.min(usize::from(u16::MAX)) as u16, Ordering::Relaxed);
            let service = ConnectionService {
                handler: handler.clone(),
                _slot: Slot(active.clone(), handler.map.clone()),
            };
            Ok(Some((service, stream)))
        };
        ready(result)
    };
    let on_error = |err| tracing::info!("modbus: connection closed: {err}");
    Server::new(listener).serve(&on_connected, on_error).await
}
