//! The harness's first proof: two SocketCAN sockets exchange frames on a real vcan0.
//!
//! Both sockets are opened on the same interface; SocketCAN delivers every frame sent on one
//! socket to every other socket of the interface (not to the sender itself by default).

use std::time::Duration;

use socketcan::tokio::CanSocket;
use socketcan::{CanFrame, EmbeddedFrame, ExtendedId, Frame, Id, StandardId};
use system_tests::require_can_interface;
use tokio::time::{timeout, Instant};

const IFACE: &str = "vcan0";

fn open_pair() -> (CanSocket, CanSocket) {
    require_can_interface(IFACE);
    let a = CanSocket::open(IFACE).expect("open first socket on vcan0");
    let b = CanSocket::open(IFACE).expect("open second socket on vcan0");
    (a, b)
}

async fn recv(sock: &CanSocket) -> CanFrame {
    timeout(Duration::from_secs(2), sock.read_frame())
        .await
        .expect("no frame within 2 s")
        .expect("read_frame failed")
}

#[tokio::test(flavor = "current_thread")]
async fn standard_and_extended_frames_cross_vcan0() {
    let (a, b) = open_pair();

    let std_id = StandardId::new(0x181).unwrap();
    let sent = CanFrame::new(std_id, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap();
    a.write_frame(sent).await.unwrap();
    let got = recv(&b).await;
    assert_eq!(got.id(), Id::Standard(std_id));
    assert!(!got.is_extended());
    assert_eq!(got.data(), &[1, 2, 3, 4, 5, 6, 7, 8]);

    let ext_id = ExtendedId::new(0x1ABC_DEF0).unwrap();
    let sent = CanFrame::new(ext_id, &[0xCA, 0xFE]).unwrap();
    b.write_frame(sent).await.unwrap();
    let got = recv(&a).await;
    assert_eq!(got.id(), Id::Extended(ext_id));
    assert!(got.is_extended());
    assert_eq!(got.data(), &[0xCA, 0xFE]);

    // A zero-length frame (an NMT-like heartbeat request carries none) also crosses.
    let sent = CanFrame::new(StandardId::new(0x080).unwrap(), &[]).unwrap();
    a.write_frame(sent).await.unwrap();
    let got = recv(&b).await;
    assert_eq!(got.raw_id(), 0x080);
    assert_eq!(got.dlc(), 0);
}

/// 1000 frames sent at 1 ms spacing (absolute deadlines, so no drift) all arrive, in order,
/// with their contents intact.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn burst_of_1000_frames_at_1ms_none_lost() {
    const N: u32 = 1000;
    let (tx, rx) = open_pair();

    let receiver = tokio::spawn(async move {
        let mut seen = Vec::with_capacity(N as usize);
        while seen.len() < N as usize {
            match timeout(Duration::from_secs(3), rx.read_frame()).await {
                Ok(Ok(frame)) => seen.push(frame),
                Ok(Err(e)) => panic!("read_frame failed after {} frames: {e}", seen.len()),
                Err(_) => break, // timed out: report below how many arrived
            }
        }
        seen
    });

    let start = Instant::now();
    for i in 0..N {
        tokio::time::sleep_until(start + Duration::from_millis(u64::from(i))).await;
        let id = StandardId::new(0x200 + (i % 0x100) as u16).unwrap();
        let frame = CanFrame::new(id, &i.to_le_bytes()).unwrap();
        tx.write_frame(frame).await.unwrap();
    }
    let elapsed = start.elapsed();

    let seen = receiver.await.unwrap();
    assert_eq!(
        seen.len(),
        N as usize,
        "frames lost: only {} of {N} arrived",
        seen.len()
    );
    for (i, frame) in seen.iter().enumerate() {
        let i = i as u32;
        assert_eq!(
            frame.raw_id(),
            0x200 + (i % 0x100),
            "frame {i} has the wrong id"
        );
        assert_eq!(
            frame.data(),
            &i.to_le_bytes(),
            "frame {i} out of order or corrupted"
        );
    }
    eprintln!("sent and received {N} frames in {elapsed:?} on {IFACE}");
    assert!(
        elapsed >= Duration::from_millis(u64::from(N - 1)),
        "burst was not paced at 1 ms"
    );
}
