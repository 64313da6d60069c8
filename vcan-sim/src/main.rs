//! `vcan-sim`: simulated CANopen drives on a CAN bus. The I/O loop is thin: SocketCAN in, the
//! library ([`vcan_sim::Simulator`]), SocketCAN out, timeouts from the library.
use anyhow::{bail, Context};
use clap::{Parser, Subcommand};
use drives::socketcan::{from_socketcan, to_socketcan};
use drives::{CanNode, Instant, NodeId};
use socketcan::{CanSocket, Socket};
use std::time::Duration;
use vcan_sim::mechanism::Mechanism;
use vcan_sim::objects::{complete_vendor_od, DriveUnits};
use vcan_sim::{NodeConfig, NodeKind, SimConfig, SimNode, Simulator};

/// Simulated CANopen CiA 402 servo drives with real physics, on a CAN bus such as vcan0.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Option<Cmd>,
    /// The nodes to simulate (see config/sim.toml).
    #[arg(long, conflicts_with_all = ["eds", "axes"])]
    config: Option<std::path::PathBuf>,
    /// Emulate one drive described by a vendor EDS/DCF (physics: the packaging-axis preset).
    #[arg(long, requires = "node_id", conflicts_with = "axes")]
    eds: Option<std::path::PathBuf>,
    /// Node-ID of the --eds drive.
    #[arg(long)]
    node_id: Option<u8>,
    /// N independent axes with every default, node-IDs 1..=N.
    #[arg(long)]
    axes: Option<u8>,
    /// CAN interface (default: the config's `iface`, else vcan0).
    #[arg(long)]
    iface: Option<String>,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Writes the EDS of the built-in drive to stdout.
    Eds {
        /// Node-ID for [DeviceComissioning].
        #[arg(long)]
        node_id: Option<u8>,
    },
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if let Some(Cmd::Eds { node_id }) = cli.command {
        let node = node_id
            .map(|n| NodeId::new(n).map_err(|_| anyhow::anyhow!("--node-id {n}: not in 1..=127")))
            .transpose()?;
        print!("{}", vcan_sim::objects::drive_eds(node));
        return Ok(());
    }
    let (sim, iface) = if let Some(path) = &cli.config {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let cfg = SimConfig::from_toml(&text).with_context(|| path.display().to_string())?;
        let sim = Simulator::from_config(&cfg).with_context(|| path.display().to_string())?;
        (sim, cli.iface.unwrap_or(cfg.iface))
    } else if let Some(path) = &cli.eds {
        let n = cli.node_id.unwrap_or(0);
        let node = NodeId::new(n).map_err(|_| anyhow::anyhow!("--node-id {n}: not in 1..=127"))?;
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let eds = drives::eds::read_eds(&text).with_context(|| path.display().to_string())?;
        let mut od = eds.od;
        complete_vendor_od(&mut od, &DriveUnits::default(), 1000);
        let mut sim = Simulator::new();
        let i = sim.add_node(SimNode::new(NodeKind::Servo, node, od, 1000));
        let plant = Simulator::axis_plant(&NodeConfig::axis(n));
        sim.add_mechanism(Mechanism::Axis { node: i, plant });
        (sim, cli.iface.unwrap_or_else(|| "vcan0".into()))
    } else if let Some(n) = cli.axes {
        if !(1..=127).contains(&n) {
            bail!("--axes {n}: 1..=127");
        }
        let sim = Simulator::from_config(&SimConfig::axes(n))?;
        (sim, cli.iface.unwrap_or_else(|| "vcan0".into()))
    } else {
        bail!("give --config FILE, --eds FILE --node-id N, --axes N, or the eds subcommand (see --help)");
    };
    run(sim, &iface)
}

/// SocketCAN in, library, SocketCAN out. Error frames and unreadable frames are skipped; a
/// socket error ends the run with the error.
fn run(mut sim: Simulator, iface: &str) -> anyhow::Result<()> {
    let sock = CanSocket::open(iface).with_context(|| format!("opening CAN interface {iface}"))?;
    let start = std::time::Instant::now();
    let now = || Instant::from_micros(start.elapsed().as_micros() as u64);
    sim.boot(now());
    let ids: Vec<u8> = sim.nodes().iter().map(|n| n.node_id().raw()).collect();
    eprintln!("vcan-sim: {} node(s) {ids:?} on {iface}", ids.len());
    let flush = |sim: &mut Simulator| -> anyhow::Result<()> {
        while let Some(f) = sim.poll_transmit() {
            sock.write_frame_insist(&to_socketcan(&f))
                .with_context(|| format!("writing to {iface}"))?;
        }
        Ok(())
    };
    flush(&mut sim)?;
    let max_wait = Duration::from_millis(100);
    loop {
        let t = now();
        let wait = sim
            .poll_timeout()
            .map_or(max_wait, |d| d.saturating_since(t).min(max_wait));
        if wait.is_zero() {
            sim.handle_timeout(t);
            flush(&mut sim)?;
            continue;
        }
        sock.set_read_timeout(wait)?;
        match sock.read_frame() {
            Ok(f) => {
                if let Some(f) = from_socketcan(&f) {
                    sim.handle_frame(now(), &f);
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e).with_context(|| format!("reading from {iface}")),
        }
        let t = now();
        if sim.poll_timeout().is_some_and(|d| d <= t) {
            sim.handle_timeout(t);
        }
        flush(&mut sim)?;
    }
}
