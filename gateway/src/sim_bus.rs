//! The `sim` bus kind: vcan-sim's drives in-process on an in-memory bus, behind the same
//! transport trait as SocketCAN, so everything above the transport is the same code path.
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use crate::settings::BusSettings;
use crate::transport::CanTransport;

/// Starts the simulated drives of `bus` on a thread and returns the gateway's endpoint.
pub fn start(
    _bus: &BusSettings,
    _threads: &mut Vec<std::thread::JoinHandle<()>>,
    _stop: Arc<AtomicBool>,
) -> anyhow::Result<Box<dyn CanTransport>> {
    anyhow::bail!(
        "the sim bus kind needs vcan-sim's in-process drives, which arrive with the vcan-sim issue"
    )
}
