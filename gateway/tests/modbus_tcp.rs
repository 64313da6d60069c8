//! The Modbus/TCP server on a real loopback socket, spoken to with raw frames (MBAP header plus
//! PDU) so the test sees exactly what a PLC sees.
mod common;
use common::pdu;
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use linegate::image::ProcessImage;
use linegate::modbus::server::{serve, Handler, ListenerConfig};
use linegate::modbus::RegisterMap;
use linegate::settings::validated::AllowEntry;
use linegate::settings::Settings;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

const CONFIG: &str = r#"
[[bus]]
name = "line"
interface = "vcan0"
[[bus.axis]]
name = "knife"
node_id = 1
[[bus.axis]]
name = "infeed"
node_id = 2
"#;

struct Gateway {
    addr: std::net::SocketAddr,
    image: Arc<ProcessImage>,
}

async fn start(cfg: ListenerConfig) -> Gateway {
    let settings = Settings::from_toml_str(CONFIG, "t.toml", Some(HashMap::new())).unwrap();
    let map = Arc::new(RegisterMap::new(&settings));
    let image = ProcessImage::new(2, 1);
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let handler = Handler::new(image.clone(), map, false);
    tokio::spawn(serve(listener, handler, cfg));
    Gateway { addr, image }
}

fn open() -> ListenerConfig {
    ListenerConfig {
        max_connections: 8,
        allow: vec![],
        read_only: false,
        ..ListenerConfig::default()
    }
}

struct Client {
    stream: TcpStream,
    tid: u16,
}

impl Client {
    async fn connect(addr: std::net::SocketAddr) -> Self {
        Self {
            stream: TcpStream::connect(addr).await.unwrap(),
            tid: 0,
        }
    }

    /// Sends one PDU, returns the response PDU (function code first), or None if the server
    /// closed the connection.
    async fn request(&mut self, pdu: &[u8]) -> Option<Vec<u8>> {
        self.tid = self.tid.wrapping_add(1);
        let mut frame = Vec::new();
        frame.extend_from_slice(&self.tid.to_be_bytes());
        frame.extend_from_slice(&[0, 0]);
        frame.extend_from_slice(&(pdu.len() as u16 + 1).to_be_bytes());
        frame.push(1); // unit id
        frame.extend_from_slice(pdu);
        self.stream.write_all(&frame).await.ok()?;
        let mut header = [0u8; 7];
        tokio::time::timeout(Duration::from_secs(5), self.stream.read_exact(&mut header))
            .await
            .expect("response within 5 s")
            .ok()?;
        assert_eq!(
            u16::from_be_bytes([header[0], header[1]]),
            self.tid,
            "transaction id echoed"
        );
        let len = u16::from_be_bytes([header[4], header[5]]) as usize - 1;
        let mut body = vec![0u8; len];
        self.stream.read_exact(&mut body).await.ok()?;
        Some(body)
    }

    async fn read(&mut self, fc: u8, addr: u16, qty: u16) -> Result<Vec<u16>, u8> {
        let resp = self.request(&pdu::read(fc, addr, qty)).await;
        pdu::read_response(fc, &resp.expect("connection open"))
    }

    async fn write(&mut self, addr: u16, words: &[u16]) -> Result<(), u8> {
        let req = pdu::write(addr, words);
        let resp = self.request(&req).await;
        pdu::write_response(&req, &resp.expect("connection open"))
    }

    async fn closed_by_server(&mut self) -> bool {
        let mut b = [0u8; 1];
        matches!(
            tokio::time::timeout(Duration::from_secs(5), self.stream.read(&mut b)).await,
            Ok(Ok(0)) | Ok(Err(_))
        )
    }
}

fn f32_words(v: f32) -> [u16; 2] {
    let b = v.to_bits();
    [(b >> 16) as u16, b as u16]
}

#[tokio::test]
async fn reads_of_both_tables() {
    let gw = start(open()).await;
    let mut c = Client::connect(gw.addr).await;
    let block = c.read(4, 0, 8).await.unwrap();
    assert_eq!(
        block[0],
        env!("CARGO_PKG_VERSION_MAJOR").parse::<u16>().unwrap()
    );
    assert_eq!(block[3], 2, "axis count");
    assert_eq!(block[4], 1, "bus count");
    assert_eq!(block[7], 1, "this client is connected");
    assert_eq!(c.read(4, 203, 1).await.unwrap(), vec![2], "axis1.node_id");
    assert_eq!(c.read(3, 100, 12).await.unwrap(), vec![0; 12]);
}

#[tokio::test]
async fn exceptions_a_plc_programmer_can_rely_on() {
    let gw = start(open()).await;
    let mut c = Client::connect(gw.addr).await;
    assert_eq!(c.read(3, 100, 0).await, Err(3), "quantity 0");
    assert_eq!(c.read(3, 100, 126).await, Err(3), "quantity 126");
    assert_eq!(
        c.read(4, 90, 20).await,
        Err(2),
        "range with unmapped registers"
    );
    assert_eq!(c.read(3, 5000, 1).await, Err(2), "unmapped");
    assert_eq!(c.read(1, 0, 1).await, Err(1), "read coils: no coils here");
    assert_eq!(
        c.request(&[0x41, 1, 2]).await.unwrap(),
        vec![0xC1, 1],
        "unknown function code"
    );
    // Target outside the soft limits (default +-100 rad = +-5729.6 deg): 6000 deg.
    let raw = 6_000_000u32;
    assert_eq!(
        c.write(102, &[(raw >> 16) as u16, raw as u16]).await,
        Err(3)
    );
    let vel = f32_words(-1.0);
    assert_eq!(c.write(104, &vel).await, Err(3), "negative velocity limit");
    assert_eq!(c.write(103, &[0]).await, Err(2), "half of a 32-bit value");
    assert_eq!(
        c.write(100, &[1]).await,
        Err(0x0B),
        "enable of an axis whose drive is offline"
    );
    assert_eq!(
        c.read(3, 100, 12).await.unwrap(),
        vec![0; 12],
        "nothing changed"
    );
    // A write of zero registers is refused with 03.
    assert_eq!(
        c.request(&[16, 0, 100, 0, 0, 0]).await.unwrap(),
        vec![0x90, 3]
    );
    // More than 123 registers cannot be put in a legal frame (a PDU is at most 253 bytes):
    // the MBAP length (256) is beyond 254 and that connection is closed; others go on.
    let mut other = Client::connect(gw.addr).await;
    let mut pdu = vec![16, 0, 100, 0, 124, 248];
    pdu.extend(std::iter::repeat_n(0u8, 248));
    assert_eq!(c.request(&pdu).await, None);
    assert!(other.read(4, 0, 1).await.is_ok());
}

#[tokio::test]
async fn a_valid_multi_register_write_lands_whole() {
    let gw = start(open()).await;
    let mut c = Client::connect(gw.addr).await;
    let raw = 90_000u32; // 90 deg
    let mut words = vec![(raw >> 16) as u16, raw as u16];
    words.extend_from_slice(&f32_words(30.0));
    c.write(102, &words).await.unwrap();
    let cmds = gw.image.commands();
    assert_eq!(cmds.axes[0].target_position, 90.0);
    assert_eq!(cmds.axes[0].velocity_limit, 30.0);
    // An invalid tail leaves the whole image as it was.
    let mut bad = vec![0u16, 45_000];
    bad.extend_from_slice(&f32_words(-2.0));
    assert_eq!(c.write(102, &bad).await, Err(3));
    assert_eq!(gw.image.commands().axes[0].target_position, 90.0);
    // Function 6 on the watchdog, function 23 read/write.
    assert_eq!(
        c.request(&[6, 0, 0, 0x12, 0x34]).await.unwrap(),
        vec![6, 0, 0, 0x12, 0x34]
    );
    let resp = c
        .request(&[23, 0, 0, 0, 1, 0, 0, 0, 1, 2, 0xAB, 0xCD])
        .await
        .unwrap();
    assert_eq!(resp, vec![23, 2, 0xAB, 0xCD], "write happens before read");
    assert_eq!(gw.image.commands().watchdog, 0xABCD);
}

#[tokio::test]
async fn the_connection_limit_refuses_extra_clients_and_frees_slots() {
    let gw = start(ListenerConfig {
        max_connections: 2,
        ..open()
    })
    .await;
    let mut a = Client::connect(gw.addr).await;
    let mut b = Client::connect(gw.addr).await;
    assert!(a.read(4, 0, 1).await.is_ok());
    assert!(b.read(4, 0, 1).await.is_ok());
    let mut third = Client::connect(gw.addr).await;
    assert!(third.closed_by_server().await, "third client refused");
    drop(a);
    // The slot is freed once the server notices the close.
    let mut ok = false;
    for _ in 0..50 {
        let mut c = Client::connect(gw.addr).await;
        if c.request(&[4, 0, 0, 0, 1]).await.is_some() {
            ok = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(ok, "a new client was accepted after one left");
    assert!(
        b.read(4, 0, 1).await.is_ok(),
        "the remaining client was not disturbed"
    );
}

#[tokio::test]
async fn the_allowlist_refuses_other_addresses() {
    let allow = vec![AllowEntry {
        addr: "10.0.0.0".parse().unwrap(),
        prefix: 8,
    }];
    let gw = start(ListenerConfig { allow, ..open() }).await;
    let mut c = Client::connect(gw.addr).await;
    assert!(c.closed_by_server().await);
    let allow = vec![AllowEntry {
        addr: "127.0.0.0".parse().unwrap(),
        prefix: 8,
    }];
    let gw = start(ListenerConfig { allow, ..open() }).await;
    let mut c = Client::connect(gw.addr).await;
    assert!(c.read(4, 0, 1).await.is_ok());
}

#[tokio::test]
async fn a_read_only_listener_refuses_writes() {
    let gw = start(ListenerConfig {
        read_only: true,
        ..open()
    })
    .await;
    let mut c = Client::connect(gw.addr).await;
    assert!(c.read(3, 0, 1).await.is_ok());
    assert_eq!(c.write(0, &[7]).await, Err(1));
    assert_eq!(gw.image.commands().watchdog, 0);
}

#[tokio::test]
async fn a_client_sending_garbage_does_not_disturb_another() {
    let gw = start(open()).await;
    let mut good = Client::connect(gw.addr).await;
    let mut bad = TcpStream::connect(gw.addr).await.unwrap();
    bad.write_all(&[0xFF; 300]).await.unwrap();
    bad.write_all(&[0, 1, 0, 0, 0, 0, 1]).await.unwrap(); // MBAP with a zero length
    for _ in 0..20 {
        assert!(good.read(4, 0, 3).await.is_ok());
    }
}
