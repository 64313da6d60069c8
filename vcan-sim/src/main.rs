//! `vcan-sim`: simulated CANopen drives on a CAN bus. The I/O loop is thin: SocketCAN in, the
//! library ([`vcan_sim::Simulator`]), SocketCAN out, timeouts from the library.
use anyhow::{bail, Context};
use clap::{Parser, Subcommand};
use drives::socketcan::to_socketcan;
use drives::{CanId, CanNode, Instant, NodeId};
use socketcan::{CanSocket, Socket, SocketOptions};
use std::os::fd::AsRawFd;
use std::time::Duration;
use vcan_sim::mechanism::Mechanism;
use vcan_sim::objects::{complete_vendor_od, DriveUnits};
use vcan_sim::{ClockMode, NodeConfig, NodeKind, SimConfig, SimNode, Simulator};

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
    /// With --axes: the drives start without a node id (serial numbers 1..=N) and wait for
    /// an LSS master (CiA 305) to give them one.
    #[arg(long, requires = "axes")]
    lss_unconfigured: bool,
    /// CAN interface (default: the config's `iface`, else vcan0).
    #[arg(long)]
    iface: Option<String>,
    /// What moves the plants: `synclocked` (default: one SYNC period per SYNC while SYNC
    /// comes, the clock 100 ms after it stops, so the machine runs on without SYNC), `realtime` (the
    /// clock always) or `lockstep` (each SYNC advances them by one SYNC period, nothing moves
    /// without SYNC); wins over the config's `clock`.
    #[arg(long)]
    clock: Option<ClockMode>,
    /// Print, each second, how long each SYNC took to serve (SYNC read to last TPDO written):
    /// count, p50, p99, max in us.
    #[arg(long)]
    stats: bool,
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
    let mut clock = cli.clock;
    let (mut sim, iface) = if let Some(path) = &cli.config {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let cfg = SimConfig::from_toml(&text).with_context(|| path.display().to_string())?;
        let sim = Simulator::from_config(&cfg).with_context(|| path.display().to_string())?;
        clock = clock.or(cfg.clock);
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
        sim.add_mechanism(Mechanism::Axis {
            node: i,
            plant,
            load_torque_nm: 0.0,
            brake: false,
        });
        (sim, cli.iface.unwrap_or_else(|| "vcan0".into()))
    } else if let Some(n) = cli.axes {
        if !(1..=127).contains(&n) {
            bail!("--axes {n}: 1..=127");
        }
        let mut config = SimConfig::axes(n);
        for c in &mut config.nodes {
            c.lss_unconfigured = cli.lss_unconfigured;
        }
        let sim = Simulator::from_config(&config)?;
        (sim, cli.iface.unwrap_or_else(|| "vcan0".into()))
    } else {
        bail!("give --config FILE, --eds FILE --node-id N, --axes N, or the eds subcommand (see --help)");
    };
    // The binary runs a machine: its plants follow the clock unless told otherwise.
    sim.set_clock(clock.unwrap_or(ClockMode::SyncLocked));
    run(sim, &iface, cli.stats)
}

/// Whether an I/O error means only that the wire is unusable (the interface taken down, or a
/// transmit queue nobody empties): a drive sees silence then, it does not stop. Its frames
/// are lost, its timers and plants run on, and it talks again when the interface is back (a
/// raw socket stays bound across down and up).
fn wire_down(e: &std::io::Error) -> bool {
    matches!(e.raw_os_error(), Some(libc::ENETDOWN) | Some(libc::ENOBUFS))
}

/// The socket's filter for frames of the identifiers `ids` and of 701h..77Fh (heartbeats and
/// node guarding), data and remote frames alike.
fn acceptance_filters(ids: &[CanId]) -> Vec<socketcan::CanFilter> {
    use socketcan::CanFilter;
    let std = libc::CAN_SFF_MASK | libc::CAN_EFF_FLAG;
    let ext = libc::CAN_EFF_MASK | libc::CAN_EFF_FLAG;
    let mut f: Vec<CanFilter> = ids
        .iter()
        .map(|id| match *id {
            CanId::Standard(v) => CanFilter::new(u32::from(v), std),
            CanId::Extended(v) => CanFilter::new(v | libc::CAN_EFF_FLAG, ext),
        })
        .collect();
    f.push(CanFilter::new(0x700, 0x780 | libc::CAN_EFF_FLAG));
    f
}

/// SocketCAN in, library, SocketCAN out. Error frames and unreadable frames are skipped; an
/// interface that goes down is silence (see [`wire_down`]); any other socket error ends the run
/// with the error.
fn run(mut sim: Simulator, iface: &str, stats: bool) -> anyhow::Result<()> {
    let sock = CanSocket::open(iface).with_context(|| format!("opening CAN interface {iface}"))?;
    let start = std::time::Instant::now();
    let now = || Instant::from_micros(start.elapsed().as_micros() as u64);
    sim.boot(now());
    let ids: Vec<u8> = sim.nodes().iter().map(|n| n.node_id().raw()).collect();
    eprintln!("vcan-sim: {} node(s) {ids:?} on {iface}", ids.len());
    let mut batch = Vec::new();
    let (mut accepted, mut filtered) = (Vec::new(), None);
    let mut flush = |sim: &mut Simulator| -> anyhow::Result<()> {
        // The acceptance filter first: a frame answering what goes out now must get through.
        sim.accepted_ids(&mut accepted);
        if filtered.as_ref() != Some(&accepted) {
            sock.set_filters(&acceptance_filters(&accepted))
                .with_context(|| format!("setting the CAN filter on {iface}"))?;
            filtered = Some(accepted.clone());
        }
        batch.clear();
        batch.extend(std::iter::from_fn(|| sim.poll_transmit()));
        if batch.is_empty() {
            return Ok(());
        }
        // One sendmmsg(2) for all of a SYNC's TPDOs; frame by frame if that is refused.
        if let Err(sent) = batch::send(sock.as_raw_fd(), &batch) {
            for f in &batch[sent..] {
                match sock.write_frame_insist(&to_socketcan(f)) {
                    Ok(()) => {}
                    Err(e) if wire_down(&e) => break, // lost on the wire, like a real drive's
                    Err(e) => return Err(e).with_context(|| format!("writing to {iface}")),
                }
            }
        }
        Ok(())
    };
    flush(&mut sim)?;
    let max_wait = Duration::from_millis(100);
    let mut timeout_set = Duration::ZERO;
    let mut served: Vec<u32> = Vec::new();
    let mut inbox: Vec<drives::CanFrame> = Vec::with_capacity(batch::RECV_BATCH);
    let mut last_report = std::time::Instant::now();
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
        // Socket timeouts have jiffy granularity anyway: whole milliseconds, and a
        // setsockopt only when the value changes (each system call is dear in UML).
        let wait = Duration::from_millis(wait.as_micros().div_ceil(1000) as u64);
        if wait != timeout_set {
            sock.set_read_timeout(wait)?;
            timeout_set = wait;
        }
        // Every frame waiting, in one recvmmsg(2) (the first one waited for).
        match batch::recv(sock.as_raw_fd(), &mut inbox) {
            Ok(()) => {
                for f in inbox.drain(..) {
                    let t_in = std::time::Instant::now();
                    sim.handle_frame(now(), &f);
                    if stats && f.std_id() == Some(0x80) {
                        flush(&mut sim)?;
                        served.push(t_in.elapsed().as_micros() as u32);
                    }
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            // Reported once when the interface goes down; the next reads wait as usual.
            Err(e) if wire_down(&e) => {}
            Err(e) => return Err(e).with_context(|| format!("reading from {iface}")),
        }
        let t = now();
        if sim.poll_timeout().is_some_and(|d| d <= t) {
            sim.handle_timeout(t);
        }
        flush(&mut sim)?;
        report_cuts(&mut sim);
        if stats && last_report.elapsed() >= Duration::from_secs(1) {
            last_report = std::time::Instant::now();
            served.sort_unstable();
            let q = |p: f64| {
                served
                    .get(((served.len() as f64 - 1.0) * p) as usize)
                    .copied()
                    .unwrap_or(0)
            };
            eprintln!(
                "vcan-sim stats: {} SYNC served, p50 {} us, p99 {} us, max {} us",
                served.len(),
                q(0.5),
                q(0.99),
                q(1.0)
            );
            served.clear();
        }
    }
}

/// Each cut a `[[cutter]]` made, one line on stderr (with the simulator's other reports): what
/// a wrapper's quality check measures on the finished pack (where the cut is on the print).
fn report_cuts(sim: &mut Simulator) {
    for cut in sim.take_cuts() {
        let Some(c) = sim.cutter(cut.cutter).copied() else {
            continue;
        };
        let seal = cut
            .seal_error_pct
            .map_or(String::new(), |e| format!(", seal speed error {e:.3} %"));
        eprintln!(
            "vcan-sim: cut {} by node {}: film node {} at {:.6} rad, {:.4} after the start of mark {}{seal}",
            cut.turn,
            c.jaw_node,
            c.film_node,
            cut.film_rad,
            cut.after_mark(&c),
            cut.mark
        );
    }
}

/// Batched sending of CAN frames on a raw CAN socket with sendmmsg(2).
mod batch {
    use drives::{CanFrame, CanId};
    use std::os::fd::RawFd;

    /// `struct can_frame` of linux/can.h.
    #[repr(C)]
    struct RawFrame {
        can_id: u32,
        len: u8,
        pad: u8,
        res0: u8,
        len8_dlc: u8,
        data: [u8; 8],
    }

    const CAN_EFF_FLAG: u32 = 0x8000_0000;
    const CAN_RTR_FLAG: u32 = 0x4000_0000;
    const CAN_ERR_FLAG: u32 = 0x2000_0000;

    /// Most frames taken per recvmmsg.
    pub const RECV_BATCH: usize = 64;

    fn parse(r: &RawFrame) -> Option<CanFrame> {
        if r.can_id & CAN_ERR_FLAG != 0 {
            return None;
        }
        let id = if r.can_id & CAN_EFF_FLAG != 0 {
            CanId::extended(r.can_id & 0x1FFF_FFFF)?
        } else {
            CanId::standard((r.can_id & 0x7FF) as u16)?
        };
        let len = r.len.min(8);
        if r.can_id & CAN_RTR_FLAG != 0 {
            CanFrame::remote(id, len).ok()
        } else {
            CanFrame::with_id(id, &r.data[..usize::from(len)]).ok()
        }
    }

    /// Waits (up to the socket's receive timeout) for a frame, then takes every frame already
    /// queued too, into `out`. A timeout is an `Err` of kind WouldBlock/TimedOut.
    pub fn recv(fd: RawFd, out: &mut Vec<CanFrame>) -> std::io::Result<()> {
        let mut raws: Vec<RawFrame> = (0..RECV_BATCH)
            .map(|_| RawFrame {
                can_id: 0,
                len: 0,
                pad: 0,
                res0: 0,
                len8_dlc: 0,
                data: [0; 8],
            })
            .collect();
        let mut iov: Vec<libc::iovec> = raws
            .iter_mut()
            .map(|r| libc::iovec {
                iov_base: (r as *mut RawFrame).cast(),
                iov_len: std::mem::size_of::<RawFrame>(),
            })
            .collect();
        let mut msgs: Vec<libc::mmsghdr> = iov
            .iter_mut()
            .map(|v| {
                // SAFETY: mmsghdr is plain data; all-zero is a valid empty header.
                let mut h: libc::mmsghdr = unsafe { std::mem::zeroed() };
                h.msg_hdr.msg_iov = v;
                h.msg_hdr.msg_iovlen = 1;
                h
            })
            .collect();
        // SAFETY: the headers point into `iov` and `raws`, alive and of the stated sizes
        // for the duration of the call; no timeout pointer.
        let n = unsafe {
            libc::recvmmsg(
                fd,
                msgs.as_mut_ptr(),
                msgs.len() as u32,
                libc::MSG_WAITFORONE,
                std::ptr::null_mut(),
            )
        };
        if n < 0 {
            return Err(std::io::Error::last_os_error());
        }
        for (h, r) in msgs.iter().zip(&raws).take(n as usize) {
            if h.msg_len as usize == std::mem::size_of::<RawFrame>() {
                out.extend(parse(r));
            }
        }
        Ok(())
    }

    fn raw(f: &CanFrame) -> RawFrame {
        let mut data = [0u8; 8];
        data[..f.data().len()].copy_from_slice(f.data());
        let mut can_id = match f.id() {
            CanId::Standard(id) => u32::from(id),
            CanId::Extended(id) => id | CAN_EFF_FLAG,
        };
        if f.is_remote() {
            can_id |= CAN_RTR_FLAG;
        }
        RawFrame {
            can_id,
            len: f.dlc(),
            pad: 0,
            res0: 0,
            len8_dlc: 0,
            data,
        }
    }

    /// How long a send is retried while the queue is full. A drive's controller drops what it
    /// cannot send within its cycle: a simulator that retried for longer (it once did, 1000
    /// times 50 us, at real-time priority) wakes so often on a queue nobody empties that the
    /// rest of a one-CPU guest stalls (a PLC read there took 20 s).
    const FULL_RETRY: std::time::Duration = std::time::Duration::from_millis(2);

    /// Sends every frame, in order; retries while the socket's queue is full, for
    /// [`FULL_RETRY`] at most. On another error or a queue still full, how many frames went out.
    pub fn send(fd: RawFd, frames: &[CanFrame]) -> Result<(), usize> {
        let mut raws: Vec<RawFrame> = frames.iter().map(raw).collect();
        let mut iov: Vec<libc::iovec> = raws
            .iter_mut()
            .map(|r| libc::iovec {
                iov_base: (r as *mut RawFrame).cast(),
                iov_len: std::mem::size_of::<RawFrame>(),
            })
            .collect();
        let mut msgs: Vec<libc::mmsghdr> = iov
            .iter_mut()
            .map(|v| {
                // SAFETY: mmsghdr is plain data; all-zero is a valid empty header.
                let mut h: libc::mmsghdr = unsafe { std::mem::zeroed() };
                h.msg_hdr.msg_iov = v;
                h.msg_hdr.msg_iovlen = 1;
                h
            })
            .collect();
        let mut sent = 0;
        let t0 = std::time::Instant::now();
        while sent < msgs.len() {
            let rest = &mut msgs[sent..];
            // SAFETY: `rest` points to valid headers whose iovecs point into `raws`, all
            // alive for the duration of the call; the length matches.
            let r = unsafe { libc::sendmmsg(fd, rest.as_mut_ptr(), rest.len() as u32, 0) };
            if r < 0 {
                let e = std::io::Error::last_os_error();
                let full = e.raw_os_error() == Some(libc::ENOBUFS)
                    || e.kind() == std::io::ErrorKind::WouldBlock;
                if full && t0.elapsed() < FULL_RETRY {
                    std::thread::sleep(std::time::Duration::from_micros(50));
                    continue;
                }
                return Err(sent);
            }
            sent += r as usize;
        }
        Ok(())
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn raw_frames_round_trip() {
            for f in [
                CanFrame::new(0x181, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap(),
                CanFrame::new(0x080, &[]).unwrap(),
                CanFrame::with_id(CanId::extended(0x1ABC_DEF0).unwrap(), &[9]).unwrap(),
                CanFrame::remote(CanId::Standard(0x281), 4).unwrap(),
            ] {
                assert_eq!(parse(&raw(&f)), Some(f));
            }
            let mut err = raw(&CanFrame::new(0x1, &[]).unwrap());
            err.can_id |= CAN_ERR_FLAG;
            assert_eq!(parse(&err), None, "error frames are skipped");
        }
    }
}
