//! Modbus/TCP Security (the Modbus Organization's MB-TCP-Security, issue 16): the TLS side of
//! the TLS listener. The connections themselves are served by [`super::server`], over the TLS
//! stream, with the same slots, timeouts, limits and framing as the plain listener.
//!
//! - TLS 1.3 and 1.2 only: rustls implements no older version, so TLS 1.1 and below cannot
//!   be negotiated whatever the client offers. The crypto provider is rustls' `ring` one.
//! - Mutual authentication: a client must present a certificate that chains to
//!   `modbus.tls.client_ca` and is valid now (webpki's checks: signature, validity period,
//!   key usage for client authentication); otherwise the handshake fails.
//! - No session resumption: every connection is a full handshake, its certificate checked.
//! - Authorization: the role is the certificate's Modbus role extension (OID
//!   1.3.6.1.4.1.50316.802.1, a DER UTF8String); `modbus.tls.roles` gives its rights. A
//!   certificate without the extension, with a value that is not a UTF8String, or with a role
//!   not in the table, is refused: a role with no rights has no business holding a slot.
use std::sync::Arc;

use rustls::server::WebPkiClientVerifier;
use rustls::{RootCertStore, ServerConfig};
use x509_parser::prelude::FromDer as _;

use crate::settings::validated::{Refusal, Rights, TlsSettings};

/// The Modbus role extension (MB-TCP-Security: "Modbus Role" OID of the Modbus Organization's
/// arc, 50316).
pub const ROLE_OID: &str = "1.3.6.1.4.1.50316.802.1";

/// The TLS versions served.
pub static VERSIONS: &[&rustls::SupportedProtocolVersion] =
    &[&rustls::version::TLS13, &rustls::version::TLS12];

/// The rustls configuration of the listener; a refusal names the key at fault.
pub fn server_config(t: &TlsSettings) -> Result<Arc<ServerConfig>, Refusal> {
    // Deprecated since rustls 0.23.48 only because ring has no post-quantum key exchange
    // (X25519MLKEM768); no PLC offers it, and aws-lc-rs (which has it) needs cmake and a long C
    // build. X25519, P-256 and P-384 are offered.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut roots = RootCertStore::empty();
    for (i, ca) in t.client_ca.iter().enumerate() {
        roots.add(ca.clone()).map_err(|e| {
            (
                "modbus.tls.client_ca".to_string(),
                format!("certificate {i} cannot be a trust anchor: {e}"),
            )
        })?;
    }
    let verifier = WebPkiClientVerifier::builder_with_provider(Arc::new(roots), provider.clone())
        .build()
        .map_err(|e| ("modbus.tls.client_ca".to_string(), e.to_string()))?;
    let mut config = ServerConfig::builder_with_provider(provider)
        .with_protocol_versions(VERSIONS)
        .map_err(|e| ("modbus.tls".to_string(), e.to_string()))?
        .with_client_cert_verifier(verifier)
        .with_single_cert(t.cert_chain.clone(), t.key.0.clone_key())
        .map_err(|e| {
            (
                "modbus.tls.key".to_string(),
                format!("cannot serve the certificate of modbus.tls.cert with it: {e}"),
            )
        })?;
    // No session resumption: a resumed session would skip the check of the client's
    // certificate (an expired one, or one whose CA was removed from client_ca, would go on
    // being served). A PLC connects rarely and stays connected: a full handshake costs nothing.
    config.session_storage = Arc::new(rustls::server::NoServerSessionStorage {});
    config.send_tls13_tickets = 0;
    Ok(Arc::new(config))
}

/// Why a verified client certificate gives no rights.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RoleRefusal {
    /// The certificate does not parse (webpki accepted it, so this should not happen).
    BadCertificate(String),
    /// No Modbus role extension.
    NoRole,
    /// The extension's value is not a DER UTF8String.
    BadRole(String),
    /// A role that `modbus.tls.roles` does not name.
    UnknownRole(String),
}

impl std::fmt::Display for RoleRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RoleRefusal::BadCertificate(e) => write!(f, "client certificate does not parse: {e}"),
            RoleRefusal::NoRole => write!(
                f,
                "client certificate has no Modbus role extension ({ROLE_OID})"
            ),
            RoleRefusal::BadRole(e) => write!(
                f,
                "client certificate's Modbus role extension is not a UTF8String: {e}"
            ),
            RoleRefusal::UnknownRole(r) => {
                write!(
                    f,
                    "client certificate's role {r:?} is not in modbus.tls.roles"
                )
            }
        }
    }
}

/// The role in a certificate (DER), if it has the extension.
pub fn role_of(cert: &[u8]) -> Result<String, RoleRefusal> {
    let (_, cert) = x509_parser::parse_x509_certificate(cert)
        .map_err(|e| RoleRefusal::BadCertificate(e.to_string()))?;
    let ext = cert
        .extensions()
        .iter()
        .find(|e| e.oid.to_id_string() == ROLE_OID)
        .ok_or(RoleRefusal::NoRole)?;
    match x509_parser::der_parser::asn1_rs::Utf8String::from_der(ext.value) {
        Ok(([], s)) => Ok(s.string()),
        Ok(_) => Err(RoleRefusal::BadRole(
            "bytes after the UTF8String".to_string(),
        )),
        Err(e) => Err(RoleRefusal::BadRole(e.to_string())),
    }
}

/// The role of a verified client certificate and its rights in `roles`.
pub fn authorize(
    cert: &[u8],
    roles: &std::collections::BTreeMap<String, Rights>,
) -> Result<(String, Rights), RoleRefusal> {
    let role = role_of(cert)?;
    match roles.get(&role) {
        Some(&r) => Ok((role, r)),
        None => Err(RoleRefusal::UnknownRole(role)),
    }
}
