//! Modbus/TCP Security (issue 16): the TLS listener on a real loopback socket, with
//! certificates made here (rcgen) into a temporary directory and loaded through `[modbus.tls]`
//! as `linegate run` loads them. Clients: rustls (raw Modbus frames, so the test sees exactly
//! what a PLC sees) and pymodbus' TLS client (a third-party implementation, with its own
//! `ssl.SSLContext`, CERT_REQUIRED), driven through gateway/tests/py/tls_pymodbus.py.
//!
//! Every refusal is checked from both sides: the client gets no Modbus answer (the connection
//! is closed) and the server counted it (`gateway.tls_refused`, ...).
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use linegate::image::ProcessImage;
use linegate::modbus::map::ServerCounter;
use linegate::modbus::server::{serve_tls, Handler, ListenerConfig, TlsListener};
use linegate::modbus::RegisterMap;
use linegate::settings::Settings;
use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, CustomExtension, DnType,
    ExtendedKeyUsagePurpose, IsCa, KeyPair, KeyUsagePurpose,
};
use rustls::pki_types::{CertificateDer, PrivateKeyDer, ServerName};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio_rustls::client::TlsStream;

/// The Modbus role extension (MB-TCP-Security).
const ROLE_OID: &[u64] = &[1, 3, 6, 1, 4, 1, 50316, 802, 1];

// ---------------------------------------------------------------------------------------------
// Certificates

/// A temporary directory, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        let dir = std::env::temp_dir().join(format!(
            "linegate-tls-{tag}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// DER of a UTF8String (tag 12) holding `s`.
fn der_utf8(s: &str) -> Vec<u8> {
    let b = s.as_bytes();
    let mut out = vec![0x0C];
    if b.len() < 0x80 {
        out.push(b.len() as u8);
    } else {
        let len = (b.len() as u16).to_be_bytes();
        out.extend_from_slice(&[0x82, len[0], len[1]]);
    }
    out.extend_from_slice(b);
    out
}

fn ca_params(name: &str) -> CertificateParams {
    let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
    p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    p.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    p.distinguished_name.push(DnType::CommonName, name);
    p
}

/// The role extension of a client certificate.
enum Role<'a> {
    /// A UTF8String, as MB-TCP-Security defines it.
    Named(&'a str),
    /// No extension.
    Absent,
    /// The extension with something that is not a UTF8String (a PrintableString).
    NotUtf8(&'a str),
    /// A UTF8String in an extension marked critical.
    Critical(&'a str),
}

/// A client certificate and its key, in PEM files, and in DER for rustls.
struct ClientCert {
    cert: PathBuf,
    key: PathBuf,
    chain: Vec<CertificateDer<'static>>,
    key_der: PrivateKeyDer<'static>,
}

/// The test PKI: a CA, the server's certificate (localhost, 127.0.0.1) and key, and a CA the
/// gateway does not trust.
struct Pki {
    dir: TempDir,
    ca: CertifiedIssuer<'static, KeyPair>,
    other_ca: CertifiedIssuer<'static, KeyPair>,
    ca_pem: PathBuf,
    server_cert: PathBuf,
    server_key: PathBuf,
}

impl Pki {
    fn new() -> Self {
        let dir = TempDir::new("pki");
        let ca = CertifiedIssuer::self_signed(
            ca_params("linegate test CA"),
            KeyPair::generate().unwrap(),
        )
        .unwrap();
        let other_ca =
            CertifiedIssuer::self_signed(ca_params("another CA"), KeyPair::generate().unwrap())
                .unwrap();
        let ca_pem = dir.0.join("ca.pem");
        std::fs::write(&ca_pem, ca.pem()).unwrap();
        let mut p =
            CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()]).unwrap();
        p.distinguished_name.push(DnType::CommonName, "linegate");
        p.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
        let key = KeyPair::generate().unwrap();
        let cert = p.signed_by(&key, &ca).unwrap();
        let server_cert = dir.0.join("server.pem");
        let server_key = dir.0.join("server.key");
        std::fs::write(&server_cert, cert.pem()).unwrap();
        std::fs::write(&server_key, key.serialize_pem()).unwrap();
        Self {
            dir,
            ca,
            other_ca,
            ca_pem,
            server_cert,
            server_key,
        }
    }

    /// A client certificate `name` with `role`, issued by the test CA (or the other one),
    /// expired or not.
    fn client(&self, name: &str, role: Role<'_>, other_ca: bool, expired: bool) -> ClientCert {
        let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
        p.distinguished_name.push(DnType::CommonName, name);
        p.extended_key_usages = vec![ExtendedKeyUsagePurpose::ClientAuth];
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        match role {
            Role::Named(r) => p
                .custom_extensions
                .push(CustomExtension::from_oid_content(ROLE_OID, der_utf8(r))),
            Role::NotUtf8(r) => {
                let mut v = der_utf8(r);
                v[0] = 0x13; // PrintableString
                p.custom_extensions
                    .push(CustomExtension::from_oid_content(ROLE_OID, v));
            }
            Role::Critical(r) => {
                let mut e = CustomExtension::from_oid_content(ROLE_OID, der_utf8(r));
                e.set_criticality(true);
                p.custom_extensions.push(e);
            }
            Role::Absent => {}
        }
        if expired {
            p.not_before = rcgen::date_time_ymd(2020, 1, 1);
            p.not_after = rcgen::date_time_ymd(2021, 1, 1);
        }
        let key = KeyPair::generate().unwrap();
        let issuer = if other_ca { &self.other_ca } else { &self.ca };
        let cert = p.signed_by(&key, issuer).unwrap();
        let (cert_path, key_path) = (
            self.dir.0.join(format!("{name}.pem")),
            self.dir.0.join(format!("{name}.key")),
        );
        std::fs::write(&cert_path, cert.pem()).unwrap();
        std::fs::write(&key_path, key.serialize_pem()).unwrap();
        ClientCert {
            cert: cert_path,
            key: key_path,
            chain: vec![cert.der().clone()],
            key_der: PrivateKeyDer::try_from(key.serialize_der()).unwrap(),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The gateway

const BUSES: &str = r#"
[[bus]]
name = "line"
interface = "vcan0"
[[bus.axis]]
name = "knife"
node_id = 1
"#;

/// A configuration with the TLS listener; `extra_modbus` goes into `[modbus]`.
fn config(pki: &Pki, extra_modbus: &str) -> String {
    config_with(pki, extra_modbus, 3000)
}

fn config_with(pki: &Pki, extra_modbus: &str, handshake_timeout_ms: u64) -> String {
    format!(
        r#"
[modbus]
{extra_modbus}
[modbus.tls]
listen = "127.0.0.1:0"
cert = "{}"
key = "{}"
client_ca = "{}"
handshake_timeout_ms = {handshake_timeout_ms}
[modbus.tls.roles]
operator = "read_write"
monitor = "read"
{BUSES}"#,
        pki.server_cert.display(),
        pki.server_key.display(),
        pki.ca_pem.display()
    )
}

struct Gateway {
    addr: std::net::SocketAddr,
    image: Arc<ProcessImage>,
    map: Arc<RegisterMap>,
}

impl Gateway {
    /// The TLS listener of `config`, as `linegate run` starts it, on an ephemeral port.
    async fn start(config: &str) -> Self {
        let settings = Settings::from_toml_str(config, "t.toml", Some(HashMap::new())).unwrap();
        let m = settings.modbus.as_ref().unwrap();
        let tls = TlsListener::from_settings(m.tls.as_ref().unwrap()).unwrap();
        let map = Arc::new(RegisterMap::new(&settings));
        let image = ProcessImage::new(1, 1);
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let handler = Handler::new(image.clone(), map.clone(), false);
        tokio::spawn(serve_tls(
            listener,
            handler,
            ListenerConfig::from_settings(m, false),
            tls,
        ));
        Self { addr, image, map }
    }

    fn count(&self, c: ServerCounter) -> u32 {
        self.map.modbus_counters.get(c)
    }

    /// Waits (5 s at most) until counter `c` is `n`.
    async fn counted(&self, c: ServerCounter, n: u32) {
        assert!(
            self.reaches(c, n).await,
            "{c:?} is {}, expected {n} within 5 s",
            self.count(c)
        );
    }

    /// Whether counter `c` is `n` within 5 s.
    async fn reaches(&self, c: ServerCounter, n: u32) -> bool {
        let deadline = Instant::now() + Duration::from_secs(5);
        while self.count(c) != n {
            if Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        true
    }
}

// ---------------------------------------------------------------------------------------------
// A rustls client speaking raw Modbus/TCP frames

fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    #[allow(deprecated)] // only for lack of post-quantum key exchange; see modbus::tls
    Arc::new(rustls::crypto::ring::default_provider())
}

fn client_config(
    pki: &Pki,
    cert: Option<&ClientCert>,
    versions: &[&'static rustls::SupportedProtocolVersion],
) -> rustls::ClientConfig {
    let mut roots = rustls::RootCertStore::empty();
    roots.add(pki.ca.der().clone()).unwrap();
    let b = rustls::ClientConfig::builder_with_provider(provider())
        .with_protocol_versions(versions)
        .unwrap()
        .with_root_certificates(roots);
    match cert {
        Some(c) => b
            .with_client_auth_cert(c.chain.clone(), c.key_der.clone_key())
            .unwrap(),
        None => b.with_no_client_auth(),
    }
}

struct Client {
    stream: TlsStream<TcpStream>,
    tid: u16,
}

const BOTH: &[&rustls::SupportedProtocolVersion] =
    &[&rustls::version::TLS13, &rustls::version::TLS12];

impl Client {
    /// Connects with `cert` (TLS 1.3 or 1.2); the handshake's error if it fails on this side.
    async fn connect(gw: &Gateway, pki: &Pki, cert: Option<&ClientCert>) -> Result<Self, String> {
        Self::connect_with(gw, client_config(pki, cert, BOTH)).await
    }

    async fn connect_with(gw: &Gateway, cfg: rustls::ClientConfig) -> Result<Self, String> {
        Self::connect_to(gw.addr, cfg).await
    }

    async fn connect_to(
        addr: std::net::SocketAddr,
        cfg: rustls::ClientConfig,
    ) -> Result<Self, String> {
        let tcp = TcpStream::connect(addr).await.unwrap();
        let connector = tokio_rustls::TlsConnector::from(Arc::new(cfg));
        let name = ServerName::try_from("localhost").unwrap();
        let stream = tokio::time::timeout(Duration::from_secs(5), connector.connect(name, tcp))
            .await
            .expect("handshake ends within 5 s")
            .map_err(|e| e.to_string())?;
        Ok(Self { stream, tid: 0 })
    }

    /// Sends one PDU, returns the response PDU, or the error that ended the connection (the
    /// server closed it, or sent an alert).
    async fn request(&mut self, pdu: &[u8]) -> Result<Vec<u8>, String> {
        self.tid = self.tid.wrapping_add(1);
        let mut frame = Vec::new();
        frame.extend_from_slice(&self.tid.to_be_bytes());
        frame.extend_from_slice(&[0, 0]);
        frame.extend_from_slice(&(pdu.len() as u16 + 1).to_be_bytes());
        frame.push(1);
        frame.extend_from_slice(pdu);
        self.stream
            .write_all(&frame)
            .await
            .map_err(|e| e.to_string())?;
        let mut header = [0u8; 7];
        let answer = async {
            self.stream.read_exact(&mut header).await?;
            let len = usize::from(u16::from_be_bytes([header[4], header[5]])) - 1;
            let mut body = vec![0u8; len];
            self.stream.read_exact(&mut body).await?;
            Ok::<_, std::io::Error>(body)
        };
        let body = tokio::time::timeout(Duration::from_secs(5), answer)
            .await
            .expect("an answer or the end of the connection within 5 s")
            .map_err(|e| e.to_string())?;
        assert_eq!(u16::from_be_bytes([header[0], header[1]]), self.tid);
        Ok(body)
    }
}

const READ_INPUT_0: [u8; 5] = [4, 0, 0, 0, 2];

/// Function 6 of `value` to holding 0 (`gateway.watchdog`).
fn write_watchdog(value: u16) -> Vec<u8> {
    let v = value.to_be_bytes();
    vec![6, 0, 0, v[0], v[1]]
}

/// Asserts that `cert` gets no Modbus answer (refused at the handshake, or the connection
/// closed before the first answer) and that the server counted one more TLS refusal.
async fn assert_refused(gw: &Gateway, pki: &Pki, cert: Option<&ClientCert>, what: &str) -> String {
    let before = gw.count(ServerCounter::TlsRefused);
    let why = match Client::connect(gw, pki, cert).await {
        Err(e) => e,
        Ok(mut c) => match c.request(&READ_INPUT_0).await {
            Ok(answer) => panic!("{what}: answered {answer:?}, should have been refused"),
            Err(e) => e,
        },
    };
    gw.counted(ServerCounter::TlsRefused, before + 1).await;
    why
}

// ---------------------------------------------------------------------------------------------
// The tests

#[tokio::test]
async fn an_operator_reads_and_writes_over_tls_1_3_and_1_2() {
    let pki = Pki::new();
    let gw = Gateway::start(&config(&pki, "")).await;
    let operator = pki.client("operator", Role::Named("operator"), false, false);
    for (versions, expected) in [
        (
            &[&rustls::version::TLS13][..],
            rustls::ProtocolVersion::TLSv1_3,
        ),
        (
            &[&rustls::version::TLS12][..],
            rustls::ProtocolVersion::TLSv1_2,
        ),
    ] {
        let mut c = Client::connect_with(&gw, client_config(&pki, Some(&operator), versions))
            .await
            .unwrap();
        assert_eq!(c.stream.get_ref().1.protocol_version(), Some(expected));
        let r = c.request(&READ_INPUT_0).await.unwrap();
        assert_eq!(r[..2], [4, 4], "a read of 2 input registers: {r:?}");
        let value = if expected == rustls::ProtocolVersion::TLSv1_3 {
            0x1234
        } else {
            0x4321
        };
        assert_eq!(
            c.request(&write_watchdog(value)).await.unwrap(),
            write_watchdog(value)
        );
        assert_eq!(gw.image.commands().watchdog, value);
    }
    assert_eq!(gw.count(ServerCounter::TlsRefused), 0);
    assert_eq!(gw.count(ServerCounter::UnauthorizedWrites), 0);
    assert_eq!(gw.count(ServerCounter::RefusedWrites), 0);
}

/// No session is resumed: every connection's certificate is checked in a full handshake (a
/// resumed one would not see that it has expired since).
#[tokio::test]
async fn every_connection_is_a_full_handshake() {
    let pki = Pki::new();
    let gw = Gateway::start(&config(&pki, "")).await;
    let operator = pki.client("operator", Role::Named("operator"), false, false);
    for versions in [
        &[&rustls::version::TLS13][..],
        &[&rustls::version::TLS12][..],
    ] {
        // One client configuration, so its session cache is shared by the connections.
        let cfg = client_config(&pki, Some(&operator), versions);
        for _ in 0..2 {
            let mut c = Client::connect_with(&gw, cfg.clone()).await.unwrap();
            // The first request also takes in the TLS 1.3 tickets a server would send.
            assert_eq!(c.request(&READ_INPUT_0).await.unwrap()[..2], [4, 4]);
            assert_eq!(
                c.stream.get_ref().1.handshake_kind(),
                Some(rustls::HandshakeKind::Full),
                "{versions:?}"
            );
            c.stream.shutdown().await.unwrap();
        }
    }
}

#[tokio::test]
async fn a_monitor_reads_and_its_writes_get_exception_01_and_change_nothing() {
    let pki = Pki::new();
    let gw = Gateway::start(&config(&pki, "")).await;
    let monitor = pki.client("monitor", Role::Named("monitor"), false, false);
    let mut c = Client::connect(&gw, &pki, Some(&monitor)).await.unwrap();
    let r = c.request(&READ_INPUT_0).await.unwrap();
    assert_eq!(r[..2], [4, 4]);
    let r = c.request(&[3, 0, 0, 0, 1]).await.unwrap();
    assert_eq!(r[..2], [3, 2], "holding registers can be read: {r:?}");
    // Functions 6, 16 and 23 (a read-write), each answered with exception 01.
    let writes: [&[u8]; 3] = [
        &write_watchdog(0x1234),
        &[16, 0, 0, 0, 1, 2, 0x12, 0x34],
        &[23, 0, 0, 0, 1, 0, 0, 0, 1, 2, 0x12, 0x34],
    ];
    for (k, w) in writes.iter().enumerate() {
        let r = c.request(w).await.unwrap();
        assert_eq!(r, [w[0] | 0x80, 1], "function {}: exception 01", w[0]);
        assert_eq!(gw.count(ServerCounter::UnauthorizedWrites), k as u32 + 1);
    }
    assert_eq!(gw.image.commands().watchdog, 0, "no write got through");
    assert_eq!(gw.count(ServerCounter::RefusedWrites), 3);
    // The connection stays usable for reads.
    assert_eq!(c.request(&READ_INPUT_0).await.unwrap()[..2], [4, 4]);
}

#[tokio::test]
async fn a_certificate_of_another_ca_is_refused_at_the_handshake() {
    let pki = Pki::new();
    let gw = Gateway::start(&config(&pki, "")).await;
    let foreign = pki.client("foreign", Role::Named("operator"), true, false);
    let why = assert_refused(&gw, &pki, Some(&foreign), "another CA's certificate").await;
    assert!(why.contains("UnknownCA"), "the alert: {why}");
    assert_eq!(gw.image.commands().watchdog, 0);
}

#[tokio::test]
async fn an_expired_certificate_is_refused_at_the_handshake() {
    let pki = Pki::new();
    let gw = Gateway::start(&config(&pki, "")).await;
    let expired = pki.client("expired", Role::Named("operator"), false, true);
    let why = assert_refused(&gw, &pki, Some(&expired), "an expired certificate").await;
    assert!(why.contains("CertificateExpired"), "the alert: {why}");
}

#[tokio::test]
async fn a_client_without_a_certificate_is_refused_at_the_handshake() {
    let pki = Pki::new();
    let gw = Gateway::start(&config(&pki, "")).await;
    let why = assert_refused(&gw, &pki, None, "no certificate").await;
    assert!(why.contains("CertificateRequired"), "the alert: {why}");
}

#[tokio::test]
async fn a_certificate_without_a_role_is_refused() {
    let pki = Pki::new();
    let gw = Gateway::start(&config(&pki, "")).await;
    let cert = pki.client("norole", Role::Absent, false, false);
    assert_refused(&gw, &pki, Some(&cert), "no role").await;
}

#[tokio::test]
async fn a_role_not_in_the_table_or_not_a_utf8string_is_refused() {
    let pki = Pki::new();
    let gw = Gateway::start(&config(&pki, "")).await;
    for (name, role) in [
        ("intruder", Role::Named("admin")),
        // Role names match exactly: no case folding, no trimming.
        ("shouting", Role::Named("OPERATOR")),
        ("spaced", Role::Named("operator ")),
        ("printable", Role::NotUtf8("operator")),
    ] {
        let cert = pki.client(name, role, false, false);
        assert_refused(&gw, &pki, Some(&cert), name).await;
    }
}

#[tokio::test]
async fn a_client_that_never_finishes_the_handshake_gives_its_slot_back() {
    let pki = Pki::new();
    // One slot: held by a TCP connection that sends nothing.
    let gw = Gateway::start(&config_with(&pki, "max_connections = 1", 1000)).await;
    let operator = pki.client("operator", Role::Named("operator"), false, false);
    let mut silent = TcpStream::connect(gw.addr).await.unwrap();
    // The slot is taken: another client is refused at the accept.
    let started = Instant::now();
    let mut c = Client::connect(&gw, &pki, Some(&operator)).await;
    if let Ok(c) = &mut c {
        assert!(c.request(&READ_INPUT_0).await.is_err(), "no slot for it");
    }
    assert_eq!(gw.count(ServerCounter::RefusedConnections), 1);
    // After the 1 s handshake timeout the silent client is closed and counted, its slot free
    // again.
    gw.counted(ServerCounter::IdleClosed, 1).await;
    let mut b = [0u8; 1];
    let end = tokio::time::timeout(Duration::from_secs(5), silent.read(&mut b))
        .await
        .expect("closed within 5 s");
    assert!(matches!(end, Ok(0) | Err(_)), "closed: {end:?}");
    assert!(
        started.elapsed() >= Duration::from_millis(900),
        "closed by the handshake timeout, not at once ({:?})",
        started.elapsed()
    );
    let mut c = Client::connect(&gw, &pki, Some(&operator)).await.unwrap();
    assert_eq!(c.request(&READ_INPUT_0).await.unwrap()[..2], [4, 4]);
    assert_eq!(gw.count(ServerCounter::TlsRefused), 0);
}

// ---------------------------------------------------------------------------------------------
// pymodbus

/// The python with pymodbus: `LINEGATE_PYTHON` (set by scripts/test), or what
/// scripts/python-deps installs. Fails (never skips) without it.
fn python() -> String {
    if let Ok(p) = std::env::var("LINEGATE_PYTHON") {
        return p;
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = std::process::Command::new(root.join("scripts/python-deps"))
        .output()
        .expect("run scripts/python-deps");
    assert!(
        out.status.success(),
        "scripts/python-deps could not provide the python packages:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

/// Runs tls_pymodbus.py with `cert` (or none) and returns its one line of JSON.
async fn pymodbus(gw: &Gateway, pki: &Pki, cert: Option<&ClientCert>) -> serde_json::Value {
    pymodbus_with(gw, pki, cert, &[]).await
}

async fn pymodbus_with(
    gw: &Gateway,
    pki: &Pki,
    cert: Option<&ClientCert>,
    args: &[&str],
) -> serde_json::Value {
    let py = python();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/tls_pymodbus.py");
    let mut cmd = std::process::Command::new(py);
    cmd.arg(script)
        .arg(gw.addr.ip().to_string())
        .arg(gw.addr.port().to_string())
        .arg(&pki.ca_pem);
    if let Some(c) = cert {
        cmd.arg("--cert").arg(&c.cert).arg("--key").arg(&c.key);
    }
    cmd.args(args);
    let out = tokio::task::spawn_blocking(move || cmd.output().expect("run python"))
        .await
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "tls_pymodbus.py failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = stdout.lines().last().unwrap_or_default();
    eprintln!("pymodbus: {line}");
    serde_json::from_str(line).unwrap_or_else(|e| panic!("not JSON ({e}): {stdout}"))
}

#[tokio::test]
async fn pymodbus_tls_client_operator_writes_monitor_gets_exception_01() {
    let pki = Pki::new();
    let gw = Gateway::start(&config(&pki, "")).await;

    let operator = pki.client("operator", Role::Named("operator"), false, false);
    let r = pymodbus(&gw, &pki, Some(&operator)).await;
    assert_eq!(r["read"], "ok", "{r}");
    assert_eq!(r["write"], "ok", "{r}");
    assert_eq!(r["tls"], "TLSv1.3", "{r}");
    assert_eq!(
        gw.image.commands().watchdog,
        0x2A5A,
        "the operator's write arrived"
    );
    gw.image
        .write_commands(|c| {
            c.watchdog = 0;
            Ok::<_, ()>(())
        })
        .unwrap();

    let monitor = pki.client("monitor", Role::Named("monitor"), false, false);
    let r = pymodbus(&gw, &pki, Some(&monitor)).await;
    assert_eq!(r["read"], "ok", "{r}");
    assert_eq!(r["write"], "exception 1", "{r}");
    assert_eq!(
        gw.image.commands().watchdog,
        0,
        "the monitor changed nothing"
    );
    assert_eq!(gw.count(ServerCounter::UnauthorizedWrites), 1);
    assert_eq!(gw.count(ServerCounter::TlsRefused), 0);
}

#[tokio::test]
async fn pymodbus_tls_client_refusals() {
    let pki = Pki::new();
    let gw = Gateway::start(&config(&pki, "")).await;
    let refusals = [
        (
            "another CA",
            Some(pki.client("foreign", Role::Named("operator"), true, false)),
        ),
        (
            "expired",
            Some(pki.client("expired", Role::Named("operator"), false, true)),
        ),
        ("no certificate", None),
        (
            "no role",
            Some(pki.client("norole", Role::Absent, false, false)),
        ),
        (
            "unknown role",
            Some(pki.client("admin", Role::Named("admin"), false, false)),
        ),
        // webpki refuses an extension it does not know that is marked critical (rustls'
        // client will not even send such a certificate, OpenSSL's does).
        (
            "critical role extension",
            Some(pki.client("critical", Role::Critical("operator"), false, false)),
        ),
    ];
    // Every case is run; the failures are listed together.
    let mut failed = Vec::new();
    for (what, cert) in &refusals {
        let before = gw.count(ServerCounter::TlsRefused);
        let r = pymodbus(&gw, &pki, cert.as_ref()).await;
        if r["read"] == "ok" || r["write"] == "ok" {
            failed.push(format!("{what}: served: {r}"));
        }
        if !gw.reaches(ServerCounter::TlsRefused, before + 1).await {
            failed.push(format!("{what}: not counted in gateway.tls_refused"));
        }
    }
    assert!(failed.is_empty(), "{failed:#?}");
    assert_eq!(gw.image.commands().watchdog, 0);
}

/// TLS 1.1 and older cannot be negotiated: rustls implements none of them (the listener's
/// versions are TLS 1.3 and 1.2, `modbus::tls::VERSIONS`). A client that offers only TLS 1.0
/// and 1.1, with a good operator certificate, gets no connection, and the server counts the
/// failed handshake.
#[tokio::test]
async fn a_client_offering_only_tls_1_1_or_older_is_refused() {
    let pki = Pki::new();
    let gw = Gateway::start(&config(&pki, "")).await;
    let operator = pki.client("operator", Role::Named("operator"), false, false);
    let r = pymodbus_with(&gw, &pki, Some(&operator), &["--max-tls-1-1"]).await;
    assert_ne!(r["read"], "ok", "{r}");
    assert_ne!(r["write"], "ok", "{r}");
    gw.counted(ServerCounter::TlsRefused, 1).await;
}

// ---------------------------------------------------------------------------------------------
// linegate run

/// A `linegate run` child, killed on drop.
struct Child(std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `linegate run` with `[modbus.tls]` (and a simulated bus) starts the TLS listener beside the
/// plain one: an operator commands, a monitor is refused its write, a foreign certificate is
/// refused; the log lines name the peer and the role, and the counters read over Modbus at
/// their documented addresses (input 32 and 34) show the refusals.
#[tokio::test]
async fn linegate_run_serves_modbus_tls_and_logs_the_refusals() {
    use std::io::BufRead as _;
    let pki = Pki::new();
    let text = config(&pki, "listen = \"127.0.0.1:0\"\nstatus_interval_s = 0")
        .replace("interface = \"vcan0\"", "kind = \"sim\"");
    let text = text.replace("\nstatus_interval_s = 0", "");
    let path = pki.dir.0.join("gateway.toml");
    std::fs::write(&path, format!("[gateway]\nstatus_interval_s = 0\n{text}")).unwrap();
    // A key its group may read: `run` warns.
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(&pki.server_key, std::fs::Permissions::from_mode(0o640)).unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_linegate"))
        .args(["run", "--duration-s", "120", "--config"])
        .arg(&path)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start linegate");
    let stderr = child.stderr.take().unwrap();
    let _child = Child(child);
    let (tx, lines) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut seen = String::new();
    // The next line that contains every one of `parts`, within 10 s.
    let mut wait_for = |parts: &[&str]| -> String {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match lines.recv_timeout(left) {
                Ok(line) => {
                    seen.push_str(&line);
                    seen.push('\n');
                    if parts.iter().all(|p| line.contains(p)) {
                        return line;
                    }
                }
                Err(e) => panic!("no line with {parts:?} ({e}); the log:\n{seen}"),
            }
        }
    };
    wait_for(&[
        "WARN",
        "modbus.tls.key",
        "readable by its group or others (mode 0640)",
    ]);
    let line = wait_for(&["Modbus/TCP Security", "client certificates) on "]);
    let addr: std::net::SocketAddr = line
        .split("client certificates) on ")
        .nth(1)
        .and_then(|r| r.split(';').next())
        .and_then(|a| a.trim().parse().ok())
        .unwrap_or_else(|| panic!("no address in {line:?}"));
    assert!(
        line.contains("monitor = read, operator = read_write"),
        "{line}"
    );

    let operator = pki.client("operator", Role::Named("operator"), false, false);
    let mut op = Client::connect_to(addr, client_config(&pki, Some(&operator), BOTH))
        .await
        .unwrap();
    assert_eq!(
        op.request(&write_watchdog(7)).await.unwrap(),
        write_watchdog(7)
    );
    wait_for(&[
        "TLS client connected, role \"operator\" (read_write)",
        "127.0.0.1",
    ]);

    let monitor = pki.client("monitor", Role::Named("monitor"), false, false);
    let mut mon = Client::connect_to(addr, client_config(&pki, Some(&monitor), BOTH))
        .await
        .unwrap();
    assert_eq!(mon.request(&write_watchdog(8)).await.unwrap(), [0x86, 1]);
    wait_for(&["write refused: role \"monitor\" may only read", "127.0.0.1"]);

    let foreign = pki.client("foreign", Role::Named("operator"), true, false);
    let refused = match Client::connect_to(addr, client_config(&pki, Some(&foreign), BOTH)).await {
        Err(_) => true,
        Ok(mut c) => c.request(&READ_INPUT_0).await.is_err(),
    };
    assert!(refused, "another CA's certificate is refused");
    wait_for(&["TLS connection refused", "UnknownIssuer", "127.0.0.1"]);

    // gateway.tls_refused (input 32..33) and gateway.unauthorized_writes (34..35), uint32.
    let r = op.request(&[4, 0, 32, 0, 4]).await.unwrap();
    assert_eq!(r, [4, 8, 0, 0, 0, 1, 0, 0, 0, 1], "the counters: {r:?}");
    // The operator's write went through, the monitor's did not: holding 0 reads 7.
    assert_eq!(op.request(&[3, 0, 0, 0, 1]).await.unwrap(), [3, 2, 0, 7]);
    eprintln!("linegate's log:\n{seen}");
}
