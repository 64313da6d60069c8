//! Cyclic frames sent by the kernel: SocketCAN's broadcast manager (CAN_BCM, see the kernel's
//! Documentation/networking/can.rst, "Broadcast Manager protocol sockets").
//!
//! The bus' SYNC is produced this way on SocketCAN: one `TX_SETUP` with `SETTIMER |
//! STARTTIMER`, no initial burst (`count` 0) and `ival2` the cycle period, and the kernel sends
//! the frame from a high-resolution timer, whatever the gateway's threads are doing. With a SYNC
//! counter (1019h) the frames carry the counter values 1..=overflow, which the kernel sends in
//! turn (a multi-frame sequence).
//!
//! The cyclic transmission belongs to the socket: it stops when the socket is closed, which the
//! kernel does when the process ends however it ends (a crash, `kill -9`), and when the
//! interface is removed. A gateway that died therefore stops producing SYNC, as a user-space
//! producer would.
#![allow(unsafe_code)]

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::time::Duration;

use drives::CanFrame;

/// The most frames one `TX_SETUP` takes here: a SYNC counter's largest overflow value (240).
pub const MAX_FRAMES: usize = 240;

/// A `TX_SETUP` message: the head and up to [`MAX_FRAMES`] frames, as `linux/can/bcm.h` lays
/// them out (`struct bcm_msg_head` followed by `struct can_frame frames[]`).
#[repr(C)]
struct TxSetup {
    head: libc::bcm_msg_head,
    frames: [libc::can_frame; MAX_FRAMES],
}

/// A cyclic transmission set up in the kernel, on its own broadcast manager socket.
#[derive(Debug)]
pub struct CyclicTx {
    /// Held, never read: the transmission lasts as long as this socket is open.
    _socket: OwnedFd,
}

impl CyclicTx {
    /// Starts sending `frames` in turn on `interface`, one every `period`, the first one
    /// `period` from now. All frames must have the same identifier (the BCM keys a
    /// transmission by it); 1 to [`MAX_FRAMES`] of them.
    pub fn start(interface: &str, frames: &[CanFrame], period: Duration) -> std::io::Result<Self> {
        let invalid = |what: &str| std::io::Error::new(std::io::ErrorKind::InvalidInput, what);
        let first = frames.first().ok_or_else(|| invalid("no frame to send"))?;
        if frames.len() > MAX_FRAMES || frames.iter().any(|f| f.id() != first.id()) {
            return Err(invalid("1 to 240 frames with one identifier"));
        }
        if period.is_zero() {
            return Err(invalid("the period must be positive"));
        }
        let ifindex = interface_index(interface)?;
        // SAFETY: plain socket(2); the result is checked and owned at once.
        let fd = unsafe { libc::socket(libc::PF_CAN, libc::SOCK_DGRAM, libc::CAN_BCM) };
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: fd is a new, valid descriptor that nothing else owns.
        let socket = unsafe { OwnedFd::from_raw_fd(fd) };
        // SAFETY: sockaddr_can is plain data; zeroed is a valid value.
        let mut addr: libc::sockaddr_can = unsafe { std::mem::zeroed() };
        addr.can_family = libc::AF_CAN as libc::sa_family_t;
        addr.can_ifindex = ifindex;
        // SAFETY: a valid socket, a valid address of the size given.
        let rc = unsafe {
            libc::connect(
                socket.as_raw_fd(),
                (&addr as *const libc::sockaddr_can).cast(),
                std::mem::size_of::<libc::sockaddr_can>() as libc::socklen_t,
            )
        };
        if rc < 0 {
            return Err(std::io::Error::last_os_error());
        }
        let msg = tx_setup(frames, period);
        let len = std::mem::size_of::<libc::bcm_msg_head>()
            + frames.len() * std::mem::size_of::<libc::can_frame>();
        // SAFETY: `msg` is initialised and at least `len` bytes long.
        let n = unsafe { libc::write(socket.as_raw_fd(), (&*msg as *const TxSetup).cast(), len) };
        if n < 0 {
            return Err(std::io::Error::last_os_error());
        }
        if n as usize != len {
            return Err(std::io::Error::other(format!(
                "broadcast manager took {n} of {len} bytes"
            )));
        }
        Ok(Self { _socket: socket })
    }
}

/// The `TX_SETUP` message for `frames` every `period` (boxed: 3.9 kB).
fn tx_setup(frames: &[CanFrame], period: Duration) -> Box<TxSetup> {
    // SAFETY: every field is an integer or an array of them; zero is a valid value of each.
    let mut msg: Box<TxSetup> = Box::new(unsafe { std::mem::zeroed() });
    msg.head.opcode = libc::TX_SETUP;
    msg.head.flags = libc::SETTIMER | libc::STARTTIMER;
    msg.head.count = 0;
    msg.head.ival2 = libc::bcm_timeval {
        tv_sec: period.as_secs() as libc::c_long,
        tv_usec: libc::c_long::from(period.subsec_micros() as i32),
    };
    msg.head.can_id = raw_id(&frames[0]);
    msg.head.nframes = frames.len() as u32;
    for (slot, f) in msg.frames.iter_mut().zip(frames) {
        slot.can_id = raw_id(f);
        slot.can_dlc = f.data().len() as u8;
        slot.data[..f.data().len()].copy_from_slice(f.data());
    }
    msg
}

/// SocketCAN's `can_id` of `frame`: the identifier with the extended and remote flags.
fn raw_id(frame: &CanFrame) -> libc::canid_t {
    let id = match frame.id() {
        drives::CanId::Standard(id) => u32::from(id),
        drives::CanId::Extended(id) => id | libc::CAN_EFF_FLAG,
    };
    if frame.is_remote() {
        id | libc::CAN_RTR_FLAG
    } else {
        id
    }
}

fn interface_index(interface: &str) -> std::io::Result<libc::c_int> {
    let name = std::ffi::CString::new(interface)
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidInput, "NUL in the name"))?;
    // SAFETY: a valid NUL-terminated string.
    let i = unsafe { libc::if_nametoindex(name.as_ptr()) };
    if i == 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(i as libc::c_int)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_counted_sync_is_one_tx_setup_of_every_counter_value() {
        let frames: Vec<CanFrame> = (1..=4u8)
            .map(|c| CanFrame::new(0x080, &[c]).unwrap())
            .collect();
        let m = tx_setup(&frames, Duration::from_micros(1250));
        assert_eq!(m.head.opcode, libc::TX_SETUP);
        assert_eq!(m.head.flags, libc::SETTIMER | libc::STARTTIMER);
        assert_eq!((m.head.count, m.head.nframes, m.head.can_id), (0, 4, 0x080));
        assert_eq!((m.head.ival1.tv_sec, m.head.ival1.tv_usec), (0, 0));
        assert_eq!((m.head.ival2.tv_sec, m.head.ival2.tv_usec), (0, 1250));
        for (i, f) in m.frames[..4].iter().enumerate() {
            assert_eq!((f.can_id, f.can_dlc, f.data[0]), (0x080, 1, i as u8 + 1));
        }
        assert_eq!(m.frames[4].can_dlc, 0, "nothing past nframes");
    }

    #[test]
    fn bad_requests_are_refused_before_any_socket() {
        let sync = CanFrame::new(0x080, &[]).unwrap();
        let other = CanFrame::new(0x081, &[]).unwrap();
        let period = Duration::from_millis(1);
        for (frames, p) in [
            (vec![], period),
            (vec![sync, other], period),
            (vec![sync; MAX_FRAMES + 1], period),
            (vec![sync], Duration::ZERO),
        ] {
            let e = CyclicTx::start("lo", &frames, p).unwrap_err();
            assert_eq!(e.kind(), std::io::ErrorKind::InvalidInput, "{frames:?}");
        }
    }

    #[test]
    fn a_missing_interface_is_an_error_not_a_panic() {
        let sync = CanFrame::new(0x080, &[]).unwrap();
        assert!(CyclicTx::start("nosuchcan9", &[sync], Duration::from_millis(1)).is_err());
    }
}
