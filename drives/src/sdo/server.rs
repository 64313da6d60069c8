//! The SDO server (CiA 301 §7.2.4.3): the device side of the default server SDO
//! (COB-IDs 600h + node-ID client-to-server, 580h + node-ID server-to-client, §7.3.5).
//!
//! Calling contract: see the [module docs](super). The dictionary is passed to each call that
//! may touch it, so the server owns no data of the application.

use super::crc::crc16;
use super::{
    abort_frame, cs, initiate, multiplexer, payload, segment, SdoAbortCode, MAX_BLOCK_SIZE,
};
use crate::frame::CanFrame;
use crate::node_id::{function, NodeId};
use crate::od::ObjectAccess;
use crate::time::Instant;
use core::time::Duration;
use std::collections::VecDeque;

/// What the server reports to the application.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SdoServerEvent {
    /// A download completed and the entry was written.
    Written {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// A transfer ended in an abort, sent or received.
    Aborted {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The raw code.
        code: u32,
        /// Who aborted.
        origin: super::AbortOrigin,
    },
}

#[derive(Debug)]
enum State {
    Idle,
    /// Segmented download in progress (§7.2.4.3.4).
    Download {
        index: u16,
        sub: u8,
        size: Option<usize>,
        buf: Vec<u8>,
        toggle: bool,
    },
    /// Segmented upload in progress (§7.2.4.3.6).
    Upload {
        index: u16,
        sub: u8,
        data: Vec<u8>,
        pos: usize,
        toggle: bool,
    },
    /// Block download: receiving sub-blocks (§7.2.4.3.9).
    BlockDownload {
        index: u16,
        sub: u8,
        size: Option<usize>,
        buf: Vec<u8>,
        last_seq: u8,
        blksize: u8,
        finished: bool,
        crc: bool,
    },
    /// Block upload initiated, waiting for the client's start command.
    BlockUploadStart {
        index: u16,
        sub: u8,
        data: Vec<u8>,
        blksize: u8,
        crc: bool,
    },
    /// Block upload: a sub-block is sent, waiting for its acknowledgement.
    BlockUpload {
        index: u16,
        sub: u8,
        data: Vec<u8>,
        block_start: usize,
        blksize: u8,
        crc: bool,
    },
    /// Block upload: end sent, waiting for the client's end response.
    BlockUploadEnd {
        index: u16,
        sub: u8,
    },
}

/// A default SDO server.
#[derive(Debug)]
pub struct SdoServer {
    rx_cob: u16,
    tx_cob: u16,
    timeout: Duration,
    state: State,
    deadline: Option<Instant>,
    tx: VecDeque<CanFrame>,
    events: VecDeque<SdoServerEvent>,
}

impl SdoServer {
    /// The default server SDO of `node` with the given protocol timeout.
    pub fn new(node: NodeId, timeout: Duration) -> Self {
        SdoServer {
            rx_cob: function::SDO_RX + u16::from(node.raw()),
            tx_cob: function::SDO_TX + u16::from(node.raw()),
            timeout,
            state: State::Idle,
            deadline: None,
            tx: VecDeque::new(),
            events: VecDeque::new(),
        }
    }

    /// Whether a transfer is in progress.
    pub fn is_busy(&self) -> bool {
        !matches!(self.state, State::Idle)
    }

    /// Drops any transfer in progress without a frame (NMT reset communication, §7.3.2.2.2).
    pub fn reset(&mut self) {
        self.state = State::Idle;
        self.deadline = None;
        self.tx.clear();
    }

    /// Next frame to send.
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop_front()
    }

    /// Next event.
    pub fn poll_event(&mut self) -> Option<SdoServerEvent> {
        self.events.pop_front()
    }

    /// The instant at which [`handle_timeout`](Self::handle_timeout) is due.
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.deadline
    }

    /// Aborts a stalled transfer with 0504 0000h once its deadline has passed.
    pub fn handle_timeout(&mut self, now: Instant) {
        if self.deadline.is_some_and(|d| now >= d) {
            let (index, sub) = self.current();
            self.abort(index, sub, SdoAbortCode::ProtocolTimedOut);
        }
    }

    fn current(&self) -> (u16, u8) {
        match &self.state {
            State::Idle => (0, 0),
            State::Download { index, sub, .. }
            | State::Upload { index, sub, .. }
            | State::BlockDownload { index, sub, .. }
            | State::BlockUploadStart { index, sub, .. }
            | State::BlockUpload { index, sub, .. }
            | State::BlockUploadEnd { index, sub } => (*index, *sub),
        }
    }

    fn abort(&mut self, index: u16, sub: u8, code: SdoAbortCode) {
        self.tx
            .push_back(abort_frame(self.tx_cob, index, sub, code.code()));
        self.events.push_back(SdoServerEvent::Aborted {
            index,
            sub,
            code: code.code(),
            origin: super::AbortOrigin::Local,
        });
        self.state = State::Idle;
        self.deadline = None;
    }

    fn finish(&mut self) {
        self.state = State::Idle;
        self.deadline = None;
    }

    /// Handles a frame; frames of other COB-IDs or remote frames are ignored.
    pub fn handle_frame(&mut self, now: Instant, frame: &CanFrame, od: &mut dyn ObjectAccess) {
        if frame.std_id() != Some(self.rx_cob) || frame.is_remote() {
            return;
        }
        let b = payload(frame);
        let ccs = b[0] >> 5;
        if b[0] == cs::ABORT {
            if self.is_busy() {
                let (index, sub) = self.current();
                self.events.push_back(SdoServerEvent::Aborted {
                    index,
                    sub,
                    code: u32::from_le_bytes([b[4], b[5], b[6], b[7]]),
                    origin: super::AbortOrigin::Remote,
                });
            }
            self.finish();
            return;
        }
        self.deadline = Some(now + self.timeout);
        let state = core::mem::replace(&mut self.state, State::Idle);
        match state {
            State::BlockDownload {
                index,
                sub,
                size,
                mut buf,
                mut last_seq,
                mut blksize,
                finished: false,
                crc,
            } => {
                // Sub-block segment: c bit and sequence number 1..=blksize (§7.2.4.3.10).
                let seq = b[0] & 0x7F;
                let last = b[0] & 0x80 != 0;
                if seq == 0 || seq > blksize {
                    self.abort(index, sub, SdoAbortCode::InvalidSequenceNumber);
                    return;
                }
                let mut finished = false;
                if seq == last_seq + 1 {
                    if buf.len() + 7 > MAX_TRANSFER {
                        self.abort(index, sub, SdoAbortCode::OutOfMemory);
                        return;
                    }
                    buf.extend_from_slice(&b[1..8]);
                    last_seq = seq;
                    finished = last;
                }
                if seq == blksize || last {
                    // Acknowledge the last segment received in sequence; the client repeats
                    // the ones after it (§7.2.4.3.11).
                    self.tx
                        .push_back(segment(self.tx_cob, 0xA2, &[last_seq, MAX_BLOCK_SIZE]));
                    last_seq = 0;
                    blksize = MAX_BLOCK_SIZE;
                }
                self.state = State::BlockDownload {
                    index,
                    sub,
                    size,
                    buf,
                    last_seq,
                    blksize,
                    finished,
                    crc,
                };
            }
            other => {
                self.state = other;
                self.handle_command(ccs, &b, od);
            }
        }
    }

    fn handle_command(&mut self, ccs: u8, b: &[u8; 8], od: &mut dyn ObjectAccess) {
        let (index, sub) = multiplexer(b);
        // A new initiate while busy: the client gave up on the old transfer (its abort may
        // have been lost), so the old one is dropped and the new one served.
        let is_initiate = matches!(ccs, cs::CCS_INIT_DOWNLOAD | cs::CCS_INIT_UPLOAD)
            || (matches!(ccs, cs::CCS_BLOCK_UPLOAD | cs::CCS_BLOCK_DOWNLOAD) && b[0] & 0x03 == 0);
        if is_initiate && self.is_busy() {
            self.state = State::Idle;
        }
        match (ccs, &mut self.state) {
            (cs::CCS_INIT_DOWNLOAD, State::Idle) => {
                let e = b[0] & 0x02 != 0;
                let s = b[0] & 0x01 != 0;
                if e {
                    // s=0: the size is not indicated; take the entry's own size.
                    let len = if s {
                        4 - usize::from((b[0] >> 2) & 0x03)
                    } else {
                        od.data_size(index, sub).unwrap_or(4).min(4)
                    };
                    let data = &b[4..4 + len];
                    match od.write(index, sub, data) {
                        Ok(()) => {
                            self.tx
                                .push_back(initiate(self.tx_cob, 0x60, index, sub, [0; 4]));
                            self.events
                                .push_back(SdoServerEvent::Written { index, sub });
                            self.finish();
                        }
                        Err(code) => self.abort(index, sub, code),
                    }
                } else {
                    let size = s.then(|| u32::from_le_bytes([b[4], b[5], b[6], b[7]]) as usize);
                    if let Err(code) = od.prepare_write(index, sub, size) {
                        self.abort(index, sub, code);
                        return;
                    }
                    self.tx
                        .push_back(initiate(self.tx_cob, 0x60, index, sub, [0; 4]));
                    self.state = State::Download {
                        index,
                        sub,
                        size,
                        buf: Vec::new(),
                        toggle: false,
                    };
                }
            }
            (
                cs::CCS_DOWNLOAD_SEGMENT,
                State::Download {
                    index,
                    sub,
                    size,
                    buf,
                    toggle,
                },
            ) => {
                let (index, sub) = (*index, *sub);
                let t = b[0] & 0x10 != 0;
                if t != *toggle {
                    self.abort(index, sub, SdoAbortCode::ToggleBitNotAlternated);
                    return;
                }
                let n = usize::from((b[0] >> 1) & 0x07);
                buf.extend_from_slice(&b[1..8 - n]);
                if buf.len() > size.unwrap_or(usize::MAX) || buf.len() > MAX_TRANSFER {
                    self.abort(index, sub, SdoAbortCode::LengthMismatch);
                    return;
                }
                let resp = 0x20 | if t { 0x10 } else { 0 };
                *toggle = !t;
                if b[0] & 0x01 != 0 {
                    let data = core::mem::take(buf);
                    if size.is_some_and(|s| s != data.len()) {
                        self.abort(index, sub, SdoAbortCode::LengthMismatch);
                        return;
                    }
                    match od.write(index, sub, &data) {
                        Ok(()) => {
                            self.tx.push_back(segment(self.tx_cob, resp, &[]));
                            self.events
                                .push_back(SdoServerEvent::Written { index, sub });
                            self.finish();
                        }
                        Err(code) => self.abort(index, sub, code),
                    }
                } else {
                    self.tx.push_back(segment(self.tx_cob, resp, &[]));
                }
            }
            (cs::CCS_INIT_UPLOAD, State::Idle) => match od.read(index, sub) {
                Ok(data) => self.start_upload(index, sub, data),
                Err(code) => self.abort(index, sub, code),
            },
            (
                cs::CCS_UPLOAD_SEGMENT,
                State::Upload {
                    index,
                    sub,
                    data,
                    pos,
                    toggle,
                },
            ) => {
                let (index, sub) = (*index, *sub);
                let t = b[0] & 0x10 != 0;
                if t != *toggle {
                    self.abort(index, sub, SdoAbortCode::ToggleBitNotAlternated);
                    return;
                }
                let chunk = &data[*pos..(*pos + 7).min(data.len())];
                *pos += chunk.len();
                let last = *pos >= data.len();
                let n = (7 - chunk.len()) as u8;
                let cmd = (if t { 0x10 } else { 0 }) | (n << 1) | u8::from(last);
                self.tx.push_back(segment(self.tx_cob, cmd, chunk));
                *toggle = !t;
                if last {
                    self.finish();
                }
            }
            (cs::CCS_BLOCK_DOWNLOAD, State::Idle) if b[0] & 0x01 == 0 => {
                let crc = b[0] & 0x04 != 0;
                let size = (b[0] & 0x02 != 0)
                    .then(|| u32::from_le_bytes([b[4], b[5], b[6], b[7]]) as usize);
                if let Err(code) = od.prepare_write(index, sub, size) {
                    self.abort(index, sub, code);
                    return;
                }
                // scs=5, sc=1 (server supports CRC), ss=0 initiate response.
                self.tx.push_back(initiate(
                    self.tx_cob,
                    0xA4,
                    index,
                    sub,
                    [MAX_BLOCK_SIZE, 0, 0, 0],
                ));
                self.state = State::BlockDownload {
                    index,
                    sub,
                    size,
                    buf: Vec::new(),
                    last_seq: 0,
                    blksize: MAX_BLOCK_SIZE,
                    finished: false,
                    crc,
                };
            }
            (
                cs::CCS_BLOCK_DOWNLOAD,
                State::BlockDownload {
                    index,
                    sub,
                    size,
                    buf,
                    finished: true,
                    crc,
                    ..
                },
            ) if b[0] & 0x03 == 0x01 => {
                // End block download (§7.2.4.3.12): n bytes of the last segment are unused.
                let (index, sub) = (*index, *sub);
                let n = usize::from((b[0] >> 2) & 0x07);
                let mut data = core::mem::take(buf);
                data.truncate(data.len().saturating_sub(n));
                if size.is_some_and(|s| s != data.len()) {
                    self.abort(index, sub, SdoAbortCode::LengthMismatch);
                    return;
                }
                if *crc && crc16(0, &data) != u16::from_le_bytes([b[1], b[2]]) {
                    self.abort(index, sub, SdoAbortCode::CrcError);
                    return;
                }
                match od.write(index, sub, &data) {
                    Ok(()) => {
                        self.tx.push_back(segment(self.tx_cob, 0xA1, &[]));
                        self.events
                            .push_back(SdoServerEvent::Written { index, sub });
                        self.finish();
                    }
                    Err(code) => self.abort(index, sub, code),
                }
            }
            (cs::CCS_BLOCK_UPLOAD, State::Idle) if b[0] & 0x03 == 0 => {
                let crc = b[0] & 0x04 != 0;
                let blksize = b[4];
                let pst = usize::from(b[5]);
                if blksize == 0 || blksize > 127 {
                    self.abort(index, sub, SdoAbortCode::InvalidBlockSize);
                    return;
                }
                let data = match od.read(index, sub) {
                    Ok(d) => d,
                    Err(code) => {
                        self.abort(index, sub, code);
                        return;
                    }
                };
                if pst > 0 && data.len() <= pst {
                    // Protocol switch to the normal upload (§7.2.4.3.13).
                    self.start_upload(index, sub, data);
                    return;
                }
                let size = (data.len() as u32).to_le_bytes();
                // scs=6, sc=1, s=1, ss=0.
                self.tx
                    .push_back(initiate(self.tx_cob, 0xC6, index, sub, size));
                self.state = State::BlockUploadStart {
                    index,
                    sub,
                    data,
                    blksize,
                    crc,
                };
            }
            (cs::CCS_BLOCK_UPLOAD, State::BlockUploadStart { .. }) if b[0] & 0x03 == 0x03 => {
                let State::BlockUploadStart {
                    index,
                    sub,
                    data,
                    blksize,
                    crc,
                } = core::mem::replace(&mut self.state, State::Idle)
                else {
                    return;
                };
                self.send_sub_block(&data, 0, blksize);
                self.state = State::BlockUpload {
                    index,
                    sub,
                    data,
                    block_start: 0,
                    blksize,
                    crc,
                };
            }
            (
                cs::CCS_BLOCK_UPLOAD,
                State::BlockUpload {
                    index,
                    sub,
                    data,
                    block_start,
                    blksize,
                    crc,
                },
            ) if b[0] & 0x03 == 0x02 => {
                let (index, sub) = (*index, *sub);
                let ackseq = b[1];
                let new_blksize = b[2];
                if ackseq > *blksize {
                    self.abort(index, sub, SdoAbortCode::InvalidSequenceNumber);
                    return;
                }
                if new_blksize == 0 || new_blksize > 127 {
                    self.abort(index, sub, SdoAbortCode::InvalidBlockSize);
                    return;
                }
                *block_start = (*block_start + 7 * usize::from(ackseq)).min(data.len());
                *blksize = new_blksize;
                let all_acked = *block_start >= data.len() && (ackseq > 0 || !data.is_empty());
                if all_acked {
                    let rem = data.len() % 7;
                    let n = if rem == 0 && !data.is_empty() {
                        0
                    } else {
                        7 - rem
                    } as u8;
                    let c = if *crc { crc16(0, data) } else { 0 };
                    let c = c.to_le_bytes();
                    self.tx
                        .push_back(segment(self.tx_cob, 0xC1 | (n << 2), &[c[0], c[1]]));
                    self.state = State::BlockUploadEnd { index, sub };
                } else {
                    let (start, size) = (*block_start, *blksize);
                    let data = data.clone();
                    self.send_sub_block(&data, start, size);
                }
            }
            (cs::CCS_BLOCK_UPLOAD, State::BlockUploadEnd { .. }) if b[0] & 0x03 == 0x01 => {
                self.finish();
            }
            (_, State::Idle) => {
                self.abort(index, sub, SdoAbortCode::InvalidCommandSpecifier);
            }
            (_, _) => {
                let (index, sub) = self.current();
                self.abort(index, sub, SdoAbortCode::InvalidCommandSpecifier);
            }
        }
    }

    fn start_upload(&mut self, index: u16, sub: u8, data: Vec<u8>) {
        if data.len() <= 4 && !data.is_empty() {
            let n = (4 - data.len()) as u8;
            let mut d = [0u8; 4];
            d[..data.len()].copy_from_slice(&data);
            // scs=2, e=1, s=1 (§7.2.4.3.5).
            self.tx
                .push_back(initiate(self.tx_cob, 0x43 | (n << 2), index, sub, d));
            self.finish();
        } else {
            let size = (data.len() as u32).to_le_bytes();
            self.tx
                .push_back(initiate(self.tx_cob, 0x41, index, sub, size));
            self.state = State::Upload {
                index,
                sub,
                data,
                pos: 0,
                toggle: false,
            };
        }
    }

    fn send_sub_block(&mut self, data: &[u8], start: usize, blksize: u8) {
        let mut pos = start;
        for seq in 1..=blksize {
            let end = (pos + 7).min(data.len());
            let last = end >= data.len();
            let cmd = seq | if last { 0x80 } else { 0 };
            self.tx
                .push_back(segment(self.tx_cob, cmd, &data[pos..end]));
            pos = end;
            if last {
                break;
            }
        }
    }
}

/// Largest download this server buffers; a larger one is aborted (0504 0005h out of memory,
/// or 0607 0010h for a segmented download that exceeds it).
const MAX_TRANSFER: usize = 1 << 20;
