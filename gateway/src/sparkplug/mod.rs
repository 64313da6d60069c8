//! The gateway as an MQTT Sparkplug B 3.0 edge node (`[sparkplug]`, off unless a broker is
//! configured): the plant's SCADA/MES sees every line's gateway on the broker cluster it
//! already runs, one edge node per gateway, a device per bus, axis, arm group and heater.
//!
//! - The protocol state (bdSeq, seq, births, deadbands, commands) is [`session::Session`],
//!   without I/O; this module carries it over MQTT 3.1.1 with rumqttc.
//! - It never touches a bus thread: every data tick reads the published status snapshot (one
//!   atomic load) on the runtime's niced worker threads, like the metrics endpoint. Sends never
//!   wait: a message the client's queue has no room for is dropped and counted, so a slow or
//!   absent broker costs the cycle nothing, and costs the PLC's Modbus server nothing either.
//! - A broker that is down or refuses the connection is tried again after
//!   `reconnect_min_ms`, doubling (with jitter) up to `reconnect_max_ms`. Every connection has
//!   the next bdSeq in its will; after it, the births go out again.
//! - A controlled stop publishes NDEATH itself before it disconnects (a clean DISCONNECT
//!   makes the broker drop the will). A killed process or a lost link gets its NDEATH from the
//!   broker: at once when the TCP connection closes, else after 1.5 keep-alive periods.
//! - Commands (NCMD/DCMD): `Node Control/Rebirth` is honoured, and `Condition/Relearn
//!   baseline` to an axis where `sparkplug.commands` lists it; every other one is refused,
//!   logged (WARN) and counted in the node's `Sparkplug/Commands refused`.
pub mod model;
pub mod payload;
pub mod session;

#[cfg(test)]
mod tests;

use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use rumqttc::{
    AsyncClient, Event, LastWill, MqttOptions, Packet, QoS, TlsConfiguration, Transport,
};
use tokio::sync::watch;

pub use model::{bus_device, Commands, Deadbands, RELEARN};
use model::{Catalog, Inputs};
use session::{CommandOutcome, Outgoing, Session};

use crate::image::ProcessImage;
use crate::metrics::Layout;
use crate::modbus::RegisterMap;
use crate::settings::validated::{Refusal, SparkplugSettings};

/// Time a controlled stop gives the NDEATH to reach the broker.
pub const STOP_GRACE: Duration = Duration::from_secs(2);
/// Refused commands logged one by one; after these, one line in [`REFUSED_LOG_EVERY`].
const REFUSED_LOGGED: u64 = 20;
const REFUSED_LOG_EVERY: u64 = 1000;

/// Milliseconds since the Unix epoch, as Sparkplug timestamps are.
pub fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// The rustls client configuration for `mqtts://` (ring provider, TLS 1.2 and 1.3); a
/// refusal names the key at fault. Built before any drive is touched.
pub fn client_tls(s: &SparkplugSettings) -> Result<Option<Arc<rustls::ClientConfig>>, Refusal> {
    let Some(t) = &s.tls else {
        return Ok(None);
    };
    // Deprecated only because ring has no post-quantum key exchange (see modbus::tls).
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut roots = rustls::RootCertStore::empty();
    for (i, ca) in t.ca.iter().enumerate() {
        roots.add(ca.clone()).map_err(|e| {
            (
                "sparkplug.tls.ca".to_string(),
                format!("certificate {i} cannot be a trust anchor: {e}"),
            )
        })?;
    }
    let builder = rustls::ClientConfig::builder_with_provider(provider)
        .with_protocol_versions(crate::modbus::tls::VERSIONS)
        .map_err(|e| ("sparkplug.tls".to_string(), e.to_string()))?
        .with_root_certificates(roots);
    let config = match &t.client {
        None => builder.with_no_client_auth(),
        Some((chain, key)) => builder
            .with_client_auth_cert(chain.clone(), key.0.clone_key())
            .map_err(|e| {
                (
                    "sparkplug.tls.key".to_string(),
                    format!("cannot present the certificate of sparkplug.tls.cert with it: {e}"),
                )
            })?,
    };
    Ok(Some(Arc::new(config)))
}

/// What the edge node reads: the image and the Modbus server's counters.
pub struct Sources {
    pub image: Arc<ProcessImage>,
    pub map: Arc<RegisterMap>,
}

impl Sources {
    /// The published snapshot and the server's figures now (never waits).
    fn read(&self) -> (Arc<crate::image::StatusSnapshot>, crate::metrics::Figures) {
        (
            self.image.status(),
            crate::metrics::figures(&self.image, &self.map),
        )
    }
}

/// The running edge node: ask it to stop, and wait for its NDEATH to go out.
pub struct EdgeNode {
    stop: watch::Sender<bool>,
    task: tokio::task::JoinHandle<()>,
}

impl EdgeNode {
    /// Starts the edge node on the current runtime.
    pub fn start(
        settings: SparkplugSettings,
        tls: Option<Arc<rustls::ClientConfig>>,
        layout: &Layout,
        sources: Sources,
    ) -> Self {
        let (stop, stopped) = watch::channel(false);
        let catalog = Catalog::with_commands(layout, settings.deadbands, settings.commands);
        let task = tokio::spawn(run(settings, tls, catalog, sources, stopped));
        Self { stop, task }
    }

    /// Publishes NDEATH and disconnects (within [`STOP_GRACE`]).
    pub async fn stop(self) {
        let _ = self.stop.send(true);
        if tokio::time::timeout(STOP_GRACE + Duration::from_millis(500), self.task)
            .await
            .is_err()
        {
            tracing::warn!("sparkplug: the edge node did not stop in time");
        }
    }
}

/// How a connection ended.
enum Ended {
    /// The gateway is stopping: NDEATH was sent (or could not be).
    Stopped,
    /// The broker went away, or refused or never answered; `was_up` if the births went out.
    Lost { was_up: bool },
}

async fn run(
    s: SparkplugSettings,
    tls: Option<Arc<rustls::ClientConfig>>,
    catalog: Catalog,
    sources: Sources,
    mut stopped: watch::Receiver<bool>,
) {
    let devices = catalog.devices.len();
    let metrics: usize = catalog.devices.iter().map(|d| d.metrics.len()).sum();
    let mut session = Session::new(&s.group_id, &s.edge_node_id, catalog);
    tracing::info!(
        broker = %format!("{}:{}", s.host, s.port),
        "sparkplug: edge node {}/{} with {} devices and {} metrics",
        s.group_id,
        s.edge_node_id,
        devices - 1,
        metrics
    );
    let mut delay = s.reconnect_min;
    let mut dropped = 0u64;
    // Failed attempts in a row: the first is logged, then the 2nd, 4th, 8th... (a broker down
    // for an hour is not thousands of WARN lines).
    let mut failures = 0u64;
    loop {
        let log_failure = failures == 0 || (failures + 1).is_power_of_two();
        match connection(
            &s,
            tls.clone(),
            &mut session,
            &sources,
            &mut stopped,
            &mut dropped,
            log_failure,
        )
        .await
        {
            Ended::Stopped => return,
            Ended::Lost { was_up } => {
                if was_up {
                    delay = s.reconnect_min;
                    failures = 0;
                } else {
                    failures += 1;
                }
            }
        }
        // Jitter of up to a quarter, so that the gateways of a plant do not all come back at
        // the same instant after the broker did.
        let wait = delay.mul_f64(1.0 + fastrand::f64() * 0.25);
        tracing::debug!("sparkplug: next connection attempt in {wait:?}");
        tokio::select! {
            _ = tokio::time::sleep(wait) => {}
            _ = until_stopped(&mut stopped) => return,
        }
        delay = (delay * 2).min(s.reconnect_max);
    }
}

/// Returns once the gateway stops (the watch's guard is not held across an await).
async fn until_stopped(stopped: &mut watch::Receiver<bool>) {
    let _ = stopped.wait_for(|s| *s).await;
}

fn qos(o: &Outgoing) -> QoS {
    if o.at_least_once {
        QoS::AtLeastOnce
    } else {
        QoS::AtMostOnce
    }
}

/// One MQTT connection, from CONNECT to its end.
async fn connection(
    s: &SparkplugSettings,
    tls: Option<Arc<rustls::ClientConfig>>,
    session: &mut Session,
    sources: &Sources,
    stopped: &mut watch::Receiver<bool>,
    dropped: &mut u64,
    log_failure: bool,
) -> Ended {
    let will = session.connect(now_ms());
    let mut opts = MqttOptions::new(s.client_id.clone(), s.host.clone(), s.port);
    opts.set_keep_alive(s.keep_alive)
        .set_clean_session(true)
        .set_max_packet_size(1 << 16, 1 << 20)
        .set_last_will(LastWill::new(
            will.topic.clone(),
            will.payload.clone(),
            QoS::AtLeastOnce,
            false,
        ));
    if let Some((user, password)) = &s.credentials {
        opts.set_credentials(user.clone(), password.clone());
    }
    if let Some(config) = tls {
        opts.set_transport(Transport::tls_with_config(TlsConfiguration::Rustls(config)));
    }
    // Room for a full set of births plus a few data rounds; beyond it, sends are dropped.
    let capacity = 4 * session.catalog().devices.len() + 16;
    let (client, mut eventloop) = AsyncClient::new(opts, capacity);
    // The event loop runs in its own task (its poll is not to be cancelled half way through a
    // write); this one gets its events, which a select may drop at no cost.
    let (tx, mut events) = tokio::sync::mpsc::channel(64);
    let poller = tokio::spawn(async move {
        loop {
            let ev = eventloop.poll().await;
            let end = matches!(
                ev,
                Err(_) | Ok(Event::Outgoing(rumqttc::Outgoing::Disconnect))
            );
            if tx.send(ev).await.is_err() || end {
                return;
            }
        }
    });
    let mut up = false;
    let mut tick = tokio::time::interval(s.data_interval);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let send = |client: &AsyncClient, o: Outgoing, dropped: &mut u64| {
        let q = qos(&o);
        if client.try_publish(o.topic, q, false, o.payload).is_err() {
            *dropped += 1;
            if *dropped == 1 || dropped.is_power_of_two() {
                tracing::warn!(
                    dropped = *dropped,
                    "sparkplug: the MQTT client's queue is full (the broker is slow or away): a message was dropped"
                );
            }
        }
    };
    loop {
        tokio::select! {
            ev = events.recv() => match ev.unwrap_or(Err(rumqttc::ConnectionError::RequestsDone)) {
                Ok(Event::Incoming(Packet::ConnAck(_))) => {
                    // Commands first, so that a rebirth asked for right after the births is
                    // seen; then NBIRTH and the DBIRTHs.
                    for t in session.command_topics() {
                        let _ = client.try_subscribe(t, QoS::AtLeastOnce);
                    }
                    let (snap, figures) = sources.read();
                    let inputs = Inputs { snap: &snap, figures: &figures, commands_refused: session.refused };
                    for o in session.births(&inputs, now_ms()) {
                        send(&client, o, dropped);
                    }
                    if !up {
                        tracing::info!(
                            bd_seq = session.bd_seq(),
                            "sparkplug: connected to {}:{}, births published",
                            s.host,
                            s.port
                        );
                    }
                    up = true;
                }
                Ok(Event::Incoming(Packet::Publish(p))) => {
                    match session.command(&p.topic, &p.payload) {
                        CommandOutcome::Rebirth => {
                            tracing::info!("sparkplug: rebirth asked for by a host: births published again");
                            let (snap, figures) = sources.read();
                            let inputs = Inputs { snap: &snap, figures: &figures, commands_refused: session.refused };
                            for o in session.births(&inputs, now_ms()) {
                                send(&client, o, dropped);
                            }
                        }
                        CommandOutcome::Relearn { axis, device } => {
                            if sources.image.request_relearn(axis) {
                                tracing::info!(axis = %device, "sparkplug: a host asked to relearn the friction baseline of {device}: passed to the axis");
                            }
                        }
                        CommandOutcome::Refused(why) => {
                            let n = session.refused;
                            if n <= REFUSED_LOGGED || n.is_multiple_of(REFUSED_LOG_EVERY) {
                                tracing::warn!(topic = %p.topic, refused = n, "sparkplug: command refused: {why}");
                            }
                        }
                        CommandOutcome::NotOurs => {}
                    }
                }
                Ok(_) => {}
                Err(e) => {
                    if up {
                        tracing::warn!("sparkplug: connection to {}:{} lost: {e}; reconnecting", s.host, s.port);
                    } else if log_failure {
                        tracing::warn!("sparkplug: cannot connect to {}:{}: {e}; trying again every {:?} at most", s.host, s.port, s.reconnect_max);
                    }
                    poller.abort();
                    return Ended::Lost { was_up: up };
                }
            },
            _ = tick.tick(), if up => {
                let (snap, figures) = sources.read();
                let inputs = Inputs { snap: &snap, figures: &figures, commands_refused: session.refused };
                for o in session.data(&inputs, now_ms()) {
                    send(&client, o, dropped);
                }
            }
            _ = until_stopped(stopped) => {
                if up {
                    let death = session.death(now_ms());
                    send(&client, death, dropped);
                    let _ = client.try_disconnect();
                    // The event loop carries the NDEATH and the DISCONNECT out, then ends.
                    let _ = tokio::time::timeout(STOP_GRACE, async {
                        while let Some(ev) = events.recv().await {
                            if matches!(ev, Err(_) | Ok(Event::Outgoing(rumqttc::Outgoing::Disconnect))) {
                                break;
                            }
                        }
                    })
                    .await;
                    tracing::info!(bd_seq = session.bd_seq(), "sparkplug: NDEATH published, disconnected");
                }
                poller.abort();
                return Ended::Stopped;
            }
        }
    }
}
