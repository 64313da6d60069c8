//! `linegate run --config PATH`: the service.
//!
//! Threads: one per bus runs the cycle ([`crate::runner`]); the tokio runtime serves Modbus/TCP,
//! writes the status log lines and waits for SIGINT/SIGTERM. On a signal every bus makes a
//! controlled stop (quick stop, then disable) and the process exits 0.
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;

use crate::engine::{BusEngine, EngineEvent};
use crate::image::{status_bits as sb, ProcessImage};
use crate::modbus::server::{serve, Handler, ListenerConfig};
use crate::modbus::RegisterMap;
use crate::runner::{run_bus, RunnerConfig, RunnerExit};
use crate::settings::{BusKind, Settings};
use crate::transport::socketcan::SocketCanTransport;
use crate::transport::CanTransport;

/// Nice value of the tokio runtime's threads (the Modbus/TCP server, the status log, the
/// signals). The bus threads keep nice 0 (or SCHED_FIFO with `gateway.realtime_priority`), so
/// under CFS a waking bus thread preempts a busy Modbus thread at once. Measured with
/// `scripts/modbus-isolation` (README, "Does the Modbus side disturb the cycle?"): with the
/// server at nice 0, eight clients polling back to back tripled the p99 of the cycle's lateness;
/// at 19 the server still answered about 120 000 requests/s.
pub const MODBUS_THREAD_NICE: i32 = 19;

/// Sets the nice value of the calling thread (on Linux `setpriority` with who = 0 acts on the
/// calling thread only). Raising it needs no privilege; a failure leaves the thread as it was.
#[allow(unsafe_code)]
fn set_thread_nice(nice: i32) {
    // SAFETY: plain integers, no pointers.
    unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) };
}

/// Options of `linegate run` besides the configuration.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Stop after this long (for tests and demos); run until a signal otherwise.
    pub duration: Option<Duration>,
    /// Write a per-cycle CSV trace of the axis of this name to this file.
    pub trace: Option<(String, std::path::PathBuf)>,
    /// `--demo`: run the built-in pattern on the axes of every bus, SocketCAN ones too, until
    /// a PLC writes (a commissioning aid); without it only simulated buses run it.
    pub demo: bool,
}

fn log_event(bus: &str, ev: EngineEvent) {
    match ev {
        EngineEvent::Booted { axis, node } => {
            tracing::info!(bus, axis, node, "drive booted, configured and started")
        }
        EngineEvent::BootFailed { axis, error } => {
            tracing::error!(bus, axis, "boot failed: {error}")
        }
        EngineEvent::HeartbeatLost { axis, node } => tracing::error!(
            bus,
            axis,
            node,
            "heartbeat lost: axis stopped (fault 0xFF01)"
        ),
        EngineEvent::Rebooted { axis, node } => {
            tracing::warn!(
                bus,
                axis,
                node,
                "drive rebooted: reconfiguring; the axis waits for a fault reset"
            )
        }
        EngineEvent::Emcy {
            axis,
            node,
            code,
            name,
        } => {
            tracing::warn!(
                bus,
                axis,
                node,
                "EMCY {code:#06x} ({})",
                name.unwrap_or("manufacturer-specific")
            )
        }
        EngineEvent::Supervision {
            axis,
            node,
            missing,
            supervised,
            allowed,
        } => {
            let missing = if missing.is_empty() {
                "nothing that watches the gateway (supervision is off in [bus.master])".to_string()
            } else {
                missing.join(", ")
            };
            if supervised {
                tracing::warn!(
                    bus,
                    axis,
                    node,
                    "the node lacks {missing}; it still stops by itself when the gateway stops"
                )
            } else if allowed {
                tracing::warn!(
                    bus,
                    axis,
                    node,
                    "UNSUPERVISED: the node lacks {missing}, so it keeps its last torque or power if the gateway stops; running it because allow_unsupervised = true"
                )
            } else {
                tracing::error!(
                    bus,
                    axis,
                    node,
                    "refused: the node lacks {missing}, so it would keep its last torque or power if the gateway stops (fault 0xFF08); set allow_unsupervised = true for it to accept that"
                )
            }
        }
        EngineEvent::HeartbeatResumed { axis, node } => tracing::warn!(
            bus,
            axis,
            node,
            "heartbeat back without a boot-up: booting the node again; it waits for a fault reset"
        ),
    }
}

/// The transport of a bus.
fn open_transport(
    kind: &BusKind,
    bus: &crate::settings::BusSettings,
) -> anyhow::Result<Box<dyn CanTransport>> {
    match kind {
        BusKind::SocketCan { interface } => Ok(Box::new(SocketCanTransport::open(interface)?)),
        BusKind::Sim => Ok(Box::new(crate::sim_bus::SimTransport::new(bus)?)),
    }
}

/// Runs the service until a signal (or `opts.duration`).
pub fn run(path: &Path, opts: RunOptions) -> anyhow::Result<()> {
    let settings = Settings::load(path)?;
    let total = |f: fn(&crate::settings::BusSettings) -> usize| -> usize {
        settings.buses.iter().map(f).sum()
    };
    let image = ProcessImage::with_units(
        total(|b| b.axes.len()),
        total(|b| b.groups.len()),
        total(|b| b.heaters.len()),
        settings.buses.len(),
    );
    image.update_status(|s| {
        for (i, b) in settings.buses.iter().enumerate() {
            s.gateway.bus_load[i] = b.plan().load().load;
        }
    });
    let map = Arc::new(RegisterMap::new(&settings));
    let stop = Arc::new(AtomicBool::new(false));
    // The demo pattern runs on simulated buses only, unless asked for with --demo: a real
    // axis never moves without a PLC or an explicit request.
    let demo_on = |b: &crate::settings::BusSettings| opts.demo || b.kind == BusKind::Sim;
    let demo = settings.buses.iter().any(demo_on);

    let mut runners = Vec::new();
    let mut trace_writer = None;
    let mut trace_target = None;
    if let Some((axis, file)) = &opts.trace {
        let found = settings.buses.iter().enumerate().find_map(|(b, bus)| {
            bus.axes
                .iter()
                .position(|a| &a.name == axis)
                .map(|i| (b, i))
        });
        let Some((b, i)) = found else {
            anyhow::bail!(
                "--trace-axis {axis:?}: no axis of that name in {}",
                path.display()
            );
        };
        let out = std::fs::File::create(file)
            .with_context(|| format!("--trace-file {}", file.display()))?;
        let (tx, handle) = crate::trace::start(out, 100_000);
        trace_writer = Some(handle);
        trace_target = Some((b, i, tx));
        tracing::info!(axis, file = %file.display(), "writing a per-cycle trace");
    }
    let (mut offset, mut group_offset, mut heater_offset) = (0, 0, 0);
    for (i, bus) in settings.buses.iter().enumerate() {
        let engine = BusEngine::new(bus, demo_on(bus));
        let cfg = RunnerConfig {
            bus_index: i,
            axis_offset: offset,
            group_offset,
            heater_offset,
            watchdog_timeout: settings.modbus.as_ref().and_then(|m| m.watchdog_timeout),
            spin: Duration::from_micros(50),
            realtime_priority: settings.realtime_priority,
        };
        offset += bus.axes.len();
        group_offset += bus.groups.len();
        heater_offset += bus.heaters.len();
        let transport = match open_transport(&bus.kind, bus) {
            Ok(t) => t,
            Err(e) => {
                // This bus' axes stay offline (bus ok bit clear); the others run.
                tracing::error!(
                    bus = bus.name,
                    "cannot open the bus: {e:#}; its axes stay offline"
                );
                continue;
            }
        };
        let (image, stop, name) = (image.clone(), stop.clone(), bus.name.clone());
        let trace = match trace_target.take() {
            Some((b, axis, tx)) if b == i => Some((axis, tx)),
            other => {
                trace_target = other;
                None
            }
        };
        tracing::info!(
            bus = bus.name,
            axes = bus.axes.len(),
            cycle_us = bus.cycle.as_micros() as u64,
            load_pct = format!("{:.1}", bus.plan().load().load * 100.0),
            "bus started"
        );
        runners.push((
            bus.name.clone(),
            std::thread::Builder::new()
                .name(format!("bus-{}", bus.name))
                .spawn(move || {
                    let log_name = name.clone();
                    run_bus(engine, transport, image, cfg, stop, trace, move |ev| {
                        log_event(&log_name, ev)
                    })
                })?,
        ));
    }
    if opts.demo {
        tracing::warn!("demo (--demo): every axis, on every bus, runs a built-in motion pattern until a PLC writes to the Modbus registers");
    } else if demo {
        tracing::info!("demo: the simulated axes run a built-in motion pattern until a PLC writes to the Modbus registers");
    }

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .on_thread_start(|| set_thread_nice(MODBUS_THREAD_NICE))
        .enable_all()
        .build()?;
    rt.block_on(async {
        if let Some(m) = &settings.modbus {
            let listener = tokio::net::TcpListener::bind(m.listen)
                .await
                .with_context(|| format!("modbus.listen {}", m.listen))?;
            tracing::info!("modbus: listening on {}", listener.local_addr()?);
            let cfg = ListenerConfig {
                max_connections: m.max_connections,
                allow: m.allow.clone(),
                read_only: false,
            };
            tokio::spawn(serve(
                listener,
                Handler::new(image.clone(), map.clone(), false),
                cfg.clone(),
            ));
            if let Some(ro) = m.read_only_listen {
                let l = tokio::net::TcpListener::bind(ro)
                    .await
                    .with_context(|| format!("modbus.read_only_listen {ro}"))?;
                tracing::info!("modbus: read-only listener on {}", l.local_addr()?);
                tokio::spawn(serve(
                    l,
                    Handler::new(image.clone(), map.clone(), true),
                    ListenerConfig {
                        read_only: true,
                        ..cfg
                    },
                ));
            }
        }
        if let Some(every) = settings.status_interval {
            let (image, settings) = (image.clone(), settings.clone());
            tokio::spawn(async move {
                let mut iv = tokio::time::interval(every);
                iv.tick().await;
                loop {
                    iv.tick().await;
                    log_status(&settings, &image);
                }
            });
        }
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        let sleep = async {
            match opts.duration {
                Some(d) => tokio::time::sleep(d).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => tracing::info!("SIGINT: controlled stop"),
            _ = term.recv() => tracing::info!("SIGTERM: controlled stop"),
            _ = sleep => tracing::info!("run time over: controlled stop"),
        }
        anyhow::Ok(())
    })?;
    stop.store(true, Ordering::Relaxed);
    for (name, h) in runners {
        match h.join() {
            Ok(RunnerExit::Stopped) => tracing::info!(bus = name, "bus stopped, drives disabled"),
            Ok(RunnerExit::TransportFailed(e)) => tracing::error!(bus = name, "bus failed: {e}"),
            Err(_) => tracing::error!(bus = name, "bus thread panicked"),
        }
    }
    drop(trace_target);
    if let Some(h) = trace_writer {
        match h.join() {
            Ok(Ok(rows)) => tracing::info!(rows, "trace written"),
            Ok(Err(e)) => tracing::error!("trace file: {e}"),
            Err(_) => tracing::error!("trace writer panicked"),
        }
    }
    Ok(())
}

fn log_status(settings: &Settings, image: &ProcessImage) {
    let s = image.status();
    let (mut i, mut g, mut h) = (0, 0, 0);
    for (b, bus) in settings.buses.iter().enumerate() {
        let t = s.gateway.bus_timing.get(b).copied().unwrap_or_default();
        tracing::info!(
            bus = bus.name,
            jitter_p99_us = t.lateness.p99_us,
            compute_us = t.compute.p50_us,
            load_pct = format!(
                "{:.1}",
                s.gateway.bus_load.get(b).copied().unwrap_or(0.0) * 100.0
            ),
            "bus status"
        );
        for a in &bus.axes {
            let st = s.axes[i];
            i += 1;
            tracing::info!(
                axis = a.name,
                position = format!("{:.3} {}", st.actual_position, a.user_unit),
                error = format!("{:.4} {}", st.following_error, a.user_unit),
                friction_nm = format!("{:.3}", st.torque_friction),
                sigma0 = format!("{:.1}", st.sigma0_estimate),
                enabled = st.status & sb::ENABLED != 0,
                fault = format!("{:#06x}", st.fault_code),
                "axis status"
            );
        }
        for group in &bus.groups {
            let st = s.groups.get(g).copied().unwrap_or_default();
            g += 1;
            let unit = &bus.axes[group.joints[0]].user_unit;
            tracing::info!(
                group = group.name,
                error = format!(
                    "{:.3}/{:.3} {unit}",
                    st.tracking_error[0], st.tracking_error[1]
                ),
                rms = format!("{:.3}/{:.3} {unit}", st.tracking_rms[0], st.tracking_rms[1]),
                weight_norm = format!("{:.3}", st.weight_norm),
                enabled = st.status & crate::image::group_status_bits::ENABLED != 0,
                fault = format!("{:#06x}", st.fault_code),
                "group status"
            );
        }
        for heater in &bus.heaters {
            let st = s.heaters.get(h).copied().unwrap_or_default();
            h += 1;
            tracing::info!(
                heater = heater.name,
                temperature = format!("{:.1} C", st.temperature_c),
                setpoint = format!("{:.1} C", st.setpoint_c),
                power = format!("{:.1} %", st.power_pct),
                kp = format!("{:.3}", st.kp),
                ki = format!("{:.4}", st.ki),
                kd = format!("{:.3}", st.kd),
                alarms = format!("{:#06x}", st.alarms),
                "heater status"
            );
        }
    }
}
